-- Robot teams: each plan gets its robot, a lifecycle (status, expiry, end), the plans it was
-- conditioned on and its observations (pending until measured); a reading may name its plan.
-- Plans stored before this migration have no observations on record: they become expired.
ALTER TABLE plans ADD COLUMN robot_id TEXT NOT NULL DEFAULT 'default';
ALTER TABLE plans ADD COLUMN status TEXT NOT NULL DEFAULT 'expired'
    CHECK (status IN ('active', 'superseded', 'done', 'abandoned', 'expired'));
ALTER TABLE plans ADD COLUMN expires_at TIMESTAMPTZ;
ALTER TABLE plans ADD COLUMN finished_at TIMESTAMPTZ;
ALTER TABLE plans ADD COLUMN conditioned_on TEXT NOT NULL DEFAULT '[]';

UPDATE plans SET expires_at = created_at, finished_at = created_at;

CREATE INDEX plans_field_status ON plans (field_id, status, id);

CREATE TABLE plan_observations (
    plan_id BIGINT NOT NULL REFERENCES plans (id) ON DELETE CASCADE,
    position BIGINT NOT NULL,
    plot_id TEXT NOT NULL,
    kind TEXT NOT NULL CHECK (kind IN ('static', 'mobile')),
    measured_seq BIGINT,
    PRIMARY KEY (plan_id, position)
);

ALTER TABLE measurements ADD COLUMN plan_id BIGINT;
