//! Path scores (DESIGN.md 5.4-5.5) over a region of plots.
//!
//! Sigma = posterior covariance of f (given D) among the region's plots, conditioned once on the
//! static observations of A* (sigma_s^2 + nugget each). A path's mobile observations y_t = f_t +
//! e_t carry sigma^2 = sigma_m^2 + nugget (repeats are separate observations), so
//!   entropy:            H(P_m | A*, D) = k/2 ln(2 pi e) + 1/2 logdet(Sigma_PP + sigma^2 I)
//!   mutual information: I(f; P_m | A*, D) = H(P_m | A*, D) - H(P_m | f) = 1/2 logdet(I + Sigma_PP / sigma^2)
//! Both are sums over observations of a term in the new Cholesky pivot d_t^2 (chain rule):
//! 1/2 (ln 2 pi e + ln d_t^2), resp. 1/2 (ln d_t^2 - ln sigma^2). Owns no search.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use faer::Mat;

use super::{Criterion, PathObservation, PlanError, PlanModel};
use crate::field::{Cell, Field};
use crate::fusion::MeasurementKind;
use crate::gp::{GpError, IncrementalCholesky, gaussian_entropy};

/// ln(2 pi e).
const LN_2PI_E: f64 = 2.837_877_066_409_345_3;

/// The conditional covariance of a region and the criterion that scores observations of it.
pub(crate) struct Scorer {
    /// Region plot ids (local id = position).
    pub plots: Vec<usize>,
    cov: Mat<f64>,
    /// sigma^2 of one mobile observation (sigma_m^2 + nugget + the GP's jitter).
    pub noise: f64,
    pub criterion: Criterion,
}

impl Scorer {
    /// Sigma over `plots` given D and the static observations of `statics`.
    pub fn build(
        model: &PlanModel<'_>,
        plots: Vec<usize>,
        statics: &[usize],
        criterion: Criterion,
    ) -> Result<Self, PlanError> {
        let gp = model.gp;
        let extra = gp.hyperparameters().nugget + gp.jitter();
        let noise = model.mobile_var + extra;
        let m = plots.len();
        let a = statics.len();
        let feats = model.plot_features;
        let all: Vec<usize> = plots.iter().chain(statics).copied().collect();
        let x = Mat::from_fn(all.len(), feats.ncols(), |i, j| feats[(all[i], j)]);
        let full = gp.posterior_covariance(x.as_ref())?;
        let mut cov = Mat::from_fn(m, m, |i, j| full[(i, j)]);
        if a > 0 {
            // Sigma_RR - W^T W with W = L_A^-1 Sigma_AR, L_A L_A^T = Sigma_AA + (sigma_s^2 + nugget) I.
            let mut chol = IncrementalCholesky::with_capacity(a);
            for s in 0..a {
                let cross: Vec<f64> = (0..s).map(|t| full[(m + s, m + t)]).collect();
                chol.push(&cross, full[(m + s, m + s)] + model.static_var + extra)?;
            }
            let mut w = Mat::<f64>::zeros(a, m);
            for j in 0..m {
                let col: Vec<f64> = (0..a).map(|s| full[(m + s, j)]).collect();
                let z = chol.solve_lower(&col);
                for s in 0..a {
                    w[(s, j)] = z[s];
                }
            }
            for j in 0..m {
                for i in 0..=j {
                    let mut dot = 0.0;
                    for s in 0..a {
                        dot += w[(s, i)] * w[(s, j)];
                    }
                    let v = cov[(i, j)] - dot;
                    cov[(i, j)] = v;
                    cov[(j, i)] = v;
                }
                cov[(j, j)] = cov[(j, j)].max(0.0);
            }
        }
        for j in 0..m {
            for i in 0..m {
                if !cov[(i, j)].is_finite() {
                    return Err(GpError::NonFinite {
                        what: "planning covariance".into(),
                    }
                    .into());
                }
            }
        }
        Ok(Scorer {
            plots,
            cov,
            noise,
            criterion,
        })
    }

    pub fn len(&self) -> usize {
        self.plots.len()
    }

    /// Local id of every plot (`OUT_OF_REGION` for plots outside the region).
    pub fn local_ids(&self, plot_count: usize) -> Vec<u32> {
        let mut local = vec![super::space::OUT_OF_REGION; plot_count];
        for (i, &p) in self.plots.iter().enumerate() {
            local[p] = i as u32;
        }
        local
    }

    /// Conditional covariance between two local ids.
    #[inline]
    pub fn cov(&self, i: u32, j: u32) -> f64 {
        self.cov[(i as usize, j as usize)]
    }

    /// Score term of one observation whose Cholesky pivot squared is exp(`ln_pivot2`).
    #[inline]
    pub fn gain(&self, ln_pivot2: f64) -> f64 {
        match self.criterion {
            Criterion::Entropy => 0.5 * (LN_2PI_E + ln_pivot2),
            Criterion::MutualInformation => 0.5 * (ln_pivot2 - self.noise.ln()),
        }
    }

    /// Appends a mobile observation of local id `i` after the observations `obs` (whose factor is
    /// `chol`); returns its score term. `cross` is scratch space.
    pub fn push(
        &self,
        chol: &mut IncrementalCholesky,
        obs: &mut Vec<u32>,
        i: u32,
        cross: &mut Vec<f64>,
    ) -> Result<f64, PlanError> {
        cross.clear();
        cross.extend(obs.iter().map(|&j| self.cov(i, j)));
        let ln_pivot2 = chol.push(cross, self.cov(i, i) + self.noise)?;
        obs.push(i);
        Ok(self.gain(ln_pivot2))
    }

    /// The score of a list of mobile observations (local ids) computed from scratch with a dense
    /// factorisation: the reference the incremental scores are checked against.
    pub fn score_from_scratch(&self, obs: &[u32]) -> Result<f64, PlanError> {
        let k = obs.len();
        if k == 0 {
            return Ok(0.0);
        }
        let c = Mat::from_fn(k, k, |a, b| {
            self.cov(obs[a], obs[b]) + if a == b { self.noise } else { 0.0 }
        });
        let h = gaussian_entropy(c.as_ref())?;
        Ok(match self.criterion {
            Criterion::Entropy => h,
            // H(y) - H(y | f), H(y | f) = k/2 ln(2 pi e sigma^2).
            Criterion::MutualInformation => h - 0.5 * k as f64 * (LN_2PI_E + self.noise.ln()),
        })
    }

    /// bound[k] = sum of the k largest single-observation upper bounds, for k = 0..=max_obs.
    /// The j-th observation of plot i adds at most the gain of v_i(j) + sigma^2, with v_i(j) the
    /// variance of f_i after j - 1 observations of i alone (conditioning on more only lowers it:
    /// subadditivity of entropy). Negative terms are dropped, so bound[k] bounds any <= k terms.
    pub fn bound_table(&self, max_obs: usize) -> Vec<f64> {
        #[derive(PartialEq)]
        struct Item(f64, usize, usize);
        impl Eq for Item {}
        impl PartialOrd for Item {
            fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
                Some(self.cmp(o))
            }
        }
        impl Ord for Item {
            fn cmp(&self, o: &Self) -> Ordering {
                self.0.total_cmp(&o.0)
            }
        }
        let term = |i: usize, j: usize| {
            let v = self.cov[(i, i)].max(0.0);
            let vj = if v == 0.0 {
                0.0
            } else {
                1.0 / (1.0 / v + (j - 1) as f64 / self.noise)
            };
            self.gain((vj + self.noise).ln()).max(0.0)
        };
        let mut heap: BinaryHeap<Item> = (0..self.len()).map(|i| Item(term(i, 1), i, 1)).collect();
        let mut table = Vec::with_capacity(max_obs + 1);
        table.push(0.0);
        let mut sum = 0.0;
        for _ in 0..max_obs {
            let Some(Item(v, i, j)) = heap.pop() else {
                table.push(sum);
                continue;
            };
            sum += v;
            table.push(sum);
            heap.push(Item(term(i, j + 1), i, j + 1));
        }
        // A small relative margin so round-off in the incremental sums never prunes a tie.
        table.iter().map(|s| s + 1e-9 * (1.0 + s.abs())).collect()
    }
}

/// The measurements along a cell path (DESIGN.md 5.4): every cell entered after the start cell
/// measures its plot once per entry; the first entry into a waypoint is static, every other entry
/// mobile; holdout plots and plot-less cells measure nothing.
pub fn observations_along(
    field: &Field,
    holdout: &[bool],
    path: &[Cell],
    waypoints: &[usize],
) -> Vec<PathObservation> {
    let mut visited = vec![false; waypoints.len()];
    let mut out = Vec::new();
    for &cell in path.iter().skip(1) {
        let Some(plot) = field.plot_at(cell) else {
            continue;
        };
        if holdout[plot] {
            continue;
        }
        let kind = match waypoints.iter().position(|&w| w == plot) {
            Some(i) if !visited[i] => {
                visited[i] = true;
                MeasurementKind::Static
            }
            _ => MeasurementKind::Mobile,
        };
        out.push(PathObservation { plot, kind });
    }
    out
}

/// The criterion's value of a plan's mobile observations given D and its static ones (each
/// static plot conditioned on once, however often it is entered). 0 with no mobile observation.
pub fn score_observations(
    model: &PlanModel<'_>,
    observations: &[PathObservation],
    criterion: Criterion,
) -> Result<f64, PlanError> {
    let mut statics: Vec<usize> = observations
        .iter()
        .filter(|o| o.kind == MeasurementKind::Static)
        .map(|o| o.plot)
        .collect();
    statics.sort_unstable();
    statics.dedup();
    let mobile: Vec<usize> = observations
        .iter()
        .filter(|o| o.kind == MeasurementKind::Mobile)
        .map(|o| o.plot)
        .collect();
    if mobile.is_empty() {
        return Ok(0.0);
    }
    let mut region = mobile.clone();
    region.sort_unstable();
    region.dedup();
    let scorer = Scorer::build(model, region.clone(), &statics, criterion)?;
    let ids: Vec<u32> = mobile
        .iter()
        .map(|p| region.binary_search(p).expect("in region") as u32)
        .collect();
    scorer.score_from_scratch(&ids)
}
