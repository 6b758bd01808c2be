//! Planning: greedy static selection (A*), the candidate path set, path scoring, the exact
//! branch-and-bound search, the exhaustive reference enumeration, the segmented planner and the
//! strategies of the paper (DESIGN.md section 5).
//!
//! Shape: `greedy` and `score` read the model only through `gp::ConditionalCovariance` (no
//! kernel parameters here), over several traits through `traits.rs`'s covariance of
//! (plot, trait) units; `space` builds the junction graph of a request, `walk` is the one
//! depth-first walk over it, of which `search` (the exact search, the plain candidate visitor)
//! holds the sinks; `enumerate` walks the cell grid on its own as the tests' oracle;
//! `strategies` and `segmented` assemble plans, every phase reading one `Ctx`.
//!
//! Owns *what to measure next and along which path*; it reads the model (a GP conditioned on
//! the fused data D) but never changes it, and knows nothing of HTTP, storage or fusion.
//! Invariants: every returned path starts at the request's pose, is contiguous, never reverses,
//! stays within `budget` and first-enters every waypoint exactly at its static observation;
//! every score is finite.

mod bound;
mod enumerate;
#[doc(hidden)]
pub mod fixture;
mod greedy;
mod score;
mod search;
mod segmented;
mod space;
mod strategies;
#[cfg(test)]
mod tests;
mod tour;
mod traits;
#[cfg(test)]
mod traits_tests;
mod walk;

use std::time::{Duration, Instant};

use faer::MatRef;
use serde::{Deserialize, Serialize};

use crate::field::{Cell, Field, Heading, Pose};
use crate::fusion::MeasurementKind;
use crate::gp::{ExactGp, GpError};
use crate::work::{Interrupted, WorkBudget};

pub use greedy::{select_static_plots, select_static_plots_by, select_static_plots_within};
pub use score::{observations_along, score_observations, score_observations_within};
pub use traits::{Hypothetical, TraitCache, TraitGp, TraitModel};

/// Which plan to make (DESIGN.md 5.9).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// The most informative path through the greedy static set (the paper's MaxEnt).
    #[default]
    MaxEntropy,
    /// A minimum-cost path through the greedy static set; ties broken by the seeded RNG.
    Shortest,
    /// A candidate path with as many mobile samples as the max-entropy one (seeded RNG).
    EquiSample,
    /// Serpentine coverage, every plot entered measured static.
    NaiveStatic,
    /// Serpentine coverage, every plot entered measured mobile.
    NaiveMobile,
}

impl Strategy {
    /// The kind every plot entered is measured with, for the naive serpentine strategies.
    pub fn naive_kind(self) -> Option<MeasurementKind> {
        match self {
            Strategy::NaiveStatic => Some(MeasurementKind::Static),
            Strategy::NaiveMobile => Some(MeasurementKind::Mobile),
            _ => None,
        }
    }

    /// Whether the strategy searches the whole batch at once with `planner`, carrying a bit
    /// mask of visited waypoints (so at most [`MAX_EXACT_WAYPOINTS`] of them).
    pub fn searches_whole_batch(self, planner: Planner) -> bool {
        match self {
            Strategy::Shortest | Strategy::EquiSample => true,
            Strategy::MaxEntropy => matches!(planner, Planner::Exact | Planner::Enumerate),
            Strategy::NaiveStatic | Strategy::NaiveMobile => false,
        }
    }
}

/// How a path is scored (DESIGN.md 5.5).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Criterion {
    /// H(P_m | A*, D): entropy of the mobile observations (the paper's criterion).
    #[default]
    Entropy,
    /// I(f; P_m | A*, D) = 1/2 logdet(I + Sigma_PP / sigma^2): does not reward noise.
    MutualInformation,
    /// sum over the region's plots r of Var(f_r | A*, D) - Var(f_r | P_m, A*, D): how much the
    /// mobile readings lower the summed posterior variance of the plots the plan can reach.
    /// Not submodular in general, so the exact search's edge bound is a heuristic for it and
    /// such a plan never claims `complete`.
    VarianceReduction,
}

/// How the static set A* is chosen (greedy, p picks, each conditioned on as a static reading
/// before the next). Every objective may use every plot of the field; a holdout plot counts
/// like any other unmeasured plot, and only plots neither holdout nor already read static are
/// picked.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Selection {
    /// The plot of largest posterior variance, argmax H(a | A, D) (the paper's; lazy).
    #[default]
    MaxVariance,
    /// The plot that most raises I(Z_A; Z_rest), the mutual information between the readings
    /// of the chosen plots and those of every other plot of the field (Krause, Singh and
    /// Guestrin 2008): high variance given A, low variance given the rest, so it avoids the
    /// field's edges. Fields of at most [`crate::gp::DENSE_SELECTION_MAX_POINTS`] plots.
    MutualInformation,
    /// The plot whose reading most lowers the summed posterior variance of f over every plot of
    /// the field. Fields of at most [`crate::gp::DENSE_SELECTION_MAX_POINTS`] plots.
    VarianceReduction,
}

impl Criterion {
    /// The name the API and the simulator spell it with.
    pub fn name(self) -> &'static str {
        match self {
            Criterion::Entropy => "entropy",
            Criterion::MutualInformation => "mutual_information",
            Criterion::VarianceReduction => "variance_reduction",
        }
    }
}

impl Selection {
    /// The name the API and the simulator spell it with.
    pub fn name(self) -> &'static str {
        match self {
            Selection::MaxVariance => "max_variance",
            Selection::MutualInformation => "mutual_information",
            Selection::VarianceReduction => "variance_reduction",
        }
    }
}

/// Which search answers a max-entropy request (DESIGN.md 5.6-5.8).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Planner {
    /// Branch and bound over the junction graph with incremental scoring.
    Exact,
    /// Plain enumeration over the cell grid, every path scored from scratch (the reference).
    Enumerate,
    /// Waypoints in nearest-neighbour order, each leg planned exactly.
    Segmented,
    /// Segmented first (a plan within the budget at once), then exact seeded with its score in
    /// the time left; `complete` says whether the answer is the proven optimum.
    #[default]
    Auto,
}

/// A planning request.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanRequest {
    /// Where the robot is now.
    pub pose: Pose,
    /// Number of static plots (waypoints) in the batch.
    pub p: usize,
    /// Slack xi: the budget is c_min + slack.
    pub slack: usize,
    /// Which plan to make.
    pub strategy: Strategy,
    /// How a path is scored.
    pub criterion: Criterion,
    /// How the static set is chosen.
    pub selection: Selection,
    /// Which search answers a max-entropy request.
    pub planner: Planner,
    /// At most this many complete candidate paths are examined.
    pub max_candidates: u64,
    /// Wall-clock limit of the whole request.
    pub time_limit: Duration,
    /// Seed of the RNG that breaks ties (shortest, equi_sample).
    pub seed: u64,
    /// Naive strategies: cells to advance (default: the max-entropy plan's c_min, or 20).
    pub distance: Option<usize>,
    /// Trait indices every plot entry measures (empty: every trait of the field). The
    /// session turns them into the model's [`TraitModel`]; the planner reads only that.
    pub measures: Vec<usize>,
    /// Weight of each measured trait (one per `measures` entry, or per field trait when
    /// `measures` is empty; empty: 1 each).
    pub weights: Vec<f64>,
    /// The static plots are chosen among this many eligible plots nearest the robot by
    /// corridor distance (`None`: every eligible plot). The session applies it (and a window
    /// of its own on an approximated field); the planner reads the plots it leaves.
    pub window: Option<usize>,
}

impl PlanRequest {
    /// A max-entropy request with the default criterion, planner and limits.
    pub fn new(pose: Pose, p: usize, slack: usize) -> Self {
        PlanRequest {
            pose,
            p,
            slack,
            strategy: Strategy::MaxEntropy,
            criterion: Criterion::Entropy,
            selection: Selection::MaxVariance,
            planner: Planner::Auto,
            max_candidates: DEFAULT_MAX_CANDIDATES,
            time_limit: DEFAULT_TIME_LIMIT,
            seed: 0,
            distance: None,
            measures: Vec::new(),
            weights: Vec::new(),
            window: None,
        }
    }
}

/// Default candidate limit of a request.
pub const DEFAULT_MAX_CANDIDATES: u64 = 2_000_000;
/// Default time limit of a request.
pub const DEFAULT_TIME_LIMIT: Duration = Duration::from_secs(5);
/// Largest batch the exact planner accepts (its state carries a waypoint bit mask).
pub const MAX_EXACT_WAYPOINTS: usize = 12;
/// Largest batch any planner accepts.
pub const MAX_WAYPOINTS: usize = 64;
/// Naive strategies advance this far when there is no max-entropy plan to copy the length from.
pub const DEFAULT_NAIVE_DISTANCE: usize = 20;

/// A naive plan advances at most this many moves per free cell of the layout (the serpentine
/// covers the field and turns back at its edges).
pub const NAIVE_DISTANCE_PER_FREE_CELL: usize = 8;

/// What the planner needs from the model.
#[derive(Clone, Copy, Debug)]
pub struct PlanModel<'a> {
    /// GP conditioned on the fused data D.
    pub gp: &'a ExactGp,
    /// One row per plot (plot index order).
    pub plot_features: MatRef<'a, f64>,
    /// Per plot: never planned for, never measured.
    pub holdout: &'a [bool],
    /// Per plot: already has a static reading.
    pub has_static: &'a [bool],
    /// sigma_s^2 (the nugget is added by the planner from the GP's hyperparameters).
    pub static_var: f64,
    /// sigma_m^2.
    pub mobile_var: f64,
    /// Several traits measured at every plot entry: the plan reads their GPs, noises and
    /// weights from here and `gp`, `static_var` and `mobile_var` are not used. `None`: one
    /// trait, `gp`'s.
    pub traits: Option<&'a TraitModel<'a>>,
}

/// One measurement the plan takes, in path order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PathObservation {
    /// The plot measured (index into the field's plots).
    pub plot: usize,
    /// Static (the robot stops) or mobile (taken while driving past).
    pub kind: MeasurementKind,
}

/// The answer to a [`PlanRequest`]; every strategy returns this shape.
#[derive(Clone, Debug, PartialEq)]
pub struct Plan {
    /// The static set A* in selection order (naive_static: the plots it measures static).
    pub static_plots: Vec<usize>,
    /// Cells from the start cell (included) to the end.
    pub path: Vec<Cell>,
    /// Heading at the end of the path.
    pub end_heading: Heading,
    /// Every measurement along the path, in path order (static at the batch, mobile elsewhere).
    pub observations: Vec<PathObservation>,
    /// Moves (= `path.len() - 1`).
    pub length: usize,
    /// The budget the path respects (c_min + slack; naive: the distance).
    pub budget: usize,
    /// Moves of the shortest path from the pose through the batch (naive: the distance).
    pub c_min: usize,
    /// False when `c_min` is the shortest tour found rather than the proven minimum (the
    /// segmented planner over more than 12 waypoints): an upper bound.
    pub c_min_exact: bool,
    /// Moves of the budget the path does not use (`budget - length`): the best path may be
    /// shorter, and the segmented planner's last leg may be unable to spend what is left.
    pub slack_unused: usize,
    /// The criterion's value of the mobile observations given D and the static ones.
    pub score: f64,
    /// Complete candidate paths examined.
    pub candidates: u64,
    /// False when a limit stopped the search (the plan is the best found so far).
    pub complete: bool,
    /// Wall-clock time the planner took.
    pub elapsed: Duration,
}

impl Plan {
    /// The pose at the end of the path.
    pub fn end_pose(&self) -> Pose {
        Pose::new(
            *self.path.last().expect("a plan path holds its start cell"),
            self.end_heading,
        )
    }

    /// Number of mobile observations.
    pub fn mobile_count(&self) -> usize {
        self.observations
            .iter()
            .filter(|o| o.kind == MeasurementKind::Mobile)
            .count()
    }
}

/// Why no plan could be made.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The batch asks for more static plots than are eligible.
    #[error(
        "{requested} static plots requested but only {eligible} plots are eligible (not holdout, no static reading)"
    )]
    NotEnoughPlots {
        /// The batch size asked for (p).
        requested: usize,
        /// Plots neither holdout nor already measured static.
        eligible: usize,
    },
    /// The robot's pose is not on a free cell.
    #[error("the pose cell [{}, {}] is not a free cell of the layout", cell.0, cell.1)]
    PoseNotFree {
        /// The pose's cell.
        cell: Cell,
    },
    /// The request contradicts itself or the field (e.g. p = 0).
    #[error("invalid plan request: {reason}")]
    InvalidRequest {
        /// What is wrong.
        reason: String,
    },
    /// A naive strategy's distance is over its limit.
    #[error(
        "distance {distance} exceeds {limit} ({NAIVE_DISTANCE_PER_FREE_CELL} moves per free cell of the layout)"
    )]
    DistanceTooLong {
        /// The distance asked for.
        distance: usize,
        /// The most this layout allows.
        limit: usize,
    },
    /// The model given to the planner does not describe this field (a caller's bug).
    #[error("the model does not match the field: {reason}")]
    ModelMismatch {
        /// What does not match.
        reason: String,
    },
    /// No path within the budget visits every waypoint.
    #[error("no path from the pose visits every waypoint (candidates examined: {candidates})")]
    NoPathFound {
        /// Complete candidate paths examined before giving up.
        candidates: u64,
    },
    /// The GP could not answer (e.g. a matrix that cannot be factored).
    #[error(transparent)]
    Gp(#[from] GpError),
    /// A planner invariant failed (a bug; reported, never a panic).
    #[error("internal planner error: {0}")]
    Internal(String),
    /// The plan's time limit (or the request's deadline) passed before any path existed.
    #[error("the time limit was reached while {phase}, before a path was found")]
    TimeLimit {
        /// What the planner was doing.
        phase: String,
    },
    /// The request ended (answered, timed out, client gone) while planning.
    #[error("planning was cancelled while {phase}")]
    Cancelled {
        /// What the planner was doing.
        phase: String,
    },
}

impl PlanError {
    /// The error for work that `phase` could not finish within `budget`.
    pub(crate) fn interrupted(cause: Interrupted, phase: &str) -> Self {
        let phase = phase.to_string();
        match cause {
            Interrupted::DeadlineExceeded => PlanError::TimeLimit { phase },
            Interrupted::Cancelled => PlanError::Cancelled { phase },
        }
    }

    /// Maps a GP error of `phase`, turning an interruption into [`PlanError::TimeLimit`] or
    /// [`PlanError::Cancelled`].
    pub(crate) fn from_gp(err: GpError, phase: &str) -> Self {
        match err {
            GpError::Interrupted(cause) => Self::interrupted(cause, phase),
            other => PlanError::Gp(other),
        }
    }
}

/// `Err` naming `phase` once `budget` has run out.
pub(crate) fn checkpoint(budget: &WorkBudget, phase: &str) -> Result<(), PlanError> {
    budget
        .check()
        .map_err(|cause| PlanError::interrupted(cause, phase))
}

/// Search limits shared by the phases of one request.
///
/// `budget` ends at `deadline` (the plan's time limit, or a phase's share of it) or when the
/// request is cancelled; every phase checks it. `grace` ends a little after the plan's own
/// deadline: the cheap work that completes a plan once a path exists (shortest fallback legs,
/// scoring the chosen path) checks it instead, so a plan is answered within
/// max(1/12 of its time limit, 80 ms) of its deadline (inside the 10 % or 100 ms the API
/// promises).
#[derive(Clone, Debug)]
pub(crate) struct Limits {
    pub max_candidates: u64,
    pub deadline: Instant,
    pub budget: WorkBudget,
    pub grace: WorkBudget,
}

impl Limits {
    /// Limits ending at `deadline`, within the request's `outer` budget.
    pub(crate) fn new(max_candidates: u64, deadline: Instant, outer: &WorkBudget) -> Self {
        let left = deadline.saturating_duration_since(Instant::now());
        let grace = (left / 12).max(Duration::from_millis(80));
        Limits {
            max_candidates,
            deadline,
            budget: outer.narrowed(deadline),
            grace: outer.narrowed(deadline + grace),
        }
    }

    /// A phase's own, earlier deadline and candidate share (the grace stays the plan's).
    pub(crate) fn sub(&self, max_candidates: u64, deadline: Instant) -> Self {
        Limits {
            max_candidates,
            deadline,
            budget: self.budget.narrowed(deadline),
            grace: self.grace.clone(),
        }
    }

    pub(crate) fn expired(&self) -> bool {
        self.budget.check().is_err()
    }

    /// `Err` naming `phase` once the budget has run out.
    pub(crate) fn check(&self, phase: &str) -> Result<(), PlanError> {
        checkpoint(&self.budget, phase)
    }
}

/// A path a planner found, before its observations are read off.
pub(crate) struct Found {
    pub path: Vec<Cell>,
    pub end_heading: Heading,
    pub budget: usize,
    pub c_min: usize,
    pub c_min_exact: bool,
    pub score: f64,
    pub candidates: u64,
    pub complete: bool,
}

/// What every phase of one plan request reads: the field, the model, the request and the
/// limits of the phase (one argument instead of four).
#[derive(Clone, Copy)]
pub(crate) struct Ctx<'c, 'm> {
    pub field: &'c Field,
    pub model: PlanModel<'m>,
    pub req: &'c PlanRequest,
    pub limits: &'c Limits,
}

impl<'c, 'm> Ctx<'c, 'm> {
    /// The same request within other `limits` (a phase's share of the time).
    pub(crate) fn within<'d>(&self, limits: &'d Limits) -> Ctx<'d, 'm>
    where
        'c: 'd,
    {
        Ctx { limits, ..*self }
    }
}

/// Makes the plan the request asks for (no deadline beyond the request's own time limit).
pub fn plan_next(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
) -> Result<Plan, PlanError> {
    plan_next_within(field, model, req, &WorkBudget::unlimited())
}

/// Makes the plan the request asks for. `budget` is the request's: the plan ends at the
/// earlier of its deadline and `req.time_limit` from now, and stops when it is cancelled.
pub fn plan_next_within(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    budget: &WorkBudget,
) -> Result<Plan, PlanError> {
    let started = Instant::now();
    validate(field, model, req)?;
    let limits = Limits::new(req.max_candidates.max(1), started + req.time_limit, budget);
    let cx = Ctx {
        field,
        model: *model,
        req,
        limits: &limits,
    };
    let mut plan = match req.strategy {
        Strategy::MaxEntropy => strategies::max_entropy(&cx)?,
        Strategy::Shortest => strategies::shortest(&cx)?,
        Strategy::EquiSample => strategies::equi_sample(&cx)?,
        Strategy::NaiveStatic => strategies::naive(&cx, MeasurementKind::Static)?,
        Strategy::NaiveMobile => strategies::naive(&cx, MeasurementKind::Mobile)?,
    };
    plan.elapsed = started.elapsed();
    // The exact search's bound is proven for entropy and mutual information (submodular), not
    // for variance reduction: a searched plan is the best found, never a proven optimum (the
    // plain enumeration scores every candidate and needs no bound).
    if req.criterion == Criterion::VarianceReduction
        && req.strategy == Strategy::MaxEntropy
        && req.planner != Planner::Enumerate
    {
        plan.complete = false;
    }
    if !plan.score.is_finite() {
        return Err(PlanError::Internal("non-finite plan score".into()));
    }
    Ok(plan)
}

fn validate(field: &Field, model: &PlanModel<'_>, req: &PlanRequest) -> Result<(), PlanError> {
    let n = field.plot_count();
    let mismatch = |reason: String| Err(PlanError::ModelMismatch { reason });
    if model.plot_features.nrows() != n {
        return mismatch(format!(
            "{} feature rows for {n} plots",
            model.plot_features.nrows()
        ));
    }
    if model.plot_features.ncols() != model.gp.dim() {
        return mismatch(format!(
            "{} feature columns, the GP has {} features",
            model.plot_features.ncols(),
            model.gp.dim()
        ));
    }
    if model.holdout.len() != n || model.has_static.len() != n {
        return mismatch(format!(
            "holdout ({}) and has_static ({}) must have one entry per plot ({n})",
            model.holdout.len(),
            model.has_static.len()
        ));
    }
    for (name, v) in [
        ("static_var", model.static_var),
        ("mobile_var", model.mobile_var),
    ] {
        if !v.is_finite() || v < 0.0 {
            return Err(PlanError::InvalidRequest {
                reason: format!("{name} must be finite and >= 0, got {v}"),
            });
        }
    }
    if let Some(traits) = model.traits {
        traits.validate(model.plot_features.ncols())?;
        if req.criterion == Criterion::VarianceReduction {
            return Err(PlanError::InvalidRequest {
                reason: "criterion variance_reduction scores one trait; use entropy or mutual_information to plan for several traits".into(),
            });
        }
        if req.selection != Selection::MaxVariance {
            return Err(PlanError::InvalidRequest {
                reason: format!(
                    "selection {} takes one trait; max_variance (the joint entropy of a plot's traits) plans for several",
                    req.selection.name()
                ),
            });
        }
    } else if model.mobile_var + model.gp.hyperparameters().nugget <= 0.0 {
        return Err(PlanError::InvalidRequest {
            reason: "mobile noise variance plus nugget must be positive (repeated mobile readings would be singular)".into(),
        });
    }
    if !field.layout().is_free(req.pose.cell) {
        return Err(PlanError::PoseNotFree {
            cell: req.pose.cell,
        });
    }
    if req.p > MAX_WAYPOINTS {
        return Err(PlanError::InvalidRequest {
            reason: format!("p = {} exceeds the limit of {MAX_WAYPOINTS}", req.p),
        });
    }
    let naive = req.strategy.naive_kind().is_some();
    if let Some(distance) = req.distance.filter(|_| naive) {
        let limit = field
            .layout()
            .free_count()
            .saturating_mul(NAIVE_DISTANCE_PER_FREE_CELL);
        if distance > limit {
            return Err(PlanError::DistanceTooLong { distance, limit });
        }
    }
    if req.p == 0 && !naive {
        return Err(PlanError::InvalidRequest {
            reason: "p must be at least 1".into(),
        });
    }
    // Searches over the whole batch carry a bit mask of visited waypoints in their state.
    if req.strategy.searches_whole_batch(req.planner) && req.p > MAX_EXACT_WAYPOINTS {
        return Err(PlanError::InvalidRequest {
            reason: format!(
                "at most {MAX_EXACT_WAYPOINTS} waypoints for this strategy and planner; use max_entropy with the segmented or auto planner"
            ),
        });
    }
    Ok(())
}
