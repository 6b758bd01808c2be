//! `POST /v1/fields/{id}/measurements` (ingest) and `GET` (paged listing).
//!
//! A batch is validated whole against the field's configuration before anything is written
//! (unknown plot, unknown or missing trait, then the readings' own rules of [`crate::fusion`]: non-finite or huge value,
//! non-positive std, over-long ids; 422 with a pointer to the reading), then appended in one
//! store transaction that is committed before the response.
//! Idempotency is the store's: a `measurement_id` the field has seen is counted as a duplicate.
//! Ingest does not touch the model; sessions catch up from the store when next used.

use std::collections::HashMap;

use axum::Json;
use axum::extract::{Path, State};

use super::cache::FieldMeta;
use super::convert;
use super::dto::{
    IngestResult, MeasurementBatch, MeasurementPage, PageQuery, StoredMeasurementBody,
};
use super::error::{ApiError, Problem};
use super::extract::{ApiJson, ApiQuery, check_field_id, page_bounds};
use super::state::AppState;
use crate::fusion::{ReadingMember, check_label, check_measure};
use crate::store::{DEFAULT_ROBOT, NewMeasurement, StoredMeasurement, generate_id};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// This resource's routes, merged into `/v1` by [`super::router`].
pub(super) fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(post_measurements, list_measurements))
}

const DEFAULT_PAGE: usize = 1000;

/// Append a batch of readings.
#[utoipa::path(post, path = "/v1/fields/{id}/measurements", tag = "measurements",
    params(("id" = String, Path, description = "Field id")),
    request_body = MeasurementBatch,
    security(("bearer" = [])),
    responses(
        (status = 200, description = "Stored (committed) or recognised as duplicates", body = IngestResult),
        (status = 422, description = "A reading is not valid; nothing was stored", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn post_measurements(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiJson(batch): ApiJson<MeasurementBatch>,
) -> Result<Json<IngestResult>, ApiError> {
    let meta = state.field_meta(&id).await?;
    let rows = validate_batch(&meta, &batch, state.limits.max_batch)?;
    check_plan_ids(&state, &id, &rows).await?;
    let total = rows.len();
    let outcome = state.store.append_measurements(&id, rows).await?;
    state
        .metrics
        .record_readings(outcome.accepted.len(), outcome.duplicates);
    tracing::debug!(field = %id, accepted = outcome.accepted.len(), duplicates = outcome.duplicates, total, "ingest");
    Ok(Json(IngestResult {
        accepted: outcome.accepted.len(),
        duplicates: outcome.duplicates,
        version: outcome.version,
    }))
}

/// Checks every reading of `batch` and turns them into store rows; nothing is stored on error.
pub fn validate_batch(
    meta: &FieldMeta,
    batch: &MeasurementBatch,
    max_batch: usize,
) -> Result<Vec<NewMeasurement>, ApiError> {
    if batch.measurements.len() > max_batch {
        return Err(ApiError::validation(
            "/measurements",
            format!(
                "the batch has {} readings, at most {max_batch} allowed (see --max-batch)",
                batch.measurements.len()
            ),
        ));
    }
    let traits = meta.config.trait_specs();
    let mut rows = Vec::with_capacity(batch.measurements.len());
    for (i, m) in batch.measurements.iter().enumerate() {
        if meta.plot_index(&m.plot_id).is_none() {
            return Err(ApiError::validation(
                convert::reading_pointer(i, ReadingMember::PlotId),
                format!("unknown plot id {:?} in field {}", m.plot_id, meta.id),
            ));
        }
        let labels = [
            (ReadingMember::MeasurementId, &m.measurement_id),
            (ReadingMember::RobotId, &m.robot_id),
            (ReadingMember::MeasuredAt, &m.measured_at),
        ];
        let trait_index = meta
            .config
            .trait_index(m.trait_name.as_deref())
            .map_err(|e| convert::reading_problem(i, e))?;
        check_measure(m.value, m.std)
            .and_then(|()| {
                labels
                    .into_iter()
                    .filter_map(|(member, s)| s.as_deref().map(|s| check_label(member, s)))
                    .collect::<Result<(), _>>()
            })
            .map_err(|e| super::convert::reading_problem(i, e))?;
        let trait_name = traits[trait_index].name.clone();
        rows.push(NewMeasurement {
            measurement_id: m.measurement_id.clone().unwrap_or_else(generate_id),
            plot_id: m.plot_id.clone(),
            kind: convert::kind(m.kind),
            value: m.value,
            std: m.std,
            robot_id: m.robot_id.clone(),
            measured_at: m.measured_at.clone(),
            plan_id: m.plan_id,
            trait_name,
        });
    }
    Ok(rows)
}

/// Every `plan_id` of the batch names one of the field's plans, made for the reading's robot
/// (absent = `default`): 422 at the first reading that does not. Plans never change field or
/// robot, so checking before the append is as good as checking in it.
async fn check_plan_ids(
    state: &AppState,
    field: &str,
    rows: &[NewMeasurement],
) -> Result<(), ApiError> {
    let mut robots: HashMap<i64, Option<String>> = HashMap::new();
    for (i, m) in rows.iter().enumerate() {
        let Some(plan_id) = m.plan_id else { continue };
        if let std::collections::hash_map::Entry::Vacant(entry) = robots.entry(plan_id) {
            let plan = state.store.plan(field, plan_id).await?;
            entry.insert(plan.map(|p| p.robot_id));
        }
        let pointer = format!("/measurements/{i}/plan_id");
        let reading_robot = m.robot_id.as_deref().unwrap_or(DEFAULT_ROBOT);
        match robots.get(&plan_id).and_then(Option::as_deref) {
            None => {
                return Err(ApiError::validation(
                    pointer,
                    format!("field {field} has no plan {plan_id}"),
                ));
            }
            Some(robot) if robot != reading_robot => {
                return Err(ApiError::validation(
                    pointer,
                    format!(
                        "plan {plan_id} is robot {robot:?}'s, the reading is robot {reading_robot:?}'s"
                    ),
                ));
            }
            Some(_) => {}
        }
    }
    Ok(())
}

/// Page through the stored readings in storage order.
#[utoipa::path(get, path = "/v1/fields/{id}/measurements", tag = "measurements",
    params(("id" = String, Path, description = "Field id"), PageQuery),
    security(("bearer" = [])),
    responses(
        (status = 200, description = "One page of readings", body = MeasurementPage),
        (status = 422, description = "Bad limit or cursor", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn list_measurements(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiQuery(query): ApiQuery<PageQuery>,
) -> Result<Json<MeasurementPage>, ApiError> {
    check_field_id(&id)?;
    let page = page_bounds(&query, DEFAULT_PAGE, state.limits.max_page)?;
    let rows = state
        .store
        .measurements(&id, page.after, page.fetch())
        .await?;
    let (rows, next) = page.split(rows, |r| r.seq);
    let measurements = rows.into_iter().map(stored_to_body).collect();
    Ok(Json(MeasurementPage { measurements, next }))
}

fn stored_to_body(m: StoredMeasurement) -> StoredMeasurementBody {
    let r = m.reading;
    StoredMeasurementBody {
        seq: m.seq,
        measurement_id: r.measurement_id,
        plot_id: r.plot_id,
        kind: convert::kind_body(r.kind),
        value: r.value,
        std: r.std,
        robot_id: r.robot_id,
        measured_at: r.measured_at,
        plan_id: r.plan_id,
        trait_name: r.trait_name,
        received_at: m.received_at,
        version: m.version,
    }
}
