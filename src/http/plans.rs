//! `GET /v1/fields/{id}/plans` (paged), `GET /v1/fields/{id}/plans/{plan_id}` and
//! `POST .../plans/{plan_id}/done` and `/abandon`: the robots' plans and their lifecycle
//! (DESIGN.md section 10).
//!
//! A plan is made by `POST .../plan` ([`super::plan`]); here it is read with its status as of
//! now (expiry is evaluated by the database's clock, so every instance agrees) and its pending
//! observations, and ended by its robot. An id that is not one of the field's plans is 404;
//! ending a plan that is not active is 409 `plan-not-active` and changes nothing.

use axum::Json;
use axum::extract::{Path, State};

use super::convert;
use super::dto::{PlanListStatus, PlanPage, PlanResponse, PlansQuery};
use super::error::{ApiError, Problem};
use super::extract::{ApiQuery, check_field_id, check_robot_id, page_bounds};
use super::state::AppState;
use crate::store::{PlanQuery, PlanStatus};
use utoipa::{IntoParams, IntoResponses};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// This resource's routes, merged into `/v1` by [`super::router`].
pub(super) fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(list_plans))
        .routes(routes!(get_plan))
        .routes(routes!(finish_plan_done))
        .routes(routes!(abandon_plan))
}

const DEFAULT_PAGE: usize = 100;

/// The path of one of the field's plans, as the spec describes it (the handlers read the plan
/// id as text, so one that is not a number is a 404 like any unknown plan).
#[derive(IntoParams)]
#[into_params(parameter_in = Path)]
#[allow(dead_code)] // read by the spec only
struct PlanPath {
    /// Field id
    id: String,
    /// Plan id (`plan_id` of the plan's response)
    plan_id: i64,
}

/// The refusals of `done` and `abandon`.
#[derive(IntoResponses)]
#[allow(dead_code)] // read by the spec only
enum EndPlanRefusal {
    #[response(
        status = 404,
        description = "Unknown field, or no such plan on this field",
        content_type = "application/problem+json"
    )]
    NotFound(Problem),
    #[response(
        status = 409,
        description = "The plan is not active (urn:phenoplan:problem:plan-not-active); nothing changed",
        content_type = "application/problem+json"
    )]
    NotActive(Problem),
}

/// Page through the field's plans (the active ones by default) in id order.
#[utoipa::path(get, path = "/v1/fields/{id}/plans", tag = "plans",
    params(("id" = String, Path, description = "Field id"), PlansQuery),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "One page of plans, each with its status now and its pending observations", body = PlanPage),
        (status = 422, description = "Bad status, robot_id, limit or cursor", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn list_plans(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiQuery(query): ApiQuery<PlansQuery>,
) -> Result<Json<PlanPage>, ApiError> {
    check_field_id(&id)?;
    let page = page_bounds(&query, DEFAULT_PAGE, state.limits.max_page)?;
    if let Some(robot) = &query.robot_id {
        check_robot_id(robot, "/robot_id")?;
    }
    let active_only = query.status.unwrap_or_default() == PlanListStatus::Active;
    let query = PlanQuery {
        active_only,
        robot_id: query.robot_id.clone(),
        after_id: page.after,
        limit: page.fetch(),
    };
    let rows = state.store.plans(&id, query).await?;
    let (rows, next) = page.split(rows, |p| p.id);
    let plans = rows
        .iter()
        .map(convert::plan_resource)
        .collect::<Result<_, _>>()?;
    Ok(Json(PlanPage { plans, next }))
}

/// One plan of the field, with its status now and its pending observations.
#[utoipa::path(get, path = "/v1/fields/{id}/plans/{plan_id}", tag = "plans",
    params(PlanPath), security(("bearer" = [])),
    responses(
        (status = 200, description = "The plan", body = PlanResponse),
        (status = 404, description = "Unknown field, or no such plan on this field", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn get_plan(
    State(state): State<AppState>,
    Path((id, plan_id)): Path<(String, String)>,
) -> Result<Json<PlanResponse>, ApiError> {
    check_field_id(&id)?;
    let plan_id = parse_plan_id(&id, &plan_id)?;
    let stored = state
        .store
        .plan(&id, plan_id)
        .await?
        .ok_or_else(|| unknown_plan(&id, plan_id))?;
    Ok(Json(convert::plan_resource(&stored)?))
}

/// The robot has finished the plan: it stops conditioning and constraining other plans.
#[utoipa::path(post, path = "/v1/fields/{id}/plans/{plan_id}/done", tag = "plans",
    params(PlanPath), security(("bearer" = [])),
    responses((status = 200, description = "The plan, now done", body = PlanResponse), EndPlanRefusal))]
pub async fn finish_plan_done(
    State(state): State<AppState>,
    Path((id, plan_id)): Path<(String, String)>,
) -> Result<Json<PlanResponse>, ApiError> {
    finish(&state, &id, &plan_id, PlanStatus::Done).await
}

/// The robot gives the plan up: it stops conditioning and constraining other plans.
#[utoipa::path(post, path = "/v1/fields/{id}/plans/{plan_id}/abandon", tag = "plans",
    params(PlanPath), security(("bearer" = [])),
    responses((status = 200, description = "The plan, now abandoned", body = PlanResponse), EndPlanRefusal))]
pub async fn abandon_plan(
    State(state): State<AppState>,
    Path((id, plan_id)): Path<(String, String)>,
) -> Result<Json<PlanResponse>, ApiError> {
    finish(&state, &id, &plan_id, PlanStatus::Abandoned).await
}

async fn finish(
    state: &AppState,
    id: &str,
    plan_id: &str,
    status: PlanStatus,
) -> Result<Json<PlanResponse>, ApiError> {
    check_field_id(id)?;
    let plan_id = parse_plan_id(id, plan_id)?;
    let stored = state.store.finish_plan(id, plan_id, status).await?;
    tracing::info!(field = %id, plan = plan_id, status = status.as_str(), "plan finished");
    Ok(Json(convert::plan_resource(&stored)?))
}

/// A plan id from the path; one that is not an id names no plan (404).
fn parse_plan_id(field: &str, plan_id: &str) -> Result<i64, ApiError> {
    plan_id
        .parse::<i64>()
        .ok()
        .filter(|&p| p > 0)
        .ok_or_else(|| ApiError::not_found(format!("no plan {plan_id:?} on field {field:?}")))
}

fn unknown_plan(field: &str, plan_id: i64) -> ApiError {
    ApiError::not_found(format!("no plan {plan_id} on field {field:?}"))
}
