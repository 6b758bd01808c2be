//! The Vecchia log likelihood and its analytic gradient (Katzfuss & Guinness; GpGp's
//! formulation on the response, noise included): with the observations in a fixed order and
//! N(i) the (at most m) nearest earlier ones in the lengthscale-scaled inputs,
//!
//! LML ~ sum_i log p(r_i | r_N(i)) = sum_i [log N(r_B; 0, C_BB) - log N(r_N; 0, C_NN)],
//! B = N(i) + {i}, C = K + diag(v) + nugget I, r = y - m.
//!
//! One Cholesky of the (|N| + 1)-square block gives both terms: its last pivot is the conditional
//! variance d_i and the last entry of L^-1 r_B the standardised innovation. The gradient of the two
//! Gaussian terms w.r.t. the block is W = 1/2 [(e/d)(a u^T + u a^T) + (e^2/d^2 - 1/d) u u^T] with
//! u = [-C_NN^-1 c; 1], a = [C_NN^-1 r_N; 0] and e = u . r_B (the block-inverse identity
//! C_BB^-1 = pad(C_NN^-1) + u u^T / d), so dLML/dtheta = sum_i sum_ab W_ab dC_ab/dtheta, the
//! same kernel derivatives as the exact gradient (`gp/lml.rs`). O(n m^3) time, O(m^2) memory.

use super::tree::{KdTree, Nearest};
use crate::gp::cholesky::{JITTER_MAX, JITTER_START};
use crate::gp::kernel::{SQRT3, exp_nonpositive};
use crate::gp::{GpError, IncrementalCholesky, LmlGradient, Matern32};
use crate::work::WorkBudget;

const LN_2PI: f64 = 1.837_877_066_409_345_5;
/// Blocks between two budget checks.
pub(super) const CHECK_EVERY: usize = 256;

/// The order of the observations and each one's conditioning set (CSR by rank).
#[derive(Clone, Debug, Default)]
pub(super) struct NeighbourSets {
    /// Rank -> observation index.
    pub order: Vec<usize>,
    offsets: Vec<usize>,
    members: Vec<usize>,
}

impl NeighbourSets {
    /// For the ordering `order` (rank -> observation), the `m` nearest earlier observations of
    /// each under the row-major points `x_scaled` (`d` coordinates each).
    pub(super) fn new(
        x_scaled: &[f64],
        d: usize,
        order: Vec<usize>,
        m: usize,
        budget: &WorkBudget,
    ) -> Result<Self, GpError> {
        let n = order.len();
        let mut ranks = vec![0; n];
        for (t, &i) in order.iter().enumerate() {
            ranks[i] = t;
        }
        let tree = KdTree::new(x_scaled, d, &ranks);
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        let mut members = Vec::with_capacity(n * m.min(n));
        for (t, &i) in order.iter().enumerate() {
            if t % CHECK_EVERY == 0 {
                budget.check()?;
            }
            if t <= m {
                members.extend_from_slice(&order[..t]);
            } else {
                let mut near = Nearest::new(m);
                tree.search(&x_scaled[i * d..(i + 1) * d], t, &mut near);
                members.extend(near.indices());
            }
            offsets.push(members.len());
        }
        Ok(Self {
            order,
            offsets,
            members,
        })
    }

    /// The conditioning set of the observation ranked `t`.
    pub(super) fn neighbours(&self, t: usize) -> &[usize] {
        &self.members[self.offsets[t]..self.offsets[t + 1]]
    }
}

/// Kernel values and exp(-sqrt(3) r) between the points of a block (strict lower triangles,
/// row-major q x q), reused across blocks.
#[derive(Default)]
pub(super) struct Block {
    pub points: Vec<usize>,
    pub k: Vec<f64>,
    pub e: Vec<f64>,
    pub chol: IncrementalCholesky,
}

impl Block {
    /// Fills the pair values for `points` (rows of `x_scaled`, d coordinates each).
    pub(super) fn fill(&mut self, kernel: &Matern32, x_scaled: &[f64], d: usize) {
        let q = self.points.len();
        self.k.resize(q * q, 0.0);
        self.e.resize(q * q, 0.0);
        let s = kernel.outputscale;
        for a in 0..q {
            let pa = &x_scaled[self.points[a] * d..(self.points[a] + 1) * d];
            for b in 0..a {
                let pb = &x_scaled[self.points[b] * d..(self.points[b] + 1) * d];
                let r2: f64 = pa.iter().zip(pb).map(|(u, v)| (u - v) * (u - v)).sum();
                let t = SQRT3 * r2.sqrt();
                let e = exp_nonpositive(-t);
                self.e[a * q + b] = e;
                self.k[a * q + b] = s * (1.0 + t) * e;
            }
        }
    }

    /// Factors the block with `diag(a)` on its diagonal, escalating a jitter (relative to the
    /// mean diagonal, as for the exact GP) when it is not positive definite; returns the jitter.
    pub(super) fn factor(
        &mut self,
        diag: impl Fn(usize) -> f64,
        what: impl Fn() -> String,
    ) -> Result<f64, GpError> {
        let q = self.points.len();
        let scale = (0..q).map(|a| diag(a).abs()).sum::<f64>() / q.max(1) as f64;
        let scale = if scale > 0.0 && scale.is_finite() {
            scale
        } else {
            1.0
        };
        let mut jitter = 0.0;
        let mut rel = JITTER_START;
        loop {
            self.chol.truncate(0);
            let ok = (0..q).all(|a| {
                let cross = &self.k[a * q..a * q + a];
                self.chol.push(cross, diag(a) + jitter).is_ok()
            });
            if ok {
                return Ok(jitter);
            }
            if rel > JITTER_MAX * (1.0 + 1e-9) {
                return Err(GpError::NotPositiveDefinite {
                    what: what(),
                    index: self.chol.len(),
                    jitter,
                });
            }
            jitter = rel * scale;
            rel *= 10.0;
        }
    }

    /// Factors C over the block's points (rows of `store`, noise variances `noise` plus the
    /// nugget) and returns L^-1 k(points, query) for the scaled point `query`; the factor stays
    /// in `chol`.
    pub(super) fn whiten_query(
        &mut self,
        kernel: &Matern32,
        store: &[f64],
        noise: &[f64],
        nugget: f64,
        query: &[f64],
        what: impl Fn() -> String,
    ) -> Result<Vec<f64>, GpError> {
        let d = kernel.dim();
        self.fill(kernel, store, d);
        let s = kernel.outputscale;
        let diag: Vec<f64> = self.points.iter().map(|&p| s + noise[p] + nugget).collect();
        self.factor(|a| diag[a], what)?;
        let cross: Vec<f64> = (self.points.iter())
            .map(|&p| kernel.value_scaled(&store[p * d..(p + 1) * d], query))
            .collect();
        Ok(self.chol.solve_lower(&cross))
    }

    /// Solves L_NN^T x = c in place for the leading `k` rows of the factor.
    fn solve_leading_transpose(&self, k: usize, c: &mut [f64]) {
        for a in (0..k).rev() {
            let mut acc = c[a];
            for (j, cj) in c.iter().enumerate().take(k).skip(a + 1) {
                acc -= self.chol.row(j)[a] * cj;
            }
            c[a] = acc / self.chol.row(a)[a];
        }
    }
}

/// Everything a Vecchia likelihood evaluation reads.
pub(super) struct Inputs<'a> {
    pub kernel: &'a Matern32,
    /// Observations divided by the lengthscales, row-major.
    pub x_scaled: &'a [f64],
    /// y - m.
    pub residual: &'a [f64],
    pub noise_var: &'a [f64],
    pub nugget: f64,
    pub sets: &'a NeighbourSets,
}

/// The Vecchia LML and (when asked) its gradient w.r.t. log s, log l_d, log nugget.
pub(super) fn log_likelihood(
    inputs: &Inputs<'_>,
    want_gradient: bool,
    budget: &WorkBudget,
) -> Result<(f64, Option<LmlGradient>), GpError> {
    let kernel = inputs.kernel;
    let d = kernel.dim();
    let s = kernel.outputscale;
    let mut block = Block::default();
    let mut lml = 0.0;
    let mut g_s = 0.0;
    let mut g_nug = 0.0;
    let mut g_l = vec![0.0; d];
    let (mut u, mut a_n, mut r_b) = (Vec::new(), Vec::new(), Vec::new());
    for (t, &obs) in inputs.sets.order.iter().enumerate() {
        if t % CHECK_EVERY == 0 {
            budget.check()?;
        }
        block.points.clear();
        block.points.extend_from_slice(inputs.sets.neighbours(t));
        block.points.push(obs);
        let q = block.points.len();
        let k = q - 1;
        block.fill(kernel, inputs.x_scaled, d);
        let diag_values: Vec<f64> = (block.points.iter())
            .map(|&p| s + inputs.noise_var[p] + inputs.nugget)
            .collect();
        block.factor(
            |a| diag_values[a],
            || format!("Vecchia conditioning block of observation {obs}"),
        )?;
        r_b.clear();
        r_b.extend(block.points.iter().map(|&p| inputs.residual[p]));
        let z = block.chol.solve_lower(&r_b);
        let l_kk = block.chol.row(k)[k];
        let z_k = z[k];
        lml += -0.5 * z_k * z_k - l_kk.ln() - 0.5 * LN_2PI;
        if !want_gradient {
            continue;
        }
        // u = [-C_NN^-1 c; 1] from the last row of L, a = [C_NN^-1 r_N; 0]
        u.clear();
        u.extend_from_slice(&block.chol.row(k)[..k]);
        block.solve_leading_transpose(k, &mut u);
        u.iter_mut().for_each(|v| *v = -*v);
        u.push(1.0);
        a_n.clear();
        a_n.extend_from_slice(&z[..k]);
        block.solve_leading_transpose(k, &mut a_n);
        a_n.push(0.0);
        let c1 = z_k / l_kk;
        let c2 = c1 * c1 - 1.0 / (l_kk * l_kk);
        let w =
            |i: usize, j: usize| 0.5 * (c1 * (a_n[i] * u[j] + u[i] * a_n[j]) + c2 * u[i] * u[j]);
        for i in 0..q {
            let wii = w(i, i);
            g_s += wii * s;
            g_nug += wii * inputs.nugget;
            let pi = &inputs.x_scaled[block.points[i] * d..(block.points[i] + 1) * d];
            for j in 0..i {
                // both triangles, hence 2
                let wij = 2.0 * w(i, j);
                g_s += wij * block.k[i * q + j];
                let weighted = wij * 3.0 * s * block.e[i * q + j];
                let pj = &inputs.x_scaled[block.points[j] * d..(block.points[j] + 1) * d];
                for ((g, x), y) in g_l.iter_mut().zip(pi).zip(pj) {
                    *g += weighted * (x - y) * (x - y);
                }
            }
        }
    }
    if !lml.is_finite() {
        return Err(GpError::NonFinite {
            what: "Vecchia log marginal likelihood".into(),
        });
    }
    if !want_gradient {
        return Ok((lml, None));
    }
    let grad = LmlGradient {
        log_outputscale: g_s,
        log_lengthscales: g_l,
        log_nugget: g_nug,
    };
    let finite = grad.log_outputscale.is_finite()
        && grad.log_nugget.is_finite()
        && grad.log_lengthscales.iter().all(|v| v.is_finite());
    if !finite {
        return Err(GpError::NonFinite {
            what: "Vecchia log marginal likelihood gradient".into(),
        });
    }
    Ok((lml, Some(grad)))
}
