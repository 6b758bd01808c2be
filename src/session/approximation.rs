//! Which GP a field's model is - exact, or the Vecchia approximation of large fields - and the
//! local exact model a plan on an approximated field reads (DESIGN.md section 12).
//!
//! - [`Approximation`] is the field's setting (`gp.approximation`). `auto`, the default, is exact
//!   while the largest trait's observations are at most [`AUTO_EXACT_MAX_OBSERVATIONS`] and the
//!   field has at most [`AUTO_EXACT_MAX_PLOTS`] plots, and the Vecchia GP beyond, for either
//!   model. The multitask model counts the largest trait's too, not all its observations: every
//!   multitask field of at most that many readings per trait (the simulations' among them) stays
//!   exact, as it was before the multitask approximation existed.
//! - On an approximated field every trait's GP is a [`VecchiaGp`] (fit, predict and the map read
//!   it), rebuilt after each accepted batch (its conditioning sets depend on the data); the
//!   multitask model's is a [`VecchiaMultitaskGp`] over every (plot, trait) observation (the
//!   per-trait [`VecchiaGp`]s are then its marginals).
//! - A plan on an approximated field picks its static batch among the [`PLAN_WINDOW_PLOTS`]
//!   eligible plots nearest the robot by corridor distance, and the planner reads one exact GP
//!   per trait conditioned on the observations nearest those plots (at most
//!   [`PLAN_WINDOW_OBSERVATIONS`]): the planner is the exact one, unchanged, and no step of it
//!   touches every plot or every observation. The multitask model's local GP is one exact
//!   [`MultitaskGp`] over the observations of any trait nearest those plots (at most
//!   [`PLAN_WINDOW_OBSERVATIONS`] in total). Robot teams condition that local GP as they do the
//!   field's. The window is a request's own too (`PlanRequest::window`, any field: a batch
//!   that keeps the robot near where it is), at most [`PLAN_WINDOW_PLOTS`] on an approximated
//!   field; [`FieldSession::score_route`] scores any route as a plan's (on an approximated
//!   field on the local GP around the route), which is how a plan's score is checked exactly.
//!
//! Owns the choice and the local model; the approximation's algebra is `gp::vecchia`'s.

use serde::{Deserialize, Serialize};

use super::{FieldSession, SessionError};
use crate::field::distances_from;
use crate::gp::vecchia::{VecchiaGp, VecchiaMultitaskGp, VecchiaOptions};
use crate::gp::{ExactGp, GpError, MultitaskGp};
use crate::plan::PlanRequest;
use crate::work::WorkBudget;

/// `auto` stays exact up to this many observations of one trait: an exact fit there takes about
/// a second on 2 cores (193 ms at n = 375, cubic in n).
pub const AUTO_EXACT_MAX_OBSERVATIONS: usize = 600;
/// `auto` stays exact on fields of at most this many plots (the largest field the server
/// accepted before the approximation).
pub const AUTO_EXACT_MAX_PLOTS: usize = 20_000;
/// A plan on an approximated field chooses its static plots among this many eligible plots
/// nearest the robot.
pub const PLAN_WINDOW_PLOTS: usize = 1_000;
/// The local exact GP of such a plan conditions on at most this many observations per trait
/// (in total for the multitask model).
pub const PLAN_WINDOW_OBSERVATIONS: usize = 1_000;
// One nearest observation per window plot always fits under the cap.
const _: () = assert!(PLAN_WINDOW_PLOTS <= PLAN_WINDOW_OBSERVATIONS);

/// Which GP answers for a field (`gp.approximation`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Approximation {
    /// Exact while the field is small enough, the Vecchia GP beyond (see the module doc).
    #[default]
    Auto,
    /// The exact GP, whatever the size.
    Exact,
    /// The Vecchia (nearest-neighbour) GP, whatever the size.
    Vecchia,
}

impl Approximation {
    pub(super) fn is_auto(&self) -> bool {
        *self == Approximation::Auto
    }

    /// The model `self` chooses for a field of `plots` plots whose largest trait has
    /// `observations` observations (either model: module doc): [`Approximation::Exact`] or
    /// [`Approximation::Vecchia`].
    pub fn resolve(self, plots: usize, observations: usize) -> Approximation {
        match self {
            Approximation::Auto
                if observations > AUTO_EXACT_MAX_OBSERVATIONS || plots > AUTO_EXACT_MAX_PLOTS =>
            {
                Approximation::Vecchia
            }
            Approximation::Auto => Approximation::Exact,
            other => other,
        }
    }
}

impl FieldSession {
    /// The model the field uses now: [`Approximation::Exact`] or [`Approximation::Vecchia`]
    /// (what the field's setting resolves to at its size).
    pub fn approximation_in_use(&self) -> Approximation {
        self.config.approximation_at(self.observation_count())
    }

    /// The multitask model's Vecchia GP over every (plot, trait) observation.
    pub(super) fn vecchia_multitask(
        &self,
        hyper: crate::gp::MultitaskHyperparameters,
        means: &[crate::gp::MeanSpec],
    ) -> Result<VecchiaMultitaskGp, SessionError> {
        let (x, traits, y, v) = self.task_observations();
        let obs = crate::gp::TaskObservations {
            x: x.as_ref(),
            traits: &traits,
            y: &y,
            noise_var: &v,
        };
        let budget = WorkBudget::unlimited();
        let gp = VecchiaMultitaskGp::new(hyper, VecchiaOptions::multitask(), means, obs, &budget)?;
        Ok(gp)
    }

    /// The Vecchia GP of trait `t` over `plots` (its observations, rows in that order).
    pub(super) fn vecchia_gp(
        &self,
        t: usize,
        plots: &[usize],
        hyper: crate::gp::Hyperparameters,
        mean: crate::gp::MeanSpec,
    ) -> Result<VecchiaGp, SessionError> {
        let (x, y, v) = self.observations_of(plots, t);
        Ok(VecchiaGp::new(
            hyper,
            VecchiaOptions::default(),
            mean,
            x.as_ref(),
            &y,
            &v,
            &WorkBudget::unlimited(),
        )?)
    }

    /// The plan's window, in plots: the request's (`req.window`), at most [`PLAN_WINDOW_PLOTS`]
    /// on an approximated field and that by default there; `None`: every eligible plot.
    pub(super) fn window_plots(&self, req: &PlanRequest) -> Option<usize> {
        match (self.approx.is_empty(), req.window) {
            (true, window) => window,
            (false, window) => Some(window.map_or(PLAN_WINDOW_PLOTS, |w| w.min(PLAN_WINDOW_PLOTS))),
        }
    }

    /// Marks as not a static candidate every plot outside the plan's window (the
    /// [`FieldSession::window_plots`] eligible plots nearest the pose by corridor distance)
    /// and returns the window; `None` without a window, or when the pose reaches no plot (the
    /// planner then says why).
    pub(super) fn restrict_to_window(
        &self,
        has_static: &mut [bool],
        req: &PlanRequest,
    ) -> Option<Vec<usize>> {
        let size = self.window_plots(req)?;
        let layout = self.field.layout();
        if !layout.is_free(req.pose.cell) {
            return None;
        }
        let d = distances_from(layout, req.pose);
        let mut eligible: Vec<(usize, usize)> = (self.field.plot_cells().iter().enumerate())
            .filter(|&(p, _)| !has_static[p] && !self.holdout[p])
            .filter_map(|(p, &c)| d.min_over_headings(c).map(|d| (d, p)))
            .collect();
        if eligible.is_empty() {
            return None;
        }
        if eligible.len() > size {
            // ties at the edge go to the lower plot index, so the window does not depend on
            // the selection's order
            eligible.select_nth_unstable(size - 1);
            eligible.truncate(size);
        }
        let mut window: Vec<usize> = eligible.into_iter().map(|(_, p)| p).collect();
        window.sort_unstable();
        let mut inside = vec![false; has_static.len()];
        for &p in &window {
            inside[p] = true;
        }
        for (h, inside) in has_static.iter_mut().zip(inside) {
            *h |= !inside;
        }
        Some(window)
    }

    /// The local exact model of a plan over the plots of `window`: one [`ExactGp`] per trait
    /// ([`FieldSession::local_gps`]; the multitask model's marginals), and the multitask model's
    /// one [`MultitaskGp`] over the observations of any trait nearest the window.
    pub(super) fn local_model(
        &self,
        window: &[usize],
        budget: &WorkBudget,
    ) -> Result<LocalModel, SessionError> {
        let gps = self.local_gps(window, budget)?;
        let Some(mt) = &self.mt_vecchia else {
            return Ok(LocalModel { gps, mt: None });
        };
        let points = self.gather_features(window);
        let rows = nearest_capped(mt.options().prediction_neighbours, |k| {
            mt.nearest_observations(points.as_ref(), k, budget)
        })?;
        Ok(LocalModel {
            gps,
            mt: Some(mt.local_gp(&rows)?),
        })
    }

    /// One exact GP per trait over the observations nearest the plots of `window` (each plot's
    /// `prediction_neighbours` nearest, halved while their union exceeds
    /// [`PLAN_WINDOW_OBSERVATIONS`]; one each is at most the window, no more than the cap), under
    /// the field's hyperparameters and mean.
    pub(super) fn local_gps(
        &self,
        window: &[usize],
        budget: &WorkBudget,
    ) -> Result<Vec<ExactGp>, SessionError> {
        let points = self.gather_features(window);
        let mut gps = Vec::with_capacity(self.approx.len());
        for (t, gp) in self.approx.iter().enumerate() {
            let rows = nearest_capped(gp.options().prediction_neighbours, |k| {
                gp.nearest_observations(points.as_ref(), k, budget)
            })?;
            let observed = self.observed_plots(t);
            let plots: Vec<usize> = rows.iter().map(|&r| observed[r]).collect();
            let (x, y, v) = self.observations_of(&plots, t);
            // The field's mean, not the local data's: the local GP is the field's, restricted.
            let mean = crate::gp::MeanSpec::Fixed(gp.mean_value());
            gps.push(ExactGp::new(
                gp.hyperparameters().clone(),
                mean,
                x.as_ref(),
                &y,
                &v,
            )?);
        }
        Ok(gps)
    }
}

/// The local exact model a plan on an approximated field reads (empty on an exact field).
#[derive(Default)]
pub(super) struct LocalModel {
    /// One per trait (the multitask model's marginals).
    pub gps: Vec<ExactGp>,
    /// The multitask model's.
    pub mt: Option<MultitaskGp>,
}

/// The union of the window plots' `k` nearest observations (`nearest(k)`), `k` halved while it
/// exceeds [`PLAN_WINDOW_OBSERVATIONS`] (one each is at most the window, no more than the cap).
fn nearest_capped(
    mut k: usize,
    nearest: impl Fn(usize) -> Result<Vec<usize>, GpError>,
) -> Result<Vec<usize>, SessionError> {
    let interrupted = |e| SessionError::from_gp_in(e, "building the plan's local model");
    loop {
        let rows = nearest(k).map_err(interrupted)?;
        if rows.len() <= PLAN_WINDOW_OBSERVATIONS || k <= 1 {
            return Ok(rows);
        }
        k /= 2;
    }
}
