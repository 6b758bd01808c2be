//! Log marginal likelihood and its analytic gradient w.r.t. log s, log l_d and log sigma_n^2:
//! LML = -1/2 r^T C^-1 r - 1/2 logdet C - n/2 ln 2 pi, r = y - m (m constant, never a parameter);
//! dLML/dtheta = 1/2 tr((alpha alpha^T - C^-1) dC/dtheta), alpha = C^-1 r.
//! Owns the formulas; `fit.rs` drives them, `ExactGp` exposes them for its own data.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::{Mat, MatRef, Par};
use serde::{Deserialize, Serialize};

use super::cholesky::{factor_with_jitter, logdet_of_factor, solve_lower_in_place};
use super::kernel::SQRT3;
use super::{ExactGp, GpError, Matern32};

const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Gradient of the log marginal likelihood w.r.t. the log-hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LmlGradient {
    pub log_outputscale: f64,
    pub log_lengthscales: Vec<f64>,
    pub log_nugget: f64,
}

/// LML from the factor L of C and the whitened residual z = L^-1 r.
pub(crate) fn lml_from_factor(l: MatRef<'_, f64>, z: &[f64]) -> f64 {
    let n = z.len();
    -0.5 * z.iter().map(|v| v * v).sum::<f64>()
        - 0.5 * logdet_of_factor(l)
        - 0.5 * n as f64 * LN_2PI
}

/// Gradient from the factor L of C, the whitened residual z, the kernel, the scaled inputs
/// (row-major) and the nugget. O(n^3) for C^-1 (via the factor, never a general inverse).
pub(crate) fn lml_gradient_from_factor(
    l: MatRef<'_, f64>,
    z: &[f64],
    kernel: &Matern32,
    x_scaled: &[f64],
    nugget: f64,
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
    // alpha = L^-T z
    let mut alpha = Mat::from_fn(n, 1, |i, _| z[i]);
    super::cholesky::solve_lower_transpose_in_place(l, alpha.as_mut());
    // C^-1, lower triangle only
    let mut cinv = Mat::<f64>::zeros(n, n);
    let mut buf =
        MemBuffer::new(faer::linalg::cholesky::llt::inverse::inverse_scratch::<f64>(n, Par::Seq));
    faer::linalg::cholesky::llt::inverse::inverse(
        cinv.as_mut(),
        l,
        Par::Seq,
        MemStack::new(&mut buf),
    );
    let s = kernel.outputscale;
    let mut trace_w = 0.0;
    let mut g_s = 0.0;
    let mut g_l = vec![0.0; d];
    let mut delta2 = vec![0.0; d];
    for j in 0..n {
        let aj = alpha[(j, 0)];
        let wjj = aj * aj - cinv[(j, j)];
        trace_w += wjj;
        g_s += wjj * s;
        let pj = &x_scaled[j * d..(j + 1) * d];
        let col = cinv.col(j);
        for i in (j + 1)..n {
            let w = 2.0 * (alpha[(i, 0)] * aj - col[i]);
            let pi = &x_scaled[i * d..(i + 1) * d];
            let mut r2 = 0.0;
            for k in 0..d {
                let t = pi[k] - pj[k];
                delta2[k] = t * t;
                r2 += delta2[k];
            }
            let t = SQRT3 * r2.sqrt();
            let e = (-t).exp();
            g_s += w * s * (1.0 + t) * e;
            // dk/dlog l_d = 3 s exp(-sqrt(3) r) (Delta_d / l_d)^2
            let common = w * 3.0 * s * e;
            for k in 0..d {
                g_l[k] += common * delta2[k];
            }
        }
    }
    grad.log_outputscale = 0.5 * g_s;
    grad.log_lengthscales = g_l.into_iter().map(|g| 0.5 * g).collect();
    grad.log_nugget = 0.5 * nugget * trace_w;
    grad
}

/// Factors C = K + diag(noise) + nugget I (with jitter escalation) for scaled inputs and
/// returns the LML and, if asked, its gradient; `residual` = y - m.
pub(crate) fn evaluate(
    kernel: &Matern32,
    x_scaled: &[f64],
    residual: &[f64],
    noise_var: &[f64],
    nugget: f64,
    with_gradient: bool,
) -> Result<(f64, Option<LmlGradient>), GpError> {
    let n = residual.len();
    let mut c = kernel.matrix_scaled(x_scaled, x_scaled);
    for i in 0..n {
        c[(i, i)] += noise_var[i] + nugget;
    }
    let (l, _) = factor_with_jitter(c.as_ref(), "observation covariance C")?;
    let mut z = Mat::from_fn(n, 1, |i, _| residual[i]);
    solve_lower_in_place(l.as_ref(), z.as_mut());
    let z: Vec<f64> = (0..n).map(|i| z[(i, 0)]).collect();
    let lml = lml_from_factor(l.as_ref(), &z);
    if !lml.is_finite() {
        return Err(GpError::NonFinite {
            what: "log marginal likelihood".into(),
        });
    }
    let grad =
        with_gradient.then(|| lml_gradient_from_factor(l.as_ref(), &z, kernel, x_scaled, nugget));
    if let Some(g) = &grad {
        let finite = g.log_outputscale.is_finite()
            && g.log_nugget.is_finite()
            && g.log_lengthscales.iter().all(|v| v.is_finite());
        if !finite {
            return Err(GpError::NonFinite {
                what: "log marginal likelihood gradient".into(),
            });
        }
    }
    Ok((lml, grad))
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
        )
    }
}
