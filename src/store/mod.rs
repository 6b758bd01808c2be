//! Persistence: the `Store` trait, its row types, and `open`, which picks a backend from a
//! database string and applies the embedded migrations.
//!
//! The store persists fields (their configuration as a JSON text blob the caller owns, with the
//! caller's format tag; migration 0003 converted the blobs of format 1 to format 2), readings
//! (`measurements`, the source of truth a session is rebuilt from), fits and plans with their
//! lifecycle (DESIGN.md section 10: robot, status, expiry by the database's clock, observations
//! and the reading that measured each; an ingest marks the pending observations it measures in
//! its own transaction, and a plan commit, under the field's lock, checks that no other plan was
//! committed since the plan was computed). Every write is one transaction and is acknowledged
//! only after it commits. It knows nothing of the GP, the planner or HTTP: it never parses the
//! JSON the caller stores. One implementation serves both backends: `engine.rs` runs every
//! operation generically over the sqlx driver, with the statements written once in `sql.rs` and
//! a small dialect for what SQLite and PostgreSQL spell differently (the timestamp rendering,
//! the row lock, the transaction openings). `sqlite.rs` (the default, one WAL file) and
//! `postgres.rs` (for several service instances) only open their pools; the migrations live in
//! `migrate.rs`. Driver errors are classified in `fault.rs` (unavailable, disk full, read-only,
//! conflict) so callers never match `sqlx` errors; opening checks that the database takes writes
//! and names the database and the cause when it does not.

mod engine;
mod fault;
mod migrate;
mod plans;
mod postgres;
mod sql;
mod sqlite;

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};

pub use crate::fusion::MeasurementKind;
use crate::fusion::{MAX_ID_LEN, ReadingMember, check_label, check_measure, is_label};
pub use plans::{
    DEFAULT_ROBOT, MAX_ROBOT_ID_LEN, NewPlan, PlanClaim, PlanObservationRow, PlanQuery,
    PlanSnapshot, PlanStatus, StoredPlan,
};
use plans::{check_claim, plan_not_found};

/// The boxed future every `Store` method returns (keeps the trait object-safe).
pub type StoreFuture<'a, T> = Pin<Box<dyn Future<Output = Result<T, StoreError>> + Send + 'a>>;

/// Errors of the persistence layer. Never a panic: every failure is one of these.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The named entity does not exist.
    #[error("{entity} '{id}' not found")]
    NotFound {
        /// What was looked for, e.g. `"field"`.
        entity: &'static str,
        /// The id that names nothing.
        id: String,
    },
    /// A create collided with an existing row (e.g. a field id that is already taken).
    #[error("conflict: {0}")]
    Conflict(String),
    /// The caller handed the store something it refuses to persist (empty id, NaN value, ...).
    #[error("invalid input: {0}")]
    Invalid(String),
    /// The database cannot answer right now (connection refused or lost, pool timeout, busy,
    /// I/O error): retry later.
    #[error("database unavailable: {0}")]
    Unavailable(String),
    /// The database's disk is full: nothing of the failed write was stored.
    #[error("database storage is full: {0}")]
    Full(String),
    /// The database refuses writes (read-only file, mount, connection or server).
    #[error("database is read-only: {0}")]
    ReadOnly(String),
    /// Opening the database at start-up failed; `target` is the path or the URL without its
    /// password.
    #[error("cannot open the {backend} database {target}: {reason}")]
    Open {
        /// `"sqlite"` or `"postgres"`.
        backend: &'static str,
        /// The file path or the URL, without its password.
        target: String,
        /// Why it cannot be used, in words for the operator.
        reason: String,
    },
    /// A plan commit found a plan of the field newer than the one it was computed after
    /// ([`PlanClaim::after_plan`]): nothing was stored; plan again on the new state.
    #[error("plan {latest} was committed on the field since this plan was computed")]
    Stale {
        /// The field's latest plan id now.
        latest: i64,
    },
    /// A plan that is no longer active cannot be finished.
    #[error("plan {id} is {}, not active", status.as_str())]
    PlanNotActive {
        /// The plan's id.
        id: i64,
        /// Where it is in its lifecycle.
        status: PlanStatus,
    },
    /// Any other database failure (a bug or a damaged database, not the caller's doing).
    #[error("database error: {0}")]
    Database(sqlx::Error),
    /// Applying the embedded migrations failed.
    #[error("migration error: {0}")]
    Migration(#[from] sqlx::migrate::MigrateError),
    /// The database string or the options cannot be used.
    #[error("store configuration error: {0}")]
    Config(String),
}

impl From<sqlx::Error> for StoreError {
    fn from(err: sqlx::Error) -> Self {
        fault::classify(err)
    }
}

impl StoreError {
    /// This error as a start-up failure naming the database (`target`) and the cause.
    fn at_open(self, backend: &'static str, target: &str) -> StoreError {
        match self {
            e @ (StoreError::Open { .. } | StoreError::Config(_)) => e,
            StoreError::Unavailable(reason) => StoreError::Open {
                backend,
                target: target.to_string(),
                reason,
            },
            StoreError::ReadOnly(reason) => StoreError::Open {
                backend,
                target: target.to_string(),
                reason: format!("it is read-only ({reason}); the server needs to write to it"),
            },
            e => StoreError::Open {
                backend,
                target: target.to_string(),
                reason: e.to_string(),
            },
        }
    }
}

/// A field to create. `id: None` lets the store generate one (32 hex digits).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NewField {
    /// The field's id, 1 to [`crate::fusion::MAX_ID_LEN`] characters without control
    /// characters; `None` = generate one ([`generate_id`]).
    pub id: Option<String>,
    /// The field's display name (for listings).
    pub name: String,
    /// The field configuration, JSON text owned by the caller (stored verbatim).
    pub config_json: String,
    /// The caller's tag of `config_json`'s format (stored beside it; migrations convert old
    /// formats).
    pub config_format: i64,
    /// Initial GP hyperparameters as JSON text, or `None` to fit later.
    pub hyperparameters_json: Option<String>,
    /// Number of plots in the configuration (for listings; the store does not parse the JSON).
    pub plot_count: i64,
}

/// A stored field with its current version and counts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, sqlx::FromRow)]
pub struct StoredField {
    /// The field's id.
    pub id: String,
    /// The field's display name.
    pub name: String,
    /// The field configuration, JSON text as the caller stored it (or a migration converted it).
    #[sqlx(rename = "config")]
    pub config_json: String,
    /// The format tag of `config_json`.
    pub config_format: i64,
    /// The current GP hyperparameters as JSON text (the initial ones or the last saved fit);
    /// `None` when the field has none yet.
    #[sqlx(rename = "hyperparameters")]
    pub hyperparameters_json: Option<String>,
    /// Number of plots, as given at creation.
    pub plot_count: i64,
    /// 0 at creation; +1 for every accepted batch of readings and every saved fit.
    pub version: i64,
    /// RFC 3339 UTC timestamp, e.g. `2026-01-01T12:00:00.000Z`.
    pub created_at: String,
    /// Number of stored readings.
    pub measurement_count: i64,
    /// Number of saved fits.
    pub fit_count: i64,
    /// Number of saved plans.
    pub plan_count: i64,
}

/// One line of `list_fields`: everything but the configuration blob.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, sqlx::FromRow)]
pub struct FieldSummaryRow {
    /// The field's id.
    pub id: String,
    /// The field's display name.
    pub name: String,
    /// Number of plots, as given at creation.
    pub plot_count: i64,
    /// The field's current version ([`StoredField::version`]).
    pub version: i64,
    /// RFC 3339 UTC creation timestamp.
    pub created_at: String,
    /// Number of stored readings.
    pub measurement_count: i64,
    /// True when the field has GP hyperparameters (given at creation or fitted).
    pub has_hyperparameters: bool,
}

/// A reading to append. `measurement_id` is the idempotency key within the field; the caller
/// generates one when the client gave none.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, sqlx::FromRow)]
pub struct NewMeasurement {
    /// The reading's idempotency key within its field ([`crate::fusion::is_label`]).
    pub measurement_id: String,
    /// Id of the plot the reading is of (the store does not check it names a plot).
    pub plot_id: String,
    /// How the reading was taken.
    #[sqlx(try_from = "String")]
    pub kind: MeasurementKind,
    /// The measured phenotype: finite, of magnitude at most [`crate::fusion::MAX_ABS_VALUE`].
    pub value: f64,
    /// The reading's own standard deviation (> 0); `None` = the field's default for its kind.
    pub std: Option<f64>,
    /// The robot that took the reading, when the client named it.
    pub robot_id: Option<String>,
    /// Client timestamp, stored verbatim.
    pub measured_at: Option<String>,
    /// The plan the reading was taken for, when the client named it (the caller checks that
    /// the plan is the field's and the reading's robot's).
    #[serde(default)]
    pub plan_id: Option<i64>,
    /// Name of the trait measured ([`crate::fusion::is_label`]; the caller checks it is one of
    /// the field's). Readings stored before fields had traits are the default trait's.
    #[serde(default = "default_trait_name")]
    pub trait_name: String,
}

fn default_trait_name() -> String {
    crate::session::DEFAULT_TRAIT.into()
}

/// A stored reading: the `NewMeasurement` plus where and when it landed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, sqlx::FromRow)]
pub struct StoredMeasurement {
    /// Storage order; strictly increasing within a field in commit order.
    pub seq: i64,
    /// The field version the batch holding this reading produced.
    pub version: i64,
    /// The reading as it was appended.
    #[serde(flatten)]
    #[sqlx(flatten)]
    pub reading: NewMeasurement,
    /// Server timestamp (RFC 3339 UTC).
    pub received_at: String,
}

/// What `append_measurements` did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AppendOutcome {
    /// The newly stored readings, in storage order (which is batch order).
    pub accepted: Vec<StoredMeasurement>,
    /// Readings skipped because their `measurement_id` was already stored (or repeated earlier
    /// in the same batch).
    pub duplicates: usize,
    /// The field version after the call (unchanged when nothing was accepted).
    pub version: i64,
}

/// A saved hyperparameter fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, sqlx::FromRow)]
pub struct StoredFit {
    /// The fit's id, assigned by the store, increasing in save order.
    pub id: i64,
    /// The field version this fit produced.
    pub version: i64,
    /// The fitted hyperparameters, JSON text owned by the caller.
    #[sqlx(rename = "hyperparameters")]
    pub hyperparameters_json: String,
    /// Log marginal likelihood the fit reached, as the caller reported it.
    pub log_marginal_likelihood: f64,
    /// RFC 3339 UTC timestamp of the save.
    pub created_at: String,
}

/// Declares [`Store`] from one list of its methods, `name(arguments) -> T;` (each returns
/// [`StoreFuture`]`<'a, T>`; the lifetime is passed in so the argument types can name it), and
/// implements it for the engine over both backends: each method boxes the engine's inherent
/// method of the same name (inherent methods win the lookup). Every signature is written once.
macro_rules! store_methods {
    ($lt:lifetime; $($(#[$doc:meta])* $name:ident($($arg:ident: $ty:ty),*) -> $out:ty;)*) => {
        /// The persistence interface, used as `Arc<dyn Store>`; `engine.rs` implements it once
        /// for both backends.
        pub trait Store: Send + Sync + 'static {
            /// `"sqlite"` or `"postgres"` (for logs and readiness output).
            fn backend(&self) -> &'static str;
            $($(#[$doc])* fn $name<$lt>(&$lt self, $($arg: $ty),*) -> StoreFuture<$lt, $out>;)*
        }
        store_methods!(@impl engine::Engine<sqlx::Sqlite>, $lt; $($name($($arg: $ty),*) -> $out;)*);
        store_methods!(@impl engine::Engine<sqlx::Postgres>, $lt; $($name($($arg: $ty),*) -> $out;)*);
    };
    (@impl $engine:ty, $lt:lifetime; $($name:ident($($arg:ident: $ty:ty),*) -> $out:ty;)*) => {
        impl Store for $engine {
            fn backend(&self) -> &'static str {
                self.dialect().name()
            }
            $(fn $name<$lt>(&$lt self, $($arg: $ty),*) -> StoreFuture<$lt, $out> {
                Box::pin(self.$name($($arg),*))
            })*
        }
    };
}

store_methods! { 'a;
    /// Insert a field at version 0. `Conflict` if the id is taken.
    create_field(new: NewField) -> StoredField;
    /// All fields, ordered by creation time then id.
    list_fields() -> Vec<FieldSummaryRow>;
    /// The field with this id and its counts; `None` if it does not exist.
    get_field(id: &'a str) -> Option<StoredField>;
    /// Delete a field and (cascade) its readings, fits and plans. `false` if it did not exist.
    delete_field(id: &'a str) -> bool;
    /// The field's current version alone (cheap staleness check); `None` if it does not exist.
    field_version(id: &'a str) -> Option<i64>;
    /// One transaction: lock the field (PostgreSQL: `SELECT ... FOR UPDATE`; SQLite:
    /// `BEGIN IMMEDIATE`), insert every reading whose `measurement_id` is new for the field,
    /// bump the version by 1 if anything was accepted, commit; only then return. The batch is
    /// validated first and stored whole or not at all. `NotFound` if the field does not exist.
    append_measurements(field_id: &'a str, batch: Vec<NewMeasurement>) -> AppendOutcome;
    /// Readings with `seq > after_seq` in storage order, at most `limit` (paging, replay,
    /// catch-up). `NotFound` if the field does not exist.
    measurements(field_id: &'a str, after_seq: i64, limit: i64) -> Vec<StoredMeasurement>;
    /// Record a fit, make it the field's hyperparameters and bump the version; returns the new
    /// version.
    save_fit(field_id: &'a str, hyperparameters_json: String, log_marginal_likelihood: f64) -> i64;
    /// The most recent fit, if any.
    last_fit(field_id: &'a str) -> Option<StoredFit>;
    /// Record a plan computed against `version` for robot `default` (does not bump the
    /// version); returns its id. [`Store::commit_plan`] with [`PlanClaim::default_robot`].
    save_plan(field_id: &'a str, plan: NewPlan) -> i64;
    /// One transaction with the field locked: unless a plan newer than `claim.after_plan`
    /// exists ([`StoreError::Stale`], nothing stored), supersede the robot's active plan on the
    /// field, store this one as active (expiring `claim.ttl_s` from now by the database's
    /// clock) with its observations, commit. Does not bump the field version.
    commit_plan(field_id: &'a str, plan: NewPlan, claim: PlanClaim) -> StoredPlan;
    /// The plan `plan_id` of field `field_id` (`None` when the field has no such plan);
    /// `NotFound` if the field does not exist.
    plan(field_id: &'a str, plan_id: i64) -> Option<StoredPlan>;
    /// One page of the field's plans ([`PlanQuery`]); `NotFound` if the field does not exist.
    plans(field_id: &'a str, query: PlanQuery) -> Vec<StoredPlan>;
    /// What a new plan for robot `robot_id` must respect, in one snapshot: the field's latest
    /// plan id and the other robots' active and latest plans ([`PlanSnapshot`]); `NotFound` if
    /// the field does not exist.
    plan_snapshot(field_id: &'a str, robot_id: &'a str) -> PlanSnapshot;
    /// Each robot's latest plan on the field (whatever its status), by robot id, without
    /// their observations; `NotFound` if the field does not exist.
    latest_plans(field_id: &'a str) -> Vec<StoredPlan>;
    /// Ends an active plan as `done` or `abandoned` (one transaction with the field locked);
    /// `NotFound` (entity `plan`) when the field has no such plan, [`StoreError::PlanNotActive`]
    /// when it is not active (nothing changes then).
    finish_plan(field_id: &'a str, plan_id: i64, status: PlanStatus) -> StoredPlan;
    /// The most recent plan, if any.
    last_plan(field_id: &'a str) -> Option<StoredPlan>;
    /// Readiness: a round trip to the database, and while the last write failed because the
    /// disk was full, a real probe write (`Full` until one commits).
    ping() -> ();
}

/// Pool limits for `open_with`.
#[derive(Clone, Debug, PartialEq)]
pub struct StoreOptions {
    /// Maximum pooled connections (SQLite file: readers; writes are serialised anyway).
    pub max_connections: u32,
    /// How long a query waits for a pooled connection before failing.
    pub acquire_timeout: Duration,
    /// SQLite only: how long a writer waits for another process's write lock.
    pub busy_timeout: Duration,
}

impl Default for StoreOptions {
    fn default() -> Self {
        Self {
            max_connections: 8,
            acquire_timeout: Duration::from_secs(5),
            busy_timeout: Duration::from_secs(5),
        }
    }
}

/// Open a store with default limits: `"postgres://..."` / `"postgresql://..."` for PostgreSQL;
/// `"sqlite://path"`, `"sqlite::memory:"`, `":memory:"` or a bare file path for SQLite (the
/// file is created if missing). Migrations are applied before this returns.
pub async fn open(database: &str) -> Result<Arc<dyn Store>, StoreError> {
    open_with(database, &StoreOptions::default()).await
}

/// `open` with explicit pool limits.
pub async fn open_with(
    database: &str,
    options: &StoreOptions,
) -> Result<Arc<dyn Store>, StoreError> {
    let database = database.trim();
    if database.is_empty() {
        return Err(StoreError::Config("empty database string".into()));
    }
    if options.max_connections == 0 {
        return Err(StoreError::Config(
            "max_connections must be at least 1".into(),
        ));
    }
    if database.starts_with("postgres://") || database.starts_with("postgresql://") {
        Ok(Arc::new(postgres::connect(database, options).await?))
    } else if database.contains("://") && !database.starts_with("sqlite://") {
        Err(StoreError::Config(format!(
            "unsupported database URL scheme in '{}': use sqlite://, postgres:// or a file path",
            database.split("://").next().unwrap_or_default()
        )))
    } else {
        Ok(Arc::new(sqlite::connect(database, options).await?))
    }
}

/// A fresh random id: 32 lowercase hex digits.
pub fn generate_id() -> String {
    format!("{:032x}", rand::random::<u128>())
}

fn check_id(what: &str, id: &str) -> Result<(), StoreError> {
    if is_label(id) {
        return Ok(());
    }
    Err(StoreError::Invalid(format!(
        "{what} must be 1 to {MAX_ID_LEN} characters without control characters, got {}",
        id.chars().count()
    )))
}

fn validate_new_field(new: &NewField) -> Result<(), StoreError> {
    if let Some(id) = &new.id {
        check_id("field id", id)?;
    }
    if new.plot_count < 0 {
        return Err(StoreError::Invalid(
            "plot_count must not be negative".into(),
        ));
    }
    Ok(())
}

/// Refuse a batch that cannot be stored whole, naming the first bad reading by position. The
/// rules are the readings' own ([`crate::fusion`]): the same the API and the session apply.
fn validate_batch(batch: &[NewMeasurement]) -> Result<(), StoreError> {
    for (i, m) in batch.iter().enumerate() {
        let labels = [
            (
                ReadingMember::MeasurementId,
                Some(m.measurement_id.as_str()),
            ),
            (ReadingMember::PlotId, Some(m.plot_id.as_str())),
            (ReadingMember::RobotId, m.robot_id.as_deref()),
            (ReadingMember::MeasuredAt, m.measured_at.as_deref()),
            (ReadingMember::Trait, Some(m.trait_name.as_str())),
        ];
        labels
            .into_iter()
            .filter_map(|(member, s)| s.map(|s| check_label(member, s)))
            .chain([check_measure(m.value, m.std)])
            .collect::<Result<(), _>>()
            .map_err(|e| StoreError::Invalid(format!("reading {i}: {e}")))?;
    }
    Ok(())
}

/// Rows per multi-row `INSERT` (11 parameters each; well under SQLite's 32,766 and PostgreSQL's
/// 65,535 bound parameters).
const INSERT_CHUNK: usize = 1000;

/// Pair a batch with the rows the database actually inserted (`measurement_id` -> (`seq`,
/// `received_at`)): the first occurrence of an inserted id is accepted, everything else is a
/// duplicate. Accepted readings come back in storage (`seq`) order.
fn split_outcome(
    batch: Vec<NewMeasurement>,
    version: i64,
    mut inserted: std::collections::HashMap<String, (i64, String)>,
) -> (Vec<StoredMeasurement>, usize) {
    let mut accepted = Vec::with_capacity(inserted.len());
    let mut duplicates = 0;
    for m in batch {
        match inserted.remove(&m.measurement_id) {
            Some((seq, received_at)) => accepted.push(StoredMeasurement {
                seq,
                version,
                reading: m,
                received_at,
            }),
            None => duplicates += 1,
        }
    }
    accepted.sort_by_key(|m| m.seq);
    (accepted, duplicates)
}

fn check_lml(log_marginal_likelihood: f64) -> Result<(), StoreError> {
    if log_marginal_likelihood.is_finite() {
        Ok(())
    } else {
        Err(StoreError::Invalid(format!(
            "log marginal likelihood {log_marginal_likelihood} is not finite"
        )))
    }
}

fn check_paging(after_seq: i64, limit: i64) -> Result<(), StoreError> {
    if limit < 0 {
        return Err(StoreError::Invalid(format!("limit {limit} is negative")));
    }
    if after_seq < 0 {
        return Err(StoreError::Invalid(format!(
            "after_seq {after_seq} is negative"
        )));
    }
    Ok(())
}

fn field_not_found(id: &str) -> StoreError {
    StoreError::NotFound {
        entity: "field",
        id: id.to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(id: &str) -> NewMeasurement {
        NewMeasurement {
            measurement_id: id.into(),
            plot_id: "p1".into(),
            kind: MeasurementKind::Static,
            value: 1.5,
            std: None,
            robot_id: None,
            measured_at: None,
            plan_id: None,
            trait_name: "value".into(),
        }
    }

    #[test]
    fn batch_validation_names_the_bad_reading() {
        assert!(validate_batch(&[reading("a"), reading("b")]).is_ok());
        let mut nan = reading("b");
        nan.value = f64::NAN;
        let err = validate_batch(&[reading("a"), nan])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("reading 1") && err.contains("not a finite number"),
            "{err}"
        );
        let mut std = reading("a");
        std.std = Some(0.0);
        assert!(matches!(
            validate_batch(&[std]),
            Err(StoreError::Invalid(_))
        ));
        assert!(matches!(
            validate_batch(&[reading("")]),
            Err(StoreError::Invalid(_))
        ));
    }

    #[test]
    fn generated_ids_are_hex_and_distinct() {
        let a = generate_id();
        let b = generate_id();
        assert_eq!(a.len(), 32);
        assert!(a.chars().all(|c| c.is_ascii_hexdigit()));
        assert_ne!(a, b);
    }

    #[tokio::test]
    async fn unknown_scheme_is_a_config_error() {
        let err = open("mysql://localhost/x").await.err().expect("must fail");
        assert!(matches!(err, StoreError::Config(_)), "{err}");
    }
}
