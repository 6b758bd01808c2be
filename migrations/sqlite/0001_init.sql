-- Initial schema: fields, measurements (the readings, source of truth), fits and plans.
CREATE TABLE fields (
    id TEXT PRIMARY KEY NOT NULL,
    name TEXT NOT NULL,
    config TEXT NOT NULL,
    hyperparameters TEXT,
    plot_count INTEGER NOT NULL DEFAULT 0,
    version INTEGER NOT NULL DEFAULT 0,
    measurement_count INTEGER NOT NULL DEFAULT 0,
    created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
) STRICT;

CREATE TABLE measurements (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    field_id TEXT NOT NULL REFERENCES fields (id) ON DELETE CASCADE,
    measurement_id TEXT NOT NULL,
    plot_id TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('static', 'mobile')),
    value REAL NOT NULL,
    std REAL,
    robot_id TEXT,
    measured_at TEXT,
    version INTEGER NOT NULL,
    received_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now')),
    UNIQUE (field_id, measurement_id)
) STRICT;

CREATE INDEX measurements_field_seq ON measurements (field_id, seq);

CREATE TABLE fits (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    field_id TEXT NOT NULL REFERENCES fields (id) ON DELETE CASCADE,
    version INTEGER NOT NULL,
    hyperparameters TEXT NOT NULL,
    log_marginal_likelihood REAL NOT NULL,
    created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
) STRICT;

CREATE INDEX fits_field ON fits (field_id, id);

CREATE TABLE plans (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    field_id TEXT NOT NULL REFERENCES fields (id) ON DELETE CASCADE,
    version INTEGER NOT NULL,
    request TEXT NOT NULL,
    response TEXT NOT NULL,
    created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ', 'now'))
) STRICT;

CREATE INDEX plans_field ON plans (field_id, id);
