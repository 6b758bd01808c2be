//! Bodies of the model routes: fit, plan, predict and the map's query.

use std::collections::BTreeMap;

use serde::{Deserialize, Deserializer, Serialize};
use utoipa::{IntoParams, ToSchema};

use super::{Bounded, Cell, GpBody, GpModelBody, KindBody};

/// `POST /v1/fields/{id}/fit` (the body is optional).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"restarts": 3, "fix_nugget": 0.0}))]
pub struct FitBody {
    /// Optimiser starts in total: the data-driven one plus random ones (default 3, 1 to 20).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 20)]
    pub restarts: Option<usize>,
    /// Fix the nugget variance to this value instead of learning it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0.0, maximum = 1e12)]
    pub fix_nugget: Option<f64>,
    /// Optimiser iterations per start (default 200, 1 to 5000).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 5000)]
    pub max_iterations: Option<usize>,
    /// Seed of the restarts (default 0; 0 to 2^63 - 1, the range of `format: int64`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[serde(deserialize_with = "seed")]
    pub seed: Option<u64>,
    /// The model to fit (default: the field's, else `independent`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<GpModelBody>,
    /// Multitask model: the rank of W to learn (default: the field's, else 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 16)]
    pub rank: Option<usize>,
}

/// A seed within what the schema's `format: int64` promises (a larger one is a 422 at `/seed`).
fn seed<'de, D: Deserializer<'de>>(deserializer: D) -> Result<Option<u64>, D::Error> {
    let seed = Option::<u64>::deserialize(deserializer)?;
    match seed {
        Some(s) if s > i64::MAX as u64 => Err(serde::de::Error::custom(format!(
            "seed must be at most {} (a signed 64-bit integer), got {s}",
            i64::MAX
        ))),
        seed => Ok(seed),
    }
}

/// The stored result of a fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"hyperparameters": {"outputscale": 4.1, "lengthscales": [3.2, 4.0], "nugget": 0.02, "mean": "data"},
    "log_marginal_likelihood": -57.3, "iterations": 143, "elapsed_ms": 38.5, "version": 5}))]
pub struct FitResponse {
    pub hyperparameters: GpBody,
    pub log_marginal_likelihood: f64,
    pub iterations: usize,
    pub elapsed_ms: f64,
    /// The field version after storing the fit.
    pub version: i64,
}

/// Robot heading.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub enum HeadingBody {
    N,
    E,
    S,
    W,
}

/// Where the robot is: a free cell `[row, col]` and its heading.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"cell": [0, 0], "heading": "S"}))]
pub struct PoseBody {
    #[schema(value_type = Cell, inline)]
    pub cell: [usize; 2],
    pub heading: HeadingBody,
}

/// How the path is chosen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum StrategyBody {
    #[default]
    MaxEntropy,
    Shortest,
    EquiSample,
    NaiveStatic,
    NaiveMobile,
}

/// The path score.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum CriterionBody {
    /// H(P_m | A*, D): entropy of the path's mobile observations.
    #[default]
    Entropy,
    /// I(f; P_m | A*, D): does not reward noise.
    MutualInformation,
    /// How much the mobile readings lower the summed posterior variance of the plots the plan
    /// can reach (never reported `complete`: the search's bound is a heuristic for it).
    VarianceReduction,
}

/// How the static plots are chosen (greedy; holdout plots count in an objective like any other
/// unmeasured plot but are never chosen).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum SelectionBody {
    /// The plot of largest posterior variance (the paper's max entropy).
    #[default]
    MaxVariance,
    /// The plot that most raises the mutual information between the chosen plots' readings
    /// and the rest of the field's (Krause et al. 2008); fields of at most 3000 plots.
    MutualInformation,
    /// The plot whose reading most lowers the field's summed posterior variance; fields of at
    /// most 3000 plots.
    VarianceReduction,
}

/// The search algorithm.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PlannerBody {
    Exact,
    Enumerate,
    Segmented,
    /// Exact when it fits the limits, else segmented.
    #[default]
    Auto,
}

/// `POST /v1/fields/{id}/plan`. Everything but `pose` has a default.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 4, "slack": 0, "strategy": "max_entropy",
    "criterion": "entropy", "selection": "max_variance", "planner": "auto", "max_candidates": 1000000, "time_limit_ms": 2000, "seed": 7}))]
pub struct PlanBody {
    pub pose: PoseBody,
    /// Static plots (waypoints) to visit (default 4, 1 to the server's --max-p, default 64).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 64)]
    pub p: Option<i64>,
    /// Extra path length allowed over the shortest tour of the waypoints (default 0, at most
    /// the server's --max-slack, default 30).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 0, maximum = 30)]
    pub slack: Option<i64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub strategy: Option<StrategyBody>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub criterion: Option<CriterionBody>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub selection: Option<SelectionBody>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub planner: Option<PlannerBody>,
    /// Most candidate paths to examine (default: the server's --plan-candidates; at most its
    /// --max-candidates, default 50000000).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 50000000)]
    pub max_candidates: Option<u64>,
    /// Time budget of the search in ms (default: the server's --plan-time-ms; at most its
    /// --max-plan-time-ms, default 30000).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 30000)]
    pub time_limit_ms: Option<u64>,
    /// Seed of the randomised strategies (default 0; 0 to 2^63 - 1, the range of
    /// `format: int64`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[serde(deserialize_with = "seed")]
    pub seed: Option<u64>,
    /// Distance budget: truncate the path after this many moves (at least 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1)]
    pub distance: Option<usize>,
    /// Choose the static plots among this many eligible plots nearest the robot (corridor
    /// distance, no U-turns): a batch that keeps the robot near where it is. 1 to the server's
    /// --max-plots (default 100000); default: every eligible plot. On a field whose model is
    /// the Vecchia approximation the window is at most 1000 plots, and 1000 by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 100000)]
    pub window: Option<usize>,
    /// The robot the plan is for (1 to 128 characters, no control characters; default
    /// `default`). Its previous active plan on the field is superseded; the other robots'
    /// active plans condition this one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(min_length = 1, max_length = 128)]
    pub robot_id: Option<String>,
    /// Seconds the plan stays active if nothing ends it (default 3600, at most the server's
    /// --max-plan-ttl-s, default 86400).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 86400)]
    pub ttl_s: Option<u64>,
    /// Whether the path avoids the corridor segments other robots have reserved (default
    /// `reserved`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corridors: Option<CorridorsBody>,
    /// Where the static plots may lie while other robots have plans on the field (default
    /// `nearest`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub territory: Option<TerritoryBody>,
    /// The traits every plot entry measures, by name (default: every trait of the field). The
    /// criterion and the static selection score the joint observations of these traits (the
    /// multi-task model: their cross-trait correlation included).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(min_items = 1, max_items = 16)]
    pub measures: Option<Vec<String>>,
    /// Weight of each measured trait's observations in the criterion, by trait name (default
    /// 1 each; positive, at most 1000000). With unequal weights the criterion is the chain
    /// rule in path order (plot by plot, the traits in the field's order), each observation's
    /// term times its trait's weight.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<BTreeMap<String, f64>>,
}

/// Which plots a robot of a team takes its static plots from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum TerritoryBody {
    /// The plots at least as near to this robot's pose (corridor distance, no U-turns) as to
    /// where every other robot stops next (the end of its latest plan): the robots split the
    /// field instead of crossing it for one another's plots. Every eligible plot when fewer
    /// than `p` are left.
    #[default]
    Nearest,
    /// Every eligible plot of the field.
    Field,
}

/// How a plan treats the other robots' corridor segments (a plot column between two alleys:
/// robots cannot pass each other in one).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum CorridorsBody {
    /// Avoid every segment on another robot's active path or where another robot last stopped.
    #[default]
    Reserved,
    /// Ignore the others' reservations (robots that can pass each other).
    Shared,
}

/// Where a plan is in its lifecycle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PlanStatusBody {
    /// Conditions and constrains the other robots' plans.
    #[default]
    Active,
    /// The same robot got a newer plan on the field.
    Superseded,
    /// Ended by the robot, or every observation was measured.
    Done,
    /// Ended by the robot.
    Abandoned,
    /// Its time to live passed.
    Expired,
}

/// A reading the plan asks for, in path order.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"plot_id": "A2", "kind": "mobile"}))]
pub struct PlannedObservation {
    pub plot_id: String,
    pub kind: KindBody,
}

/// The next batch: where to stop (static plots) and how to drive there.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"plan_id": 12, "static_plots": ["A2"], "path": [[0, 0], [1, 0], [2, 0]], "end_heading": "S",
    "observations": [{"plot_id": "A1", "kind": "mobile"}, {"plot_id": "A2", "kind": "static"}],
    "measures": ["value"], "length": 2, "budget": 2, "c_min": 2, "c_min_exact": true, "slack_unused": 0, "score": 1.73, "candidates": 1,
    "complete": true, "elapsed_ms": 0.4, "version": 3, "robot_id": "default", "status": "active",
    "created_at": "2026-06-01T10:15:01.120Z", "expires_at": "2026-06-01T11:15:01.120Z",
    "finished_at": null, "conditioned_on": [], "corridor_limited": false,
    "pending_observations": [{"plot_id": "A1", "kind": "mobile"}, {"plot_id": "A2", "kind": "static"}]}))]
pub struct PlanResponse {
    /// Id of the stored plan.
    pub plan_id: i64,
    /// Plot ids chosen for static readings (A*).
    pub static_plots: Vec<String>,
    /// Cells `[row, col]` of the path, the start included.
    #[schema(value_type = Vec<Cell>, inline)]
    pub path: Vec<[usize; 2]>,
    pub end_heading: HeadingBody,
    /// The readings to take, in path order.
    pub observations: Vec<PlannedObservation>,
    /// The traits every observation of the plan measures (one reading of each per entry).
    #[serde(default)]
    #[schema(required = true)]
    pub measures: Vec<String>,
    /// Moves in the path.
    pub length: usize,
    /// Cost bound used: the shortest tour plus slack (naive strategies: the distance).
    pub budget: usize,
    /// Moves of the shortest path from the pose through the static plots (naive strategies:
    /// the distance); every planner's budget is this plus the slack.
    pub c_min: usize,
    /// False when `c_min` is the shortest tour found, an upper bound on the minimum (the
    /// segmented planner for more than 12 static plots); true when it is the proven minimum.
    pub c_min_exact: bool,
    /// Moves of the budget the path leaves unused (`budget - length`): the best path may be
    /// shorter, and the segmented planner may be unable to spend the slack its last leg gets.
    pub slack_unused: usize,
    pub score: f64,
    /// Candidate paths examined.
    pub candidates: u64,
    /// False when a limit stopped the search (the best path found so far is returned).
    pub complete: bool,
    pub elapsed_ms: f64,
    /// The field version the plan was computed against.
    pub version: i64,
    /// The robot the plan is for.
    #[serde(default)]
    #[schema(required = true)]
    pub robot_id: String,
    /// Where the plan is in its lifecycle now.
    #[serde(default)]
    #[schema(required = true)]
    pub status: PlanStatusBody,
    /// When the plan was stored.
    #[serde(default)]
    #[schema(required = true, format = DateTime)]
    pub created_at: String,
    /// When the plan expires if it is still active then.
    #[serde(default)]
    #[schema(required = true, format = DateTime)]
    pub expires_at: String,
    /// When the plan stopped being active (null while it is).
    #[serde(default)]
    #[schema(required = true, format = DateTime)]
    pub finished_at: Option<String>,
    /// Ids of the other robots' active plans this plan was conditioned on: their pending
    /// observations counted as taken and their pending static plots were not candidates.
    #[serde(default)]
    #[schema(required = true)]
    pub conditioned_on: Vec<i64>,
    /// True when other robots' reserved corridor segments left no path to `p` static plots,
    /// so the plan has fewer (as many as can be reached around them).
    #[serde(default)]
    #[schema(required = true)]
    pub corridor_limited: bool,
    /// The observations of an active plan no reading has measured yet, in path order (empty
    /// once the plan is not active).
    #[serde(default)]
    #[schema(required = true)]
    pub pending_observations: Vec<PlannedObservation>,
}

/// Which plans `GET /v1/fields/{id}/plans` lists.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum PlanListStatus {
    /// The plans active now (the default).
    #[default]
    Active,
    /// Every plan, whatever its status.
    All,
}

/// Filter and paging of `GET /v1/fields/{id}/plans`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PlansQuery {
    /// `active` (default) or `all`.
    pub status: Option<PlanListStatus>,
    /// Only this robot's plans.
    #[param(min_length = 1, max_length = 128)]
    pub robot_id: Option<String>,
    /// Page size (default 100, at most the server's --max-page, default 10000).
    #[param(minimum = 1, maximum = 10000)]
    pub limit: Option<usize>,
    /// The `next` of the previous page.
    #[param(pattern = r"^[0-9]{0,18}$")]
    pub cursor: Option<String>,
}

/// `GET /v1/fields/{id}/plans`: one page of plans in id order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"plans": [], "next": null}))]
pub struct PlanPage {
    pub plans: Vec<PlanResponse>,
    /// Pass as `cursor` to get the next page; null on the last page.
    #[schema(required = true)]
    pub next: Option<String>,
}

/// `POST /v1/fields/{id}/predict` (the body is optional: all plots).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"holdout": true, "truth": {"B1": 104.2}}))]
pub struct PredictBody {
    /// Plots to predict; omitted: all plots (or the holdout set with `holdout: true`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plot_ids: Option<Vec<String>>,
    /// Predict the holdout plots.
    #[serde(default)]
    pub holdout: bool,
    /// Ground truth by plot id (on a field of several traits: by trait name, then plot id); the
    /// response then has the mean absolute error over those plots.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<BTreeMap<String, TruthBody>>, inline)]
    pub truth: Option<BTreeMap<String, TruthBody>>,
    /// The traits to predict, by name (default: every trait of the field).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(max_items = 16)]
    pub traits: Option<Vec<String>>,
    /// Predictions per page (default 20000, at most 100000): the (trait, plot) pairs in trait
    /// order, then the order of `plot_ids` (or of the field's plots).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1, maximum = 100000)]
    pub limit: Option<usize>,
    /// The `next` of the previous page (absent: the first page). `truth` is scored on the first
    /// page only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(pattern = r"^[0-9]{0,18}$")]
    pub cursor: Option<String>,
}

/// One entry of `truth`: a plot's true value, or (on a field of several traits) one trait's
/// true values by plot id.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(untagged)]
pub enum TruthBody {
    #[schema(value_type = Bounded)]
    Value(f64),
    #[schema(value_type = BTreeMap<String, Bounded>)]
    ByPlot(BTreeMap<String, f64>),
}

/// Posterior of the latent trait at one plot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"plot_id": "B1", "mean": 103.7, "variance": 1.9}))]
pub struct PredictionBody {
    pub plot_id: String,
    pub mean: f64,
    pub variance: f64,
    /// The trait predicted (present on a field of several traits).
    #[serde(rename = "trait", default, skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub trait_name: Option<String>,
}

/// `POST /v1/fields/{id}/predict` response.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"predictions": [{"plot_id": "B1", "mean": 103.7, "variance": 1.9}], "mae": 0.5, "version": 3, "next": null}))]
pub struct PredictResponse {
    pub predictions: Vec<PredictionBody>,
    /// Mean absolute error against `truth` (present only when truth was given).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub mae: Option<f64>,
    /// On a field of several traits, with truth: the mean absolute error of each trait that has
    /// truth (`mae` is their mean).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(nullable = false)]
    pub mae_by_trait: Option<BTreeMap<String, f64>>,
    /// The field version the posterior belongs to (also the `ETag`).
    pub version: i64,
    /// More predictions follow: send this back as `cursor` (with the same request otherwise);
    /// null on the last page.
    #[schema(required = true)]
    pub next: Option<String>,
}

/// Which quantity the map colours.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum MapLayer {
    /// Posterior mean.
    #[default]
    Mean,
    /// Posterior standard deviation.
    Std,
    /// Number of readings per plot.
    Samples,
}

/// How the map's colour range is chosen.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum MapScale {
    /// This picture's range (changes from one picture to the next).
    #[default]
    Auto,
    /// The prior's range: prior mean +- 2 prior std for `mean`, 0 to the prior std for `std`
    /// (the same in every snapshot of the field, so they compare).
    Fixed,
}

/// The bytes of a PNG image (`map.png`'s body).
#[derive(ToSchema)]
#[schema(value_type = String, format = Binary)]
pub struct PngImage(pub Vec<u8>);

/// `GET /v1/fields/{id}/map.svg` and `map.png`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct MapQuery {
    /// mean (default), std or samples.
    pub layer: Option<MapLayer>,
    /// auto (default: this picture's range) or fixed (the prior's range, comparable across
    /// snapshots). The samples layer always runs from 0 to the most readings of a plot.
    pub scale: Option<MapScale>,
    /// The trait to draw, by name (default: the field's first trait); the samples layer counts
    /// that trait's readings.
    #[serde(rename = "trait")]
    #[param(rename = "trait", min_length = 1, max_length = 200)]
    pub trait_name: Option<String>,
}

/// A robot of the field as its plans tell: where its latest plan leaves it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"robot_id": "r1", "plan_id": 7, "status": "active",
    "pose": {"cell": [11, 4], "heading": "S"}, "planned_at": "2026-06-01T10:15:01.120Z"}))]
pub struct RobotBody {
    pub robot_id: String,
    /// The robot's latest plan on the field.
    pub plan_id: i64,
    /// That plan's status now (`active`: the robot is on its way).
    pub status: PlanStatusBody,
    /// The end of that plan's path and the heading there: the robot's last known pose.
    pub pose: PoseBody,
    /// When that plan was made.
    #[schema(format = DateTime)]
    pub planned_at: String,
}

/// `GET /v1/fields/{id}/robots`: every robot that has planned on the field, by robot id.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"robots": []}))]
pub struct RobotList {
    pub robots: Vec<RobotBody>,
}
