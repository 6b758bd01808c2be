//! The shared state of the server: the store handle, the limits, the metrics, the auth token and
//! the per-field cache.
//!
//! The store is the source of truth. The cache holds, per field, its parsed configuration (which
//! never changes after creation) behind its own async mutex, so requests for one field are
//! serialised while different fields proceed in parallel. Dropping a cache entry never loses
//! data: everything is rebuilt from the store.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use axum::extract::FromRef;
use serde::{Deserialize, Serialize};

use super::config::Limits;
use super::dto::{FusionBody, GpBody, GridSize, LayoutBody, NoiseBody, PlotInfo};
use super::error::ApiError;
use super::extract::AuthToken;
use super::live::CachedSession;
use super::metrics::Metrics;
use crate::store::{Store, StoredField};

/// The configuration of a field as the HTTP layer stores it (`fields.config_json`): the create
/// request with every plot's cell resolved. The current hyperparameters live beside it in
/// `fields.hyperparameters_json` (a [`GpBody`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldConfigJson {
    pub name: String,
    pub layout: LayoutBody,
    pub features: Vec<String>,
    pub plots: Vec<PlotInfo>,
    pub noise: NoiseBody,
    /// The hyperparameters given at creation (the current ones are in the store's column).
    pub gp: Option<GpBody>,
    pub fusion: FusionBody,
    /// Size of the occupancy grid the layout builds.
    pub grid: GridSize,
}

/// What the cache keeps about a field that never changes: its configuration and plot index.
#[derive(Debug)]
pub struct FieldMeta {
    pub id: String,
    pub config: FieldConfigJson,
    plot_index: HashMap<String, usize>,
}

impl FieldMeta {
    pub fn new(id: String, config: FieldConfigJson) -> Self {
        let plot_index = config
            .plots
            .iter()
            .enumerate()
            .map(|(i, p)| (p.id.clone(), i))
            .collect();
        Self {
            id,
            config,
            plot_index,
        }
    }

    /// Parses the stored configuration of `field`.
    pub fn from_stored(field: &StoredField) -> Result<Self, ApiError> {
        let config: FieldConfigJson = serde_json::from_str(&field.config_json).map_err(|e| {
            ApiError::internal(format!(
                "stored config of field {} does not parse: {e}",
                field.id
            ))
        })?;
        Ok(Self::new(field.id.clone(), config))
    }

    pub fn plot_index(&self, plot_id: &str) -> Option<usize> {
        self.plot_index.get(plot_id).copied()
    }
}

/// One field's live session slot: `None` until first use (or after a failed catch-up).
pub type SessionSlot = Arc<tokio::sync::Mutex<Option<CachedSession>>>;

/// Per-field entries; each session slot is locked on its own.
#[derive(Default)]
pub struct FieldCache {
    metas: Mutex<HashMap<String, Arc<FieldMeta>>>,
    sessions: Mutex<HashMap<String, SessionSlot>>,
}

impl FieldCache {
    fn metas(&self) -> std::sync::MutexGuard<'_, HashMap<String, Arc<FieldMeta>>> {
        self.metas
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    pub fn cached_meta(&self, id: &str) -> Option<Arc<FieldMeta>> {
        self.metas().get(id).cloned()
    }

    pub fn insert_meta(&self, meta: Arc<FieldMeta>) {
        self.metas().insert(meta.id.clone(), meta);
    }

    /// The session slot of field `id` (created empty on first use).
    pub fn slot(&self, id: &str) -> SessionSlot {
        let mut sessions = self
            .sessions
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        sessions.entry(id.to_string()).or_default().clone()
    }

    pub fn forget(&self, id: &str) {
        self.metas().remove(id);
        self.sessions
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .remove(id);
    }
}

/// Everything a handler can reach.
#[derive(Clone)]
pub struct AppState {
    pub store: Arc<dyn Store>,
    pub limits: Arc<Limits>,
    pub metrics: Arc<Metrics>,
    pub auth: AuthToken,
    pub fields: Arc<FieldCache>,
}

impl AppState {
    pub fn new(store: Arc<dyn Store>, limits: Limits, auth_token: Option<String>) -> Self {
        Self {
            store,
            limits: Arc::new(limits),
            metrics: Arc::new(Metrics::default()),
            auth: AuthToken(auth_token.filter(|t| !t.is_empty()).map(Arc::from)),
            fields: Arc::new(FieldCache::default()),
        }
    }

    /// The field's configuration, from the cache or the store; 404 if there is no such field.
    pub async fn field_meta(&self, id: &str) -> Result<Arc<FieldMeta>, ApiError> {
        super::measurements::check_field_id(id)?;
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

pub fn unknown_field(id: &str) -> ApiError {
    ApiError::not_found(format!("no field with id {id:?}"))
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
