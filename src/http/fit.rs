//! `POST /v1/fields/{id}/fit`: maximum-marginal-likelihood hyperparameters on the field's
//! current fused data (on a field of several traits: each trait's, independently), stored (a
//! new field version) and used from then on.
//!
//! The optimisation runs on a blocking thread under the field's lock; the result is stored
//! before the response, and every session (in this instance or another) picks it up at its
//! next catch-up because the version changed.

use std::time::Instant;

use axum::Json;
use axum::extract::{Path, State};
use axum::http::StatusCode;

use super::convert;
use super::dto::{FitBody, FitResponse};
use super::error::{ApiError, Problem};
use super::extract::{ETag, OptionalJson};
use super::live::{Work, with_session_as};
use super::state::AppState;
use crate::fusion::MAX_ABS_VALUE;
use crate::gp::FitOptions;
use crate::session::{Approximation, MAX_TRAITS, SessionError};
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// This resource's routes, merged into `/v1` by [`super::router`].
pub(super) fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(fit))
}

const MAX_RESTARTS: usize = 20;
const MAX_ITERATIONS: usize = 5000;

/// Fit the GP hyperparameters on the field's readings.
#[utoipa::path(post, path = "/v1/fields/{id}/fit", tag = "model", security(("bearer" = [])),
    params(("id" = String, Path, description = "Field id")),
    request_body(content = FitBody, description = "Optional fit options: absent or empty means all defaults"),
    responses(
        (status = 200, description = "Fitted and stored", body = FitResponse,
            headers(("etag" = String, description = "The new field version as a strong entity tag"))),
        (status = 409, description = "Not enough data to fit, or the fitted hyperparameters leave the accepted range (urn:phenoplan:problem:cannot-fit)", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Bad options", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn fit(
    State(state): State<AppState>,
    Path(id): Path<String>,
    OptionalJson(body): OptionalJson<FitBody>,
) -> Result<(ETag, Json<FitResponse>), ApiError> {
    let opts = fit_options(&body)?;
    let (max_n, max_bytes) = (
        state.limits.max_fit_observations,
        state.limits.max_request_bytes,
    );
    let started = Instant::now();
    let (model, rank) = (body.model.map(convert::gp_model), body.rank);
    let ((gp, lml, iterations, checked), _) =
        with_session_as(&state, &id, None, Work::Heavy, move |session, _, budget| {
            let current = session.config().gp.as_ref();
            let model = model.or(current.map(|g| g.model)).unwrap_or_default();
            let n = session.fit_observations(model);
            // The Vecchia fit is linear in n: its memory estimate below bounds it.
            let exact = session.approximation_in_use() != Approximation::Vecchia;
            if exact && n > max_n {
                return Err(ApiError::new(
                    StatusCode::UNPROCESSABLE_ENTITY,
                    "too-many-observations",
                    "Too many observations to fit",
                    format!(
                        "the field has {n} observed plots, an exact fit may use at most {max_n} (see --max-fit-observations, or set gp.approximation to vecchia)"
                    ),
                )
                .at(""));
            }
            let bytes = session.fit_bytes_of(model);
            if bytes > max_bytes {
                return Err(convert::too_much_memory("", "this fit", bytes, max_bytes));
            }
            let rank = rank.or(current.and_then(|g| g.rank));
            let (gp, lml, iterations) = session.fit_model(model, rank, &opts, budget)?;
            // What is stored must be what a client may send back (POST /v1/fields checks these
            // bounds).
            let checked = gp.validate_for(gp.lengthscales.len(), &session.config().trait_specs());
            Ok((gp, lml, iterations, checked))
        })
        .await?;
    let elapsed = started.elapsed();
    state.metrics.record_fit(elapsed);
    if let Err(e) = checked {
        let reason = match e {
            SessionError::InvalidConfig { reason, .. } => reason,
            other => other.to_string(),
        };
        return Err(ApiError::conflict(
            "cannot-fit",
            format!(
                "the fitted hyperparameters leave the accepted range ({reason}); rescale the \
                 readings or fix the nugget"
            ),
        ));
    }
    let json = serde_json::to_string(&gp).map_err(ApiError::internal)?;
    let version = state.store.save_fit(&id, json, lml).await?;
    tracing::info!(field = %id, lml, iterations, elapsed_ms = elapsed.as_secs_f64() * 1e3, "fitted");
    Ok((
        ETag(version),
        Json(FitResponse {
            hyperparameters: convert::gp_body(&gp),
            log_marginal_likelihood: lml,
            iterations,
            elapsed_ms: elapsed.as_secs_f64() * 1e3,
            version,
        }),
    ))
}

fn fit_options(body: &FitBody) -> Result<FitOptions, ApiError> {
    let defaults = FitOptions::default();
    let restarts = body.restarts.unwrap_or(defaults.restarts);
    if !(1..=MAX_RESTARTS).contains(&restarts) {
        return Err(ApiError::validation(
            "/restarts",
            format!("restarts must be between 1 and {MAX_RESTARTS}, got {restarts}"),
        ));
    }
    let max_iterations = body.max_iterations.unwrap_or(defaults.max_iterations);
    if !(1..=MAX_ITERATIONS).contains(&max_iterations) {
        return Err(ApiError::validation(
            "/max_iterations",
            format!("max_iterations must be between 1 and {MAX_ITERATIONS}, got {max_iterations}"),
        ));
    }
    if let Some(rank) = body.rank
        && !(1..=MAX_TRAITS).contains(&rank)
    {
        // A rank of W is at most the number of traits (the session checks the field's).
        return Err(ApiError::validation(
            "/rank",
            format!("rank must be between 1 and {MAX_TRAITS}, got {rank}"),
        ));
    }
    if let Some(n) = body.fix_nugget
        && !(0.0..=MAX_ABS_VALUE).contains(&n)
    {
        return Err(ApiError::validation(
            "/fix_nugget",
            format!("fix_nugget must be a finite number >= 0, got {n}"),
        ));
    }
    Ok(FitOptions {
        restarts,
        fix_nugget: body.fix_nugget,
        max_iterations,
        seed: body.seed.unwrap_or(defaults.seed),
    })
}
