//! Up-front estimates of the working memory a session operation needs, so a request can be
//! refused before anything is allocated (`--max-request-bytes` in the server).
//!
//! Each estimate is an upper bound from sizes alone (observations n, plots, cells, p, distance),
//! computed with saturating arithmetic; nothing here allocates or touches the GP.

use super::{Approximation, FieldSession, GpModelKind};
use crate::gp::vecchia::{MAX_NEIGHBOURS, VecchiaOptions};
use crate::plan::{PlanRequest, Strategy};

impl FieldSession {
    /// Estimated peak working memory of [`FieldSession::fit`] in bytes: the covariance, its
    /// factor and its inverse (n x n each) plus one scratch matrix.
    pub fn fit_bytes(&self) -> u64 {
        self.fit_bytes_of(GpModelKind::Independent)
    }

    /// [`FieldSession::fit_bytes`] of a fit of `model` ([`FieldSession::fit_model`]): n is
    /// [`FieldSession::fit_observations`].
    pub fn fit_bytes_of(&self, model: GpModelKind) -> u64 {
        let n = self.fit_observations(model) as u64;
        if self.approximation_in_use() == Approximation::Vecchia {
            // The Vecchia fit (either model): every observation's conditioning set (m indices), its inputs
            // (raw and scaled) and targets, the restarts' copies of the sets, and one block's
            // scratch per core (the factor and the gradient's d + 2 derivative blocks, m x m).
            let m = VecchiaOptions::default().neighbours as u64 + 1;
            let d = self.features.ncols() as u64;
            let cores = std::thread::available_parallelism().map_or(1, |c| c.get()) as u64;
            let per_observation = 8 * (2 * m + 2 * d + 8);
            let scratch = 8 * cores * (d + 4) * m * m;
            return n.saturating_mul(per_observation).saturating_add(scratch);
        }
        n.saturating_mul(n).saturating_mul(4 * 8)
    }

    /// The n of a fit of `model`: the largest trait's observations for the independent model
    /// (its traits are fitted one after another), every (plot, trait) observation for the
    /// multi-task one.
    pub fn fit_observations(&self, model: GpModelKind) -> usize {
        match model {
            GpModelKind::Independent => self.observation_count(),
            GpModelKind::Multitask => self.fused.iter().filter(|f| f.is_some()).count(),
        }
    }

    /// Estimated peak working memory of [`FieldSession::plan`] in bytes, before any of it is
    /// allocated: the greedy selection's whitened candidates (n x eligible), one exact distance
    /// table per waypoint and the start (4 headings x cells x u32), and the path covariance of
    /// the region (at most every plot: n x plots, twice, plus the dense cache); naive plans:
    /// the covariance of `distance` observations.
    pub fn plan_bytes(&self, req: &PlanRequest) -> u64 {
        // K measured traits: every plot is K units (one GP's n, or the multi-task GP's).
        let k = match req.measures.len() {
            0 => self.trait_count(),
            m => m.min(self.trait_count()),
        } as u64;
        let (n, eligible) = self.plan_sizes(req);
        let plots = self.plot_count() as u64;
        let cells = (self.field.layout().height() as u64) * (self.field.layout().width() as u64);
        let p = req.p as u64;
        let greedy = 8 * n.saturating_mul(eligible).saturating_mul(k);
        let region = plots.saturating_mul(k);
        let covariance = 16 * (n + p * k).saturating_mul(region) + 8 * region.min(2048).pow(2);
        let tables = (p + 1).saturating_mul(cells).saturating_mul(16);
        match req.strategy {
            Strategy::NaiveStatic | Strategy::NaiveMobile => {
                // Beyond the field's own bound the planner refuses the distance unplanned.
                let most =
                    self.field.layout().free_count() * crate::plan::NAIVE_DISTANCE_PER_FREE_CELL;
                let k = req
                    .distance
                    .unwrap_or(crate::plan::DEFAULT_NAIVE_DISTANCE)
                    .min(most) as u64;
                let naive = 8 * k.saturating_mul(k) + 16 * (n + k).saturating_mul(k);
                // Without a distance the max-entropy batch's c_min is computed first.
                if req.distance.is_none() {
                    naive.saturating_add(greedy).saturating_add(tables)
                } else {
                    naive
                }
            }
            _ => greedy.saturating_add(tables).saturating_add(covariance),
        }
    }

    /// [`FieldSession::plan_bytes`] of a plan conditioned on `pending` other robots'
    /// observations ([`FieldSession::plan_conditioned`]): plus the conditioned copy of the GP
    /// (its factor with the half again an append may reserve, and its inputs), and the greedy
    /// candidates' extra rows.
    pub fn plan_bytes_conditioned(&self, req: &PlanRequest, pending: usize) -> u64 {
        if pending == 0 {
            return self.plan_bytes(req);
        }
        let (n, eligible) = self.plan_sizes(req);
        let m = n.saturating_add(pending as u64);
        let cap = m.saturating_add(m / 2);
        let dims = self.features.ncols() as u64;
        let copy = 8 * cap
            .saturating_mul(cap)
            .saturating_add(cap.saturating_mul(2 * dims + 4));
        let greedy = 8 * (pending as u64).saturating_mul(eligible);
        self.plan_bytes(req)
            .saturating_add(copy)
            .saturating_add(greedy)
    }

    /// Estimated peak working memory of predicting `plots` plots, in bytes.
    pub fn predict_bytes(&self, plots: usize) -> u64 {
        let n = match &self.mt {
            Some(mt) => mt.len(),
            // The Vecchia prediction's working set (either model) is a few conditioning blocks,
            // not n rows.
            None if !self.approx.is_empty() => MAX_NEIGHBOURS,
            None => self.first_gp_len(),
        } as u64;
        let m = plots as u64;
        let d = self.features.ncols() as u64;
        8 * n.saturating_mul(512) + 8 * m.saturating_mul(d + 2)
    }

    /// Rough floating-point operations of the posterior at `queries` (plot, trait) pairs once
    /// the GP holds `observations` (after any catch-up), under the model the field uses at
    /// that size: exact, n^2 + 10 n a query (its cross covariance and triangular solve); on the
    /// Vecchia GP, one Cholesky of a tile's shared set per tile of at most `tile_queries`
    /// queries and the set's solves for each query, whatever n.
    pub fn predict_flops(&self, queries: usize, observations: usize) -> f64 {
        let (q, n) = (queries as f64, observations as f64);
        if self.config.approximation_at(observations) != Approximation::Vecchia {
            return q * (n * n + 10.0 * n);
        }
        let multitask =
            (self.config.gp.as_ref()).is_some_and(|g| g.model == GpModelKind::Multitask);
        let options = if multitask {
            VecchiaOptions::multitask()
        } else {
            VecchiaOptions::default()
        };
        let set = (options.tile_neighbours.min(observations.max(1))) as f64;
        let tiles = queries.div_ceil(options.tile_queries) as f64;
        tiles * set * set * set / 3.0 + q * 3.0 * set * set
    }

    /// The n and the eligible static plots a plan's greedy selection works with: the GP's
    /// observations (the largest trait's, or the multi-task GP's) and every eligible plot, at
    /// most the plan's window; on an approximated field the window's local GP
    /// ([`super::PLAN_WINDOW_OBSERVATIONS`]) at most.
    fn plan_sizes(&self, req: &PlanRequest) -> (u64, u64) {
        let eligible =
            (self.eligible_static_plots()).min(self.window_plots(req).unwrap_or(usize::MAX));
        let (n, eligible) = match &self.mt {
            Some(mt) => (mt.len(), eligible),
            None if !self.approx.is_empty() => {
                let n = self.approx.iter().map(|gp| gp.len()).max().unwrap_or(0);
                (n.min(super::PLAN_WINDOW_OBSERVATIONS), eligible)
            }
            None => (
                self.gps.iter().map(|gp| gp.len()).max().unwrap_or(0),
                eligible,
            ),
        };
        (n as u64, eligible as u64)
    }
}
