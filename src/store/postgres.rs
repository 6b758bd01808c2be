//! The PostgreSQL backend, for deployments with several service instances. Every write to a field
//! runs in one transaction that first takes the field's row lock (`SELECT ... FOR UPDATE`), so
//! versions are strictly increasing with no gaps or repeats whichever instance writes; readings
//! are inserted idempotently (`ON CONFLICT (field_id, measurement_id) DO NOTHING`).

use std::collections::HashMap;
use std::str::FromStr;

use sqlx::postgres::{PgConnectOptions, PgPool, PgPoolOptions, PgRow};
use sqlx::{Postgres, QueryBuilder, Row};

use super::fault::FullMark;
use super::{
    AppendOutcome, FieldSummaryRow, INSERT_CHUNK, NewField, NewMeasurement, Store, StoreError,
    StoreFuture, StoreOptions, StoredField, StoredFit, StoredMeasurement, StoredPlan, check_lml,
    check_paging, field_not_found, generate_id, split_outcome, validate_batch, validate_new_field,
};

/// A PostgreSQL-backed store.
#[derive(Debug)]
pub struct PgStore {
    pool: PgPool,
    /// Set while the last write failed because the disk was full.
    full: FullMark,
}

/// Bytes the readiness probe writes.
const PROBE_BYTES: i32 = 256 * 1024;

/// A timestamptz column rendered as RFC 3339 UTC text with milliseconds (same as SQLite's).
macro_rules! utc {
    ($col:literal) => {
        concat!(
            "to_char(",
            $col,
            " AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"')"
        )
    };
}

/// `SELECT` of one field row with its counts.
const SELECT_FIELD: &str = concat!(
    "SELECT id, name, config, hyperparameters, plot_count, version, ",
    utc!("created_at"),
    " AS created_at, measurement_count, \
     (SELECT COUNT(*) FROM fits WHERE fits.field_id = fields.id) AS fit_count, \
     (SELECT COUNT(*) FROM plans WHERE plans.field_id = fields.id) AS plan_count \
     FROM fields WHERE id = $1"
);

impl PgStore {
    /// Connect to `url` (`postgres://...`) with the given pool limits and apply the migrations
    /// (under sqlx's advisory lock, so concurrent starts are safe).
    /// Errors name the server and database (never the password) and the cause.
    pub async fn connect(url: &str, options: &StoreOptions) -> Result<Self, StoreError> {
        let connect = PgConnectOptions::from_str(url)
            .map_err(|e| StoreError::Config(format!("the PostgreSQL URL does not parse: {e}")))?;
        let target = format!(
            "{}@{}:{}/{}",
            connect.get_username(),
            connect.get_host(),
            connect.get_port(),
            connect.get_database().unwrap_or("postgres")
        );
        let store = Self::open(connect, options)
            .await
            .map_err(|e| e.at_open("PostgreSQL", &target))?;
        store
            .probe_write()
            .await
            .map_err(|e| e.at_open("PostgreSQL", &target))?;
        Ok(store)
    }

    async fn open(connect: PgConnectOptions, options: &StoreOptions) -> Result<Self, StoreError> {
        let pool = PgPoolOptions::new()
            .max_connections(options.max_connections)
            .acquire_timeout(options.acquire_timeout)
            .connect_with(connect)
            .await?;
        super::migrate::postgres().run(&pool).await?;
        Ok(Self {
            pool,
            full: FullMark::default(),
        })
    }

    async fn create(&self, new: NewField) -> Result<StoredField, StoreError> {
        validate_new_field(&new)?;
        let id = new.id.clone().unwrap_or_else(generate_id);
        let mut tx = self.pool.begin().await?;
        let inserted = sqlx::query(
            "INSERT INTO fields (id, name, config, hyperparameters, plot_count) \
             VALUES ($1, $2, $3, $4, $5) ON CONFLICT (id) DO NOTHING",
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
        let row = sqlx::query(SELECT_FIELD)
            .bind(&id)
            .fetch_one(&mut *tx)
            .await?;
        tx.commit().await?;
        field_from_row(&row)
    }

    async fn list(&self) -> Result<Vec<FieldSummaryRow>, StoreError> {
        let rows = sqlx::query(concat!(
            "SELECT id, name, plot_count, version, ",
            utc!("created_at"),
            " AS created_at, measurement_count, \
             hyperparameters IS NOT NULL AS has_hyperparameters \
             FROM fields ORDER BY fields.created_at, id"
        ))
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
        let row = sqlx::query(SELECT_FIELD)
            .bind(id)
            .fetch_optional(&self.pool)
            .await?;
        row.as_ref().map(field_from_row).transpose()
    }

    async fn delete(&self, id: &str) -> Result<bool, StoreError> {
        let deleted = sqlx::query("DELETE FROM fields WHERE id = $1")
            .bind(id)
            .execute(&self.pool)
            .await?
            .rows_affected();
        Ok(deleted > 0)
    }

    async fn version(&self, id: &str) -> Result<Option<i64>, StoreError> {
        Ok(
            sqlx::query_scalar("SELECT version FROM fields WHERE id = $1")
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
        let mut tx = self.pool.begin().await?;
        let current: i64 =
            sqlx::query_scalar("SELECT version FROM fields WHERE id = $1 FOR UPDATE")
                .bind(field_id)
                .fetch_optional(&mut *tx)
                .await?
                .ok_or_else(|| field_not_found(field_id))?;
        let version = current + 1;
        let mut inserted = HashMap::with_capacity(batch.len());
        for chunk in batch.chunks(INSERT_CHUNK) {
            let mut insert = QueryBuilder::<Postgres>::new(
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
            insert.push(concat!(
                "RETURNING measurement_id, seq, ",
                utc!("received_at"),
                " AS received_at"
            ));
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
            "UPDATE fields SET version = $1, measurement_count = measurement_count + $2 \
             WHERE id = $3",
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
        // REPEATABLE READ: the existence check and the page see the same snapshot.
        let mut tx = self
            .pool
            .begin_with("BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY")
            .await?;
        let exists: Option<i32> = sqlx::query_scalar("SELECT 1 FROM fields WHERE id = $1")
            .bind(field_id)
            .fetch_optional(&mut *tx)
            .await?;
        if exists.is_none() {
            return Err(field_not_found(field_id));
        }
        let rows = sqlx::query(concat!(
            "SELECT seq, version, measurement_id, plot_id, kind, value, std, robot_id, \
             measured_at, ",
            utc!("received_at"),
            " AS received_at FROM measurements \
             WHERE field_id = $1 AND seq > $2 ORDER BY seq LIMIT $3"
        ))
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
        let mut tx = self.pool.begin().await?;
        // The UPDATE takes the same row lock as `append`, so versions stay gap-free.
        let version: i64 = sqlx::query_scalar(
            "UPDATE fields SET version = version + 1, hyperparameters = $1 WHERE id = $2 \
             RETURNING version",
        )
        .bind(&hyperparameters_json)
        .bind(field_id)
        .fetch_optional(&mut *tx)
        .await?
        .ok_or_else(|| field_not_found(field_id))?;
        sqlx::query(
            "INSERT INTO fits (field_id, version, hyperparameters, log_marginal_likelihood) \
             VALUES ($1, $2, $3, $4)",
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
        let row = sqlx::query(concat!(
            "SELECT id, version, hyperparameters, log_marginal_likelihood, ",
            utc!("created_at"),
            " AS created_at FROM fits WHERE field_id = $1 ORDER BY id DESC LIMIT 1"
        ))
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
        let mut tx = self.pool.begin().await?;
        // FOR SHARE: the field cannot be deleted under us, other plans need not wait.
        let exists: Option<i32> =
            sqlx::query_scalar("SELECT 1 FROM fields WHERE id = $1 FOR SHARE")
                .bind(field_id)
                .fetch_optional(&mut *tx)
                .await?;
        if exists.is_none() {
            return Err(field_not_found(field_id));
        }
        let id: i64 = sqlx::query_scalar(
            "INSERT INTO plans (field_id, version, request, response) VALUES ($1, $2, $3, $4) \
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
        let row = sqlx::query(concat!(
            "SELECT id, field_id, version, request, response, ",
            utc!("created_at"),
            " AS created_at FROM plans WHERE field_id = $1 ORDER BY id DESC LIMIT 1"
        ))
        .bind(field_id)
        .fetch_optional(&self.pool)
        .await?;
        row.as_ref().map(plan_from_row).transpose()
    }

    async fn round_trip(&self) -> Result<(), StoreError> {
        let _: i32 = sqlx::query_scalar("SELECT 1").fetch_one(&self.pool).await?;
        Ok(())
    }

    /// Rewrites the probe row (one committed write of [`PROBE_BYTES`]).
    async fn probe_write(&self) -> Result<(), StoreError> {
        sqlx::query(
            "INSERT INTO store_probe (id, payload, written_at) \
             VALUES (1, decode(repeat('00', $1), 'hex'), now()) \
             ON CONFLICT (id) DO UPDATE SET payload = excluded.payload, \
             written_at = excluded.written_at",
        )
        .bind(PROBE_BYTES)
        .execute(&self.pool)
        .await?;
        Ok(())
    }
}

super::rows::row_decoders!(PgRow);
super::rows::forward_store!(PgStore, "postgres");
