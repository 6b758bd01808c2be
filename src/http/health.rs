//! Liveness (`/healthz`: the process answers), readiness (`/readyz`: the store answers a ping,
//! and takes writes again after a disk-full failure; not while stopping) and the Prometheus
//! scrape (`/metrics`). None of them needs authentication.

use axum::Json;
use axum::extract::State;
use axum::http::{StatusCode, header};
use axum::response::IntoResponse;

use super::dto::{Health, Ready};
use super::error::{ApiError, Problem};
use super::metrics::Sample;
use super::state::AppState;
use crate::store::StoreError;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// The operational routes (unauthenticated): liveness, readiness, metrics.
pub(super) fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(healthz))
        .routes(routes!(readyz))
        .routes(routes!(metrics))
}

/// Liveness: 200 while the process serves requests.
#[utoipa::path(get, path = "/healthz", tag = "operations",
    responses((status = 200, description = "The process is up", body = Health)))]
pub async fn healthz() -> Json<Health> {
    Json(Health {
        status: "ok".to_string(),
    })
}

/// Readiness: 200 when the store answers, 503 otherwise.
#[utoipa::path(get, path = "/readyz", tag = "operations",
    responses(
        (status = 200, description = "The store is reachable", body = Ready),
        (status = 503, description = "The store is not reachable (`unavailable`), its disk is full (`storage-full`), it is read-only (`read-only`), or the server is stopping (`shutting-down`)", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn readyz(State(state): State<AppState>) -> Result<Json<Ready>, ApiError> {
    if state.work.is_stopping() {
        return Err(ApiError::shutting_down());
    }
    state.store.ping().await.map_err(|e| {
        tracing::warn!(error = %e, "readiness check failed");
        match e {
            StoreError::Full(_) => ApiError {
                status: StatusCode::SERVICE_UNAVAILABLE,
                ..ApiError::storage_full()
            },
            StoreError::ReadOnly(_) => ApiError::read_only(),
            _ => ApiError::unavailable(format!(
                "the {} store does not answer",
                state.store.backend()
            )),
        }
    })?;
    Ok(Json(Ready {
        status: "ready".to_string(),
        store: state.store.backend().to_string(),
    }))
}

/// Prometheus metrics in text exposition format 0.0.4.
#[utoipa::path(get, path = "/metrics", tag = "operations",
    responses((status = 200, description = "Prometheus text format", body = String, content_type = "text/plain; version=0.0.4")))]
pub async fn metrics(State(state): State<AppState>) -> impl IntoResponse {
    let fields = match state.store.list_fields().await {
        Ok(list) => Some(list.len()),
        Err(e) => {
            tracing::warn!(error = %e, "metrics: could not count fields");
            None
        }
    };
    (
        [(
            header::CONTENT_TYPE,
            "text/plain; version=0.0.4; charset=utf-8",
        )],
        state.metrics.render(fields, &samples(&state)),
    )
}

/// The figures `/metrics` takes from the cache and the heavy queue, in the order of
/// [`samples`]'s values: name, kind, help.
const FIGURES: [(&str, &str, &str); 8] = [
    (
        "phenoplan_session_cache_bytes",
        "gauge",
        "Estimated bytes of the cached field sessions and configurations.",
    ),
    (
        "phenoplan_session_cache_budget_bytes",
        "gauge",
        "The cache's bound (--cache-bytes).",
    ),
    (
        "phenoplan_session_cache_fields",
        "gauge",
        "Fields with an entry in the cache.",
    ),
    (
        "phenoplan_session_cache_evictions_total",
        "counter",
        "Cache entries evicted to stay within --cache-bytes.",
    ),
    (
        "phenoplan_heavy_running",
        "gauge",
        "CPU-heavy requests running now.",
    ),
    (
        "phenoplan_heavy_waiting",
        "gauge",
        "CPU-heavy requests waiting for a turn now.",
    ),
    (
        "phenoplan_heavy_capacity",
        "gauge",
        "CPU-heavy requests allowed at once (--max-concurrent-heavy).",
    ),
    (
        "phenoplan_heavy_rejected_total",
        "counter",
        "CPU-heavy requests refused with 503 after waiting --heavy-queue-timeout-ms.",
    ),
];

/// The cache's and the heavy queue's figures for `/metrics` ([`FIGURES`]).
fn samples(state: &AppState) -> Vec<Sample> {
    let cache = state.fields.stats();
    let heavy = &state.heavy;
    let values = [
        cache.bytes as f64,
        cache.budget as f64,
        cache.fields as f64,
        cache.evictions as f64,
        heavy.running() as f64,
        heavy.waiting() as f64,
        heavy.capacity() as f64,
        heavy.rejected() as f64,
    ];
    FIGURES
        .into_iter()
        .zip(values)
        .map(|((name, kind, help), value)| Sample {
            name,
            help,
            kind,
            value,
        })
        .collect()
}
