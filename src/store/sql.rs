//! Every SQL statement of the store, written once for both backends, and the [`Dialect`] that
//! fills in the few places where SQLite and PostgreSQL differ.
//!
//! Placeholders are `$n` everywhere (sqlx's SQLite driver binds `$n` by number as PostgreSQL
//! does). The dialect supplies the rest: how a stored timestamp is rendered as RFC 3339 UTC text,
//! the row-lock clause (PostgreSQL locks the field row with `FOR UPDATE`; SQLite
//! takes the database write lock with `BEGIN IMMEDIATE` instead), the transaction openings, and
//! the readiness probe's zero payload and clock. The statements are built once per dialect, on
//! first use, and live for the whole process, so sqlx gets the `&'static str` it asks for.

use std::sync::LazyLock;

/// The SQL spoken by one backend.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Dialect {
    Sqlite,
    Postgres,
}

impl Dialect {
    /// `"sqlite"` or `"postgres"`.
    pub(super) fn name(self) -> &'static str {
        match self {
            Dialect::Sqlite => "sqlite",
            Dialect::Postgres => "postgres",
        }
    }

    /// The statements in this dialect.
    pub(super) fn statements(self) -> &'static Statements {
        static SQLITE: LazyLock<Statements> = LazyLock::new(|| Statements::new(Dialect::Sqlite));
        static POSTGRES: LazyLock<Statements> =
            LazyLock::new(|| Statements::new(Dialect::Postgres));
        match self {
            Dialect::Sqlite => &SQLITE,
            Dialect::Postgres => &POSTGRES,
        }
    }

    /// The opening of a transaction that writes a field, or `None` for the default `BEGIN`.
    /// SQLite takes the database's write lock up front (and the store serialises its own writers
    /// behind a mutex, see [`Dialect::serialises_writers`]); PostgreSQL locks the field row.
    pub(super) fn begin_write(self) -> Option<&'static str> {
        match self {
            Dialect::Sqlite => Some("BEGIN IMMEDIATE"),
            Dialect::Postgres => None,
        }
    }

    /// The opening of a read transaction whose statements all see one snapshot (a deferred
    /// SQLite transaction already does).
    pub(super) fn begin_snapshot(self) -> Option<&'static str> {
        match self {
            Dialect::Sqlite => None,
            Dialect::Postgres => Some("BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY"),
        }
    }

    /// Whether writers wait for each other in the process (one SQLite file has one writer
    /// anyway; waiting on a mutex is cheaper than spinning on `SQLITE_BUSY`).
    pub(super) fn serialises_writers(self) -> bool {
        self == Dialect::Sqlite
    }

    /// The clause that locks the selected field row against concurrent writers.
    fn for_update(self) -> &'static str {
        match self {
            Dialect::Sqlite => "",
            Dialect::Postgres => " FOR UPDATE",
        }
    }

    /// A timestamp column as RFC 3339 UTC text with milliseconds, named after the column.
    /// SQLite stores that text already.
    fn utc(self, column: &str) -> String {
        match self {
            Dialect::Sqlite => column.to_string(),
            Dialect::Postgres => format!(
                "to_char({column} AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"') \
                 AS {column}"
            ),
        }
    }

    /// A blob of `$n` zero bytes.
    fn zeros(self, parameter: &str) -> String {
        match self {
            Dialect::Sqlite => format!("zeroblob({parameter})"),
            Dialect::Postgres => format!("decode(repeat('00', {parameter}), 'hex')"),
        }
    }

    /// The current time as the backend stores timestamps.
    fn now(self) -> &'static str {
        match self {
            Dialect::Sqlite => "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')",
            Dialect::Postgres => "now()",
        }
    }

    /// The time `parameter` (an integer of seconds) from now, as the backend stores
    /// timestamps.
    fn seconds_from_now(self, parameter: &str) -> String {
        match self {
            Dialect::Sqlite => {
                format!("strftime('%Y-%m-%dT%H:%M:%fZ', 'now', '+' || {parameter} || ' seconds')")
            }
            Dialect::Postgres => {
                format!("now() + make_interval(secs => {parameter}::double precision)")
            }
        }
    }

    /// An expression of a timestamp as RFC 3339 UTC text with milliseconds, named `name`.
    fn utc_of(self, expression: &str, name: &str) -> String {
        match self {
            Dialect::Sqlite => format!("{expression} AS {name}"),
            Dialect::Postgres => format!(
                "to_char(({expression}) AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"') \
                 AS {name}"
            ),
        }
    }

    /// The condition "the plan row is active now" (an active row past its expiry is expired:
    /// expiry is evaluated by the database's clock whenever a plan is read).
    fn plan_active(self, table: &str) -> String {
        format!(
            "{table}.status = 'active' AND {table}.expires_at > {}",
            self.now()
        )
    }

    /// The columns of a plan row, its lifecycle as of now (see [`Dialect::plan_active`]).
    fn plan_columns(self) -> String {
        let lapsed = format!(
            "plans.status = 'active' AND plans.expires_at <= {}",
            self.now()
        );
        format!(
            "plans.id, plans.field_id, plans.version, plans.request, plans.response, {}, \
             plans.robot_id, CASE WHEN {lapsed} THEN 'expired' ELSE plans.status END AS status, \
             {}, {}, plans.conditioned_on",
            self.utc_of("plans.created_at", "created_at"),
            self.utc_of("plans.expires_at", "expires_at"),
            self.utc_of(
                &format!("CASE WHEN {lapsed} THEN plans.expires_at ELSE plans.finished_at END"),
                "finished_at"
            ),
        )
    }
}

/// The store's statements in one dialect (see the module doc).
#[derive(Debug)]
pub(super) struct Statements {
    /// `$1..$6`: id, name, config, config format, hyperparameters, plot count; returns `id`
    /// unless it is taken.
    pub insert_field: String,
    /// `$1`: field id; one field row with its counts.
    pub select_field: String,
    /// Every field's summary, by creation time then id.
    pub list_fields: String,
    /// `$1`: field id; returns `id` when a row was deleted.
    pub delete_field: String,
    /// `$1`: field id; its version.
    pub field_version: String,
    /// `$1`: field id; its version, with the field row locked for this transaction's writes.
    pub lock_field: String,
    /// `$1`: field id; whether any of its plans is marked active (expired or not). A statement
    /// of its own after [`Self::lock_field`]: on PostgreSQL a subquery of the locking statement
    /// would read the snapshot from before the wait for the lock, and miss a plan committed
    /// meanwhile (READ COMMITTED re-reads only the locked row).
    pub active_plans_exist: String,
    /// `$1`: field id; a row if the field exists.
    pub field_exists: String,
    /// The head of the multi-row insert of readings (the `VALUES` follow, 10 per row).
    pub insert_readings: String,
    /// The tail of that insert: skip known `measurement_id`s, return what was stored.
    pub insert_readings_tail: String,
    /// `$1..$3`: new version, readings accepted, field id.
    pub count_readings: String,
    /// `$1..$3`: field id, after seq, limit; one page of readings in storage order.
    pub page_readings: String,
    /// `$1..$2`: hyperparameters, field id; bumps the version and returns it.
    pub bump_for_fit: String,
    /// `$1..$4`: field id, version, hyperparameters, log marginal likelihood.
    pub insert_fit: String,
    /// `$1`: field id; its most recent fit.
    pub last_fit: String,
    /// `$1`: field id; its most recent plan.
    pub last_plan: String,
    /// `$1`: payload bytes; rewrites the probe row.
    pub probe: String,
    /// `$1`: field id; its latest plan id, 0 when it has none.
    pub latest_plan: String,
    /// `$1..$2`: field id, robot id; supersedes the robot's active plan on the field.
    pub supersede_plans: String,
    /// `$1..$7`: field id, version, request, response, robot id, ttl seconds, conditioned-on
    /// JSON; inserts an active plan, returns its row (the columns of `select_plan`).
    pub insert_plan: String,
    /// The head of the multi-row insert of a plan's observations (4 values per row).
    pub insert_plan_observations: String,
    /// `$1`: plan id; its observations in path order.
    pub plan_observations: String,
    /// `$1..$2`: field id, plan id; the plan row (lifecycle as of now).
    pub select_plan: String,
    /// `$1..$5`: field id, after id, active only (0/1), robot id or NULL, limit.
    pub page_plans: String,
    /// `$1`: field id; its latest plan id (0 when it has none), no row when there is no such
    /// field.
    pub field_latest_plan: String,
    /// `$1..$2`: field id, robot id; the other robots' plans active now and each other robot's
    /// latest plan, by robot id then plan id, each with `is_active` and `is_latest`.
    pub snapshot_plans: String,
    /// `$1..$2`: field id, robot id; the observations of the other robots' plans marked active
    /// (expired or not), by plan id then path order, each with its `plan_id`.
    pub active_observations: String,
    /// `$1`: field id; each robot's latest plan, by robot id.
    pub latest_per_robot: String,
    /// `$1`: field id; the pending observations of its active plans with their robot.
    pub pending_observations: String,
    /// `$1..$3`: reading seq, plan id, position; marks one observation measured.
    pub mark_measured: String,
    /// `$1`: plan id; an active plan with nothing pending becomes done.
    pub finish_measured: String,
    /// `$1..$3`: status, field id, plan id; ends an active plan.
    pub finish_plan: String,
}

impl Statements {
    fn new(d: Dialect) -> Self {
        Statements {
            insert_field: "INSERT INTO fields (id, name, config, config_format, hyperparameters, \
                           plot_count) VALUES ($1, $2, $3, $4, $5, $6) \
                           ON CONFLICT (id) DO NOTHING RETURNING id"
                .into(),
            select_field: format!(
                "SELECT id, name, config, config_format, hyperparameters, plot_count, version, {}, \
                 measurement_count, \
                 (SELECT COUNT(*) FROM fits WHERE fits.field_id = fields.id) AS fit_count, \
                 (SELECT COUNT(*) FROM plans WHERE plans.field_id = fields.id) AS plan_count \
                 FROM fields WHERE id = $1",
                d.utc("created_at")
            ),
            list_fields: format!(
                "SELECT id, name, plot_count, version, {}, measurement_count, \
                 hyperparameters IS NOT NULL AS has_hyperparameters \
                 FROM fields ORDER BY fields.created_at, id",
                d.utc("created_at")
            ),
            delete_field: "DELETE FROM fields WHERE id = $1 RETURNING id".into(),
            field_version: "SELECT version FROM fields WHERE id = $1".into(),
            lock_field: format!("SELECT version FROM fields WHERE id = $1{}", d.for_update()),
            active_plans_exist: "SELECT EXISTS (SELECT 1 FROM plans WHERE field_id = $1 \
                                 AND status = 'active')"
                .into(),
            field_exists: "SELECT id FROM fields WHERE id = $1".into(),
            insert_readings: "INSERT INTO measurements (field_id, measurement_id, plot_id, kind, \
                              value, std, robot_id, measured_at, version, plan_id, trait_name) "
                .into(),
            insert_readings_tail: format!(
                " ON CONFLICT (field_id, measurement_id) DO NOTHING \
                 RETURNING measurement_id, seq, {}",
                d.utc("received_at")
            ),
            count_readings: "UPDATE fields SET version = $1, \
                             measurement_count = measurement_count + $2 WHERE id = $3"
                .into(),
            page_readings: format!(
                "SELECT seq, version, measurement_id, plot_id, kind, value, std, robot_id, \
                 measured_at, plan_id, trait_name, {} FROM measurements \
                 WHERE field_id = $1 AND seq > $2 ORDER BY seq LIMIT $3",
                d.utc("received_at")
            ),
            bump_for_fit: "UPDATE fields SET version = version + 1, hyperparameters = $1 \
                           WHERE id = $2 RETURNING version"
                .into(),
            insert_fit: "INSERT INTO fits (field_id, version, hyperparameters, \
                         log_marginal_likelihood) VALUES ($1, $2, $3, $4)"
                .into(),
            last_fit: format!(
                "SELECT id, version, hyperparameters, log_marginal_likelihood, {} \
                 FROM fits WHERE field_id = $1 ORDER BY id DESC LIMIT 1",
                d.utc("created_at")
            ),
            last_plan: format!(
                "SELECT {} FROM plans WHERE plans.field_id = $1 ORDER BY plans.id DESC LIMIT 1",
                d.plan_columns()
            ),
            latest_plan: "SELECT COALESCE(MAX(id), 0) FROM plans WHERE field_id = $1".into(),
            supersede_plans: format!(
                "UPDATE plans SET status = 'superseded', finished_at = {} \
                 WHERE field_id = $1 AND robot_id = $2 AND {}",
                d.now(),
                d.plan_active("plans")
            ),
            insert_plan: format!(
                "INSERT INTO plans (field_id, version, request, response, robot_id, status, \
                 expires_at, conditioned_on) VALUES ($1, $2, $3, $4, $5, 'active', {}, $7) \
                 RETURNING {}",
                d.seconds_from_now("$6"),
                d.plan_columns()
            ),
            insert_plan_observations:
                "INSERT INTO plan_observations (plan_id, position, plot_id, kind) ".into(),
            plan_observations: "SELECT plot_id, kind, measured_seq FROM plan_observations \
                                WHERE plan_id = $1 ORDER BY position"
                .into(),
            select_plan: format!(
                "SELECT {} FROM plans WHERE plans.field_id = $1 AND plans.id = $2",
                d.plan_columns()
            ),
            page_plans: format!(
                "SELECT {} FROM plans WHERE plans.field_id = $1 AND plans.id > $2 \
                 AND ($3 = 0 OR ({})) AND ($4 IS NULL OR plans.robot_id = $4) \
                 ORDER BY plans.id LIMIT $5",
                d.plan_columns(),
                d.plan_active("plans")
            ),
            field_latest_plan: "SELECT (SELECT COALESCE(MAX(plans.id), 0) FROM plans \
                                WHERE plans.field_id = fields.id) FROM fields WHERE id = $1"
                .into(),
            snapshot_plans: format!(
                "WITH latest AS (SELECT MAX(id) AS id FROM plans WHERE field_id = $1 \
                 GROUP BY robot_id) \
                 SELECT {columns}, ({active}) AS is_active, \
                 plans.id IN (SELECT id FROM latest) AS is_latest FROM plans \
                 WHERE plans.field_id = $1 AND plans.robot_id <> $2 \
                 AND (({active}) OR plans.id IN (SELECT id FROM latest)) \
                 ORDER BY plans.robot_id, plans.id",
                columns = d.plan_columns(),
                active = d.plan_active("plans")
            ),
            active_observations: "SELECT o.plan_id, o.plot_id, o.kind, o.measured_seq \
                                  FROM plan_observations o JOIN plans ON plans.id = o.plan_id \
                                  WHERE plans.field_id = $1 AND plans.robot_id <> $2 \
                                  AND plans.status = 'active' \
                                  ORDER BY o.plan_id, o.position"
                .into(),
            latest_per_robot: format!(
                "SELECT {} FROM plans WHERE plans.id IN \
                 (SELECT MAX(id) FROM plans WHERE field_id = $1 GROUP BY robot_id) \
                 ORDER BY plans.robot_id",
                d.plan_columns()
            ),
            pending_observations: format!(
                "SELECT o.plan_id, o.position, o.plot_id, o.kind, p.robot_id \
                 FROM plan_observations o JOIN plans p ON p.id = o.plan_id \
                 WHERE p.field_id = $1 AND {} AND o.measured_seq IS NULL \
                 ORDER BY o.plan_id, o.position",
                d.plan_active("p")
            ),
            mark_measured: "UPDATE plan_observations SET measured_seq = $1 \
                            WHERE plan_id = $2 AND position = $3"
                .into(),
            finish_measured: format!(
                "UPDATE plans SET status = 'done', finished_at = {} WHERE id = $1 AND {} \
                 AND NOT EXISTS (SELECT 1 FROM plan_observations o \
                 WHERE o.plan_id = plans.id AND o.measured_seq IS NULL)",
                d.now(),
                d.plan_active("plans")
            ),
            finish_plan: format!(
                "UPDATE plans SET status = $1, finished_at = {} \
                 WHERE field_id = $2 AND id = $3 AND {}",
                d.now(),
                d.plan_active("plans")
            ),
            probe: format!(
                "INSERT INTO store_probe (id, payload, written_at) VALUES (1, {}, {}) \
                 ON CONFLICT (id) DO UPDATE SET payload = excluded.payload, \
                 written_at = excluded.written_at",
                d.zeros("$1"),
                d.now()
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_dialects_differ_only_where_the_backends_do() {
        let (s, p) = (Dialect::Sqlite.statements(), Dialect::Postgres.statements());
        assert_eq!(s.insert_field, p.insert_field);
        assert_eq!(s.lock_field, "SELECT version FROM fields WHERE id = $1");
        assert!(p.lock_field.ends_with(" FOR UPDATE"));
        assert!(
            s.page_readings
                .contains("measured_at, plan_id, trait_name, received_at FROM")
        );
        assert!(
            p.page_readings.contains(
                "AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"') AS received_at"
            )
        );
        assert!(s.probe.contains("zeroblob($1)") && p.probe.contains("repeat('00', $1)"));
        assert!(std::ptr::eq(s, Dialect::Sqlite.statements()), "built once");
    }
}
