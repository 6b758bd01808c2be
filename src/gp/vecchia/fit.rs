//! Maximum-likelihood fit over the Vecchia likelihood with the exact fit's box, starts and
//! restart schedule (`gp/fit.rs`, `gp/starts.rs`). The conditioning sets depend on the
//! lengthscales, so the fit runs in two stages (as GpGp's `m_seq`): the full schedule with small
//! sets ([`FIRST_STAGE_NEIGHBOURS`]) chosen under the first start's lengthscales, then one more
//! start from that optimum with sets of the requested size chosen under its lengthscales (each
//! stage's max-min order too, `ordering.rs`). The likelihood reported is the second stage's.

use faer::MatRef;
use rand_chacha::ChaCha8Rng;

use super::VecchiaOptions;
use super::likelihood::{Inputs, NeighbourSets, log_likelihood};
use super::ordering::maxmin_order;
use crate::gp::fit::Problem;
use crate::gp::starts::{BestStart, Likelihood, ParameterBox, Schedule, run_starts};
use crate::gp::{FitOptions, FitResult, GpError, MeanSpec};
use crate::work::WorkBudget;

/// Conditioning-set size of the first stage (at most the requested size): cheap evaluations
/// for the restarts, which only have to find the basin.
pub const FIRST_STAGE_NEIGHBOURS: usize = 10;

/// The Vecchia -LML over the exact fit's parameter vector, for one choice of conditioning sets.
struct VecchiaProblem<'a, 'b> {
    base: &'b Problem<'a>,
    sets: NeighbourSets,
    space: ParameterBox,
    budget: &'b WorkBudget,
}

impl Likelihood for VecchiaProblem<'_, '_> {
    type Evaluated = Vec<f64>;

    fn evaluate(&self, theta: &[f64]) -> Option<(f64, Vec<f64>)> {
        let h = self.base.hyper(theta);
        let kernel = h.kernel();
        let x_scaled = kernel.scaled_rows(self.base.x_raw);
        let inputs = Inputs {
            kernel: &kernel,
            x_scaled: &x_scaled,
            residual: &self.base.residual,
            noise_var: self.base.noise_var,
            nugget: h.nugget,
            sets: &self.sets,
        };
        let (lml, grad) = log_likelihood(&inputs, true, self.budget).ok()?;
        Some((-lml, self.base.negated_gradient(&grad?)))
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

/// Maximises the Vecchia log likelihood of (x, y, noise_var) under `mean`, checking `budget`
/// during the neighbour searches and every few hundred blocks of every likelihood evaluation
/// (stops with [`GpError::Interrupted`]).
pub fn fit_vecchia(
    x: MatRef<'_, f64>,
    y: &[f64],
    noise_var: &[f64],
    mean: MeanSpec,
    opts: &FitOptions,
    vecchia: &VecchiaOptions,
    budget: &WorkBudget,
) -> Result<FitResult, GpError> {
    vecchia.validate()?;
    let base = Problem::new(x, y, noise_var, mean, opts)?;
    let schedule = Schedule::new(opts.restarts, opts.max_iterations, opts.seed);
    let best = fit_in_stages(
        Stages::new(
            x,
            base.space.clone(),
            schedule,
            vecchia,
            "Vecchia covariance",
        ),
        |theta| base.hyper(theta).lengthscales,
        |sets, space| VecchiaProblem {
            base: &base,
            sets,
            space,
            budget,
        },
        budget,
    )?;
    let hyperparameters = base.hyper(&best.theta);
    hyperparameters.validate(x.ncols())?;
    Ok(FitResult::at_best(hyperparameters, &best))
}

/// What the two stages of a Vecchia fit run over.
pub(super) struct Stages<'a> {
    /// The inputs (one row per observation) the conditioning sets are chosen over.
    pub x: MatRef<'a, f64>,
    /// Seed of the max-min order's first observation (each stage orders the rows under its
    /// own lengthscales).
    pub seed: u64,
    /// The parameter box and the first start.
    pub space: ParameterBox,
    /// The first stage's restarts (the second makes one start).
    pub schedule: Schedule,
    /// The second stage's conditioning-set size (the first's is at most
    /// [`FIRST_STAGE_NEIGHBOURS`]).
    pub neighbours: usize,
    /// Names the covariance when no start can be factored.
    pub what: &'static str,
}

impl<'a> Stages<'a> {
    /// The stages over the rows of `x` in `vecchia`'s seeded max-min order, from `space`'s start, to
    /// `vecchia`'s set size.
    pub(super) fn new(
        x: MatRef<'a, f64>,
        space: ParameterBox,
        schedule: Schedule,
        vecchia: &VecchiaOptions,
        what: &'static str,
    ) -> Self {
        Stages {
            x,
            seed: vecchia.seed,
            space,
            schedule,
            neighbours: vecchia.neighbours,
            what,
        }
    }
}

/// The two stages of the module doc over the likelihood `problem(sets, space)` builds, the sets
/// chosen under `lengthscales(theta)` at each stage's start: the second stage's optimum, with
/// the iterations and evaluations of both.
pub(super) fn fit_in_stages<L: Likelihood>(
    stages: Stages<'_>,
    lengthscales: impl Fn(&[f64]) -> Vec<f64>,
    problem: impl Fn(NeighbourSets, ParameterBox) -> L,
    budget: &WorkBudget,
) -> Result<BestStart, GpError> {
    let x = stages.x;
    let stage = |space: ParameterBox, schedule: Schedule, m: usize| -> Result<BestStart, GpError> {
        let kernel = crate::gp::Matern32 {
            outputscale: 1.0,
            lengthscales: lengthscales(&space.start),
        };
        let x_scaled = kernel.scaled_rows(x);
        let order = maxmin_order(&x_scaled, x.ncols(), stages.seed, budget)?;
        let sets = NeighbourSets::new(&x_scaled, x.ncols(), order, m, budget)?;
        run_starts(&problem(sets, space), schedule, budget, stages.what).map_err(|e| {
            // an interrupted likelihood evaluation reads as an unfactorable point to the driver
            budget.check().map_or_else(GpError::from, |()| e)
        })
    };
    let first = stage(
        stages.space.clone(),
        stages.schedule,
        FIRST_STAGE_NEIGHBOURS.min(stages.neighbours),
    )?;
    let refined = ParameterBox {
        start: first.theta.clone(),
        ..stages.space.clone()
    };
    let schedule = Schedule::new(1, stages.schedule.max_iterations, stages.schedule.seed);
    let second = stage(refined, schedule, stages.neighbours)?;
    Ok(BestStart {
        iterations: first.iterations + second.iterations,
        evaluations: first.evaluations + second.evaluations,
        ..second
    })
}
