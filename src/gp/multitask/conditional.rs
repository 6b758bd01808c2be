//! [`MultitaskConditional`]: the multi-task analogue of `gp::ConditionalCovariance`. The
//! covariance of f at fixed candidate (x, t) inputs given the GP's data and a growing list of
//! hypothetical observations (each at some (x, t), with its own noise variance plus that trait's
//! nugget and the GP's jitter), without touching the GP; what planning needs to score the joint
//! observations of several traits at a plot.
//!
//! With L the GP's factor, H the hypotheticals and L_H the factor of Sigma_D(H, H) +
//! diag(noise), every candidate c carries u_c = [L^-1 K(D, c); L_H^-1 Sigma_D(H, c)] and
//! Sigma(i, j) = K(c_i, c_j) - u_i . u_j; one more hypothetical appends one entry to every u_c.

use faer::{Mat, MatRef};

use super::super::cholesky::IncrementalCholesky;
use super::super::conditional::{SOLVE_BLOCK, check_candidate, conditioned_copy};
use super::super::{GpError, check_finite_mat, check_finite_slice, check_noise};
use super::MultitaskGp;
use crate::work::WorkBudget;

/// Candidates of a [`MultitaskConditional`] given the data only, without the GP (see
/// [`MultitaskConditional::units`]).
#[derive(Clone, Debug, PartialEq)]
pub struct WhitenedUnits {
    embedded: Vec<f64>,
    traits: Vec<usize>,
    u: Vec<Vec<f64>>,
}

/// Conditional covariance of a candidate (x, t) set (see the module doc).
#[derive(Clone, Debug)]
pub struct MultitaskConditional<'a> {
    gp: &'a MultitaskGp,
    /// Embedded candidates, row-major, `dim` entries each, and their traits.
    embedded: Vec<f64>,
    traits: Vec<usize>,
    /// u_c per candidate: n data entries, then one per hypothetical.
    u: Vec<Vec<f64>>,
    /// |u_c|^2, accumulated entry by entry in order.
    sumsq: Vec<f64>,
    /// Sigma(c, c), clamped at 0 against round-off.
    variances: Vec<f64>,
    /// Embedded hypotheticals, their traits and L^-1 K(D, h) (n entries each).
    hyp_embedded: Vec<f64>,
    hyp_traits: Vec<usize>,
    hyp_whitened: Vec<Vec<f64>>,
    /// L_H.
    factor: IncrementalCholesky,
}

impl<'a> MultitaskConditional<'a> {
    /// Prepares the candidates (rows of `candidates` with their `traits`) given the data only:
    /// O(n^2 m) once.
    pub fn new(
        gp: &'a MultitaskGp,
        candidates: MatRef<'_, f64>,
        traits: &[usize],
    ) -> Result<Self, GpError> {
        Self::new_within(gp, candidates, traits, &WorkBudget::unlimited())
    }

    /// [`MultitaskConditional::new`], whitening the candidates in blocks of `SOLVE_BLOCK` and
    /// checking `budget` before each (a column of the solve does not depend on the others).
    pub fn new_within(
        gp: &'a MultitaskGp,
        candidates: MatRef<'_, f64>,
        traits: &[usize],
        budget: &WorkBudget,
    ) -> Result<Self, GpError> {
        gp.check_query("candidate points", candidates, traits)?;
        budget.check()?;
        let embedded = gp.kernel.scaled_rows(candidates);
        let (m, d) = (traits.len(), gp.dim());
        let mut u: Vec<Vec<f64>> = Vec::with_capacity(m);
        if gp.is_empty() {
            u.resize(m, Vec::new());
        }
        let mut start = 0;
        while u.len() < m {
            budget.check()?;
            let end = (start + SOLVE_BLOCK).min(m);
            let v = gp.whiten_scaled(&embedded[start * d..end * d], &traits[start..end]);
            u.extend((0..end - start).map(|j| (0..gp.len()).map(|i| v[(i, j)]).collect()));
            start = end;
        }
        for row in &u {
            check_finite_slice("multi-task conditional covariance", row)?;
        }
        Self::given_data(gp, embedded, traits.to_vec(), u)
    }

    /// The candidates given the data only (their embedding, traits and whitened kernel
    /// columns), without the GP: kept to make conditionals of subsets of them later
    /// ([`MultitaskConditional::from_units`]) without solving again.
    pub fn units(&self) -> WhitenedUnits {
        let n = self.gp.len();
        WhitenedUnits {
            embedded: self.embedded.clone(),
            traits: self.traits.clone(),
            u: self.u.iter().map(|r| r[..n].to_vec()).collect(),
        }
    }

    /// The conditional covariance of the candidates `ids` of `units` (in that order) given the
    /// data only; `units` must come from a conditional of `gp`. O(|ids| n), no solve: one
    /// whitening of a large candidate set serves every subset of it.
    pub fn from_units(
        gp: &'a MultitaskGp,
        units: &WhitenedUnits,
        ids: &[usize],
    ) -> Result<Self, GpError> {
        let (d, n, len) = (gp.dim(), gp.len(), units.traits.len());
        if units.embedded.len() != len * d || units.u.iter().any(|r| r.len() != n) {
            return Err(GpError::Dimension {
                what: "whitened units of another GP".into(),
                expected: n,
                got: units.u.first().map_or(0, Vec::len),
            });
        }
        let mut embedded = Vec::with_capacity(ids.len() * d);
        let mut traits = Vec::with_capacity(ids.len());
        let mut u = Vec::with_capacity(ids.len());
        for &c in ids {
            if c >= len {
                return Err(GpError::IndexOutOfRange { index: c, len });
            }
            embedded.extend_from_slice(&units.embedded[c * d..(c + 1) * d]);
            traits.push(units.traits[c]);
            u.push(units.u[c].clone());
        }
        Self::given_data(gp, embedded, traits, u)
    }

    /// The conditional of embedded candidates with their traits and whitened columns `u`
    /// (n entries each), without hypotheticals.
    fn given_data(
        gp: &'a MultitaskGp,
        embedded: Vec<f64>,
        traits: Vec<usize>,
        u: Vec<Vec<f64>>,
    ) -> Result<Self, GpError> {
        let sumsq = u.iter().map(|r| dot(r, r)).collect();
        let mut cov = Self {
            gp,
            embedded,
            variances: Vec::with_capacity(traits.len()),
            traits,
            u,
            sumsq,
            hyp_embedded: Vec::new(),
            hyp_traits: Vec::new(),
            hyp_whitened: Vec::new(),
            factor: IncrementalCholesky::default(),
        };
        cov.refresh_variances()?;
        Ok(cov)
    }

    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.traits.len()
    }

    /// True when there is no candidate.
    pub fn is_empty(&self) -> bool {
        self.traits.is_empty()
    }

    /// Number of hypothetical observations conditioned on so far.
    pub fn conditioned(&self) -> usize {
        self.factor.len()
    }

    /// The variance one observation of trait `t` with noise variance `noise_var` adds to its
    /// own entry: `noise_var` plus the trait's nugget and the GP's jitter.
    pub fn observation_noise(&self, t: usize, noise_var: f64) -> f64 {
        noise_var + self.gp.nugget[t] + self.gp.jitter()
    }

    /// Sigma(c, c) of every candidate.
    pub fn variances(&self) -> &[f64] {
        &self.variances
    }

    /// Prior K between two embedded points of traits `ta`, `tb`.
    fn k(&self, a: &[f64], ta: usize, b: &[f64], tb: usize) -> f64 {
        self.gp.kernel.value_scaled(a, b) * self.gp.b[(ta, tb)]
    }

    fn point(&self, c: usize) -> &[f64] {
        let d = self.gp.dim();
        &self.embedded[c * d..(c + 1) * d]
    }

    /// Sigma(i, j) between two candidates, O(n + t).
    pub fn entry(&self, i: usize, j: usize) -> f64 {
        self.k(self.point(i), self.traits[i], self.point(j), self.traits[j])
            - dot(&self.u[i], &self.u[j])
    }

    /// The whole m x m matrix Sigma (symmetric, diagonal = [`Self::variances`]).
    pub fn matrix(&self) -> Result<Mat<f64>, GpError> {
        let m = self.len();
        let mut sigma = Mat::<f64>::zeros(m, m);
        for i in 0..m {
            for j in 0..i {
                let v = self.entry(i, j);
                sigma[(i, j)] = v;
                sigma[(j, i)] = v;
            }
            sigma[(i, i)] = self.variances[i];
        }
        check_finite_mat("multi-task conditional covariance", sigma.as_ref())?;
        Ok(sigma)
    }

    /// Conditions on one hypothetical observation of every (row of `points`, trait) pair, in
    /// order, each with noise variance `noise_var` (the trait's nugget is added).
    pub fn condition_on_points(
        &mut self,
        points: MatRef<'_, f64>,
        traits: &[usize],
        noise_var: f64,
    ) -> Result<(), GpError> {
        self.gp.check_query("hypothetical points", points, traits)?;
        check_noise("hypothetical noise variance", &[noise_var])?;
        let embedded = self.gp.kernel.scaled_rows(points);
        let n = self.gp.len();
        let v = if n > 0 && !traits.is_empty() {
            Some(self.gp.whiten_scaled(&embedded, traits))
        } else {
            None
        };
        let d = self.gp.dim();
        for (s, &t) in traits.iter().enumerate() {
            let w: Vec<f64> = v
                .as_ref()
                .map_or(Vec::new(), |v| (0..n).map(|i| v[(i, s)]).collect());
            self.append(&embedded[s * d..(s + 1) * d], t, w, noise_var)?;
        }
        self.refresh_variances()
    }

    /// Conditions on a hypothetical observation of candidate `j` with noise variance
    /// `noise_var` (the candidate's trait's nugget is added).
    pub fn condition_on_candidate(&mut self, j: usize, noise_var: f64) -> Result<(), GpError> {
        check_candidate(j, self.len(), noise_var)?;
        let n = self.gp.len();
        let (point, w) = (self.point(j).to_vec(), self.u[j][..n].to_vec());
        self.append(&point, self.traits[j], w, noise_var)?;
        self.refresh_variances()
    }

    /// Candidate variances after one more hypothetical observation of candidate `j` (not
    /// committed).
    pub fn what_if_candidate(&self, j: usize, noise_var: f64) -> Result<Vec<f64>, GpError> {
        Ok(conditioned_copy(self, |c| c.condition_on_candidate(j, noise_var))?.variances)
    }

    /// Appends hypothetical h (embedded `point` of trait `t`, whitened `w`): one row of L_H and
    /// one entry of every u_c. Leaves everything unchanged on error.
    fn append(
        &mut self,
        point: &[f64],
        t: usize,
        w: Vec<f64>,
        noise_var: f64,
    ) -> Result<(), GpError> {
        let (d, q) = (self.gp.dim(), self.conditioned());
        let cross: Vec<f64> = (0..q)
            .map(|s| {
                let hs = &self.hyp_embedded[s * d..(s + 1) * d];
                self.k(point, t, hs, self.hyp_traits[s]) - dot(&w, &self.hyp_whitened[s])
            })
            .collect();
        let var = self.k(point, t, point, t) - dot(&w, &w);
        let diag = var.max(0.0) + noise_var + self.gp.nugget[t] + self.gp.jitter();
        self.factor.push(&cross, diag)?;
        let row = self.factor.row(q).to_vec();
        let n = self.gp.len();
        let mut new_entries = Vec::with_capacity(self.len());
        // Consecutive candidates at one point (a plot's traits) share the spatial kernel.
        let mut spatial: Option<(usize, f64)> = None;
        for c in 0..self.len() {
            let uc = &self.u[c];
            let pc = self.point(c);
            let m32 = match spatial {
                Some((prev, v)) if self.point(prev) == pc => v,
                _ => self.gp.kernel.value_scaled(point, pc),
            };
            spatial = Some((c, m32));
            let sigma = m32 * self.gp.b[(t, self.traits[c])] - dot(&w, &uc[..n]);
            new_entries.push((sigma - dot(&row[..q], &uc[n..n + q])) / row[q]);
        }
        if let Err(e) = check_finite_slice("multi-task conditional covariance", &new_entries) {
            self.factor.truncate(q);
            return Err(e);
        }
        for ((uc, sq), v) in self.u.iter_mut().zip(&mut self.sumsq).zip(new_entries) {
            uc.push(v);
            *sq += v * v;
        }
        self.hyp_embedded.extend_from_slice(point);
        self.hyp_traits.push(t);
        self.hyp_whitened.push(w);
        Ok(())
    }

    /// Sigma(c, c) = K(c, c) - |u_c|^2 for every candidate.
    fn refresh_variances(&mut self) -> Result<(), GpError> {
        let s = self.gp.kernel.diag_value();
        self.variances = (0..self.len())
            .map(|c| {
                let t = self.traits[c];
                (s * self.gp.b[(t, t)] - self.sumsq[c]).max(0.0)
            })
            .collect();
        check_finite_slice("multi-task conditional covariance", &self.variances)
    }
}

/// a . b over the shorter of the two, in four interleaved partial sums (independent chains the
/// CPU overlaps: the conditional's O(n) products are its hot loop).
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0; 4];
    let mut chunks_a = a.chunks_exact(4);
    let mut chunks_b = b.chunks_exact(4);
    for (x, y) in (&mut chunks_a).zip(&mut chunks_b) {
        for k in 0..4 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f64 = chunks_a
        .remainder()
        .iter()
        .zip(chunks_b.remainder())
        .map(|(x, y)| x * y)
        .sum();
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}
