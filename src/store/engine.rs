//! The store's one implementation, generic over the sqlx driver: every operation's transaction,
//! statements (from [`sql`](super::sql)) and row decoding are written here once and run on
//! SQLite and PostgreSQL alike. What differs between the two is the [`Dialect`]: the SQL details
//! and whether writers queue on an in-process mutex (SQLite) or on the field's row lock
//! (PostgreSQL). Every write is one transaction, acknowledged only after it commits, and passes
//! through the disk-full mark that readiness reports.

use std::collections::HashMap;

use sqlx::{
    ColumnIndex, Database, Decode, Encode, Executor, FromRow, IntoArguments, Pool, QueryBuilder,
    Row, Transaction, Type,
};
use tokio::sync::{Mutex, MutexGuard};

use super::fault::FullMark;
use super::sql::{Dialect, Statements};
use super::{
    AppendOutcome, DEFAULT_ROBOT, FieldSummaryRow, INSERT_CHUNK, NewField, NewMeasurement, NewPlan,
    PlanClaim, PlanObservationRow, PlanQuery, PlanSnapshot, PlanStatus, StoreError, StoredField,
    StoredFit, StoredMeasurement, StoredPlan, check_claim, check_lml, check_paging,
    field_not_found, generate_id, plan_not_found, split_outcome, validate_batch,
    validate_new_field,
};

/// Bytes the readiness probe writes (enough to need fresh disk pages, not just a page already
/// allocated to the WAL).
const PROBE_BYTES: i32 = 256 * 1024;

/// A pool of one backend with that backend's statements.
/// A write transaction with a field's row locked ([`Engine::lock_for_write`]).
struct WriteLock<'e, DB: Database> {
    /// The in-process writer queue's turn (SQLite), held until the transaction ends.
    _writer: Option<MutexGuard<'e, ()>>,
    tx: Transaction<'static, DB>,
    /// The field's version as locked.
    version: i64,
    /// Whether any of the field's plans is marked active (expired ones included).
    has_active_plans: bool,
}

#[derive(Debug)]
pub(super) struct Engine<DB: Database> {
    pub(super) pool: Pool<DB>,
    dialect: Dialect,
    sql: &'static Statements,
    /// One writer at a time in this process, where the dialect wants it.
    writer: Option<Mutex<()>>,
    /// Set while the last write failed because the disk was full.
    full: FullMark,
}

impl<DB> Engine<DB>
where
    DB: Database,
    DB::Arguments: IntoArguments<DB>,
    for<'c> &'c mut DB::Connection: Executor<'c, Database = DB>,
    usize: ColumnIndex<DB::Row>,
    for<'a> &'a str: ColumnIndex<DB::Row> + Encode<'a, DB> + Decode<'a, DB> + Type<DB>,
    for<'a> Option<&'a str>: Encode<'a, DB>,
    for<'a> String: Decode<'a, DB> + Type<DB>,
    for<'a> i64: Encode<'a, DB> + Decode<'a, DB> + Type<DB>,
    for<'a> Option<i64>: Encode<'a, DB>,
    for<'a> f64: Encode<'a, DB> + Decode<'a, DB> + Type<DB>,
    for<'a> Option<f64>: Encode<'a, DB>,
    for<'a> i32: Encode<'a, DB> + Type<DB>,
    for<'a> bool: Decode<'a, DB> + Type<DB>,
{
    /// The store over `pool`, which the caller has migrated.
    pub(super) fn new(pool: Pool<DB>, dialect: Dialect) -> Self {
        Self {
            pool,
            dialect,
            sql: dialect.statements(),
            writer: dialect.serialises_writers().then(|| Mutex::new(())),
            full: FullMark::default(),
        }
    }

    /// The SQL this engine speaks.
    pub(super) fn dialect(&self) -> Dialect {
        self.dialect
    }

    /// Waits for this process's other writers, where the dialect serialises them.
    async fn writer(&self) -> Option<MutexGuard<'_, ()>> {
        match &self.writer {
            Some(mutex) => Some(mutex.lock().await),
            None => None,
        }
    }

    async fn begin(
        &self,
        opening: Option<&'static str>,
    ) -> Result<Transaction<'static, DB>, StoreError> {
        Ok(match opening {
            Some(statement) => self.pool.begin_with(statement).await?,
            None => self.pool.begin().await?,
        })
    }

    /// A write transaction holding field `field_id`'s row lock (after the in-process writer
    /// queue where the backend has one; keep the guard until the commit) and what the lock read;
    /// `NotFound` when there is no such field.
    async fn lock_for_write(&self, field_id: &str) -> Result<WriteLock<'_, DB>, StoreError> {
        let writer = self.writer().await;
        let mut tx = self.begin(self.dialect.begin_write()).await?;
        let version: i64 = sqlx::query_scalar(self.sql.lock_field.as_str())
            .bind(field_id)
            .fetch_optional(&mut *tx)
            .await?
            .ok_or_else(|| field_not_found(field_id))?;
        let has_active_plans: bool = sqlx::query_scalar(self.sql.active_plans_exist.as_str())
            .bind(field_id)
            .fetch_one(&mut *tx)
            .await?;
        Ok(WriteLock {
            _writer: writer,
            tx,
            version,
            has_active_plans,
        })
    }

    pub(super) async fn create_field(&self, new: NewField) -> Result<StoredField, StoreError> {
        self.full.track(self.insert_field(new).await)
    }

    async fn insert_field(&self, new: NewField) -> Result<StoredField, StoreError> {
        validate_new_field(&new)?;
        let id = new.id.clone().unwrap_or_else(generate_id);
        let _writer = self.writer().await;
        let mut tx = self.begin(self.dialect.begin_write()).await?;
        let inserted = sqlx::query(self.sql.insert_field.as_str())
            .bind(id.as_str())
            .bind(new.name.as_str())
            .bind(new.config_json.as_str())
            .bind(new.config_format)
            .bind(new.hyperparameters_json.as_deref())
            .bind(new.plot_count)
            .fetch_optional(&mut *tx)
            .await?;
        if inserted.is_none() {
            return Err(StoreError::Conflict(format!("field '{id}' already exists")));
        }
        let field = sqlx::query_as(self.sql.select_field.as_str())
            .bind(id.as_str())
            .fetch_one(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(field)
    }

    pub(super) async fn list_fields(&self) -> Result<Vec<FieldSummaryRow>, StoreError> {
        Ok(sqlx::query_as(self.sql.list_fields.as_str())
            .fetch_all(&self.pool)
            .await?)
    }

    pub(super) async fn get_field(&self, id: &str) -> Result<Option<StoredField>, StoreError> {
        Ok(sqlx::query_as(self.sql.select_field.as_str())
            .bind(id)
            .fetch_optional(&self.pool)
            .await?)
    }

    pub(super) async fn delete_field(&self, id: &str) -> Result<bool, StoreError> {
        let _writer = self.writer().await;
        let deleted = sqlx::query(self.sql.delete_field.as_str())
            .bind(id)
            .fetch_optional(&self.pool)
            .await;
        Ok(self
            .full
            .track(deleted.map_err(StoreError::from))?
            .is_some())
    }

    pub(super) async fn field_version(&self, id: &str) -> Result<Option<i64>, StoreError> {
        Ok(sqlx::query_scalar(self.sql.field_version.as_str())
            .bind(id)
            .fetch_optional(&self.pool)
            .await?)
    }

    pub(super) async fn append_measurements(
        &self,
        field_id: &str,
        batch: Vec<NewMeasurement>,
    ) -> Result<AppendOutcome, StoreError> {
        self.full.track(self.insert_readings(field_id, batch).await)
    }

    async fn insert_readings(
        &self,
        field_id: &str,
        batch: Vec<NewMeasurement>,
    ) -> Result<AppendOutcome, StoreError> {
        validate_batch(&batch)?;
        let WriteLock {
            _writer,
            mut tx,
            version: current,
            has_active_plans,
        } = self.lock_for_write(field_id).await?;
        let version = current + 1;
        let mut inserted = HashMap::with_capacity(batch.len());
        for chunk in batch.chunks(INSERT_CHUNK) {
            let mut insert = QueryBuilder::<DB>::new(self.sql.insert_readings.as_str());
            insert.push_values(chunk, |mut row, m| {
                row.push_bind(field_id)
                    .push_bind(m.measurement_id.as_str())
                    .push_bind(m.plot_id.as_str())
                    .push_bind(m.kind.as_str())
                    .push_bind(m.value)
                    .push_bind(m.std)
                    .push_bind(m.robot_id.as_deref())
                    .push_bind(m.measured_at.as_deref())
                    .push_bind(version)
                    .push_bind(m.plan_id)
                    .push_bind(m.trait_name.as_str());
            });
            insert.push(self.sql.insert_readings_tail.as_str());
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
        if has_active_plans {
            self.measure_pending(&mut tx, field_id, &accepted).await?;
        }
        sqlx::query(self.sql.count_readings.as_str())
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

    pub(super) async fn measurements(
        &self,
        field_id: &str,
        after_seq: i64,
        limit: i64,
    ) -> Result<Vec<StoredMeasurement>, StoreError> {
        check_paging(after_seq, limit)?;
        // One snapshot: the existence check and the page agree.
        let mut tx = self.field_snapshot(field_id).await?;
        let page = sqlx::query_as(self.sql.page_readings.as_str())
            .bind(field_id)
            .bind(after_seq)
            .bind(limit)
            .fetch_all(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(page)
    }

    pub(super) async fn save_fit(
        &self,
        field_id: &str,
        hyperparameters_json: String,
        log_marginal_likelihood: f64,
    ) -> Result<i64, StoreError> {
        let saved = self
            .insert_fit(field_id, &hyperparameters_json, log_marginal_likelihood)
            .await;
        self.full.track(saved)
    }

    async fn insert_fit(
        &self,
        field_id: &str,
        hyperparameters_json: &str,
        log_marginal_likelihood: f64,
    ) -> Result<i64, StoreError> {
        check_lml(log_marginal_likelihood)?;
        let _writer = self.writer().await;
        let mut tx = self.begin(self.dialect.begin_write()).await?;
        // The UPDATE takes the field's write lock as `append` does, so versions stay gap-free.
        let version: i64 = sqlx::query_scalar(self.sql.bump_for_fit.as_str())
            .bind(hyperparameters_json)
            .bind(field_id)
            .fetch_optional(&mut *tx)
            .await?
            .ok_or_else(|| field_not_found(field_id))?;
        sqlx::query(self.sql.insert_fit.as_str())
            .bind(field_id)
            .bind(version)
            .bind(hyperparameters_json)
            .bind(log_marginal_likelihood)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(version)
    }

    pub(super) async fn last_fit(&self, field_id: &str) -> Result<Option<StoredFit>, StoreError> {
        Ok(sqlx::query_as(self.sql.last_fit.as_str())
            .bind(field_id)
            .fetch_optional(&self.pool)
            .await?)
    }

    /// Marks the pending observations of the field's active plans that the `accepted`
    /// readings measure (same plot and kind, from the plan's robot or naming the plan), and
    /// ends the plans left with nothing pending as done. Runs in the ingest's transaction.
    async fn measure_pending(
        &self,
        conn: &mut DB::Connection,
        field_id: &str,
        accepted: &[StoredMeasurement],
    ) -> Result<(), StoreError> {
        let pending = sqlx::query(self.sql.pending_observations.as_str())
            .bind(field_id)
            .fetch_all(&mut *conn)
            .await?;
        if pending.is_empty() {
            return Ok(());
        }
        let mut by_plot: HashMap<(&str, &str), Vec<&StoredMeasurement>> = HashMap::new();
        for m in accepted {
            by_plot
                .entry((m.reading.plot_id.as_str(), m.reading.kind.as_str()))
                .or_default()
                .push(m);
        }
        let mut touched = std::collections::BTreeSet::new();
        for row in &pending {
            let plan: i64 = row.try_get("plan_id")?;
            let robot: &str = row.try_get("robot_id")?;
            let key = (row.try_get::<&str, _>("plot_id")?, row.try_get("kind")?);
            let Some(hit) = by_plot.get(&key).and_then(|readings| {
                readings.iter().find(|m| {
                    m.reading.plan_id == Some(plan)
                        || m.reading.robot_id.as_deref().unwrap_or(DEFAULT_ROBOT) == robot
                })
            }) else {
                continue;
            };
            sqlx::query(self.sql.mark_measured.as_str())
                .bind(hit.seq)
                .bind(plan)
                .bind(row.try_get::<i64, _>("position")?)
                .execute(&mut *conn)
                .await?;
            touched.insert(plan);
        }
        for plan in touched {
            sqlx::query(self.sql.finish_measured.as_str())
                .bind(plan)
                .execute(&mut *conn)
                .await?;
        }
        Ok(())
    }

    pub(super) async fn save_plan(&self, field_id: &str, plan: NewPlan) -> Result<i64, StoreError> {
        let claim = PlanClaim::default_robot();
        Ok(self.commit_plan(field_id, plan, claim).await?.id)
    }

    pub(super) async fn commit_plan(
        &self,
        field_id: &str,
        plan: NewPlan,
        claim: PlanClaim,
    ) -> Result<StoredPlan, StoreError> {
        let saved = self.insert_plan(field_id, &plan, &claim).await;
        self.full.track(saved)
    }

    async fn insert_plan(
        &self,
        field_id: &str,
        plan: &NewPlan,
        claim: &PlanClaim,
    ) -> Result<StoredPlan, StoreError> {
        check_claim(claim)?;
        let conditioned_on = serde_json::to_string(&claim.conditioned_on)
            .map_err(|e| StoreError::Invalid(e.to_string()))?;
        // The field's row lock orders the plan commits of a field, on every instance.
        let WriteLock {
            _writer, mut tx, ..
        } = self.lock_for_write(field_id).await?;
        let latest: i64 = sqlx::query_scalar(self.sql.latest_plan.as_str())
            .bind(field_id)
            .fetch_one(&mut *tx)
            .await?;
        if claim.after_plan.is_some_and(|after| after != latest) {
            tx.rollback().await?;
            return Err(StoreError::Stale { latest });
        }
        sqlx::query(self.sql.supersede_plans.as_str())
            .bind(field_id)
            .bind(claim.robot_id.as_str())
            .execute(&mut *tx)
            .await?;
        let row = sqlx::query(self.sql.insert_plan.as_str())
            .bind(field_id)
            .bind(plan.version)
            .bind(plan.request_json.as_str())
            .bind(plan.response_json.as_str())
            .bind(claim.robot_id.as_str())
            .bind(claim.ttl_s)
            .bind(conditioned_on.as_str())
            .fetch_one(&mut *tx)
            .await?;
        let mut stored = Self::plan_from_row(&row)?;
        let id = stored.id;
        let rows: Vec<(i64, &(String, super::MeasurementKind))> =
            (0i64..).zip(claim.observations.iter()).collect();
        for chunk in rows.chunks(INSERT_CHUNK) {
            let mut insert = QueryBuilder::<DB>::new(self.sql.insert_plan_observations.as_str());
            insert.push_values(chunk, |mut row, (position, (plot, kind))| {
                row.push_bind(id)
                    .push_bind(*position)
                    .push_bind(plot.as_str())
                    .push_bind(kind.as_str());
            });
            insert.build().execute(&mut *tx).await?;
        }
        tx.commit().await?;
        // What a read of the plan would return: its observations as inserted, all pending.
        stored.observations = claim
            .observations
            .iter()
            .map(|(plot_id, kind)| PlanObservationRow {
                plot_id: plot_id.clone(),
                kind: *kind,
                measured_seq: None,
            })
            .collect();
        Ok(stored)
    }

    /// The plan `id` of `field_id` with its observations, read on `conn`.
    async fn plan_in(
        &self,
        conn: &mut DB::Connection,
        field_id: &str,
        id: i64,
    ) -> Result<Option<StoredPlan>, StoreError> {
        let row = sqlx::query(self.sql.select_plan.as_str())
            .bind(field_id)
            .bind(id)
            .fetch_optional(&mut *conn)
            .await?;
        match row {
            Some(row) => Ok(Some(self.with_observations(conn, &row).await?)),
            None => Ok(None),
        }
    }

    /// A plan row and its observations.
    async fn with_observations(
        &self,
        conn: &mut DB::Connection,
        row: &DB::Row,
    ) -> Result<StoredPlan, StoreError> {
        let mut plan = Self::plan_from_row(row)?;
        plan.observations = sqlx::query_as(self.sql.plan_observations.as_str())
            .bind(plan.id)
            .fetch_all(&mut *conn)
            .await?;
        Ok(plan)
    }

    /// Opens a snapshot in which the field exists (`NotFound` otherwise).
    async fn field_snapshot(&self, field_id: &str) -> Result<Transaction<'static, DB>, StoreError> {
        let mut tx = self.begin(self.dialect.begin_snapshot()).await?;
        let exists = sqlx::query(self.sql.field_exists.as_str())
            .bind(field_id)
            .fetch_optional(&mut *tx)
            .await?;
        if exists.is_none() {
            return Err(field_not_found(field_id));
        }
        Ok(tx)
    }

    pub(super) async fn plan(
        &self,
        field_id: &str,
        plan_id: i64,
    ) -> Result<Option<StoredPlan>, StoreError> {
        let mut tx = self.field_snapshot(field_id).await?;
        let plan = self.plan_in(&mut tx, field_id, plan_id).await?;
        tx.commit().await?;
        Ok(plan)
    }

    pub(super) async fn plans(
        &self,
        field_id: &str,
        query: PlanQuery,
    ) -> Result<Vec<StoredPlan>, StoreError> {
        check_paging(query.after_id, query.limit)?;
        let mut tx = self.field_snapshot(field_id).await?;
        let rows = sqlx::query(self.sql.page_plans.as_str())
            .bind(field_id)
            .bind(query.after_id)
            .bind(i64::from(query.active_only))
            .bind(query.robot_id.as_deref())
            .bind(query.limit)
            .fetch_all(&mut *tx)
            .await?;
        let mut plans = Vec::with_capacity(rows.len());
        for row in &rows {
            plans.push(self.with_observations(&mut tx, row).await?);
        }
        tx.commit().await?;
        Ok(plans)
    }

    /// One snapshot, in three queries whatever the number of plans: the field's latest plan id
    /// (and that the field exists), the other robots' active and latest plans in one listing,
    /// and the active ones' observations (skipped when no other robot has an active plan).
    pub(super) async fn plan_snapshot(
        &self,
        field_id: &str,
        robot_id: &str,
    ) -> Result<PlanSnapshot, StoreError> {
        let mut tx = self.begin(self.dialect.begin_snapshot()).await?;
        let latest_plan: i64 = sqlx::query_scalar(self.sql.field_latest_plan.as_str())
            .bind(field_id)
            .fetch_optional(&mut *tx)
            .await?
            .ok_or_else(|| field_not_found(field_id))?;
        let rows = sqlx::query(self.sql.snapshot_plans.as_str())
            .bind(field_id)
            .bind(robot_id)
            .fetch_all(&mut *tx)
            .await?;
        let (mut active, mut latest_per_robot) = (Vec::new(), Vec::new());
        for row in &rows {
            let plan = Self::plan_from_row(row)?;
            if row.try_get("is_latest")? {
                latest_per_robot.push(plan.clone());
            }
            if row.try_get("is_active")? {
                active.push(plan);
            }
        }
        active.sort_by_key(|p| p.id);
        if !active.is_empty() {
            self.attach_observations(&mut tx, field_id, robot_id, &mut active)
                .await?;
        }
        tx.commit().await?;
        Ok(PlanSnapshot {
            latest_plan,
            active,
            latest_per_robot,
        })
    }

    /// Gives each of `plans` (active plans of `field_id` not of `robot_id`) its observations,
    /// read in one statement on `conn`.
    async fn attach_observations(
        &self,
        conn: &mut DB::Connection,
        field_id: &str,
        robot_id: &str,
        plans: &mut [StoredPlan],
    ) -> Result<(), StoreError> {
        let rows = sqlx::query(self.sql.active_observations.as_str())
            .bind(field_id)
            .bind(robot_id)
            .fetch_all(&mut *conn)
            .await?;
        let mut by_plan: HashMap<i64, Vec<PlanObservationRow>> = HashMap::new();
        for row in &rows {
            by_plan
                .entry(row.try_get("plan_id")?)
                .or_default()
                .push(PlanObservationRow::from_row(row)?);
        }
        for plan in plans {
            plan.observations = by_plan.remove(&plan.id).unwrap_or_default();
        }
        Ok(())
    }

    pub(super) async fn latest_plans(&self, field_id: &str) -> Result<Vec<StoredPlan>, StoreError> {
        let mut tx = self.field_snapshot(field_id).await?;
        let rows = sqlx::query(self.sql.latest_per_robot.as_str())
            .bind(field_id)
            .fetch_all(&mut *tx)
            .await?;
        let plans = rows
            .iter()
            .map(Self::plan_from_row)
            .collect::<Result<_, _>>()?;
        tx.commit().await?;
        Ok(plans)
    }

    pub(super) async fn finish_plan(
        &self,
        field_id: &str,
        plan_id: i64,
        status: PlanStatus,
    ) -> Result<StoredPlan, StoreError> {
        let finished = self.end_plan(field_id, plan_id, status).await;
        self.full.track(finished)
    }

    async fn end_plan(
        &self,
        field_id: &str,
        plan_id: i64,
        status: PlanStatus,
    ) -> Result<StoredPlan, StoreError> {
        if !matches!(status, PlanStatus::Done | PlanStatus::Abandoned) {
            return Err(StoreError::Invalid(format!(
                "a plan is finished as done or abandoned, not {}",
                status.as_str()
            )));
        }
        let WriteLock {
            _writer, mut tx, ..
        } = self.lock_for_write(field_id).await?;
        let plan = self
            .plan_in(&mut tx, field_id, plan_id)
            .await?
            .ok_or_else(|| plan_not_found(field_id, plan_id))?;
        if plan.status != PlanStatus::Active {
            tx.rollback().await?;
            return Err(StoreError::PlanNotActive {
                id: plan_id,
                status: plan.status,
            });
        }
        sqlx::query(self.sql.finish_plan.as_str())
            .bind(status.as_str())
            .bind(field_id)
            .bind(plan_id)
            .execute(&mut *tx)
            .await?;
        let plan = self.plan_in(&mut tx, field_id, plan_id).await?;
        tx.commit().await?;
        plan.ok_or_else(|| plan_not_found(field_id, plan_id))
    }

    pub(super) async fn last_plan(&self, field_id: &str) -> Result<Option<StoredPlan>, StoreError> {
        let mut conn = self.pool.acquire().await?;
        let row = sqlx::query(self.sql.last_plan.as_str())
            .bind(field_id)
            .fetch_optional(&mut *conn)
            .await?;
        match row {
            Some(row) => Ok(Some(self.with_observations(&mut conn, &row).await?)),
            None => Ok(None),
        }
    }

    /// Readiness: a round trip to the database, and while the last write failed because the
    /// disk was full, a real probe write.
    pub(super) async fn ping(&self) -> Result<(), StoreError> {
        sqlx::query("SELECT 1").fetch_one(&self.pool).await?;
        if self.full.is_set() {
            self.full.track(self.probe_write().await)?;
        }
        Ok(())
    }

    /// Rewrites the probe row (one committed write of [`PROBE_BYTES`]).
    pub(super) async fn probe_write(&self) -> Result<(), StoreError> {
        let _writer = self.writer().await;
        sqlx::query(self.sql.probe.as_str())
            .bind(PROBE_BYTES)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    // Rows decode through `sqlx::FromRow` (derived on the row types in `super`, whose column
    // names are the ones both migrations create); plan rows parse two columns, so by hand.

    fn plan_from_row(r: &DB::Row) -> Result<StoredPlan, StoreError> {
        Ok(StoredPlan {
            id: r.try_get("id")?,
            field_id: r.try_get("field_id")?,
            version: r.try_get("version")?,
            request_json: r.try_get("request")?,
            response_json: r.try_get("response")?,
            created_at: r.try_get("created_at")?,
            robot_id: r.try_get("robot_id")?,
            status: PlanStatus::parse(r.try_get("status")?).ok_or_else(|| {
                StoreError::Invalid("a plan row has an unknown status".to_string())
            })?,
            expires_at: r.try_get("expires_at")?,
            finished_at: r.try_get("finished_at")?,
            conditioned_on: serde_json::from_str(r.try_get("conditioned_on")?).map_err(|e| {
                StoreError::Invalid(format!("a plan row's conditioned_on does not parse: {e}"))
            })?,
            observations: Vec::new(),
        })
    }
}
