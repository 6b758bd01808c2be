//! Path scores (DESIGN.md 5.4-5.5) over a region of plots.
//!
//! Sigma = posterior covariance of f (given D) among the region's plots, conditioned once on the
//! static observations of A* (sigma_s^2 + nugget each). A path's mobile observations y_t = f_t +
//! e_t carry sigma^2 = sigma_m^2 + nugget (repeats are separate observations), so
//!   entropy:            H(P_m | A*, D) = k/2 ln(2 pi e) + 1/2 logdet(Sigma_PP + sigma^2 I)
//!   mutual information: I(f; P_m | A*, D) = H(P_m | A*, D) - H(P_m | f) = 1/2 logdet(I + Sigma_PP / sigma^2)
//!   variance reduction: VR(P_m) = sum_{v in field} Var(f_v | A*, D) - Var(f_v | P_m, A*, D)
//! Entropy and MI are sums over observations of a term in the new Cholesky pivot d_t^2 (chain
//! rule): 1/2 (ln 2 pi e + ln d_t^2), resp. 1/2 (ln d_t^2 - ln sigma^2). VR is a sum too: with
//! g_t(v) = (Sigma(v, o_t) - sum_{s<t} L_ts g_s(v)) / L_tt (L the factor of the observations),
//! observation t lowers the field's summed variance by sum_v g_t(v)^2. For VR the scorer holds
//! Sigma over every plot of the field (holdout plots included, dense, so fields of at most
//! `gp::DENSE_SELECTION_MAX_POINTS` plots) and the g_t of the path's prefix (O(N t) per
//! observation on N plots). Owns no search.

use std::collections::HashMap;
use std::hash::{BuildHasherDefault, Hasher};

use faer::Mat;

use super::traits::{LN_2PI_E, UnitCovariance};
use super::{Criterion, PathObservation, PlanError, PlanModel, checkpoint};
use crate::field::{Cell, Field};
use crate::fusion::MeasurementKind;
use crate::gp::{
    ConditionalCovariance, DENSE_SELECTION_MAX_POINTS, IncrementalCholesky, gaussian_entropy,
};
use crate::work::WorkBudget;

/// Lazily filled cache of conditional covariances between units (see `traits.rs`).
enum Cache {
    /// m x m values (zero-allocated, so untouched pages cost nothing) and which are known.
    Dense {
        values: Vec<f64>,
        known: Vec<u64>,
    },
    Sparse(HashMap<u64, f64, BuildHasherDefault<PairHasher>>),
}

/// Multiplicative hash for packed (i, j) keys.
#[derive(Default)]
struct PairHasher(u64);

impl Hasher for PairHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for &b in bytes {
            self.0 = (self.0 ^ b as u64).wrapping_mul(0x100_0000_01b3);
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (v ^ (v >> 29)).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    }
}

/// Regions of up to this many units cache covariances in a dense matrix, larger ones in a hash
/// map.
const DENSE_CACHE_LIMIT: usize = 2048;

const PHASE: &str = "setting up the path covariance";

/// The conditional covariance of a region and the criterion that scores observations of it.
///
/// Sigma = the covariance of the region's units ([`UnitCovariance`]: one per plot, or one per
/// (plot, measured trait)) given D and the static observations of A* (sigma_s^2 each).
/// Off-diagonal entries are computed on first use and cached, so a search pays only for the
/// pairs it meets (the region of a large field would not fit a dense matrix). Observation lists
/// hold local plot ids; one plot observation appends K units to the factor (see
/// [`Scorer::factor_rows`]).
pub(crate) struct Scorer<'g> {
    /// Region plot ids (local id = position).
    pub plots: Vec<usize>,
    cov: UnitCovariance<'g>,
    cache: Cache,
    pub criterion: Criterion,
    /// Variance reduction: Sigma over every plot of the field (given D and A*), and g_t over
    /// the field (N entries each) of the observations in `vr_ids`, the longest prefix of the
    /// last observation list pushed onto.
    field_sigma: Option<Mat<f64>>,
    vr_rows: Vec<f64>,
    vr_ids: Vec<u32>,
}

impl<'g> Scorer<'g> {
    #[cfg(test)]
    /// Sigma over `plots` given D and the static observations of `statics`.
    pub fn build(
        model: &PlanModel<'g>,
        plots: Vec<usize>,
        statics: &[usize],
        criterion: Criterion,
    ) -> Result<Self, PlanError> {
        Self::build_within(model, plots, statics, criterion, &WorkBudget::unlimited())
    }

    /// [`Scorer::build`], checking `budget` between blocks of the region.
    pub fn build_within(
        model: &PlanModel<'g>,
        plots: Vec<usize>,
        statics: &[usize],
        criterion: Criterion,
        budget: &WorkBudget,
    ) -> Result<Self, PlanError> {
        checkpoint(budget, PHASE)?;
        let feats = model.plot_features;
        let rows =
            |ids: &[usize]| Mat::from_fn(ids.len(), feats.ncols(), |i, k| feats[(ids[i], k)]);
        let gp_err = |e| PlanError::from_gp(e, PHASE);
        let mut cov = UnitCovariance::new_within(model, &plots, statics.len(), PHASE, budget)?;
        checkpoint(budget, PHASE)?;
        cov.condition_on_plots_within(statics, budget)
            .map_err(gp_err)?;
        let field_sigma = if criterion == Criterion::VarianceReduction {
            if cov.per_plot() != 1 || model.traits.is_some() {
                return Err(PlanError::InvalidRequest {
                    reason: "criterion variance_reduction scores one trait".into(),
                });
            }
            let n = feats.nrows();
            if n > DENSE_SELECTION_MAX_POINTS {
                return Err(PlanError::InvalidRequest {
                    reason: format!(
                        "criterion variance_reduction takes fields of at most {DENSE_SELECTION_MAX_POINTS} plots, this one has {n}; use entropy or mutual_information"
                    ),
                });
            }
            let mut field =
                ConditionalCovariance::new_within(model.gp, feats, statics.len(), budget)
                    .map_err(gp_err)?;
            checkpoint(budget, PHASE)?;
            field
                .condition_on_points_within(rows(statics).as_ref(), model.static_var, budget)
                .map_err(gp_err)?;
            Some(field.matrix_within(budget).map_err(gp_err)?)
        } else {
            None
        };
        let m = plots.len() * cov.per_plot();
        let cache = if m <= DENSE_CACHE_LIMIT {
            Cache::Dense {
                values: vec![0.0; m * m],
                known: vec![0; (m * m).div_ceil(64)],
            }
        } else {
            Cache::Sparse(HashMap::default())
        };
        Ok(Scorer {
            plots,
            cov,
            cache,
            criterion,
            field_sigma,
            vr_rows: Vec::new(),
            vr_ids: Vec::new(),
        })
    }

    /// Local id of every plot (`OUT_OF_REGION` for plots outside the region).
    pub fn local_ids(&self, plot_count: usize) -> Vec<u32> {
        let mut local = vec![super::space::OUT_OF_REGION; plot_count];
        for (i, &p) in self.plots.iter().enumerate() {
            local[p] = i as u32;
        }
        local
    }

    /// Rows of the factor of `observations` plot observations (K per plot observation).
    #[inline]
    pub fn factor_rows(&self, observations: usize) -> usize {
        observations * self.cov.per_plot()
    }

    /// Conditional covariance between two units.
    #[inline]
    pub(super) fn cov(&mut self, i: usize, j: usize) -> f64 {
        if i == j {
            return self.cov.variance(i);
        }
        let m = self.plots.len() * self.cov.per_plot();
        let (lo, hi) = if i < j { (i, j) } else { (j, i) };
        let at = lo * m + hi;
        match &self.cache {
            Cache::Dense { values, known } if known[at / 64] >> (at % 64) & 1 == 1 => {
                return values[at];
            }
            Cache::Sparse(c) => {
                if let Some(&v) = c.get(&((lo as u64) << 32 | hi as u64)) {
                    return v;
                }
            }
            Cache::Dense { .. } => {}
        }
        let v = self.cov.entry(lo, hi);
        match &mut self.cache {
            Cache::Dense { values, known } => {
                values[at] = v;
                known[at / 64] |= 1 << (at % 64);
            }
            Cache::Sparse(c) => {
                c.insert((lo as u64) << 32 | hi as u64, v);
            }
        }
        v
    }

    /// Variance reduction of the last observation of `obs` (factor `chol`) over the field:
    /// brings the stored g rows up to `obs` (recomputing from the first observation that
    /// differs from the stored prefix) and returns sum_v g_t(v)^2.
    fn vr_gain(&mut self, chol: &IncrementalCholesky, obs: &[u32]) -> Result<f64, PlanError> {
        let Some(sigma) = self.field_sigma.as_ref() else {
            return Err(PlanError::Internal(
                "variance reduction without the field's covariance".into(),
            ));
        };
        let m = sigma.nrows();
        let t = obs.len() - 1;
        let common = self
            .vr_ids
            .iter()
            .zip(&obs[..t])
            .take_while(|(a, b)| a == b)
            .count();
        self.vr_ids.truncate(common);
        self.vr_rows.truncate(common * m);
        let mut last = 0.0;
        for (k, &o) in obs.iter().enumerate().skip(common) {
            let row = chol.row(k);
            let col = sigma.col(self.plots[o as usize]);
            let mut sumsq = 0.0;
            for r in 0..m {
                let mut v = col[r];
                for (s, l) in row[..k].iter().enumerate() {
                    v -= l * self.vr_rows[s * m + r];
                }
                v /= row[k];
                sumsq += v * v;
                self.vr_rows.push(v);
            }
            self.vr_ids.push(o);
            last = sumsq;
        }
        if !last.is_finite() {
            return Err(PlanError::Internal("non-finite variance reduction".into()));
        }
        Ok(last)
    }

    /// Appends a mobile observation of local id `i` after the observations `obs` (whose factor is
    /// `chol`, [`Scorer::factor_rows`] rows): one unit per measured trait, in order; returns
    /// their weighted score terms. `cross` is scratch space.
    pub fn push(
        &mut self,
        chol: &mut IncrementalCholesky,
        obs: &mut Vec<u32>,
        i: u32,
        cross: &mut Vec<f64>,
    ) -> Result<f64, PlanError> {
        let k = self.cov.per_plot();
        let mut total = 0.0;
        for a in 0..k {
            let u = i as usize * k + a;
            cross.clear();
            for &j in obs.iter() {
                for b in 0..k {
                    let c = self.cov(u, j as usize * k + b);
                    cross.push(c);
                }
            }
            for b in 0..a {
                let c = self.cov(u, i as usize * k + b);
                cross.push(c);
            }
            let noise = self.cov.mobile_noise(a);
            let ln_pivot2 = chol.push(cross, self.cov.variance(u) + noise)?;
            if a + 1 == k {
                obs.push(i);
            }
            // The score term of the observation (see the module doc).
            let term = match self.criterion {
                Criterion::VarianceReduction => self.vr_gain(chol, obs)?,
                criterion => information_term(criterion, ln_pivot2, noise),
            };
            total += self.cov.weight(a) * term;
        }
        Ok(total)
    }

    /// The score of a list of mobile observations (local ids) computed from scratch with a dense
    /// factorisation: the reference the incremental scores are checked against.
    pub fn score_from_scratch(&mut self, obs: &[u32]) -> Result<f64, PlanError> {
        let per_plot = self.cov.per_plot();
        // The units of the observations, in order.
        let units: Vec<usize> = obs
            .iter()
            .flat_map(|&o| (0..per_plot).map(move |a| o as usize * per_plot + a))
            .collect();
        let k = units.len();
        if k == 0 {
            return Ok(0.0);
        }
        let noise = |a: usize, cov: &UnitCovariance| cov.mobile_noise(units[a] % per_plot);
        let mut c = Mat::<f64>::zeros(k, k);
        for a in 0..k {
            for b in 0..=a {
                let v =
                    self.cov(units[a], units[b]) + if a == b { noise(a, &self.cov) } else { 0.0 };
                c[(a, b)] = v;
                c[(b, a)] = v;
            }
        }
        if per_plot > 1 || !self.cov.unit_weights() {
            // The weighted chain rule in path order (see `traits.rs`).
            let mut chol = IncrementalCholesky::with_capacity(k);
            let mut total = 0.0;
            for a in 0..k {
                let cross: Vec<f64> = (0..a).map(|b| c[(a, b)]).collect();
                let ln_pivot2 = chol.push(&cross, c[(a, a)])?;
                let term = information_term(self.criterion, ln_pivot2, noise(a, &self.cov));
                total += self.cov.weight(units[a] % per_plot) * term;
            }
            return Ok(total);
        }
        let noise = self.cov.mobile_noise(0);
        if let Some(sigma) = self.field_sigma.as_ref() {
            // sum_v k_v^T C^-1 k_v, k_v = Sigma(v, P_m) over the field, through a dense factor
            // of C.
            let mut chol = IncrementalCholesky::with_capacity(k);
            for a in 0..k {
                let cross: Vec<f64> = (0..a).map(|b| c[(a, b)]).collect();
                chol.push(&cross, c[(a, a)])?;
            }
            let mut total = 0.0;
            for v in 0..sigma.nrows() {
                let kv: Vec<f64> = obs
                    .iter()
                    .map(|&o| sigma[(v, self.plots[o as usize])])
                    .collect();
                total += chol.solve_lower(&kv).iter().map(|z| z * z).sum::<f64>();
            }
            return Ok(total);
        }
        let h = gaussian_entropy(c.as_ref())?;
        Ok(if self.criterion == Criterion::MutualInformation {
            // H(y) - H(y | f), H(y | f) = k/2 ln(2 pi e sigma^2).
            h - 0.5 * k as f64 * (LN_2PI_E + noise.ln())
        } else {
            h
        })
    }
}

/// The entropy or mutual-information term of one observation whose new Cholesky pivot is
/// exp(`ln_pivot2`), with noise variance `noise` (see the module doc); variance reduction
/// scores entropy here (its terms come from `Scorer::vr_gain`).
fn information_term(criterion: Criterion, ln_pivot2: f64, noise: f64) -> f64 {
    match criterion {
        Criterion::MutualInformation => 0.5 * (ln_pivot2 - noise.ln()),
        Criterion::Entropy | Criterion::VarianceReduction => 0.5 * (LN_2PI_E + ln_pivot2),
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
    score_observations_within(model, observations, criterion, &WorkBudget::unlimited())
}

/// [`score_observations`], checking `budget` while the covariance is set up.
pub fn score_observations_within(
    model: &PlanModel<'_>,
    observations: &[PathObservation],
    criterion: Criterion,
    budget: &WorkBudget,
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
    let mut scorer = Scorer::build_within(model, region.clone(), &statics, criterion, budget)?;
    checkpoint(budget, "scoring the path")?;
    let ids: Vec<u32> = mobile
        .iter()
        .map(|p| region.binary_search(p).expect("in region") as u32)
        .collect();
    scorer.score_from_scratch(&ids)
}
