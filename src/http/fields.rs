//! `POST/GET /v1/fields` and `GET/DELETE /v1/fields/{id}`.
//!
//! Creating a field turns the body into the domain's [`FieldDraft`] and runs the domain's one
//! rule set, [`FieldConfig::validate`] (plot ids, feature counts, finite numbers, positive noise
//! and hyperparameters, the layout, every plot on a free reachable cell; rows_ranges positions
//! resolved to cells) before anything is stored; errors are 422 with a pointer into the request.
//! The store keeps the [`FieldConfig`] (its serde JSON, format [`FieldConfig::FORMAT`]); the
//! field detail is rebuilt from it.

use std::sync::Arc;

use axum::Json;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::IntoResponse;

use super::cache::FieldMeta;
use super::convert;
use super::dto::{
    ApproximationBody, CreateField, FieldDetail, FieldList, FieldSummary, GpBody, GridSize,
};
use super::error::unknown_field;
use super::error::{ApiError, Problem};
use super::extract::check_field_id;
use super::extract::{ApiJson, ETag};
use super::live::session_snapshot;
use super::state::AppState;
use crate::session::{ConfigLimits, FieldConfig, FieldDraft, GpConfig};
use crate::store::{NewField, StoredField};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// This resource's routes, merged into `/v1` by [`super::router`].
pub(super) fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(create_field, list_fields))
        .routes(routes!(get_field, delete_field))
}

/// Create a field.
#[utoipa::path(post, path = "/v1/fields", tag = "fields",
    request_body = CreateField,
    security(("bearer" = [])),
    responses(
        (status = 201, description = "Created; `Location` names the new field", body = FieldDetail,
            headers(("location" = String, description = "/v1/fields/{id}"),
                ("etag" = String, description = "The field version as a strong entity tag, `\"0\"`"))),
        (status = 400, description = "Not JSON", body = Problem, content_type = "application/problem+json"),
        (status = 413, description = "Body too large", body = Problem, content_type = "application/problem+json"),
        (status = 415, description = "Not application/json", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Invalid field; `pointer` names the member", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn create_field(
    State(state): State<AppState>,
    ApiJson(body): ApiJson<CreateField>,
) -> Result<impl IntoResponse, ApiError> {
    // Validation builds the layout (up to millions of cells): off the async workers.
    let limits = ConfigLimits {
        max_plots: state.limits.max_plots,
        max_cells: state.limits.max_cells,
    };
    let (config, config_json, hyperparameters_json) = tokio::task::spawn_blocking(move || {
        let names: Vec<String> = match &body.traits {
            Some(traits) => traits.iter().map(|t| t.name.clone()).collect(),
            None => vec![crate::session::DEFAULT_TRAIT.into()],
        };
        let (config, _) = FieldConfig::validate(FieldDraft::from(body), &limits)
            .map_err(|e| convert::config_error(e, &names))?;
        let hyperparameters_json = config.gp.as_ref().map(to_json).transpose()?;
        let config_json = config.to_stored_json().map_err(ApiError::internal)?;
        Ok::<_, ApiError>((config, config_json, hyperparameters_json))
    })
    .await
    .map_err(|e| ApiError::internal(format!("field validation task failed: {e}")))??;
    let stored = state
        .store
        .create_field(NewField {
            id: None,
            name: config.name.clone(),
            config_json,
            config_format: FieldConfig::FORMAT,
            hyperparameters_json,
            plot_count: config.plots.len() as i64,
        })
        .await?;
    let meta = Arc::new(FieldMeta::new(stored.id.clone(), config));
    state.fields.insert_meta(meta.clone());
    let detail = detail(&stored, &meta)?;
    let mut headers = HeaderMap::new();
    let location = format!("/v1/fields/{}", stored.id);
    headers.insert(
        header::LOCATION,
        HeaderValue::from_str(&location)
            .map_err(|e| ApiError::internal(format!("location header: {e}")))?,
    );
    tracing::info!(field = %stored.id, plots = meta.config.plots.len(), "field created");
    let etag = ETag(detail.version);
    Ok((StatusCode::CREATED, headers, etag, Json(detail)))
}

/// List the fields.
#[utoipa::path(get, path = "/v1/fields", tag = "fields", security(("bearer" = [])),
    responses((status = 200, description = "All fields, oldest first", body = FieldList)))]
pub async fn list_fields(State(state): State<AppState>) -> Result<Json<FieldList>, ApiError> {
    let rows = state.store.list_fields().await?;
    let fields = rows
        .into_iter()
        .map(|r| FieldSummary {
            id: r.id,
            name: r.name,
            version: r.version,
            created_at: r.created_at,
            plot_count: r.plot_count,
            measurement_count: r.measurement_count,
            fitted: r.has_hyperparameters,
        })
        .collect();
    Ok(Json(FieldList { fields }))
}

/// Read one field: configuration, counts, current hyperparameters, version.
#[utoipa::path(get, path = "/v1/fields/{id}", tag = "fields", security(("bearer" = [])),
    params(("id" = String, Path, description = "Field id")),
    responses(
        (status = 200, description = "The field", body = FieldDetail,
            headers(("etag" = String, description = "The field version as a strong entity tag, `\"<version>\"`: send it back as `If-Match`"))),
    ))]
pub async fn get_field(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<(ETag, Json<FieldDetail>), ApiError> {
    check_field_id(&id)?;
    let stored = state
        .store
        .get_field(&id)
        .await?
        .ok_or_else(|| unknown_field(&id))?;
    let meta = match state.fields.cached_meta(&id) {
        Some(meta) => meta,
        None => {
            let meta = Arc::new(FieldMeta::from_stored(&stored)?);
            state.fields.insert_meta(meta.clone());
            meta
        }
    };
    let mut detail = detail(&stored, &meta)?;
    detail.approximation = approximation_in_use(&state, &stored, &meta).await?;
    Ok((ETag(detail.version), Json(detail)))
}

/// The GP that answers for a field now. Only `auto` on a field of at most
/// [`crate::session::AUTO_EXACT_MAX_PLOTS`] plots with more readings than
/// [`crate::session::AUTO_EXACT_MAX_OBSERVATIONS`] depends on the data (its largest trait's
/// observations, counted by the session); every other case follows from the configuration and
/// the counts.
async fn approximation_in_use(
    state: &AppState,
    stored: &StoredField,
    meta: &FieldMeta,
) -> Result<ApproximationBody, ApiError> {
    let readings = usize::try_from(stored.measurement_count).unwrap_or(usize::MAX);
    // Observations never exceed the readings: with as few, the answer needs no session.
    let bound = meta.config.approximation_at(readings);
    let resolved = match bound == meta.config.approximation_at(0) {
        true => bound,
        false => {
            let (snapshot, _) = session_snapshot(state, &stored.id, None).await?;
            snapshot.session.approximation_in_use()
        }
    };
    Ok(convert::approximation_body(resolved))
}

/// Delete a field with its readings, fits and plans.
#[utoipa::path(delete, path = "/v1/fields/{id}", tag = "fields", security(("bearer" = [])),
    params(("id" = String, Path, description = "Field id")),
    responses(
        (status = 204, description = "Deleted"),
    ))]
pub async fn delete_field(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    check_field_id(&id)?;
    let existed = state.store.delete_field(&id).await?;
    state.fields.forget(&id);
    state.progress.forget(&id);
    if existed {
        tracing::info!(field = %id, "field deleted");
        Ok(StatusCode::NO_CONTENT)
    } else {
        Err(unknown_field(&id))
    }
}

fn to_json<T: serde::Serialize>(value: &T) -> Result<String, ApiError> {
    serde_json::to_string(value).map_err(ApiError::internal)
}

/// The current hyperparameters of a stored field (None: not fitted).
pub fn stored_gp(stored: &StoredField) -> Result<Option<GpConfig>, ApiError> {
    stored
        .hyperparameters_json
        .as_deref()
        .map(|s| {
            serde_json::from_str(s).map_err(|e| {
                ApiError::internal(format!(
                    "stored hyperparameters of field {} do not parse: {e}",
                    stored.id
                ))
            })
        })
        .transpose()
}

fn detail(stored: &StoredField, meta: &FieldMeta) -> Result<FieldDetail, ApiError> {
    let c = &meta.config;
    let gp: Option<GpBody> = stored_gp(stored)?.as_ref().map(convert::gp_body);
    Ok(FieldDetail {
        id: stored.id.clone(),
        name: stored.name.clone(),
        version: stored.version,
        created_at: stored.created_at.clone(),
        plot_count: stored.plot_count,
        holdout_count: c.plots.iter().filter(|p| p.holdout).count(),
        measurement_count: stored.measurement_count,
        fit_count: stored.fit_count,
        plan_count: stored.plan_count,
        fitted: stored.hyperparameters_json.is_some(),
        // Without readings; get_field counts them.
        approximation: convert::approximation_body(meta.config.approximation_at(0)),
        grid: GridSize {
            height: meta.grid.0,
            width: meta.grid.1,
        },
        layout: convert::layout_body(&c.layout),
        features: c.features.clone(),
        noise: convert::noise_body(&c.noise),
        gp,
        fusion: convert::fusion_body(c.fusion),
        plots: c.plots.iter().map(convert::plot_info).collect(),
        unit: c.unit.clone(),
        traits: c.trait_specs().iter().map(convert::trait_body).collect(),
    })
}
