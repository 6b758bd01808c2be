//! Hyperparameter fitting by maximum marginal likelihood over log s, log l_d and (unless fixed)
//! log sigma_n^2, with the analytic gradient and the box-bounded L-BFGS of `lbfgs.rs` (the
//! objective and the restarts are `starts.rs`'s, shared with the multi-task fit).
//!
//! Starts: the first is l_d = std of feature d, s = var(y), a small nugget; the others are drawn
//! from a seeded RNG around it. Bounds are wide enough to reach scikit-learn's optimum
//! (lengthscales up to 1e3, outputscale up to 1e5) whatever the data scale. The mean is a
//! constant (the data mean for `MeanSpec::Data`), never a parameter.

use faer::MatRef;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::lml::{Factored, LmlGradient, factorise};
use super::starts::{
    BestStart, Likelihood, ParameterBox, Schedule, feature_spread_and_std, mean_and_var, run_starts,
};
use crate::work::WorkBudget;

use super::{
    GpError, Hyperparameters, Matern32, MeanSpec, check_finite_mat, check_finite_slice, check_noise,
};

/// How to fit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitOptions {
    /// Number of starts in total (the deterministic first start plus random ones); >= 1.
    pub restarts: usize,
    /// Keep the nugget at this value instead of learning it.
    pub fix_nugget: Option<f64>,
    /// L-BFGS iterations per start.
    pub max_iterations: usize,
    /// Seed of the random starts.
    pub seed: u64,
}

impl Default for FitOptions {
    fn default() -> Self {
        Self {
            restarts: 3,
            fix_nugget: None,
            max_iterations: 200,
            seed: 0,
        }
    }
}

/// The best hyperparameters found and their log marginal likelihood.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FitResult {
    /// The best hyperparameters over all starts, inside their accepted ranges.
    pub hyperparameters: Hyperparameters,
    /// Log marginal likelihood (nats) of the training data at `hyperparameters`.
    pub log_marginal_likelihood: f64,
    /// L-BFGS iterations summed over all starts.
    pub iterations: usize,
    /// Likelihood + gradient evaluations summed over all starts.
    pub evaluations: usize,
}

/// The data of a single-task fit and the log-space box for its parameter vector
/// [log s, log l_1.., (log nugget)] (shared with the Vecchia fit, `vecchia/fit.rs`).
pub(super) struct Problem<'a> {
    pub(super) x_raw: MatRef<'a, f64>,
    /// y - m.
    pub(super) residual: Vec<f64>,
    pub(super) noise_var: &'a [f64],
    fix_nugget: Option<f64>,
    pub(super) space: ParameterBox,
}

impl<'a> Problem<'a> {
    fn dim(&self) -> usize {
        self.x_raw.ncols()
    }

    /// The hyperparameters at theta (inside their accepted ranges).
    pub(super) fn hyper(&self, theta: &[f64]) -> Hyperparameters {
        let d = self.dim();
        // Clamped against exp(ln x) rounding one ulp past the accepted range.
        let clamp = |v: f64, (lo, hi): (f64, f64)| v.clamp(lo, hi);
        Hyperparameters {
            outputscale: clamp(theta[0].exp(), super::OUTPUTSCALE_RANGE),
            lengthscales: theta[1..=d]
                .iter()
                .map(|v| clamp(v.exp(), super::LENGTHSCALE_RANGE))
                .collect(),
            nugget: match self.fix_nugget {
                Some(v) => v,
                None => theta[d + 1].exp().min(super::MAX_NUGGET),
            },
        }
    }

    /// d(-LML)/dtheta laid out like theta (the nugget entry only when it is fitted).
    pub(super) fn negated_gradient(&self, grad: &LmlGradient) -> Vec<f64> {
        let mut g = Vec::with_capacity(grad.log_lengthscales.len() + 2);
        g.push(-grad.log_outputscale);
        g.extend(grad.log_lengthscales.iter().map(|v| -v));
        if self.fix_nugget.is_none() {
            g.push(-grad.log_nugget);
        }
        g
    }

    /// Checks the data and builds the box and the first start from their statistics.
    pub(super) fn new(
        x: MatRef<'a, f64>,
        y: &[f64],
        noise_var: &'a [f64],
        mean: MeanSpec,
        opts: &FitOptions,
    ) -> Result<Self, GpError> {
        let n = x.nrows();
        let d = x.ncols();
        if n == 0 {
            return Err(GpError::FitFailed {
                reason: "no observations to fit on".into(),
            });
        }
        if d == 0 {
            return Err(GpError::Dimension {
                what: "feature count (a GP needs at least one feature)".into(),
                expected: 1,
                got: 0,
            });
        }
        for (what, len) in [("targets y", y.len()), ("noise variances", noise_var.len())] {
            if len != n {
                return Err(GpError::Dimension {
                    what: what.into(),
                    expected: n,
                    got: len,
                });
            }
        }
        check_finite_mat("fit features", x)?;
        check_finite_slice("fit targets", y)?;
        check_noise("fit noise variances", noise_var)?;
        if let Some(v) = opts.fix_nugget {
            check_noise("fixed nugget", &[v])?;
        }
        let m = match mean {
            MeanSpec::Fixed(m) if m.is_finite() => m,
            MeanSpec::Fixed(_) => {
                return Err(GpError::NonFinite {
                    what: "fixed mean".into(),
                });
            }
            MeanSpec::Data => y.iter().sum::<f64>() / n as f64,
        };
        let (_, var_y) = mean_and_var(y.iter().copied());
        let vy = if var_y > 0.0 { var_y } else { 1.0 };

        let mut lo = vec![(1e-5f64.min(1e-5 * vy)).ln()];
        let mut hi = vec![(1e5f64.max(1e6 * vy)).ln()];
        let mut start = vec![vy.ln()];
        for k in 0..d {
            let (spread, std) = feature_spread_and_std(x, k);
            lo.push((1e-5f64.min(1e-3 * spread)).ln());
            hi.push((1e3f64.max(1e3 * spread)).ln());
            start.push(std.ln());
        }
        if opts.fix_nugget.is_none() {
            lo.push((1e-8 * vy).ln());
            hi.push((1e3 * vy).ln());
            start.push((1e-3 * vy).ln());
        }
        // The box never leaves the accepted ranges, so every fit result is a valid configuration.
        let (s_lo, s_hi) = super::OUTPUTSCALE_RANGE;
        let (l_lo, l_hi) = super::LENGTHSCALE_RANGE;
        for i in 0..start.len() {
            let (min, max) = match i {
                0 => (s_lo, s_hi),
                i if i <= d => (l_lo, l_hi),
                _ => (f64::MIN_POSITIVE, super::MAX_NUGGET),
            };
            lo[i] = lo[i].clamp(min.ln(), max.ln());
            hi[i] = hi[i].clamp(min.ln(), max.ln());
            start[i] = start[i].clamp(lo[i], hi[i]);
        }
        Ok(Problem {
            x_raw: x,
            residual: y.iter().map(|v| v - m).collect(),
            noise_var,
            fix_nugget: opts.fix_nugget,
            space: ParameterBox { lo, hi, start },
        })
    }
}

impl Likelihood for Problem<'_> {
    type Evaluated = (Hyperparameters, Vec<f64>, Factored);

    fn evaluate(&self, theta: &[f64]) -> Option<(f64, Self::Evaluated)> {
        let h = self.hyper(theta);
        let x_scaled = h.kernel().scaled_rows(self.x_raw);
        let factored = factorise(
            &h.kernel(),
            &x_scaled,
            &self.residual,
            self.noise_var,
            h.nugget,
        )
        .ok()?;
        Some((-factored.whitened.lml, (h, x_scaled, factored)))
    }

    fn gradient(&self, (h, x_scaled, factored): &Self::Evaluated) -> Option<Vec<f64>> {
        let grad = factored.gradient(&h.kernel(), x_scaled, h.nugget).ok()?;
        Some(self.negated_gradient(&grad))
    }

    fn parameters(&self) -> &ParameterBox {
        &self.space
    }

    /// Log parameters moved by up to a decade (the nugget two).
    fn random_start(&self, rng: &mut ChaCha8Rng) -> Vec<f64> {
        let ln10 = std::f64::consts::LN_10;
        let mut theta = self.space.start.clone();
        for (i, t) in theta.iter_mut().enumerate() {
            let spread = if self.fix_nugget.is_none() && i == self.dim() + 1 {
                2.0 * ln10
            } else {
                ln10
            };
            *t = (*t + rng.random_range(-spread..spread)).clamp(self.space.lo[i], self.space.hi[i]);
        }
        theta
    }
}

/// Maximises the log marginal likelihood of (x, y, noise_var) under `mean`.
pub fn fit_hyperparameters(
    x: MatRef<'_, f64>,
    y: &[f64],
    noise_var: &[f64],
    mean: MeanSpec,
    opts: &FitOptions,
) -> Result<FitResult, GpError> {
    fit_hyperparameters_within(x, y, noise_var, mean, opts, &WorkBudget::unlimited())
}

/// [`fit_hyperparameters`] that checks `budget` before every likelihood evaluation and stops
/// with [`GpError::Interrupted`] once it has run out.
pub fn fit_hyperparameters_within(
    x: MatRef<'_, f64>,
    y: &[f64],
    noise_var: &[f64],
    mean: MeanSpec,
    opts: &FitOptions,
    budget: &WorkBudget,
) -> Result<FitResult, GpError> {
    let problem = Problem::new(x, y, noise_var, mean, opts)?;
    let schedule = Schedule::new(opts.restarts, opts.max_iterations, opts.seed);
    let best = run_starts(&problem, schedule, budget, "covariance")?;
    let hyperparameters = problem.hyper(&best.theta);
    hyperparameters.validate(x.ncols())?;
    Ok(FitResult::at_best(hyperparameters, &best))
}

impl FitResult {
    /// The result of a fit whose best start is `best`, at its (validated) `hyperparameters`.
    pub(in crate::gp) fn at_best(hyperparameters: Hyperparameters, best: &BestStart) -> Self {
        FitResult {
            hyperparameters,
            log_marginal_likelihood: -best.f,
            iterations: best.iterations,
            evaluations: best.evaluations,
        }
    }

    /// The Matérn-3/2 kernel of the fitted hyperparameters (the nugget is not part of it).
    pub fn kernel(&self) -> Matern32 {
        self.hyperparameters.kernel()
    }
}
