//! One field's model and live state: its configuration ([`FieldConfig`], the one field model,
//! validated by one rule set in `validate.rs`, stored as its serde JSON under
//! [`FieldConfig::FORMAT`]), layout, plots, readings, fused data, the GP and the planner.
//!
//! Owns the in-memory model of a field and nothing else: it does no I/O and knows nothing of HTTP
//! or SQL (errors carry a typed [`ConfigLocation`] or [`ReadingMember`], which the server renders
//! as JSON pointers), so the server and the simulator drive exactly the same code. The store is the source of
//! truth; a session is rebuilt by replaying the stored readings into [`FieldSession::apply_readings`].
//!
//! Planning (alone, or for a robot of a team: conditioned on the other robots' pending
//! observations and around the corridor segments they reserve) is in `planning.rs` and
//! `corridors.rs`.
//!
//! Readings are fused per (plot, trait): slot `plot * traits + trait` of `plot_readings`,
//! `fused` and `gp_row`. The model is independent per trait (DESIGN.md section 11): one GP per
//! trait, each with its own hyperparameters ([`GpConfig::for_trait`]), or multi-task (`mt`);
//! a plan reads the traits it measures (`planning.rs`).
//!
//! Invariant: `gps` is empty (no hyperparameters) or holds one GP per trait; GP `t` holds exactly
//! one observation per non-holdout plot that has readings of trait `t`, the fused value and
//! variance; `gp_row[slot]` says which row.

use std::collections::{BTreeMap, HashMap};

use faer::Mat;
use serde::{Deserialize, Serialize};

use crate::field::{Cell, Field, FieldError, LayoutSpec};
use crate::fusion::{
    FusedObservation, FusionMode, MeasurementKind, NoiseModel, Reading, ReadingMember,
    ReadingProblem, check_measure, fuse_measurements,
};
use crate::gp::{
    Coregionalization, ExactGp, FitOptions, FitResult, GpError, Hyperparameters, MeanSpec,
    MultitaskFitOptions, MultitaskGp, MultitaskHyperparameters, Nugget, NuggetFit,
    TaskObservations,
    vecchia::{VecchiaGp, VecchiaMultitaskGp},
};
use crate::plan::PlanError;
use crate::work::{Interrupted, WorkBudget};

/// A plot as the session sees it: its cell already resolved from any `position`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlotSpec {
    /// The client's id of the plot, unique within the field (readings name it).
    pub id: String,
    /// The grid cell the plot occupies: free, reachable, no other plot's.
    pub cell: Cell,
    /// One finite value per feature of the field, in the order of [`FieldConfig::features`].
    pub features: Vec<f64>,
    /// A holdout plot keeps its readings but never enters the GP nor a plan (for evaluation).
    #[serde(default)]
    pub holdout: bool,
}

/// GP hyperparameters as a field stores them.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct GpConfig {
    /// Outputscale (prior variance of the latent phenotype), within
    /// [`crate::gp::OUTPUTSCALE_RANGE`].
    pub outputscale: f64,
    /// One lengthscale per feature, in that feature's units, each within
    /// [`crate::gp::LENGTHSCALE_RANGE`].
    pub lengthscales: Vec<f64>,
    /// Variance added to every observation's own, 0 to [`crate::gp::MAX_NUGGET`] (default 0).
    #[serde(default)]
    pub nugget: f64,
    /// A number, or `"data"` (the mean of the fused targets; the default).
    #[serde(default)]
    pub mean: MeanSpec,
    /// On a field of several traits: the hyperparameters of the traits that have their own, by
    /// trait name (each without `traits` of its own); every other trait uses the members above.
    /// Empty on a field of one trait.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub traits: BTreeMap<String, GpConfig>,
    /// One GP per trait (the default) or one multi-task GP over every trait.
    #[serde(default, skip_serializing_if = "GpModelKind::is_independent")]
    pub model: GpModelKind,
    /// Multi-task model: B (T x T, symmetric positive definite, traits in the field's order),
    /// which `outputscale` multiplies; `None`: the identity.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub coregionalization: Option<Vec<Vec<f64>>>,
    /// Multi-task model: the rank of W a fit learns (B = W W^T + diag(kappa)), 1 to T;
    /// `None`: 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rank: Option<usize>,
    /// Multi-task model: one nugget per trait, in the field's order (`nugget` holds the
    /// first's); empty: `nugget` for every trait.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub nuggets: Vec<f64>,
    /// Multi-task model: one mean per trait, in the field's order (`mean` holds the first's);
    /// empty: `mean` for every trait.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub means: Vec<MeanSpec>,
    /// The exact GP, the Vecchia approximation, or `auto` (the default): exact while the field
    /// is small enough for it ([`approximation`]).
    #[serde(default, skip_serializing_if = "Approximation::is_auto")]
    pub approximation: Approximation,
}

/// The model of a field's traits (DESIGN.md section 11).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GpModelKind {
    /// One GP per trait, each with its own hyperparameters.
    #[default]
    Independent,
    /// One GP over every (plot, trait): k = s B[t, t'] m32(x, x'; l).
    Multitask,
}

impl GpModelKind {
    fn is_independent(&self) -> bool {
        *self == GpModelKind::Independent
    }
}

pub use approximation::{
    AUTO_EXACT_MAX_OBSERVATIONS, AUTO_EXACT_MAX_PLOTS, Approximation, PLAN_WINDOW_OBSERVATIONS,
    PLAN_WINDOW_PLOTS,
};

impl GpConfig {
    /// The hyperparameters of the trait named `name`: its own, else these.
    pub fn for_trait(&self, name: &str) -> &GpConfig {
        self.traits.get(name).unwrap_or(self)
    }

    fn hyperparameters(&self) -> Hyperparameters {
        Hyperparameters {
            outputscale: self.outputscale,
            lengthscales: self.lengthscales.clone(),
            nugget: self.nugget,
        }
    }
}

/// Everything that defines a field, as stored and replayed: the one field model. Built by
/// [`FieldConfig::validate`]; stored as its serde JSON under [`FieldConfig::FORMAT`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FieldConfig {
    /// The field's display name: 1 to [`crate::fusion::MAX_ID_LEN`] characters, not blank.
    pub name: String,
    /// The layout as the client described it: a grid of free and blocked cells, or a
    /// rows_ranges field.
    pub layout: LayoutSpec,
    /// Names of the plot features the GP works on, at least one, distinct.
    pub features: Vec<String>,
    /// The plots, at least one; a plot's index in this list is its index everywhere else.
    pub plots: Vec<PlotSpec>,
    /// Default reading noise per measurement kind.
    pub noise: NoiseModel,
    /// The GP hyperparameters; `None` until given at creation or fitted.
    #[serde(default)]
    pub gp: Option<GpConfig>,
    /// How a plot's readings are fused into one observation (default `precision`).
    #[serde(default)]
    pub fusion: FusionMode,
    /// Unit of the measured trait (e.g. `cm`), shown on the map and the live page: 1 to
    /// [`MAX_UNIT_LEN`] characters, not blank; `None`: none given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<String>,
    /// The traits the field measures, 1 to [`MAX_TRAITS`], names distinct; empty: the one
    /// trait [`DEFAULT_TRAIT`] (what every field created without traits stores). A trait's
    /// index in [`FieldConfig::trait_specs`] is its index everywhere else.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub traits: Vec<TraitSpec>,
}

/// Longest accepted [`FieldConfig::unit`], in characters.
pub const MAX_UNIT_LEN: usize = 32;
/// Most traits a field may measure.
pub const MAX_TRAITS: usize = 16;
/// The name of the one trait of a field created without traits.
pub const DEFAULT_TRAIT: &str = "value";

/// One trait (phenotype) a field measures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TraitSpec {
    /// The trait's name, unique in the field, as readings name it ([`crate::fusion::is_label`]).
    pub name: String,
    /// The trait's unit (rules of [`FieldConfig::unit`]); `None`: the field's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub unit: Option<String>,
    /// Default reading noise of this trait; `None`: the field's [`FieldConfig::noise`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<NoiseModel>,
}

impl TraitSpec {
    /// The one trait of a field created without traits: [`DEFAULT_TRAIT`], the field's unit
    /// and noise.
    pub fn default_trait() -> TraitSpec {
        TraitSpec {
            name: DEFAULT_TRAIT.into(),
            unit: None,
            noise: None,
        }
    }
}

impl FieldConfig {
    /// The format tag of [`FieldConfig::to_stored_json`]. Format 1 was the same members plus a
    /// `grid` size (derived from the layout, so ignored on reading).
    pub const FORMAT: i64 = 2;

    /// The JSON a field's configuration is stored as (format [`FieldConfig::FORMAT`]).
    pub fn to_stored_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string(self)
    }

    /// Reads a stored configuration of format 1 or 2.
    pub fn from_stored_json(format: i64, json: &str) -> Result<Self, StoredConfigError> {
        match format {
            1 | Self::FORMAT => serde_json::from_str(json).map_err(StoredConfigError::Parse),
            other => Err(StoredConfigError::UnknownFormat(other)),
        }
    }

    /// The field's traits: [`FieldConfig::traits`], or the one default trait when that is empty.
    pub fn trait_specs(&self) -> std::borrow::Cow<'_, [TraitSpec]> {
        if self.traits.is_empty() {
            std::borrow::Cow::Owned(vec![TraitSpec::default_trait()])
        } else {
            std::borrow::Cow::Borrowed(&self.traits)
        }
    }

    /// What the field's `gp.approximation` resolves to when its largest trait has
    /// `observations` observations ([`Approximation::resolve`]; `auto` without hyperparameters).
    pub fn approximation_at(&self, observations: usize) -> Approximation {
        let setting = self
            .gp
            .as_ref()
            .map_or_else(Default::default, |g| g.approximation);
        setting.resolve(self.plots.len(), observations)
    }

    /// Number of traits (at least 1).
    pub fn trait_count(&self) -> usize {
        self.traits.len().max(1)
    }

    /// The default reading noise of trait `t`: its own, else the field's.
    pub fn trait_noise(&self, t: usize) -> &NoiseModel {
        self.traits
            .get(t)
            .and_then(|tr| tr.noise.as_ref())
            .unwrap_or(&self.noise)
    }

    /// The index of the trait a reading names: the rule of a reading's `trait` (required when
    /// the field has more than one trait, else it may be omitted; it must name one of the
    /// field's traits).
    pub fn trait_index(&self, name: Option<&str>) -> Result<usize, ReadingProblem> {
        let specs = self.trait_specs();
        let names = || {
            specs
                .iter()
                .map(|t| format!("{:?}", t.name))
                .collect::<Vec<_>>()
                .join(", ")
        };
        match name {
            None if specs.len() == 1 => Ok(0),
            None => Err(ReadingProblem {
                member: ReadingMember::Trait,
                reason: format!(
                    "trait is required: the field measures {} traits ({})",
                    specs.len(),
                    names()
                ),
            }),
            Some(name) => specs
                .iter()
                .position(|t| t.name == name)
                .ok_or_else(|| ReadingProblem {
                    member: ReadingMember::Trait,
                    reason: format!("unknown trait {name:?}: the field measures {}", names()),
                }),
        }
    }
}

/// Why a stored configuration cannot be read.
#[derive(Debug, thiserror::Error)]
pub enum StoredConfigError {
    /// The stored format tag is neither 1 nor [`FieldConfig::FORMAT`].
    #[error("unknown configuration format {0}")]
    UnknownFormat(i64),
    /// The stored JSON does not parse as a configuration of its format.
    #[error("the configuration does not parse: {0}")]
    Parse(serde_json::Error),
}

/// The posterior of one plot's latent phenotype.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Prediction {
    /// Index of the plot in the field's plot list.
    pub plot: usize,
    /// Posterior mean, in the phenotype's units.
    pub mean: f64,
    /// Posterior variance of the latent value (no reading noise), >= 0.
    pub variance: f64,
}

/// Why a session could not be built or could not answer.
///
/// Errors about the input say where it lies: a [`ConfigLocation`] in the field's configuration,
/// or a reading's index and [`ReadingMember`].
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// A member of the configuration breaks a rule (other than the layout's and placement's).
    #[error("invalid configuration: {reason}")]
    InvalidConfig {
        /// The member at fault.
        at: ConfigLocation,
        /// The rule it breaks, in words for the client.
        reason: String,
    },
    /// The layout or the placement of the plots on it.
    #[error("invalid layout or plots: {error}")]
    Field {
        /// The layout member or plot at fault (as far as it is known).
        at: ConfigLocation,
        /// What the field model refused.
        error: FieldError,
    },
    /// More plots than the deployment's [`ConfigLimits::max_plots`].
    #[error("{given} plots given, at most {max} allowed")]
    TooManyPlots {
        /// Number of plots in the configuration.
        given: usize,
        /// The limit.
        max: usize,
    },
    /// A reading of a batch is refused; nothing of the batch was applied.
    #[error("reading {index}: {reason}")]
    InvalidReading {
        /// 0-based index of the reading in its batch.
        index: usize,
        /// The member of the reading at fault.
        member: ReadingMember,
        /// The rule it breaks, in words for the client.
        reason: String,
    },
    /// Planning or predicting needs GP hyperparameters, and the field has none.
    #[error("the field has no GP hyperparameters yet: give them at creation or POST .../fit first")]
    NotFitted,
    /// A fit is impossible on the current data (e.g. fewer than 2 observed plots); the text
    /// says why.
    #[error("cannot fit: {0}")]
    CannotFit(String),
    /// The planner refused the request or failed.
    #[error("planning failed: {0}")]
    Plan(#[from] PlanError),
    /// The GP's numerics failed (e.g. a covariance that is not positive definite).
    #[error("GP computation failed: {0}")]
    Gp(GpError),
    /// Other robots' reserved corridor segments leave no plan (the pose lies in one, or no
    /// path avoids them); the text says which.
    #[error("{0}")]
    CorridorsReserved(String),
    /// The request's deadline passed or it was cancelled while `phase` ran.
    #[error("{cause} ({phase})")]
    Interrupted {
        /// Deadline or cancellation.
        cause: Interrupted,
        /// The work that was running, e.g. `"fitting the hyperparameters"`.
        phase: &'static str,
    },
}

impl From<GpError> for SessionError {
    fn from(err: GpError) -> Self {
        SessionError::from_gp_in(err, "GP computation")
    }
}

impl SessionError {
    /// `err` of the GP, an interruption naming `phase` as the work that was running.
    pub(crate) fn from_gp_in(err: GpError, phase: &'static str) -> Self {
        match err {
            GpError::Interrupted(cause) => SessionError::Interrupted { cause, phase },
            other => SessionError::Gp(other),
        }
    }
}

/// One field's live model.
#[derive(Clone, Debug)]
pub struct FieldSession {
    config: FieldConfig,
    field: Field,
    index: HashMap<String, usize>,
    /// One row per plot, in plot order.
    features: Mat<f64>,
    holdout: Vec<bool>,
    /// Number of traits (at least 1).
    traits: usize,
    readings: Vec<Reading>,
    /// Per (plot, trait) slot.
    plot_readings: Vec<Vec<Reading>>,
    /// Per (plot, trait) slot.
    fused: Vec<Option<FusedObservation>>,
    has_static: Vec<bool>,
    /// Empty until the field has hyperparameters, then one GP per trait.
    gps: Vec<ExactGp>,
    /// Per (plot, trait) slot: the row of its trait's GP.
    gp_row: Vec<Option<usize>>,
    /// The multi-task model's GP over every (plot, trait) observation (then `gps` are its
    /// per-trait marginals; plans read `mt`); `None` for the independent model.
    mt: Option<MultitaskGp>,
    /// On a field whose model is the Vecchia approximation ([`approximation`]): one per trait,
    /// and `gps` is empty.
    approx: Vec<VecchiaGp>,
    /// The multi-task model's Vecchia GP on such a field (then `mt` is `None` and `approx` are
    /// its per-trait marginals).
    mt_vecchia: Option<VecchiaMultitaskGp>,
}

pub use planning::TeamConstraints;
pub use validate::{
    ConfigLimits, ConfigLocation, FieldDraft, GpMember, LayoutMember, NoiseMember, PlotDraft,
    PlotMember, PlotPosition, RowsRangesMember, TraitMember,
};

impl FieldSession {
    /// Validates the configuration ([`FieldConfig::validate`]) and builds an empty session (no
    /// readings yet).
    pub fn new(config: FieldConfig) -> Result<Self, SessionError> {
        let (config, field) = FieldConfig::validate(config.into(), &ConfigLimits::default())?;
        Self::from_validated(config, field)
    }

    /// The empty session of a validated configuration and the field it built.
    fn with_field(config: FieldConfig, field: Field) -> Self {
        let n = config.plots.len();
        let dims = config.features.len();
        let mut index = HashMap::with_capacity(n);
        let mut features = Mat::<f64>::zeros(n, dims);
        for (i, plot) in config.plots.iter().enumerate() {
            index.insert(plot.id.clone(), i);
            for (d, &v) in plot.features.iter().enumerate() {
                features[(i, d)] = v;
            }
        }
        let holdout = config.plots.iter().map(|p| p.holdout).collect();
        let traits = config.trait_count();
        FieldSession {
            field,
            index,
            features,
            holdout,
            traits,
            readings: Vec::new(),
            plot_readings: vec![Vec::new(); n * traits],
            fused: vec![None; n * traits],
            has_static: vec![false; n],
            gps: Vec::new(),
            gp_row: vec![None; n * traits],
            mt: None,
            approx: Vec::new(),
            mt_vecchia: None,
            config,
        }
    }

    /// [`FieldSession::new`] on a configuration that already passed [`FieldConfig::validate`]
    /// (with the field it built), with its GP built when it has hyperparameters.
    pub fn from_validated(config: FieldConfig, field: Field) -> Result<Self, SessionError> {
        let mut session = Self::with_field(config, field);
        session.rebuild_gp()?;
        Ok(session)
    }

    /// The validated configuration the session was built from (with its current `gp`).
    pub fn config(&self) -> &FieldConfig {
        &self.config
    }

    /// The built field: layout, plot cells and the corridors' junction graph.
    pub fn field(&self) -> &Field {
        &self.field
    }

    /// Number of plots (holdout included).
    pub fn plot_count(&self) -> usize {
        self.config.plots.len()
    }

    /// Index of the plot with this id; `None` when the field has no such plot.
    pub fn plot_index(&self, id: &str) -> Option<usize> {
        self.index.get(id).copied()
    }

    /// Id of the plot at `plot`, which must be below [`FieldSession::plot_count`].
    pub fn plot_id(&self, plot: usize) -> &str {
        &self.config.plots[plot].id
    }

    /// Every reading applied so far, in order.
    pub fn readings(&self) -> &[Reading] {
        &self.readings
    }

    /// The readings by kind and the plots that have any.
    pub fn reading_counts(&self) -> ReadingCounts {
        let mut counts = ReadingCounts::default();
        let mut observed = vec![false; self.plot_count()];
        for r in &self.readings {
            match r.kind {
                crate::fusion::MeasurementKind::Static => counts.static_readings += 1,
                crate::fusion::MeasurementKind::Mobile => counts.mobile_readings += 1,
            }
            observed[r.plot] = true;
        }
        counts.observed_plots = observed.iter().filter(|&&o| o).count();
        counts
    }

    /// The fused observation of a plot's first trait, if it has readings of it.
    pub fn fused(&self, plot: usize) -> Option<&FusedObservation> {
        self.fused_trait(plot, 0)
    }

    /// The fused observation of trait `t` of a plot, if it has readings of it.
    pub fn fused_trait(&self, plot: usize, t: usize) -> Option<&FusedObservation> {
        if t >= self.traits {
            return None;
        }
        self.fused
            .get(plot * self.traits + t)
            .and_then(Option::as_ref)
    }

    /// Number of traits the field measures (at least 1).
    pub fn trait_count(&self) -> usize {
        self.traits
    }

    /// True when the session has GP hyperparameters (so it can plan and predict).
    pub fn is_fitted(&self) -> bool {
        !self.gps.is_empty() || !self.approx.is_empty()
    }

    /// Observations of the first trait's GP, exact or approximate (the size estimates'
    /// reference; 0 when not fitted).
    fn first_gp_len(&self) -> usize {
        match self.approx.first() {
            Some(gp) => gp.len(),
            None => self.gps.first().map_or(0, ExactGp::len),
        }
    }

    /// Observations the GPs are conditioned on, over every trait (0 when not fitted).
    pub fn gp_observations(&self) -> usize {
        self.gps.iter().map(ExactGp::len).sum::<usize>()
            + self.approx.iter().map(VecchiaGp::len).sum::<usize>()
    }

    /// Approximate heap bytes this session holds, for a cache budget: the GP (its n x n factor
    /// with the half again appends may reserve, inputs and targets), the grid and its junction
    /// graph (about 16 bytes a cell), the plots and every reading (kept twice: in order and per
    /// plot).
    pub fn estimated_bytes(&self) -> usize {
        use std::mem::size_of;
        let dims = self.features.ncols();
        let cells = self.field.layout().height() * self.field.layout().width();
        let plots: usize = self
            .config
            .plots
            .iter()
            .map(|p| {
                size_of::<PlotSpec>()
                    + 2 * p.id.len()
                    + 16 * p.features.len()
                    + self.traits
                        * (size_of::<Vec<Reading>>() + size_of::<Option<FusedObservation>>())
                    + size_of::<Option<usize>>()
                    + size_of::<Cell>()
                    + 48
            })
            .sum();
        let readings = 2 * self.readings.len() * size_of::<Reading>();
        let gp: usize = self
            .gps
            .iter()
            .map(|gp| {
                let cap = gp.len() + gp.len() / 2;
                8 * (cap * cap + cap * (2 * dims + 4))
            })
            .sum();
        // Inputs twice (raw and scaled), targets, noises, the conditioning sets and the tree.
        let m = crate::gp::vecchia::VecchiaOptions::default().neighbours;
        let approx: usize = (self.approx.iter().map(VecchiaGp::len))
            .chain(self.mt_vecchia.iter().map(VecchiaMultitaskGp::len))
            .map(|n| 8 * n * (2 * dims + m + 8))
            .sum();
        size_of::<Self>() + 16 * cells + plots + readings + gp + approx
    }

    /// Checks a batch without applying it; the error names the first bad reading.
    pub fn validate_readings(&self, readings: &[Reading]) -> Result<(), SessionError> {
        let n = self.plot_count();
        for (index, r) in readings.iter().enumerate() {
            let bad = |p: ReadingProblem| SessionError::InvalidReading {
                index,
                member: p.member,
                reason: p.reason,
            };
            if r.plot >= n {
                return Err(bad(ReadingProblem {
                    member: ReadingMember::PlotId,
                    reason: format!("unknown plot index {}", r.plot),
                }));
            }
            if r.trait_index >= self.traits {
                return Err(bad(ReadingProblem {
                    member: ReadingMember::Trait,
                    reason: format!(
                        "unknown trait index {}, the field has {} traits",
                        r.trait_index, self.traits
                    ),
                }));
            }
            check_measure(r.value, r.std).map_err(bad)?;
        }
        Ok(())
    }

    /// Applies a batch of readings: all or nothing. Holdout plots keep their readings but they
    /// never enter the model. The GP is extended (new plots) or updated (plots read again)
    /// without refactoring from scratch.
    pub fn apply_readings(&mut self, readings: &[Reading]) -> Result<(), SessionError> {
        self.validate_readings(readings)?;
        // Only cheap per-plot state is kept for a rollback; the GP is rebuilt if a batch fails
        // halfway (a factor update that loses definiteness), which is rare.
        let before = self.snapshot();
        match self.apply_validated(readings) {
            Ok(()) => Ok(()),
            Err(e) => {
                self.restore(before);
                self.rebuild_gp()?;
                Err(e)
            }
        }
    }

    fn apply_validated(&mut self, readings: &[Reading]) -> Result<(), SessionError> {
        let mut touched: Vec<usize> = Vec::new();
        for r in readings {
            self.readings.push(*r);
            if matches!(r.kind, MeasurementKind::Static) {
                self.has_static[r.plot] = true;
            }
            if self.holdout[r.plot] {
                continue;
            }
            let slot = r.plot * self.traits + r.trait_index;
            self.plot_readings[slot].push(*r);
            touched.push(slot);
        }
        touched.sort_unstable();
        touched.dedup();
        let mut new_rows: Vec<Vec<usize>> = vec![Vec::new(); self.gps.len()];
        for &slot in &touched {
            let (plot, t) = (slot / self.traits, slot % self.traits);
            let fused = fuse_measurements(
                &self.plot_readings[slot],
                self.config.trait_noise(t),
                self.config.fusion,
            );
            // Validated readings always fuse to one observation.
            let Some(&obs) = fused.first() else { continue };
            self.fused[slot] = Some(obs);
            if let Some(gp) = self.gps.get_mut(t) {
                match self.gp_row[slot] {
                    Some(row) => gp.update_observation(row, obs.value, obs.variance)?,
                    None => new_rows[t].push(plot),
                }
            }
        }
        for (t, plots) in new_rows.iter().enumerate() {
            if plots.is_empty() {
                continue;
            }
            let (x, y, v) = self.observations_of(plots, t);
            let gp = &mut self.gps[t];
            let start = gp.len();
            gp.append_observations(x.as_ref(), &y, &v)?;
            for (k, &p) in plots.iter().enumerate() {
                self.gp_row[p * self.traits + t] = Some(start + k);
            }
        }
        if self.config.gp.is_some() && self.approximation_in_use() == Approximation::Vecchia {
            // Conditioning sets depend on the data (and an exact model may just have outgrown
            // `auto`'s bound): rebuilt whole.
            self.rebuild_gp()?;
        } else if self.mt.is_some() {
            self.mt = self.build_multitask()?;
        }
        Ok(())
    }

    fn snapshot(&self) -> Snapshot {
        Snapshot {
            readings: self.readings.len(),
            plot_readings: self.plot_readings.iter().map(Vec::len).collect(),
            fused: self.fused.clone(),
            has_static: self.has_static.clone(),
        }
    }

    fn restore(&mut self, s: Snapshot) {
        self.readings.truncate(s.readings);
        for (v, len) in self.plot_readings.iter_mut().zip(s.plot_readings) {
            v.truncate(len);
        }
        self.fused = s.fused;
        self.has_static = s.has_static;
    }

    /// Replaces the hyperparameters and rebuilds the GP on the current data.
    pub fn set_gp(&mut self, gp: GpConfig) -> Result<(), SessionError> {
        gp.validate_for(self.config.features.len(), &self.config.trait_specs())?;
        let old = self.config.gp.replace(gp);
        if let Err(e) = self.rebuild_gp() {
            self.config.gp = old;
            self.rebuild_gp()?;
            return Err(e);
        }
        Ok(())
    }

    /// Plots with an observation of trait `t`.
    fn observed_plots(&self, t: usize) -> Vec<usize> {
        (0..self.plot_count())
            .filter(|&p| self.fused[p * self.traits + t].is_some())
            .collect()
    }

    /// The hyperparameters of trait `t`, when the field has any.
    fn trait_gp_config(&self, t: usize) -> Option<&GpConfig> {
        let gp = self.config.gp.as_ref()?;
        Some(match self.config.traits.get(t) {
            Some(spec) => gp.for_trait(&spec.name),
            None => gp,
        })
    }

    fn rebuild_gp(&mut self) -> Result<(), SessionError> {
        self.gp_row = vec![None; self.fused.len()];
        self.gps.clear();
        self.approx.clear();
        self.mt = None;
        self.mt_vecchia = None;
        if self.config.gp.is_none() {
            return Ok(());
        }
        let vecchia = self.approximation_in_use() == Approximation::Vecchia;
        let (multitask, mt_vecchia) = match self.multitask_setting() {
            Some((hyper, means)) if vecchia => (None, Some(self.vecchia_multitask(hyper, &means)?)),
            _ => (self.build_multitask()?, None),
        };
        let mut approx = Vec::new();
        let mut gps = Vec::with_capacity(self.traits);
        for t in 0..self.traits {
            let Some(cfg) = self.trait_gp_config(t) else {
                break;
            };
            let plots = self.observed_plots(t);
            let mut hyper = cfg.hyperparameters();
            if let Some(b) = &cfg.coregionalization {
                // The multi-task model's marginal of trait t: s B[t, t] m32.
                hyper.outputscale *= b[t][t];
            }
            hyper.nugget = cfg.nuggets.get(t).copied().unwrap_or(hyper.nugget);
            let mean = cfg.means.get(t).copied().unwrap_or(cfg.mean);
            if vecchia {
                approx.push(self.vecchia_gp(t, &plots, hyper, mean)?);
            } else {
                let (x, y, v) = self.observations_of(&plots, t);
                gps.push(ExactGp::new(hyper, mean, x.as_ref(), &y, &v)?);
            }
            for (row, &p) in plots.iter().enumerate() {
                self.gp_row[p * self.traits + t] = Some(row);
            }
        }
        self.gps = gps;
        self.approx = approx;
        self.mt = multitask;
        self.mt_vecchia = mt_vecchia;
        Ok(())
    }

    /// The multi-task model's hyperparameters in the form of the GP library, from the field's.
    fn multitask_hyperparameters(&self, cfg: &GpConfig) -> MultitaskHyperparameters {
        let t = self.traits;
        let identity = || {
            (0..t)
                .map(|i| (0..t).map(|j| f64::from(u8::from(i == j))).collect())
                .collect()
        };
        MultitaskHyperparameters {
            outputscale: cfg.outputscale,
            lengthscales: cfg.lengthscales.clone(),
            coregionalization: Coregionalization::Full {
                b: cfg.coregionalization.clone().unwrap_or_else(identity),
            },
            nugget: match cfg.nuggets.is_empty() {
                true => Nugget::Shared(cfg.nugget),
                false => Nugget::PerTrait(cfg.nuggets.clone()),
            },
        }
    }

    /// The mean of each trait under `cfg`.
    fn trait_means(&self, cfg: &GpConfig) -> Vec<MeanSpec> {
        (0..self.traits)
            .map(|t| cfg.means.get(t).copied().unwrap_or(cfg.mean))
            .collect()
    }

    /// The multi-task hyperparameters and means, when the field's model is multitask.
    fn multitask_setting(&self) -> Option<(MultitaskHyperparameters, Vec<MeanSpec>)> {
        let cfg = self.config.gp.as_ref()?;
        (cfg.model == GpModelKind::Multitask)
            .then(|| (self.multitask_hyperparameters(cfg), self.trait_means(cfg)))
    }

    /// The exact multi-task GP on every (plot, trait) observation, when the field's model is
    /// multitask.
    fn build_multitask(&self) -> Result<Option<MultitaskGp>, SessionError> {
        let Some((hyper, means)) = self.multitask_setting() else {
            return Ok(None);
        };
        let (x, traits, y, v) = self.task_observations();
        let obs = TaskObservations {
            x: x.as_ref(),
            traits: &traits,
            y: &y,
            noise_var: &v,
        };
        Ok(Some(MultitaskGp::new(hyper, &means, obs)?))
    }

    /// Every fused (plot, trait) observation in slot order: features, trait indices, values and
    /// variances.
    fn task_observations(&self) -> (Mat<f64>, Vec<usize>, Vec<f64>, Vec<f64>) {
        let slots: Vec<(usize, &FusedObservation)> = self
            .fused
            .iter()
            .enumerate()
            .filter_map(|(slot, f)| f.as_ref().map(|f| (slot, f)))
            .collect();
        let plots: Vec<usize> = slots.iter().map(|(s, _)| s / self.traits).collect();
        (
            self.gather_features(&plots),
            slots.iter().map(|(s, _)| s % self.traits).collect(),
            slots.iter().map(|(_, f)| f.value).collect(),
            slots.iter().map(|(_, f)| f.variance).collect(),
        )
    }

    /// Features, fused values and fused variances of trait `t` at plots that have an
    /// observation of it.
    fn observations_of(&self, plots: &[usize], t: usize) -> (Mat<f64>, Vec<f64>, Vec<f64>) {
        let fused = |p: usize| self.fused[p * self.traits + t].expect("plot has an observation");
        (
            self.gather_features(plots),
            plots.iter().map(|&p| fused(p).value).collect(),
            plots.iter().map(|&p| fused(p).variance).collect(),
        )
    }

    fn gather_features(&self, plots: &[usize]) -> Mat<f64> {
        let dims = self.features.ncols();
        Mat::from_fn(plots.len(), dims, |i, d| self.features[(plots[i], d)])
    }

    /// Number of observations the largest of the traits' GPs conditions on (non-holdout plots
    /// with readings of its trait): the n of a fit.
    pub fn observation_count(&self) -> usize {
        (0..self.traits)
            .map(|t| {
                self.fused
                    .iter()
                    .skip(t)
                    .step_by(self.traits)
                    .filter(|f| f.is_some())
                    .count()
            })
            .max()
            .unwrap_or(0)
    }

    /// Fits the hyperparameters by maximum marginal likelihood on the current fused data.
    /// Pure: the caller stores the result and then calls [`FieldSession::set_gp`]. Stops with
    /// [`SessionError::Interrupted`] once `budget` runs out (checked before every likelihood
    /// evaluation).
    pub fn fit(&self, opts: &FitOptions, budget: &WorkBudget) -> Result<FitResult, SessionError> {
        self.fit_trait(0, opts, budget)
    }

    /// [`FieldSession::fit`] of every trait, in trait order (independently: the joint log
    /// marginal likelihood is their sum).
    pub fn fit_traits(
        &self,
        opts: &FitOptions,
        budget: &WorkBudget,
    ) -> Result<Vec<FitResult>, SessionError> {
        (0..self.traits)
            .map(|t| self.fit_trait(t, opts, budget))
            .collect()
    }

    fn fit_trait(
        &self,
        t: usize,
        opts: &FitOptions,
        budget: &WorkBudget,
    ) -> Result<FitResult, SessionError> {
        let plots = self.observed_plots(t);
        if plots.len() < 2 {
            let of = match self.config.traits.get(t) {
                Some(spec) if self.traits > 1 => format!(" of trait {:?}", spec.name),
                _ => String::new(),
            };
            return Err(SessionError::CannotFit(format!(
                "fitting needs readings{of} of at least 2 plots that are not holdout, the field has {}",
                plots.len()
            )));
        }
        let mean = self.trait_gp_config(t).map(|g| g.mean).unwrap_or_default();
        let (x, y, v) = self.observations_of(&plots, t);
        let fitted = match self.approximation_in_use() {
            Approximation::Vecchia => crate::gp::vecchia::fit_vecchia(
                x.as_ref(),
                &y,
                &v,
                mean,
                opts,
                &crate::gp::vecchia::VecchiaOptions::default(),
                budget,
            ),
            _ => crate::gp::fit_hyperparameters_within(x.as_ref(), &y, &v, mean, opts, budget),
        };
        fitted.map_err(|e| SessionError::from_gp_in(e, "fitting the hyperparameters"))
    }

    /// The GP configuration a fit result becomes, keeping the field's mean setting.
    pub fn gp_config_from_fit(&self, fit: &FitResult) -> GpConfig {
        GpConfig {
            approximation: self.approximation_setting(),
            ..self.trait_config_from_fit(0, fit)
        }
    }

    fn trait_config_from_fit(&self, t: usize, fit: &FitResult) -> GpConfig {
        let h = &fit.hyperparameters;
        GpConfig {
            outputscale: h.outputscale,
            lengthscales: h.lengthscales.clone(),
            nugget: h.nugget,
            mean: self.trait_gp_config(t).map(|g| g.mean).unwrap_or_default(),
            ..GpConfig::default()
        }
    }

    /// The field's `gp.approximation` setting (`auto` before it has hyperparameters).
    fn approximation_setting(&self) -> Approximation {
        self.config
            .gp
            .as_ref()
            .map_or_else(Default::default, |g| g.approximation)
    }

    /// Fits the field's model (`model`, the rank of W for the multi-task one): each trait's GP
    /// independently (the log marginal likelihood is their sum), or the multi-task GP on every
    /// observation. Returns the configuration, its log marginal likelihood and the iterations.
    pub fn fit_model(
        &self,
        model: GpModelKind,
        rank: Option<usize>,
        opts: &FitOptions,
        budget: &WorkBudget,
    ) -> Result<(GpConfig, f64, usize), SessionError> {
        if model == GpModelKind::Independent {
            let results = self.fit_traits(opts, budget)?;
            let gp = self
                .gp_config_from_fits(&results)
                .ok_or_else(|| SessionError::CannotFit("the field has no trait".into()))?;
            let lml = results.iter().map(|r| r.log_marginal_likelihood).sum();
            return Ok((gp, lml, results.iter().map(|r| r.iterations).sum()));
        }
        let (x, traits, y, v) = self.task_observations();
        if y.len() < 2 {
            return Err(SessionError::CannotFit(format!(
                "fitting needs at least 2 observations of plots that are not holdout, the field has {}",
                y.len()
            )));
        }
        let rank = rank.unwrap_or(1);
        let current = self.config.gp.clone().unwrap_or_default();
        let per_trait = !current.nuggets.is_empty();
        let mt_opts = MultitaskFitOptions {
            restarts: opts.restarts,
            max_iterations: opts.max_iterations,
            seed: opts.seed,
            rank,
            coregionalization: None,
            nugget: match (opts.fix_nugget, per_trait) {
                (Some(n), _) => NuggetFit::Fixed(Nugget::Shared(n)),
                (None, true) => NuggetFit::PerTrait,
                (None, false) => NuggetFit::Shared,
            },
        };
        let obs = TaskObservations {
            x: x.as_ref(),
            traits: &traits,
            y: &y,
            noise_var: &v,
        };
        let means = self.trait_means(&current);
        let fit = match self.approximation_in_use() {
            Approximation::Vecchia => crate::gp::vecchia::fit_multitask_vecchia(
                obs,
                self.traits,
                &means,
                &mt_opts,
                &crate::gp::vecchia::VecchiaOptions::multitask(),
                budget,
            ),
            _ => crate::gp::fit_multitask_within(obs, self.traits, &means, &mt_opts, budget),
        }
        .map_err(|e| SessionError::from_gp_in(e, "fitting the hyperparameters"))?;
        let h = &fit.hyperparameters;
        let b = h.coregionalization.matrix();
        let nuggets = h.nugget.per_trait(self.traits);
        let gp = GpConfig {
            outputscale: h.outputscale,
            lengthscales: h.lengthscales.clone(),
            nugget: nuggets[0],
            nuggets: if per_trait { nuggets } else { Vec::new() },
            mean: current.mean,
            means: current.means,
            model,
            coregionalization: Some(
                (0..self.traits)
                    .map(|i| (0..self.traits).map(|j| b[(i, j)]).collect())
                    .collect(),
            ),
            rank: Some(rank),
            approximation: current.approximation,
            ..GpConfig::default()
        };
        Ok((gp, fit.log_marginal_likelihood, fit.iterations))
    }

    /// The GP configuration of [`FieldSession::fit_traits`]' results: the first trait's as the
    /// shared members and, on a field of several traits, every trait's by name.
    pub fn gp_config_from_fits(&self, fits: &[FitResult]) -> Option<GpConfig> {
        let mut gp = self.gp_config_from_fit(fits.first()?);
        if self.traits > 1 {
            gp.traits = self
                .config
                .traits
                .iter()
                .zip(fits)
                .enumerate()
                .map(|(t, (spec, fit))| (spec.name.clone(), self.trait_config_from_fit(t, fit)))
                .collect();
        }
        Some(gp)
    }

    /// Posterior mean and variance of the latent phenotype at the given plots (in blocks,
    /// checking `budget` before each).
    pub fn predict(
        &self,
        plots: &[usize],
        budget: &WorkBudget,
    ) -> Result<Vec<Prediction>, SessionError> {
        self.predict_trait(plots, 0, budget)
    }

    /// [`FieldSession::predict`] of trait `t` (below [`FieldSession::trait_count`]).
    pub fn predict_trait(
        &self,
        plots: &[usize],
        t: usize,
        budget: &WorkBudget,
    ) -> Result<Vec<Prediction>, SessionError> {
        if t >= self.gps.len().max(self.approx.len()) {
            return Err(SessionError::NotFitted);
        }
        let x = self.gather_features(plots);
        let traits = vec![t; plots.len()];
        let posterior = match (&self.mt, &self.mt_vecchia, self.approx.get(t)) {
            (Some(mt), _, _) => mt.posterior_mean_variance_within(x.as_ref(), &traits, budget),
            (None, Some(mt), _) => mt.posterior_mean_variance(x.as_ref(), &traits, budget),
            (None, None, Some(gp)) => gp.posterior_mean_variance(x.as_ref(), budget),
            (None, None, None) => self.gps[t].posterior_mean_variance_within(x.as_ref(), budget),
        };
        let (mean, var) = posterior.map_err(|e| SessionError::from_gp_in(e, "predicting"))?;
        Ok(plots
            .iter()
            .zip(mean.into_iter().zip(var))
            .map(|(&plot, (mean, variance))| Prediction {
                plot,
                mean,
                variance: variance.max(0.0),
            })
            .collect())
    }

    /// Plots marked holdout, in plot order.
    pub fn holdout_plots(&self) -> Vec<usize> {
        (0..self.plot_count())
            .filter(|&p| self.holdout[p])
            .collect()
    }
}

/// How many readings a session holds ([`FieldSession::reading_counts`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ReadingCounts {
    /// Static readings (stopped at the plot).
    pub static_readings: usize,
    /// Mobile readings (taken while driving).
    pub mobile_readings: usize,
    /// Plots with at least one reading.
    pub observed_plots: usize,
}

/// What [`FieldSession::apply_readings`] restores when a batch fails halfway.
#[derive(Debug)]
struct Snapshot {
    readings: usize,
    plot_readings: Vec<usize>,
    fused: Vec<Option<FusedObservation>>,
    has_static: Vec<bool>,
}

mod approximation;
#[cfg(test)]
mod approximation_tests;
pub mod corridors;
mod estimate;
mod planning;
#[cfg(test)]
mod tests;
mod validate;
