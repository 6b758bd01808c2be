//! Log marginal likelihood of the multi-task GP and its analytic gradient.
//!
//! C_ij = B[t_i, t_j] kx_ij + delta_ij (v_i + nugget_{t_i}), kx = s m32(x_i, x_j; l);
//! LML = -1/2 r^T C^-1 r - 1/2 logdet C - n/2 ln 2 pi with r_i = y_i - m_{t_i};
//! dLML/dtheta = 1/2 tr(M dC/dtheta), M = alpha alpha^T - C^-1, alpha = C^-1 r, and
//! dLML/dm_t = sum over the observations i of trait t of alpha_i. The entries of B first get
//! their own gradient G_ab = 1/2 sum_{t_i = a, t_j = b} M_ij kx_ij; W and kappa follow by the
//! chain rule (dW = 2 G W, d log kappa_t = G_tt kappa_t). Owns the formulas; `model.rs` and
//! `fit.rs` drive them.

use faer::{Mat, MatRef};
use serde::{Deserialize, Serialize};

use super::super::kernel::{SQRT3, exp_nonpositive};
use super::super::lml::{
    Whitened, add_lengthscale_terms, alpha_and_inverse, col_slice, factor_and_whiten,
    feature_major, squared_distances_below,
};
use super::super::{GpError, Matern32};
use super::{Coregionalization, Nugget};

/// Gradient of the multi-task log marginal likelihood, in the parametrisation the fit uses.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MultitaskLmlGradient {
    /// dLML / d log s.
    pub log_outputscale: f64,
    /// dLML / d log l_d, one per feature.
    pub log_lengthscales: Vec<f64>,
    /// dLML / dB[a][b] with the T^2 entries of B taken as independent (a symmetric matrix).
    pub coregionalization: Vec<Vec<f64>>,
    /// dLML / dW[t][r] (empty when B is given directly).
    pub w: Vec<Vec<f64>>,
    /// dLML / d log kappa_t (empty when B is given directly).
    pub log_kappa: Vec<f64>,
    /// dLML / d log nugget: one entry for a shared nugget, one per trait otherwise
    /// (0 where the nugget is 0).
    pub log_nugget: Vec<f64>,
    /// dLML / dm_t, one per trait.
    pub means: Vec<f64>,
}

impl MultitaskLmlGradient {
    pub(super) fn is_finite(&self) -> bool {
        let all = |v: &[f64]| v.iter().all(|x| x.is_finite());
        self.log_outputscale.is_finite()
            && all(&self.log_lengthscales)
            && self.coregionalization.iter().all(|r| all(r))
            && self.w.iter().all(|r| all(r))
            && all(&self.log_kappa)
            && all(&self.log_nugget)
            && all(&self.means)
    }
}

/// What the likelihood needs of one hyperparameter setting.
pub(super) struct Setting<'a> {
    /// The spatial factor s m32.
    pub kernel: &'a Matern32,
    /// B (T x T).
    pub b: MatRef<'a, f64>,
    /// nugget_t, one per trait.
    pub nugget: &'a [f64],
}

/// The training data in the kernel's coordinates.
pub(super) struct Data<'a> {
    /// Rows divided by the lengthscales, row-major.
    pub x_scaled: &'a [f64],
    pub traits: &'a [usize],
    pub noise_var: &'a [f64],
}

/// C factored for one setting, with the spatial kernel matrix kept for the gradient.
#[derive(Clone, Debug)]
pub(super) struct Factored {
    /// kx = s m32 between every pair of training inputs (n x n, both triangles).
    pub kx: Mat<f64>,
    /// The factor of C (+ jitter I), L^-1 r and the LML.
    pub whitened: Whitened,
}

/// Factors C (jitter escalation as everywhere in the engine); `residual` = y - m_t.
pub(super) fn factorise(
    setting: &Setting<'_>,
    data: &Data<'_>,
    residual: &[f64],
) -> Result<Factored, GpError> {
    let n = residual.len();
    let kx = if n > 0 {
        setting.kernel.matrix_scaled(data.x_scaled, data.x_scaled)
    } else {
        Mat::zeros(0, 0)
    };
    let t = data.traits;
    let mut c = Mat::from_fn(n, n, |i, j| {
        if j <= i {
            setting.b[(t[i], t[j])] * kx[(i, j)]
        } else {
            0.0
        }
    });
    for i in 0..n {
        c[(i, i)] += data.noise_var[i] + setting.nugget[t[i]];
    }
    let whitened = factor_and_whiten(
        c.as_ref(),
        residual,
        "multi-task observation covariance C",
        "multi-task log marginal likelihood",
    )?;
    Ok(Factored { kx, whitened })
}

/// The gradient before the chain rule to W, kappa and the nugget parametrisation (the exact
/// likelihood's here, the Vecchia one's in `gp/vecchia/multitask.rs`).
#[derive(Clone, Debug)]
pub(crate) struct RawGradient {
    /// dLML/d log s.
    pub g_s: f64,
    /// dLML/d log l_d.
    pub g_l: Vec<f64>,
    /// dLML/dB_ab, entries independent.
    pub g_b: Mat<f64>,
    /// dLML/d nugget_t (1/2 sum_{t_i = t} M_ii in the exact likelihood).
    pub g_nugget: Vec<f64>,
    /// dLML/dm_t (sum_{t_i = t} alpha_i in the exact likelihood).
    pub g_mean: Vec<f64>,
}

impl RawGradient {
    /// Zeros for `d` features and `nt` traits.
    pub(crate) fn zeros(d: usize, nt: usize) -> Self {
        RawGradient {
            g_s: 0.0,
            g_l: vec![0.0; d],
            g_b: Mat::zeros(nt, nt),
            g_nugget: vec![0.0; nt],
            g_mean: vec![0.0; nt],
        }
    }

    /// Adds `other` term by term.
    pub(crate) fn add(&mut self, other: &RawGradient) {
        self.g_s += other.g_s;
        let pairs = [
            (&mut self.g_l, &other.g_l),
            (&mut self.g_nugget, &other.g_nugget),
            (&mut self.g_mean, &other.g_mean),
        ];
        for (a, b) in pairs {
            a.iter_mut().zip(b).for_each(|(a, b)| *a += b);
        }
        let nt = self.g_b.nrows();
        for b in 0..nt {
            for a in 0..nt {
                self.g_b[(a, b)] += other.g_b[(a, b)];
            }
        }
    }
}

/// One pass over the pairs (i > j) and the diagonal: O(n^2 d) after the O(n^3) inverse.
fn raw_gradient(setting: &Setting<'_>, data: &Data<'_>, f: &Factored) -> RawGradient {
    let n = f.whitened.z.len();
    let (d, nt) = (setting.kernel.dim(), setting.b.nrows());
    let s = setting.kernel.outputscale;
    let (alpha, cinv) = alpha_and_inverse(f.whitened.l.as_ref(), &f.whitened.z);
    let tr = data.traits;
    // feature-major scaled inputs, so the loops over points vectorise
    let x_fm = feature_major(data.x_scaled, d);
    let mut raw = RawGradient::zeros(d, nt);
    let mut r2 = vec![0.0; n];
    let mut weighted = vec![0.0; n];
    for j in 0..n {
        let (aj, tj) = (alpha[j], tr[j]);
        let mjj = aj * aj - cinv[(j, j)];
        raw.g_s += mjj * setting.b[(tj, tj)] * s;
        raw.g_b[(tj, tj)] += mjj * s;
        raw.g_nugget[tj] += 0.5 * mjj;
        raw.g_mean[tj] += aj;
        squared_distances_below(&x_fm, n, d, j, &mut r2[j + 1..n]);
        let (kx_col, cinv_col) = (col_slice(f.kx.as_ref(), j), col_slice(cinv.as_ref(), j));
        for i in (j + 1)..n {
            // both triangles: 2 M_ij
            let m = 2.0 * (alpha[i] * aj - cinv_col[i]);
            let (ti, k) = (tr[i], kx_col[i]);
            let bij = setting.b[(ti, tj)];
            raw.g_s += m * bij * k;
            raw.g_b[(ti, tj)] += 0.5 * m * k;
            raw.g_b[(tj, ti)] += 0.5 * m * k;
            // dkx/dlog l_d = 3 s exp(-sqrt(3) r) (Delta_d / l_d)^2
            let e = exp_nonpositive(-SQRT3 * r2[i].sqrt());
            weighted[i] = m * bij * 3.0 * s * e;
        }
        add_lengthscale_terms(&mut raw.g_l, &x_fm, n, j, &weighted);
    }
    raw.g_s *= 0.5;
    for g in &mut raw.g_l {
        *g *= 0.5;
    }
    for a in 0..nt {
        for b in 0..nt {
            raw.g_b[(a, b)] *= 0.5;
        }
    }
    raw
}

/// The analytic gradient at the factored point, w.r.t. log s, log l, B (and W, log kappa for
/// a low-rank B), log nugget(s) and the means.
pub(super) fn gradient(
    setting: &Setting<'_>,
    data: &Data<'_>,
    f: &Factored,
    coregionalization: &Coregionalization,
    nugget: &Nugget,
) -> Result<MultitaskLmlGradient, GpError> {
    chain_rule(raw_gradient(setting, data, f), coregionalization, nugget)
}

/// The gradient in the fit's parametrisation from the raw one: dW = 2 G W,
/// d log kappa_t = G_tt kappa_t, d log nugget = nugget dLML/d nugget (summed when shared).
pub(crate) fn chain_rule(
    raw: RawGradient,
    coregionalization: &Coregionalization,
    nugget: &Nugget,
) -> Result<MultitaskLmlGradient, GpError> {
    let nt = raw.g_b.nrows();
    let g_b: Vec<Vec<f64>> = (0..nt)
        .map(|a| (0..nt).map(|b| raw.g_b[(a, b)]).collect())
        .collect();
    let (w_grad, log_kappa) = match coregionalization {
        Coregionalization::LowRank { w, kappa } => {
            let rank = w.first().map_or(0, Vec::len);
            let w_grad = (0..nt)
                .map(|a| {
                    (0..rank)
                        .map(|r| 2.0 * (0..nt).map(|b| g_b[a][b] * w[b][r]).sum::<f64>())
                        .collect()
                })
                .collect();
            let lk = (0..nt).map(|a| g_b[a][a] * kappa[a]).collect();
            (w_grad, lk)
        }
        Coregionalization::Full { .. } => (Vec::new(), Vec::new()),
    };
    let log_nugget = match nugget {
        Nugget::Shared(v) => vec![v * raw.g_nugget.iter().sum::<f64>()],
        Nugget::PerTrait(v) => v.iter().zip(&raw.g_nugget).map(|(v, g)| v * g).collect(),
    };
    let grad = MultitaskLmlGradient {
        log_outputscale: raw.g_s,
        log_lengthscales: raw.g_l,
        coregionalization: g_b,
        w: w_grad,
        log_kappa,
        log_nugget,
        means: raw.g_mean,
    };
    if grad.is_finite() {
        Ok(grad)
    } else {
        Err(GpError::NonFinite {
            what: "multi-task log marginal likelihood gradient".into(),
        })
    }
}
