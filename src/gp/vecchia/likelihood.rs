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
//! same kernel derivatives as the exact gradient (`gp/lml.rs`). O(n m^3) time, O(d m^2) memory
//! per core: the blocks run in chunks of ranks over the available cores (each core takes the
//! next chunk when free), each chunk's sums added in rank order (the same result on any core
//! count), each chunk compiled for the CPU's widest vectors ([`with_wide_vectors`]: AVX2 here,
//! which took the 10,000-plot bench fit from about 0.8 s to 0.6 s).

use std::ops::Range;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use super::tree::{KdTree, Nearest};
use crate::gp::cholesky::{JITTER_MAX, JITTER_START, MIN_PIVOT_REL};
use crate::gp::kernel::{SQRT3, exp_nonpositive};
use crate::gp::{GpError, LmlGradient, Matern32};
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

/// One conditioning block, its buffers reused across blocks: the points' scaled coordinates (by
/// feature, so the pair loops run over contiguous rows), kernel values and exp(-sqrt(3) r)
/// between them (row-major q x q, strict lower triangles) and the lower Cholesky factor of its
/// covariance (column-major q x q).
#[derive(Default)]
pub(super) struct Block {
    pub points: Vec<usize>,
    /// Feature c of point a at `c * q + a`.
    coords: Vec<f64>,
    pub k: Vec<f64>,
    pub e: Vec<f64>,
    /// (x_ac - x_bc)^2 of feature c at `c * q * q + a * q + b` (b < a), for the gradient.
    pub sq: Vec<f64>,
    /// The covariance's diagonal (what [`Block::factor_diagonal`] factors with).
    pub diag: Vec<f64>,
    l: Vec<f64>,
}

/// a . b over the shorter length, in four independent sums (the loop-carried add of a plain
/// fold is what bounds the factorisation's speed).
#[inline(always)]
pub(super) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = (ca.remainder().iter().zip(cb.remainder()))
        .map(|(x, y)| x * y)
        .sum();
    let mut acc = [0.0; 4];
    for (x, y) in ca.zip(cb) {
        for t in 0..4 {
            acc[t] += x[t] * y[t];
        }
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

impl Block {
    #[inline(always)]
    pub(super) fn q(&self) -> usize {
        self.points.len()
    }

    /// The points of the block of the observation ranked `t`: its conditioning set, then itself.
    #[inline(always)]
    pub(super) fn set_points(&mut self, sets: &NeighbourSets, t: usize) {
        self.points.clear();
        self.points.extend_from_slice(sets.neighbours(t));
        self.points.push(sets.order[t]);
    }

    /// Gathers the coordinates of `points` (rows of `x_scaled`, d each) and fills the pair values.
    #[inline(always)]
    pub(super) fn fill(&mut self, kernel: &Matern32, x_scaled: &[f64], d: usize) {
        let q = self.q();
        self.coords.resize(d * q, 0.0);
        for (a, &p) in self.points.iter().enumerate() {
            for (c, &v) in x_scaled[p * d..(p + 1) * d].iter().enumerate() {
                self.coords[c * q + a] = v;
            }
        }
        self.k.resize(q * q, 0.0);
        self.e.resize(q * q, 0.0);
        let s = kernel.outputscale;
        self.sq.resize(d * q * q, 0.0);
        for a in 0..q {
            // squared distances into the e row first, then exp(-t) over them
            let e_row = &mut self.e[a * q..a * q + a];
            e_row.fill(0.0);
            for (col, sq) in self
                .coords
                .chunks_exact(q)
                .zip(self.sq.chunks_exact_mut(q * q))
            {
                let xa = col[a];
                for ((r2, xb), sq) in e_row.iter_mut().zip(&col[..a]).zip(&mut sq[a * q..]) {
                    *sq = (xa - xb) * (xa - xb);
                    *r2 += *sq;
                }
            }
            for (kv, ev) in self.k[a * q..a * q + a].iter_mut().zip(e_row.iter_mut()) {
                let t = SQRT3 * ev.sqrt();
                let ex = exp_nonpositive(-t);
                *ev = ex;
                *kv = s * (1.0 + t) * ex;
            }
        }
    }

    /// Factors the block with s + `noise[p]` + `nugget` on its diagonal (p the points),
    /// escalating a jitter (relative to the mean diagonal, as for the exact GP) when it is not
    /// positive definite; returns the jitter.
    #[inline(always)]
    pub(super) fn factor(
        &mut self,
        s: f64,
        noise: &[f64],
        nugget: f64,
        what: impl Fn() -> String,
    ) -> Result<f64, GpError> {
        self.diag.clear();
        self.diag
            .extend(self.points.iter().map(|&p| s + noise[p] + nugget));
        self.factor_diagonal(what)
    }

    /// [`Block::factor`] with the caller's `diag` on the diagonal (and the pair values below).
    #[inline(always)]
    pub(super) fn factor_diagonal(&mut self, what: impl Fn() -> String) -> Result<f64, GpError> {
        let q = self.q();
        let scale = self.diag.iter().map(|v| v.abs()).sum::<f64>() / q.max(1) as f64;
        let scale = if scale > 0.0 && scale.is_finite() {
            scale
        } else {
            1.0
        };
        let mut jitter = 0.0;
        let mut rel = JITTER_START;
        loop {
            let index = match self.cholesky(jitter) {
                Ok(()) => return Ok(jitter),
                Err(index) => index,
            };
            if rel > JITTER_MAX * (1.0 + 1e-9) {
                return Err(GpError::NotPositiveDefinite {
                    what: what(),
                    index,
                    jitter,
                });
            }
            jitter = rel * scale;
            rel *= 10.0;
        }
    }

    /// L L^T = the pair values with `diag + jitter` on the diagonal, right-looking by columns
    /// (the trailing updates are independent axpys, which vectorise); `Err(column)` where a
    /// pivot is not positive (below `MIN_PIVOT_REL` x its diagonal, as
    /// [`IncrementalCholesky`](crate::gp::IncrementalCholesky)).
    #[inline(always)]
    fn cholesky(&mut self, jitter: f64) -> Result<(), usize> {
        let q = self.q();
        self.l.resize(q * q, 0.0);
        for (j, col) in self.l.chunks_exact_mut(q).enumerate() {
            col[j] = self.diag[j] + jitter;
            for (i, v) in col.iter_mut().enumerate().skip(j + 1) {
                *v = self.k[i * q + j];
            }
        }
        for j in 0..q {
            let (done, rest) = self.l.split_at_mut((j + 1) * q);
            let col = &mut done[j * q..];
            let diag = self.diag[j] + jitter;
            let pivot2 = col[j];
            if !(pivot2.is_finite() && pivot2 > 0.0 && pivot2 >= MIN_PIVOT_REL * diag.abs()) {
                return Err(j);
            }
            let pivot = pivot2.sqrt();
            col[j] = pivot;
            col[j + 1..].iter_mut().for_each(|v| *v /= pivot);
            let col = &done[j * q..];
            for (l, trailing) in rest.chunks_exact_mut(q).enumerate() {
                let l = j + 1 + l;
                let f = col[l];
                for (t, c) in trailing[l..].iter_mut().zip(&col[l..]) {
                    *t -= f * c;
                }
            }
        }
        Ok(())
    }

    /// L_ij (column-major).
    #[inline(always)]
    pub(super) fn l(&self, i: usize, j: usize) -> f64 {
        self.l[j * self.q() + i]
    }

    /// Solves L z = b in place (column sweeps).
    #[inline(always)]
    pub(super) fn solve_lower(&self, b: &mut [f64]) {
        let q = self.q();
        for (j, col) in self.l.chunks_exact(q).enumerate().take(b.len()) {
            b[j] /= col[j];
            let bj = b[j];
            for (bi, c) in b[j + 1..].iter_mut().zip(&col[j + 1..]) {
                *bi -= bj * c;
            }
        }
    }

    /// Solves L_NN^T x = c in place for both right-hand sides, L_NN the factor's leading
    /// `x.len()` rows (a dot with each column of L).
    #[inline(always)]
    pub(super) fn solve_leading_transpose(&self, x: &mut [f64], y: &mut [f64]) {
        let q = self.q();
        let k = x.len();
        for a in (0..k).rev() {
            let col = &self.l[a * q + a + 1..a * q + k];
            x[a] = (x[a] - dot(col, &x[a + 1..k])) / self.l(a, a);
            y[a] = (y[a] - dot(col, &y[a + 1..k])) / self.l(a, a);
        }
    }

    /// Factors C over the block's points (rows of `store`, noise variances `noise` plus the
    /// nugget) and returns L^-1 k(points, query) for the scaled point `query`.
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
        self.factor(kernel.outputscale, noise, nugget, what)?;
        let mut cross: Vec<f64> = (self.points.iter())
            .map(|&p| kernel.value_scaled(&store[p * d..(p + 1) * d], query))
            .collect();
        self.solve_lower(&mut cross);
        Ok(cross)
    }
}

/// One factored block's conditional terms (reused across blocks): z = L^-1 r_B, and for the
/// gradient u = [-C_NN^-1 c; 1], a = [C_NN^-1 r_N; 0], c1 = e / d and c2 = e^2 / d^2 - 1 / d.
#[derive(Default)]
pub(super) struct Innovation {
    z: Vec<f64>,
    pub u: Vec<f64>,
    a: Vec<f64>,
    /// e / d.
    pub c1: f64,
    c2: f64,
}

impl Innovation {
    /// log p(r_i | r_N(i)) of the factored `block` (its last point given the others) under
    /// `residual` (by point); with `gradient` also the gradient's terms.
    #[inline(always)]
    pub(super) fn of(&mut self, block: &Block, residual: &[f64], gradient: bool) -> f64 {
        let k = block.q() - 1;
        self.z.clear();
        self.z.extend(block.points.iter().map(|&p| residual[p]));
        block.solve_lower(&mut self.z);
        let l_kk = block.l(k, k);
        let z_k = self.z[k];
        if gradient {
            // u from the last row of L, a from the leading part of z
            self.u.clear();
            self.u.extend((0..k).map(|j| block.l(k, j)));
            self.a.clear();
            self.a.extend_from_slice(&self.z[..k]);
            block.solve_leading_transpose(&mut self.u, &mut self.a);
            self.u.iter_mut().for_each(|v| *v = -*v);
            self.u.push(1.0);
            self.a.push(0.0);
            self.c1 = z_k / l_kk;
            self.c2 = self.c1 * self.c1 - 1.0 / (l_kk * l_kk);
        }
        -0.5 * z_k * z_k - l_kk.ln() - 0.5 * LN_2PI
    }

    /// Row `i` of W: 2 W_ij for j < i (both triangles) into `w`; returns W_ii.
    #[inline(always)]
    pub(super) fn w_row(&self, i: usize, w: &mut Vec<f64>) -> f64 {
        let (u, a, c1, c2) = (&self.u, &self.a, self.c1, self.c2);
        let (ui, ai) = (u[i], a[i]);
        w.clear();
        w.extend(
            (u[..i].iter().zip(&a[..i])).map(|(uj, aj)| c1 * (ai * uj + ui * aj) + c2 * ui * uj),
        );
        c1 * ai * ui + 0.5 * c2 * ui * ui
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

/// One chunk's share of the LML and its gradient.
struct Partial {
    lml: f64,
    g_s: f64,
    g_nug: f64,
    g_l: Vec<f64>,
}

/// The Vecchia LML and (when asked) its gradient w.r.t. log s, log l_d, log nugget. The blocks
/// run in chunks of [`CHECK_EVERY`] ranks (a budget check each) spread over the available
/// cores; the chunks' sums are added in rank order, so the result does not depend on the core
/// count.
pub(super) fn log_likelihood(
    inputs: &Inputs<'_>,
    want_gradient: bool,
    budget: &WorkBudget,
) -> Result<(f64, Option<LmlGradient>), GpError> {
    let n = inputs.sets.order.len();
    let parts = over_chunks(
        n,
        budget,
        #[inline(always)]
        |ranks, block| chunk(inputs, ranks, want_gradient, block),
    )?;
    let mut total = Partial {
        lml: 0.0,
        g_s: 0.0,
        g_nug: 0.0,
        g_l: vec![0.0; inputs.kernel.dim()],
    };
    for part in parts {
        total.lml += part.lml;
        total.g_s += part.g_s;
        total.g_nug += part.g_nug;
        for (g, p) in total.g_l.iter_mut().zip(&part.g_l) {
            *g += p;
        }
    }
    if !total.lml.is_finite() {
        return Err(GpError::NonFinite {
            what: "Vecchia log marginal likelihood".into(),
        });
    }
    if !want_gradient {
        return Ok((total.lml, None));
    }
    let grad = LmlGradient {
        log_outputscale: total.g_s,
        log_lengthscales: total.g_l,
        log_nugget: total.g_nug,
    };
    let finite = grad.log_outputscale.is_finite()
        && grad.log_nugget.is_finite()
        && grad.log_lengthscales.iter().all(|v| v.is_finite());
    if !finite {
        return Err(GpError::NonFinite {
            what: "Vecchia log marginal likelihood gradient".into(),
        });
    }
    Ok((total.lml, Some(grad)))
}

/// Runs `work` over the ranks 0..n in chunks of [`CHECK_EVERY`] (a budget check before each),
/// spread over the available cores (each worker with its own [`Block`] takes the next chunk
/// when it is free); returns the chunks' results in rank order, or the first failure in rank
/// order.
pub(super) fn over_chunks<P: Send>(
    n: usize,
    budget: &WorkBudget,
    work: impl Fn(Range<usize>, &mut Block) -> Result<P, GpError> + Sync,
) -> Result<Vec<P>, GpError> {
    let chunks = n.div_ceil(CHECK_EVERY);
    let threads = std::thread::available_parallelism()
        .map_or(1, |t| t.get())
        .min(chunks)
        .max(1);
    let failed = AtomicBool::new(false);
    // the workers claim chunks in rank order as they get free (a core slowed by anything
    // else takes fewer); each result is kept with its chunk
    let next = AtomicUsize::new(0);
    let worker = || -> Vec<(usize, Result<P, GpError>)> {
        let mut block = Block::default();
        let mut out = Vec::new();
        loop {
            let c = next.fetch_add(1, Ordering::Relaxed);
            if c >= chunks || failed.load(Ordering::Relaxed) {
                break;
            }
            let ranks = c * CHECK_EVERY..((c + 1) * CHECK_EVERY).min(n);
            let part = budget.check().map_err(GpError::from).and_then(|()| {
                with_wide_vectors(
                    #[inline(always)]
                    || work(ranks, &mut block),
                )
            });
            if part.is_err() {
                failed.store(true, Ordering::Relaxed);
            }
            out.push((c, part));
        }
        out
    };
    let per_worker: Vec<Vec<(usize, Result<P, GpError>)>> = if threads == 1 {
        vec![worker()]
    } else {
        std::thread::scope(|scope| {
            let worker = &worker;
            let handles: Vec<_> = (1..threads).map(|_| scope.spawn(worker)).collect();
            let mut all = vec![worker()];
            all.extend(handles.into_iter().map(|h| {
                h.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            }));
            all
        })
    };
    let mut by_chunk: Vec<Option<Result<P, GpError>>> = (0..chunks).map(|_| None).collect();
    for (c, part) in per_worker.into_iter().flatten() {
        by_chunk[c] = Some(part);
    }
    // in rank order; after a failure some chunks never ran: the first failure is the answer
    let mut parts = Vec::with_capacity(chunks);
    let mut missing = false;
    for part in by_chunk {
        match part {
            Some(Ok(part)) => parts.push(part),
            Some(Err(e)) => return Err(e),
            None => missing = true,
        }
    }
    if missing {
        return Err(GpError::NonFinite {
            what: "Vecchia log marginal likelihood".into(),
        });
    }
    Ok(parts)
}

/// Runs `f` compiled for the widest vector instructions this CPU has (AVX2 and FMA where
/// present, detected at run time by `pulp`, which faer dispatches with too; the baseline
/// instructions elsewhere). Only what is inlined into `f` is compiled so: the block kernels are
/// `#[inline(always)]` for it. No multiply-add is fused that the code does not write, so the
/// result is the same bit for bit on every CPU.
pub(super) fn with_wide_vectors<R>(f: impl FnOnce() -> R) -> R {
    struct Wide<F>(F);
    impl<R, F: FnOnce() -> R> pulp::WithSimd for Wide<F> {
        type Output = R;
        #[inline(always)]
        fn with_simd<S: pulp::Simd>(self, _: S) -> R {
            (self.0)()
        }
    }
    pulp::Arch::new().dispatch(Wide(f))
}

/// The blocks of the observations ranked `ranks`: log p(r_i | r_N(i)) and (when asked) its
/// gradient, summed.
#[inline(always)]
fn chunk(
    inputs: &Inputs<'_>,
    ranks: Range<usize>,
    want_gradient: bool,
    block: &mut Block,
) -> Result<Partial, GpError> {
    let kernel = inputs.kernel;
    let d = kernel.dim();
    let s = kernel.outputscale;
    let mut part = Partial {
        lml: 0.0,
        g_s: 0.0,
        g_nug: 0.0,
        g_l: vec![0.0; d],
    };
    let (mut terms, mut w) = (Innovation::default(), Vec::new());
    for t in ranks {
        let obs = inputs.sets.order[t];
        block.set_points(inputs.sets, t);
        let q = block.points.len();
        block.fill(kernel, inputs.x_scaled, d);
        block.factor(s, inputs.noise_var, inputs.nugget, || {
            format!("Vecchia conditioning block of observation {obs}")
        })?;
        part.lml += terms.of(block, inputs.residual, want_gradient);
        if !want_gradient {
            continue;
        }
        for i in 0..q {
            let wii = terms.w_row(i, &mut w);
            part.g_s += wii * s;
            part.g_nug += wii * inputs.nugget;
            part.g_s += dot(&w, &block.k[i * q..i * q + i]);
            // dk_ij/dlog l_c = 3 s e_ij (x_ic - x_jc)^2 in the scaled inputs
            for (wij, e) in w.iter_mut().zip(&block.e[i * q..i * q + i]) {
                *wij *= 3.0 * s * e;
            }
            for (g, sq) in part.g_l.iter_mut().zip(block.sq.chunks_exact(q * q)) {
                *g += dot(&w, &sq[i * q..i * q + i]);
            }
        }
    }
    Ok(part)
}
