//! Greedy max-variance selection (the static set A* of `crate::plan::greedy`); on large data
//! sets lazily: every candidate starts with an upper bound of its variance from its nearest
//! readings, and only the candidates whose bound beats the best exact variance so far are
//! whitened against all the data, with the arithmetic of `ConditionalCovariance`, so the picks
//! are the plain greedy's (which small data sets get directly).
//! Owns no covariance of its own beyond the rows it whitens; see `conditional` for the algebra.

use faer::MatRef;

use super::cholesky::IncrementalCholesky;
use super::conditional::{ONE_SOLVE, SOLVE_BLOCK, whiten_into};
use super::kernel::Kernel;
use super::{ConditionalCovariance, ExactGp, GpError, check_finite_slice, check_noise};
use crate::work::WorkBudget;

/// Nearest data points whose exact conditioning bounds a candidate's variance from above.
const LOCAL_POINTS: usize = 8;

/// Candidates whitened together when the lazy selection needs exact variances.
const EXACT_BATCH: usize = 32;

/// Up to this many data points the selection whitens every candidate at once (O(n^2) each: at
/// the paper's 40 readings a few hundred flops, less than the lazy bound's nearest points and
/// their Cholesky); the picks are the same either way.
const DIRECT_MAX_DATA: usize = 64;

/// Greedy max-variance selection of `count` candidates (rows of `candidates`): `count` times,
/// the candidate with the largest Sigma(c, c) given the data and the candidates chosen so far
/// (each conditioned on as an observation with noise variance `noise_var`), ties to the lowest
/// index. Returns positions in selection order; the same picks as conditioning a full
/// `ConditionalCovariance` of all candidates step by step (which is what it does on at most
/// [`DIRECT_MAX_DATA`] data points), but lazily:
///
/// A candidate's variance given the data is at most its variance given any subset of it (more
/// observations never add variance), and it only shrinks as candidates are chosen. So every
/// candidate starts with the bound of its [`LOCAL_POINTS`] nearest data points (plus a
/// round-off margin), and only those whose bound beats the best exact variance found so far
/// are whitened against all the data (O(n^2) each, in blocks); the rest never are. An exact
/// variance from an earlier pick is the bound for the next one.
pub(crate) fn select_max_variance_within(
    gp: &ExactGp,
    candidates: MatRef<'_, f64>,
    count: usize,
    noise_var: f64,
    budget: &WorkBudget,
) -> Result<Vec<usize>, GpError> {
    gp.check_query("candidate points", candidates)?;
    check_noise("hypothetical noise variance", &[noise_var])?;
    budget.check()?;
    let m = candidates.nrows();
    if count > m {
        return Err(GpError::IndexOutOfRange {
            index: count,
            len: m,
        });
    }
    if gp.len() <= DIRECT_MAX_DATA {
        let cov = ConditionalCovariance::new_within(gp, candidates, count, budget)?;
        select_directly(cov, count, noise_var, budget)
    } else {
        let started = std::time::Instant::now();
        let lazy = LazySelection::new(gp, gp.kernel.scaled_rows(candidates), count, noise_var);
        lazy.select(count, started, budget)
    }
}

/// [`select_max_variance_within`] on a small data set (checked arguments): every candidate's
/// variance from `cov` (the candidates given the data), conditioned on each pick in turn.
fn select_directly(
    mut cov: ConditionalCovariance<'_>,
    count: usize,
    noise_var: f64,
    budget: &WorkBudget,
) -> Result<Vec<usize>, GpError> {
    let mut taken = vec![false; cov.len()];
    let mut chosen = Vec::with_capacity(count);
    for _ in 0..count {
        budget.check()?;
        let variances = cov.variances();
        let mut best: Option<usize> = None;
        for (j, &v) in variances.iter().enumerate() {
            if !taken[j] && best.is_none_or(|b| v > variances[b]) {
                best = Some(j);
            }
        }
        let Some(j) = best else {
            break; // count <= candidates, checked by the caller
        };
        taken[j] = true;
        chosen.push(j);
        cov.condition_on_candidate(j, noise_var)?;
    }
    Ok(chosen)
}

/// A heap entry: an upper bound (or the exact value) of one candidate's variance.
#[derive(Clone, Copy, Debug)]
struct Bounded {
    bound: f64,
    index: usize,
}

impl PartialEq for Bounded {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == std::cmp::Ordering::Equal
    }
}

impl Eq for Bounded {}

impl PartialOrd for Bounded {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}

impl Ord for Bounded {
    /// Larger bound first, then the lower index (the plain greedy's tie rule).
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.bound
            .total_cmp(&other.bound)
            .then_with(|| other.index.cmp(&self.index))
    }
}

/// One candidate whitened against all the data: u_c (n entries, then one per hypothetical
/// conditioned on so far) and |u_c|^2 accumulated in the same order as
/// `ConditionalCovariance` does.
struct ExactRow {
    u: Vec<f64>,
    sumsq: f64,
}

/// The state of [`select_max_variance_within`].
struct LazySelection<'a> {
    gp: &'a ExactGp,
    embedded: Vec<f64>,
    noise_var: f64,
    heap: std::collections::BinaryHeap<Bounded>,
    exact: Vec<Option<ExactRow>>,
    /// Hypotheticals chosen so far: embedded point and whitened row each, and L_H.
    hyp_embedded: Vec<f64>,
    hyp_whitened: Vec<f64>,
    factor: IncrementalCholesky,
    chosen: Vec<bool>,
}

impl<'a> LazySelection<'a> {
    /// [`select_max_variance_within`] by the lazy bounds (checked arguments), the bounds made
    /// since `started`.
    fn select(
        mut self,
        count: usize,
        started: std::time::Instant,
        budget: &WorkBudget,
    ) -> Result<Vec<usize>, GpError> {
        let bounds_ms = started.elapsed().as_secs_f64() * 1e3;
        let mut chosen = Vec::with_capacity(count);
        for _ in 0..count {
            budget.check()?;
            let j = self.pick(budget)?;
            self.choose(j)?;
            chosen.push(j);
        }
        tracing::debug!(
            candidates = self.exact.len(),
            whitened = self.exact.iter().filter(|row| row.is_some()).count(),
            bounds_ms,
            total_ms = started.elapsed().as_secs_f64() * 1e3,
            "lazy max-variance selection"
        );
        Ok(chosen)
    }

    fn new(gp: &'a ExactGp, embedded: Vec<f64>, count: usize, noise_var: f64) -> Self {
        let d = gp.dim();
        let m = embedded.len() / d.max(1);
        let margin = bound_margin(gp);
        let index = NearestIndex::new(gp);
        let heap = (0..m)
            .map(|c| Bounded {
                bound: local_bound(gp, &index, &embedded[c * d..(c + 1) * d]) + margin,
                index: c,
            })
            .collect();
        LazySelection {
            gp,
            embedded,
            noise_var,
            heap,
            exact: (0..m).map(|_| None).collect(),
            hyp_embedded: Vec::with_capacity(count * d),
            hyp_whitened: Vec::with_capacity(count * gp.len()),
            factor: IncrementalCholesky::with_capacity(count),
            chosen: vec![false; m],
        }
    }

    /// Sigma(c, c) of a whitened candidate conditioned on every hypothetical so far.
    fn exact_variance(&self, row: &ExactRow) -> f64 {
        (self.gp.kernel.prior_variance() - row.sumsq).max(0.0)
    }

    /// True when candidate c's exact row is conditioned on every hypothetical so far.
    fn is_current(&self, c: usize) -> bool {
        self.exact[c]
            .as_ref()
            .is_some_and(|row| row.u.len() == self.gp.len() + self.factor.len())
    }

    /// The candidate with the largest exact variance now (ties: lowest index); it stays in the
    /// heap until [`LazySelection::choose`].
    fn pick(&mut self, budget: &WorkBudget) -> Result<usize, GpError> {
        loop {
            let top = *self.heap.peek().expect("count <= candidates");
            if self.is_current(top.index) {
                self.heap.pop();
                return Ok(top.index);
            }
            // Refresh the top few: whiten those never whitened in one block, bring the others
            // up to date with the hypotheticals.
            let mut batch = Vec::with_capacity(EXACT_BATCH);
            while batch.len() < EXACT_BATCH {
                match self.heap.peek() {
                    Some(b) if !self.is_current(b.index) => {
                        batch.push(b.index);
                        self.heap.pop();
                    }
                    _ => break,
                }
            }
            let fresh: Vec<usize> = batch
                .iter()
                .copied()
                .filter(|&c| self.exact[c].is_none())
                .collect();
            self.whiten(&fresh, budget)?;
            for c in batch {
                let mut row = self.exact[c].take().expect("whitened");
                self.bring_up_to_date(c, &mut row)?;
                let bound = self.exact_variance(&row);
                self.exact[c] = Some(row);
                self.heap.push(Bounded { bound, index: c });
            }
        }
    }

    /// Whitens `cands` against all the data in one block.
    fn whiten(&mut self, cands: &[usize], budget: &WorkBudget) -> Result<(), GpError> {
        if cands.is_empty() {
            return Ok(());
        }
        // One column takes another path through the solve than a block of them: a candidate
        // the full whitening solves alone (`whiten_into`'s last block of one) is solved alone
        // here too, the others in blocks of at least two (a lone one with a copy of itself).
        let m = self.chosen.len();
        let solo =
            |c: usize| m == 1 || (m > ONE_SOLVE && c == m - 1 && c.is_multiple_of(SOLVE_BLOCK));
        let (alone, together): (Vec<usize>, Vec<usize>) =
            cands.iter().copied().partition(|&c| solo(c));
        for &c in &alone {
            self.whiten_block(&[c], budget)?;
        }
        if let [c] = together[..] {
            let rows = self.whitened(&[c, c], budget)?;
            self.store(c, &rows[..self.gp.len()])?;
        } else if !together.is_empty() {
            self.whiten_block(&together, budget)?;
        }
        Ok(())
    }

    /// Whitens `cands` in one solve and stores their rows.
    fn whiten_block(&mut self, cands: &[usize], budget: &WorkBudget) -> Result<(), GpError> {
        let n = self.gp.len();
        let out = self.whitened(cands, budget)?;
        for (k, &c) in cands.iter().enumerate() {
            self.store(c, &out[k * n..(k + 1) * n])?;
        }
        Ok(())
    }

    /// L^-1 k(X_D, c) of every candidate of `cands`, `n` entries each, in one solve.
    fn whitened(&self, cands: &[usize], budget: &WorkBudget) -> Result<Vec<f64>, GpError> {
        let (n, d) = (self.gp.len(), self.gp.dim());
        let mut embedded = Vec::with_capacity(cands.len() * d);
        for &c in cands {
            embedded.extend_from_slice(&self.embedded[c * d..(c + 1) * d]);
        }
        let mut out = vec![0.0; cands.len() * n];
        if n > 0 {
            whiten_into(self.gp, &embedded, &mut out, n, budget)?;
        }
        Ok(out)
    }

    /// Stores candidate c's whitened row.
    fn store(&mut self, c: usize, row: &[f64]) -> Result<(), GpError> {
        check_finite_slice("conditional covariance", row)?;
        let mut u = Vec::with_capacity(row.len() + 8);
        u.extend_from_slice(row);
        let sumsq = row.iter().map(|x| x * x).sum::<f64>();
        self.exact[c] = Some(ExactRow { u, sumsq });
        Ok(())
    }

    /// Appends to `row` (candidate c) the entries of the hypotheticals it lacks, with the
    /// arithmetic of `ConditionalCovariance`'s append.
    fn bring_up_to_date(&self, c: usize, row: &mut ExactRow) -> Result<(), GpError> {
        let gp = self.gp;
        let (n, d) = (gp.len(), gp.dim());
        let point = &self.embedded[c * d..(c + 1) * d];
        let dot = |a: &[f64], b: &[f64]| -> f64 { (0..n).map(|i| a[i] * b[i]).sum() };
        for t in row.u.len() - n..self.factor.len() {
            let hs = &self.hyp_embedded[t * d..(t + 1) * d];
            let ws = &self.hyp_whitened[t * n..(t + 1) * n];
            let lrow = self.factor.row(t);
            let k = gp.kernel.eval_embedded(hs, point);
            let first = k - dot(ws, &row.u[..n]);
            let s: f64 = lrow[..t]
                .iter()
                .zip(&row.u[n..n + t])
                .map(|(a, b)| a * b)
                .sum();
            let value = (first - s) / lrow[t];
            check_finite_slice("conditional covariance", &[value])?;
            row.u.push(value);
            row.sumsq += value * value;
        }
        Ok(())
    }

    /// Conditions on candidate j (current, just picked) as a hypothetical observation.
    fn choose(&mut self, j: usize) -> Result<(), GpError> {
        let gp = self.gp;
        let (n, d, t) = (gp.len(), gp.dim(), self.factor.len());
        let row = self.exact[j].as_ref().expect("picked candidates are exact");
        let w = &row.u[..n];
        let point = &self.embedded[j * d..(j + 1) * d];
        let dot = |a: &[f64], b: &[f64]| -> f64 { (0..n).map(|i| a[i] * b[i]).sum() };
        let cross: Vec<f64> = (0..t)
            .map(|s| {
                let hs = &self.hyp_embedded[s * d..(s + 1) * d];
                let ws = &self.hyp_whitened[s * n..(s + 1) * n];
                gp.kernel.eval_embedded(point, hs) - dot(w, ws)
            })
            .collect();
        let var = gp.kernel.prior_variance() - dot(w, w);
        // The same sum as ConditionalCovariance's append (noise, then nugget + jitter).
        let diag = var.max(0.0) + self.noise_var + (gp.hyper.nugget + gp.jitter);
        self.factor.push(&cross, diag)?;
        self.hyp_embedded.extend_from_slice(point);
        let w = w.to_vec();
        self.hyp_whitened.extend_from_slice(&w);
        self.chosen[j] = true;
        Ok(())
    }
}

/// Round-off allowance between a local bound and an exact variance: C's condition number is at
/// most (n s + max extra) / min extra, extra = noise + nugget + jitter of an observation.
fn bound_margin(gp: &ExactGp) -> f64 {
    let s = gp.kernel.prior_variance();
    let extra = |v: f64| v + gp.hyper.nugget + gp.jitter;
    let (lo, hi) = gp
        .noise_var
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(lo, hi), &v| {
            (lo.min(extra(v)), hi.max(extra(v)))
        });
    if gp.is_empty() {
        return s * 1e-9;
    }
    let cond = (gp.len() as f64 * s + hi) / lo;
    let margin = s * (1e-9 + 1e3 * f64::EPSILON * cond);
    if margin.is_finite() { margin } else { s }
}

/// The data points sorted along the scaled coordinate of widest spread, for nearest-point
/// queries that scan only the slab the current k-th nearest distance allows.
struct NearestIndex {
    axis: usize,
    /// Data indices by (coordinate on `axis`, index).
    order: Vec<usize>,
    /// The coordinates on `axis` in that order.
    keys: Vec<f64>,
}

impl NearestIndex {
    fn new(gp: &ExactGp) -> Self {
        let (n, d) = (gp.len(), gp.dim());
        let coord = |i: usize, a: usize| gp.x_scaled[i * d + a];
        let spread = |a: usize| {
            let (lo, hi) = (0..n).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), i| {
                (lo.min(coord(i, a)), hi.max(coord(i, a)))
            });
            hi - lo
        };
        let axis = (0..d)
            .max_by(|&a, &b| spread(a).total_cmp(&spread(b)))
            .unwrap_or(0);
        let mut order: Vec<usize> = (0..n).collect();
        if d > 0 {
            order.sort_by(|&i, &j| coord(i, axis).total_cmp(&coord(j, axis)).then(i.cmp(&j)));
        }
        let keys = if d > 0 {
            order.iter().map(|&i| coord(i, axis)).collect()
        } else {
            vec![0.0; n]
        };
        NearestIndex { axis, order, keys }
    }

    /// The k data points nearest to `point` by squared scaled distance, ties to the lower index,
    /// sorted by (distance, index): what a scan of every point keeping the k smallest gives.
    /// Walks outwards from `point` along the axis and stops once the gap on the axis alone
    /// exceeds the k-th distance (a squared distance is at least its axis term, in floating
    /// point too: the terms are non-negative).
    fn nearest(&self, gp: &ExactGp, point: &[f64], k: usize) -> Vec<(f64, usize)> {
        let (n, d) = (gp.len(), gp.dim());
        let mut near: Vec<(f64, usize)> = Vec::with_capacity(k + 1);
        let x = if d > 0 { point[self.axis] } else { 0.0 };
        let at = self.keys.partition_point(|&v| v < x);
        let (mut down, mut up) = (at, at);
        loop {
            let gap_down = (down > 0).then(|| x - self.keys[down - 1]);
            let gap_up = (up < n).then(|| self.keys[up] - x);
            let (gap, pos) = match (gap_down, gap_up) {
                (Some(g), Some(h)) if g <= h => (g, down - 1),
                (_, Some(h)) => (h, up),
                (Some(g), None) => (g, down - 1),
                (None, None) => break,
            };
            if near.len() == k && gap * gap > near[k - 1].0 {
                break;
            }
            if pos < at {
                down -= 1;
            } else {
                up += 1;
            }
            let i = self.order[pos];
            let xi = &gp.x_scaled[i * d..(i + 1) * d];
            let dist: f64 = xi.iter().zip(point).map(|(a, b)| (a - b) * (a - b)).sum();
            let key = (dist, i);
            let lexi = |a: &(f64, usize), b: &(f64, usize)| a.0 < b.0 || (a.0 == b.0 && a.1 < b.1);
            if near.len() == k && !lexi(&key, &near[k - 1]) {
                continue;
            }
            let slot = near.partition_point(|e| lexi(e, &key));
            near.insert(slot, key);
            near.truncate(k);
        }
        near
    }
}

/// An upper bound of Sigma_D(c, c): the variance of c given its [`LOCAL_POINTS`] nearest data
/// points (in the kernel's scaled coordinates, where the Matérn kernel decreases with
/// distance), the prior variance when there is no data or that small system is not SPD.
fn local_bound(gp: &ExactGp, index: &NearestIndex, point: &[f64]) -> f64 {
    let (n, d) = (gp.len(), gp.dim());
    let s = gp.kernel.prior_variance();
    let k = LOCAL_POINTS.min(n);
    if k == 0 {
        return s;
    }
    // The k nearest data points, by squared scaled distance, kept sorted.
    let near = index.nearest(gp, point, k);
    // Lower Cholesky of C_SS (row-major), then z = L^-1 k_S: bound = s - |z|^2.
    let mut l = vec![0.0; k * k];
    for a in 0..k {
        let ia = near[a].1;
        let xa = &gp.x_scaled[ia * d..(ia + 1) * d];
        for b in 0..=a {
            let ib = near[b].1;
            let xb = &gp.x_scaled[ib * d..(ib + 1) * d];
            let mut v = gp.kernel.eval_embedded(xa, xb);
            if a == b {
                v += gp.noise_var[ia] + gp.hyper.nugget + gp.jitter;
            }
            for r in 0..b {
                v -= l[a * k + r] * l[b * k + r];
            }
            if a == b {
                if !(v > 0.0 && v.is_finite()) {
                    return s;
                }
                l[a * k + a] = v.sqrt();
            } else {
                l[a * k + b] = v / l[b * k + b];
            }
        }
    }
    let mut z = vec![0.0; k];
    let mut sumsq = 0.0;
    for a in 0..k {
        let ia = near[a].1;
        let mut v = gp
            .kernel
            .eval_embedded(&gp.x_scaled[ia * d..(ia + 1) * d], point);
        for r in 0..a {
            v -= l[a * k + r] * z[r];
        }
        z[a] = v / l[a * k + a];
        sumsq += z[a] * z[a];
    }
    let bound = s - sumsq;
    if bound.is_finite() {
        bound.clamp(0.0, s)
    } else {
        s
    }
}

#[cfg(test)]
mod lazy_tests {
    use faer::Mat;

    use super::*;
    use crate::gp::{ConditionalCovariance, Hyperparameters, MeanSpec};

    /// The plain greedy: every candidate's variance, conditioned step by step.
    fn plain(gp: &ExactGp, cands: MatRef<'_, f64>, count: usize, noise: f64) -> Vec<usize> {
        let mut cv = ConditionalCovariance::new(gp, cands, count).unwrap();
        let mut chosen: Vec<usize> = Vec::new();
        for _ in 0..count {
            let v = cv.variances();
            let mut best: Option<usize> = None;
            for (j, &x) in v.iter().enumerate() {
                if !chosen.contains(&j) && best.is_none_or(|b| x > v[b]) {
                    best = Some(j);
                }
            }
            let j = best.unwrap();
            chosen.push(j);
            cv.condition_on_candidate(j, noise).unwrap();
        }
        chosen
    }

    /// The lazy selection whatever the data's size.
    fn lazily(gp: &ExactGp, cands: MatRef<'_, f64>, count: usize, noise: f64) -> Vec<usize> {
        let lazy = LazySelection::new(gp, gp.kernel.scaled_rows(cands), count, noise);
        lazy.select(count, std::time::Instant::now(), &WorkBudget::unlimited())
            .unwrap()
    }

    /// A grid of candidates (column, range) and a GP on every `every`-th of them, plus a few
    /// repeated points (ties and near-singular data).
    fn case(side: usize, every: usize, lengthscale: f64, noise: f64) -> (ExactGp, Mat<f64>) {
        let cands = Mat::from_fn(side * side, 2, |i, k| {
            if k == 0 {
                (i / side) as f64
            } else {
                (i % side) as f64
            }
        });
        let data: Vec<usize> = (0..side * side).step_by(every).collect();
        let mut x = Mat::from_fn(data.len(), 2, |i, k| cands[(data[i], k)]);
        x.resize_with(data.len() + 2, 2, |i, k| cands[(data[i - data.len()], k)]);
        let n = x.nrows();
        let y: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let hyper = Hyperparameters {
            outputscale: 4.0,
            lengthscales: vec![lengthscale, lengthscale * 1.5],
            nugget: 1e-6,
        };
        let gp = ExactGp::new(hyper, MeanSpec::Data, x.as_ref(), &y, &vec![noise; n]).unwrap();
        (gp, cands)
    }

    #[test]
    fn lazy_and_direct_selections_pick_what_the_plain_greedy_picks() {
        for (side, every, lengthscale, noise) in [
            (30, 7, 3.0, 0.25),
            (30, 13, 1.0, 0.25),
            (25, 3, 8.0, 1e-4),
            (40, 97, 2.0, 0.5),
            (12, 1, 2.0, 0.1),
        ] {
            let (gp, cands) = case(side, every, lengthscale, noise);
            for count in [1, 4, 9] {
                let unlimited = &WorkBudget::unlimited();
                let expected = plain(&gp, cands.as_ref(), count, 0.3);
                let lazy = lazily(&gp, cands.as_ref(), count, 0.3);
                let cov = ConditionalCovariance::new(&gp, cands.as_ref(), count).unwrap();
                let direct = select_directly(cov, count, 0.3, unlimited).unwrap();
                let chosen = select_max_variance_within(&gp, cands.as_ref(), count, 0.3, unlimited);
                let case = format!("side {side}, every {every}, count {count}");
                assert_eq!(lazy, expected, "lazy: {case}");
                assert_eq!(direct, expected, "direct: {case}");
                assert_eq!(chosen.unwrap(), expected, "{case}");
            }
        }
    }

    /// The slab walk of [`NearestIndex`] finds the k nearest points a full scan keeps, in the
    /// same order, ties (the grid's equal distances and repeated points) included.
    #[test]
    fn nearest_index_matches_the_full_scan() {
        for (side, every) in [(30, 7), (25, 3), (12, 1), (40, 97)] {
            let (gp, cands) = case(side, every, 2.0, 0.25);
            let (n, d) = (gp.len(), gp.dim());
            let index = NearestIndex::new(&gp);
            let embedded = gp.kernel.scaled_rows(cands.as_ref());
            for c in (0..cands.nrows()).step_by(7) {
                let point = &embedded[c * d..(c + 1) * d];
                let k = LOCAL_POINTS.min(n);
                let mut all: Vec<(f64, usize)> = (0..n)
                    .map(|i| {
                        let x = &gp.x_scaled[i * d..(i + 1) * d];
                        (x.iter().zip(point).map(|(a, b)| (a - b) * (a - b)).sum(), i)
                    })
                    .collect();
                all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                all.truncate(k);
                assert_eq!(
                    index.nearest(&gp, point, k),
                    all,
                    "side {side}, candidate {c}"
                );
            }
        }
    }

    #[test]
    fn lazy_selection_without_data_takes_the_lowest_indices() {
        let hyper = Hyperparameters {
            outputscale: 2.0,
            lengthscales: vec![1.0],
            nugget: 0.01,
        };
        let gp = ExactGp::new(
            hyper,
            MeanSpec::Fixed(0.0),
            Mat::zeros(0, 1).as_ref(),
            &[],
            &[],
        )
        .unwrap();
        let cands = Mat::from_fn(10, 1, |i, _| i as f64 * 10.0);
        let got = lazily(&gp, cands.as_ref(), 3, 0.1);
        assert_eq!(got, plain(&gp, cands.as_ref(), 3, 0.1));
        let direct =
            select_max_variance_within(&gp, cands.as_ref(), 3, 0.1, &WorkBudget::unlimited());
        assert_eq!(direct.unwrap(), got);
        // Spaced far apart: each pick lowers its neighbours a little, ties go to the lowest.
        assert_eq!(got, vec![0, 2, 4]);
    }

    #[test]
    fn lazy_selection_rejects_more_picks_than_candidates() {
        let (gp, _) = case(5, 2, 1.0, 0.25);
        let cands = Mat::from_fn(2, 2, |i, _| i as f64);
        let err = select_max_variance_within(&gp, cands.as_ref(), 3, 0.1, &WorkBudget::unlimited());
        assert!(matches!(
            err,
            Err(GpError::IndexOutOfRange { index: 3, len: 2 })
        ));
    }

    /// A column of the blocked solve does not depend on the block it is solved in (from two
    /// columns on; one column takes another path): the lazy selection whitens other blocks
    /// than the plain one and must see the same numbers.
    #[test]
    fn whitened_rows_do_not_depend_on_the_block() {
        let (gp, cands) = case(30, 7, 3.0, 0.25);
        let (n, m) = (gp.len(), cands.nrows());
        let embedded = gp.kernel.scaled_rows(cands.as_ref());
        let mut all = vec![0.0; m * n];
        whiten_into(&gp, &embedded, &mut all, n, &WorkBudget::unlimited()).unwrap();
        for (start, width) in [(5, 2), (5, 3), (100, 32), (777, 17), (128, 128), (3, 64)] {
            let mut part = vec![0.0; width * n];
            whiten_into(
                &gp,
                &embedded[start * 2..(start + width) * 2],
                &mut part,
                n,
                &WorkBudget::unlimited(),
            )
            .unwrap();
            assert_eq!(
                part,
                all[start * n..(start + width) * n],
                "{start} + {width}"
            );
        }
    }
}
