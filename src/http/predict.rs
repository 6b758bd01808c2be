//! `POST /v1/fields/{id}/predict`: posterior mean and variance of the latent trait per plot,
//! for given plots, all plots, or the holdout set (on a field of several traits: per trait,
//! every trait or those `traits` names, each prediction naming its trait); with ground truth
//! also the mean absolute error over the truth's plots (on a field of several traits: per trait,
//! `mae` their mean), which the live page's progress log records. `If-Match:
//! <version>` answers only at that version (412 otherwise), like plan. Answers come in pages of
//! at most [`MAX_PREDICT_PAGE`] (trait, plot) pairs (`limit`, default [`DEFAULT_PREDICT_PAGE`]):
//! `next` is the `cursor` of the following page; truth is scored on the first page.

use std::collections::BTreeMap;
use std::ops::Range;

use axum::Json;
use axum::extract::{Path, State};

use super::cache::FieldMeta;
use super::convert;
use super::dto::{PredictBody, PredictResponse, PredictionBody, TruthBody};
use super::error::{ApiError, Problem};
use super::extract::{ETag, IfMatch, OptionalJson, page_bounds};
use super::live::{Work, with_session_as};
use super::progress::ProgressPoint;
use super::state::AppState;
use crate::fusion::MAX_ABS_VALUE;
use crate::session::FieldSession;
use crate::work::WorkBudget;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// Predictions per page when the request gives no `limit`.
pub const DEFAULT_PREDICT_PAGE: usize = 20_000;
/// Most predictions one page may hold.
pub const MAX_PREDICT_PAGE: usize = 100_000;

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
    request_body(content = PredictBody, description = "Which plots; absent or empty: all plots (in pages: see `limit`, `cursor` and `next`)"),
    responses(
        (status = 200, description = "Posterior per plot", body = PredictResponse,
            headers(("etag" = String, description = "The field version the posterior belongs to, as a strong entity tag"))),
        (status = 409, description = "The field has no hyperparameters yet (urn:phenoplan:problem:not-fitted)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unknown plot id, bad truth value, limit or cursor", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn predict(
    State(state): State<AppState>,
    Path(id): Path<String>,
    if_match: IfMatch,
    OptionalJson(body): OptionalJson<PredictBody>,
) -> Result<(ETag, Json<PredictResponse>), ApiError> {
    let meta = state.field_meta(&id).await?;
    let page = page_bounds(&body, DEFAULT_PREDICT_PAGE, MAX_PREDICT_PAGE)?;
    let mut targets = resolve(&meta, &body)?;
    let total = targets.traits.len() * targets.wanted.len();
    let start = usize::try_from(page.after).unwrap_or(usize::MAX).min(total);
    targets.page = start..start.saturating_add(page.limit).min(total);
    if start > 0 {
        targets.truth.clear();
    }
    let next = (targets.page.end < total).then(|| targets.page.end.to_string());
    let max_bytes = state.limits.max_request_bytes;
    let expect_version = if_match.version()?;
    let work = Work::Predict {
        plots: targets.page.len() + targets.truth.len(),
    };
    let truth_count = targets.truth.len();
    let (answer, version) = with_session_as(
        &state,
        &id,
        expect_version,
        work,
        move |session, meta, budget| answer(session, meta, &targets, max_bytes, budget),
    )
    .await?;
    if let Some(mae) = answer.mae {
        record_error(&state, &id, version, (mae, truth_count), answer.counts);
    }
    Ok((
        ETag(version),
        Json(PredictResponse {
            predictions: answer.predictions,
            mae: answer.mae,
            mae_by_trait: answer.mae_by_trait,
            version,
            next,
        }),
    ))
}

/// What [`answer`] computed.
struct Answer {
    predictions: Vec<PredictionBody>,
    mae: Option<f64>,
    mae_by_trait: Option<BTreeMap<String, f64>>,
    counts: crate::session::ReadingCounts,
}

/// The posterior of every wanted (trait, plot) and the errors against the truth. Each trait's
/// wanted plots and truth plots are predicted in one call.
fn answer(
    session: &FieldSession,
    meta: &FieldMeta,
    targets: &Targets,
    max_bytes: u64,
    budget: &WorkBudget,
) -> Result<Answer, ApiError> {
    if !session.is_fitted() {
        return Err(convert::not_fitted(&meta.id));
    }
    let bytes = session.predict_bytes(targets.page.len() + targets.truth.len());
    if bytes > max_bytes {
        return Err(convert::too_much_memory(
            "/plot_ids",
            "this prediction",
            bytes,
            max_bytes,
        ));
    }
    let traits = meta.config.trait_specs();
    let several = traits.len() > 1;
    let mut predictions = Vec::new();
    let mut errors: BTreeMap<usize, (f64, usize)> = BTreeMap::new();
    for t in 0..traits.len() {
        let truth: Vec<&(usize, usize, f64)> =
            targets.truth.iter().filter(|(tr, ..)| *tr == t).collect();
        let wanted = targets.page_of(t);
        if wanted.is_empty() && truth.is_empty() {
            continue;
        }
        let mut plots = wanted.to_vec();
        plots.extend(truth.iter().map(|(_, p, _)| *p));
        let all = session.predict_trait(&plots, t, budget)?;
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
        if !truth.is_empty() {
            let sum = tail
                .iter()
                .zip(&truth)
                .map(|(p, (.., v))| (p.mean - v).abs());
            errors.insert(t, (sum.sum::<f64>(), truth.len()));
        }
        predictions.extend(head.iter().map(|p| PredictionBody {
            plot_id: session.plot_id(p.plot).to_string(),
            mean: p.mean,
            variance: p.variance,
            trait_name: several.then(|| traits[t].name.clone()),
        }));
    }
    let by_trait: BTreeMap<String, f64> = errors
        .iter()
        .map(|(&t, &(sum, n))| (traits[t].name.clone(), sum / n as f64))
        .collect();
    let mae =
        (!by_trait.is_empty()).then(|| by_trait.values().sum::<f64>() / by_trait.len() as f64);
    Ok(Answer {
        predictions,
        mae,
        mae_by_trait: (several && !by_trait.is_empty()).then_some(by_trait),
        counts: session.reading_counts(),
    })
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

/// What to predict, validated against the field.
struct Targets {
    /// Plot indices to predict.
    wanted: Vec<usize>,
    /// Trait indices to predict them for.
    traits: Vec<usize>,
    /// (trait, plot, true value) triples.
    truth: Vec<(usize, usize, f64)>,
    /// The page: positions in the (trait, plot) pairs, `traits` outer, `wanted` inner.
    page: Range<usize>,
}

impl Targets {
    /// The wanted plots of trait `t` on the page.
    fn page_of(&self, t: usize) -> &[usize] {
        let Some(i) = self.traits.iter().position(|&x| x == t) else {
            return &[];
        };
        let n = self.wanted.len();
        let (from, to) = (i * n, (i + 1) * n);
        let (a, b) = (
            self.page.start.clamp(from, to),
            self.page.end.clamp(from, to),
        );
        &self.wanted[a - from..b - from]
    }
}

fn resolve(meta: &FieldMeta, body: &PredictBody) -> Result<Targets, ApiError> {
    let wanted = wanted_plots(meta, body)?;
    let traits = wanted_traits(meta, body.traits.as_deref())?;
    let truth = match &body.truth {
        Some(t) => truth_triples(meta, t)?,
        None => Vec::new(),
    };
    let page = 0..traits.len() * wanted.len();
    Ok(Targets {
        wanted,
        traits,
        truth,
        page,
    })
}

fn wanted_plots(meta: &FieldMeta, body: &PredictBody) -> Result<Vec<usize>, ApiError> {
    let plots = &meta.config.plots;
    Ok(match &body.plot_ids {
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
    })
}

/// The trait indices `names` name (each once, in the field's order); every trait when absent.
fn wanted_traits(meta: &FieldMeta, names: Option<&[String]>) -> Result<Vec<usize>, ApiError> {
    let count = meta.config.trait_count();
    let Some(names) = names else {
        return Ok((0..count).collect());
    };
    if names.len() > count {
        return Err(ApiError::validation(
            "/traits",
            format!("{} traits given, the field has {count}", names.len()),
        ));
    }
    let mut wanted = vec![false; count];
    for (i, name) in names.iter().enumerate() {
        let t = meta
            .config
            .trait_index(Some(name))
            .map_err(|e| ApiError::validation(format!("/traits/{i}"), e.reason))?;
        wanted[t] = true;
    }
    Ok((0..count).filter(|&t| wanted[t]).collect())
}

/// The truth as (trait, plot, value): plot id -> value on a field of one trait, trait name ->
/// plot id -> value on a field of several.
fn truth_triples(
    meta: &FieldMeta,
    truth: &BTreeMap<String, TruthBody>,
) -> Result<Vec<(usize, usize, f64)>, ApiError> {
    let several = meta.config.trait_count() > 1;
    let mut out = Vec::new();
    for (key, entry) in truth {
        match (several, entry) {
            (false, TruthBody::Value(v)) => out.push((0, truth_value(meta, &[key], *v)?)),
            (true, TruthBody::ByPlot(values)) => {
                let t = meta.config.trait_index(Some(key)).map_err(|e| {
                    ApiError::validation(super::error::pointer(["truth", key.as_str()]), e.reason)
                })?;
                for (id, v) in values {
                    out.push((t, truth_value(meta, &[key, id], *v)?));
                }
            }
            (false, TruthBody::ByPlot(_)) => {
                return Err(ApiError::validation(
                    super::error::pointer(["truth", key.as_str()]),
                    "the field has one trait: truth maps a plot id to its true value",
                ));
            }
            (true, TruthBody::Value(_)) => {
                return Err(ApiError::validation(
                    super::error::pointer(["truth", key.as_str()]),
                    "the field has several traits: truth maps a trait name to plot id -> value",
                ));
            }
        }
    }
    Ok(out.into_iter().map(|(t, (p, v))| (t, p, v)).collect())
}

/// The plot and value of one truth entry at `path` under `/truth` (its last segment the plot id).
fn truth_value(meta: &FieldMeta, path: &[&String], value: f64) -> Result<(usize, f64), ApiError> {
    let pointer =
        super::error::pointer(std::iter::once("truth").chain(path.iter().map(|s| s.as_str())));
    let id = path[path.len() - 1];
    let plot = meta
        .plot_index(id)
        .ok_or_else(|| ApiError::validation(pointer.clone(), format!("unknown plot id {id:?}")))?;
    if !(value.is_finite() && value.abs() <= MAX_ABS_VALUE) {
        return Err(ApiError::validation(
            pointer,
            format!("truth value {value} is not a finite number"),
        ));
    }
    Ok((plot, value))
}
