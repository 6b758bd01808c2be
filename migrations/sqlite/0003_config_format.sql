-- A format tag beside each field's configuration JSON. Format 1 (every row so far) is the
-- configuration with a derived `grid` size member; format 2 is the same without it, the serde
-- JSON of the field model. Existing rows are converted here; the server reads both.
ALTER TABLE fields ADD COLUMN config_format INTEGER NOT NULL DEFAULT 1;

UPDATE fields SET config = json_remove(config, '$.grid'), config_format = 2
WHERE config_format = 1;
