//! [`VecchiaConditional`]: the posterior variance of f at a fixed set of candidates under the
//! nearest-neighbour (NNGP) rule, given the data and a growing list of hypothetical
//! observations (each with its own noise variance plus the nugget) - what greedy selection asks
//! of [`ConditionalCovariance`](crate::gp::ConditionalCovariance), made local. Its sets are each
//! candidate's own, smaller than the prediction tiles' (`predict.rs`), so that a hypothetical
//! reaches few candidates; given the data only, its variances are at least the tiles'.
//!
//! Every candidate starts from its `prediction_neighbours` (k) nearest observations. A new
//! hypothetical joins the set of every candidate it is nearer to than the set's k-th entry,
//! without pushing anything out (conditioning on more never raises a variance) until the set
//! holds 2k points; from then on it replaces the farthest. Those candidates are found with a
//! radius search over the candidates (the radius bounds every set's k-th distance), and only
//! their variances are recomputed, O(m^3) each. With `prediction_neighbours` >= n + the number
//! of hypotheticals it is the exact conditional variance.

use faer::MatRef;

use super::VecchiaGp;
use super::likelihood::Block;
use super::tree::{KdTree, Nearest};
use crate::gp::{GpError, check_noise};
use crate::work::WorkBudget;

/// Candidates between two budget checks.
const CHECK_EVERY: usize = 256;

/// Conditional variances of a candidate set over a [`VecchiaGp`] (see the module doc).
#[derive(Clone, Debug)]
pub struct VecchiaConditional<'a> {
    gp: &'a VecchiaGp,
    /// Scaled candidates, row-major.
    embedded: Vec<f64>,
    /// Over `embedded`, for the candidates a hypothetical reaches.
    tree: KdTree,
    /// Scaled observations, then scaled hypotheticals (ids n.. ), row-major.
    points: Vec<f64>,
    /// Noise variance (without the nugget) of every entry of `points`.
    noise: Vec<f64>,
    /// Per candidate: its neighbours as (squared distance, point id), nearest first.
    neighbours: Vec<Vec<(f64, usize)>>,
    /// An upper bound of every candidate's largest neighbour distance (infinite while some
    /// candidate has fewer than `prediction_neighbours`).
    radius2: f64,
    variances: Vec<f64>,
    conditioned: usize,
}

impl<'a> VecchiaConditional<'a> {
    /// Prepares the candidates (rows of `candidates`) given the data only, checking `budget`
    /// every few hundred candidates.
    pub fn new(
        gp: &'a VecchiaGp,
        candidates: MatRef<'_, f64>,
        budget: &WorkBudget,
    ) -> Result<Self, GpError> {
        let d = gp.dim();
        super::check_points("candidate points", candidates, d)?;
        let m = candidates.nrows();
        let embedded = gp.kernel.scaled_rows(candidates);
        let k = gp.options.prediction_neighbours;
        let mut neighbours = Vec::with_capacity(m);
        let mut radius2: f64 = 0.0;
        for c in 0..m {
            if c % CHECK_EVERY == 0 {
                budget.check()?;
            }
            let q = &embedded[c * d..(c + 1) * d];
            let mut near = Nearest::new(k);
            gp.tree.search(q, usize::MAX, &mut near);
            let list = near.into_pairs();
            radius2 = radius2.max(outer_radius2(&list, k));
            neighbours.push(list);
        }
        let mut cov = Self {
            gp,
            tree: KdTree::new(&embedded, d, &vec![0; m]),
            embedded,
            points: gp.x_scaled.clone(),
            noise: gp.noise_var.clone(),
            neighbours,
            radius2: if m == 0 { 0.0 } else { radius2 },
            variances: vec![0.0; m],
            conditioned: 0,
        };
        let mut block = Block::default();
        for c in 0..m {
            if c % CHECK_EVERY == 0 {
                budget.check()?;
            }
            cov.variances[c] = cov.variance_of(c, &cov.neighbours[c], (&[], 0.0), &mut block)?;
        }
        Ok(cov)
    }

    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.neighbours.len()
    }

    /// True when there is no candidate.
    pub fn is_empty(&self) -> bool {
        self.neighbours.is_empty()
    }

    /// Number of hypothetical observations conditioned on so far.
    pub fn conditioned(&self) -> usize {
        self.conditioned
    }

    /// The conditional variance of every candidate.
    pub fn variances(&self) -> &[f64] {
        &self.variances
    }

    /// Conditions on one hypothetical observation at the raw point `x_new` with noise variance
    /// `noise_var` (the nugget is added); returns the candidates whose variance changed.
    pub fn condition(&mut self, x_new: &[f64], noise_var: f64) -> Result<Vec<usize>, GpError> {
        let d = self.gp.dim();
        if x_new.len() != d {
            return Err(GpError::Dimension {
                what: "hypothetical point features".into(),
                expected: d,
                got: x_new.len(),
            });
        }
        crate::gp::check_finite_slice("hypothetical point", x_new)?;
        let mut scaled = Vec::with_capacity(d);
        crate::gp::Kernel::embed_into(&self.gp.kernel, x_new, &mut scaled);
        self.condition_scaled(&scaled, noise_var)
    }

    /// Conditions on a hypothetical observation of candidate `j` with noise variance
    /// `noise_var`; returns the candidates whose variance changed.
    pub fn condition_on_candidate(
        &mut self,
        j: usize,
        noise_var: f64,
    ) -> Result<Vec<usize>, GpError> {
        if j >= self.len() {
            return Err(GpError::IndexOutOfRange {
                index: j,
                len: self.len(),
            });
        }
        let d = self.gp.dim();
        let scaled = self.embedded[j * d..(j + 1) * d].to_vec();
        self.condition_scaled(&scaled, noise_var)
    }

    /// Candidate variances after one more hypothetical observation of candidate `j` (not
    /// committed; only the candidates it reaches are computed).
    pub fn what_if_candidate(&self, j: usize, noise_var: f64) -> Result<Vec<f64>, GpError> {
        if j >= self.len() {
            return Err(GpError::IndexOutOfRange {
                index: j,
                len: self.len(),
            });
        }
        let d = self.gp.dim();
        let mut variances = self.variances.clone();
        for (c, _, v) in self.trial(&self.embedded[j * d..(j + 1) * d], noise_var)? {
            variances[c] = v;
        }
        Ok(variances)
    }

    fn condition_scaled(&mut self, scaled: &[f64], noise_var: f64) -> Result<Vec<usize>, GpError> {
        let joined = self.trial(scaled, noise_var)?;
        self.points.extend_from_slice(scaled);
        self.noise.push(noise_var);
        let mut changed = Vec::with_capacity(joined.len());
        for (c, list, v) in joined {
            self.neighbours[c] = list;
            self.variances[c] = v;
            changed.push(c);
        }
        let k = self.gp.options.prediction_neighbours;
        if self.radius2.is_infinite() {
            // some list was short: see whether they are all full now (lists only fill up and
            // shrink their radius, so a finite bound stays valid without a recount)
            self.radius2 = (self.neighbours.iter())
                .map(|list| outer_radius2(list, k))
                .fold(0.0, f64::max);
        }
        self.conditioned += 1;
        Ok(changed)
    }

    /// The candidates a hypothetical at the scaled point `scaled` joins, each with its new
    /// neighbour list and variance (nothing committed).
    fn trial(&self, scaled: &[f64], noise_var: f64) -> Result<Vec<Joined>, GpError> {
        check_noise("hypothetical noise variance", &[noise_var])?;
        let d = self.gp.dim();
        let k = self.gp.options.prediction_neighbours;
        let id = self.noise.len();
        let mut reached = Vec::new();
        self.tree.within(scaled, self.radius2, &mut reached);
        reached.sort_unstable();
        let mut block = Block::default();
        let mut joined = Vec::new();
        for c in reached {
            let dist2 = distance2(&self.embedded[c * d..(c + 1) * d], scaled);
            let list = &self.neighbours[c];
            if list.len() >= k && list[k - 1].0 <= dist2 {
                continue;
            }
            let mut list = list.clone();
            let at = list.partition_point(|&(r, _)| r <= dist2);
            list.insert(at, (dist2, id));
            list.truncate(2 * k);
            let v = self.variance_of(c, &list, (scaled, noise_var), &mut block)?;
            joined.push((c, list, v));
        }
        Ok(joined)
    }

    /// s - k*^T C_NN^-1 k* for candidate `c` over the points of `list` (an id past the stored
    /// points is the trial point `extra`: scaled coordinates and noise variance).
    fn variance_of(
        &self,
        c: usize,
        list: &[(f64, usize)],
        extra: (&[f64], f64),
        block: &mut Block,
    ) -> Result<f64, GpError> {
        let d = self.gp.dim();
        let s = self.gp.kernel.outputscale;
        if list.is_empty() {
            return Ok(s);
        }
        // the block's own points, numbered 0..q
        let (mut store, mut noise) = (Vec::with_capacity(list.len() * d), Vec::new());
        for &(_, p) in list {
            if p < self.noise.len() {
                store.extend_from_slice(&self.points[p * d..(p + 1) * d]);
                noise.push(self.noise[p]);
            } else {
                store.extend_from_slice(extra.0);
                noise.push(extra.1);
            }
        }
        block.points.clear();
        block.points.extend(0..list.len());
        let w = block.whiten_query(
            &self.gp.kernel,
            &store,
            &noise,
            self.gp.hyper.nugget,
            &self.embedded[c * d..(c + 1) * d],
            || format!("conditioning neighbourhood of candidate {c}"),
        )?;
        let v = (s - w.iter().map(|a| a * a).sum::<f64>()).max(0.0);
        if v.is_finite() {
            Ok(v)
        } else {
            Err(GpError::NonFinite {
                what: format!("conditional variance of candidate {c}"),
            })
        }
    }
}

/// A candidate a hypothetical reaches: its index, new neighbour list and new variance.
type Joined = (usize, Vec<(f64, usize)>, f64);

fn distance2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// The squared distance a new point must be within to join this list: that of its k-th entry.
fn outer_radius2(list: &[(f64, usize)], k: usize) -> f64 {
    list.get(k.wrapping_sub(1))
        .map_or(f64::INFINITY, |&(r, _)| r)
}
