//! The shared state of the server: the store handle, the limits, the metrics, the auth token,
//! the heavy-work queue, the per-field [`FieldCache`] and the progress log.
//!
//! The store is the source of truth; [`AppState::field_meta`] reads a field's configuration
//! through the cache.

use std::sync::Arc;

use axum::extract::FromRef;

use super::admission::{HeavyQueue, WorkRegistry};
use super::cache::{FieldCache, FieldMeta};
use super::config::Limits;
use super::error::{ApiError, unknown_field};
use super::extract::{AuthToken, check_field_id};
use super::metrics::Metrics;
use super::progress::ProgressLog;
use crate::store::Store;

/// Everything a handler can reach.
#[derive(Clone)]
pub struct AppState {
    pub(crate) store: Arc<dyn Store>,
    pub(crate) limits: Arc<Limits>,
    pub(crate) metrics: Arc<Metrics>,
    pub(crate) auth: AuthToken,
    pub(crate) fields: Arc<FieldCache>,
    /// The queue CPU-heavy work waits in.
    pub(crate) heavy: Arc<HeavyQueue>,
    /// The budgets of in-flight session work (cancelled at shutdown).
    pub(crate) work: Arc<WorkRegistry>,
    /// The progress history the live page charts.
    pub(crate) progress: Arc<ProgressLog>,
}

impl AppState {
    /// The state of a server on `store` with `limits`; `auth_token` (non-empty) turns the bearer
    /// check on for every `/v1` route.
    pub fn new(store: Arc<dyn Store>, limits: Limits, auth_token: Option<String>) -> Self {
        Self {
            store,
            metrics: Arc::new(Metrics::default()),
            auth: AuthToken(auth_token.filter(|t| !t.is_empty()).map(Arc::from)),
            fields: Arc::new(FieldCache::new(limits.cache_bytes)),
            heavy: Arc::new(HeavyQueue::new(
                limits.heavy_permits(),
                limits.heavy_queue_timeout(),
            )),
            work: Arc::new(WorkRegistry::default()),
            progress: Arc::new(ProgressLog::default()),
            limits: Arc::new(limits),
        }
    }

    /// The field's configuration, from the cache or the store; 404 if there is no such field.
    pub async fn field_meta(&self, id: &str) -> Result<Arc<FieldMeta>, ApiError> {
        check_field_id(id)?;
        if let Some(meta) = self.fields.cached_meta(id) {
            return Ok(meta);
        }
        let stored = self
            .store
            .get_field(id)
            .await?
            .ok_or_else(|| unknown_field(id))?;
        let meta = Arc::new(FieldMeta::from_stored(&stored)?);
        self.fields.insert_meta(meta.clone());
        Ok(meta)
    }
}

impl FromRef<AppState> for Arc<Metrics> {
    fn from_ref(state: &AppState) -> Self {
        state.metrics.clone()
    }
}

impl FromRef<AppState> for AuthToken {
    fn from_ref(state: &AppState) -> Self {
        state.auth.clone()
    }
}
