//! The live pages for people: `GET /` (the fields) and `GET /fields/{id}` (one field), their
//! data feed `GET /fields/{id}/live.json`, and the embedded assets under `/assets/`.
//!
//! The pages are one HTML shell each plus one script and one stylesheet, all compiled into the
//! binary (`page/`), so they work with no internet; a Content-Security-Policy keeps every
//! request on this server. The field page shows the maps (`map.svg`, two panels, any layer,
//! auto or fixed scale), the counts, the last plan (static plots in visit order, start and end
//! pose) and progress charts, and keeps itself current by polling `live.json` twice a
//! second with `If-None-Match`: an unchanged field costs two cheap store queries and a 304;
//! only a change (a new version or a new plan) reloads the summary and the maps.
//!
//! The shells hold no data and need no token; `live.json` sits behind the same bearer check as
//! `/v1`. With `--auth-token` the page asks for the token once, keeps it in the tab's
//! `sessionStorage` and sends it as `Authorization: Bearer` (never in a URL, no cookie, so no
//! cross-site request can use it).
//!
//! The progress history (mean posterior std, readings and the MAE of predictions sent with
//! truth, against version and planned distance) is [`super::progress`]'s: in memory, per field,
//! from the states this server has seen; it starts empty after a restart. [`with_asset_caching`] gives static responses (these assets, the Swagger
//! UI) an `ETag` and revalidation.

use std::collections::HashMap;
use std::sync::{Mutex, OnceLock};

use axum::Router;
use axum::body::Body;
use axum::extract::{Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::middleware::{Next, from_fn, from_fn_with_state};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use serde::{Deserialize, Serialize};

use super::dto::{KindBody, PlanBody, PlanResponse, PoseBody};
use super::error::ApiError;
use super::error::unknown_field;
use super::live::{Work, with_session_as};
use super::map::{if_none_match, not_modified, set_cache_headers};
use super::progress::ProgressPoint;
use super::state::AppState;

const INDEX_HTML: &str = include_str!("page/index.html");
const FIELD_HTML: &str = include_str!("page/field.html");
/// The `<head>` both pages share (`{{HEAD}}` in each), with their `{{TITLE}}`.
const HEAD_HTML: &str = include_str!("page/head.html");
/// The token form both pages show when the server asks for one (`{{LOGIN}}` in each).
const LOGIN_HTML: &str = include_str!("page/login.html");

/// `page` (one of the templates above) with its shared head and asset version filled in.
fn page_html(page: &str, title: &str) -> String {
    page.replace("{{HEAD}}", HEAD_HTML.trim_end())
        .replace("{{LOGIN}}", LOGIN_HTML.trim_end())
        .replace("{{TITLE}}", title)
        .replace("{{ASSET_VERSION}}", asset_version())
}
const LIVE_JS: &str = include_str!("page/live.js");
const LIVE_CSS: &str = include_str!("page/live.css");
const FAVICON_SVG: &str = include_str!("page/favicon.svg");

/// Keeps every request of the pages on this server.
const CSP: &str = "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

/// The last plan, as the page shows it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LivePlan {
    pub plan_id: i64,
    pub version: i64,
    pub created_at: String,
    pub strategy: String,
    pub length: usize,
    /// Static plots in visit order.
    pub static_plots: Vec<String>,
    pub start: PoseBody,
    pub end: PoseBody,
    pub complete: bool,
}

/// `GET /fields/{id}/live.json`: what the live page shows besides the maps.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LiveSummary {
    pub id: String,
    pub name: String,
    pub unit: Option<String>,
    pub version: i64,
    pub created_at: String,
    pub fitted: bool,
    pub plot_count: usize,
    pub holdout_count: usize,
    pub grid: [usize; 2],
    pub static_readings: usize,
    pub mobile_readings: usize,
    /// Plots with at least one reading.
    pub observed_plots: usize,
    pub fit_count: i64,
    pub plan_count: i64,
    pub mean_std: Option<f64>,
    pub last_plan: Option<LivePlan>,
    pub history: Vec<ProgressPoint>,
}

/// The page routes (outside `/v1` and the OpenAPI document; `live.json` behind the bearer check).
pub fn routes(state: AppState) -> Router {
    let feed = Router::new()
        .route("/fields/{id}/live.json", get(live_json))
        .route_layer(from_fn_with_state(
            state.auth.clone(),
            super::extract::require_bearer,
        ));
    let assets = Router::new()
        .route("/assets/{name}", get(asset))
        .layer(from_fn(cache_by_body));
    Router::new()
        .route("/", get(index_page))
        .route("/fields/{id}", get(field_page))
        .merge(feed)
        .with_state(state)
        .merge(assets)
}

/// A short content hash of the assets (their URLs carry it, so they can be cached for long).
fn asset_version() -> &'static str {
    static VERSION: OnceLock<String> = OnceLock::new();
    VERSION.get_or_init(|| {
        let all = [LIVE_JS, LIVE_CSS, FAVICON_SVG].concat();
        format!("{:016x}", super::convert::content_hash(all.as_bytes()))
    })
}

fn html(body: String) -> Response {
    let mut response = (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        body,
    )
        .into_response();
    let headers = response.headers_mut();
    headers.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    headers.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    headers.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    response
}

fn escape_html(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

/// `GET /`: the list of fields (filled in by the script).
async fn index_page() -> Response {
    html(page_html(INDEX_HTML, "phenoplan: fields"))
}

/// `GET /fields/{id}`: the live page of one field. Without a token configured an unknown field
/// is a 404; with one the shell is served and the page asks for the token (whether a field
/// exists is itself protected).
async fn field_page(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Response, ApiError> {
    super::extract::check_field_id(&id)?;
    if state.auth.0.is_none() && state.store.field_version(&id).await?.is_none() {
        return Err(unknown_field(&id));
    }
    Ok(html(
        page_html(FIELD_HTML, "phenoplan: field").replace("{{FIELD_ID}}", &escape_html(&id)),
    ))
}

#[derive(Deserialize)]
struct AssetQuery {
    v: Option<String>,
}

/// `GET /assets/{name}`: the embedded script, stylesheet and icon. Requested with the current
/// `?v=` they are immutable; otherwise they are revalidated.
async fn asset(Path(name): Path<String>, Query(query): Query<AssetQuery>) -> Response {
    let (body, content_type) = match name.as_str() {
        "live.js" => (LIVE_JS, "text/javascript; charset=utf-8"),
        "live.css" => (LIVE_CSS, "text/css; charset=utf-8"),
        "favicon.svg" => (FAVICON_SVG, "image/svg+xml"),
        _ => {
            return ApiError::not_found(format!("no asset named {name:?}")).into_response();
        }
    };
    let cache = if query.v.as_deref() == Some(asset_version()) {
        "public, max-age=31536000, immutable"
    } else {
        "no-cache"
    };
    (
        [
            (header::CONTENT_TYPE, content_type),
            (header::CACHE_CONTROL, cache),
        ],
        body,
    )
        .into_response()
}

/// Adds an `ETag` (a hash of the body) to successful GET responses that have none and answers
/// a matching `If-None-Match` with 304; adds `Cache-Control: no-cache` unless one is set. For
/// static content (the assets, the Swagger UI), whose bodies are in memory anyway. The tag of
/// each path is remembered, so a revalidation costs no hashing.
pub async fn cache_by_body(request: Request, next: Next) -> Response {
    static TAGS: OnceLock<Mutex<HashMap<String, String>>> = OnceLock::new();
    let tags = TAGS.get_or_init(Mutex::default);
    let is_get = request.method() == axum::http::Method::GET;
    let key = request.uri().to_string();
    let known = tags
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner)
        .get(&key)
        .cloned();
    if is_get
        && let Some(tag) = &known
        && if_none_match(request.headers(), tag)
    {
        return not_modified(tag);
    }
    let response = next.run(request).await;
    if !is_get || response.status() != StatusCode::OK {
        return response;
    }
    let (mut parts, body) = response.into_parts();
    let Ok(bytes) = axum::body::to_bytes(body, 64 << 20).await else {
        return ApiError::internal("a static response could not be read").into_response();
    };
    let tag = match parts.headers.get(header::ETAG) {
        Some(tag) => tag.to_str().unwrap_or_default().to_string(),
        None => format!("\"s-{:016x}\"", super::convert::content_hash(&bytes)),
    };
    if let Ok(value) = HeaderValue::from_str(&tag) {
        parts.headers.insert(header::ETAG, value);
    }
    if !parts.headers.contains_key(header::CACHE_CONTROL) {
        parts
            .headers
            .insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    }
    let mut tags = tags
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    if tags.len() < 1024 {
        tags.insert(key, tag);
    }
    drop(tags);
    Response::from_parts(parts, Body::from(bytes))
}

/// [`cache_by_body`] around a router of static content (the Swagger UI).
pub fn with_asset_caching(router: Router) -> Router {
    router.layer(from_fn(cache_by_body))
}

/// The feed's entity tag: the field version, the robots' latest plans ([`super::convert::team_tag`])
/// and the errors recorded.
fn live_etag(version: i64, team: u64, errors: u64) -> String {
    format!("\"live-{version}-{team:016x}-{errors}\"")
}

/// `GET /fields/{id}/live.json`: counts, the last plan, the mean posterior std and the progress
/// history; 304 when `If-None-Match` names the current version, plan and recorded errors.
async fn live_json(
    State(state): State<AppState>,
    Path(id): Path<String>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    super::extract::check_field_id(&id)?;
    let Some(version) = state.store.field_version(&id).await? else {
        state.progress.forget(&id);
        return Err(unknown_field(&id));
    };
    let last_plan = state.store.last_plan(&id).await?;
    let team = super::convert::team_tag(&state.store.latest_plans(&id).await?);
    let errors = state.progress.errors_recorded(&id);
    let etag = live_etag(version, team, errors);
    if if_none_match(&headers, &etag) {
        return Ok(not_modified(&etag));
    }
    let stored = state
        .store
        .get_field(&id)
        .await?
        .ok_or_else(|| unknown_field(&id))?;
    let meta = state.field_meta(&id).await?;
    let fitted = stored.hyperparameters_json.is_some();
    let work = if fitted {
        Work::Predict {
            plots: meta.config.plots.len(),
        }
    } else {
        Work::Light
    };
    let (counts, seen) = with_session_as(&state, &id, None, work, |session, _meta, budget| {
        Ok(session_counts(session, budget)?)
    })
    .await?;
    let SessionCounts {
        static_readings,
        mobile_readings,
        observed_plots,
        holdout_count,
        mean_std,
    } = counts;
    let last = last_plan.as_ref().and_then(stored_live_plan);
    let history = state.progress.record(
        &id,
        last.as_ref().map(|p| (p.plan_id, p.length)),
        ProgressPoint {
            mean_std,
            ..ProgressPoint::counts(seen, static_readings, mobile_readings)
        },
    );
    let summary = LiveSummary {
        id: id.clone(),
        name: stored.name.clone(),
        unit: meta.config.unit.clone(),
        version: seen,
        created_at: stored.created_at.clone(),
        fitted,
        plot_count: meta.config.plots.len(),
        holdout_count,
        grid: [meta.grid.0, meta.grid.1],
        static_readings,
        mobile_readings,
        observed_plots,
        fit_count: stored.fit_count,
        plan_count: stored.plan_count,
        mean_std,
        last_plan: last,
        history,
    };
    let etag = live_etag(seen, team, state.progress.errors_recorded(&id));
    let mut response = axum::Json(summary).into_response();
    set_cache_headers(response.headers_mut(), &etag);
    Ok(response)
}

/// What the live summary counts in a field's session.
struct SessionCounts {
    static_readings: usize,
    mobile_readings: usize,
    /// Plots with at least one reading.
    observed_plots: usize,
    holdout_count: usize,
    /// Mean posterior std over the non-holdout plots (None: no model yet).
    mean_std: Option<f64>,
}

fn session_counts(
    session: &crate::session::FieldSession,
    budget: &crate::work::WorkBudget,
) -> Result<SessionCounts, crate::session::SessionError> {
    let n = session.plot_count();
    let counts = session.reading_counts();
    let holdout: std::collections::HashSet<usize> = session.holdout_plots().into_iter().collect();
    let mean_std = if session.is_fitted() {
        let plots: Vec<usize> = (0..n).filter(|p| !holdout.contains(p)).collect();
        let predictions = session.predict(&plots, budget)?;
        let sum: f64 = predictions.iter().map(|p| p.variance.max(0.0).sqrt()).sum();
        (!predictions.is_empty()).then(|| sum / predictions.len() as f64)
    } else {
        None
    };
    Ok(SessionCounts {
        static_readings: counts.static_readings,
        mobile_readings: counts.mobile_readings,
        observed_plots: counts.observed_plots,
        holdout_count: holdout.len(),
        mean_std,
    })
}

/// The latest stored plan as the page shows it (None when its JSON does not parse).
fn stored_live_plan(stored: &crate::store::StoredPlan) -> Option<LivePlan> {
    let response: PlanResponse = serde_json::from_str(&stored.response_json).ok()?;
    let request: PlanBody = serde_json::from_str(&stored.request_json).ok()?;
    Some(live_plan(
        stored.id,
        stored.created_at.clone(),
        &request,
        &response,
    ))
}

fn strategy_name(request: &PlanBody) -> String {
    serde_json::to_value(request.strategy.unwrap_or_default())
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

fn live_plan(
    plan_id: i64,
    created_at: String,
    request: &PlanBody,
    response: &PlanResponse,
) -> LivePlan {
    let end_cell = response.path.last().copied().unwrap_or(request.pose.cell);
    LivePlan {
        plan_id,
        version: response.version,
        created_at,
        strategy: strategy_name(request),
        length: response.length,
        static_plots: response
            .observations
            .iter()
            .filter(|o| o.kind == KindBody::Static)
            .map(|o| o.plot_id.clone())
            .collect(),
        start: request.pose,
        end: PoseBody {
            cell: end_cell,
            heading: response.end_heading,
        },
        complete: response.complete,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn html_escapes_and_hashes_are_stable() {
        assert_eq!(escape_html("<a\"'&>"), "&lt;a&quot;&#39;&amp;&gt;");
        assert_eq!(
            super::super::convert::content_hash(b""),
            0xcbf2_9ce4_8422_2325
        );
        assert_eq!(asset_version().len(), 16);
        assert!(FIELD_HTML.contains("{{FIELD_ID}}") && HEAD_HTML.contains("{{ASSET_VERSION}}"));
        let index = page_html(INDEX_HTML, "phenoplan: fields");
        assert!(
            index.starts_with("<!doctype html>") && !index.contains("{{"),
            "{index}"
        );
        assert!(index.contains("<title>phenoplan: fields</title>"));
        let field = page_html(FIELD_HTML, "phenoplan: field");
        assert!(!field.contains("{{HEAD}}") && !field.contains("{{TITLE}}"));
        assert!(index.contains(r#"<form id="login""#) && field.contains(r#"<form id="login""#));
    }
}
