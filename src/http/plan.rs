//! `POST /v1/fields/{id}/plan`: the next batch of static plots and the path through them, for
//! one robot of a team (DESIGN.md section 10).
//!
//! The request's limits are checked against the server's (422 with a pointer); the session is
//! caught up and taken as a snapshot, so the search runs on a blocking thread without the
//! field's lock (predict, map and ingest on the field go on meanwhile). The other robots'
//! plans, read from the store in one snapshot, constrain the search: their active plans'
//! pending observations count as taken and their pending static plots are not candidates, and
//! (unless `corridors: shared`) the corridor segments on their active paths and where each last
//! stopped are blocked (409 `conflict` naming those plans when no plan avoids them), and (unless
//! `territory: field`) the static plots are chosen among the plots nearer to this robot than to
//! where each other robot stops next. The plan is
//! then committed in one store transaction with the field locked, superseding the robot's
//! previous plan; if another plan was committed since the snapshot, the plan is made again on
//! the new state (at most [`COMMIT_ATTEMPTS`] times, then 409 `conflict`). `If-Match:
//! <version>` plans only against that version (412 otherwise). An unfitted field answers 409
//! `not-fitted`.

use std::time::{Duration, Instant};

use axum::Json;
use axum::extract::{Path, State};

use super::config::DEFAULT_PLAN_TTL_S;
use super::convert;
use super::dto::{CorridorsBody, PlanBody, PlanResponse, PlannedObservation, TerritoryBody};
use super::error::{ApiError, Problem, pointer};
use super::extract::{ApiJson, ETag, IfMatch, check_robot_id};
use super::live::{Snapshot, run_heavy, session_snapshot};
use super::state::AppState;
use crate::field::{Cell, Pose};
use crate::plan::{PathObservation, Plan, PlanRequest};
use crate::session::{FieldSession, SessionError, TeamConstraints};
use crate::store::{DEFAULT_ROBOT, NewPlan, PlanClaim, PlanSnapshot, StoreError};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// This resource's routes, merged into `/v1` by [`super::router`].
pub(super) fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(plan))
}

const DEFAULT_P: i64 = 4;

/// How many times a plan is made before a request gives up on plans committed meanwhile (each
/// round commits at least one plan, so this many concurrent requests all succeed).
pub const COMMIT_ATTEMPTS: usize = 8;

/// Plan the next batch.
#[utoipa::path(post, path = "/v1/fields/{id}/plan", tag = "model", security(("bearer" = [])),
    params(
        ("id" = String, Path, description = "Field id"),
        ("If-Match" = Option<String>, Header, nullable = false, pattern = r#"^(\*|(W/)?"[0-9]{1,18}"|[0-9]{1,18})$"#, description = "Plan only if the field is at this version: its ETag (`\"7\"`) or the bare version (`7`); `*` matches any"),
    ),
    request_body = PlanBody,
    responses(
        (status = 200, description = "The plan (stored, active)", body = PlanResponse,
            headers(("etag" = String, description = "The field version the plan was computed against, as a strong entity tag"))),
        (status = 409, description = "The field has no hyperparameters yet (urn:phenoplan:problem:not-fitted), or (urn:phenoplan:problem:conflict) the pose lies in a corridor segment another robot has reserved, no static plot can be reached around the reserved ones, or other robots' plans kept being committed first", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid request: p above the eligible plots, slack, ttl_s, robot_id or limits out of range, pose not free, no path", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn plan(
    State(state): State<AppState>,
    Path(id): Path<String>,
    if_match: IfMatch,
    ApiJson(body): ApiJson<PlanBody>,
) -> Result<(ETag, Json<PlanResponse>), ApiError> {
    let request = plan_request(&body, &state)?;
    let robot = plan_robot(&body, &state)?;
    let expect_version = if_match.version()?;
    let request_json = serde_json::to_string(&body).map_err(ApiError::internal)?;
    for attempt in 1..=COMMIT_ATTEMPTS {
        let started = Instant::now();
        // The session and the other robots' plans are read at once (the stale check at the
        // commit covers a plan committed in between).
        let ((snapshot, version), plans) =
            tokio::try_join!(session_snapshot(&state, &id, expect_version), async {
                Ok(state.store.plan_snapshot(&id, &robot.robot_id).await?)
            },)?;
        let read_ms = ms_since(started);
        let (team, conditioned_on, reserving) = conditioning(&plans, &snapshot, &body)?;
        if !snapshot.session.is_fitted() {
            return Err(convert::not_fitted(&id));
        }
        let request = with_measured_traits(&request, &body, &snapshot.session)?;
        let mut response = search(&state, snapshot.session, request, team, reserving).await?;
        let search_ms = ms_since(started) - read_ms;
        response.version = version;
        response.robot_id = robot.robot_id.clone();
        state
            .metrics
            .record_plan(Duration::from_secs_f64(response.elapsed_ms / 1e3));
        let claim = PlanClaim {
            conditioned_on,
            after_plan: Some(plans.latest_plan),
            observations: response
                .observations
                .iter()
                .map(|o| (o.plot_id.clone(), convert::kind(o.kind)))
                .collect(),
            ..robot.clone()
        };
        let new = NewPlan {
            version,
            request_json: request_json.clone(),
            response_json: serde_json::to_string(&response).map_err(ApiError::internal)?,
        };
        match state.store.commit_plan(&id, new, claim).await {
            Ok(stored) => {
                // The answer as stored (`response_json` is `response`), with its lifecycle.
                let response = convert::with_lifecycle(response, &stored);
                let total_ms = ms_since(started);
                tracing::debug!(field = %id, plan = response.plan_id, read_ms, search_ms,
                    commit_ms = total_ms - read_ms - search_ms, total_ms, "plan request time split");
                tracing::info!(field = %id, plan = response.plan_id, robot = %response.robot_id,
                    length = response.length, candidates = response.candidates, complete = response.complete,
                    elapsed_ms = response.elapsed_ms, attempt, "planned");
                return Ok((ETag(response.version), Json(response)));
            }
            Err(StoreError::Stale { latest }) => {
                tracing::debug!(field = %id, latest, attempt, "another plan was committed meanwhile; planning again");
            }
            Err(e) => return Err(e.into()),
        }
    }
    Err(ApiError::conflict(
        "conflict",
        format!(
            "other robots' plans were committed on field {id} while this one was made, {COMMIT_ATTEMPTS} times; retry"
        ),
    ))
}

/// What the other robots' plans (`plans`, the robot's own are not in it) ask of this one:
/// their active plans' pending observations (as plot indices); unless `corridors` are shared,
/// the cells of their active paths still ahead of them (from their last measured observation
/// on) and where each last stopped; unless the `territory` is the whole field, where each will
/// stop next (the end pose of its latest plan); with the ids of their active plans
/// (`conditioned_on`) and of every plan that reserves a cell (named when no plan avoids them).
fn conditioning(
    plans: &PlanSnapshot,
    snapshot: &Snapshot,
    body: &PlanBody,
) -> Result<(TeamConstraints, Vec<i64>, Vec<i64>), ApiError> {
    let (session, meta) = (&snapshot.session, &snapshot.meta);
    let others = &plans.active;
    // Each active plan's stored answer, read once.
    let answers: Vec<PlanResponse> = others
        .iter()
        .map(convert::plan_resource)
        .collect::<Result<_, _>>()?;
    let specs = session.config().trait_specs();
    let (mut pending, mut pending_traits) = (Vec::new(), Vec::new());
    for (plan, answer) in others.iter().zip(&answers) {
        // The traits the plan reads (its answer names them; none: a plan from before traits
        // were planned, which read every trait).
        let reads: Vec<usize> = answer
            .measures
            .iter()
            .filter_map(|name| specs.iter().position(|t| &t.name == name))
            .collect();
        for o in plan.pending() {
            if let Some(plot) = meta.plot_index(&o.plot_id) {
                pending.push(PathObservation { plot, kind: o.kind });
                pending_traits.push(reads.clone());
            }
        }
    }
    let stops: Vec<PlanResponse> = plans
        .latest_per_robot
        .iter()
        .map(convert::plan_resource)
        .collect::<Result<_, _>>()?;
    let mut reserved = Vec::new();
    let mut reserving = Vec::new();
    if body.corridors.unwrap_or_default() == CorridorsBody::Reserved {
        for (plan, answer) in others.iter().zip(&answers) {
            let path: Vec<Cell> = answer.path.iter().map(|&[r, c]| (r, c)).collect();
            let measured: Vec<bool> = plan
                .observations
                .iter()
                .map(|o| o.measured_seq.is_some())
                .collect();
            reserved.extend_from_slice(session.remaining_path(&path, &measured));
            reserving.push(plan.id);
        }
        for plan in &stops {
            if let Some(&[r, c]) = plan.path.last() {
                reserved.push((r, c));
                reserving.push(plan.plan_id);
            }
        }
        reserving.sort_unstable();
        reserving.dedup();
    }
    let anchors = match body.territory.unwrap_or_default() {
        TerritoryBody::Nearest => stops
            .iter()
            .filter_map(|plan| {
                let &[r, c] = plan.path.last()?;
                Some(Pose::new((r, c), convert::heading(plan.end_heading)))
            })
            .collect(),
        TerritoryBody::Field => Vec::new(),
    };
    let conditioned_on = others.iter().map(|p| p.id).collect();
    Ok((
        TeamConstraints {
            pending,
            pending_traits,
            reserved,
            anchors,
        },
        conditioned_on,
        reserving,
    ))
}

/// Plans on `session` (a snapshot: no field lock is held) for a robot of a team (`team`: the
/// others' pending observations and reserved cells, from the plans `reserving`), after a turn
/// in the heavy queue.
async fn search(
    state: &AppState,
    session: std::sync::Arc<FieldSession>,
    request: PlanRequest,
    team: TeamConstraints,
    reserving: Vec<i64>,
) -> Result<PlanResponse, ApiError> {
    let max_bytes = state.limits.max_request_bytes;
    let bytes = session.plan_bytes_conditioned(&request, team.pending.len());
    if bytes > max_bytes {
        let at = if request.distance.is_some() {
            "/distance"
        } else {
            "/p"
        };
        return Err(convert::too_much_memory(at, "this plan", bytes, max_bytes));
    }
    let response = run_heavy(state, move |budget| {
        let plan = session
            .plan_for_team(&request, &team, budget)
            .map_err(|e| match e {
                SessionError::CorridorsReserved(reason) => ApiError::conflict(
                    "conflict",
                    format!(
                        "{reason}; the corridor segments are reserved by plans {reserving:?} \
                         (retry once they end, or ask for corridors: shared)"
                    ),
                ),
                other => other.into(),
            })?;
        let mut response = plan_response(&session, &plan, &request.measures);
        response.corridor_limited =
            request.strategy.naive_kind().is_none() && plan.static_plots.len() < request.p;
        Ok(response)
    })
    .await?;
    if !response.score.is_finite() {
        return Err(ApiError::internal(
            "planner returned a non-finite score".to_string(),
        ));
    }
    Ok(response)
}

/// The robot a plan is for and how long it stays active, checked against the server's limits.
fn plan_robot(body: &PlanBody, state: &AppState) -> Result<PlanClaim, ApiError> {
    let robot_id = body.robot_id.as_deref().unwrap_or(DEFAULT_ROBOT);
    check_robot_id(robot_id, "/robot_id")?;
    let ttl_s = given_or_default(
        ("ttl_s", "--max-plan-ttl-s"),
        body.ttl_s,
        DEFAULT_PLAN_TTL_S,
        state.limits.max_plan_ttl_s,
    )?;
    Ok(PlanClaim {
        robot_id: robot_id.to_string(),
        ttl_s: i64::try_from(ttl_s).map_err(ApiError::internal)?,
        ..PlanClaim::default_robot()
    })
}

/// Longest accepted trait weight.
const MAX_TRAIT_WEIGHT: f64 = 1e6;

/// `request` with the traits `body` measures and their weights as the field's trait indices
/// (every trait, in the field's order, when `measures` is absent), or a 422 naming the member:
/// an unknown or repeated trait in `measures`, a weight of an unknown or unmeasured trait, or
/// one not in (0, 1e6].
fn with_measured_traits(
    request: &PlanRequest,
    body: &PlanBody,
    session: &FieldSession,
) -> Result<PlanRequest, ApiError> {
    let specs = session.config().trait_specs();
    let index_of = |name: &str| specs.iter().position(|t| t.name == name);
    let mut measures: Vec<usize> = Vec::new();
    match &body.measures {
        None => measures.extend(0..specs.len()),
        Some(names) if names.is_empty() => {
            return Err(ApiError::validation(
                "/measures",
                "measures must name at least one trait (omit it to measure every trait)",
            ));
        }
        Some(names) => {
            for (i, name) in names.iter().enumerate() {
                let Some(t) = index_of(name) else {
                    return Err(ApiError::validation(
                        format!("/measures/{i}"),
                        format!("the field has no trait {name:?}"),
                    ));
                };
                if measures.contains(&t) {
                    return Err(ApiError::validation(
                        format!("/measures/{i}"),
                        format!("trait {name:?} is measured twice"),
                    ));
                }
                measures.push(t);
            }
        }
    }
    measures.sort_unstable();
    let mut weights = vec![1.0; measures.len()];
    for (name, &w) in body.weights.iter().flatten() {
        let at = pointer(["weights", name.as_str()]);
        let Some(t) = index_of(name) else {
            return Err(ApiError::validation(
                at,
                format!("the field has no trait {name:?}"),
            ));
        };
        let Some(k) = measures.iter().position(|&m| m == t) else {
            return Err(ApiError::validation(
                at,
                format!("trait {name:?} has a weight but is not measured"),
            ));
        };
        if !(w > 0.0 && w <= MAX_TRAIT_WEIGHT) {
            return Err(ApiError::validation(
                at,
                format!("a trait weight must be positive and at most {MAX_TRAIT_WEIGHT}, got {w}"),
            ));
        }
        weights[k] = w;
    }
    Ok(PlanRequest {
        measures,
        weights,
        ..request.clone()
    })
}

/// The wire form of `plan` (plot indices named by their ids; stored, then answered), whose
/// plot entries measure the traits `measures` (indices).
fn plan_response(session: &FieldSession, plan: &Plan, measures: &[usize]) -> PlanResponse {
    let id_of = |plot: usize| session.plot_id(plot).to_string();
    let specs = session.config().trait_specs();
    PlanResponse {
        plan_id: 0,
        static_plots: plan.static_plots.iter().map(|&p| id_of(p)).collect(),
        path: plan.path.iter().map(|&(r, c)| [r, c]).collect(),
        end_heading: convert::heading_body(plan.end_heading),
        observations: plan
            .observations
            .iter()
            .map(|o| PlannedObservation {
                plot_id: id_of(o.plot),
                kind: convert::kind_body(o.kind),
            })
            .collect(),
        measures: measures.iter().map(|&t| specs[t].name.clone()).collect(),
        length: plan.length,
        budget: plan.budget,
        c_min: plan.c_min,
        c_min_exact: plan.c_min_exact,
        slack_unused: plan.slack_unused,
        score: plan.score,
        candidates: plan.candidates,
        complete: plan.complete,
        elapsed_ms: plan.elapsed.as_secs_f64() * 1e3,
        version: 0,
        robot_id: String::new(),
        status: Default::default(),
        created_at: String::new(),
        expires_at: String::new(),
        finished_at: None,
        conditioned_on: Vec::new(),
        corridor_limited: false,
        pending_observations: Vec::new(),
    }
}

/// A 422 at `/{member}` unless `min <= value <= max` (`flag` is the option that sets `max`).
fn within(member: &str, flag: &str, value: i128, min: i128, max: i128) -> Result<(), ApiError> {
    if (min..=max).contains(&value) {
        return Ok(());
    }
    Err(ApiError::validation(
        format!("/{member}"),
        format!("{member} must be between {min} and {max} (see {flag}), got {value}"),
    ))
}

/// `given`, or the server's default (at most `max`), which must lie in `1..=max`; `(member,
/// flag)` name the member and the option that sets `max`.
fn given_or_default(
    (member, flag): (&str, &str),
    given: Option<u64>,
    default: u64,
    max: u64,
) -> Result<u64, ApiError> {
    let value = given.unwrap_or(default.min(max));
    within(member, flag, value.into(), 1, max.into())?;
    Ok(value)
}

/// Checks the body against the server's limits and fills in the defaults.
pub fn plan_request(body: &PlanBody, state: &AppState) -> Result<PlanRequest, ApiError> {
    let limits = &state.limits;
    let p = body.p.unwrap_or(DEFAULT_P);
    within("p", "--max-p", p.into(), 1, limits.max_p as i128)?;
    let slack = body.slack.unwrap_or(0);
    within(
        "slack",
        "--max-slack",
        slack.into(),
        0,
        limits.max_slack as i128,
    )?;
    let max_candidates = given_or_default(
        ("max_candidates", "--max-candidates"),
        body.max_candidates,
        limits.default_candidates,
        limits.max_candidates,
    )?;
    let time_limit_ms = given_or_default(
        ("time_limit_ms", "--max-plan-time-ms"),
        body.time_limit_ms,
        limits.default_plan_time_ms,
        limits.max_plan_time_ms,
    )?;
    if let Some(d) = body.distance {
        within(
            "distance",
            "--max-distance",
            d as i128,
            1,
            limits.max_distance as i128,
        )?;
    }
    if let Some(w) = body.window {
        within(
            "window",
            "--max-plots",
            w as i128,
            1,
            limits.max_plots as i128,
        )?;
    }
    let [r, c] = body.pose.cell;
    let pose = Pose::new((r, c), convert::heading(body.pose.heading));
    let mut request = PlanRequest::new(pose, p as usize, slack as usize);
    request.strategy = convert::strategy(body.strategy.unwrap_or_default());
    request.criterion = convert::criterion(body.criterion.unwrap_or_default());
    request.selection = convert::selection(body.selection.unwrap_or_default());
    request.planner = convert::planner(body.planner.unwrap_or_default());
    request.max_candidates = max_candidates;
    request.time_limit = Duration::from_millis(time_limit_ms);
    request.seed = body.seed.unwrap_or(0);
    request.distance = body.distance;
    request.window = body.window;
    Ok(request)
}

/// Milliseconds since `t`.
fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}
