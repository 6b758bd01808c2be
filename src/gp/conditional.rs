//! [`ConditionalCovariance`]: the covariance of f at a fixed set of candidate inputs given the
//! GP's data and a growing list of hypothetical observations (each with its own noise variance
//! plus the nugget and the GP's jitter), without touching the GP. The one place where the
//! "what if we also measured there" algebra is written; greedy static selection and the path
//! scores of `crate::plan` both use it.
//!
//! With L the GP's factor, H the hypotheticals and L_H the factor of
//! Sigma_D(H, H) + diag(noise), every candidate c carries u_c = [L^-1 k(X_D, c); L_H^-1
//! Sigma_D(H, c)] and Sigma(i, j) = k(c_i, c_j) - u_i . u_j. Conditioning on one more
//! hypothetical appends one entry to every u_c (a forward-substitution step), O(n m + m t).

use faer::{Mat, MatRef};

use super::cholesky::{IncrementalCholesky, solve_lower_in_place};
use super::kernel::Kernel;
use super::{ExactGp, GpError, check_finite_slice, check_noise};
use crate::work::WorkBudget;

/// Candidate sets up to this size are whitened in one solve.
pub(super) const ONE_SOLVE: usize = 512;

/// Larger sets are whitened this many candidates at a time, the budget checked before each
/// block (a column of the solve does not depend on the others: the results are the same).
pub(super) const SOLVE_BLOCK: usize = 128;

/// The budget is checked every this many candidates while a hypothetical is conditioned on.
const CHECK_EVERY: usize = 256;

/// Checks a hypothetical observation of candidate `j` (of `len`) with noise variance
/// `noise_var`: the index in range, the variance finite and non-negative.
pub(super) fn check_candidate(j: usize, len: usize, noise_var: f64) -> Result<(), GpError> {
    if j >= len {
        return Err(GpError::IndexOutOfRange { index: j, len });
    }
    check_noise("hypothetical noise variance", &[noise_var])
}

/// A copy of `cov` after `condition` (the "what if" of a conditional covariance, never
/// committed to `cov`).
pub(super) fn conditioned_copy<C: Clone>(
    cov: &C,
    condition: impl FnOnce(&mut C) -> Result<(), GpError>,
) -> Result<C, GpError> {
    let mut next = cov.clone();
    condition(&mut next)?;
    Ok(next)
}

/// Conditional covariance of a candidate set (see the module doc).
#[derive(Clone, Debug)]
pub struct ConditionalCovariance<'a> {
    gp: &'a ExactGp,
    /// Embedded candidates, row-major, `dim` entries each.
    embedded: Vec<f64>,
    /// u_c, row-major with `stride` entries reserved per candidate, the first `n + t` in use.
    u: Vec<f64>,
    stride: usize,
    /// Number of candidates.
    m: usize,
    /// |u_c|^2, accumulated entry by entry in order.
    sumsq: Vec<f64>,
    /// Sigma(c, c) = k(c, c) - |u_c|^2, clamped at 0 against round-off.
    variances: Vec<f64>,
    /// Embedded hypotheticals, row-major.
    hyp_embedded: Vec<f64>,
    /// L^-1 k(X_D, h) of every hypothetical, `n` entries each.
    hyp_whitened: Vec<f64>,
    /// L_H.
    factor: IncrementalCholesky,
    /// Scratch: Sigma_D(h, c) for every candidate, then Sigma_D(h, H) for the factor.
    scratch: Vec<f64>,
}

impl<'a> ConditionalCovariance<'a> {
    /// Prepares the candidates (rows of `candidates`) given the data only: O(n^2 m) once.
    /// `reserve` hypotheticals fit without re-laying out the rows.
    pub fn new(
        gp: &'a ExactGp,
        candidates: MatRef<'_, f64>,
        reserve: usize,
    ) -> Result<Self, GpError> {
        Self::new_within(gp, candidates, reserve, &WorkBudget::unlimited())
    }

    /// [`ConditionalCovariance::new`], checking `budget` between blocks of candidates.
    pub fn new_within(
        gp: &'a ExactGp,
        candidates: MatRef<'_, f64>,
        reserve: usize,
        budget: &WorkBudget,
    ) -> Result<Self, GpError> {
        gp.check_query("candidate points", candidates)?;
        budget.check()?;
        let (m, n) = (candidates.nrows(), gp.len());
        let embedded = gp.kernel.scaled_rows(candidates);
        let stride = n + reserve;
        let mut u = vec![0.0; m * stride];
        whiten_into(gp, &embedded, &mut u, stride, budget)?;
        let mut sumsq = Vec::with_capacity(m);
        for j in 0..m {
            let row = &u[j * stride..j * stride + n];
            sumsq.push(row.iter().map(|x| x * x).sum::<f64>());
            check_finite_slice("conditional covariance", row)?;
        }
        let mut cov = Self {
            gp,
            embedded,
            u,
            stride,
            m,
            sumsq,
            variances: Vec::with_capacity(m),
            hyp_embedded: Vec::with_capacity(reserve * gp.dim()),
            hyp_whitened: Vec::with_capacity(reserve * n),
            factor: IncrementalCholesky::with_capacity(reserve),
            scratch: Vec::with_capacity(m.max(reserve)),
        };
        cov.refresh_variances()?;
        Ok(cov)
    }

    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.m
    }

    /// True when there is no candidate.
    pub fn is_empty(&self) -> bool {
        self.m == 0
    }

    /// Number of hypothetical observations conditioned on so far.
    pub fn conditioned(&self) -> usize {
        self.factor.len()
    }

    /// Sigma(c, c) of every candidate.
    pub fn variances(&self) -> &[f64] {
        &self.variances
    }

    /// Sigma(i, i).
    #[inline]
    pub fn variance(&self, i: usize) -> f64 {
        self.variances[i]
    }

    /// The variance one observation with noise variance `noise_var` adds to its own entry:
    /// `noise_var` plus the nugget and the GP's jitter.
    pub fn observation_noise(&self, noise_var: f64) -> f64 {
        noise_var + self.extra_noise()
    }

    /// The nugget plus the GP's jitter.
    fn extra_noise(&self) -> f64 {
        self.gp.hyper.nugget + self.gp.jitter
    }

    /// Sigma(i, j) between two candidates, O(n + t).
    #[inline]
    pub fn entry(&self, i: usize, j: usize) -> f64 {
        let d = self.gp.dim();
        let q = self.gp.len() + self.conditioned();
        let (ui, uj) = (self.u_row(i, q), self.u_row(j, q));
        self.gp.kernel.eval_embedded(
            &self.embedded[i * d..(i + 1) * d],
            &self.embedded[j * d..(j + 1) * d],
        ) - ui.iter().zip(uj).map(|(x, y)| x * y).sum::<f64>()
    }

    /// The whole m x m matrix Sigma (every [`ConditionalCovariance::entry`] at once, as matrix
    /// products): O(m^2 (n + t)). Checks `budget` before every block of rows.
    pub fn matrix_within(&self, budget: &WorkBudget) -> Result<Mat<f64>, GpError> {
        budget.check()?;
        let (m, d) = (self.m, self.gp.dim());
        let q = self.gp.len() + self.conditioned();
        let mut sigma = if d > 0 && m > 0 {
            self.gp.kernel.matrix_scaled(&self.embedded, &self.embedded)
        } else {
            Mat::from_fn(m, m, |_, _| self.gp.kernel.prior_variance())
        };
        if q > 0 && m > 0 {
            let u = Mat::from_fn(m, q, |i, k| self.u[i * self.stride + k]);
            for start in (0..m).step_by(SOLVE_BLOCK) {
                budget.check()?;
                let rows = SOLVE_BLOCK.min(m - start);
                faer::linalg::matmul::matmul(
                    sigma.as_mut().subrows_mut(start, rows),
                    faer::Accum::Add,
                    u.as_ref().subrows(start, rows),
                    u.transpose(),
                    -1.0,
                    faer::Par::Seq,
                );
            }
        }
        // Exact symmetry and the diagonal this type reports.
        for i in 0..m {
            for j in 0..i {
                let v = 0.5 * (sigma[(i, j)] + sigma[(j, i)]);
                sigma[(i, j)] = v;
                sigma[(j, i)] = v;
            }
            sigma[(i, i)] = self.variances[i];
        }
        super::check_finite_mat("conditional covariance", sigma.as_ref())?;
        Ok(sigma)
    }

    fn u_row(&self, i: usize, q: usize) -> &[f64] {
        &self.u[i * self.stride..i * self.stride + q]
    }

    /// Conditions on one hypothetical observation of every row of `points` (in order), each
    /// with noise variance `noise_var`; checks `budget` every few hundred candidates.
    pub fn condition_on_points_within(
        &mut self,
        points: MatRef<'_, f64>,
        noise_var: f64,
        budget: &WorkBudget,
    ) -> Result<(), GpError> {
        self.gp.check_query("hypothetical points", points)?;
        check_noise("hypothetical noise variance", &[noise_var])?;
        let (a, d) = (points.nrows(), self.gp.dim());
        let embedded = self.gp.kernel.scaled_rows(points);
        let n = self.gp.len();
        let mut v = vec![0.0; a * n];
        whiten_into(self.gp, &embedded, &mut v, n, budget)?;
        for s in 0..a {
            let w = &v[s * n..(s + 1) * n];
            self.append(&embedded[s * d..(s + 1) * d], w, noise_var, budget)?;
        }
        self.refresh_variances()
    }

    /// [`ConditionalCovariance::condition_on_points_within`] without a budget.
    pub fn condition_on_points(
        &mut self,
        points: MatRef<'_, f64>,
        noise_var: f64,
    ) -> Result<(), GpError> {
        self.condition_on_points_within(points, noise_var, &WorkBudget::unlimited())
    }

    /// Conditions on one hypothetical observation at the raw point `x_new`.
    pub fn condition(&mut self, x_new: &[f64], noise_var: f64) -> Result<(), GpError> {
        let point = Mat::from_fn(1, x_new.len(), |_, k| x_new[k]);
        self.condition_on_points(point.as_ref(), noise_var)
    }

    /// Conditions on a hypothetical observation of candidate `j` (e.g. a plot chosen for a
    /// static reading) with noise variance `noise_var`.
    pub fn condition_on_candidate(&mut self, j: usize, noise_var: f64) -> Result<(), GpError> {
        check_candidate(j, self.len(), noise_var)?;
        let (n, d) = (self.gp.len(), self.gp.dim());
        let point = self.embedded[j * d..(j + 1) * d].to_vec();
        let w = self.u[j * self.stride..j * self.stride + n].to_vec();
        self.append(&point, &w, noise_var, &WorkBudget::unlimited())?;
        self.refresh_variances()
    }

    /// Candidate variances after one more hypothetical observation at the raw point `x_new`
    /// (not committed).
    pub fn what_if(&self, x_new: &[f64], noise_var: f64) -> Result<Vec<f64>, GpError> {
        Ok(conditioned_copy(self, |c| c.condition(x_new, noise_var))?.variances)
    }

    /// Candidate variances after one more hypothetical observation of candidate `j`.
    pub fn what_if_candidate(&self, j: usize, noise_var: f64) -> Result<Vec<f64>, GpError> {
        Ok(conditioned_copy(self, |c| c.condition_on_candidate(j, noise_var))?.variances)
    }

    /// Appends hypothetical h (embedded `point`, whitened `w`): one row of L_H and one entry of
    /// every u_c. Leaves everything unchanged on error. Variances are refreshed by the caller.
    fn append(
        &mut self,
        point: &[f64],
        w: &[f64],
        noise_var: f64,
        budget: &WorkBudget,
    ) -> Result<(), GpError> {
        let gp = self.gp;
        let (n, d, t) = (gp.len(), gp.dim(), self.conditioned());
        let dot = |a: &[f64], b: &[f64]| -> f64 { (0..n).map(|i| a[i] * b[i]).sum() };
        self.scratch.clear();
        for s in 0..t {
            let hs = &self.hyp_embedded[s * d..(s + 1) * d];
            let ws = &self.hyp_whitened[s * n..(s + 1) * n];
            self.scratch
                .push(gp.kernel.eval_embedded(point, hs) - dot(w, ws));
        }
        let var = gp.kernel.prior_variance() - dot(w, w);
        let diag = var.max(0.0) + noise_var + self.extra_noise();
        let mut factor = std::mem::take(&mut self.factor);
        let pushed = factor.push(&self.scratch, diag);
        self.factor = factor;
        pushed?;
        if n + t + 1 > self.stride {
            self.restride(n + 2 * (t + 1));
        }
        let row = self.factor.row(t).to_vec();
        let m = self.len();
        // Sigma_D(h, c) for every candidate first: an interruption leaves u untouched.
        self.scratch.clear();
        for c in 0..m {
            if c % CHECK_EVERY == CHECK_EVERY - 1
                && let Err(e) = budget.check()
            {
                self.factor.truncate(t);
                return Err(e.into());
            }
            let uc = &self.u[c * self.stride..c * self.stride + n];
            let k = gp
                .kernel
                .eval_embedded(point, &self.embedded[c * d..(c + 1) * d]);
            self.scratch.push(k - dot(w, uc));
        }
        for c in 0..m {
            let uc = &self.u[c * self.stride + n..c * self.stride + n + t];
            let s: f64 = row[..t].iter().zip(uc).map(|(a, b)| a * b).sum();
            self.scratch[c] = (self.scratch[c] - s) / row[t];
        }
        if let Err(e) = check_finite_slice("conditional covariance", &self.scratch) {
            self.factor.truncate(t);
            return Err(e);
        }
        for c in 0..m {
            let value = self.scratch[c];
            self.u[c * self.stride + n + t] = value;
            self.sumsq[c] += value * value;
        }
        self.hyp_embedded.extend_from_slice(point);
        self.hyp_whitened.extend_from_slice(w);
        Ok(())
    }

    /// Room for more hypotheticals: rows re-laid out with `stride` entries each.
    fn restride(&mut self, stride: usize) {
        let m = self.len();
        let mut u = vec![0.0; m * stride];
        for c in 0..m {
            u[c * stride..c * stride + self.stride]
                .copy_from_slice(&self.u[c * self.stride..(c + 1) * self.stride]);
        }
        self.u = u;
        self.stride = stride;
    }

    /// Sigma(c, c) = k(c, c) - |u_c|^2 for every candidate.
    fn refresh_variances(&mut self) -> Result<(), GpError> {
        let prior = self.gp.kernel.prior_variance();
        self.variances.clear();
        self.variances
            .extend(self.sumsq.iter().map(|sq| (prior - sq).max(0.0)));
        check_finite_slice("conditional covariance", &self.variances)
    }
}

/// Writes L^-1 k(X_D, p) for every embedded point p into the first n entries of its row of
/// `out` (`stride` entries per row), whitening blocks of points with `budget` checked before
/// each.
pub(super) fn whiten_into(
    gp: &ExactGp,
    embedded: &[f64],
    out: &mut [f64],
    stride: usize,
    budget: &WorkBudget,
) -> Result<(), GpError> {
    let (n, d) = (gp.len(), gp.dim());
    if n == 0 {
        return Ok(());
    }
    // stride >= n > 0
    let m = out.len() / stride;
    let block = if m <= ONE_SOLVE {
        m.max(1)
    } else {
        SOLVE_BLOCK
    };
    let started = std::time::Instant::now();
    for (done, start) in (0..m).step_by(block).enumerate() {
        budget.check()?;
        // No work that cannot finish: once the blocks so far project past the deadline, stop
        // (the caller gets the interruption it would get at the deadline, only sooner).
        if done >= 2
            && let Some(left) = budget.remaining()
            && started.elapsed() / done as u32 * (m - start).div_ceil(block) as u32 > left
        {
            return Err(crate::work::Interrupted::DeadlineExceeded.into());
        }
        let width = block.min(m - start);
        let mut part = if d > 0 {
            gp.kernel
                .matrix_scaled(&gp.x_scaled, &embedded[start * d..(start + width) * d])
        } else {
            Mat::from_fn(n, width, |_, _| gp.kernel.prior_variance())
        };
        solve_lower_in_place(gp.cholesky_factor(), part.as_mut());
        for j in 0..width {
            let col = part.col(j);
            let row = &mut out[(start + j) * stride..(start + j) * stride + n];
            for (t, slot) in row.iter_mut().enumerate() {
                *slot = col[t];
            }
        }
    }
    Ok(())
}
