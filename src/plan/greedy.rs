//! Greedy static selection of the batch A* (Krause et al.; DESIGN.md 5.1).
//!
//! p times, among the non-holdout plots without a static reading and not yet chosen, take the
//! plot that is best for the request's [`Selection`], each chosen plot conditioned on as a static
//! observation with sigma_s^2 + nugget before the next pick. Ties go to the lowest plot index.
//!
//! - `max_variance` (the paper's): the largest posterior variance of f given D and the plots
//!   chosen so far. For one Gaussian observation the conditional entropy is monotone in that
//!   variance, so this is argmax H(a | A_{i-1}, D). Evaluated lazily
//!   (`gp::select_max_variance_within`: local upper bounds, exact variances only where a bound
//!   beats the best so far), with the same picks as evaluating every plot.
//! - `mutual_information` and `variance_reduction`: objectives over the whole field (every plot,
//!   holdout plots included exactly like any other unmeasured plot), evaluated on its dense
//!   posterior covariance by `gp::select_dense_within`.
//!
//! - several traits ([`super::TraitModel`]): the plot whose static observations of every
//!   measured trait have the largest joint entropy (weighted chain rule, `traits.rs`) given D,
//!   the pending observations and the plots chosen so far; every plot evaluated at every pick.
//!
//! Owns only which plots are eligible; the objectives' algebra is `gp`'s (and `traits.rs`'s).

use faer::Mat;

use super::traits::UnitCovariance;
use super::{PlanError, PlanModel, Selection, checkpoint};
use crate::gp::{
    DENSE_SELECTION_MAX_POINTS, DenseObjective, select_dense_within, select_max_variance_within,
};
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
    select_static_plots_by(model, p, Selection::MaxVariance, budget)
}

/// The greedy static set of `selection`, in selection order, checking `budget`.
pub fn select_static_plots_by(
    model: &PlanModel<'_>,
    p: usize,
    selection: Selection,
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
    if model.traits.is_some() {
        return select_joint(model, &eligible, p, budget);
    }
    let features = model.plot_features;
    let gp_err = |e| PlanError::from_gp(e, PHASE);
    let objective = match selection {
        Selection::MaxVariance => {
            let candidates = Mat::from_fn(eligible.len(), features.ncols(), |i, j| {
                features[(eligible[i], j)]
            });
            let chosen_local = select_max_variance_within(
                model.gp,
                candidates.as_ref(),
                p,
                model.static_var,
                budget,
            )
            .map_err(gp_err)?;
            return Ok(chosen_local.into_iter().map(|j| eligible[j]).collect());
        }
        Selection::MutualInformation => DenseObjective::MutualInformation,
        Selection::VarianceReduction => DenseObjective::VarianceReduction,
    };
    if features.nrows() > DENSE_SELECTION_MAX_POINTS {
        return Err(PlanError::InvalidRequest {
            reason: format!(
                "selection {} takes fields of at most {DENSE_SELECTION_MAX_POINTS} plots, this one has {}; use max_variance",
                selection.name(),
                features.nrows()
            ),
        });
    }
    select_dense_within(
        model.gp,
        features,
        &eligible,
        p,
        model.static_var,
        objective,
        budget,
    )
    .map_err(gp_err)
}

/// Plots between two budget checks while a joint pick is evaluated.
const CHECK_EVERY: usize = 256;

/// The greedy joint-entropy static set over several traits (see the module doc).
fn select_joint(
    model: &PlanModel<'_>,
    eligible: &[usize],
    p: usize,
    budget: &WorkBudget,
) -> Result<Vec<usize>, PlanError> {
    let mut cov = UnitCovariance::new_within(model, eligible, p, PHASE, budget)?;
    let mut chosen = vec![false; eligible.len()];
    let mut picks = Vec::with_capacity(p);
    for pick in 0..p {
        let mut best: Option<(f64, usize)> = None;
        for (i, _) in chosen.iter().enumerate().filter(|(_, c)| !**c) {
            if i % CHECK_EVERY == 0 {
                checkpoint(budget, PHASE)?;
            }
            let h = cov.static_entropy(i)?;
            if best.is_none_or(|(b, _)| h > b) {
                best = Some((h, i));
            }
        }
        let (_, i) = best.ok_or_else(|| PlanError::Internal("no eligible plot left".into()))?;
        chosen[i] = true;
        picks.push(eligible[i]);
        if pick + 1 < p {
            cov.condition_on_local_plot(i)
                .map_err(|e| PlanError::from_gp(e, PHASE))?;
        }
    }
    Ok(picks)
}
