//! Conversions between the wire types (`dto`) and the engine's types (`session`, `field`,
//! `fusion`, `plan`, `gp`), and the mapping of engine errors to problem+json: the one place where
//! a typed location of the domain ([`ConfigLocation`], [`ReadingMember`]) becomes a JSON pointer
//! ([`config_pointer`], [`reading_pointer`]).
//!
//! Kept in one place so handlers stay "extract, call the session, map" and so a change of an
//! engine type touches one file.

use axum::http::StatusCode;

use super::cache::FieldMeta;
use super::dto::{
    ApproximationBody, CreateField, CriterionBody, DataMean, FusionBody, GpBody, GpModelBody,
    HeadingBody, KindBody, LayoutBody, MeanBody, MeanValueBody, NoiseBody, NuggetBody,
    PlanResponse, PlanStatusBody, PlannedObservation, PlannerBody, PlotInfo, RowsRangesBody,
    SelectionBody, StrategyBody, TraitBody,
};
use super::error::ApiError;
use crate::field::{FieldError, Heading, LayoutSpec, RowsRangesSpec};
use crate::fusion::{
    FusionMode, MeasurementKind, NoiseModel, Reading, ReadingMember, ReadingProblem,
};
use crate::gp::MeanSpec;
use crate::plan::{Criterion, PlanError, Planner, Selection, Strategy};
use crate::session::{
    Approximation, ConfigLocation, FieldDraft, GpConfig, GpMember, GpModelKind, LayoutMember,
    NoiseMember, PlotDraft, PlotMember, PlotPosition, PlotSpec, RowsRangesMember, SessionError,
    TraitMember, TraitSpec,
};
use crate::store::{PlanStatus, StoredMeasurement, StoredPlan};

/// FNV-1a, 64 bits: a content tag (entity tags, asset versions), not a security measure.
pub fn content_hash(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| {
        (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A tag of the robots' latest plans (each id and status): it changes when any robot plans or a
/// plan ends, so pictures of the team can be revalidated by it.
pub fn team_tag(latest: &[StoredPlan]) -> u64 {
    let text: String = latest
        .iter()
        .map(|p| format!("{}:{};", p.id, p.status.as_str()))
        .collect();
    content_hash(text.as_bytes())
}

fn mean_spec(mean: MeanValueBody) -> MeanSpec {
    match mean {
        MeanValueBody::Fixed(m) => MeanSpec::Fixed(m),
        MeanValueBody::Data(DataMean::Data) => MeanSpec::Data,
    }
}

fn mean_value_body(mean: MeanSpec) -> MeanValueBody {
    match mean {
        MeanSpec::Fixed(m) => MeanValueBody::Fixed(m),
        MeanSpec::Data => MeanValueBody::Data(DataMean::Data),
    }
}

pub fn gp_config(gp: &GpBody) -> GpConfig {
    // Per-trait values: the shared member holds the first trait's (what a field of one trait
    // and the checks of the shared members see).
    let (nugget, nuggets) = match &gp.nugget {
        NuggetBody::Shared(v) => (*v, Vec::new()),
        NuggetBody::PerTrait(v) => (v.first().copied().unwrap_or(0.0), v.clone()),
    };
    let (mean, means) = match &gp.mean {
        MeanBody::Fixed(m) => (MeanSpec::Fixed(*m), Vec::new()),
        MeanBody::Data(DataMean::Data) => (MeanSpec::Data, Vec::new()),
        MeanBody::PerTrait(v) => {
            let means: Vec<MeanSpec> = v.iter().copied().map(mean_spec).collect();
            (means.first().copied().unwrap_or_default(), means)
        }
    };
    GpConfig {
        outputscale: gp.outputscale,
        lengthscales: gp.lengthscales.clone(),
        nugget,
        nuggets,
        mean,
        means,
        traits: gp
            .traits
            .iter()
            .flatten()
            .map(|(name, own)| (name.clone(), gp_config(own)))
            .collect(),
        model: gp.model.map(gp_model).unwrap_or_default(),
        coregionalization: gp.coregionalization.clone(),
        rank: gp.rank,
        approximation: match gp.approximation {
            None | Some(ApproximationBody::Auto) => Approximation::Auto,
            Some(ApproximationBody::Exact) => Approximation::Exact,
            Some(ApproximationBody::Vecchia) => Approximation::Vecchia,
        },
    }
}

/// The body of a resolved or configured approximation.
pub fn approximation_body(a: Approximation) -> ApproximationBody {
    match a {
        Approximation::Auto => ApproximationBody::Auto,
        Approximation::Exact => ApproximationBody::Exact,
        Approximation::Vecchia => ApproximationBody::Vecchia,
    }
}

pub fn gp_model(model: GpModelBody) -> GpModelKind {
    match model {
        GpModelBody::Independent => GpModelKind::Independent,
        GpModelBody::Multitask => GpModelKind::Multitask,
    }
}

pub fn gp_body(gp: &GpConfig) -> GpBody {
    GpBody {
        model: (gp.model == GpModelKind::Multitask).then_some(GpModelBody::Multitask),
        coregionalization: gp.coregionalization.clone(),
        rank: gp.rank,
        approximation: (gp.approximation != Approximation::Auto)
            .then(|| approximation_body(gp.approximation)),
        outputscale: gp.outputscale,
        lengthscales: gp.lengthscales.clone(),
        nugget: match gp.nuggets.is_empty() {
            true => NuggetBody::Shared(gp.nugget),
            false => NuggetBody::PerTrait(gp.nuggets.clone()),
        },
        mean: match (gp.means.is_empty(), gp.mean) {
            (false, _) => {
                MeanBody::PerTrait(gp.means.iter().copied().map(mean_value_body).collect())
            }
            (true, MeanSpec::Fixed(m)) => MeanBody::Fixed(m),
            (true, MeanSpec::Data) => MeanBody::Data(DataMean::Data),
        },
        traits: (!gp.traits.is_empty()).then(|| {
            gp.traits
                .iter()
                .map(|(name, own)| (name.clone(), gp_body(own)))
                .collect()
        }),
    }
}

pub fn noise_body(noise: &NoiseModel) -> NoiseBody {
    NoiseBody {
        static_std: noise.static_std,
        mobile_std: noise.mobile_std,
    }
}

fn noise_model(noise: &NoiseBody) -> NoiseModel {
    NoiseModel {
        static_std: noise.static_std,
        mobile_std: noise.mobile_std,
    }
}

pub fn trait_body(t: &TraitSpec) -> TraitBody {
    TraitBody {
        name: t.name.clone(),
        unit: t.unit.clone(),
        noise: t.noise.as_ref().map(noise_body),
    }
}

fn trait_spec(t: TraitBody) -> TraitSpec {
    TraitSpec {
        name: t.name,
        unit: t.unit,
        noise: t.noise.as_ref().map(noise_model),
    }
}

pub fn fusion_body(fusion: FusionMode) -> FusionBody {
    match fusion {
        FusionMode::Precision => FusionBody::Precision,
        FusionMode::Paper => FusionBody::Paper,
    }
}

/// The engine's layout spec for a wire layout.
pub fn layout_spec(layout: LayoutBody) -> LayoutSpec {
    match layout {
        LayoutBody::Grid(rows) => LayoutSpec::Grid(rows),
        LayoutBody::RowsRanges(r) => LayoutSpec::RowsRanges(RowsRangesSpec {
            plot_columns: r.plot_columns,
            ranges: r.ranges,
            alley_every: r.alley_every,
            alleys_after: r.alleys_after,
        }),
    }
}

/// The wire layout of an engine layout spec.
pub fn layout_body(layout: &LayoutSpec) -> LayoutBody {
    match layout {
        LayoutSpec::Grid(rows) => LayoutBody::Grid(rows.clone()),
        LayoutSpec::RowsRanges(r) => LayoutBody::RowsRanges(RowsRangesBody {
            plot_columns: r.plot_columns,
            ranges: r.ranges,
            alley_every: r.alley_every,
            alleys_after: r.alleys_after.clone(),
        }),
    }
}

pub fn plot_info(plot: &PlotSpec) -> PlotInfo {
    PlotInfo {
        id: plot.id.clone(),
        cell: [plot.cell.0, plot.cell.1],
        features: plot.features.clone(),
        holdout: plot.holdout,
    }
}

/// A create request as the domain's draft of a field: a change of types only; every rule is
/// [`crate::session::FieldConfig::validate`]'s.
impl From<CreateField> for FieldDraft {
    fn from(body: CreateField) -> Self {
        FieldDraft {
            name: body.name,
            layout: layout_spec(body.layout),
            features: body.features,
            plots: body
                .plots
                .into_iter()
                .map(|p| PlotDraft {
                    id: p.id,
                    cell: p.cell.map(|[r, c]| (r, c)),
                    position: p.position.map(|pos| PlotPosition {
                        column: pos.column,
                        range: pos.range,
                    }),
                    features: p.features,
                    holdout: p.holdout,
                })
                .collect(),
            noise: noise_model(&body.noise),
            gp: body.gp.as_ref().map(gp_config),
            fusion: match body.fusion.unwrap_or_default() {
                FusionBody::Precision => FusionMode::Precision,
                FusionBody::Paper => FusionMode::Paper,
            },
            unit: body.unit,
            traits: body
                .traits
                .map(|traits| traits.into_iter().map(trait_spec).collect()),
        }
    }
}

/// The JSON pointer into the create-field body of a configuration location.
pub fn config_pointer(at: &ConfigLocation) -> String {
    match *at {
        ConfigLocation::Name => "/name".into(),
        ConfigLocation::Unit => "/unit".into(),
        ConfigLocation::Features => "/features".into(),
        ConfigLocation::Feature(k) => format!("/features/{k}"),
        ConfigLocation::Plots => "/plots".into(),
        ConfigLocation::Plot { index, member } => match member {
            PlotMember::Whole => format!("/plots/{index}"),
            PlotMember::Id => format!("/plots/{index}/id"),
            PlotMember::Cell => format!("/plots/{index}/cell"),
            PlotMember::Position => format!("/plots/{index}/position"),
            PlotMember::Features => format!("/plots/{index}/features"),
            PlotMember::Feature(k) => format!("/plots/{index}/features/{k}"),
        },
        ConfigLocation::Layout(LayoutMember::Whole) => "/layout".into(),
        ConfigLocation::Layout(LayoutMember::RowsRanges(member)) => {
            let name = match member {
                RowsRangesMember::PlotColumns => "plot_columns",
                RowsRangesMember::Ranges => "ranges",
                RowsRangesMember::AlleyEvery => "alley_every",
                RowsRangesMember::AlleysAfter => "alleys_after",
            };
            format!("/layout/rows_ranges/{name}")
        }
        ConfigLocation::Noise(member) => format!("/noise/{}", noise_member(member)),
        ConfigLocation::Traits => "/traits".into(),
        ConfigLocation::Trait { index, member } => match member {
            TraitMember::Name => format!("/traits/{index}/name"),
            TraitMember::Unit => format!("/traits/{index}/unit"),
            TraitMember::Noise(m) => format!("/traits/{index}/noise/{}", noise_member(m)),
        },
        ConfigLocation::Gp(member) => format!("/gp/{}", gp_member(member)),
        ConfigLocation::TraitGp { index, member } => {
            format!("/gp/traits/{index}/{}", gp_member(member))
        }
    }
}

/// [`config_pointer`] with the field's trait names, so that a location in a trait's own
/// hyperparameters names the trait's member of `gp.traits`.
pub fn config_pointer_named(at: &ConfigLocation, traits: &[String]) -> String {
    match *at {
        ConfigLocation::TraitGp { index, member } if index < traits.len() => format!(
            "{}/{}",
            super::error::pointer(["gp", "traits", traits[index].as_str()]),
            gp_member(member)
        ),
        _ => config_pointer(at),
    }
}

/// A configuration error as a 422 whose pointer names the trait at fault by its name
/// ([`config_pointer_named`]); other errors as [`ApiError::from`].
pub fn config_error(err: SessionError, traits: &[String]) -> ApiError {
    match err {
        SessionError::InvalidConfig { at, reason } => {
            ApiError::validation(config_pointer_named(&at, traits), reason)
        }
        other => other.into(),
    }
}

fn gp_member(member: GpMember) -> String {
    match member {
        GpMember::Outputscale => "outputscale".into(),
        GpMember::Lengthscales => "lengthscales".into(),
        GpMember::Lengthscale(d) => format!("lengthscales/{d}"),
        GpMember::Nugget => "nugget".into(),
        GpMember::Mean => "mean".into(),
        GpMember::Traits => "traits".into(),
        GpMember::Coregionalization => "coregionalization".into(),
        GpMember::CoregionalizationRow(i) => format!("coregionalization/{i}"),
        GpMember::Rank => "rank".into(),
        GpMember::Approximation => "approximation".into(),
    }
}

fn noise_member(member: NoiseMember) -> &'static str {
    match member {
        NoiseMember::StaticStd => "static_std",
        NoiseMember::MobileStd => "mobile_std",
    }
}

/// The JSON pointer into a measurement batch of reading `index`'s `member`.
pub fn reading_pointer(index: usize, member: ReadingMember) -> String {
    format!("/measurements/{index}/{}", member.name())
}

/// 422 for reading `index` of a batch.
pub fn reading_problem(index: usize, problem: ReadingProblem) -> ApiError {
    ApiError::validation(reading_pointer(index, problem.member), problem.reason)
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

/// A stored reading as the session's `Reading`; `None` for a plot or trait the field does not
/// have (cannot happen for readings ingested through this server, which validates both).
pub fn reading(meta: &FieldMeta, m: &StoredMeasurement) -> Option<Reading> {
    let r = &m.reading;
    Some(Reading {
        plot: meta.plot_index(&r.plot_id)?,
        kind: r.kind,
        value: r.value,
        std: r.std,
        trait_index: meta.config.trait_index(Some(&r.trait_name)).ok()?,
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
        CriterionBody::VarianceReduction => Criterion::VarianceReduction,
    }
}

pub fn selection(s: SelectionBody) -> Selection {
    match s {
        SelectionBody::MaxVariance => Selection::MaxVariance,
        SelectionBody::MutualInformation => Selection::MutualInformation,
        SelectionBody::VarianceReduction => Selection::VarianceReduction,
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
            SessionError::InvalidConfig { at, reason } => {
                ApiError::validation(config_pointer(&at), reason)
            }
            SessionError::Field {
                at,
                error: e @ FieldError::TooLarge { .. },
            } => ApiError::validation(config_pointer(&at), format!("{e} (see --max-cells)")),
            SessionError::Field { at, error } => {
                ApiError::validation(config_pointer(&at), error.to_string())
            }
            SessionError::TooManyPlots { given, max } => ApiError::validation(
                "/plots",
                format!("{given} plots given, at most {max} allowed (see --max-plots)"),
            ),
            e @ SessionError::InvalidReading { index, member, .. } => {
                ApiError::validation(reading_pointer(index, member), e.to_string())
            }
            other => ApiError::internal(other),
        }
    }
}

pub fn plan_status_body(status: PlanStatus) -> PlanStatusBody {
    match status {
        PlanStatus::Active => PlanStatusBody::Active,
        PlanStatus::Superseded => PlanStatusBody::Superseded,
        PlanStatus::Done => PlanStatusBody::Done,
        PlanStatus::Abandoned => PlanStatusBody::Abandoned,
        PlanStatus::Expired => PlanStatusBody::Expired,
    }
}

/// A stored plan as the API answers it: the planner's answer as it was stored, with the plan's
/// id and lifecycle as the store has them now (its pending observations while it is active).
pub fn plan_resource(stored: &StoredPlan) -> Result<PlanResponse, ApiError> {
    let plan: PlanResponse = serde_json::from_str(&stored.response_json).map_err(|e| {
        ApiError::internal(format!(
            "stored plan {} of field {} does not parse: {e}",
            stored.id, stored.field_id
        ))
    })?;
    Ok(with_lifecycle(plan, stored))
}

/// `plan` (the planner's answer as stored for `stored`) with the plan's id and lifecycle as the
/// store has them (its pending observations while it is active).
pub fn with_lifecycle(mut plan: PlanResponse, stored: &StoredPlan) -> PlanResponse {
    plan.plan_id = stored.id;
    plan.version = stored.version;
    plan.robot_id = stored.robot_id.clone();
    plan.status = plan_status_body(stored.status);
    plan.created_at = stored.created_at.clone();
    plan.expires_at = stored.expires_at.clone();
    plan.finished_at = stored.finished_at.clone();
    plan.conditioned_on = stored.conditioned_on.clone();
    plan.pending_observations = if stored.status == PlanStatus::Active {
        stored
            .pending()
            .map(|o| PlannedObservation {
                plot_id: o.plot_id.clone(),
                kind: kind_body(o.kind),
            })
            .collect()
    } else {
        Vec::new()
    };
    plan
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn locations_render_as_pointers_into_the_create_body() {
        let plot = |index, member| ConfigLocation::Plot { index, member };
        let cases = [
            (ConfigLocation::Name, "/name"),
            (ConfigLocation::Unit, "/unit"),
            (ConfigLocation::Feature(1), "/features/1"),
            (ConfigLocation::Plots, "/plots"),
            (plot(2, PlotMember::Whole), "/plots/2"),
            (plot(3, PlotMember::Position), "/plots/3/position"),
            (plot(0, PlotMember::Feature(4)), "/plots/0/features/4"),
            (
                ConfigLocation::Layout(LayoutMember::RowsRanges(RowsRangesMember::AlleysAfter)),
                "/layout/rows_ranges/alleys_after",
            ),
            (ConfigLocation::Layout(LayoutMember::Whole), "/layout"),
            (
                ConfigLocation::Noise(NoiseMember::StaticStd),
                "/noise/static_std",
            ),
            (
                ConfigLocation::Gp(GpMember::Lengthscale(1)),
                "/gp/lengthscales/1",
            ),
            (ConfigLocation::Traits, "/traits"),
            (
                ConfigLocation::Trait {
                    index: 2,
                    member: TraitMember::Name,
                },
                "/traits/2/name",
            ),
            (
                ConfigLocation::Trait {
                    index: 1,
                    member: TraitMember::Noise(NoiseMember::MobileStd),
                },
                "/traits/1/noise/mobile_std",
            ),
        ];
        for (at, pointer) in cases {
            assert_eq!(config_pointer(&at), pointer, "{at:?}");
        }
        assert_eq!(
            reading_pointer(3, ReadingMember::MeasuredAt),
            "/measurements/3/measured_at"
        );
        assert_eq!(
            reading_pointer(0, ReadingMember::Trait),
            "/measurements/0/trait"
        );
    }

    #[test]
    fn layouts_cross_the_wire_unchanged() {
        let bodies = [
            LayoutBody::Grid(vec!["..".into(), "#.".into()]),
            LayoutBody::RowsRanges(RowsRangesBody {
                plot_columns: 2,
                ranges: 3,
                alley_every: None,
                alleys_after: Some(vec![0, 3]),
            }),
        ];
        for body in bodies {
            let spec = layout_spec(body.clone());
            assert_eq!(layout_body(&spec), body);
            assert_eq!(
                serde_json::to_value(&spec).unwrap(),
                serde_json::to_value(&body).unwrap(),
                "the stored layout keeps the wire's shape"
            );
        }
    }
}
