//! `POST/GET /v1/fields` and `GET/DELETE /v1/fields/{id}`.
//!
//! Creating a field validates the whole request (plot ids, feature counts, finite numbers,
//! positive noise and hyperparameters, the layout, every plot on a free reachable cell) and
//! resolves rows_ranges positions to cells before anything is stored; errors are 422 with a
//! pointer into the request. The stored configuration is [`FieldConfigJson`].

use std::collections::{HashMap, HashSet};
use std::sync::Arc;

use axum::Json;
use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::IntoResponse;

use super::config::Limits;
use super::dto::{
    CreateField, FieldDetail, FieldList, FieldSummary, GpBody, GridSize, LayoutBody, MeanBody,
    PlotInfo,
};
use super::error::{ApiError, Problem};
use super::extract::{ApiJson, ETag};
use super::measurements::{MAX_ABS_VALUE, MAX_ID_LEN, check_field_id, has_control};
use super::state::{AppState, FieldConfigJson, FieldMeta, unknown_field};
use crate::field::{Field, FieldError, FieldLayout, LayoutSpec, RowsRangesSpec};
use crate::gp::{LENGTHSCALE_RANGE, MAX_NUGGET, OUTPUTSCALE_RANGE};
use crate::store::{NewField, StoredField};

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
    let limits = state.limits.clone();
    let (config, config_json, hyperparameters_json) = tokio::task::spawn_blocking(move || {
        let config = validate_field(&body, &limits)?;
        let hyperparameters_json = config.gp.as_ref().map(to_json).transpose()?;
        let config_json = to_json(&config)?;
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
        (status = 404, description = "Unknown field", body = Problem, content_type = "application/problem+json"),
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
    let detail = detail(&stored, &meta)?;
    Ok((ETag(detail.version), Json(detail)))
}

/// Delete a field with its readings, fits and plans.
#[utoipa::path(delete, path = "/v1/fields/{id}", tag = "fields", security(("bearer" = [])),
    params(("id" = String, Path, description = "Field id")),
    responses(
        (status = 204, description = "Deleted"),
        (status = 404, description = "Unknown field", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn delete_field(
    State(state): State<AppState>,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    check_field_id(&id)?;
    let existed = state.store.delete_field(&id).await?;
    state.fields.forget(&id);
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
pub fn stored_gp(stored: &StoredField) -> Result<Option<GpBody>, ApiError> {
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
        grid: c.grid,
        layout: c.layout.clone(),
        features: c.features.clone(),
        noise: c.noise,
        gp: stored_gp(stored)?,
        fusion: c.fusion,
        unit: c.unit.clone(),
        plots: c.plots.clone(),
    })
}

/// The engine's layout spec for a wire layout.
pub fn layout_spec(layout: &LayoutBody) -> LayoutSpec {
    match layout {
        LayoutBody::Grid(rows) => LayoutSpec::Grid(rows.clone()),
        LayoutBody::RowsRanges(r) => LayoutSpec::RowsRanges(RowsRangesSpec {
            plot_columns: r.plot_columns,
            ranges: r.ranges,
            alley_every: r.alley_every,
            alleys_after: r.alleys_after.clone(),
        }),
    }
}

fn positive(value: f64, pointer: String, what: &str) -> Result<(), ApiError> {
    if value.is_finite() && value > 0.0 && value <= MAX_ABS_VALUE {
        Ok(())
    } else {
        Err(ApiError::validation(
            pointer,
            format!("{what} must be a positive finite number, got {value}"),
        ))
    }
}

/// A 422 at `pointer` unless `lo <= value <= hi`.
fn in_range(value: f64, (lo, hi): (f64, f64), pointer: String, what: &str) -> Result<(), ApiError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(ApiError::validation(
            pointer,
            format!(
                "{what} must lie in [{lo:e}, {hi:e}] (the kernel is not computable beyond), got {value:e}"
            ),
        ))
    }
}

/// Checks GP hyperparameters for `features` feature dimensions; `at` is the pointer prefix.
pub fn validate_gp(gp: &GpBody, features: usize, at: &str) -> Result<(), ApiError> {
    in_range(
        gp.outputscale,
        OUTPUTSCALE_RANGE,
        format!("{at}/outputscale"),
        "outputscale",
    )?;
    if gp.lengthscales.len() != features {
        return Err(ApiError::validation(
            format!("{at}/lengthscales"),
            format!(
                "{} lengthscales given, the field has {features} features",
                gp.lengthscales.len()
            ),
        ));
    }
    for (d, l) in gp.lengthscales.iter().enumerate() {
        in_range(
            *l,
            LENGTHSCALE_RANGE,
            format!("{at}/lengthscales/{d}"),
            "a lengthscale",
        )?;
    }
    in_range(
        gp.nugget,
        (0.0, MAX_NUGGET),
        format!("{at}/nugget"),
        "nugget",
    )?;
    if let MeanBody::Fixed(m) = gp.mean
        && !(m.is_finite() && m.abs() <= MAX_ABS_VALUE)
    {
        return Err(ApiError::validation(
            format!("{at}/mean"),
            format!("mean must be a finite number or \"data\", got {m}"),
        ));
    }
    Ok(())
}

/// Where in the create body a layout error points (the member of the layout when known).
fn layout_pointer(layout: &LayoutBody, err: &FieldError) -> String {
    match (layout, err) {
        (LayoutBody::RowsRanges(_), FieldError::ZeroDimension { what }) => {
            format!("/layout/rows_ranges/{what}")
        }
        (LayoutBody::RowsRanges(_), FieldError::AlleyOutOfRange { .. })
        | (LayoutBody::RowsRanges(_), FieldError::DuplicateAlley { .. }) => {
            "/layout/rows_ranges/alleys_after".into()
        }
        _ => "/layout".into(),
    }
}

fn field_error_pointer(err: &FieldError) -> String {
    match err {
        FieldError::PlotOutOfBounds { plot, .. }
        | FieldError::PlotOnBlockedCell { plot, .. }
        | FieldError::UnreachablePlot { plot, .. } => format!("/plots/{plot}/cell"),
        FieldError::DuplicatePlotCell { second, .. } => format!("/plots/{second}/cell"),
        _ => "/layout".to_string(),
    }
}

/// Validates a create request and resolves it into the stored configuration.
pub fn validate_field(body: &CreateField, limits: &Limits) -> Result<FieldConfigJson, ApiError> {
    let max_plots = limits.max_plots;
    if body.name.trim().is_empty()
        || body.name.chars().count() > MAX_ID_LEN
        || has_control(&body.name)
    {
        return Err(ApiError::validation(
            "/name",
            format!(
                "name must be 1 to {MAX_ID_LEN} characters, not blank, without control characters"
            ),
        ));
    }
    if let Some(unit) = &body.unit
        && (unit.trim().is_empty() || unit.chars().count() > 32 || has_control(unit))
    {
        return Err(ApiError::validation(
            "/unit",
            "unit must be 1 to 32 characters, not blank, without control characters",
        ));
    }
    if body.features.is_empty() {
        return Err(ApiError::validation(
            "/features",
            "a field needs at least one feature",
        ));
    }
    let mut names = HashSet::new();
    for (k, name) in body.features.iter().enumerate() {
        if name.is_empty()
            || name.len() > MAX_ID_LEN
            || has_control(name)
            || !names.insert(name.as_str())
        {
            return Err(ApiError::validation(
                format!("/features/{k}"),
                format!(
                    "feature name {name:?} is empty, repeated, longer than {MAX_ID_LEN} bytes or holds a control character"
                ),
            ));
        }
    }
    positive(
        body.noise.static_std,
        "/noise/static_std".into(),
        "static_std",
    )?;
    positive(
        body.noise.mobile_std,
        "/noise/mobile_std".into(),
        "mobile_std",
    )?;
    if let Some(gp) = &body.gp {
        validate_gp(gp, body.features.len(), "/gp")?;
    }
    if body.plots.is_empty() {
        return Err(ApiError::validation(
            "/plots",
            "a field needs at least one plot",
        ));
    }
    if body.plots.len() > max_plots {
        return Err(ApiError::validation(
            "/plots",
            format!(
                "{} plots given, at most {max_plots} allowed (see --max-plots)",
                body.plots.len()
            ),
        ));
    }
    let layout = FieldLayout::from_spec_within(&layout_spec(&body.layout), limits.max_cells)
        .map_err(|e| match e {
            FieldError::TooLarge { .. } => {
                ApiError::validation("/layout", format!("{e} (see --max-cells)"))
            }
            e => ApiError::validation(layout_pointer(&body.layout, &e), e.to_string()),
        })?;
    let mut ids = HashMap::new();
    let mut plots = Vec::with_capacity(body.plots.len());
    for (i, p) in body.plots.iter().enumerate() {
        if p.id.is_empty() || p.id.chars().count() > MAX_ID_LEN || has_control(&p.id) {
            return Err(ApiError::validation(
                format!("/plots/{i}/id"),
                format!("plot id must be 1 to {MAX_ID_LEN} characters without control characters"),
            ));
        }
        if let Some(first) = ids.insert(p.id.as_str(), i) {
            return Err(ApiError::validation(
                format!("/plots/{i}/id"),
                format!("plot id {:?} is also used by plot {first}", p.id),
            ));
        }
        if p.features.len() != body.features.len() {
            return Err(ApiError::validation(
                format!("/plots/{i}/features"),
                format!(
                    "{} feature values given, the field has {} features",
                    p.features.len(),
                    body.features.len()
                ),
            ));
        }
        for (k, x) in p.features.iter().enumerate() {
            if !(x.is_finite() && x.abs() <= MAX_ABS_VALUE) {
                return Err(ApiError::validation(
                    format!("/plots/{i}/features/{k}"),
                    format!("feature value {x} is not a finite number"),
                ));
            }
        }
        let cell = match (p.cell, p.position) {
            (Some([r, c]), None) => (r, c),
            (None, Some(pos)) => layout
                .plot_position_cell(pos.column, pos.range)
                .map_err(|e| ApiError::validation(format!("/plots/{i}/position"), e.to_string()))?,
            _ => {
                return Err(ApiError::validation(
                    format!("/plots/{i}"),
                    "give exactly one of cell and position",
                ));
            }
        };
        plots.push(PlotInfo {
            id: p.id.clone(),
            cell: [cell.0, cell.1],
            features: p.features.clone(),
            holdout: p.holdout,
        });
    }
    let grid = GridSize {
        height: layout.height(),
        width: layout.width(),
    };
    let cells = plots.iter().map(|p| (p.cell[0], p.cell[1])).collect();
    Field::new(layout, cells)
        .map_err(|e| ApiError::validation(field_error_pointer(&e), e.to_string()))?;
    Ok(FieldConfigJson {
        name: body.name.clone(),
        layout: body.layout.clone(),
        features: body.features.clone(),
        plots,
        noise: body.noise,
        gp: body.gp.clone(),
        fusion: body.fusion.unwrap_or_default(),
        grid,
        unit: body.unit.clone(),
    })
}
