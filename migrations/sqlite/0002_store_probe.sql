-- One row the readiness probe rewrites (with a 256 KiB payload) after a write failed because the
-- disk was full, to find out whether writes commit again; and that start-up writes to check the
-- database is writable.
CREATE TABLE store_probe (
    id INTEGER PRIMARY KEY NOT NULL,
    payload BLOB NOT NULL,
    written_at TEXT NOT NULL
) STRICT;
