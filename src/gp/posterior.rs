//! Posterior queries of the latent f on an [`ExactGp`], and [`ConditionalVariance`]: O(n^2)
//! "what-if" conditioning of a candidate set on hypothetical observations without touching
//! the GP. With V = L^-1 K(X, X*): mu = m + V^T z, Sigma = K** - V^T V (never an inverse).

use faer::{Accum, Mat, MatRef, Par};

use super::cholesky::{IncrementalCholesky, MIN_PIVOT_REL, solve_lower_in_place};
use super::{ExactGp, GpError, check_finite_mat, check_finite_slice, check_noise};
use crate::work::WorkBudget;

/// Query points whitened at once by `posterior_mean_variance`.
const QUERY_BLOCK: usize = 512;

/// Candidate sets larger than [`QUERY_BLOCK`] are whitened this many at a time, with a deadline
/// check before each block.
const CHECK_BLOCK: usize = 128;

impl ExactGp {
    fn check_query(&self, what: &str, x: MatRef<'_, f64>) -> Result<(), GpError> {
        if x.ncols() != self.dim() {
            return Err(GpError::Dimension {
                what: format!("{what} features (columns)"),
                expected: self.dim(),
                got: x.ncols(),
            });
        }
        check_finite_mat(what, x)
    }

    /// V = L^-1 K(X, X*) for scaled query rows (n x m).
    pub(crate) fn whiten_scaled(&self, query_scaled: &[f64]) -> Mat<f64> {
        let mut v = self.kernel.matrix_scaled(&self.x_scaled, query_scaled);
        solve_lower_in_place(self.cholesky_factor(), v.as_mut());
        v
    }

    fn whiten(&self, x_star: MatRef<'_, f64>) -> Mat<f64> {
        self.whiten_scaled(&self.kernel.scaled_rows(x_star))
    }

    /// Posterior mean and variance of the latent f at each row of `x_star`.
    /// mu_j = m + V_j . z, var_j = s - |V_j|^2 (clamped at 0 against round-off).
    pub fn posterior_mean_variance(
        &self,
        x_star: MatRef<'_, f64>,
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        self.posterior_mean_variance_within(x_star, &WorkBudget::unlimited())
    }

    /// [`ExactGp::posterior_mean_variance`], checking `budget` before every block of queries.
    pub fn posterior_mean_variance_within(
        &self,
        x_star: MatRef<'_, f64>,
        budget: &WorkBudget,
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        self.check_query("query points", x_star)?;
        let m = x_star.nrows();
        let s = self.kernel.diag_value();
        if self.is_empty() {
            return Ok((vec![self.mean; m], vec![s; m]));
        }
        let z = self.whitened_residual();
        let scaled = self.kernel.scaled_rows(x_star);
        let d = self.dim();
        let mut mean = Vec::with_capacity(m);
        let mut var = Vec::with_capacity(m);
        // query blocks bound the memory of V (n x QUERY_BLOCK) for large query sets
        for block in scaled.chunks(QUERY_BLOCK * d) {
            budget.check()?;
            let v = self.whiten_scaled(block);
            for j in 0..v.ncols() {
                let col = v
                    .col(j)
                    .try_as_col_major()
                    .expect("owned matrix columns are contiguous")
                    .as_slice();
                let mut dot = 0.0;
                let mut sq = 0.0;
                for (vij, zi) in col.iter().zip(&z) {
                    dot += vij * zi;
                    sq += vij * vij;
                }
                mean.push(self.mean + dot);
                var.push((s - sq).max(0.0));
            }
        }
        check_finite_slice("posterior mean", &mean)?;
        check_finite_slice("posterior variance", &var)?;
        Ok((mean, var))
    }

    /// Full posterior covariance of f at the rows of `x_star`: K** - V^T V (symmetrised).
    pub fn posterior_covariance(&self, x_star: MatRef<'_, f64>) -> Result<Mat<f64>, GpError> {
        self.check_query("query points", x_star)?;
        let mut cov = self.kernel.matrix(x_star, x_star);
        if !self.is_empty() {
            let v = self.whiten(x_star);
            faer::linalg::matmul::matmul(
                cov.as_mut(),
                Accum::Add,
                v.transpose(),
                v.as_ref(),
                -1.0,
                Par::Seq,
            );
        }
        let m = cov.nrows();
        for j in 0..m {
            for i in 0..j {
                let avg = 0.5 * (cov[(i, j)] + cov[(j, i)]);
                cov[(i, j)] = avg;
                cov[(j, i)] = avg;
            }
            cov[(j, j)] = cov[(j, j)].max(0.0);
        }
        check_finite_mat("posterior covariance", cov.as_ref())?;
        Ok(cov)
    }

    /// Posterior cross-covariance of f between the rows of `a` and of `b`: K_ab - V_a^T V_b.
    pub fn posterior_cross_covariance(
        &self,
        a: MatRef<'_, f64>,
        b: MatRef<'_, f64>,
    ) -> Result<Mat<f64>, GpError> {
        self.check_query("first point set", a)?;
        self.check_query("second point set", b)?;
        let mut cov = self.kernel.matrix(a, b);
        if !self.is_empty() {
            let va = self.whiten(a);
            let vb = self.whiten(b);
            faer::linalg::matmul::matmul(
                cov.as_mut(),
                Accum::Add,
                va.transpose(),
                vb.as_ref(),
                -1.0,
                Par::Seq,
            );
        }
        check_finite_mat("posterior cross-covariance", cov.as_ref())?;
        Ok(cov)
    }

    /// Posterior variance of f at every candidate after adding one hypothetical observation at
    /// `x_new` with noise variance `noise_var` (the nugget is added), without committing it.
    /// O(n^2 m); for repeated what-ifs on one candidate set use [`ConditionalVariance`].
    pub fn what_if_variance(
        &self,
        candidates: MatRef<'_, f64>,
        x_new: &[f64],
        noise_var: f64,
    ) -> Result<Vec<f64>, GpError> {
        ConditionalVariance::new(self, candidates)?.what_if(x_new, noise_var)
    }
}

/// One hypothetical observation committed to a [`ConditionalVariance`].
#[derive(Clone, Debug)]
struct Hypothetical {
    scaled: Vec<f64>,
    /// L^-1 k(X, x_h).
    whitened: Vec<f64>,
}

/// Posterior variances of a fixed candidate set given the GP's data and a growing list of
/// hypothetical observations (each with its own noise variance plus the nugget).
///
/// With Sigma0 the posterior covariance given the data and R R^T = Sigma0(H, H) + diag(noise),
/// W = Sigma0(C, H) R^-T and var(c) = Sigma0(c, c) - |W_c|^2. One what-if costs O(n^2 + n m)
/// for an arbitrary point and O(n m + m t) for a candidate.
#[derive(Clone, Debug)]
pub struct ConditionalVariance<'a> {
    gp: &'a ExactGp,
    candidates_scaled: Vec<f64>,
    /// L^-1 K(X, C): n x m.
    v_c: Mat<f64>,
    variances: Vec<f64>,
    hypotheticals: Vec<Hypothetical>,
    /// Cholesky of the hypothetical observations' covariance (with noise).
    r: IncrementalCholesky,
    /// W columns, one per hypothetical, each of length m.
    w: Vec<Vec<f64>>,
}

/// The quantities one new hypothetical observation contributes.
struct Step {
    scaled: Vec<f64>,
    whitened: Vec<f64>,
    cross: Vec<f64>,
    diag: f64,
    /// w_c = (Sigma_t(c, h)) / pivot, for every candidate.
    w: Vec<f64>,
}

impl<'a> ConditionalVariance<'a> {
    /// Prepares the candidates (rows of `candidates`): O(n^2 m) once.
    pub fn new(gp: &'a ExactGp, candidates: MatRef<'_, f64>) -> Result<Self, GpError> {
        Self::new_within(gp, candidates, &WorkBudget::unlimited())
    }

    /// [`ConditionalVariance::new`], whitening the candidates in blocks and checking `budget`
    /// before each.
    pub fn new_within(
        gp: &'a ExactGp,
        candidates: MatRef<'_, f64>,
        budget: &WorkBudget,
    ) -> Result<Self, GpError> {
        gp.check_query("candidate points", candidates)?;
        let candidates_scaled = gp.kernel.scaled_rows(candidates);
        let m = candidates.nrows();
        let d = gp.dim().max(1);
        let v_c = if m <= QUERY_BLOCK {
            budget.check()?;
            gp.whiten_scaled(&candidates_scaled)
        } else {
            let mut v_c = Mat::<f64>::zeros(gp.len(), m);
            for (b, block) in candidates_scaled.chunks(CHECK_BLOCK * d).enumerate() {
                budget.check()?;
                let v = gp.whiten_scaled(block);
                v_c.as_mut()
                    .submatrix_mut(0, b * CHECK_BLOCK, v.nrows(), v.ncols())
                    .copy_from(v.as_ref());
            }
            v_c
        };
        let s = gp.kernel.diag_value();
        let variances = (0..m)
            .map(|j| {
                let col = v_c.col(j);
                (s - (0..col.nrows()).map(|i| col[i] * col[i]).sum::<f64>()).max(0.0)
            })
            .collect();
        Ok(Self {
            gp,
            candidates_scaled,
            v_c,
            variances,
            hypotheticals: Vec::new(),
            r: IncrementalCholesky::default(),
            w: Vec::new(),
        })
    }

    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.variances.len()
    }

    pub fn is_empty(&self) -> bool {
        self.variances.is_empty()
    }

    /// Number of hypothetical observations conditioned on so far.
    pub fn conditioned(&self) -> usize {
        self.hypotheticals.len()
    }

    /// Current posterior variance of every candidate.
    pub fn variances(&self) -> &[f64] {
        &self.variances
    }

    fn candidate_row(&self, j: usize) -> &[f64] {
        let d = self.gp.dim();
        &self.candidates_scaled[j * d..(j + 1) * d]
    }

    /// Sigma0(c, h) for every candidate c, from the whitened vector of h.
    fn sigma0_candidates(&self, scaled: &[f64], whitened: &[f64]) -> Vec<f64> {
        let n = self.gp.len();
        (0..self.len())
            .map(|j| {
                let k = self.kernel_scaled(self.candidate_row(j), scaled);
                let col = self.v_c.col(j);
                let dot: f64 = (0..n).map(|i| col[i] * whitened[i]).sum();
                k - dot
            })
            .collect()
    }

    fn kernel_scaled(&self, a: &[f64], b: &[f64]) -> f64 {
        let r2: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum();
        self.gp.kernel.of_distance(r2.sqrt())
    }

    fn step(&self, scaled: Vec<f64>, whitened: Vec<f64>, noise_var: f64) -> Result<Step, GpError> {
        check_noise("hypothetical noise variance", &[noise_var])?;
        let gp = self.gp;
        let n = gp.len();
        let sigma0_hh = gp.kernel.diag_value() - whitened.iter().map(|v| v * v).sum::<f64>();
        let diag = sigma0_hh.max(0.0) + noise_var + gp.hyper.nugget + gp.jitter;
        let cross: Vec<f64> = self
            .hypotheticals
            .iter()
            .map(|h| {
                let k = self.kernel_scaled(&h.scaled, &scaled);
                k - (0..n).map(|i| h.whitened[i] * whitened[i]).sum::<f64>()
            })
            .collect();
        let rho = self.r.solve_lower(&cross);
        let pivot2 = diag - rho.iter().map(|v| v * v).sum::<f64>();
        if !(pivot2.is_finite() && pivot2 > 0.0 && pivot2 >= MIN_PIVOT_REL * diag) {
            return Err(GpError::NotPositiveDefinite {
                what: "hypothetical observation covariance".into(),
                index: self.hypotheticals.len(),
                jitter: 0.0,
            });
        }
        let pivot = pivot2.sqrt();
        let mut w = self.sigma0_candidates(&scaled, &whitened);
        for (t, wt) in self.w.iter().enumerate() {
            for (wc, wtc) in w.iter_mut().zip(wt) {
                *wc -= wtc * rho[t];
            }
        }
        for wc in &mut w {
            *wc /= pivot;
        }
        check_finite_slice("conditional covariance", &w)?;
        Ok(Step {
            scaled,
            whitened,
            cross,
            diag,
            w,
        })
    }

    fn point_step(&self, x_new: &[f64], noise_var: f64) -> Result<Step, GpError> {
        let gp = self.gp;
        if x_new.len() != gp.dim() {
            return Err(GpError::Dimension {
                what: "hypothetical point".into(),
                expected: gp.dim(),
                got: x_new.len(),
            });
        }
        check_finite_slice("hypothetical point", x_new)?;
        let scaled: Vec<f64> = x_new
            .iter()
            .zip(&gp.hyper.lengthscales)
            .map(|(x, l)| x / l)
            .collect();
        let n = gp.len();
        let mut k = Mat::from_fn(n, 1, |i, _| {
            self.kernel_scaled(&gp.x_scaled[i * gp.dim()..(i + 1) * gp.dim()], &scaled)
        });
        solve_lower_in_place(gp.cholesky_factor(), k.as_mut());
        let whitened = (0..n).map(|i| k[(i, 0)]).collect();
        self.step(scaled, whitened, noise_var)
    }

    fn candidate_step(&self, j: usize, noise_var: f64) -> Result<Step, GpError> {
        if j >= self.len() {
            return Err(GpError::IndexOutOfRange {
                index: j,
                len: self.len(),
            });
        }
        let col = self.v_c.col(j);
        let whitened = (0..col.nrows()).map(|i| col[i]).collect();
        self.step(self.candidate_row(j).to_vec(), whitened, noise_var)
    }

    fn apply(&self, step: &Step) -> Vec<f64> {
        self.variances
            .iter()
            .zip(&step.w)
            .map(|(v, w)| (v - w * w).max(0.0))
            .collect()
    }

    fn commit(&mut self, step: Step) -> Result<(), GpError> {
        self.r.push(&step.cross, step.diag)?;
        self.variances = self.apply(&step);
        self.w.push(step.w);
        self.hypotheticals.push(Hypothetical {
            scaled: step.scaled,
            whitened: step.whitened,
        });
        Ok(())
    }

    /// Candidate variances after one more hypothetical observation at `x_new` (not committed).
    pub fn what_if(&self, x_new: &[f64], noise_var: f64) -> Result<Vec<f64>, GpError> {
        Ok(self.apply(&self.point_step(x_new, noise_var)?))
    }

    /// Candidate variances after one more hypothetical observation of candidate `j`.
    pub fn what_if_candidate(&self, j: usize, noise_var: f64) -> Result<Vec<f64>, GpError> {
        Ok(self.apply(&self.candidate_step(j, noise_var)?))
    }

    /// Commits a hypothetical observation at `x_new`.
    pub fn condition(&mut self, x_new: &[f64], noise_var: f64) -> Result<(), GpError> {
        let step = self.point_step(x_new, noise_var)?;
        self.commit(step)
    }

    /// Commits a hypothetical observation of candidate `j` (e.g. a plot chosen for a static
    /// reading by the greedy selection).
    pub fn condition_on_candidate(&mut self, j: usize, noise_var: f64) -> Result<(), GpError> {
        let step = self.candidate_step(j, noise_var)?;
        self.commit(step)
    }
}
