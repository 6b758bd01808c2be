//! [`VecchiaMultitaskGp`]: the Vecchia approximation of the multi-task GP of `gp::multitask`,
//! C_ij = B[t_i, t_j] kx_ij + delta_ij (v_i + nugget_{t_i}), kx = s m32, r_i = y_i - m_{t_i}.
//!
//! - Likelihood: the (x, trait) observations in the seeded random order, each conditioned on its
//!   `neighbours` nearest earlier observations of any trait in the lengthscale-scaled inputs
//!   (another trait of the same plot is at distance 0: that is where the cross-trait information
//!   comes from). Per block the single-trait likelihood's W (`likelihood.rs`), then
//!   dLML/dB_ab = sum over the block's pairs (i, j) of traits (a, b) of W_ij kx_ij,
//!   dLML/d log s = sum W_ij C_ij (the kernel part), dLML/d nugget_t = sum over trait t's W_ii
//!   and dLML/dm_t = sum over the block's members of trait t of u_a e / d (d/dr_B of the block's
//!   two Gaussian terms is -u e / d and dr/dm_t = -1); W and kappa follow by `gp::multitask`'s
//!   chain rule. With m >= n it is the exact multi-task likelihood.
//! - Fit ([`fit_multitask_vecchia`]): the multi-task fit's parameters, box, starts and restarts
//!   (`multitask/fit.rs`) over this likelihood, in `fit.rs`'s two stages.
//! - Posterior: `predict.rs`'s tiles (each query's `prediction_neighbours` nearest observations
//!   of any trait, topped up to `tile_neighbours` with the tile centre's), each tile an exact
//!   [`MultitaskGp`] over its set under the model's means; with sets of every observation it is
//!   the exact posterior.
//!
//! Lives in `gp::vecchia` (not `gp::multitask`) because it is built from this module's blocks,
//! conditioning sets, tree, tiles and fit stages; the multi-task algebra it reuses (parameters,
//! chain rule, exact posterior) stays `gp::multitask`'s.

use std::ops::Range;

use faer::{Mat, MatRef};
use rand_chacha::ChaCha8Rng;

use super::fit::{Stages, fit_in_stages};
use super::likelihood::{Block, Innovation, NeighbourSets, dot, over_chunks};
use super::predict::for_each_tile;
use super::tree::KdTree;
use super::{OrderedInputs, VecchiaOptions, check_points, nearest_rows};
use crate::gp::multitask::{
    MultitaskProblem, RawGradient, chain_rule, check_trait_indices, checked_setting,
    multitask_problem,
};
use crate::gp::starts::{Likelihood, ParameterBox, Schedule};
use crate::gp::{
    GpError, Matern32, MeanSpec, MultitaskFitOptions, MultitaskFitResult, MultitaskGp,
    MultitaskHyperparameters, MultitaskLmlGradient, TaskData, TaskObservations, check_finite_slice,
};
use crate::work::WorkBudget;

/// Everything a multi-task Vecchia likelihood evaluation reads.
struct TaskInputs<'a> {
    /// The spatial factor s m32.
    kernel: &'a Matern32,
    /// B (T x T).
    b: MatRef<'a, f64>,
    /// nugget_t, one per trait.
    nugget: &'a [f64],
    /// Observations divided by the lengthscales, row-major.
    x_scaled: &'a [f64],
    traits: &'a [usize],
    /// y - m_t.
    residual: &'a [f64],
    noise_var: &'a [f64],
    sets: &'a NeighbourSets,
}

/// The multi-task Vecchia LML and (when asked) its gradient before the chain rule; the blocks
/// over the cores as the single-trait likelihood's (the same result on any core count).
fn task_log_likelihood(
    inputs: &TaskInputs<'_>,
    want_gradient: bool,
    budget: &WorkBudget,
) -> Result<(f64, Option<RawGradient>), GpError> {
    let n = inputs.sets.order.len();
    let parts = over_chunks(
        n,
        budget,
        #[inline(always)]
        |ranks, block| task_chunk(inputs, ranks, want_gradient, block),
    )?;
    let mut lml = 0.0;
    let mut raw = RawGradient::zeros(inputs.kernel.dim(), inputs.b.nrows());
    for (part_lml, part) in &parts {
        lml += part_lml;
        raw.add(part);
    }
    if !lml.is_finite() {
        return Err(GpError::NonFinite {
            what: "multi-task Vecchia log marginal likelihood".into(),
        });
    }
    Ok((lml, want_gradient.then_some(raw)))
}

/// The blocks of the observations ranked `ranks`: the sum of log p(r_i | r_N(i)) and (when
/// asked) of its raw gradient.
#[inline(always)]
fn task_chunk(
    inputs: &TaskInputs<'_>,
    ranks: Range<usize>,
    want_gradient: bool,
    block: &mut Block,
) -> Result<(f64, RawGradient), GpError> {
    let kernel = inputs.kernel;
    let d = kernel.dim();
    let s = kernel.outputscale;
    let (b, tr) = (inputs.b, inputs.traits);
    let mut lml = 0.0;
    let mut raw = RawGradient::zeros(d, b.nrows());
    let (mut kx, mut terms, mut w) = (Vec::new(), Innovation::default(), Vec::new());
    for t in ranks {
        let obs = inputs.sets.order[t];
        block.set_points(inputs.sets, t);
        let q = block.points.len();
        block.fill(kernel, inputs.x_scaled, d);
        // the pair values are kx; the covariance's B[t_a, t_b] kx (kx kept for dB)
        kx.clear();
        kx.extend_from_slice(&block.k);
        for a in 0..q {
            let ta = tr[block.points[a]];
            for c in 0..a {
                block.k[a * q + c] *= b[(ta, tr[block.points[c]])];
            }
        }
        block.diag.clear();
        block.diag.extend(block.points.iter().map(|&p| {
            let tp = tr[p];
            b[(tp, tp)] * s + inputs.noise_var[p] + inputs.nugget[tp]
        }));
        block.factor_diagonal(|| {
            format!("Vecchia conditioning block of multi-task observation {obs}")
        })?;
        lml += terms.of(block, inputs.residual, want_gradient);
        if !want_gradient {
            continue;
        }
        for i in 0..q {
            let ti = tr[block.points[i]];
            let wii = terms.w_row(i, &mut w);
            raw.g_s += wii * b[(ti, ti)] * s;
            raw.g_b[(ti, ti)] += wii * s;
            raw.g_nugget[ti] += wii;
            // d/dm_t: u_a e / d
            raw.g_mean[ti] += terms.c1 * terms.u[i];
            // dC_ij/d log s = C_ij off the diagonal
            raw.g_s += dot(&w, &block.k[i * q..i * q + i]);
            for (j, (wij, e)) in w.iter_mut().zip(&block.e[i * q..i * q + i]).enumerate() {
                let tj = tr[block.points[j]];
                let g = 0.5 * *wij * kx[i * q + j];
                raw.g_b[(ti, tj)] += g;
                raw.g_b[(tj, ti)] += g;
                // dC_ij/d log l_c = B[t_i, t_j] 3 s e_ij (x_ic - x_jc)^2 in the scaled inputs
                *wij *= 3.0 * s * e * b[(ti, tj)];
            }
            for (g, sq) in raw.g_l.iter_mut().zip(block.sq.chunks_exact(q * q)) {
                *g += dot(&w, &sq[i * q..i * q + i]);
            }
        }
    }
    Ok((lml, raw))
}

/// A multi-task Vecchia GP conditioned on heterotopic observations.
#[derive(Clone, Debug)]
pub struct VecchiaMultitaskGp {
    hyper: MultitaskHyperparameters,
    kernel: Matern32,
    b: Mat<f64>,
    /// nugget_t, one per trait.
    nugget: Vec<f64>,
    options: VecchiaOptions,
    /// m_t in use, one per trait.
    means: Vec<f64>,
    /// The observations, in the order given.
    data: TaskData,
    /// Observations divided by the lengthscales, row-major.
    x_scaled: Vec<f64>,
    sets: NeighbourSets,
    /// Over `x_scaled`, for the prediction tiles and the nearest observations.
    tree: KdTree,
    lml: f64,
}

impl VecchiaMultitaskGp {
    /// Conditions the approximation on `obs` (may be empty: posterior = prior); `means` has one
    /// [`MeanSpec`] per trait (`Data`: that trait's mean, 0 without observations). Checks
    /// `budget` while it searches and factors.
    pub fn new(
        hyper: MultitaskHyperparameters,
        options: VecchiaOptions,
        means: &[MeanSpec],
        obs: TaskObservations<'_>,
        budget: &WorkBudget,
    ) -> Result<Self, GpError> {
        options.validate()?;
        let (b, means_used) = checked_setting(&hyper, means, obs)?;
        let nt = hyper.traits();
        let kernel = hyper.kernel();
        let OrderedInputs {
            x_scaled,
            sets,
            tree,
        } = OrderedInputs::new(&kernel, obs.x, &options, budget)?;
        let mut gp = VecchiaMultitaskGp {
            nugget: hyper.nugget.per_trait(nt),
            hyper,
            kernel,
            b,
            options,
            means: means_used,
            data: TaskData::copy_of(obs),
            x_scaled,
            sets,
            tree,
            lml: 0.0,
        };
        gp.lml = gp.likelihood(false, budget)?.0;
        Ok(gp)
    }

    /// The same observations, options and means under other hyperparameters.
    pub fn with_hyperparameters(
        &self,
        hyper: MultitaskHyperparameters,
        budget: &WorkBudget,
    ) -> Result<Self, GpError> {
        let fixed = self.fixed_means();
        Self::new(hyper, self.options, &fixed, self.observations(), budget)
    }

    /// The means in use as fixed specs (what a local exact model over some of the observations
    /// takes: the field's means, not the local data's).
    pub fn fixed_means(&self) -> Vec<MeanSpec> {
        self.means.iter().map(|&m| MeanSpec::Fixed(m)).collect()
    }

    fn likelihood(
        &self,
        want_gradient: bool,
        budget: &WorkBudget,
    ) -> Result<(f64, Option<RawGradient>), GpError> {
        let residual: Vec<f64> = (self.data.y.iter().zip(&self.data.traits))
            .map(|(y, &t)| y - self.means[t])
            .collect();
        let inputs = TaskInputs {
            kernel: &self.kernel,
            b: self.b.as_ref(),
            nugget: &self.nugget,
            x_scaled: &self.x_scaled,
            traits: &self.data.traits,
            residual: &residual,
            noise_var: &self.data.noise_var,
            sets: &self.sets,
        };
        task_log_likelihood(&inputs, want_gradient, budget)
    }

    /// Number of observations.
    pub fn len(&self) -> usize {
        self.data.y.len()
    }

    /// True when there are no observations.
    pub fn is_empty(&self) -> bool {
        self.data.y.is_empty()
    }

    /// Number of input features.
    pub fn dim(&self) -> usize {
        self.data.x.ncols()
    }

    /// Number of traits T.
    pub fn traits(&self) -> usize {
        self.b.nrows()
    }

    /// The hyperparameters the GP was built with (validated).
    pub fn hyperparameters(&self) -> &MultitaskHyperparameters {
        &self.hyper
    }

    /// The conditioning-set sizes, tiles and ordering seed.
    pub fn options(&self) -> VecchiaOptions {
        self.options
    }

    /// The prior mean m_t in use for each trait.
    pub fn mean_values(&self) -> &[f64] {
        &self.means
    }

    /// The observations the GP holds, in the order given.
    pub fn observations(&self) -> TaskObservations<'_> {
        self.data.observations()
    }

    /// The Vecchia approximation of log p(y | X, T, theta).
    pub fn log_marginal_likelihood(&self) -> f64 {
        self.lml
    }

    /// Analytic gradient of [`Self::log_marginal_likelihood`], in the parametrisation of
    /// [`MultitaskLmlGradient`]. O(n m^3).
    pub fn log_marginal_likelihood_gradient(&self) -> Result<MultitaskLmlGradient, GpError> {
        let (_, raw) = self.likelihood(true, &WorkBudget::unlimited())?;
        let raw = raw.unwrap_or_else(|| RawGradient::zeros(self.dim(), self.traits()));
        chain_rule(raw, &self.hyper.coregionalization, &self.hyper.nugget)
    }

    /// The observations (rows, ascending, without repeats) among the `k` nearest of some row of
    /// `points`, of any trait, in the lengthscale-scaled inputs: the data of a local exact model
    /// over those points. Checks `budget` every few hundred points.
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

    /// The exact multi-task GP over the observations `rows` under the model's hyperparameters
    /// and means (a local model: tiles, plan windows).
    pub fn local_gp(&self, rows: &[usize]) -> Result<MultitaskGp, GpError> {
        let local = TaskData::select(self.observations(), rows);
        MultitaskGp::new(
            self.hyper.clone(),
            &self.fixed_means(),
            local.observations(),
        )
    }

    /// Posterior mean and variance of the latent f at each (row of `x_star`, trait) pair, in
    /// tiles of nearby queries (module doc); checks `budget` once per tile.
    pub fn posterior_mean_variance(
        &self,
        x_star: MatRef<'_, f64>,
        traits: &[usize],
        budget: &WorkBudget,
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        let d = self.dim();
        check_points("query points", x_star, d)?;
        if traits.len() != x_star.nrows() {
            return Err(GpError::Dimension {
                what: "query trait indices".into(),
                expected: x_star.nrows(),
                got: traits.len(),
            });
        }
        check_trait_indices("query points", traits, self.traits())?;
        let s = self.kernel.outputscale;
        let mut mean: Vec<f64> = traits.iter().map(|&t| self.means[t]).collect();
        let mut var: Vec<f64> = traits.iter().map(|&t| s * self.b[(t, t)]).collect();
        if self.is_empty() || traits.is_empty() {
            budget.check()?;
            return Ok((mean, var));
        }
        let queries = self.kernel.scaled_rows(x_star);
        let n = self.len();
        for_each_tile(&self.tree, n, &queries, d, &self.options, budget, |tile| {
            let gp = self.local_gp(tile.set)?;
            let x = Mat::from_fn(tile.queries.len(), d, |a, c| x_star[(tile.queries[a], c)]);
            let tq: Vec<usize> = tile.queries.iter().map(|&j| traits[j]).collect();
            let (mu, v) = gp.posterior_mean_variance_within(x.as_ref(), &tq, budget)?;
            for (a, &j) in tile.queries.iter().enumerate() {
                mean[j] = mu[a];
                var[j] = v[a];
            }
            Ok(())
        })?;
        check_finite_slice("multi-task posterior mean", &mean)?;
        check_finite_slice("multi-task posterior variance", &var)?;
        Ok((mean, var))
    }
}

/// The multi-task Vecchia -LML over the multi-task fit's parameter vector, for one choice of
/// conditioning sets.
struct VecchiaTaskProblem<'a, 'b> {
    base: &'b MultitaskProblem<'a>,
    sets: NeighbourSets,
    space: ParameterBox,
    budget: &'b WorkBudget,
}

impl Likelihood for VecchiaTaskProblem<'_, '_> {
    type Evaluated = Vec<f64>;

    fn evaluate(&self, theta: &[f64]) -> Option<(f64, Vec<f64>)> {
        let h = self.base.hyper(theta);
        let kernel = h.kernel();
        let b = h.coregionalization.matrix();
        let nugget = h.nugget.per_trait(self.base.nt);
        let x_scaled = kernel.scaled_rows(self.base.obs.x);
        let inputs = TaskInputs {
            kernel: &kernel,
            b: b.as_ref(),
            nugget: &nugget,
            x_scaled: &x_scaled,
            traits: self.base.obs.traits,
            residual: &self.base.residual,
            noise_var: self.base.obs.noise_var,
            sets: &self.sets,
        };
        let (lml, raw) = task_log_likelihood(&inputs, true, self.budget).ok()?;
        let grad = chain_rule(raw?, &h.coregionalization, &h.nugget).ok()?;
        Some((-lml, self.base.negated_gradient(&grad)))
    }

    fn gradient(&self, evaluated: &Vec<f64>) -> Option<Vec<f64>> {
        Some(evaluated.clone())
    }

    fn parameters(&self) -> &ParameterBox {
        &self.space
    }

    fn random_start(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        self.base.random_start(rng)
    }
}

/// Maximises the multi-task Vecchia log likelihood of `obs` (`traits` traits, `means` one per
/// trait) over what `opts` leaves free, in two stages (`fit.rs`), checking `budget` during the
/// neighbour searches and every few hundred blocks (stops with [`GpError::Interrupted`]).
pub fn fit_multitask_vecchia(
    obs: TaskObservations<'_>,
    traits: usize,
    means: &[MeanSpec],
    opts: &MultitaskFitOptions,
    vecchia: &VecchiaOptions,
    budget: &WorkBudget,
) -> Result<MultitaskFitResult, GpError> {
    vecchia.validate()?;
    let base = multitask_problem(obs, traits, means, opts)?;
    let schedule = Schedule::new(opts.restarts, opts.max_iterations, opts.seed);
    let what = "multi-task Vecchia covariance";
    let best = fit_in_stages(
        Stages::new(obs.x, base.space.clone(), schedule, vecchia, what),
        |theta| base.hyper(theta).lengthscales,
        |sets, space| VecchiaTaskProblem {
            base: &base,
            sets,
            space,
            budget,
        },
        budget,
    )?;
    let hyperparameters = base.hyper(&best.theta);
    hyperparameters.validate(base.dim())?;
    Ok(MultitaskFitResult::at_best(hyperparameters, &best))
}

#[cfg(test)]
mod tests;
