//! The order the Vecchia likelihood conditions the observations in: max-min (Guinness 2018,
//! GpGp's `order_maxmin`). A seeded random first observation, then repeatedly the observation
//! farthest (in the lengthscale-scaled inputs) from every one chosen before it, ties to the
//! smaller index. Early observations spread over the whole field and each later one has
//! earlier neighbours on every side, which makes the likelihood far closer to the exact one at
//! a given conditioning-set size than a random order.
//!
//! The lazy algorithm: every unchosen observation keeps its squared distance to the chosen set
//! in a max-heap (stale entries skipped when popped). Choosing p can only lower the distances of
//! the observations within p's own distance to the set, which the kd-tree finds; on a
//! quasi-uniform set that is O(n / k) observations at step k, O(n log n) in all.

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::likelihood::CHECK_EVERY;
use super::tree::KdTree;
use crate::gp::GpError;
use crate::work::WorkBudget;

fn distance2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// The max-min order (rank -> observation) of the row-major points `x_scaled` (`d` coordinates
/// each), its first observation drawn with `seed`; checks `budget` every few hundred ranks.
pub(super) fn maxmin_order(
    x_scaled: &[f64],
    d: usize,
    seed: u64,
    budget: &WorkBudget,
) -> Result<Vec<usize>, GpError> {
    let n = x_scaled.len().checked_div(d).unwrap_or(0);
    if n == 0 {
        return Ok(Vec::new());
    }
    let point = |i: usize| &x_scaled[i * d..(i + 1) * d];
    let first = ChaCha8Rng::seed_from_u64(seed).random_range(0..n);
    // squared distances are >= 0, where the bit patterns order as the values
    let mut to_chosen: Vec<f64> = (0..n).map(|i| distance2(point(i), point(first))).collect();
    let mut chosen = vec![false; n];
    chosen[first] = true;
    let mut heap: BinaryHeap<(u64, Reverse<usize>)> = (0..n)
        .filter(|&i| i != first)
        .map(|i| (to_chosen[i].to_bits(), Reverse(i)))
        .collect();
    let tree = KdTree::new(x_scaled, d, &vec![0; n]);
    let mut order = Vec::with_capacity(n);
    order.push(first);
    let mut near = Vec::new();
    while let Some((bits, Reverse(p))) = heap.pop() {
        if chosen[p] || bits != to_chosen[p].to_bits() {
            continue;
        }
        if order.len() % CHECK_EVERY == 0 {
            budget.check()?;
        }
        chosen[p] = true;
        order.push(p);
        near.clear();
        tree.within(point(p), to_chosen[p], &mut near);
        for &j in &near {
            if chosen[j] {
                continue;
            }
            let r2 = distance2(point(j), point(p));
            if r2 < to_chosen[j] {
                to_chosen[j] = r2;
                heap.push((r2.to_bits(), Reverse(j)));
            }
        }
    }
    debug_assert_eq!(order.len(), n);
    Ok(order)
}

#[cfg(test)]
mod tests {
    use super::super::tree::tests::tied_grid;
    use super::*;

    /// The quadratic definition: each next point the farthest from the chosen, ties to the
    /// smaller index.
    fn brute(points: &[f64], d: usize, first: usize) -> Vec<usize> {
        let n = points.len() / d;
        let p = |i: usize| &points[i * d..(i + 1) * d];
        let mut to_chosen: Vec<f64> = (0..n).map(|i| distance2(p(i), p(first))).collect();
        let mut chosen = vec![false; n];
        chosen[first] = true;
        let mut order = vec![first];
        while order.len() < n {
            let next = (0..n)
                .filter(|&i| !chosen[i])
                .max_by(|&a, &b| to_chosen[a].total_cmp(&to_chosen[b]).then(b.cmp(&a)))
                .expect("an unchosen point");
            chosen[next] = true;
            order.push(next);
            for (i, r2) in to_chosen.iter_mut().enumerate() {
                *r2 = r2.min(distance2(p(i), p(next)));
            }
        }
        order
    }

    #[test]
    fn maxmin_order_equals_the_quadratic_definition_with_ties_and_duplicates() {
        // a grid (many equal distances), a jittered covariate and repeated points
        let d = 3;
        let mut points = tied_grid(400, 20);
        points.extend_from_within(..15);
        for seed in [0, 5] {
            let order = maxmin_order(&points, d, seed, &WorkBudget::unlimited()).unwrap();
            assert_eq!(order, brute(&points, d, order[0]), "seed {seed}");
        }
        let empty = maxmin_order(&[], d, 0, &WorkBudget::unlimited()).unwrap();
        assert!(empty.is_empty());
    }
}
