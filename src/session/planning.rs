//! Planning on a session: the planner's view of the field's model ([`crate::plan::PlanModel`])
//! built from the session, alone or conditioned on the observations other robots' active plans
//! will take (DESIGN.md section 10).
//!
//! The planner is unchanged by robot teams: conditioning is a GP with the others' pending
//! observations appended as hypothetical observations (posterior variances do not depend on
//! the values, so this is exact), and their pending static plots are folded into the plots that
//! already have a static reading, which the planner never picks.

use std::collections::BTreeSet;

use faer::{Mat, MatRef};

use super::approximation::LocalModel;
use super::corridors::{Corridors, without_cells};
use super::{FieldSession, SessionError};
use crate::field::{Cell, Pose, distances_from};
use crate::fusion::MeasurementKind;
use crate::gp::{ExactGp, MultitaskGp};
use crate::plan::{
    Hypothetical, PathObservation, Plan, PlanError, PlanModel, PlanRequest, TraitGp, TraitModel,
    plan_next_within, score_observations_within,
};
use crate::work::WorkBudget;

/// What the other robots' active plans ask of a new plan (DESIGN.md section 10).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TeamConstraints {
    /// Their pending observations: the new plan is conditioned on them, and their static plots
    /// are not its candidates.
    pub pending: Vec<PathObservation>,
    /// The trait indices each entry of `pending` reads (its plan's `measures`), in the same
    /// order; an entry that is missing or empty reads every trait of the field.
    pub pending_traits: Vec<Vec<usize>>,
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
            let pending = self.known_pending(&team.pending, &team.pending_traits);
            return self.plan_in_territory(req, &pending, &team.anchors, budget);
        }
        let corridors = Corridors::of(&self.field);
        let segments = corridors.segments_of(&team.reserved);
        if segments.is_empty() {
            let pending = self.known_pending(&team.pending, &team.pending_traits);
            return self.plan_in_territory(req, &pending, &team.anchors, budget);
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
        let pending = self.known_pending(&team.pending, &team.pending_traits);
        let (has_static, local) = self.candidates(req, &pending, &team.anchors, budget)?;
        let traits = self.plan_traits(&local, req, &pending)?;
        let dims = self.features.ncols();
        let features = Mat::from_fn(kept.len(), dims, |i, d| self.features[(kept[i], d)]);
        let holdout: Vec<bool> = kept.iter().map(|&p| self.holdout[p]).collect();
        let has_static: Vec<bool> = kept.iter().map(|&p| has_static[p]).collect();
        let model = traits.model(features.as_ref(), &holdout, &has_static);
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

    /// `pending` without holdout plots and plot indices the field does not have, each with the
    /// traits it reads (`traits`, index-aligned; missing, empty: every trait; indices the field
    /// does not have are dropped).
    fn known_pending(&self, pending: &[PathObservation], traits: &[Vec<usize>]) -> Vec<Pending> {
        let every: Vec<usize> = (0..self.traits).collect();
        pending
            .iter()
            .enumerate()
            .filter(|(_, o)| o.plot < self.plot_count() && !self.holdout[o.plot])
            .map(|(i, &observation)| {
                let reads: Vec<usize> = match traits.get(i) {
                    Some(t) if !t.is_empty() => {
                        t.iter().copied().filter(|&t| t < self.traits).collect()
                    }
                    _ => every.clone(),
                };
                Pending {
                    observation,
                    traits: reads,
                }
            })
            .collect()
    }

    /// Per plot: has a static reading of every trait of `measures` (on a single-trait field: a
    /// static reading), or is the static plot of a pending observation.
    fn static_or_pending(&self, pending: &[Pending], measures: &[usize]) -> Vec<bool> {
        let mut has_static = if self.traits == 1 {
            self.has_static.clone()
        } else {
            (0..self.plot_count())
                .map(|p| {
                    measures.iter().all(|&t| {
                        self.plot_readings[p * self.traits + t]
                            .iter()
                            .any(|r| r.kind == MeasurementKind::Static)
                    })
                })
                .collect()
        };
        for o in pending.iter().map(|p| &p.observation) {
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
        let pending = self.known_pending(pending, &[]);
        self.plan_in_territory(req, &pending, &[], budget)
    }

    /// [`FieldSession::plan_conditioned`] with static plots from the robot's territory
    /// ([`TeamConstraints::anchors`]).
    fn plan_in_territory(
        &self,
        req: &PlanRequest,
        pending: &[Pending],
        anchors: &[Pose],
        budget: &WorkBudget,
    ) -> Result<Plan, SessionError> {
        let (has_static, local) = self.candidates(req, pending, anchors, budget)?;
        let traits = self.plan_traits(&local, req, pending)?;
        let model = traits.model(self.features.as_ref(), &self.holdout, &has_static);
        Ok(plan_next_within(&self.field, &model, req, budget)?)
    }

    /// The criterion's value (`req.criterion`, over the traits `req` measures) of a route's
    /// `observations` given the field's data - the score the planner gives the plan that
    /// takes them ([`crate::plan::score_observations`]). On an approximated field it is read
    /// on the local exact GP over the observations nearest the route's plots, as a plan there
    /// scores its paths; on an exact field it is exact. Holdout plots among `observations`
    /// measure nothing, as on a route.
    pub fn score_route(
        &self,
        req: &PlanRequest,
        observations: &[PathObservation],
        budget: &WorkBudget,
    ) -> Result<f64, SessionError> {
        if let Some(o) = observations.iter().find(|o| o.plot >= self.plot_count()) {
            return Err(SessionError::Plan(PlanError::InvalidRequest {
                reason: format!(
                    "plot {} observed, the field has {} plots",
                    o.plot,
                    self.plot_count()
                ),
            }));
        }
        let observations: Vec<PathObservation> = (observations.iter())
            .filter(|o| !self.holdout[o.plot])
            .copied()
            .collect();
        let local = if self.approx.is_empty() {
            LocalModel::default()
        } else {
            let mut plots: Vec<usize> = observations.iter().map(|o| o.plot).collect();
            plots.sort_unstable();
            plots.dedup();
            self.local_model(&plots, budget)?
        };
        let traits = self.plan_traits(&local, req, &[])?;
        let model = traits.model(self.features.as_ref(), &self.holdout, &self.has_static);
        Ok(score_observations_within(
            &model,
            &observations,
            req.criterion,
            budget,
        )?)
    }

    /// Per plot: not a static candidate of the plan (a static reading of every measured trait,
    /// a pending static plot, another robot's territory, outside the plan's window); and on an
    /// approximated field the window's local exact model (empty otherwise).
    fn candidates(
        &self,
        req: &PlanRequest,
        pending: &[Pending],
        anchors: &[Pose],
        budget: &WorkBudget,
    ) -> Result<(Vec<bool>, LocalModel), SessionError> {
        // The measured traits as plan_traits reads them (it rejects what is dropped here).
        let mut measures: Vec<usize> = match req.measures.is_empty() {
            true => (0..self.traits).collect(),
            false => (req.measures.iter().copied())
                .filter(|&t| t < self.traits)
                .collect(),
        };
        measures.sort_unstable();
        let mut has_static = self.static_or_pending(pending, &measures);
        self.restrict_to_territory(&mut has_static, req, anchors);
        let local = match self.restrict_to_window(&mut has_static, req) {
            Some(window) if !self.approx.is_empty() => self.local_model(&window, budget)?,
            _ => LocalModel::default(),
        };
        Ok((has_static, local))
    }

    /// The GPs a plan reads: the window's local ones on an approximated field, else the field's
    /// (per trait, and the multitask model's).
    fn plan_gps<'s>(&'s self, local: &'s LocalModel) -> (&'s [ExactGp], Option<&'s MultitaskGp>) {
        match local.gps.is_empty() {
            true => (&self.gps, self.mt.as_ref()),
            false => (&local.gps, local.mt.as_ref()),
        }
    }

    /// The model of a plan for the traits `req` measures (DESIGN.md section 11), conditioned on
    /// `pending` (each on the traits it reads): one trait of the independent model is
    /// that trait's GP, as on a single-trait field; several traits, or any of the multi-task
    /// model, are a [`TraitModel`] whose criterion is over the joint observations.
    fn plan_traits<'s>(
        &'s self,
        local: &'s LocalModel,
        req: &PlanRequest,
        pending: &[Pending],
    ) -> Result<PlanTraits<'s>, SessionError> {
        let (gps, mt) = self.plan_gps(local);
        if gps.is_empty() {
            return Err(SessionError::NotFitted);
        }
        let traits = self.trait_count();
        let invalid = |reason: String| SessionError::Plan(PlanError::InvalidRequest { reason });
        let mut measures = req.measures.clone();
        if measures.is_empty() {
            measures = (0..traits).collect();
        }
        if let Some(&t) = measures.iter().find(|&&t| t >= traits) {
            return Err(invalid(format!(
                "trait {t} measured, the field has {traits} traits"
            )));
        }
        let mut weighted: Vec<(usize, f64)> = match req.weights.len() {
            0 => measures.iter().map(|&t| (t, 1.0)).collect(),
            n if n == measures.len() => measures.iter().copied().zip(req.weights.clone()).collect(),
            n => {
                return Err(invalid(format!(
                    "{n} weights for {} measured traits",
                    measures.len()
                )));
            }
        };
        weighted.sort_by_key(|&(t, _)| t);
        if weighted.windows(2).any(|w| w[0].0 == w[1].0) {
            return Err(invalid("a trait is measured twice".into()));
        }
        let variances = |t: usize| {
            let noise = self.config.trait_noise(t);
            (noise.static_std.powi(2), noise.mobile_std.powi(2))
        };
        if let ([(t, _)], None) = (weighted.as_slice(), mt) {
            let gp = &gps[*t];
            let (static_var, mobile_var) = variances(*t);
            let reading_t: Vec<PathObservation> = pending
                .iter()
                .filter(|p| p.traits.contains(t))
                .map(|p| p.observation)
                .collect();
            let conditioned = self.conditioned_gp(gp, &reading_t, *t)?.map(Box::new);
            return Ok(PlanTraits::One {
                gp,
                conditioned,
                static_var,
                mobile_var,
            });
        }
        let gp = match mt {
            Some(mt) => TraitGp::Multitask(mt),
            None => TraitGp::Independent(gps),
        };
        let mut model = TraitModel {
            gp,
            measures: weighted.iter().map(|&(t, _)| t).collect(),
            weights: weighted.iter().map(|&(_, w)| w).collect(),
            static_var: Vec::with_capacity(weighted.len()),
            mobile_var: Vec::with_capacity(weighted.len()),
            pending: Vec::with_capacity(pending.len() * traits),
            cache: Default::default(),
        };
        for &(t, _) in &weighted {
            let (static_var, mobile_var) = variances(t);
            model.static_var.push(static_var);
            model.mobile_var.push(mobile_var);
        }
        for Pending {
            observation: o,
            traits,
        } in pending
        {
            let features: Vec<f64> = (0..self.features.ncols())
                .map(|d| self.features[(o.plot, d)])
                .collect();
            for &t in traits {
                let (static_var, mobile_var) = variances(t);
                model.pending.push(Hypothetical {
                    features: features.clone(),
                    trait_index: t,
                    noise_var: match o.kind {
                        MeasurementKind::Static => static_var,
                        MeasurementKind::Mobile => mobile_var,
                    },
                });
            }
        }
        Ok(PlanTraits::Several {
            first: &gps[model.measures[0]],
            model: Box::new(model),
        })
    }

    /// `gp` (trait `t`'s) with `pending` appended as observations with the trait's noise of
    /// their kind (the GP adds the nugget); `None` when there is nothing to add. The values are
    /// the GP's prior mean, which leaves a data mean where it is (variances ignore them anyway).
    fn conditioned_gp(
        &self,
        gp: &ExactGp,
        pending: &[PathObservation],
        t: usize,
    ) -> Result<Option<ExactGp>, SessionError> {
        if pending.is_empty() {
            return Ok(None);
        }
        let noise = self.config.trait_noise(t);
        let (static_var, mobile_var) = (noise.static_std.powi(2), noise.mobile_std.powi(2));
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

/// The model a plan reads for the traits it measures ([`FieldSession::plan_traits`]).
enum PlanTraits<'s> {
    /// One trait of the independent model: its GP (conditioned on the pending observations).
    One {
        gp: &'s ExactGp,
        conditioned: Option<Box<ExactGp>>,
        static_var: f64,
        mobile_var: f64,
    },
    /// Several traits, or the multi-task model (`first`: the first measured trait's GP, which
    /// the planner's single-trait checks read).
    Several {
        first: &'s ExactGp,
        model: Box<TraitModel<'s>>,
    },
}

impl PlanTraits<'_> {
    /// The planner's model over `plot_features` (one row per plot of the planned field).
    fn model<'m>(
        &'m self,
        plot_features: MatRef<'m, f64>,
        holdout: &'m [bool],
        has_static: &'m [bool],
    ) -> PlanModel<'m> {
        match self {
            PlanTraits::One {
                gp,
                conditioned,
                static_var,
                mobile_var,
                ..
            } => PlanModel {
                gp: conditioned.as_deref().unwrap_or(gp),
                plot_features,
                holdout,
                has_static,
                static_var: *static_var,
                mobile_var: *mobile_var,
                traits: None,
            },
            PlanTraits::Several { first, model } => PlanModel {
                gp: first,
                plot_features,
                holdout,
                has_static,
                static_var: model.static_var[0],
                mobile_var: model.mobile_var[0],
                traits: Some(model),
            },
        }
    }
}

/// Another robot's pending observation and the traits it reads.
struct Pending {
    observation: PathObservation,
    traits: Vec<usize>,
}
