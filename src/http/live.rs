//! Live sessions: each field's `FieldSession`, rebuilt from the store on first use and caught up
//! before every answer.
//!
//! Catch-up compares the cached version with the store's (one cheap query); when they differ it
//! reloads the hyperparameters if they changed and replays only the readings with a `seq` above
//! the last one applied. So a restart, a kill -9, or a write through another instance on the same
//! PostgreSQL database is picked up without losing or double-counting anything. The replay and
//! the operation run on `spawn_blocking` while the field's own lock is held; other fields proceed
//! in parallel. A catch-up that fails (or panics) leaves the slot empty, so the next request
//! rebuilds from scratch rather than trusting a half-updated model. Heavy work (see [`Work`])
//! takes a turn in the heavy queue first; every session's size goes to the bounded cache.
//! A plan does not hold the lock while it searches: [`session_snapshot`] catches the session up
//! under the lock and hands out a shared snapshot (`Arc`; a later catch-up copies the session
//! before changing it), and [`run_heavy`] runs the search on it after a turn in the heavy queue.

use std::sync::Arc;

use super::cache::{CachedSession, FieldMeta};
use super::convert;
use super::error::ApiError;
use super::error::unknown_field;
use super::state::AppState;
use crate::fusion::Reading;
use crate::session::{FieldConfig, FieldSession, GpConfig};
use crate::store::StoredMeasurement;
use crate::work::WorkBudget;

const REPLAY_PAGE: i64 = 10_000;

/// What the store has that the cached session lacks.
struct Update {
    version: i64,
    /// Some(new) when the hyperparameters must be (re)applied.
    hyperparameters: Option<Option<String>>,
    readings: Vec<StoredMeasurement>,
}

/// How much CPU an operation on a session costs; decides whether it takes a turn in the heavy
/// queue ([`HeavyQueue`](super::admission::HeavyQueue)). A catch-up that rebuilds the session or
/// refactors a large GP is heavy whatever the operation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Work {
    /// Cheap on any field (reads of the session's state).
    Light,
    /// Always heavy (fit, plan).
    Heavy,
    /// The posterior at `plots` plots: heavy when its estimate is large (`plots x n^2` for n
    /// observations on the exact GP, per tile on the Vecchia one:
    /// [`FieldSession::predict_flops`](crate::session::FieldSession::predict_flops)).
    Predict { plots: usize },
}

/// Floating-point operations above which work is heavy (tens of milliseconds on one core).
const HEAVY_FLOPS: f64 = 5e7;

/// Roughly the floating-point operations of catching `cached` up with `update` and then running
/// `work`.
fn estimated_flops(
    work: Work,
    meta: &FieldMeta,
    cached: Option<&CachedSession>,
    update: Option<&Update>,
) -> f64 {
    let n = cached.map_or(0, |c| c.session.gp_observations()) as f64;
    let new = update.map_or(0, |u| u.readings.len()) as f64;
    let plots = meta.config.plots.len() as f64;
    let catch_up = match (cached, update) {
        (_, None) => 0.0,
        (None, Some(u)) => {
            // A field without hyperparameters has no GP to factor.
            let fitted = matches!(u.hyperparameters, Some(Some(_)));
            let m = if fitted { new.min(plots) } else { 0.0 };
            let cells = (meta.grid.0 * meta.grid.1) as f64;
            m * m * m / 3.0 + 100.0 * cells + 200.0 * new
        }
        (Some(_), Some(u)) if u.hyperparameters.is_some() => {
            let m = n + new.min(plots);
            m * m * m / 3.0
        }
        (Some(_), Some(_)) => {
            let k = new.min(plots);
            k * n * n + k * k * k / 3.0 + 200.0 * new
        }
    };
    let n_after = (n + new).min(plots);
    let op = match work {
        Work::Light => 0.0,
        Work::Heavy => f64::INFINITY,
        // the session knows the model it uses at that size (a Vecchia GP's cost does not grow
        // with n); a field not yet in memory is costed as exact
        Work::Predict { plots } => match cached {
            Some(c) => c.session.predict_flops(plots, n_after as usize),
            None => plots as f64 * (n_after * n_after + 10.0 * n_after),
        },
    };
    catch_up + op
}

/// Field `id`'s session, caught up with the store under the field's lock (like
/// [`with_session_as`]), as a snapshot the caller may search on after the lock is released:
/// requests that arrive meanwhile (predict, map, ingest's catch-ups) do not wait for it.
pub async fn session_snapshot(
    state: &AppState,
    id: &str,
    expect_version: Option<i64>,
) -> Result<(Snapshot, i64), ApiError> {
    with_session_as(
        state,
        id,
        expect_version,
        Work::Light,
        |session, meta, _| {
            Ok(Snapshot {
                session: session.clone(),
                meta: meta.clone(),
            })
        },
    )
    .await
}

/// A field's session as it was at one version, shared with the cache ([`session_snapshot`]).
pub struct Snapshot {
    pub session: Arc<FieldSession>,
    pub meta: Arc<FieldMeta>,
}

/// Runs CPU-heavy `op` on a blocking thread without any field's lock: after a turn in the heavy
/// queue, within the request's deadline (cancelled when this future is dropped or at
/// shutdown), like the work of [`with_session_as`].
pub async fn run_heavy<R, F>(state: &AppState, op: F) -> Result<R, ApiError>
where
    R: Send + 'static,
    F: FnOnce(&WorkBudget) -> Result<R, ApiError> + Send + 'static,
{
    let budget = WorkBudget::within(state.limits.request_timeout());
    let cancel = budget.cancel_on_drop();
    let _registered = state.work.register(&budget)?;
    let permit = state.heavy.admit().await?;
    let result = tokio::task::spawn_blocking(move || {
        let _permit = permit;
        op(&budget)
    })
    .await
    .map_err(|e| ApiError::internal(format!("heavy task failed: {e}")));
    cancel.disarm();
    result?
}

/// Brings field `id`'s session up to date with the store, then runs `op` on it on a blocking
/// thread. Returns `op`'s result and the version it saw. With `expect_version` (If-Match) a
/// different current version is a 412.
///
/// Heavy work (by `work` and the size of the catch-up) first waits for a turn in the heavy
/// queue, after the field's lock is taken (503 `overloaded` when none comes in time). `op` gets
/// the request's [`WorkBudget`] (deadline = the request timeout); it is cancelled when this
/// future is dropped (the request timed out or the client went away) and at shutdown, so work
/// that checks it stops and releases the field's lock. Afterwards the session's size goes to
/// the cache, which evicts what no longer fits.
pub async fn with_session_as<R, F>(
    state: &AppState,
    id: &str,
    expect_version: Option<i64>,
    work: Work,
    op: F,
) -> Result<(R, i64), ApiError>
where
    R: Send + 'static,
    F: FnOnce(&Arc<FieldSession>, &Arc<FieldMeta>, &WorkBudget) -> Result<R, ApiError>
        + Send
        + 'static,
{
    let budget = WorkBudget::within(state.limits.request_timeout());
    let cancel = budget.cancel_on_drop();
    let _registered = state.work.register(&budget)?;
    let meta = state.field_meta(id).await?;
    let slot = state.fields.slot(id);
    let mut guard = slot.lock_owned().await;
    let update = fetch_update(state, id, guard.as_ref()).await?;
    let flops = estimated_flops(work, &meta, guard.as_ref(), update.as_ref());
    let permit = if flops > HEAVY_FLOPS {
        Some(state.heavy.admit().await?)
    } else {
        None
    };
    let field = id.to_string();
    let result = tokio::task::spawn_blocking(move || {
        // Held until the work is really over, even if the request is gone.
        let _permit = permit;
        // Take the session out while it changes: a failure or panic leaves the slot empty.
        let mut cached = guard.take();
        if let Some(update) = update {
            cached = Some(apply_update(&meta, cached, update)?);
        }
        let cached = cached.ok_or_else(|| {
            ApiError::internal(format!("no session for field {field} after catch-up"))
        })?;
        let version = cached.version;
        let result = match expect_version {
            Some(expected) if expected != version => Err(ApiError::precondition_failed(format!(
                "If-Match asks for version {expected} but field {field} is at version {version}"
            ))),
            _ => op(&cached.session, &meta, &budget),
        };
        let bytes = cached.session.estimated_bytes() as u64;
        *guard = Some(cached);
        Ok::<_, ApiError>((result.map(|r| (r, version)), bytes))
    })
    .await
    .map_err(|e| ApiError::internal(format!("session task failed: {e}")));
    cancel.disarm();
    let (result, bytes) = result??;
    state.fields.record_session(id, bytes);
    result
}

async fn fetch_update(
    state: &AppState,
    id: &str,
    cached: Option<&CachedSession>,
) -> Result<Option<Update>, ApiError> {
    let version = state.store.field_version(id).await?.ok_or_else(|| {
        state.fields.forget(id);
        unknown_field(id)
    })?;
    if cached.is_some_and(|c| c.version == version) {
        return Ok(None);
    }
    // The field row first, then its readings: readings committed in between (a newer version)
    // are cut off below and applied by the next catch-up.
    let stored = state
        .store
        .get_field(id)
        .await?
        .ok_or_else(|| unknown_field(id))?;
    let hyperparameters = match cached {
        Some(c) if c.hyperparameters_json == stored.hyperparameters_json => None,
        _ => Some(stored.hyperparameters_json.clone()),
    };
    let mut after = cached.map_or(0, |c| c.last_seq);
    let mut readings = Vec::new();
    loop {
        let page = state.store.measurements(id, after, REPLAY_PAGE).await?;
        let full = page.len() as i64 == REPLAY_PAGE;
        if let Some(last) = page.last() {
            after = last.seq;
        }
        readings.extend(page);
        if !full {
            break;
        }
    }
    // Batches committed after `stored` was read wait for the next catch-up, so the session is
    // exactly at `stored.version` (seq order is version order: a field's writes are serialised).
    if let Some(cut) = readings.iter().position(|m| m.version > stored.version) {
        readings.truncate(cut);
    }
    Ok(Some(Update {
        version: stored.version,
        hyperparameters,
        readings,
    }))
}

fn parse_gp(json: &str) -> Result<GpConfig, ApiError> {
    serde_json::from_str(json)
        .map_err(|e| ApiError::internal(format!("stored hyperparameters do not parse: {e}")))
}

fn apply_update(
    meta: &FieldMeta,
    cached: Option<CachedSession>,
    update: Update,
) -> Result<CachedSession, ApiError> {
    let mut cached = match cached {
        Some(mut c) => {
            if let Some(json) = update.hyperparameters {
                if let Some(gp) = json.as_deref().map(parse_gp).transpose()? {
                    Arc::make_mut(&mut c.session).set_gp(gp)?;
                }
                c.hyperparameters_json = json;
            }
            c
        }
        None => {
            let json = update.hyperparameters.unwrap_or(None);
            let config = FieldConfig {
                gp: json.as_deref().map(parse_gp).transpose()?,
                ..meta.config.clone()
            };
            let session = FieldSession::new(config)?;
            CachedSession {
                session: Arc::new(session),
                version: 0,
                last_seq: 0,
                hyperparameters_json: json,
            }
        }
    };
    let readings: Vec<Reading> = update
        .readings
        .iter()
        .filter_map(|m| {
            let r = convert::reading(meta, m);
            if r.is_none() {
                tracing::warn!(field = %meta.id, seq = m.seq, plot = %m.reading.plot_id, "skipping a stored reading of an unknown plot");
            }
            r
        })
        .collect();
    if !readings.is_empty() {
        Arc::make_mut(&mut cached.session).apply_readings(&readings)?;
    }
    if let Some(last) = update.readings.last() {
        cached.last_seq = last.seq;
    }
    cached.version = update.version;
    Ok(cached)
}
