//! Bodies of `POST/GET/DELETE /v1/fields`: layout, plots, noise, GP hyperparameters, fusion.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

use super::{Bounded, Cell, FeatureName, Lengthscale, NuggetValue};

/// The occupancy grid of a field: `{"grid": [...]}` or `{"rows_ranges": {...}}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
#[schema(example = json!({"rows_ranges": {"plot_columns": 10, "ranges": 20, "alley_every": 5}}))]
pub enum LayoutBody {
    /// One string per grid row, north first: `.` free, `#` blocked.
    #[schema(title = "GridLayout")]
    Grid(Vec<String>),
    /// The standard breeding field: plot columns on even grid columns, alleys as full rows.
    #[schema(title = "RowsRangesLayout")]
    RowsRanges(RowsRangesBody),
}

/// A rows x ranges breeding field (DESIGN.md section 2).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"plot_columns": 15, "ranges": 25, "alley_every": 5}))]
pub struct RowsRangesBody {
    /// Number of plot columns (grid width is 2 * plot_columns - 1).
    pub plot_columns: usize,
    /// Number of ranges (1-based in plot positions).
    pub ranges: usize,
    /// An alley row before range 1 and after every `alley_every` ranges.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alley_every: Option<usize>,
    /// Explicit alley positions: range counts after which an alley row sits (0 = before range 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alleys_after: Option<Vec<usize>>,
}

/// Where a plot of a rows_ranges field lies: plot column (0-based) and range (1-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"column": 0, "range": 1}))]
pub struct PlotPosition {
    pub column: usize,
    pub range: usize,
}

/// A plot as given when creating a field: either `cell` or (rows_ranges only) `position`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"id": "P-0001", "position": {"column": 0, "range": 1}, "features": [0.0, 1.0, 0.8, 0.41], "holdout": false}))]
pub struct PlotBody {
    /// The client's id for the plot, unique in the field (1 to 200 characters).
    #[schema(min_length = 1, max_length = 200)]
    pub id: String,
    /// `[row, col]` of the free cell where the robot measures this plot.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Cell>, inline)]
    pub cell: Option<[usize; 2]>,
    /// Instead of `cell`, for rows_ranges layouts.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub position: Option<PlotPosition>,
    /// Feature values, in the field's feature order (finite, magnitude at most 1e12).
    #[schema(value_type = Vec<Bounded>, inline)]
    pub features: Vec<f64>,
    /// Never planned for, never entering the model: kept for evaluation.
    #[serde(default)]
    pub holdout: bool,
}

/// A plot as stored: its cell resolved.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"id": "P-0001", "cell": [1, 0], "features": [0.0, 1.0, 0.8, 0.41], "holdout": false}))]
pub struct PlotInfo {
    pub id: String,
    #[schema(value_type = Cell, inline)]
    pub cell: [usize; 2],
    pub features: Vec<f64>,
    pub holdout: bool,
}

/// Standard deviations of the two sensors (used for readings that give no `std`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"static_std": 0.5, "mobile_std": 2.5}))]
pub struct NoiseBody {
    #[schema(exclusive_minimum = 0.0, maximum = 1e12)]
    pub static_std: f64,
    #[schema(exclusive_minimum = 0.0, maximum = 1e12)]
    pub mobile_std: f64,
}

/// One trait (phenotype) the field measures.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"name": "plant_height", "unit": "cm", "noise": {"static_std": 0.5, "mobile_std": 2.5}}))]
pub struct TraitBody {
    /// Unique in the field; readings name it in `trait` (1 to 200 characters, not blank).
    #[schema(min_length = 1, max_length = 200, pattern = r"\S")]
    pub name: String,
    /// The trait's unit (1 to 32 characters); default: the field's `unit`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(min_length = 1, max_length = 32)]
    pub unit: Option<String>,
    /// Default reading noise of this trait; default: the field's `noise`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<NoiseBody>,
}

/// The string `"data"`: the GP mean is the mean of the fused targets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum DataMean {
    Data,
}

/// A constant GP mean: a number, or `"data"` (the mean of the fused targets).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum MeanValueBody {
    Fixed(f64),
    Data(DataMean),
}

/// The constant GP mean: a number, or `"data"` (the mean of the fused targets); for the
/// multitask model also one of those per trait, in the field's order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum MeanBody {
    Fixed(f64),
    Data(DataMean),
    #[schema(title = "PerTraitMean")]
    PerTrait(Vec<MeanValueBody>),
}

/// The nugget variance: a number (every trait), or for the multitask model one per trait, in
/// the field's order; each between 0 and 1e24.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum NuggetBody {
    #[schema(title = "SharedNugget", value_type = NuggetValue)]
    Shared(f64),
    #[schema(title = "PerTraitNugget", value_type = Vec<NuggetValue>)]
    PerTrait(Vec<f64>),
}

impl Default for MeanBody {
    fn default() -> Self {
        MeanBody::Data(DataMean::Data)
    }
}

/// Which GP answers for a field.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ApproximationBody {
    /// Exact while the field is small enough (at most 20000 plots and 600 observations of a
    /// trait, either model), the Vecchia GP beyond.
    Auto,
    /// The exact GP.
    Exact,
    /// The Vecchia (nearest-neighbour) GP: each observation conditioned on its 40 nearest
    /// earlier ones (of any trait for the multitask model), each prediction on its nearest
    /// observations; linear in the observations.
    Vecchia,
}

/// The model of a field of several traits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum GpModelBody {
    /// One GP per trait, each with its own hyperparameters (`traits`, else the shared ones).
    Independent,
    /// One GP over every (plot, trait): k = outputscale * B[t, t'] * m32(x, x'; lengthscales),
    /// B = `coregionalization`.
    Multitask,
}

/// Matern 3/2 ARD hyperparameters (one lengthscale per feature) and the nugget variance. On a
/// field of several traits, each trait has a GP of its own (`model: "independent"`) with these
/// hyperparameters or, when `traits` names it, its own.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"outputscale": 4.0, "lengthscales": [3.0, 4.0, 0.3, 0.1], "nugget": 0.01, "mean": "data"}))]
pub struct GpBody {
    /// `independent` (the default).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<GpModelBody>,
    /// Kernel outputscale s, between 1e-12 and 1e24.
    #[schema(minimum = 1e-12, maximum = 1e24)]
    pub outputscale: f64,
    /// One per feature, each between 1e-12 and 1e12.
    #[schema(value_type = Vec<Lengthscale>, inline)]
    pub lengthscales: Vec<f64>,
    /// Nugget variance added to every observation, between 0 and 1e24.
    pub nugget: NuggetBody,
    #[serde(default)]
    pub mean: MeanBody,
    /// Trait name -> that trait's own hyperparameters (without `traits`); traits not named use
    /// the members above. Fitting a field of several traits answers every trait's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(no_recursion)]
    pub traits: Option<BTreeMap<String, GpBody>>,
    /// Multitask model: B, one row per trait in the field's order, symmetric positive definite
    /// (default: the identity); `outputscale` multiplies it (give 1 to let B carry the scale).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(max_items = 16)]
    pub coregionalization: Option<Vec<Vec<f64>>>,
    /// Multitask model: the rank of W a fit learns (B = W W^T + diag(kappa)), 1 to the number of
    /// traits (default 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 16)]
    pub rank: Option<usize>,
    /// `auto` (the default), `exact` or `vecchia`; the field's `approximation` says which GP
    /// answers now. Set on the field's hyperparameters, not a trait's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub approximation: Option<ApproximationBody>,
}

/// How repeated readings of one plot are fused (DESIGN.md section 4).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum FusionBody {
    /// Precision weighting of every reading (variance shrinks with repeats).
    #[default]
    Precision,
    /// The paper's two-source formula on the mean of each kind.
    Paper,
}

/// `POST /v1/fields`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({
    "name": "demo",
    "layout": {"rows_ranges": {"plot_columns": 2, "ranges": 3, "alley_every": 3}},
    "features": ["row", "range"],
    "plots": [
        {"id": "A1", "position": {"column": 0, "range": 1}, "features": [0.0, 1.0]},
        {"id": "A2", "position": {"column": 0, "range": 2}, "features": [0.0, 2.0]},
        {"id": "B1", "cell": [1, 2], "features": [1.0, 1.0], "holdout": true}
    ],
    "noise": {"static_std": 0.5, "mobile_std": 2.5},
    "gp": {"outputscale": 1.0, "lengthscales": [1.0, 2.0], "nugget": 0.01, "mean": "data"},
    "fusion": "precision"
}))]
pub struct CreateField {
    /// 1 to 200 characters, not blank.
    #[schema(min_length = 1, max_length = 200, pattern = r"\S")]
    pub name: String,
    pub layout: LayoutBody,
    /// Feature names, distinct and not empty; every plot gives one value per name, in this order.
    #[schema(min_items = 1, value_type = Vec<FeatureName>, inline)]
    pub features: Vec<String>,
    /// 1 to the server's --max-plots (default 100000) plots.
    #[schema(min_items = 1, max_items = 100000)]
    pub plots: Vec<PlotBody>,
    pub noise: NoiseBody,
    /// Without hyperparameters the field must be fitted (`POST .../fit`) before it can plan or predict.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gp: Option<GpBody>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fusion: Option<FusionBody>,
    /// Unit of the measured trait, shown on the map and the live page (e.g. `cm`; 1 to 32
    /// characters; default none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(min_length = 1, max_length = 32)]
    pub unit: Option<String>,
    /// The traits the field measures, 1 to 16, names distinct (default: the one trait `value`).
    /// A reading names its trait in `trait`, required when there is more than one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(min_items = 1, max_items = 16)]
    pub traits: Option<Vec<TraitBody>>,
}

/// A field as listed by `GET /v1/fields`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"id": "3f2a9c0d4e5b6a7c8d9e0f1a2b3c4d5e", "name": "demo", "version": 3,
    "created_at": "2026-01-01T12:00:00.000Z", "plot_count": 200, "measurement_count": 42, "fitted": true}))]
pub struct FieldSummary {
    pub id: String,
    pub name: String,
    /// Bumped by every accepted batch of readings and every fit.
    pub version: i64,
    #[schema(format = DateTime)]
    pub created_at: String,
    pub plot_count: i64,
    pub measurement_count: i64,
    /// Whether the field has GP hyperparameters (given at creation or fitted).
    pub fitted: bool,
}

/// `GET /v1/fields`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct FieldList {
    pub fields: Vec<FieldSummary>,
}

/// A field with its configuration, counts and current hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"id": "3f2a9c0d4e5b6a7c8d9e0f1a2b3c4d5e", "name": "demo", "version": 0,
    "created_at": "2026-01-01T12:00:00.000Z", "plot_count": 3, "holdout_count": 1, "measurement_count": 0,
    "fit_count": 0, "plan_count": 0, "fitted": true, "approximation": "exact", "grid": {"height": 5, "width": 3},
    "layout": {"rows_ranges": {"plot_columns": 2, "ranges": 3, "alley_every": 3}},
    "features": ["row", "range"], "noise": {"static_std": 0.5, "mobile_std": 2.5},
    "gp": {"outputscale": 1.0, "lengthscales": [1.0, 2.0], "nugget": 0.01, "mean": "data"},
    "fusion": "precision",
    "plots": [{"id": "A1", "cell": [1, 0], "features": [0.0, 1.0], "holdout": false}]}))]
pub struct FieldDetail {
    pub id: String,
    pub name: String,
    /// Bumped by every accepted batch of readings and every fit; also sent as the `ETag`.
    pub version: i64,
    #[schema(format = DateTime)]
    pub created_at: String,
    pub plot_count: i64,
    pub holdout_count: usize,
    pub measurement_count: i64,
    pub fit_count: i64,
    pub plan_count: i64,
    /// Whether the field has GP hyperparameters; an unfitted field answers plan/predict with 409.
    pub fitted: bool,
    /// The GP that answers for the field now (`exact` or `vecchia`), what its
    /// `gp.approximation` resolves to at its size.
    pub approximation: ApproximationBody,
    pub grid: GridSize,
    pub layout: LayoutBody,
    pub features: Vec<String>,
    pub noise: NoiseBody,
    /// Current hyperparameters (null until given or fitted).
    #[schema(required = true)]
    pub gp: Option<GpBody>,
    pub fusion: FusionBody,
    /// Unit of the measured trait (absent: none given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub unit: Option<String>,
    /// The traits the field measures, in order (`[{"name": "value"}]` for a field created
    /// without traits).
    pub traits: Vec<TraitBody>,
    pub plots: Vec<PlotInfo>,
}

/// Size of the occupancy grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct GridSize {
    pub height: usize,
    pub width: usize,
}
