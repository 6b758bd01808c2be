//! The one rule set of a field's configuration, and where its errors lie.
//!
//! [`FieldConfig::validate`] turns a [`FieldDraft`] (a field as a client describes it, plots
//! placed by cell or by rows_ranges position) into a [`FieldConfig`] and its built [`Field`], or
//! says what is wrong and where: a [`ConfigLocation`] (plot i's cell, the noise's mobile_std, a
//! lengthscale, ...). The HTTP layer renders a location as a JSON pointer; nothing here knows
//! JSON. The same rules run when a field is created and when a stored one is rebuilt, and
//! [`GpConfig::validate`] keeps hyperparameters within the ranges that keep the kernel
//! computable ([`crate::gp::OUTPUTSCALE_RANGE`], [`crate::gp::LENGTHSCALE_RANGE`],
//! [`crate::gp::MAX_NUGGET`]).

use std::collections::{HashMap, HashSet};

use super::{
    FieldConfig, GpConfig, GpModelKind, MAX_TRAITS, MAX_UNIT_LEN, PlotSpec, SessionError, TraitSpec,
};
use crate::field::{Cell, Field, FieldError, FieldLayout, LayoutSpec, MAX_CELLS};
use crate::fusion::{FusionMode, MAX_ABS_VALUE, MAX_ID_LEN, NoiseModel, has_control, is_label};
use crate::gp::{LENGTHSCALE_RANGE, MAX_NUGGET, MeanSpec, OUTPUTSCALE_RANGE};

/// Where in a field's configuration a problem lies.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConfigLocation {
    /// The field's name.
    Name,
    /// The unit of the measured trait.
    Unit,
    /// The list of feature names as a whole.
    Features,
    /// One feature name.
    Feature(usize),
    /// The list of plots as a whole.
    Plots,
    /// A member of one plot.
    Plot {
        /// 0-based index of the plot in the list.
        index: usize,
        /// The member of that plot.
        member: PlotMember,
    },
    /// A member of the layout.
    Layout(LayoutMember),
    /// A member of the noise model.
    Noise(NoiseMember),
    /// A member of the GP hyperparameters.
    Gp(GpMember),
    /// The list of traits as a whole.
    Traits,
    /// A member of one trait.
    Trait {
        /// 0-based index of the trait in the list.
        index: usize,
        /// The member of that trait.
        member: TraitMember,
    },
    /// A member of one trait's own GP hyperparameters (`gp.traits`, keyed by the trait's name).
    TraitGp {
        /// 0-based index of the trait in the field's trait list.
        index: usize,
        /// The member of that trait's hyperparameters.
        member: GpMember,
    },
}

/// A member of one trait.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TraitMember {
    /// The trait's name (not a label, or used by another trait).
    Name,
    /// The trait's unit.
    Unit,
    /// A member of the trait's noise model.
    Noise(NoiseMember),
}

/// A member of one plot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlotMember {
    /// The plot as a whole (e.g. both or neither of cell and position).
    Whole,
    /// The plot's id (missing, too long or used by another plot).
    Id,
    /// The plot's cell (off the grid, blocked, unreachable or taken).
    Cell,
    /// The plot's rows_ranges position (outside the layout).
    Position,
    /// The list of feature values.
    Features,
    /// One feature value.
    Feature(usize),
}

/// A member of the layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayoutMember {
    /// The layout as a whole.
    Whole,
    /// A member of a rows_ranges layout.
    RowsRanges(RowsRangesMember),
}

/// A member of a rows_ranges layout.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RowsRangesMember {
    /// `plot_columns`: the number of plot columns.
    PlotColumns,
    /// `ranges`: the number of plots per plot column.
    Ranges,
    /// `alley_every`: an alley row after every so many ranges.
    AlleyEvery,
    /// `alleys_after`: the explicit alley positions.
    AlleysAfter,
}

/// A member of the noise model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseMember {
    /// `static_std`.
    StaticStd,
    /// `mobile_std`.
    MobileStd,
}

/// A member of the GP hyperparameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GpMember {
    /// `outputscale`.
    Outputscale,
    /// The list of lengthscales as a whole.
    Lengthscales,
    /// One lengthscale (0-based index, the feature's).
    Lengthscale(usize),
    /// `nugget`.
    Nugget,
    /// `mean`.
    Mean,
    /// `traits`: the per-trait hyperparameters (a name that is no trait of the field, or
    /// `traits` within a trait's own).
    Traits,
    /// `coregionalization` as a whole (B: not one row per trait, not symmetric positive
    /// definite, or given for the independent model).
    Coregionalization,
    /// One row of `coregionalization` (not one entry per trait, or an entry out of range).
    CoregionalizationRow(usize),
    /// `rank`.
    Rank,
    /// `approximation`.
    Approximation,
}

/// Where a plot of a rows_ranges field lies: plot column (0-based) and range (1-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PlotPosition {
    /// Plot column, 0-based, below the layout's `plot_columns`.
    pub column: usize,
    /// Range, 1-based, at most the layout's `ranges`.
    pub range: usize,
}

/// A plot as a client describes it: exactly one of `cell` and `position` must be given.
#[derive(Clone, Debug, PartialEq)]
pub struct PlotDraft {
    /// The plot's id, to be unique within the field.
    pub id: String,
    /// The grid cell, when the plot is placed by cell.
    pub cell: Option<Cell>,
    /// The rows_ranges position, when the plot is placed by position.
    pub position: Option<PlotPosition>,
    /// One value per feature of the field.
    pub features: Vec<f64>,
    /// Keep the plot out of the GP and of plans ([`PlotSpec::holdout`]).
    pub holdout: bool,
}

/// A field as a client describes it, before [`FieldConfig::validate`].
#[derive(Clone, Debug, PartialEq)]
pub struct FieldDraft {
    /// See [`FieldConfig::name`].
    pub name: String,
    /// See [`FieldConfig::layout`].
    pub layout: LayoutSpec,
    /// See [`FieldConfig::features`].
    pub features: Vec<String>,
    /// The plots, each placed by cell or by position.
    pub plots: Vec<PlotDraft>,
    /// See [`FieldConfig::noise`].
    pub noise: NoiseModel,
    /// See [`FieldConfig::gp`].
    pub gp: Option<GpConfig>,
    /// See [`FieldConfig::fusion`].
    pub fusion: FusionMode,
    /// See [`FieldConfig::unit`].
    pub unit: Option<String>,
    /// See [`FieldConfig::traits`]; `None`: the one default trait (an empty list is refused).
    pub traits: Option<Vec<TraitSpec>>,
}

/// The sizes a deployment allows beyond the rules themselves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConfigLimits {
    /// Most plots a field may have (default: no limit).
    pub max_plots: usize,
    /// Capped at [`MAX_CELLS`].
    pub max_cells: usize,
}

impl Default for ConfigLimits {
    fn default() -> Self {
        Self {
            max_plots: usize::MAX,
            max_cells: MAX_CELLS,
        }
    }
}

impl From<FieldConfig> for FieldDraft {
    fn from(config: FieldConfig) -> Self {
        FieldDraft {
            name: config.name,
            layout: config.layout,
            features: config.features,
            plots: config
                .plots
                .into_iter()
                .map(|p| PlotDraft {
                    id: p.id,
                    cell: Some(p.cell),
                    position: None,
                    features: p.features,
                    holdout: p.holdout,
                })
                .collect(),
            noise: config.noise,
            gp: config.gp,
            fusion: config.fusion,
            unit: config.unit,
            traits: (!config.traits.is_empty()).then_some(config.traits),
        }
    }
}

pub(super) fn invalid(at: ConfigLocation, reason: impl Into<String>) -> SessionError {
    SessionError::InvalidConfig {
        at,
        reason: reason.into(),
    }
}

impl FieldConfig {
    /// The rule set of a field: name, feature names, noise, hyperparameters, plot count, the
    /// layout, every plot's id, features and placement, and every plot on a distinct free
    /// reachable cell. Resolves positions to cells. Returns the configuration with the field it
    /// builds.
    pub fn validate(
        draft: FieldDraft,
        limits: &ConfigLimits,
    ) -> Result<(FieldConfig, Field), SessionError> {
        check_name(&draft.name)?;
        check_unit(draft.unit.as_deref(), ConfigLocation::Unit)?;
        check_feature_names(&draft.features)?;
        check_noise(&draft.noise, ConfigLocation::Noise)?;
        if let Some(traits) = &draft.traits {
            check_traits(traits)?;
        }
        if let Some(gp) = &draft.gp {
            let default = [TraitSpec::default_trait()];
            let traits = draft.traits.as_deref().unwrap_or(&default);
            gp.validate_for(draft.features.len(), traits)?;
        }
        if draft.plots.is_empty() {
            return Err(invalid(
                ConfigLocation::Plots,
                "a field needs at least one plot",
            ));
        }
        if draft.plots.len() > limits.max_plots {
            return Err(SessionError::TooManyPlots {
                given: draft.plots.len(),
                max: limits.max_plots,
            });
        }
        let layout =
            FieldLayout::from_spec_within(&draft.layout, limits.max_cells).map_err(|error| {
                SessionError::Field {
                    at: layout_location(&draft.layout, &error),
                    error,
                }
            })?;
        let dims = draft.features.len();
        let mut ids = HashMap::with_capacity(draft.plots.len());
        let mut cells = Vec::with_capacity(draft.plots.len());
        for (index, p) in draft.plots.iter().enumerate() {
            check_plot(index, p, dims, &mut ids)?;
            cells.push(place(index, p, &layout)?);
        }
        drop(ids);
        let plots: Vec<PlotSpec> = draft
            .plots
            .into_iter()
            .zip(cells)
            .map(|(p, cell)| PlotSpec {
                id: p.id,
                cell,
                features: p.features,
                holdout: p.holdout,
            })
            .collect();
        let field =
            Field::new(layout, plots.iter().map(|p| p.cell).collect()).map_err(|error| {
                SessionError::Field {
                    at: plot_location(&error),
                    error,
                }
            })?;
        let config = FieldConfig {
            name: draft.name,
            layout: draft.layout,
            features: draft.features,
            plots,
            noise: draft.noise,
            gp: draft.gp,
            fusion: draft.fusion,
            unit: draft.unit,
            traits: draft.traits.unwrap_or_default(),
        };
        Ok((config, field))
    }
}

fn check_name(name: &str) -> Result<(), SessionError> {
    if name.trim().is_empty() || !is_label(name) {
        return Err(invalid(
            ConfigLocation::Name,
            format!(
                "name must be 1 to {MAX_ID_LEN} characters, not blank, without control characters"
            ),
        ));
    }
    Ok(())
}

fn check_unit(unit: Option<&str>, at: ConfigLocation) -> Result<(), SessionError> {
    if let Some(unit) = unit
        && (unit.trim().is_empty() || unit.chars().count() > MAX_UNIT_LEN || has_control(unit))
    {
        return Err(invalid(
            at,
            format!(
                "unit must be 1 to {MAX_UNIT_LEN} characters, not blank, without control characters"
            ),
        ));
    }
    Ok(())
}

fn check_feature_names(features: &[String]) -> Result<(), SessionError> {
    if features.is_empty() {
        return Err(invalid(
            ConfigLocation::Features,
            "a field needs at least one feature",
        ));
    }
    let mut names = HashSet::new();
    for (k, name) in features.iter().enumerate() {
        if name.is_empty()
            || name.len() > MAX_ID_LEN
            || has_control(name)
            || !names.insert(name.as_str())
        {
            return Err(invalid(
                ConfigLocation::Feature(k),
                format!(
                    "feature name {name:?} is empty, repeated, longer than {MAX_ID_LEN} bytes or holds a control character"
                ),
            ));
        }
    }
    Ok(())
}

/// 1 to [`MAX_TRAITS`] traits (counted before anything per trait is built), names labels and
/// distinct, units and noise by the field's own rules.
fn check_traits(traits: &[TraitSpec]) -> Result<(), SessionError> {
    if traits.is_empty() || traits.len() > MAX_TRAITS {
        return Err(invalid(
            ConfigLocation::Traits,
            format!(
                "{} traits given, a field measures 1 to {MAX_TRAITS} (omit traits for the one trait \"value\")",
                traits.len()
            ),
        ));
    }
    for (index, t) in traits.iter().enumerate() {
        let at = |member| ConfigLocation::Trait { index, member };
        if t.name.trim().is_empty() || !is_label(&t.name) {
            return Err(invalid(
                at(TraitMember::Name),
                format!(
                    "trait name must be 1 to {MAX_ID_LEN} characters, not blank, without control characters"
                ),
            ));
        }
        if let Some(first) = traits[..index].iter().position(|u| u.name == t.name) {
            return Err(invalid(
                at(TraitMember::Name),
                format!("trait name {:?} is also used by trait {first}", t.name),
            ));
        }
        check_unit(t.unit.as_deref(), at(TraitMember::Unit))?;
        if let Some(noise) = &t.noise {
            check_noise(noise, |m| at(TraitMember::Noise(m)))?;
        }
    }
    Ok(())
}

fn check_noise(
    noise: &NoiseModel,
    at: impl Fn(NoiseMember) -> ConfigLocation,
) -> Result<(), SessionError> {
    let stds = [
        (NoiseMember::StaticStd, "static_std", noise.static_std),
        (NoiseMember::MobileStd, "mobile_std", noise.mobile_std),
    ];
    for (member, what, value) in stds {
        if !(value.is_finite() && value > 0.0 && value <= MAX_ABS_VALUE) {
            return Err(invalid(
                at(member),
                format!("{what} must be a positive finite number, got {value}"),
            ));
        }
    }
    Ok(())
}

/// Id (present, unique), feature count and finite feature values of plot `index`.
fn check_plot<'a>(
    index: usize,
    p: &'a PlotDraft,
    dims: usize,
    ids: &mut HashMap<&'a str, usize>,
) -> Result<(), SessionError> {
    let at = |member| ConfigLocation::Plot { index, member };
    if !is_label(&p.id) {
        return Err(invalid(
            at(PlotMember::Id),
            format!("plot id must be 1 to {MAX_ID_LEN} characters without control characters"),
        ));
    }
    if let Some(first) = ids.insert(p.id.as_str(), index) {
        return Err(invalid(
            at(PlotMember::Id),
            format!("plot id {:?} is also used by plot {first}", p.id),
        ));
    }
    if p.features.len() != dims {
        return Err(invalid(
            at(PlotMember::Features),
            format!(
                "{} feature values given, the field has {dims} features",
                p.features.len()
            ),
        ));
    }
    for (k, x) in p.features.iter().enumerate() {
        if !(x.is_finite() && x.abs() <= MAX_ABS_VALUE) {
            return Err(invalid(
                at(PlotMember::Feature(k)),
                format!("feature value {x} is not a finite number"),
            ));
        }
    }
    Ok(())
}

/// The cell of plot `index`: its own, or its position's on a rows_ranges layout.
fn place(index: usize, p: &PlotDraft, layout: &FieldLayout) -> Result<Cell, SessionError> {
    let at = |member| ConfigLocation::Plot { index, member };
    match (p.cell, p.position) {
        (Some(cell), None) => Ok(cell),
        (None, Some(pos)) => layout
            .plot_position_cell(pos.column, pos.range)
            .map_err(|error| SessionError::Field {
                at: at(PlotMember::Position),
                error,
            }),
        _ => Err(invalid(
            at(PlotMember::Whole),
            "give exactly one of cell and position",
        )),
    }
}

/// Where a layout error lies (the member of a rows_ranges layout when known).
fn layout_location(layout: &LayoutSpec, err: &FieldError) -> ConfigLocation {
    let member = match (layout, err) {
        (LayoutSpec::RowsRanges(_), FieldError::ZeroDimension { what }) => match *what {
            "plot_columns" => LayoutMember::RowsRanges(RowsRangesMember::PlotColumns),
            "ranges" => LayoutMember::RowsRanges(RowsRangesMember::Ranges),
            "alley_every" => LayoutMember::RowsRanges(RowsRangesMember::AlleyEvery),
            _ => LayoutMember::Whole,
        },
        (
            LayoutSpec::RowsRanges(_),
            FieldError::AlleyOutOfRange { .. } | FieldError::DuplicateAlley { .. },
        ) => LayoutMember::RowsRanges(RowsRangesMember::AlleysAfter),
        _ => LayoutMember::Whole,
    };
    ConfigLocation::Layout(member)
}

/// Where an error of placing the plots on the layout lies.
fn plot_location(err: &FieldError) -> ConfigLocation {
    match err {
        FieldError::PlotOutOfBounds { plot, .. }
        | FieldError::PlotOnBlockedCell { plot, .. }
        | FieldError::DuplicatePlotCell { second: plot, .. }
        | FieldError::UnreachablePlot { plot, .. } => ConfigLocation::Plot {
            index: *plot,
            member: PlotMember::Cell,
        },
        _ => ConfigLocation::Layout(LayoutMember::Whole),
    }
}

impl GpConfig {
    /// The multi-task members: B T x T, finite, symmetric positive definite; rank 1 to T; both
    /// only for the multi-task model, which has no per-trait hyperparameters.
    fn check_model(&self, traits: usize) -> Result<(), SessionError> {
        let at = |m| ConfigLocation::Gp(m);
        if self.model == GpModelKind::Independent {
            let given = [
                (
                    GpMember::Coregionalization,
                    self.coregionalization.is_some(),
                ),
                (GpMember::Rank, self.rank.is_some()),
                (GpMember::Nugget, !self.nuggets.is_empty()),
                (GpMember::Mean, !self.means.is_empty()),
            ];
            if let Some((member, _)) = given.into_iter().find(|g| g.1) {
                return Err(invalid(
                    at(member),
                    "only the multitask model takes this member",
                ));
            }
            return Ok(());
        }
        if !self.traits.is_empty() {
            return Err(invalid(
                at(GpMember::Traits),
                "the multitask model has one set of hyperparameters for every trait",
            ));
        }
        self.check_per_trait(traits)?;
        if let Some(rank) = self.rank
            && !(1..=traits).contains(&rank)
        {
            return Err(invalid(
                at(GpMember::Rank),
                format!("rank must be 1 to the field's {traits} traits, got {rank}"),
            ));
        }
        let Some(b) = &self.coregionalization else {
            return Ok(());
        };
        if b.len() != traits {
            return Err(invalid(
                at(GpMember::Coregionalization),
                format!("B has {} rows, the field has {traits} traits", b.len()),
            ));
        }
        if let Some(i) = b.iter().position(|row| row.len() != traits) {
            return Err(invalid(
                at(GpMember::CoregionalizationRow(i)),
                format!(
                    "row {i} of B has {} entries, the field has {traits} traits",
                    b[i].len()
                ),
            ));
        }
        crate::gp::Coregionalization::Full { b: b.clone() }
            .validated_matrix()
            .map(drop)
            .map_err(|e| {
                invalid(
                    at(GpMember::Coregionalization),
                    format!("B must be symmetric positive definite with finite entries: {e}"),
                )
            })
    }
}

impl GpConfig {
    /// The multi-task model's per-trait nuggets and means: one per trait, each as the shared
    /// member's rule.
    fn check_per_trait(&self, traits: usize) -> Result<(), SessionError> {
        let lengths = [
            (GpMember::Nugget, self.nuggets.len()),
            (GpMember::Mean, self.means.len()),
        ];
        for (member, len) in lengths {
            if len != 0 && len != traits {
                return Err(invalid(
                    ConfigLocation::Gp(member),
                    format!("{len} values given, one per trait: the field has {traits}"),
                ));
            }
        }
        for &n in &self.nuggets {
            in_range(GpMember::Nugget, "every nugget", n, (0.0, MAX_NUGGET))?;
        }
        for &m in &self.means {
            if let MeanSpec::Fixed(m) = m
                && !(m.is_finite() && m.abs() <= MAX_ABS_VALUE)
            {
                return Err(invalid(
                    ConfigLocation::Gp(GpMember::Mean),
                    format!("every mean must be a finite number or \"data\", got {m}"),
                ));
            }
        }
        Ok(())
    }
}

/// A 422-style problem at GP member `member` unless `lo <= value <= hi`.
fn in_range(
    member: GpMember,
    what: &str,
    value: f64,
    (lo, hi): (f64, f64),
) -> Result<(), SessionError> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        return Ok(());
    }
    Err(invalid(
        ConfigLocation::Gp(member),
        format!(
            "{what} must lie in [{lo:e}, {hi:e}] (the kernel is not computable beyond), got {value:e}"
        ),
    ))
}

impl GpConfig {
    /// [`GpConfig::validate`] on a field measuring `traits`: every name in
    /// [`GpConfig::traits`] is one of them, and each trait's own hyperparameters (located in
    /// that trait's) have no `traits` of their own.
    pub fn validate_for(&self, features: usize, traits: &[TraitSpec]) -> Result<(), SessionError> {
        self.check_model(traits.len())?;
        for (name, own) in &self.traits {
            let Some(index) = traits.iter().position(|t| &t.name == name) else {
                return Err(invalid(
                    ConfigLocation::Gp(GpMember::Traits),
                    format!("gp.traits names {name:?}, which is no trait of the field"),
                ));
            };
            let at = |member| ConfigLocation::TraitGp { index, member };
            if !own.traits.is_empty() {
                return Err(invalid(
                    at(GpMember::Traits),
                    "a trait's own hyperparameters have no traits of their own",
                ));
            }
            if !own.approximation.is_auto() {
                return Err(invalid(
                    at(GpMember::Approximation),
                    "the approximation is the field's: set it on gp, not on one trait",
                ));
            }
            own.validate(features).map_err(|e| match e {
                SessionError::InvalidConfig {
                    at: ConfigLocation::Gp(member),
                    reason,
                } => invalid(at(member), reason),
                other => other,
            })?;
        }
        self.validate(features)
    }

    /// Checks the hyperparameters for `features` feature dimensions (and those of
    /// [`GpConfig::traits`], located at the shared member).
    pub fn validate(&self, features: usize) -> Result<(), SessionError> {
        for own in self.traits.values() {
            own.validate(features)?;
        }
        in_range(
            GpMember::Outputscale,
            "outputscale",
            self.outputscale,
            OUTPUTSCALE_RANGE,
        )?;
        if self.lengthscales.len() != features {
            return Err(invalid(
                ConfigLocation::Gp(GpMember::Lengthscales),
                format!(
                    "{} lengthscales given, the field has {features} features",
                    self.lengthscales.len()
                ),
            ));
        }
        for (d, &l) in self.lengthscales.iter().enumerate() {
            in_range(
                GpMember::Lengthscale(d),
                "a lengthscale",
                l,
                LENGTHSCALE_RANGE,
            )?;
        }
        in_range(GpMember::Nugget, "nugget", self.nugget, (0.0, MAX_NUGGET))?;
        if let MeanSpec::Fixed(m) = self.mean
            && !(m.is_finite() && m.abs() <= MAX_ABS_VALUE)
        {
            return Err(invalid(
                ConfigLocation::Gp(GpMember::Mean),
                format!("mean must be a finite number or \"data\", got {m}"),
            ));
        }
        Ok(())
    }
}
