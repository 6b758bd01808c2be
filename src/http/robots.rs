//! `GET /v1/fields/{id}/robots`: the robots that have planned on a field, each with its latest
//! plan and its last known pose (the end of that plan's path, DESIGN.md section 10), for maps
//! and dashboards that draw a team.

use axum::Json;
use axum::extract::{Path, State};

use super::convert;
use super::dto::{PoseBody, RobotBody, RobotList};
use super::error::ApiError;
use super::extract::check_field_id;
use super::state::AppState;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// This resource's routes, merged into `/v1` by [`super::router`].
pub(super) fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(list_robots))
}

/// The field's robots, by robot id: each one's latest plan, its status and where it ends.
#[utoipa::path(get, path = "/v1/fields/{id}/robots", tag = "plans",
    params(("id" = String, Path, description = "Field id")),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Every robot that has planned on the field", body = RobotList),
    ))]
pub async fn list_robots(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<Json<RobotList>, ApiError> {
    check_field_id(&id)?;
    let latest = state.store.latest_plans(&id).await?;
    let robots = latest
        .iter()
        .map(|stored| {
            let plan = convert::plan_resource(stored)?;
            let cell = *plan.path.last().ok_or_else(|| {
                ApiError::internal(format!("stored plan {} has an empty path", stored.id))
            })?;
            Ok(RobotBody {
                robot_id: plan.robot_id,
                plan_id: plan.plan_id,
                status: plan.status,
                pose: PoseBody {
                    cell,
                    heading: plan.end_heading,
                },
                planned_at: plan.created_at,
            })
        })
        .collect::<Result<_, ApiError>>()?;
    Ok(Json(RobotList { robots }))
}
