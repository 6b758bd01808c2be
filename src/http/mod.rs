//! The HTTP service (axum): router, layers, handlers, problem+json errors, auth, OpenAPI.
//!
//! [`router`] merges one small router per resource, adds the layers once (request id, tracing,
//! metrics, problem+json for every error status, panic catcher, timeout, body limit, gzip/br
//! compression) and takes a single [`AppState`]; [`page`] adds the live pages for people.
//! [`openapi`] is the spec generated from the same route list, so the two never drift. [`serve`] opens the store, binds, and calls [`run`] until SIGTERM or Ctrl-C;
//! [`run`] serves through [`server`] (connection limit, header-read and idle timeouts) and
//! shuts down within `--shutdown-timeout-ms`. Handlers do no numerics themselves: fitting and
//! planning run on `spawn_blocking`, heavy work behind the [`admission`] queue.

mod admission;
mod cache;
pub mod config;
mod convert;
mod dto;
mod error;
mod extract;
mod fields;
mod fit;
mod health;
mod live;
mod map;
mod measurements;
mod metrics;
mod openapi;
mod page;
mod plan;
mod plans;
mod png;
mod predict;
mod progress;
mod robots;
mod server;
mod state;

use std::any::Any;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::{Request, StatusCode, header};
use axum::middleware::{from_fn_with_state, map_response};
use axum::response::{IntoResponse, Response};
use tower::ServiceBuilder;
use tower_http::LatencyUnit;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;
use tower_http::request_id::{
    MakeRequestUuid, PropagateRequestIdLayer, RequestId, SetRequestIdLayer,
};
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::{DefaultOnResponse, TraceLayer};
use utoipa::OpenApi as _;
use utoipa_axum::router::OpenApiRouter;
use utoipa_swagger_ui::SwaggerUi;

pub use config::{Limits, LogFormat, ServeArgs};
use error::ApiError;

pub use dto::SCHEMA_MAX_ABS;
pub use state::AppState;

/// The `/v1` routes (all behind the bearer check when a token is configured): one router per
/// resource, merged.
fn v1_routes() -> OpenApiRouter<AppState> {
    fields::routes()
        .merge(measurements::routes())
        .merge(fit::routes())
        .merge(plan::routes())
        .merge(plans::routes())
        .merge(robots::routes())
        .merge(predict::routes())
        .merge(map::routes())
}

/// Unauthenticated operational routes.
fn ops_routes() -> OpenApiRouter<AppState> {
    health::routes()
}

/// The OpenAPI document of the service (what `/openapi.json` serves and api/openapi.json holds).
pub fn openapi() -> utoipa::openapi::OpenApi {
    openapi::finish(
        OpenApiRouter::with_openapi(openapi::ApiDoc::openapi())
            .merge(v1_routes())
            .merge(ops_routes())
            .into_openapi(),
    )
}

/// The complete application: routes, docs, layers.
pub fn router(state: AppState) -> Router {
    let v1 = v1_routes().route_layer(from_fn_with_state(
        state.auth.clone(),
        extract::require_bearer,
    ));
    let (routes, api) = OpenApiRouter::with_openapi(openapi::ApiDoc::openapi())
        .merge(v1)
        .merge(ops_routes())
        .split_for_parts();
    let app = routes
        .with_state(state.clone())
        .merge(page::routes(state.clone()))
        .merge(page::with_asset_caching(
            SwaggerUi::new("/docs")
                .url("/openapi.json", openapi::finish(api))
                .into(),
        ));
    with_layers(app, &state.limits, state.metrics.clone())
}

/// Adds the fallback and every layer to `app` (shared by [`router`] and the layer tests).
fn with_layers(app: Router, limits: &Limits, metrics: std::sync::Arc<metrics::Metrics>) -> Router {
    let app = app
        .fallback(|| async { ApiError::from_status(StatusCode::NOT_FOUND) })
        .layer(DefaultBodyLimit::max(limits.max_body_bytes))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            limits.request_timeout(),
        ))
        .layer(CatchPanicLayer::custom(panic_response))
        .layer(map_response(problem_for_bare_errors))
        .layer(from_fn_with_state(metrics, metrics::track))
        .layer(CompressionLayer::new());
    app.layer(
        ServiceBuilder::new()
            .layer(SetRequestIdLayer::x_request_id(MakeRequestUuid))
            .layer(TraceLayer::new_for_http().on_response(DefaultOnResponse::new().level(tracing::Level::INFO).latency_unit(LatencyUnit::Micros)).make_span_with(|request: &Request<_>| {
                let id = request
                    .extensions()
                    .get::<RequestId>()
                    .and_then(|id| id.header_value().to_str().ok())
                    .unwrap_or("-");
                tracing::info_span!("request", method = %request.method(), path = %request.uri().path(), request_id = %id)
            }))
            .layer(PropagateRequestIdLayer::x_request_id()),
    )
}

/// A panic in a handler becomes a 500 problem+json (the message is logged, not sent).
fn panic_response(payload: Box<dyn Any + Send + 'static>) -> Response {
    let message = payload
        .downcast_ref::<String>()
        .map(String::as_str)
        .or_else(|| payload.downcast_ref::<&str>().copied())
        .unwrap_or("non-string panic payload");
    ApiError::internal(format!("handler panicked: {message}")).into_response()
}

/// Error statuses produced outside the handlers (405, 408, axum rejections) get a problem+json
/// body too, keeping their other headers (e.g. `Allow`).
async fn problem_for_bare_errors(response: Response) -> Response {
    let status = response.status();
    let is_problem = response
        .headers()
        .get(header::CONTENT_TYPE)
        .is_some_and(|v| v.as_bytes().starts_with(error::PROBLEM_JSON.as_bytes()));
    if !(status.is_client_error() || status.is_server_error()) || is_problem {
        return response;
    }
    let (parts, _) = response.into_parts();
    let mut problem = ApiError::from_status(status).into_response();
    for (name, value) in parts.headers.iter() {
        if name != header::CONTENT_TYPE && name != header::CONTENT_LENGTH {
            problem.headers_mut().insert(name.clone(), value.clone());
        }
    }
    problem
}

/// Opens the store, binds `args.listen` and serves until SIGTERM or Ctrl-C.
pub async fn serve(args: ServeArgs) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    args.check_exposure()?;
    let store = crate::store::open(&args.database).await?;
    let listener = tokio::net::TcpListener::bind(args.listen)
        .await
        .map_err(|e| format!("cannot listen on {}: {e}", args.listen))?;
    let addr = listener.local_addr()?;
    if args.token().is_none() {
        tracing::warn!(%addr, "authentication is off (no --auth-token); /v1 is open to anyone who can reach this address");
    }
    tracing::info!(%addr, store = store.backend(), "phenoplan listening");
    let state = AppState::new(store, args.limits.clone(), args.token().map(str::to_string));
    run(listener, state, shutdown_signal()).await?;
    tracing::info!("phenoplan stopped");
    Ok(())
}

/// Serves `state` on an already bound listener until `shutdown` completes, then shuts down
/// gracefully: no new connections or session work, every connection finishes its current
/// request and closes; heavy work still running halfway through `--shutdown-timeout-ms` is
/// cancelled; at the timeout this returns even if some work has not stopped (the caller should
/// then exit without waiting for blocking threads).
pub async fn run(
    listener: tokio::net::TcpListener,
    state: AppState,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> std::io::Result<()> {
    let limits = state.limits.clone();
    let server = server::Server::new(&limits, state.metrics.clone());
    server
        .accept_until(listener, router(state.clone()), shutdown)
        .await;
    state.work.stop_accepting();
    state.heavy.close();
    let grace = limits.shutdown_timeout();
    let half = grace / 2;
    if !server.drained_within(half).await {
        let cancelled = state.work.cancel_all();
        tracing::info!(
            cancelled,
            connections = server.open_connections(),
            "shutdown: cancelled the work still running"
        );
        if !server.drained_within(grace - half).await {
            tracing::warn!(
                connections = server.open_connections(),
                timeout_ms = limits.shutdown_timeout_ms,
                "shutdown timeout reached with requests still open; stopping anyway"
            );
        }
    }
    Ok(())
}

async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(e) = tokio::signal::ctrl_c().await {
            tracing::warn!(error = %e, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(e) => {
                tracing::warn!(error = %e, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! {
        _ = ctrl_c => tracing::info!("Ctrl-C received, shutting down"),
        _ = term => tracing::info!("SIGTERM received, shutting down"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::body::Body;
    use axum::routing::get;
    use tower::ServiceExt;

    fn app() -> Router {
        let limits = Limits {
            request_timeout_ms: 50,
            ..Limits::default()
        };
        let routes = Router::new()
            .route(
                "/panic",
                get(|| async {
                    if std::hint::black_box(true) {
                        panic!("boom");
                    }
                    "unreachable"
                }),
            )
            .route(
                "/slow",
                get(|| async {
                    tokio::time::sleep(std::time::Duration::from_secs(5)).await;
                    "late"
                }),
            );
        with_layers(routes, &limits, Default::default())
    }

    async fn problem(uri: &str) -> (StatusCode, serde_json::Value, bool) {
        let response = app()
            .oneshot(Request::get(uri).body(Body::empty()).unwrap())
            .await
            .unwrap();
        let status = response.status();
        let is_problem = response.headers()[header::CONTENT_TYPE] == error::PROBLEM_JSON;
        let has_id = response.headers().contains_key("x-request-id");
        let bytes = axum::body::to_bytes(response.into_body(), 1 << 20)
            .await
            .unwrap();
        let body: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        assert!(has_id, "x-request-id on {uri}");
        (status, body, is_problem)
    }

    #[tokio::test]
    async fn a_panic_is_a_500_problem_without_the_message() {
        let (status, body, is_problem) = problem("/panic").await;
        assert_eq!(status, StatusCode::INTERNAL_SERVER_ERROR);
        assert!(is_problem);
        assert_eq!(body["status"], 500);
        assert!(!body["detail"].as_str().unwrap().contains("boom"));
    }

    #[tokio::test]
    async fn a_slow_request_is_a_408_problem() {
        let (status, body, is_problem) = problem("/slow").await;
        assert_eq!(status, StatusCode::REQUEST_TIMEOUT);
        assert!(is_problem);
        assert_eq!(body["type"], "urn:phenoplan:problem:timeout");
    }

    #[tokio::test]
    async fn an_unknown_route_is_a_404_problem() {
        let (status, body, is_problem) = problem("/nowhere").await;
        assert_eq!(status, StatusCode::NOT_FOUND);
        assert!(is_problem);
        assert_eq!(body["status"], 404);
    }
}
