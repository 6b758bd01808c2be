//! An exact k-nearest-neighbour search over points in the kernel's scaled coordinates: a static
//! kd-tree (median splits on the widest coordinate, bounding boxes for pruning) whose nodes also
//! know the smallest rank of the points below them, so that "the k nearest among the points
//! ranked before t" (the Vecchia conditioning sets) prunes whole subtrees of later points.
//!
//! Results are exact and deterministic: the k smallest (squared distance, point index) pairs in
//! lexicographic order, whatever the traversal order. Its leaves, in tree order, are compact
//! groups of nearby points (the prediction's tiles).

/// Points per leaf of a search tree.
const LEAF: usize = 16;
/// Marks a leaf in `Node::left`.
const NO_CHILD: usize = usize::MAX;

#[derive(Clone, Debug)]
struct Node {
    /// Range of `KdTree::perm` the node covers.
    start: usize,
    end: usize,
    /// Children (`NO_CHILD` for a leaf).
    left: usize,
    right: usize,
    /// Smallest rank of the points below.
    min_rank: usize,
}

/// A kd-tree over `n` points of `d` coordinates (row-major), each with a rank.
#[derive(Clone, Debug)]
pub(super) struct KdTree {
    d: usize,
    /// The points in tree order, row-major.
    points: Vec<f64>,
    /// Tree position -> point index.
    perm: Vec<usize>,
    /// Tree position -> rank.
    ranks: Vec<usize>,
    nodes: Vec<Node>,
    /// Per node: lower then upper corner of its bounding box (2 d entries).
    bounds: Vec<f64>,
    /// Most points a leaf holds (more only when they all coincide).
    leaf: usize,
}

/// The k nearest found so far, sorted by (squared distance, index).
pub(super) struct Nearest {
    k: usize,
    found: Vec<(f64, usize)>,
}

impl Nearest {
    /// Room for the `k` nearest.
    pub(super) fn new(k: usize) -> Self {
        Self {
            k,
            found: Vec::with_capacity(k + 1),
        }
    }

    /// The point indices found, nearest first.
    pub(super) fn indices(&self) -> impl Iterator<Item = usize> + '_ {
        self.found.iter().map(|&(_, i)| i)
    }

    /// The (squared distance, point index) pairs found, nearest first.
    pub(super) fn into_pairs(self) -> Vec<(f64, usize)> {
        self.found
    }

    /// The squared distance a candidate must not exceed to be worth looking at.
    fn bound(&self) -> f64 {
        if self.found.len() < self.k {
            f64::INFINITY
        } else {
            self.found.last().map_or(f64::INFINITY, |p| p.0)
        }
    }

    fn offer(&mut self, dist2: f64, index: usize) {
        let key = (dist2, index);
        if self.found.len() == self.k && self.found.last().is_none_or(|&last| !lex_less(key, last))
        {
            return;
        }
        let at = self.found.partition_point(|&p| lex_less(p, key));
        self.found.insert(at, key);
        self.found.truncate(self.k);
    }
}

fn lex_less(a: (f64, usize), b: (f64, usize)) -> bool {
    a.0 < b.0 || (a.0 == b.0 && a.1 < b.1)
}

impl KdTree {
    /// Builds the tree over `points` (row-major, `d` > 0 coordinates each); `ranks[i]` is point
    /// i's rank (any values when ranks are not used).
    pub(super) fn new(points: &[f64], d: usize, ranks: &[usize]) -> Self {
        Self::with_leaf(points, d, ranks, LEAF)
    }

    /// [`Self::new`] with leaves of at most `leaf` (> 0) points, unless they coincide.
    pub(super) fn with_leaf(points: &[f64], d: usize, ranks: &[usize], leaf: usize) -> Self {
        debug_assert!(d > 0 && leaf > 0);
        let n = points.len() / d;
        debug_assert_eq!(ranks.len(), n);
        let mut perm: Vec<usize> = (0..n).collect();
        let mut tree = KdTree {
            d,
            points: Vec::new(),
            perm: Vec::new(),
            ranks: Vec::new(),
            nodes: Vec::with_capacity(2 * n / leaf + 1),
            bounds: Vec::new(),
            leaf,
        };
        if n > 0 {
            tree.build(points, ranks, &mut perm, 0, n);
        }
        tree.points = perm
            .iter()
            .flat_map(|&i| points[i * d..(i + 1) * d].iter().copied())
            .collect();
        tree.ranks = perm.iter().map(|&i| ranks[i]).collect();
        tree.perm = perm;
        tree
    }

    /// Adds the node over `perm[start..end]` (and its subtree); returns its id.
    fn build(
        &mut self,
        points: &[f64],
        ranks: &[usize],
        perm: &mut [usize],
        start: usize,
        end: usize,
    ) -> usize {
        let d = self.d;
        let id = self.nodes.len();
        let mut lo = vec![f64::INFINITY; d];
        let mut hi = vec![f64::NEG_INFINITY; d];
        let mut min_rank = usize::MAX;
        for &i in &perm[start..end] {
            for k in 0..d {
                lo[k] = lo[k].min(points[i * d + k]);
                hi[k] = hi[k].max(points[i * d + k]);
            }
            min_rank = min_rank.min(ranks[i]);
        }
        self.nodes.push(Node {
            start,
            end,
            left: NO_CHILD,
            right: NO_CHILD,
            min_rank,
        });
        let axis = (0..d)
            .max_by(|&a, &b| (hi[a] - lo[a]).total_cmp(&(hi[b] - lo[b])))
            .unwrap_or(0);
        let spread = hi[axis] - lo[axis];
        self.bounds.extend_from_slice(&lo);
        self.bounds.extend_from_slice(&hi);
        if end - start <= self.leaf || spread <= 0.0 {
            return id;
        }
        let mid = start + (end - start) / 2;
        perm[start..end].select_nth_unstable_by(mid - start, |&a, &b| {
            points[a * d + axis]
                .total_cmp(&points[b * d + axis])
                .then(a.cmp(&b))
        });
        let left = self.build(points, ranks, perm, start, mid);
        let right = self.build(points, ranks, perm, mid, end);
        self.nodes[id].left = left;
        self.nodes[id].right = right;
        id
    }

    /// The point indices of every leaf, leaves in tree order (neighbouring leaves are near).
    pub(super) fn leaves(&self) -> impl Iterator<Item = &[usize]> + '_ {
        (self.nodes.iter())
            .filter(|node| node.left == NO_CHILD)
            .map(|node| &self.perm[node.start..node.end])
    }

    /// Squared distance from `q` to node `id`'s bounding box.
    fn box_distance2(&self, id: usize, q: &[f64]) -> f64 {
        let d = self.d;
        let b = &self.bounds[id * 2 * d..(id + 1) * 2 * d];
        let mut acc = 0.0;
        for k in 0..d {
            let t = (b[k] - q[k]).max(q[k] - b[d + k]).max(0.0);
            acc += t * t;
        }
        acc
    }

    /// Offers every point ranked below `rank_limit` that can still be among the nearest to `q`.
    pub(super) fn search(&self, q: &[f64], rank_limit: usize, out: &mut Nearest) {
        if !self.nodes.is_empty() {
            self.visit(0, q, rank_limit, out);
        }
    }

    /// Appends to `out` every point within squared distance `r2` of `q` (in tree order).
    pub(super) fn within(&self, q: &[f64], r2: f64, out: &mut Vec<usize>) {
        let mut stack = vec![0];
        while let Some(id) = stack.pop() {
            let Some(node) = self.nodes.get(id) else {
                continue;
            };
            if self.box_distance2(id, q) > r2 {
                continue;
            }
            if node.left != NO_CHILD {
                stack.extend([node.left, node.right]);
                continue;
            }
            let d = self.d;
            for pos in node.start..node.end {
                let p = &self.points[pos * d..(pos + 1) * d];
                if p.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() <= r2 {
                    out.push(self.perm[pos]);
                }
            }
        }
    }

    fn visit(&self, id: usize, q: &[f64], rank_limit: usize, out: &mut Nearest) {
        let node = &self.nodes[id];
        if node.min_rank >= rank_limit || self.box_distance2(id, q) > out.bound() {
            return;
        }
        if node.left == NO_CHILD {
            let d = self.d;
            for pos in node.start..node.end {
                if self.ranks[pos] >= rank_limit {
                    continue;
                }
                let p = &self.points[pos * d..(pos + 1) * d];
                let dist2: f64 = p.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum();
                out.offer(dist2, self.perm[pos]);
            }
            return;
        }
        let (a, b) = (node.left, node.right);
        let (first, second) = if self.box_distance2(a, q) <= self.box_distance2(b, q) {
            (a, b)
        } else {
            (b, a)
        };
        self.visit(first, q, rank_limit, out);
        self.visit(second, q, rank_limit, out);
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;

    /// Brute force: the k smallest (distance, index) among points ranked below the limit.
    fn brute(
        points: &[f64],
        d: usize,
        ranks: &[usize],
        q: &[f64],
        k: usize,
        limit: usize,
    ) -> Vec<usize> {
        let mut all: Vec<(f64, usize)> = (0..points.len() / d)
            .filter(|&i| ranks[i] < limit)
            .map(|i| {
                let p = &points[i * d..(i + 1) * d];
                (p.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum(), i)
            })
            .collect();
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        all.into_iter().take(k).map(|p| p.1).collect()
    }

    /// `n` points in 3 dimensions, row-major: a grid `columns` wide (many equal distances) and a
    /// jittered covariate.
    pub(in crate::gp::vecchia) fn tied_grid(n: usize, columns: usize) -> Vec<f64> {
        (0..n)
            .flat_map(|i| {
                [
                    (i % columns) as f64,
                    (i / columns) as f64,
                    ((i * 37) % 11) as f64 * 0.1,
                ]
            })
            .collect()
    }

    #[test]
    fn tree_search_equals_brute_force_with_ties_and_rank_limits() {
        let d = 3;
        let n = 700;
        let points = tied_grid(n, 25);
        let ranks: Vec<usize> = (0..n).map(|i| (i * 389) % n).collect();
        let tree = KdTree::new(&points, d, &ranks);
        for (t, k) in [
            (0, 5),
            (1, 5),
            (3, 10),
            (50, 7),
            (400, 30),
            (n, 12),
            (n, n + 5),
        ] {
            for qi in [0usize, 13, 333, 699] {
                let q = &points[qi * d..(qi + 1) * d];
                let mut near = Nearest::new(k);
                tree.search(q, t, &mut near);
                let got: Vec<usize> = near.indices().collect();
                assert_eq!(
                    got,
                    brute(&points, d, &ranks, q, k, t),
                    "t {t} k {k} q {qi}"
                );
            }
        }
        for r2 in [0.0, 1.0, 2.5, 40.0] {
            let q = &points[333 * d..334 * d];
            let mut got = Vec::new();
            tree.within(q, r2, &mut got);
            got.sort_unstable();
            let want: Vec<usize> = (0..n)
                .filter(|&i| {
                    let p = &points[i * d..(i + 1) * d];
                    p.iter().zip(q).map(|(a, b)| (a - b) * (a - b)).sum::<f64>() <= r2
                })
                .collect();
            assert_eq!(got, want, "radius^2 {r2}");
        }
    }
}
