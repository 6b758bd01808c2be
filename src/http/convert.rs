//! Conversions between the wire types (`dto`) and the engine's types (`session`, `field`,
//! `fusion`, `plan`, `gp`), and the mapping of engine errors to problem+json.
//!
//! Kept in one place so handlers stay "extract, call the session, map" and so a change of an
//! engine type touches one file.

use axum::http::StatusCode;

use super::dto::{
    CriterionBody, DataMean, FusionBody, GpBody, HeadingBody, KindBody, MeanBody, NoiseBody,
    PlannerBody, StrategyBody,
};
use super::error::ApiError;
use super::fields::layout_spec;
use super::state::{FieldConfigJson, FieldMeta};
use crate::field::Heading;
use crate::fusion::{FusionMode, MeasurementKind, NoiseModel, Reading};
use crate::gp::MeanSpec;
use crate::plan::{Criterion, PlanError, Planner, Strategy};
use crate::session::{FieldConfig, GpConfig, PlotSpec, SessionError};
use crate::store::StoredMeasurement;

pub fn gp_config(gp: &GpBody) -> GpConfig {
    GpConfig {
        outputscale: gp.outputscale,
        lengthscales: gp.lengthscales.clone(),
        nugget: gp.nugget,
        mean: match gp.mean {
            MeanBody::Fixed(m) => MeanSpec::Fixed(m),
            MeanBody::Data(DataMean::Data) => MeanSpec::Data,
        },
    }
}

pub fn gp_body(gp: &GpConfig) -> GpBody {
    GpBody {
        outputscale: gp.outputscale,
        lengthscales: gp.lengthscales.clone(),
        nugget: gp.nugget,
        mean: match gp.mean {
            MeanSpec::Fixed(m) => MeanBody::Fixed(m),
            MeanSpec::Data => MeanBody::Data(DataMean::Data),
        },
    }
}

pub fn noise_model(noise: &NoiseBody) -> NoiseModel {
    NoiseModel {
        static_std: noise.static_std,
        mobile_std: noise.mobile_std,
    }
}

pub fn fusion_mode(fusion: FusionBody) -> FusionMode {
    match fusion {
        FusionBody::Precision => FusionMode::Precision,
        FusionBody::Paper => FusionMode::Paper,
    }
}

/// The session configuration of a stored field with the given current hyperparameters.
pub fn field_config(config: &FieldConfigJson, gp: Option<&GpBody>) -> FieldConfig {
    FieldConfig {
        name: config.name.clone(),
        layout: layout_spec(&config.layout),
        features: config.features.clone(),
        plots: config
            .plots
            .iter()
            .map(|p| PlotSpec {
                id: p.id.clone(),
                cell: (p.cell[0], p.cell[1]),
                features: p.features.clone(),
                holdout: p.holdout,
            })
            .collect(),
        noise: noise_model(&config.noise),
        gp: gp.map(gp_config),
        fusion: fusion_mode(config.fusion),
    }
}

pub fn kind(kind: KindBody) -> MeasurementKind {
    match kind {
        KindBody::Static => MeasurementKind::Static,
        KindBody::Mobile => MeasurementKind::Mobile,
    }
}

pub fn kind_body(kind: MeasurementKind) -> KindBody {
    match kind {
        MeasurementKind::Static => KindBody::Static,
        MeasurementKind::Mobile => KindBody::Mobile,
    }
}

/// A stored reading as the session's `Reading`; `None` for a plot the field does not have
/// (cannot happen for readings ingested through this server, which validates plot ids).
pub fn reading(meta: &FieldMeta, m: &StoredMeasurement) -> Option<Reading> {
    let plot = meta.plot_index(&m.plot_id)?;
    Some(Reading {
        plot,
        kind: m.kind,
        value: m.value,
        std: m.std,
    })
}

pub fn heading(h: HeadingBody) -> Heading {
    match h {
        HeadingBody::N => Heading::N,
        HeadingBody::E => Heading::E,
        HeadingBody::S => Heading::S,
        HeadingBody::W => Heading::W,
    }
}

pub fn heading_body(h: Heading) -> HeadingBody {
    match h {
        Heading::N => HeadingBody::N,
        Heading::E => HeadingBody::E,
        Heading::S => HeadingBody::S,
        Heading::W => HeadingBody::W,
    }
}

pub fn strategy(s: StrategyBody) -> Strategy {
    match s {
        StrategyBody::MaxEntropy => Strategy::MaxEntropy,
        StrategyBody::Shortest => Strategy::Shortest,
        StrategyBody::EquiSample => Strategy::EquiSample,
        StrategyBody::NaiveStatic => Strategy::NaiveStatic,
        StrategyBody::NaiveMobile => Strategy::NaiveMobile,
    }
}

pub fn criterion(c: CriterionBody) -> Criterion {
    match c {
        CriterionBody::Entropy => Criterion::Entropy,
        CriterionBody::MutualInformation => Criterion::MutualInformation,
    }
}

pub fn planner(p: PlannerBody) -> Planner {
    match p {
        PlannerBody::Exact => Planner::Exact,
        PlannerBody::Enumerate => Planner::Enumerate,
        PlannerBody::Segmented => Planner::Segmented,
        PlannerBody::Auto => Planner::Auto,
    }
}

/// 422 `time-limit`: a plan's own time limit passed before any path existed.
pub fn time_limit(detail: String) -> ApiError {
    ApiError::new(
        StatusCode::UNPROCESSABLE_ENTITY,
        "time-limit",
        "The plan's time limit was reached before a path was found",
        format!("{detail}; raise time_limit_ms, or lower p or slack"),
    )
    .at("/time_limit_ms")
}

/// 408 `timeout`: the request's deadline passed (or the request ended) while `phase` ran; the
/// work was stopped and the field released.
pub fn timed_out(phase: &str) -> ApiError {
    ApiError::new(
        StatusCode::REQUEST_TIMEOUT,
        "timeout",
        "The request took too long",
        format!(
            "the request timeout (--request-timeout-ms) passed while {phase}; the work was stopped"
        ),
    )
}

/// 422 when the estimated working memory of a request exceeds --max-request-bytes.
pub fn too_much_memory(pointer: &str, what: &str, bytes: u64, limit: u64) -> ApiError {
    ApiError::validation(
        pointer,
        format!(
            "{what} would need about {} MiB of working memory, more than the {} MiB this server allows per request (see --max-request-bytes)",
            bytes.div_ceil(1 << 20),
            limit / (1 << 20)
        ),
    )
}

/// 409 for a field that cannot plan or predict yet.
pub fn not_fitted(field: &str) -> ApiError {
    ApiError::conflict(
        "not-fitted",
        format!(
            "field {field} has no GP hyperparameters yet: give \"gp\" at creation or POST /v1/fields/{field}/fit first"
        ),
    )
}

impl From<PlanError> for ApiError {
    fn from(err: PlanError) -> Self {
        match err {
            PlanError::NotEnoughPlots { .. } => ApiError::validation("/p", err.to_string()),
            PlanError::PoseNotFree { .. } => ApiError::validation("/pose/cell", err.to_string()),
            PlanError::InvalidRequest { .. } => ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "validation",
                "The request is not valid",
                err.to_string(),
            ),
            PlanError::DistanceTooLong { .. } => ApiError::validation("/distance", err.to_string()),
            PlanError::TimeLimit { .. } => time_limit(err.to_string()),
            PlanError::Cancelled { phase } => timed_out(&phase),
            PlanError::Gp(crate::gp::GpError::Interrupted(_)) => timed_out("planning"),
            PlanError::NoPathFound { .. } => ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                "no-path",
                "No path satisfies the request",
                format!("{err}; raise max_candidates, time_limit_ms or slack, or move the robot"),
            ),
            other => ApiError::internal(other),
        }
    }
}

impl From<SessionError> for ApiError {
    fn from(err: SessionError) -> Self {
        match err {
            SessionError::NotFitted => ApiError::conflict("not-fitted", err.to_string()),
            SessionError::CannotFit(reason) => ApiError::conflict("cannot-fit", reason),
            SessionError::Plan(e) => e.into(),
            SessionError::Interrupted { phase, .. } => timed_out(phase),
            e @ (SessionError::InvalidConfig { .. }
            | SessionError::Field(_)
            | SessionError::InvalidReading { .. }) => {
                let pointer = e.pointer().unwrap_or_default();
                ApiError::validation(pointer, e.to_string())
            }
            other => ApiError::internal(other),
        }
    }
}
