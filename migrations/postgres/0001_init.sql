-- Initial schema: fields, measurements (the readings, source of truth), fits and plans.
CREATE TABLE fields (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    config TEXT NOT NULL,
    hyperparameters TEXT,
    plot_count BIGINT NOT NULL DEFAULT 0,
    version BIGINT NOT NULL DEFAULT 0,
    measurement_count BIGINT NOT NULL DEFAULT 0,
    created_at TIMESTAMPTZ NOT NULL DEFAULT now()
);

CREATE TABLE measurements (
    seq BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    field_id TEXT NOT NULL REFERENCES fields (id) ON DELETE CASCADE,
    measurement_id TEXT NOT NULL,
    plot_id TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('static', 'mobile')),
    value DOUBLE PRECISION NOT NULL,
    std DOUBLE PRECISION,
    robot_id TEXT,
    measured_at TEXT,
    version BIGINT NOT NULL,
    received_at TIMESTAMPTZ NOT NULL DEFAULT now(),
    UNIQUE (field_id, measurement_id)
);

CREATE INDEX measurements_field_seq ON measurements (field_id, seq);

CREATE TABLE fits (
    id BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    field_id TEXT NOT NULL REFERENCES fields (id) ON DELETE CASCADE,
    version BIGINT NOT NULL,
    hyperparameters TEXT NOT NULL,
    log_marginal_likelihood DOUBLE PRECISION NOT NULL,
    created_at TIMESTAMPTZ NOT NULL DEFAULT now()
);

CREATE INDEX fits_field ON fits (field_id, id);

CREATE TABLE plans (
    id BIGINT GENERATED ALWAYS AS IDENTITY PRIMARY KEY,
    field_id TEXT NOT NULL REFERENCES fields (id) ON DELETE CASCADE,
    version BIGINT NOT NULL,
    request TEXT NOT NULL,
    response TEXT NOT NULL,
    created_at TIMESTAMPTZ NOT NULL DEFAULT now()
);

CREATE INDEX plans_field ON plans (field_id, id);
