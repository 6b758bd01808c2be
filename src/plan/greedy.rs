//! Greedy static selection of the batch A* (Krause et al.; DESIGN.md 5.1).
//!
//! p times, among the non-holdout plots without a static reading and not yet chosen, take the
//! one with the largest posterior variance of f given D and the plots chosen so far (each chosen
//! plot conditioned on as a static observation with sigma_s^2 + nugget). For one Gaussian
//! observation the conditional entropy is monotone in that variance, so this is the paper's
//! argmax H(a | A_{i-1}, D). Ties go to the lowest plot index. The variances are evaluated
//! lazily (`gp::select_max_variance_within`: local upper bounds, exact variances only where a
//! bound beats the best so far), with the same picks as evaluating every plot. Owns nothing else.

use faer::Mat;

use super::{PlanError, PlanModel};
use crate::gp::select_max_variance_within;
use crate::work::WorkBudget;

const PHASE: &str = "selecting the static plots";

/// The greedy max-entropy static set, in selection order.
pub fn select_static_plots(model: &PlanModel<'_>, p: usize) -> Result<Vec<usize>, PlanError> {
    select_static_plots_within(model, p, &WorkBudget::unlimited())
}

/// [`select_static_plots`], checking `budget` while the candidates are prepared and before
/// every pick.
pub fn select_static_plots_within(
    model: &PlanModel<'_>,
    p: usize,
    budget: &WorkBudget,
) -> Result<Vec<usize>, PlanError> {
    let eligible: Vec<usize> = (0..model.holdout.len())
        .filter(|&i| !model.holdout[i] && !model.has_static[i])
        .collect();
    if eligible.len() < p {
        return Err(PlanError::NotEnoughPlots {
            requested: p,
            eligible: eligible.len(),
        });
    }
    if p == 0 {
        return Ok(Vec::new());
    }
    let features = model.plot_features;
    let candidates = Mat::from_fn(eligible.len(), features.ncols(), |i, j| {
        features[(eligible[i], j)]
    });
    let chosen_local =
        select_max_variance_within(model.gp, candidates.as_ref(), p, model.static_var, budget)
            .map_err(|e| PlanError::from_gp(e, PHASE))?;
    Ok(chosen_local.into_iter().map(|j| eligible[j]).collect())
}
