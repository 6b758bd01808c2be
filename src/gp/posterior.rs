//! Posterior queries of the latent f on an [`ExactGp`]: with V = L^-1 K(X, X*),
//! mu = m + V^T z, Sigma = K** - V^T V (never an inverse). Conditioning a candidate set on
//! hypothetical observations is [`ConditionalCovariance`]'s.

use faer::{Accum, Mat, MatRef, Par};

use super::cholesky::solve_lower_in_place;
use super::{ConditionalCovariance, ExactGp, GpError, check_finite_mat, check_finite_slice};
use crate::work::WorkBudget;

/// Query points whitened at once by `posterior_mean_variance`.
pub(super) const QUERY_BLOCK: usize = 512;

/// cov -= va^T vb: the prior cross-kernel minus what the data explain (Sigma = K - V^T V).
pub(super) fn subtract_explained(cov: &mut Mat<f64>, va: MatRef<'_, f64>, vb: MatRef<'_, f64>) {
    faer::linalg::matmul::matmul(cov.as_mut(), Accum::Add, va.transpose(), vb, -1.0, Par::Seq);
}

/// The posterior cross-covariance K_ab - V_a^T V_b from the prior cross-kernel `prior` and the
/// whitened point sets (None where there is nothing to subtract), checked finite (`what` names
/// it in the error).
pub(super) fn posterior_from_prior(
    mut prior: Mat<f64>,
    whitened: Option<(Mat<f64>, Mat<f64>)>,
    what: &str,
) -> Result<Mat<f64>, GpError> {
    if let Some((va, vb)) = whitened {
        subtract_explained(&mut prior, va.as_ref(), vb.as_ref());
    }
    check_finite_mat(what, prior.as_ref())?;
    Ok(prior)
}

/// Makes a square covariance exactly symmetric (each pair averaged) and clamps its diagonal at
/// 0 against round-off.
pub(super) fn symmetrise_clamped(cov: &mut Mat<f64>) {
    let m = cov.nrows();
    for j in 0..m {
        for i in 0..j {
            let avg = 0.5 * (cov[(i, j)] + cov[(j, i)]);
            cov[(i, j)] = avg;
            cov[(j, i)] = avg;
        }
        cov[(j, j)] = cov[(j, j)].max(0.0);
    }
}

impl ExactGp {
    pub(crate) fn check_query(&self, what: &str, x: MatRef<'_, f64>) -> Result<(), GpError> {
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
            subtract_explained(&mut cov, v.as_ref(), v.as_ref());
        }
        symmetrise_clamped(&mut cov);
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
        let whitened = (!self.is_empty()).then(|| (self.whiten(a), self.whiten(b)));
        posterior_from_prior(
            self.kernel.matrix(a, b),
            whitened,
            "posterior cross-covariance",
        )
    }

    /// Posterior variance of f at every candidate after adding one hypothetical observation at
    /// `x_new` with noise variance `noise_var` (the nugget is added), without committing it.
    /// O(n^2 m); for repeated what-ifs on one candidate set use [`ConditionalCovariance`].
    pub fn what_if_variance(
        &self,
        candidates: MatRef<'_, f64>,
        x_new: &[f64],
        noise_var: f64,
    ) -> Result<Vec<f64>, GpError> {
        ConditionalCovariance::new(self, candidates, 1)?.what_if(x_new, noise_var)
    }
}
