//! Maximum-likelihood fit of the multi-task GP over log s, log l_d, W (T x rank), log kappa_t
//! and log nugget(s) (shared or per trait, unless fixed), with the analytic gradient of
//! `lml.rs` and the engine's box-bounded L-BFGS; the objective and the screened restarts are
//! `gp/starts.rs`'s, as in the single-task fit.
//! A B given directly stays fixed (only s, l and the nuggets are learned). The per-trait means
//! are constants (`MeanSpec`), never parameters, as in the single-task fit.
//!
//! Starts: s = 1 (B carries each trait's scale), l_d = std of feature d, W = sqrt(v_t / 2 rank)
//! (the first column positive, the others of alternating sign), kappa_t = v_t / 2 and
//! nugget_t = 1e-3 v_t, v_t the variance of trait t's values; the random starts are drawn
//! around it from a seeded RNG.

use faer::Mat;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::super::starts::{
    BestStart, Likelihood, ParameterBox, Schedule, feature_spread_and_std, mean_and_var, run_starts,
};
use super::super::{GpError, MAX_NUGGET, MeanSpec};
use super::lml::{Data, Factored, Setting, factorise, gradient};
use super::model::{TaskObservations, check_observations, resolve_means};
use super::{
    Coregionalization, MultitaskHyperparameters, MultitaskLmlGradient, Nugget, clamp_lengthscale,
    clamp_outputscale,
};
use crate::work::WorkBudget;

/// How the nugget is treated by the fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NuggetFit {
    /// Learn one nugget shared by every trait.
    Shared,
    /// Learn one nugget per trait.
    PerTrait,
    /// Keep these nugget(s).
    Fixed(Nugget),
}

/// How to fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MultitaskFitOptions {
    /// Number of starts in total (the deterministic first plus random ones); >= 1.
    pub restarts: usize,
    /// L-BFGS iterations per start.
    pub max_iterations: usize,
    /// Seed of the random starts.
    pub seed: u64,
    /// Rank of W (>= 1); ignored when `coregionalization` is given.
    pub rank: usize,
    /// A fixed B (T x T, symmetric positive definite) instead of learning W and kappa.
    pub coregionalization: Option<Vec<Vec<f64>>>,
    /// Shared, per-trait or fixed nugget.
    pub nugget: NuggetFit,
}

impl Default for MultitaskFitOptions {
    fn default() -> Self {
        Self {
            restarts: 3,
            max_iterations: 200,
            seed: 0,
            rank: 1,
            coregionalization: None,
            nugget: NuggetFit::PerTrait,
        }
    }
}

/// The best hyperparameters found and their log marginal likelihood.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MultitaskFitResult {
    /// The best hyperparameters over all starts (validated).
    pub hyperparameters: MultitaskHyperparameters,
    /// Log marginal likelihood (nats) at `hyperparameters`.
    pub log_marginal_likelihood: f64,
    /// L-BFGS iterations summed over all starts.
    pub iterations: usize,
    /// Likelihood + gradient evaluations summed over all starts.
    pub evaluations: usize,
}

impl MultitaskFitResult {
    /// The result of a fit whose best start is `best`, at its (validated) `hyperparameters`.
    pub(in crate::gp) fn at_best(
        hyperparameters: MultitaskHyperparameters,
        best: &BestStart,
    ) -> Self {
        MultitaskFitResult {
            hyperparameters,
            log_marginal_likelihood: -best.f,
            iterations: best.iterations,
            evaluations: best.evaluations,
        }
    }
}

/// The parameter vector's layout, box and start, and the fixed data (the exact fit's, and the
/// Vecchia one's in `gp/vecchia/multitask.rs`).
pub(in crate::gp) struct Problem<'a> {
    pub(in crate::gp) obs: TaskObservations<'a>,
    /// y - m_t.
    pub(in crate::gp) residual: Vec<f64>,
    pub(in crate::gp) nt: usize,
    rank: usize,
    fixed_b: Option<Vec<Vec<f64>>>,
    nugget: NuggetFit,
    pub(in crate::gp) space: ParameterBox,
    /// sqrt(v_t): the scale of W's random perturbations.
    w_scale: Vec<f64>,
}

impl Problem<'_> {
    pub(in crate::gp) fn dim(&self) -> usize {
        self.obs.x.ncols()
    }

    /// Index of W's first entry in theta.
    fn w_offset(&self) -> usize {
        1 + self.dim()
    }

    fn learns_b(&self) -> bool {
        self.fixed_b.is_none()
    }

    /// The hyperparameters at the parameter vector `theta`.
    pub(in crate::gp) fn hyper(&self, theta: &[f64]) -> MultitaskHyperparameters {
        let (d, nt, rank) = (self.dim(), self.nt, self.rank);
        let mut at = self.w_offset();
        let coregionalization = match &self.fixed_b {
            Some(b) => Coregionalization::Full { b: b.clone() },
            None => {
                let w = (0..nt)
                    .map(|t| theta[at + t * rank..at + (t + 1) * rank].to_vec())
                    .collect();
                at += nt * rank;
                let kappa = theta[at..at + nt].iter().map(|v| v.exp()).collect();
                at += nt;
                Coregionalization::LowRank { w, kappa }
            }
        };
        let nug = |v: f64| v.exp().min(MAX_NUGGET);
        let nugget = match &self.nugget {
            NuggetFit::Fixed(v) => v.clone(),
            NuggetFit::Shared => Nugget::Shared(nug(theta[at])),
            NuggetFit::PerTrait => {
                Nugget::PerTrait(theta[at..at + nt].iter().map(|v| nug(*v)).collect())
            }
        };
        MultitaskHyperparameters {
            outputscale: clamp_outputscale(theta[0].exp()),
            lengthscales: theta[1..=d]
                .iter()
                .map(|v| clamp_lengthscale(v.exp()))
                .collect(),
            coregionalization,
            nugget,
        }
    }
}

impl Problem<'_> {
    /// -dLML/dtheta in the parameter vector's layout.
    pub(in crate::gp) fn negated_gradient(&self, g: &MultitaskLmlGradient) -> Vec<f64> {
        let mut out = Vec::with_capacity(self.space.start.len());
        out.push(-g.log_outputscale);
        out.extend(g.log_lengthscales.iter().map(|v| -v));
        if self.learns_b() {
            out.extend(g.w.iter().flatten().map(|v| -v));
            out.extend(g.log_kappa.iter().map(|v| -v));
        }
        if !matches!(self.nugget, NuggetFit::Fixed(_)) {
            out.extend(g.log_nugget.iter().map(|v| -v));
        }
        out
    }
}

/// What one evaluation keeps for the gradient.
pub(in crate::gp) struct Evaluated {
    hyper: MultitaskHyperparameters,
    b: Mat<f64>,
    nugget: Vec<f64>,
    x_scaled: Vec<f64>,
    factored: Factored,
}

impl Likelihood for Problem<'_> {
    type Evaluated = Evaluated;

    fn evaluate(&self, theta: &[f64]) -> Option<(f64, Evaluated)> {
        let p = self;
        let hyper = p.hyper(theta);
        let kernel = hyper.kernel();
        let b = hyper.coregionalization.matrix();
        let nugget = hyper.nugget.per_trait(p.nt);
        let x_scaled = kernel.scaled_rows(p.obs.x);
        let setting = Setting {
            kernel: &kernel,
            b: b.as_ref(),
            nugget: &nugget,
        };
        let data = Data {
            x_scaled: &x_scaled,
            traits: p.obs.traits,
            noise_var: p.obs.noise_var,
        };
        let factored = factorise(&setting, &data, &p.residual).ok()?;
        let value = -factored.whitened.lml;
        let evaluated = Evaluated {
            hyper,
            b,
            nugget,
            x_scaled,
            factored,
        };
        Some((value, evaluated))
    }

    fn gradient(&self, e: &Evaluated) -> Option<Vec<f64>> {
        let p = self;
        let kernel = e.hyper.kernel();
        let setting = Setting {
            kernel: &kernel,
            b: e.b.as_ref(),
            nugget: &e.nugget,
        };
        let data = Data {
            x_scaled: &e.x_scaled,
            traits: p.obs.traits,
            noise_var: p.obs.noise_var,
        };
        let g = gradient(
            &setting,
            &data,
            &e.factored,
            &e.hyper.coregionalization,
            &e.hyper.nugget,
        )
        .ok()?;
        Some(p.negated_gradient(&g))
    }

    fn parameters(&self) -> &ParameterBox {
        &self.space
    }

    fn random_start(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        random_start(self, rng)
    }
}

/// Maximises the log marginal likelihood of `obs` (with `traits` traits, `means` one per
/// trait) over the hyperparameters `opts` leaves free.
pub fn fit_multitask(
    obs: TaskObservations<'_>,
    traits: usize,
    means: &[MeanSpec],
    opts: &MultitaskFitOptions,
) -> Result<MultitaskFitResult, GpError> {
    fit_multitask_within(obs, traits, means, opts, &WorkBudget::unlimited())
}

/// [`fit_multitask`] that checks `budget` before every likelihood evaluation and stops with
/// [`GpError::Interrupted`] once it has run out.
pub fn fit_multitask_within(
    obs: TaskObservations<'_>,
    traits: usize,
    means: &[MeanSpec],
    opts: &MultitaskFitOptions,
    budget: &WorkBudget,
) -> Result<MultitaskFitResult, GpError> {
    let problem = problem(obs, traits, means, opts)?;
    let schedule = Schedule::new(opts.restarts, opts.max_iterations, opts.seed);
    let best = run_starts(&problem, schedule, budget, "multi-task covariance")?;
    let hyperparameters = problem.hyper(&best.theta);
    hyperparameters.validate(problem.dim())?;
    Ok(MultitaskFitResult::at_best(hyperparameters, &best))
}

/// Checks the inputs and lays out the parameter vector, its box and the first start.
pub(in crate::gp) fn problem<'a>(
    obs: TaskObservations<'a>,
    nt: usize,
    means: &[MeanSpec],
    opts: &MultitaskFitOptions,
) -> Result<Problem<'a>, GpError> {
    let (n, d) = (obs.x.nrows(), obs.x.ncols());
    if n == 0 {
        return Err(GpError::FitFailed {
            reason: "no observations to fit on".into(),
        });
    }
    if d == 0 || nt == 0 {
        return Err(GpError::Dimension {
            what: "feature and trait counts (a multi-task GP needs at least one of each)".into(),
            expected: 1,
            got: 0,
        });
    }
    check_observations(obs, d, nt)?;
    let m = resolve_means(means, nt, obs.traits, obs.y)?;
    if let Some(b) = &opts.coregionalization {
        let fixed = Coregionalization::Full { b: b.clone() };
        if fixed.traits() != nt {
            return Err(GpError::Dimension {
                what: "fixed coregionalization B (one row per trait)".into(),
                expected: nt,
                got: fixed.traits(),
            });
        }
        fixed.validated_matrix()?;
    }
    if opts.coregionalization.is_none() && opts.rank == 0 {
        return Err(GpError::Dimension {
            what: "rank of W".into(),
            expected: 1,
            got: 0,
        });
    }
    if let NuggetFit::Fixed(v) = &opts.nugget {
        v.validate(nt)?;
    }
    let v_t: Vec<f64> = (0..nt)
        .map(|t| {
            let values = (0..n).filter(|&i| obs.traits[i] == t).map(|i| obs.y[i]);
            let (_, var) = mean_and_var(values);
            if var > 0.0 && var.is_finite() {
                var
            } else {
                1.0
            }
        })
        .collect();
    let mut p = Problem {
        obs,
        residual: (0..n).map(|i| obs.y[i] - m[obs.traits[i]]).collect(),
        nt,
        rank: if opts.coregionalization.is_some() {
            nt
        } else {
            opts.rank
        },
        fixed_b: opts.coregionalization.clone(),
        nugget: opts.nugget.clone(),
        space: ParameterBox {
            lo: vec![1e-5f64.ln()],
            hi: vec![1e5f64.ln()],
            start: vec![0.0],
        },
        w_scale: v_t.iter().map(|v| v.sqrt()).collect(),
    };
    lay_out_box(&mut p, &v_t);
    Ok(p)
}

/// Lengthscale, W, kappa and nugget entries of the box and the start.
fn lay_out_box(p: &mut Problem<'_>, v_t: &[f64]) {
    let (d, nt, rank) = (p.dim(), p.nt, p.rank);
    let push = |p: &mut Problem<'_>, lo: f64, hi: f64, start: f64| {
        p.space.lo.push(lo);
        p.space.hi.push(hi);
        p.space.start.push(start.clamp(lo, hi));
    };
    for k in 0..d {
        let (spread, std) = feature_spread_and_std(p.obs.x, k);
        let lo = clamp_lengthscale(1e-5f64.min(1e-3 * spread)).ln();
        let hi = clamp_lengthscale(1e3f64.max(1e3 * spread)).ln();
        push(p, lo, hi, std.ln());
    }
    if p.learns_b() {
        for (t, &v) in v_t.iter().enumerate() {
            for r in 0..rank {
                let sign = if r == 0 || (t + r) % 2 == 0 {
                    1.0
                } else {
                    -1.0
                };
                let bound = 1e3 * v.sqrt();
                push(p, -bound, bound, sign * (v / (2.0 * rank as f64)).sqrt());
            }
        }
        for &v in v_t {
            push(p, (1e-6 * v).ln(), (1e3 * v).ln(), (0.5 * v).ln());
        }
    }
    let nugget_box = |v: f64| ((1e-8 * v).ln(), (1e3 * v).ln(), (1e-3 * v).ln());
    match p.nugget {
        NuggetFit::Fixed(_) => {}
        NuggetFit::Shared => {
            let (lo, hi, start) = nugget_box(v_t.iter().sum::<f64>() / nt as f64);
            push(p, lo, hi, start);
        }
        NuggetFit::PerTrait => {
            for &v in v_t {
                let (lo, hi, start) = nugget_box(v);
                push(p, lo, hi, start);
            }
        }
    }
}

/// A random start around the first: log parameters moved by up to a decade (the nuggets two),
/// W entries by up to sqrt(v_t).
fn random_start(p: &Problem<'_>, rng: &mut ChaCha8Rng) -> Vec<f64> {
    let ln10 = std::f64::consts::LN_10;
    let w_range = p.w_offset()..p.w_offset() + if p.learns_b() { p.nt * p.rank } else { 0 };
    let nugget_from = w_range.end + if p.learns_b() { p.nt } else { 0 };
    let mut theta = p.space.start.clone();
    for (i, t) in theta.iter_mut().enumerate() {
        let step = if w_range.contains(&i) {
            p.w_scale[(i - w_range.start) / p.rank] * rng.random_range(-1.0..1.0)
        } else if i >= nugget_from {
            2.0 * ln10 * rng.random_range(-1.0..1.0)
        } else {
            ln10 * rng.random_range(-1.0..1.0)
        };
        *t = (*t + step).clamp(p.space.lo[i], p.space.hi[i]);
    }
    theta
}
