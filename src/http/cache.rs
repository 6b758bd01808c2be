//! The per-field cache: each field's parsed configuration ([`FieldMeta`], which never changes
//! after creation) and its live session slot ([`CachedSession`] behind its own async mutex, so
//! requests for one field are serialised while different fields proceed in parallel).
//!
//! Bounded by an estimate of its bytes (`--cache-bytes`, least recently used first); dropping an
//! entry never loses data: the store is the source of truth and everything is rebuilt from it.
//! Owns no I/O: [`super::state::AppState::field_meta`] fills it, [`super::live`] catches the
//! sessions up.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

use super::error::ApiError;
use crate::field::LayoutSpec;
use crate::session::{FieldConfig, FieldSession};
use crate::store::StoredField;

/// A field's session and how far into the store it has read. The session is shared: a plan
/// searches on a snapshot (a clone of the `Arc`) without the field's lock, and a catch-up that
/// changes the session meanwhile copies it first (`Arc::make_mut`).
pub struct CachedSession {
    pub session: Arc<FieldSession>,
    /// The store's field version this session reflects (at least).
    pub version: i64,
    /// The highest `seq` applied.
    pub last_seq: i64,
    /// The hyperparameters JSON the session's GP was built with.
    pub hyperparameters_json: Option<String>,
}

/// What the cache keeps about a field that never changes: its configuration (the domain's
/// [`FieldConfig`], as created: the current hyperparameters are the store's), grid size and plot
/// index.
#[derive(Debug)]
pub struct FieldMeta {
    pub id: String,
    pub config: FieldConfig,
    /// `(height, width)` of the occupancy grid the layout builds.
    pub grid: (usize, usize),
    plot_index: HashMap<String, usize>,
}

impl FieldMeta {
    pub fn new(id: String, config: FieldConfig) -> Self {
        let plot_index = config
            .plots
            .iter()
            .enumerate()
            .map(|(i, p)| (p.id.clone(), i))
            .collect();
        Self {
            id,
            grid: config.layout.grid_size(),
            config,
            plot_index,
        }
    }

    /// Parses the stored configuration of `field`.
    pub fn from_stored(field: &StoredField) -> Result<Self, ApiError> {
        let config = FieldConfig::from_stored_json(field.config_format, &field.config_json)
            .map_err(|e| ApiError::internal(format!("stored config of field {}: {e}", field.id)))?;
        Ok(Self::new(field.id.clone(), config))
    }

    pub fn plot_index(&self, plot_id: &str) -> Option<usize> {
        self.plot_index.get(plot_id).copied()
    }
}

/// One field's live session slot: `None` until first use (or after a failed catch-up).
pub type SessionSlot = Arc<tokio::sync::Mutex<Option<CachedSession>>>;

/// What the cache holds about one field.
struct Entry {
    meta: Option<Arc<FieldMeta>>,
    meta_bytes: u64,
    slot: SessionSlot,
    /// The session's [`FieldSession::estimated_bytes`](crate::session::FieldSession::estimated_bytes)
    /// when it was last used.
    session_bytes: u64,
    /// Position in `recency`.
    tick: u64,
}

impl Entry {
    fn bytes(&self) -> u64 {
        self.meta_bytes + self.session_bytes
    }
}

#[derive(Default)]
struct CacheInner {
    entries: HashMap<String, Entry>,
    /// Last use -> field id, oldest first.
    recency: BTreeMap<u64, String>,
    tick: u64,
    bytes: u64,
    evictions: u64,
}

impl CacheInner {
    /// The entry of `id` (created empty), marked as just used.
    fn touch(&mut self, id: &str) -> &mut Entry {
        self.tick += 1;
        let tick = self.tick;
        let entry = self.entries.entry(id.to_string()).or_insert_with(|| Entry {
            meta: None,
            meta_bytes: 0,
            slot: SessionSlot::default(),
            session_bytes: 0,
            tick: 0,
        });
        if entry.tick != 0 {
            self.recency.remove(&entry.tick);
        }
        entry.tick = tick;
        self.recency.insert(tick, id.to_string());
        entry
    }

    fn remove(&mut self, id: &str) -> Option<Entry> {
        let entry = self.entries.remove(id)?;
        self.recency.remove(&entry.tick);
        self.bytes = self.bytes.saturating_sub(entry.bytes());
        Some(entry)
    }

    /// Drops least recently used entries that no request holds until the estimate fits
    /// `budget`. Returns the dropped entries so they are freed outside the lock.
    fn evict_to(&mut self, budget: u64) -> Vec<Entry> {
        let mut victims = Vec::new();
        if self.bytes <= budget {
            return victims;
        }
        let mut over = self.bytes - budget;
        let candidates: Vec<String> = self
            .recency
            .values()
            .filter(|id| {
                // Only the map holds an idle slot; a request in flight holds a clone.
                self.entries
                    .get(id.as_str())
                    .is_some_and(|e| Arc::strong_count(&e.slot) == 1)
            })
            .cloned()
            .collect();
        for id in candidates {
            if over == 0 {
                break;
            }
            if let Some(entry) = self.remove(&id) {
                over = over.saturating_sub(entry.bytes());
                self.evictions += 1;
                victims.push(entry);
            }
        }
        victims
    }
}

/// Estimated heap bytes of a field's parsed configuration and plot index.
fn meta_bytes(meta: &FieldMeta) -> u64 {
    let plots: usize = meta
        .config
        .plots
        .iter()
        .map(|p| 2 * p.id.len() + 8 * p.features.len() + 160)
        .sum();
    let layout = match &meta.config.layout {
        LayoutSpec::Grid(rows) => rows.iter().map(|r| r.len() + 24).sum(),
        LayoutSpec::RowsRanges(_) => 64,
    };
    (1024 + plots + layout) as u64
}

/// How full the cache is (for `/metrics`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CacheStats {
    pub fields: usize,
    pub bytes: u64,
    pub budget: u64,
    pub evictions: u64,
}

/// Per-field entries (configuration and live session), bounded by an estimate of their bytes
/// (`--cache-bytes`) and evicted least recently used first; each session slot is locked on its
/// own. Evicting only drops memory: the next request rebuilds the session from the store.
pub struct FieldCache {
    budget: u64,
    inner: Mutex<CacheInner>,
}

impl Default for FieldCache {
    fn default() -> Self {
        Self::new(u64::MAX)
    }
}

impl FieldCache {
    pub fn new(budget: u64) -> Self {
        Self {
            budget,
            inner: Mutex::new(CacheInner::default()),
        }
    }

    fn inner(&self) -> std::sync::MutexGuard<'_, CacheInner> {
        self.inner
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    pub fn cached_meta(&self, id: &str) -> Option<Arc<FieldMeta>> {
        let mut inner = self.inner();
        if !inner.entries.contains_key(id) {
            return None;
        }
        inner.touch(id).meta.clone()
    }

    pub fn insert_meta(&self, meta: Arc<FieldMeta>) {
        let bytes = meta_bytes(&meta);
        let victims = {
            let mut inner = self.inner();
            let entry = inner.touch(&meta.id);
            let old = entry.meta_bytes;
            entry.meta = Some(meta);
            entry.meta_bytes = bytes;
            inner.bytes = inner.bytes.saturating_sub(old) + bytes;
            inner.evict_to(self.budget)
        };
        drop(victims);
    }

    /// The session slot of field `id` (created empty on first use).
    pub fn slot(&self, id: &str) -> SessionSlot {
        self.inner().touch(id).slot.clone()
    }

    /// Records the size of field `id`'s session after a use and evicts what no longer fits
    /// (this field too, when it alone is over the budget and no other request holds it).
    pub fn record_session(&self, id: &str, bytes: u64) {
        let victims = {
            let mut inner = self.inner();
            if let Some(entry) = inner.entries.get_mut(id) {
                let old = std::mem::replace(&mut entry.session_bytes, bytes);
                inner.bytes = inner.bytes.saturating_sub(old) + bytes;
            }
            inner.evict_to(self.budget)
        };
        drop(victims);
    }

    /// Drops everything about field `id` (deleted, or found missing in the store).
    pub fn forget(&self, id: &str) {
        let entry = self.inner().remove(id);
        drop(entry);
    }

    pub fn stats(&self) -> CacheStats {
        let inner = self.inner();
        CacheStats {
            fields: inner.entries.len(),
            bytes: inner.bytes,
            budget: self.budget,
            evictions: inner.evictions,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::RowsRangesSpec;
    use crate::fusion::{FusionMode, NoiseModel};

    fn meta(id: &str) -> Arc<FieldMeta> {
        Arc::new(FieldMeta::new(
            id.to_string(),
            FieldConfig {
                name: id.to_string(),
                layout: LayoutSpec::RowsRanges(RowsRangesSpec {
                    plot_columns: 1,
                    ranges: 1,
                    alley_every: None,
                    alleys_after: None,
                }),
                features: vec!["x".into()],
                plots: Vec::new(),
                noise: NoiseModel {
                    static_std: 1.0,
                    mobile_std: 1.0,
                },
                gp: None,
                fusion: FusionMode::default(),
                unit: None,
                traits: Vec::new(),
            },
        ))
    }

    #[test]
    fn evicts_least_recently_used_idle_entries_to_fit_the_budget() {
        let per_meta = meta_bytes(&meta("a"));
        let cache = FieldCache::new(3 * per_meta + 10_000);
        for id in ["a", "b", "c"] {
            cache.insert_meta(meta(id));
            let _ = cache.slot(id);
        }
        assert_eq!(cache.stats().fields, 3);
        // "a" is used again, "b" is busy (a request holds its slot): "c" goes first.
        assert!(cache.cached_meta("a").is_some());
        let busy = cache.slot("b");
        cache.record_session("a", 10_000);
        assert_eq!(cache.stats().fields, 3, "still within the budget");
        // 500 bytes over: dropping "c" (the least recently used idle entry) is enough.
        cache.record_session("b", 500);
        let stats = cache.stats();
        assert!(stats.bytes <= stats.budget, "{stats:?}");
        assert_eq!(stats.evictions, 1);
        assert!(
            cache.cached_meta("c").is_none(),
            "the least recently used idle entry"
        );
        assert!(cache.cached_meta("a").is_some());
        // Far over: every idle entry goes, the busy one stays.
        cache.record_session("b", 100_000);
        assert!(cache.cached_meta("a").is_none());
        assert!(
            cache.cached_meta("b").is_some(),
            "a busy entry is never evicted"
        );
        drop(busy);
        cache.forget("b");
        assert_eq!(cache.stats().bytes, 0);
        assert_eq!(cache.stats().fields, 0);
    }
}
