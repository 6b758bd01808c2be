//! Planning on a session: the planner's view of the field's model ([`crate::plan::PlanModel`])
//! built from the session, alone or conditioned on the observations other robots' active plans
//! will take (DESIGN.md section 10).
//!
//! The planner is unchanged by robot teams: conditioning is a GP with the others' pending
//! observations appended as hypothetical observations (posterior variances do not depend on
//! the values, so this is exact), and their pending static plots are folded into the plots that
//! already have a static reading, which the planner never picks.

use std::collections::BTreeSet;

use faer::Mat;

use super::corridors::{Corridors, without_cells};
use super::{FieldSession, SessionError};
use crate::field::{Cell, Pose, distances_from};
use crate::fusion::MeasurementKind;
use crate::gp::ExactGp;
use crate::plan::{PathObservation, Plan, PlanError, PlanModel, PlanRequest, plan_next_within};
use crate::work::WorkBudget;

/// What the other robots' active plans ask of a new plan (DESIGN.md section 10).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TeamConstraints {
    /// Their pending observations: the new plan is conditioned on them, and their static plots
    /// are not its candidates.
    pub pending: Vec<PathObservation>,
    /// Cells whose corridor segments are reserved for them: the paths of their active plans and
    /// the cell where each last stopped. Empty: corridors are shared.
    pub reserved: Vec<Cell>,
    /// Where each other robot will be when its active plan ends (or stands, without one): when
    /// not empty, the new plan's static plots are chosen among the plots at least as near to
    /// its pose as to every one of these (by corridor distance, the no-reversal rule
    /// respected), so the robots split the field into territories instead of crossing it for
    /// one another's plots. Falls back to every eligible plot when the territory has fewer
    /// than `p`. Empty: the whole field.
    pub anchors: Vec<Pose>,
}

impl FieldSession {
    /// [`FieldSession::plan_conditioned`] on the other robots' pending observations, avoiding
    /// the corridor segments they reserve ([`super::corridors`]): the planner gets the field
    /// with those segments blocked and without their plots, and the plan's plot indices are
    /// mapped back. When no path reaches `req.p` static plots around the reserved segments,
    /// the plan has as many as can be reached (fewer static plots than asked for);
    /// [`SessionError::CorridorsReserved`] when the pose lies in a reserved segment or not even
    /// one static plot can be reached.
    pub fn plan_for_team(
        &self,
        req: &PlanRequest,
        team: &TeamConstraints,
        budget: &WorkBudget,
    ) -> Result<Plan, SessionError> {
        if team.reserved.is_empty() {
            return self.plan_in_territory(req, &team.pending, &team.anchors, budget);
        }
        let corridors = Corridors::of(&self.field);
        let segments = corridors.segments_of(&team.reserved);
        if segments.is_empty() {
            return self.plan_in_territory(req, &team.pending, &team.anchors, budget);
        }
        if corridors
            .segment_at(req.pose.cell)
            .is_some_and(|s| segments.contains(&s))
        {
            return Err(SessionError::CorridorsReserved(format!(
                "the pose [{}, {}] lies in a corridor segment another robot has reserved",
                req.pose.cell.0, req.pose.cell.1
            )));
        }
        let blocked: BTreeSet<Cell> = segments
            .iter()
            .flat_map(|&s| corridors.cells(s).iter().copied())
            .collect();
        let Some((sub, kept)) = without_cells(&self.field, &blocked) else {
            return Err(SessionError::CorridorsReserved(
                "the corridor segments other robots have reserved cut the field apart".into(),
            ));
        };
        let gp = self.gp().ok_or(SessionError::NotFitted)?;
        let pending = self.known_pending(&team.pending);
        let conditioned = self.conditioned_gp(gp, &pending)?;
        let mut has_static = self.static_or_pending(&pending);
        self.restrict_to_territory(&mut has_static, req, &team.anchors);
        let dims = self.features.ncols();
        let features = Mat::from_fn(kept.len(), dims, |i, d| self.features[(kept[i], d)]);
        let holdout: Vec<bool> = kept.iter().map(|&p| self.holdout[p]).collect();
        let has_static: Vec<bool> = kept.iter().map(|&p| has_static[p]).collect();
        let (static_var, mobile_var) = self.noise_variances();
        let model = PlanModel {
            gp: conditioned.as_ref().unwrap_or(gp),
            plot_features: features.as_ref(),
            holdout: &holdout,
            has_static: &has_static,
            static_var,
            mobile_var,
        };
        let mut plan = plan_reachable(&sub, &model, req, budget)?;
        for p in plan.static_plots.iter_mut() {
            *p = kept[*p];
        }
        for o in plan.observations.iter_mut() {
            o.plot = kept[o.plot];
        }
        Ok(plan)
    }

    /// Marks as not a static candidate every plot nearer (by corridor distance from the pose,
    /// no reversal) to one of `anchors` than to `req.pose`, unless fewer than `req.p`
    /// candidates would remain.
    fn restrict_to_territory(&self, has_static: &mut [bool], req: &PlanRequest, anchors: &[Pose]) {
        if anchors.is_empty() {
            return;
        }
        let layout = self.field.layout();
        let near = |from: Pose| {
            let d = distances_from(layout, from);
            self.field
                .plot_cells()
                .iter()
                .map(|&c| d.min_over_headings(c).unwrap_or(usize::MAX))
                .collect::<Vec<_>>()
        };
        let mine = near(req.pose);
        let mut nearest_other = vec![usize::MAX; mine.len()];
        for &a in anchors.iter().filter(|a| layout.is_free(a.cell)) {
            for (n, d) in nearest_other.iter_mut().zip(near(a)) {
                *n = (*n).min(d);
            }
        }
        let outside: Vec<bool> = (0..mine.len())
            .map(|p| nearest_other[p] < mine[p])
            .collect();
        let left = (0..mine.len())
            .filter(|&p| !has_static[p] && !self.holdout[p] && !outside[p])
            .count();
        if left < req.p {
            return;
        }
        for (h, o) in has_static.iter_mut().zip(outside) {
            *h |= o;
        }
    }

    /// `pending` without holdout plots and plot indices the field does not have.
    fn known_pending(&self, pending: &[PathObservation]) -> Vec<PathObservation> {
        pending
            .iter()
            .filter(|o| o.plot < self.plot_count() && !self.holdout[o.plot])
            .copied()
            .collect()
    }

    /// Per plot: has a static reading, or is the static plot of a pending observation.
    fn static_or_pending(&self, pending: &[PathObservation]) -> Vec<bool> {
        let mut has_static = self.has_static.clone();
        for o in pending {
            if o.kind == MeasurementKind::Static {
                has_static[o.plot] = true;
            }
        }
        has_static
    }

    /// Plans the next batch from the robot's pose, within `budget` and the request's own time
    /// limit.
    pub fn plan(&self, req: &PlanRequest, budget: &WorkBudget) -> Result<Plan, SessionError> {
        self.plan_conditioned(req, &[], budget)
    }

    /// [`FieldSession::plan`] given the observations other robots' active plans will take
    /// (`pending`, DESIGN.md section 10): the GP is conditioned on them as hypothetical
    /// observations with the field's noise (sigma_s^2 or sigma_m^2, plus the nugget: posterior
    /// variances do not depend on the values, so this is exact), and their static plots are
    /// not candidates. Holdout and unknown plots among `pending` are ignored.
    pub fn plan_conditioned(
        &self,
        req: &PlanRequest,
        pending: &[PathObservation],
        budget: &WorkBudget,
    ) -> Result<Plan, SessionError> {
        self.plan_in_territory(req, pending, &[], budget)
    }

    /// [`FieldSession::plan_conditioned`] with static plots from the robot's territory
    /// ([`TeamConstraints::anchors`]).
    fn plan_in_territory(
        &self,
        req: &PlanRequest,
        pending: &[PathObservation],
        anchors: &[Pose],
        budget: &WorkBudget,
    ) -> Result<Plan, SessionError> {
        let gp = self.gp().ok_or(SessionError::NotFitted)?;
        let (static_var, mobile_var) = self.noise_variances();
        let pending = self.known_pending(pending);
        let conditioned = self.conditioned_gp(gp, &pending)?;
        let mut has_static = self.static_or_pending(&pending);
        self.restrict_to_territory(&mut has_static, req, anchors);
        let model = PlanModel {
            gp: conditioned.as_ref().unwrap_or(gp),
            plot_features: self.features.as_ref(),
            holdout: &self.holdout,
            has_static: &has_static,
            static_var,
            mobile_var,
        };
        Ok(plan_next_within(&self.field, &model, req, budget)?)
    }

    /// sigma_s^2 and sigma_m^2 of the field's default reading noise.
    /// Default variances of a static and a mobile reading of the modelled (first) trait.
    fn noise_variances(&self) -> (f64, f64) {
        let noise = self.config.trait_noise(0);
        (noise.static_std.powi(2), noise.mobile_std.powi(2))
    }

    /// `gp` with `pending` appended as observations with the field's noise of their kind
    /// (the GP adds the nugget); `None` when there is nothing to add. The values are the
    /// GP's prior mean, which leaves a data mean where it is (variances ignore them anyway).
    fn conditioned_gp(
        &self,
        gp: &ExactGp,
        pending: &[PathObservation],
    ) -> Result<Option<ExactGp>, SessionError> {
        if pending.is_empty() {
            return Ok(None);
        }
        let (static_var, mobile_var) = self.noise_variances();
        let plots: Vec<usize> = pending.iter().map(|o| o.plot).collect();
        let x = self.gather_features(&plots);
        let y = vec![gp.mean_value(); plots.len()];
        let v: Vec<f64> = pending
            .iter()
            .map(|o| match o.kind {
                MeasurementKind::Static => static_var,
                MeasurementKind::Mobile => mobile_var,
            })
            .collect();
        let mut conditioned = gp.clone();
        conditioned.append_observations(x.as_ref(), &y, &v)?;
        Ok(Some(conditioned))
    }

    /// Number of plots a static batch may be chosen from (non-holdout, no static reading yet).
    pub fn eligible_static_plots(&self) -> usize {
        (0..self.plot_count())
            .filter(|&p| !self.holdout[p] && !self.has_static[p])
            .count()
    }
}

/// The plan of `req` on a field with reserved segments blocked, or, when the blocked segments
/// leave no path through `req.p` static plots, of as many as can still be reached (fewer than
/// `req.p`: the caller says so); [`SessionError::CorridorsReserved`] when not even one can.
fn plan_reachable(
    sub: &crate::field::Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    budget: &WorkBudget,
) -> Result<Plan, SessionError> {
    let mut p = req.p;
    loop {
        let request = PlanRequest { p, ..req.clone() };
        match plan_next_within(sub, model, &request, budget) {
            Ok(plan) => return Ok(plan),
            Err(
                e @ (PlanError::NoPathFound { .. }
                | PlanError::NotEnoughPlots { .. }
                | PlanError::PoseNotFree { .. }),
            ) => {
                if p <= 1 || matches!(e, PlanError::PoseNotFree { .. }) {
                    return Err(SessionError::CorridorsReserved(format!(
                        "with the corridor segments other robots have reserved blocked: {e}"
                    )));
                }
                p -= 1;
            }
            Err(other) => return Err(SessionError::Plan(other)),
        }
    }
}
