//! `POST /v1/fields/{id}/predict`: posterior mean and variance of the latent trait per plot,
//! for given plots, all plots, or the holdout set; with ground truth also the mean absolute
//! error over the truth's plots, which the live page's progress log records. `If-Match:
//! <version>` answers only at that version (412 otherwise), like plan.

use std::collections::BTreeMap;

use axum::Json;
use axum::extract::{Path, State};

use super::cache::FieldMeta;
use super::convert;
use super::dto::{PredictBody, PredictResponse, PredictionBody};
use super::error::{ApiError, Problem};
use super::extract::{ETag, IfMatch, OptionalJson};
use super::live::{Work, with_session_as};
use super::progress::ProgressPoint;
use super::state::AppState;
use crate::fusion::MAX_ABS_VALUE;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// This resource's routes, merged into `/v1` by [`super::router`].
pub(super) fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(predict))
}

/// Predict plots.
#[utoipa::path(post, path = "/v1/fields/{id}/predict", tag = "model", security(("bearer" = [])),
    params(
        ("id" = String, Path, description = "Field id"),
        ("If-Match" = Option<String>, Header, nullable = false, pattern = r#"^(\*|(W/)?"[0-9]{1,18}"|[0-9]{1,18})$"#, description = "Predict only if the field is at this version: its ETag (`\"7\"`) or the bare version (`7`); `*` matches any"),
    ),
    request_body(content = PredictBody, description = "Which plots; absent or empty: all plots"),
    responses(
        (status = 200, description = "Posterior per plot", body = PredictResponse,
            headers(("etag" = String, description = "The field version the posterior belongs to, as a strong entity tag"))),
        (status = 409, description = "The field has no hyperparameters yet (urn:phenoplan:problem:not-fitted)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unknown plot id or bad truth value", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn predict(
    State(state): State<AppState>,
    Path(id): Path<String>,
    if_match: IfMatch,
    OptionalJson(body): OptionalJson<PredictBody>,
) -> Result<(ETag, Json<PredictResponse>), ApiError> {
    let meta = state.field_meta(&id).await?;
    let (wanted, truth) = resolve(&meta, &body)?;
    let max_bytes = state.limits.max_request_bytes;
    let expect_version = if_match.version()?;
    let work = Work::Predict {
        plots: wanted.len() + truth.len(),
    };
    let truth_count = truth.len();
    let ((predictions, mae, counts), version) = with_session_as(
        &state,
        &id,
        expect_version,
        work,
        move |session, meta, budget| {
            if !session.is_fitted() {
                return Err(convert::not_fitted(&meta.id));
            }
            // Predict the requested plots and the truth's plots in one call.
            let mut plots = wanted.clone();
            plots.extend(truth.iter().map(|(p, _)| *p));
            let bytes = session.predict_bytes(plots.len());
            if bytes > max_bytes {
                return Err(convert::too_much_memory(
                    "/plot_ids",
                    "this prediction",
                    bytes,
                    max_bytes,
                ));
            }
            let all = session.predict(&plots, budget)?;
            if all
                .iter()
                .any(|p| !(p.mean.is_finite() && p.variance.is_finite()))
            {
                return Err(ApiError::internal(format!(
                    "non-finite posterior in field {}",
                    meta.id
                )));
            }
            let (head, tail) = all.split_at(wanted.len());
            let mae = (!truth.is_empty()).then(|| {
                tail.iter()
                    .zip(&truth)
                    .map(|(p, (_, t))| (p.mean - t).abs())
                    .sum::<f64>()
                    / truth.len() as f64
            });
            let predictions = head
                .iter()
                .map(|p| PredictionBody {
                    plot_id: session.plot_id(p.plot).to_string(),
                    mean: p.mean,
                    variance: p.variance,
                })
                .collect();
            let counts = session.reading_counts();
            Ok((predictions, mae, counts))
        },
    )
    .await?;
    if let Some(mae) = mae {
        record_error(&state, &id, version, (mae, truth_count), counts);
    }
    Ok((
        ETag(version),
        Json(PredictResponse {
            predictions,
            mae,
            version,
        }),
    ))
}

/// Records the MAE over `truth_plots` plots at `version` in the live page's progress log.
fn record_error(
    state: &AppState,
    id: &str,
    version: i64,
    (mae, truth_plots): (f64, usize),
    counts: crate::session::ReadingCounts,
) {
    let point = ProgressPoint {
        mae: Some(mae),
        truth_plots: Some(truth_plots),
        ..ProgressPoint::counts(version, counts.static_readings, counts.mobile_readings)
    };
    state.progress.record(id, None, point);
}

/// The plot indices to predict and the (plot, truth) pairs, validated against the field.
/// Plot indices to predict, and (plot, true value) pairs.
type Targets = (Vec<usize>, Vec<(usize, f64)>);

fn resolve(meta: &FieldMeta, body: &PredictBody) -> Result<Targets, ApiError> {
    let plots = &meta.config.plots;
    let wanted = match &body.plot_ids {
        Some(_) if body.holdout => {
            return Err(ApiError::validation(
                "/holdout",
                "give plot_ids or holdout: true, not both",
            ));
        }
        Some(ids) => {
            // Bounded before anything is looked up: the answer has at most one row per plot.
            if ids.len() > plots.len() {
                return Err(ApiError::validation(
                    "/plot_ids",
                    format!(
                        "{} plot ids given, the field has {} plots",
                        ids.len(),
                        plots.len()
                    ),
                ));
            }
            let mut seen = vec![false; plots.len()];
            let mut wanted = Vec::with_capacity(ids.len());
            for (i, id) in ids.iter().enumerate() {
                let plot = meta.plot_index(id).ok_or_else(|| {
                    ApiError::validation(
                        format!("/plot_ids/{i}"),
                        format!("unknown plot id {id:?}"),
                    )
                })?;
                // Duplicates are answered once, at their first position.
                if !std::mem::replace(&mut seen[plot], true) {
                    wanted.push(plot);
                }
            }
            wanted
        }
        None if body.holdout => (0..plots.len()).filter(|&p| plots[p].holdout).collect(),
        None => (0..plots.len()).collect(),
    };
    let truth: &BTreeMap<String, f64> = match &body.truth {
        Some(t) => t,
        None => return Ok((wanted, Vec::new())),
    };
    let mut pairs = Vec::with_capacity(truth.len());
    for (id, value) in truth {
        let pointer = super::error::pointer(["truth", id.as_str()]);
        let plot = meta.plot_index(id).ok_or_else(|| {
            ApiError::validation(pointer.clone(), format!("unknown plot id {id:?}"))
        })?;
        if !(value.is_finite() && value.abs() <= MAX_ABS_VALUE) {
            return Err(ApiError::validation(
                pointer,
                format!("truth value {value} is not a finite number"),
            ));
        }
        pairs.push((plot, *value));
    }
    Ok((wanted, pairs))
}
