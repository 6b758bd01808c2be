//! Liveness (`/healthz`: the process answers), readiness (`/readyz`: the store answers a ping)
//! and the Prometheus scrape (`/metrics`). None of them needs authentication.

use axum::Json;
use axum::extract::State;
use axum::http::header;
use axum::response::IntoResponse;

use super::dto::{Health, Ready};
use super::error::{ApiError, Problem};
use super::state::AppState;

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
        (status = 503, description = "The store is not reachable", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn readyz(State(state): State<AppState>) -> Result<Json<Ready>, ApiError> {
    state.store.ping().await.map_err(|e| {
        tracing::warn!(error = %e, "readiness check failed");
        ApiError::unavailable(format!(
            "the {} store does not answer",
            state.store.backend()
        ))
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
        state.metrics.render(fields),
    )
}
