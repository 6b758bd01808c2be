//! [`VecchiaGp`]: a nearest-neighbour (Vecchia) GP for fields of 10,000-100,000 plots, in the
//! same model and parameters as [`ExactGp`](crate::gp::ExactGp) (Matérn-3/2 ARD kernel,
//! per-observation noise, a shared nugget, a constant mean).
//!
//! - Likelihood (`likelihood.rs`): the observations in max-min order (`ordering.rs`: each next
//!   one the farthest from all earlier ones in the lengthscale-scaled inputs, from a seeded
//!   first), each conditioned on its `neighbours` nearest earlier observations; O(n m^3) with
//!   the analytic gradient, the blocks spread over the available cores. With m >= n it is the
//!   exact likelihood.
//! - Prediction (`predict.rs`): the queries in tiles of nearby queries, each tile conditioned on
//!   one shared set (every query's `prediction_neighbours` nearest observations, topped up to
//!   `tile_neighbours` with the tile centre's nearest), factored once per tile: the means are an
//!   exact GP's over the set, the variances over the queries' own nearest. With sets of every
//!   observation it is the exact posterior.
//! - Conditional variances for greedy selection (`conditional.rs`): per candidate, its own
//!   `prediction_neighbours` nearest (NNGP), so that a hypothetical observation changes few.
//! - Fit (`fit.rs`): the exact GP's fit driver and box over the Vecchia likelihood, in two stages
//!   (the conditioning sets depend on the lengthscales: small sets chosen under the first start's
//!   lengthscales for the restarts, then full-size sets chosen under the first stage's optimum
//!   for one more start; the order and sets never re-chosen per evaluation).
//! - The multi-task model (`multitask.rs`): [`VecchiaMultitaskGp`] and
//!   [`fit_multitask_vecchia`], the same likelihood, fit and tiles over (x, trait) observations.
//! - Neighbour search (`tree.rs`): an exact kd-tree search, rank-limited for the ordered sets.
//!
//! Every phase checks a [`WorkBudget`] every few hundred blocks or queries, or once per tile.

mod conditional;
mod fit;
mod likelihood;
mod multitask;
mod ordering;
mod predict;
mod tree;

#[cfg(test)]
mod tests;

use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};

pub use conditional::VecchiaConditional;
pub use fit::{FIRST_STAGE_NEIGHBOURS, fit_vecchia};
use likelihood::{CHECK_EVERY, Inputs, NeighbourSets, log_likelihood};
pub use multitask::{VecchiaMultitaskGp, fit_multitask_vecchia};
use ordering::maxmin_order;
use tree::{KdTree, Nearest};

use super::exact::check_observations;
use super::{GpError, Hyperparameters, LmlGradient, Matern32, MeanSpec, check_finite_mat};
use crate::work::WorkBudget;

/// Largest accepted conditioning-set size (work per block grows as its cube).
pub const MAX_NEIGHBOURS: usize = 512;
/// Largest accepted number of queries per prediction tile.
pub const MAX_TILE_QUERIES: usize = 1024;

/// How the Vecchia approximation conditions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct VecchiaOptions {
    /// Nearest earlier observations each observation is conditioned on in the likelihood
    /// (1..=[`MAX_NEIGHBOURS`]).
    pub neighbours: usize,
    /// Nearest observations each query brings to its prediction tile (the tile's variances
    /// condition on their union), and those a candidate's conditional variance conditions on
    /// (1..=[`MAX_NEIGHBOURS`]).
    pub prediction_neighbours: usize,
    /// Seed of the max-min order's first observation.
    pub seed: u64,
    /// Queries per prediction tile, at most (1..=[`MAX_TILE_QUERIES`]).
    #[serde(default = "default_tile_queries")]
    pub tile_queries: usize,
    /// Observations a prediction tile's means condition on, at least (its queries' own nearest
    /// may add more; 1..=[`MAX_NEIGHBOURS`]).
    #[serde(default = "default_tile_neighbours")]
    pub tile_neighbours: usize,
}

fn default_tile_queries() -> usize {
    256
}

fn default_tile_neighbours() -> usize {
    256
}

impl Default for VecchiaOptions {
    fn default() -> Self {
        Self {
            neighbours: 35,
            prediction_neighbours: 30,
            seed: 0,
            tile_queries: default_tile_queries(),
            tile_neighbours: default_tile_neighbours(),
        }
    }
}

/// Observations a multi-task prediction tile's means condition on by default: the set is
/// shared by the traits, so each trait holds a fraction of it. On the 10,000-plot bench field
/// with 3 traits (`benches/large_multitask.rs`) 256 left the traits' MAE +1.4, +2.8 and +5.7 %
/// above the exact multi-task GP's at the same hyperparameters; 512 brings them within 1.1 %.
pub const MULTITASK_TILE_NEIGHBOURS: usize = 512;

impl VecchiaOptions {
    /// The defaults for a multi-task GP: those of [`Default`] with prediction tiles of
    /// [`MULTITASK_TILE_NEIGHBOURS`] observations.
    pub fn multitask() -> Self {
        Self {
            tile_neighbours: MULTITASK_TILE_NEIGHBOURS,
            ..Self::default()
        }
    }

    /// Checks the set sizes against 1..=[`MAX_NEIGHBOURS`] and the tile size against
    /// 1..=[`MAX_TILE_QUERIES`].
    pub fn validate(&self) -> Result<(), GpError> {
        for (name, v, max) in [
            ("neighbours", self.neighbours, MAX_NEIGHBOURS),
            (
                "prediction_neighbours",
                self.prediction_neighbours,
                MAX_NEIGHBOURS,
            ),
            ("tile_queries", self.tile_queries, MAX_TILE_QUERIES),
            ("tile_neighbours", self.tile_neighbours, MAX_NEIGHBOURS),
        ] {
            if !(1..=max).contains(&v) {
                return Err(GpError::InvalidHyperparameter {
                    name: name.into(),
                    value: v as f64,
                });
            }
        }
        Ok(())
    }
}

/// What a Vecchia GP conditions through: the observations' rows divided by the lengthscales
/// (row-major), their seeded max-min order with each one's conditioning set, and a tree over
/// them for the prediction neighbours.
struct OrderedInputs {
    x_scaled: Vec<f64>,
    sets: NeighbourSets,
    tree: KdTree,
}

impl OrderedInputs {
    /// The rows of `x` under `kernel`'s lengthscales, ordered and conditioned as `options`
    /// says; checks `budget` during the searches.
    fn new(
        kernel: &Matern32,
        x: MatRef<'_, f64>,
        options: &VecchiaOptions,
        budget: &WorkBudget,
    ) -> Result<Self, GpError> {
        let (n, d) = (x.nrows(), x.ncols());
        let x_scaled = kernel.scaled_rows(x);
        let order = maxmin_order(&x_scaled, d, options.seed, budget)?;
        let sets = NeighbourSets::new(&x_scaled, d, order, options.neighbours, budget)?;
        let tree = KdTree::new(&x_scaled, d, &vec![0; n]);
        Ok(OrderedInputs {
            x_scaled,
            sets,
            tree,
        })
    }
}

/// Rejects a point set without `d` columns or with a non-finite entry (`what` names it).
fn check_points(what: &str, x: MatRef<'_, f64>, d: usize) -> Result<(), GpError> {
    if x.ncols() != d {
        return Err(GpError::Dimension {
            what: format!("{what} features (columns)"),
            expected: d,
            got: x.ncols(),
        });
    }
    check_finite_mat(what, x)
}

/// The points of `tree` (`n` of them, scaled by `lengthscales`) among the `k` nearest of some
/// row of `points` (checked), ascending; checks `budget` every few hundred rows.
fn nearest_rows(
    tree: &KdTree,
    n: usize,
    lengthscales: &[f64],
    points: MatRef<'_, f64>,
    k: usize,
    budget: &WorkBudget,
) -> Result<Vec<usize>, GpError> {
    let d = lengthscales.len();
    let k = k.min(n);
    let mut chosen = vec![false; n];
    if k > 0 {
        let mut query = Vec::with_capacity(d);
        for j in 0..points.nrows() {
            if j % CHECK_EVERY == 0 {
                budget.check()?;
            }
            query.clear();
            query.extend((0..d).map(|c| points[(j, c)] / lengthscales[c]));
            let mut near = Nearest::new(k);
            tree.search(&query, usize::MAX, &mut near);
            for i in near.indices() {
                chosen[i] = true;
            }
        }
    }
    Ok((0..n).filter(|&i| chosen[i]).collect())
}

/// A Vecchia GP conditioned on a set of observations.
#[derive(Clone, Debug)]
pub struct VecchiaGp {
    hyper: Hyperparameters,
    kernel: Matern32,
    options: VecchiaOptions,
    mean_spec: MeanSpec,
    mean: f64,
    x: Mat<f64>,
    /// Observations divided by the lengthscales, row-major.
    x_scaled: Vec<f64>,
    y: Vec<f64>,
    noise_var: Vec<f64>,
    sets: NeighbourSets,
    /// Over `x_scaled`, for the prediction neighbours.
    tree: KdTree,
    lml: f64,
}

impl VecchiaGp {
    /// Conditions the approximation on `x` (one row per observation), targets `y` and noise
    /// variances (`n` may be 0: posterior = prior), checking `budget` while it searches and
    /// factors.
    pub fn new(
        hyper: Hyperparameters,
        options: VecchiaOptions,
        mean: MeanSpec,
        x: MatRef<'_, f64>,
        y: &[f64],
        noise_var: &[f64],
        budget: &WorkBudget,
    ) -> Result<Self, GpError> {
        let d = x.ncols();
        if d == 0 {
            return Err(GpError::Dimension {
                what: "feature count (the Vecchia GP needs at least one feature)".into(),
                expected: 1,
                got: 0,
            });
        }
        options.validate()?;
        hyper.validate(d)?;
        check_observations(x, y, noise_var, d)?;
        let mean_value = match mean {
            MeanSpec::Fixed(v) if v.is_finite() => v,
            MeanSpec::Fixed(_) => {
                return Err(GpError::NonFinite {
                    what: "fixed mean".into(),
                });
            }
            MeanSpec::Data if y.is_empty() => 0.0,
            MeanSpec::Data => y.iter().sum::<f64>() / y.len() as f64,
        };
        let kernel = hyper.kernel();
        let OrderedInputs {
            x_scaled,
            sets,
            tree,
        } = OrderedInputs::new(&kernel, x, &options, budget)?;
        let mut gp = VecchiaGp {
            hyper,
            kernel,
            options,
            mean_spec: mean,
            mean: mean_value,
            x: x.to_owned(),
            x_scaled,
            y: y.to_vec(),
            noise_var: noise_var.to_vec(),
            sets,
            tree,
            lml: 0.0,
        };
        gp.lml = gp.likelihood(false, budget)?.0;
        Ok(gp)
    }

    /// The same observations and options under other hyperparameters (e.g. after a fit).
    pub fn with_hyperparameters(
        &self,
        hyper: Hyperparameters,
        budget: &WorkBudget,
    ) -> Result<Self, GpError> {
        Self::new(
            hyper,
            self.options,
            self.mean_spec,
            self.x.as_ref(),
            &self.y,
            &self.noise_var,
            budget,
        )
    }

    fn likelihood(
        &self,
        want_gradient: bool,
        budget: &WorkBudget,
    ) -> Result<(f64, Option<LmlGradient>), GpError> {
        let residual: Vec<f64> = self.y.iter().map(|v| v - self.mean).collect();
        let inputs = Inputs {
            kernel: &self.kernel,
            x_scaled: &self.x_scaled,
            residual: &residual,
            noise_var: &self.noise_var,
            nugget: self.hyper.nugget,
            sets: &self.sets,
        };
        log_likelihood(&inputs, want_gradient, budget)
    }

    /// Number of observations (each has a rank in the order).
    pub fn len(&self) -> usize {
        self.sets.order.len()
    }

    /// True when there are no observations.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of input features.
    pub fn dim(&self) -> usize {
        self.x.ncols()
    }

    /// The hyperparameters the GP was built with.
    pub fn hyperparameters(&self) -> &Hyperparameters {
        &self.hyper
    }

    /// The conditioning-set sizes and ordering seed.
    pub fn options(&self) -> VecchiaOptions {
        self.options
    }

    /// The constant prior mean m in use (the data mean when `MeanSpec::Data`).
    pub fn mean_value(&self) -> f64 {
        self.mean
    }

    /// The Vecchia approximation of log p(y | X, theta).
    pub fn log_marginal_likelihood(&self) -> f64 {
        self.lml
    }

    /// Analytic gradient of [`Self::log_marginal_likelihood`] w.r.t. log s, log l_d and
    /// log sigma_n^2 (the same parameters as the exact GP's). O(n m^3).
    pub fn log_marginal_likelihood_gradient(&self) -> Result<LmlGradient, GpError> {
        let (_, grad) = self.likelihood(true, &WorkBudget::unlimited())?;
        Ok(grad.unwrap_or(LmlGradient {
            log_outputscale: 0.0,
            log_lengthscales: vec![0.0; self.dim()],
            log_nugget: 0.0,
        }))
    }

    /// The observations (row indices, ascending, without repeats) among the `k` nearest of
    /// some row of `points` in the lengthscale-scaled inputs: the data a local exact model over
    /// those points conditions on. Checks `budget` every few hundred points.
    pub fn nearest_observations(
        &self,
        points: MatRef<'_, f64>,
        k: usize,
        budget: &WorkBudget,
    ) -> Result<Vec<usize>, GpError> {
        check_points("points", points, self.dim())?;
        let lengthscales = &self.hyper.lengthscales;
        nearest_rows(&self.tree, self.len(), lengthscales, points, k, budget)
    }

    /// Posterior mean and variance of the latent f at each row of `x_star`, the rows in tiles of
    /// nearby queries that share one conditioning set (`predict.rs`); checks `budget` once per
    /// tile.
    pub fn posterior_mean_variance(
        &self,
        x_star: MatRef<'_, f64>,
        budget: &WorkBudget,
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        check_points("query points", x_star, self.dim())?;
        let (mean, var) = predict::posterior_tiled(self, x_star, budget)?;
        super::check_finite_slice("posterior mean", &mean)?;
        super::check_finite_slice("posterior variance", &var)?;
        Ok((mean, var))
    }
}
