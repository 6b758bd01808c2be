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

/// The cache's and the heavy queue's figures for `/metrics`.
fn samples(state: &AppState) -> Vec<Sample> {
    let cache = state.fields.stats();
    let heavy = &state.heavy;
    let sample = |name, help, kind, value| Sample {
        name,
        help,
        kind,
        value,
    };
    vec![
        sample(
            "phenoplan_session_cache_bytes",
            "Estimated bytes of the cached field sessions and configurations.",
            "gauge",
            cache.bytes as f64,
        ),
        sample(
            "phenoplan_session_cache_budget_bytes",
            "The cache's bound (--cache-bytes).",
            "gauge",
            cache.budget as f64,
        ),
        sample(
            "phenoplan_session_cache_fields",
            "Fields with an entry in the cache.",
            "gauge",
            cache.fields as f64,
        ),
        sample(
            "phenoplan_session_cache_evictions_total",
            "Cache entries evicted to stay within --cache-bytes.",
            "counter",
            cache.evictions as f64,
        ),
        sample(
            "phenoplan_heavy_running",
            "CPU-heavy requests running now.",
            "gauge",
            heavy.running() as f64,
        ),
        sample(
            "phenoplan_heavy_waiting",
            "CPU-heavy requests waiting for a turn now.",
            "gauge",
            heavy.waiting() as f64,
        ),
        sample(
            "phenoplan_heavy_capacity",
            "CPU-heavy requests allowed at once (--max-concurrent-heavy).",
            "gauge",
            heavy.capacity() as f64,
        ),
        sample(
            "phenoplan_heavy_rejected_total",
            "CPU-heavy requests refused with 503 after waiting --heavy-queue-timeout-ms.",
            "counter",
            heavy.rejected() as f64,
        ),
    ]
}
