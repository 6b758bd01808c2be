//! The maximum-likelihood fit driver shared by the single-task fit (`fit.rs`) and the
//! multi-task fit (`multitask/fit.rs`): the budgeted -LML objective that caches its last
//! evaluation for the gradient ([`NegLml`]), the restart schedule (a deterministic first start,
//! then seeded random starts screened for a few L-BFGS iterations and polished only when they
//! beat the best optimum so far, [`run_starts`]) and the data statistics the starting boxes are
//! built from. Each fit owns its parameter layout, box and random perturbations (its
//! [`Likelihood`]).

use faer::MatRef;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::GpError;
use super::lbfgs::{LbfgsOptions, LbfgsOutcome, Objective, minimize};
use crate::work::{Interrupted, WorkBudget};

/// L-BFGS iterations a random restart gets before it must beat the best optimum so far.
const SCREEN_ITERATIONS: usize = 10;

/// A -LML over a box-bounded parameter vector theta, as a fit lays it out.
pub(super) trait Likelihood {
    /// What one evaluation keeps for the gradient.
    type Evaluated;
    /// -LML at `theta` and what its gradient needs; None where C cannot be factored.
    fn evaluate(&self, theta: &[f64]) -> Option<(f64, Self::Evaluated)>;
    /// d(-LML)/dtheta at an evaluated point; None where it is not finite.
    fn gradient(&self, evaluated: &Self::Evaluated) -> Option<Vec<f64>>;
    /// The box of theta and the deterministic first start.
    fn parameters(&self) -> &ParameterBox;
    /// A random start around the first (inside the box).
    fn random_start(&self, rng: &mut ChaCha8Rng) -> Vec<f64>;
}

/// The box of a parameter vector theta and the deterministic first start inside it.
#[derive(Clone, Debug, Default)]
pub(super) struct ParameterBox {
    /// Lower bounds, one per entry of theta.
    pub lo: Vec<f64>,
    /// Upper bounds, one per entry of theta.
    pub hi: Vec<f64>,
    /// The first start (inside the box).
    pub start: Vec<f64>,
}

/// -LML over theta, caching the last evaluation so the gradient reuses it.
struct NegLml<'p, P: Likelihood> {
    problem: &'p P,
    last: Option<P::Evaluated>,
    budget: &'p WorkBudget,
    /// Set once the budget ran out; every later evaluation fails at once.
    interrupted: Option<Interrupted>,
}

impl<P: Likelihood> Objective for NegLml<'_, P> {
    fn value(&mut self, theta: &[f64]) -> Option<f64> {
        if let Err(e) = self.budget.check() {
            self.interrupted = Some(e);
        }
        if self.interrupted.is_some() {
            self.last = None;
            return None;
        }
        let evaluated = self.problem.evaluate(theta);
        let value = evaluated.as_ref().map(|(v, _)| *v);
        self.last = evaluated.map(|(_, e)| e);
        value
    }

    fn gradient(&mut self) -> Option<Vec<f64>> {
        self.problem.gradient(self.last.as_ref()?)
    }
}

/// How many starts a fit makes and how long each runs.
#[derive(Clone, Copy, Debug)]
pub(super) struct Schedule {
    /// Number of starts in total (the first plus random ones); at least one is made.
    pub restarts: usize,
    /// L-BFGS iterations per start.
    pub max_iterations: usize,
    /// Seed of the random starts.
    pub seed: u64,
}

impl Schedule {
    /// `restarts` starts in total of at most `max_iterations` L-BFGS iterations each, the random
    /// ones drawn from `seed`.
    pub(super) fn new(restarts: usize, max_iterations: usize, seed: u64) -> Self {
        Self {
            restarts,
            max_iterations,
            seed,
        }
    }
}

/// The best optimum over all starts and the work spent reaching it.
pub(super) struct BestStart {
    pub theta: Vec<f64>,
    /// -LML at `theta`.
    pub f: f64,
    /// L-BFGS iterations summed over all starts.
    pub iterations: usize,
    /// Likelihood + gradient evaluations summed over all starts.
    pub evaluations: usize,
}

/// Runs every start of `schedule` on `problem` (random ones screened, then polished only if
/// they beat the best so far), checking `budget` before every evaluation. `what` names the
/// covariance in the error when no start could be factored.
pub(super) fn run_starts<P: Likelihood>(
    problem: &P,
    schedule: Schedule,
    budget: &WorkBudget,
    what: &str,
) -> Result<BestStart, GpError> {
    let full = LbfgsOptions {
        max_iterations: schedule.max_iterations,
        ..LbfgsOptions::default()
    };
    // random restarts are screened: a few iterations, then polished only if they already beat
    // the best optimum so far (all starts usually reach the same optimum; this keeps a fit at
    // n = 375 to ~100 likelihood evaluations instead of ~3x that)
    let screen = LbfgsOptions {
        max_iterations: SCREEN_ITERATIONS.min(schedule.max_iterations),
        ..full
    };
    let mut objective = NegLml {
        problem,
        last: None,
        budget,
        interrupted: None,
    };
    let (lo, hi) = (&problem.parameters().lo, &problem.parameters().hi);
    let run = |objective: &mut NegLml<'_, P>, x: &[f64], o: &LbfgsOptions| {
        let out = minimize(objective, x, lo, hi, o);
        match objective.interrupted {
            Some(e) => Err(GpError::from(e)),
            None => Ok(out),
        }
    };
    let mut rng = ChaCha8Rng::seed_from_u64(schedule.seed);
    let mut best: Option<(Vec<f64>, f64)> = None;
    let (mut iterations, mut evaluations) = (0, 0);
    for start_index in 0..schedule.restarts.max(1) {
        let theta = match start_index {
            0 => problem.parameters().start.clone(),
            _ => problem.random_start(&mut rng),
        };
        let first = best.is_none();
        let Some(mut out) = run(&mut objective, &theta, if first { &full } else { &screen })?
        else {
            continue;
        };
        let beats = |f: f64, best: &Option<(Vec<f64>, f64)>| best.as_ref().is_none_or(|b| f < b.1);
        if !first && beats(out.f, &best) && out.iterations >= screen.max_iterations {
            let polish = LbfgsOptions {
                max_iterations: schedule.max_iterations.saturating_sub(out.iterations),
                ..full
            };
            if let Some(more) = run(&mut objective, &out.x, &polish)? {
                out = LbfgsOutcome {
                    iterations: out.iterations + more.iterations,
                    evaluations: out.evaluations + more.evaluations,
                    ..more
                };
            }
        }
        iterations += out.iterations;
        evaluations += out.evaluations;
        tracing::debug!(
            what,
            start_index,
            lml = -out.f,
            out.iterations,
            out.evaluations,
            "fit start"
        );
        if beats(out.f, &best) {
            best = Some((out.x, out.f));
        }
    }
    let Some((theta, f)) = best else {
        return Err(GpError::FitFailed {
            reason: format!("the {what} could not be factored at any start"),
        });
    };
    tracing::debug!(what, lml = -f, iterations, evaluations, "fit done");
    Ok(BestStart {
        theta,
        f,
        iterations,
        evaluations,
    })
}

/// Mean and (population) variance of the values; (0, 0) for none.
pub(super) fn mean_and_var(v: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = v.clone().count().max(1) as f64;
    let m = v.clone().sum::<f64>() / n;
    let var = v.map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    (m, var)
}

/// Spread (max - min) and standard deviation of feature column `k` of `x`, each 1 where it
/// would be 0: what the lengthscale box and start are scaled by.
pub(super) fn feature_spread_and_std(x: MatRef<'_, f64>, k: usize) -> (f64, f64) {
    let column = (0..x.nrows()).map(|i| x[(i, k)]);
    let (_, var) = mean_and_var(column.clone());
    let (min, max) = column.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    let spread = if max > min { max - min } else { 1.0 };
    let std = if var > 0.0 { var.sqrt() } else { 1.0 };
    (spread, std)
}
