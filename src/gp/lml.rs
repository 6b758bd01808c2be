//! Log marginal likelihood and its analytic gradient w.r.t. log s, log l_d and log sigma_n^2:
//! LML = -1/2 r^T C^-1 r - 1/2 logdet C - n/2 ln 2 pi, r = y - m (m constant, never a parameter);
//! dLML/dtheta = 1/2 tr((alpha alpha^T - C^-1) dC/dtheta), alpha = C^-1 r.
//! Owns the formulas; `fit.rs` drives them, `ExactGp` exposes them for its own data.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::{Mat, MatRef, Par};
use serde::{Deserialize, Serialize};

use super::cholesky::{factor_with_jitter, logdet_of_factor, solve_lower_in_place};
use super::kernel::{SQRT3, exp_nonpositive};
use super::{ExactGp, GpError, Matern32};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Gradient of the log marginal likelihood w.r.t. the log-hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LmlGradient {
    /// dLML / d log s.
    pub log_outputscale: f64,
    /// dLML / d log l_d, one entry per feature.
    pub log_lengthscales: Vec<f64>,
    /// dLML / d log sigma_n^2 (the nugget); 0 when the nugget is 0.
    pub log_nugget: f64,
}

/// LML from the factor L of C and the whitened residual z = L^-1 r.
pub(crate) fn lml_from_factor(l: MatRef<'_, f64>, z: &[f64]) -> f64 {
    let n = z.len();
    -0.5 * z.iter().map(|v| v * v).sum::<f64>()
        - 0.5 * logdet_of_factor(l)
        - 0.5 * n as f64 * LN_2PI
}

/// Column-major view of one matrix column as a slice.
pub(super) fn col_slice(m: MatRef<'_, f64>, j: usize) -> &[f64] {
    m.col(j)
        .try_as_col_major()
        .expect("owned matrix columns are contiguous")
        .as_slice()
}

/// Rows of `x_scaled` (row-major, d features) stored feature-major, so loops over points
/// vectorise.
pub(super) fn feature_major(x_scaled: &[f64], d: usize) -> Vec<f64> {
    let n = x_scaled.len() / d;
    let mut out = vec![0.0; n * d];
    for i in 0..n {
        for k in 0..d {
            out[k * n + i] = x_scaled[i * d + k];
        }
    }
    out
}

/// Overwrites `r2[i - j - 1]` with the squared scaled distance between points i and j for every
/// i > j (`x_fm` feature-major, n points of d features).
pub(super) fn squared_distances_below(x_fm: &[f64], n: usize, d: usize, j: usize, r2: &mut [f64]) {
    r2.fill(0.0);
    for k in 0..d {
        let feature = &x_fm[k * n..(k + 1) * n];
        let fj = feature[j];
        for (acc, &fi) in r2.iter_mut().zip(&feature[j + 1..]) {
            let t = fi - fj;
            *acc += t * t;
        }
    }
}

/// Adds sum_{i > j} weighted[i] Delta_ik^2 to `g_l[k]` for every feature k (the lengthscale
/// gradient's pass over column j; `x_fm` feature-major, n points).
pub(super) fn add_lengthscale_terms(
    g_l: &mut [f64],
    x_fm: &[f64],
    n: usize,
    j: usize,
    weighted: &[f64],
) {
    for (k, gk) in g_l.iter_mut().enumerate() {
        let feature = &x_fm[k * n..(k + 1) * n];
        let fj = feature[j];
        let mut acc = 0.0;
        for (wi, &fi) in weighted[j + 1..].iter().zip(&feature[j + 1..]) {
            let t = fi - fj;
            acc += wi * t * t;
        }
        *gk += acc;
    }
}

/// alpha = C^-1 r (= L^-T z) and the lower triangle of C^-1, from the factor L and z = L^-1 r.
pub(super) fn alpha_and_inverse(l: MatRef<'_, f64>, z: &[f64]) -> (Vec<f64>, Mat<f64>) {
    let n = z.len();
    let mut alpha = Mat::from_fn(n, 1, |i, _| z[i]);
    super::cholesky::solve_lower_transpose_in_place(l, alpha.as_mut());
    let alpha: Vec<f64> = (0..n).map(|i| alpha[(i, 0)]).collect();
    let mut cinv = Mat::<f64>::zeros(n, n);
    let mut buf =
        MemBuffer::new(faer::linalg::cholesky::llt::inverse::inverse_scratch::<f64>(n, Par::Seq));
    faer::linalg::cholesky::llt::inverse::inverse(
        cinv.as_mut(),
        l,
        Par::Seq,
        MemStack::new(&mut buf),
    );
    (alpha, cinv)
}

/// A covariance C factored (with jitter escalation) and the residual whitened against it.
#[derive(Clone, Debug)]
pub(super) struct Whitened {
    /// Lower Cholesky factor of C (+ jitter I).
    pub l: Mat<f64>,
    /// Absolute jitter added to C's diagonal (0 normally).
    pub jitter: f64,
    /// L^-1 r.
    pub z: Vec<f64>,
    /// The log marginal likelihood (finite).
    pub lml: f64,
}

/// Factors `c` (lower triangle read; `what` names it in errors) and whitens `residual`; fails
/// with [`GpError::NonFinite`] (naming `what_lml`) when the likelihood is not finite.
pub(super) fn factor_and_whiten(
    c: MatRef<'_, f64>,
    residual: &[f64],
    what: &str,
    what_lml: &str,
) -> Result<Whitened, GpError> {
    let n = residual.len();
    let (l, jitter) = factor_with_jitter(c, what)?;
    let mut z = Mat::from_fn(n, 1, |i, _| residual[i]);
    solve_lower_in_place(l.as_ref(), z.as_mut());
    let z: Vec<f64> = (0..n).map(|i| z[(i, 0)]).collect();
    let lml = lml_from_factor(l.as_ref(), &z);
    if !lml.is_finite() {
        return Err(GpError::NonFinite {
            what: what_lml.into(),
        });
    }
    Ok(Whitened { l, jitter, z, lml })
}

/// For column j, fills `k_col[i]` = k(x_i, x_j) and `e_col[i]` = exp(-sqrt(3) r_ij) for i > j.
fn kernel_column_below(
    kernel: &Matern32,
    x_fm: &[f64],
    n: usize,
    j: usize,
    k_col: &mut [f64],
    e_col: &mut [f64],
) {
    let s = kernel.outputscale;
    let r2 = &mut k_col[j + 1..n];
    squared_distances_below(x_fm, n, kernel.dim(), j, r2);
    for (kv, ev) in r2.iter_mut().zip(&mut e_col[j + 1..n]) {
        let t = SQRT3 * kv.sqrt();
        let e = exp_nonpositive(-t);
        *ev = e;
        *kv = s * (1.0 + t) * e;
    }
}

/// Gradient from the factor L of C, the whitened residual z, the kernel, the scaled inputs
/// (row-major) and the nugget. O(n^3) for C^-1 (via the factor, never a general inverse).
/// `pairs`, when given, holds (K, exp(-sqrt(3) r)) for every pair (strict lower triangles).
pub(crate) fn lml_gradient_from_factor(
    l: MatRef<'_, f64>,
    z: &[f64],
    kernel: &Matern32,
    x_scaled: &[f64],
    nugget: f64,
    pairs: Option<(MatRef<'_, f64>, MatRef<'_, f64>)>,
) -> LmlGradient {
    let n = z.len();
    let d = kernel.dim();
    let mut grad = LmlGradient {
        log_outputscale: 0.0,
        log_lengthscales: vec![0.0; d],
        log_nugget: 0.0,
    };
    if n == 0 {
        return grad;
    }
    let (alpha, cinv) = alpha_and_inverse(l, z);
    let s = kernel.outputscale;
    let x_fm = feature_major(x_scaled, d);
    let (mut k_buf, mut e_buf) = (vec![0.0; n], vec![0.0; n]);
    let mut weighted = vec![0.0; n];
    let mut trace_w = 0.0;
    let mut g_s = 0.0;
    let mut g_l = vec![0.0; d];
    for j in 0..n {
        let aj = alpha[j];
        let wjj = aj * aj - cinv[(j, j)];
        trace_w += wjj;
        g_s += wjj * s;
        let (k_col, e_col) = match pairs {
            Some((k, e)) => (col_slice(k, j), col_slice(e, j)),
            None => {
                kernel_column_below(kernel, &x_fm, n, j, &mut k_buf, &mut e_buf);
                (&k_buf[..], &e_buf[..])
            }
        };
        let cinv_col = col_slice(cinv.as_ref(), j);
        // W_ij (both triangles, hence 2) times dk/dlog s = k and 3 s exp(-sqrt(3) r)
        for i in (j + 1)..n {
            let w = 2.0 * (alpha[i] * aj - cinv_col[i]);
            g_s += w * k_col[i];
            weighted[i] = w * 3.0 * s * e_col[i];
        }
        // dk/dlog l_d = 3 s exp(-sqrt(3) r) (Delta_d / l_d)^2
        add_lengthscale_terms(&mut g_l, &x_fm, n, j, &weighted);
    }
    grad.log_outputscale = 0.5 * g_s;
    grad.log_lengthscales = g_l.into_iter().map(|g| 0.5 * g).collect();
    grad.log_nugget = 0.5 * nugget * trace_w;
    grad
}

/// C = K + diag(noise) + nugget I factored for one hyperparameter setting, with what the
/// gradient needs kept (each kernel exponential is computed once and shared).
pub(crate) struct Factored {
    /// C itself (lower triangle): its strict lower triangle is K.
    c: Mat<f64>,
    exp_neg: Mat<f64>,
    /// The factor of C, the whitened residual and the LML.
    pub whitened: Whitened,
}

/// Factors C (with jitter escalation) for scaled inputs; `residual` = y - m.
pub(crate) fn factorise(
    kernel: &Matern32,
    x_scaled: &[f64],
    residual: &[f64],
    noise_var: &[f64],
    nugget: f64,
) -> Result<Factored, GpError> {
    let n = residual.len();
    let x_fm = feature_major(x_scaled, kernel.dim());
    // strict lower triangles of K and exp(-sqrt(3) r); C adds the diagonal (the Cholesky reads
    // only the lower triangle)
    let mut c = Mat::<f64>::zeros(n, n);
    let mut exp_neg = Mat::<f64>::zeros(n, n);
    for j in 0..n {
        let k_col = c
            .col_mut(j)
            .try_as_col_major_mut()
            .expect("owned matrix columns are contiguous")
            .as_slice_mut();
        let e_col = exp_neg
            .col_mut(j)
            .try_as_col_major_mut()
            .expect("owned matrix columns are contiguous")
            .as_slice_mut();
        kernel_column_below(kernel, &x_fm, n, j, k_col, e_col);
        k_col[j] = kernel.outputscale + noise_var[j] + nugget;
    }
    let whitened = factor_and_whiten(
        c.as_ref(),
        residual,
        "observation covariance C",
        "log marginal likelihood",
    )?;
    Ok(Factored {
        c,
        exp_neg,
        whitened,
    })
}

impl Factored {
    /// The analytic gradient at the factored point (same kernel, inputs and nugget).
    pub(crate) fn gradient(
        &self,
        kernel: &Matern32,
        x_scaled: &[f64],
        nugget: f64,
    ) -> Result<LmlGradient, GpError> {
        let g = lml_gradient_from_factor(
            self.whitened.l.as_ref(),
            &self.whitened.z,
            kernel,
            x_scaled,
            nugget,
            Some((self.c.as_ref(), self.exp_neg.as_ref())),
        );
        let finite = g.log_outputscale.is_finite()
            && g.log_nugget.is_finite()
            && g.log_lengthscales.iter().all(|v| v.is_finite());
        if finite {
            Ok(g)
        } else {
            Err(GpError::NonFinite {
                what: "log marginal likelihood gradient".into(),
            })
        }
    }
}

impl ExactGp {
    /// log p(y | X, theta) for the GP's own data (the jitter, if any, is part of C).
    pub fn log_marginal_likelihood(&self) -> f64 {
        lml_from_factor(self.cholesky_factor(), &self.whitened_residual())
    }

    /// Analytic gradient of [`Self::log_marginal_likelihood`] w.r.t. log s, log l_d and
    /// log sigma_n^2 (the last is 0 when the nugget is 0). O(n^3).
    pub fn log_marginal_likelihood_gradient(&self) -> LmlGradient {
        lml_gradient_from_factor(
            self.cholesky_factor(),
            &self.whitened_residual(),
            &self.kernel,
            &self.x_scaled,
            self.hyper.nugget,
            None,
        )
    }
}
