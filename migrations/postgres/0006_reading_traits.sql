-- Several traits per field: each reading names the trait it measures. Readings stored before
-- fields had traits are of the one default trait, `value`.
ALTER TABLE measurements ADD COLUMN trait_name TEXT NOT NULL DEFAULT 'value';
