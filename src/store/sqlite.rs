//! The SQLite backend: one file in WAL mode with `synchronous = FULL` (an acknowledged write
//! survives a crash of the process or the machine), foreign keys on, a busy timeout, and a small
//! pool of reader connections. Writes are serialised in-process by a mutex and across processes
//! by `BEGIN IMMEDIATE`, so a field's versions never interleave.

use std::collections::HashMap;
use std::str::FromStr;

use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteRow,
    SqliteSynchronous,
};
use sqlx::{QueryBuilder, Row, Sqlite};
use tokio::sync::Mutex;

use super::fault::FullMark;
use super::{
    AppendOutcome, FieldSummaryRow, INSERT_CHUNK, NewField, NewMeasurement, Store, StoreError,
    StoreFuture, StoreOptions, StoredField, StoredFit, StoredMeasurement, StoredPlan, check_lml,
    check_paging, field_not_found, generate_id, split_outcome, validate_batch, validate_new_field,
};

/// A SQLite-backed store.
#[derive(Debug)]
pub struct SqliteStore {
    pool: SqlitePool,
    /// One writer at a time in this process (SQLite allows one anyway; waiting here is cheaper
    /// than spinning on SQLITE_BUSY).
    writer: Mutex<()>,
    /// Set while the last write failed because the disk was full.
    full: FullMark,
}

/// Bytes the readiness probe writes (enough to need fresh disk pages, not just a page already
/// allocated to the WAL).
const PROBE_BYTES: i64 = 256 * 1024;

/// `SELECT` of one field row with its counts (a macro so it can be `concat!`ed into `&'static str`).
macro_rules! select_field {
    () => {
        "SELECT id, name, config, hyperparameters, plot_count, version, created_at, \
         measurement_count, \
         (SELECT COUNT(*) FROM fits WHERE fits.field_id = fields.id) AS fit_count, \
         (SELECT COUNT(*) FROM plans WHERE plans.field_id = fields.id) AS plan_count \
         FROM fields WHERE id = ?"
    };
}

impl SqliteStore {
    /// Open (creating if missing) the database named by `database` — a bare path,
    /// `sqlite://path`, `sqlite::memory:` or `:memory:` — apply the migrations and check that it
    /// takes writes. Errors name the database and the cause.
    pub async fn connect(database: &str, options: &StoreOptions) -> Result<Self, StoreError> {
        let store = Self::open(database, options)
            .await
            .map_err(|e| diagnosed(e, database).at_open("SQLite", database))?;
        store
            .probe_write()
            .await
            .map_err(|e| e.at_open("SQLite", database))?;
        Ok(store)
    }

    async fn open(database: &str, options: &StoreOptions) -> Result<Self, StoreError> {
        let in_memory = database == ":memory:" || database.starts_with("sqlite::memory:");
        let connect = if in_memory {
            SqliteConnectOptions::from_str("sqlite::memory:")?
        } else if database.starts_with("sqlite:") {
            SqliteConnectOptions::from_str(database)?
        } else {
            SqliteConnectOptions::new().filename(database)
        };
        let connect = connect
            .create_if_missing(true)
            .journal_mode(if in_memory {
                SqliteJournalMode::Memory
            } else {
                SqliteJournalMode::Wal
            })
            .synchronous(SqliteSynchronous::Full)
            .foreign_keys(true)
            .busy_timeout(options.busy_timeout);
        let mut pool = SqlitePoolOptions::new().acquire_timeout(options.acquire_timeout);
        pool = if in_memory {
            // Every connection to :memory: is a new empty database: keep exactly one, forever.
            pool.max_connections(1)
                .min_connections(1)
                .idle_timeout(None)
                .max_lifetime(None)
        } else {
            pool.max_connections(options.max_connections)
        };
        let pool = pool.connect_with(connect).await?;
        super::migrate::sqlite().run(&pool).await?;
        Ok(Self {
            pool,
            writer: Mutex::new(()),
            full: FullMark::default(),
        })
    }

    async fn create(&self, new: NewField) -> Result<StoredField, StoreError> {
        validate_new_field(&new)?;
        let id = new.id.clone().unwrap_or_else(generate_id);
        let _writer = self.writer.lock().await;
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        let inserted = sqlx::query(
            "INSERT INTO fields (id, name, config, hyperparameters, plot_count) \
             VALUES (?, ?, ?, ?, ?) ON CONFLICT (id) DO NOTHING",
        )
        .bind(&id)
        .bind(&new.name)
        .bind(&new.config_json)
        .bind(&new.hyperparameters_json)
        .bind(new.plot_count)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if inserted == 0 {
            return Err(StoreError::Conflict(format!("field '{id}' already exists")));
        }
        let row = sqlx::query(select_field!())
            .bind(&id)
            .fetch_one(&mut *tx)
            .await?;
        tx.commit().await?;
        field_from_row(&row)
    }

    async fn list(&self) -> Result<Vec<FieldSummaryRow>, StoreError> {
        let rows = sqlx::query(
            "SELECT id, name, plot_count, version, created_at, measurement_count, \
             hyperparameters IS NOT NULL AS has_hyperparameters \
             FROM fields ORDER BY created_at, id",
        )
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(FieldSummaryRow {
                    id: r.try_get("id")?,
                    name: r.try_get("name")?,
                    plot_count: r.try_get("plot_count")?,
                    version: r.try_get("version")?,
                    created_at: r.try_get("created_at")?,
                    measurement_count: r.try_get("measurement_count")?,
                    has_hyperparameters: r.try_get("has_hyperparameters")?,
                })
            })
            .collect()
    }

    async fn get(&self, id: &str) -> Result<Option<StoredField>, StoreError> {
        let row = sqlx::query(select_field!())
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(field_from_row).transpose()
    }

    async fn delete(&self, id: &str) -> Result<bool, StoreError> {
        let _writer = self.writer.lock().await;
        let deleted = sqlx::query("DELETE FROM fields WHERE id = ?")
            .bind(id)
            .execute(&self.pool)
            .await?
            .rows_affected();
        Ok(deleted > 0)
    }

    async fn version(&self, id: &str) -> Result<Option<i64>, StoreError> {
        Ok(
            sqlx::query_scalar("SELECT version FROM fields WHERE id = ?")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?,
        )
    }

    async fn append(
        &self,
        field_id: &str,
        batch: Vec<NewMeasurement>,
    ) -> Result<AppendOutcome, StoreError> {
        validate_batch(&batch)?;
        let _writer = self.writer.lock().await;
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        let current: i64 = sqlx::query_scalar("SELECT version FROM fields WHERE id = ?")
            .bind(field_id)
            .fetch_optional(&mut *tx)
            .await?
            .ok_or_else(|| field_not_found(field_id))?;
        let version = current + 1;
        let mut inserted = HashMap::with_capacity(batch.len());
        for chunk in batch.chunks(INSERT_CHUNK) {
            let mut insert = QueryBuilder::<Sqlite>::new(
                "INSERT INTO measurements (field_id, measurement_id, plot_id, kind, value, std, \
                 robot_id, measured_at, version) ",
            );
            insert.push_values(chunk, |mut row, m| {
                row.push_bind(field_id)
                    .push_bind(m.measurement_id.clone())
                    .push_bind(m.plot_id.clone())
                    .push_bind(m.kind.clone())
                    .push_bind(m.value)
                    .push_bind(m.std)
                    .push_bind(m.robot_id.clone())
                    .push_bind(m.measured_at.clone())
                    .push_bind(version);
            });
            insert.push(" ON CONFLICT (field_id, measurement_id) DO NOTHING ");
            insert.push("RETURNING measurement_id, seq, received_at");
            for row in insert.build().fetch_all(&mut *tx).await? {
                inserted.insert(
                    row.try_get::<String, _>("measurement_id")?,
                    (row.try_get("seq")?, row.try_get("received_at")?),
                );
            }
        }
        let (accepted, duplicates) = split_outcome(batch, version, inserted);
        if accepted.is_empty() {
            tx.rollback().await?;
            return Ok(AppendOutcome {
                accepted,
                duplicates,
                version: current,
            });
        }
        sqlx::query(
            "UPDATE fields SET version = ?, measurement_count = measurement_count + ? WHERE id = ?",
        )
        .bind(version)
        .bind(accepted.len() as i64)
        .bind(field_id)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(AppendOutcome {
            accepted,
            duplicates,
            version,
        })
    }

    async fn page(
        &self,
        field_id: &str,
        after_seq: i64,
        limit: i64,
    ) -> Result<Vec<StoredMeasurement>, StoreError> {
        check_paging(after_seq, limit)?;
        // One read transaction so the existence check and the page see the same snapshot.
        let mut tx = self.pool.begin().await?;
        let exists: Option<i64> = sqlx::query_scalar("SELECT 1 FROM fields WHERE id = ?")
            .bind(field_id)
            .fetch_optional(&mut *tx)
            .await?;
        if exists.is_none() {
            return Err(field_not_found(field_id));
        }
        let rows = sqlx::query(
            "SELECT seq, version, measurement_id, plot_id, kind, value, std, robot_id, \
             measured_at, received_at FROM measurements \
             WHERE field_id = ? AND seq > ? ORDER BY seq LIMIT ?",
        )
        .bind(field_id)
        .bind(after_seq)
        .bind(limit)
        .fetch_all(&mut *tx)
        .await?;
        tx.commit().await?;
        rows.iter().map(measurement_from_row).collect()
    }

    async fn fit(
        &self,
        field_id: &str,
        hyperparameters_json: String,
        log_marginal_likelihood: f64,
    ) -> Result<i64, StoreError> {
        check_lml(log_marginal_likelihood)?;
        let _writer = self.writer.lock().await;
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        let version: i64 = sqlx::query_scalar(
            "UPDATE fields SET version = version + 1, hyperparameters = ? WHERE id = ? \
             RETURNING version",
        )
        .bind(&hyperparameters_json)
        .bind(field_id)
        .fetch_optional(&mut *tx)
        .await?
        .ok_or_else(|| field_not_found(field_id))?;
        sqlx::query(
            "INSERT INTO fits (field_id, version, hyperparameters, log_marginal_likelihood) \
             VALUES (?, ?, ?, ?)",
        )
        .bind(field_id)
        .bind(version)
        .bind(&hyperparameters_json)
        .bind(log_marginal_likelihood)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(version)
    }

    async fn latest_fit(&self, field_id: &str) -> Result<Option<StoredFit>, StoreError> {
        let row = sqlx::query(
            "SELECT id, version, hyperparameters, log_marginal_likelihood, created_at \
             FROM fits WHERE field_id = ? ORDER BY id DESC LIMIT 1",
        )
        .bind(field_id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(fit_from_row).transpose()
    }

    async fn plan(
        &self,
        field_id: &str,
        version: i64,
        request_json: String,
        response_json: String,
    ) -> Result<i64, StoreError> {
        let _writer = self.writer.lock().await;
        let mut tx = self.pool.begin_with("BEGIN IMMEDIATE").await?;
        let exists: Option<i64> = sqlx::query_scalar("SELECT 1 FROM fields WHERE id = ?")
            .bind(field_id)
            .fetch_optional(&mut *tx)
            .await?;
        if exists.is_none() {
            return Err(field_not_found(field_id));
        }
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO plans (field_id, version, request, response) VALUES (?, ?, ?, ?) \
             RETURNING id",
        )
        .bind(field_id)
        .bind(version)
        .bind(&request_json)
        .bind(&response_json)
        .fetch_one(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(id)
    }

    async fn latest_plan(&self, field_id: &str) -> Result<Option<StoredPlan>, StoreError> {
        let row = sqlx::query(
            "SELECT id, field_id, version, request, response, created_at \
             FROM plans WHERE field_id = ? ORDER BY id DESC LIMIT 1",
        )
        .bind(field_id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(plan_from_row).transpose()
    }

    async fn round_trip(&self) -> Result<(), StoreError> {
        let one: i64 = sqlx::query_scalar("SELECT 1").fetch_one(&self.pool).await?;
        debug_assert_eq!(one, 1);
        Ok(())
    }

    /// Rewrites the probe row (one committed write of [`PROBE_BYTES`]).
    async fn probe_write(&self) -> Result<(), StoreError> {
        let _writer = self.writer.lock().await;
        sqlx::query(
            "INSERT INTO store_probe (id, payload, written_at) \
             VALUES (1, zeroblob(?), strftime('%Y-%m-%dT%H:%M:%fZ', 'now')) \
             ON CONFLICT (id) DO UPDATE SET payload = excluded.payload, \
             written_at = excluded.written_at",
        )
        .bind(PROBE_BYTES)
        .execute(&self.pool)
        .await?;
        Ok(())
    }
}

/// Adds what the operating system says about `database`'s file to an opening error (SQLite
/// itself only says "unable to open database file").
fn diagnosed(err: StoreError, database: &str) -> StoreError {
    let StoreError::Unavailable(reason) = err else {
        return err;
    };
    let path = database.strip_prefix("sqlite://").unwrap_or(database);
    let path = std::path::Path::new(path.split('?').next().unwrap_or(path));
    let os = if path.exists() {
        std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .err()
            .map(|e| format!("the file cannot be opened for writing: {e}"))
    } else {
        match path.parent() {
            Some(dir) if !dir.as_os_str().is_empty() && !dir.is_dir() => {
                Some(format!("the directory {} does not exist", dir.display()))
            }
            _ => None,
        }
    };
    StoreError::Unavailable(match os {
        Some(os) => format!("{reason}; {os}"),
        None => reason,
    })
}

super::rows::row_decoders!(SqliteRow);
super::rows::forward_store!(SqliteStore, "sqlite");

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn file_connections_are_durable_wal_with_foreign_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pragmas.db");
        let store = SqliteStore::connect(path.to_str().unwrap(), &StoreOptions::default())
            .await
            .unwrap();
        let mut conn = store.pool.acquire().await.unwrap();
        let journal: String = sqlx::query_scalar("PRAGMA journal_mode")
            .fetch_one(&mut *conn)
            .await
            .unwrap();
        let synchronous: i64 = sqlx::query_scalar("PRAGMA synchronous")
            .fetch_one(&mut *conn)
            .await
            .unwrap();
        let foreign_keys: i64 = sqlx::query_scalar("PRAGMA foreign_keys")
            .fetch_one(&mut *conn)
            .await
            .unwrap();
        let busy: i64 = sqlx::query_scalar("PRAGMA busy_timeout")
            .fetch_one(&mut *conn)
            .await
            .unwrap();
        assert_eq!(journal, "wal");
        assert_eq!(synchronous, 2, "synchronous = FULL");
        assert_eq!(foreign_keys, 1);
        assert_eq!(busy, 5000);
    }
}
