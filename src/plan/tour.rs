//! The shortest tour of a batch (DESIGN.md 5.3): c_min, the fewest moves of a no-reversal path
//! from the pose that enters every waypoint, as the best over the orders of the waypoints of
//! pose-to-pose distances that carry the arrival heading; and the fewest moves still needed from
//! any waypoint pose over any set of waypoints left, which keeps every leg of the segmented
//! planner within c_min + slack.
//!
//! Distances: one BFS over (cell, heading) from the start pose and one from every waypoint in
//! every heading; "enter waypoint w heading h" costs 1 + the best state behind w (so a waypoint
//! under the start pose counts only when it is re-entered). The shortest path through the batch
//! first-enters its waypoints in some order, and between two first entries it is at least the
//! pose-to-pose distance; chaining shortest legs in that order attains it, so c_min is the best
//! order's sum. Up to [`EXACT_TOUR_WAYPOINTS`] waypoints a dynamic programme over subsets (every
//! order, with the arrival heading carried) gives it exactly; beyond, the best order that a
//! nearest-neighbour start and or-opt moves find is an upper bound, and the plan says so
//! (`c_min_exact: false`). Owns no path and no score.

use super::{PlanError, checkpoint};
use crate::field::distance::UNREACHABLE;
use crate::field::pose::step;
use crate::field::{Cell, Field, Heading, Pose, StateDistances, distances_from};
use crate::work::WorkBudget;

/// Batches up to this size get the exact c_min (a table of 2^p x 4p entries).
pub(crate) const EXACT_TOUR_WAYPOINTS: usize = 12;
/// Passes of or-opt moves over a large batch's order.
const IMPROVEMENT_PASSES: usize = 20;

const PHASE: &str = "computing the shortest tour through the waypoints";

/// Where a leg starts: the request's pose, or a waypoint just entered with a heading.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum At {
    Start,
    Waypoint(usize, Heading),
}

/// The batch's distance tables and c_min (see the module doc).
pub(crate) struct Tour {
    p: usize,
    /// [j * 4 + h]: moves from the start pose until a move enters waypoint j heading h.
    from_start: Vec<u32>,
    /// [(i * 4 + h) * 4p + j * 4 + h']: moves from waypoint i heading h until entering j heading h'.
    between: Vec<u32>,
    /// Exact batches: [left * 4p + i * 4 + h] = fewest moves from waypoint i heading h that enter
    /// every waypoint of the bit set `left` (i not in it). Empty for large batches.
    to_go: Vec<u32>,
    /// Large batches: the order the tour follows.
    order: Vec<usize>,
    /// Fewest moves from the pose through the batch (an upper bound when `!exact`).
    pub c_min: usize,
    /// Whether `c_min` is the exact minimum over all orders.
    pub exact: bool,
}

fn add(a: u32, b: u32) -> u32 {
    if a == UNREACHABLE || b == UNREACHABLE {
        UNREACHABLE
    } else {
        a + b
    }
}

/// Bits of a set, lowest first.
fn bits(mut set: u64) -> impl Iterator<Item = usize> {
    std::iter::from_fn(move || {
        (set != 0).then(|| {
            let i = set.trailing_zeros() as usize;
            set &= set - 1;
            i
        })
    })
}

/// Moves from the pose of `table` until a move enters `cell` heading `h` (>= 1).
fn moves_to_enter(field: &Field, table: &StateDistances, cell: Cell, h: Heading) -> u32 {
    let layout = field.layout();
    let Some(behind) = step(cell, h.opposite(), layout.height(), layout.width()) else {
        return UNREACHABLE;
    };
    if !layout.is_free(behind) {
        return UNREACHABLE;
    }
    Heading::ALL
        .iter()
        .filter(|&&before| before != h.opposite())
        .filter_map(|&before| table.get(behind, before))
        .min()
        .map_or(UNREACHABLE, |d| d as u32 + 1)
}

impl Tour {
    /// The tour of the waypoints at `cells` from `start`; [`PlanError::NoPathFound`] when no path
    /// enters them all.
    pub(crate) fn new_within(
        field: &Field,
        start: Pose,
        cells: &[Cell],
        budget: &WorkBudget,
    ) -> Result<Self, PlanError> {
        let p = cells.len();
        if p > 64 {
            return Err(PlanError::InvalidRequest {
                reason: "more than 64 waypoints".into(),
            });
        }
        let layout = field.layout();
        let row = |table: &StateDistances| -> Vec<u32> {
            cells
                .iter()
                .flat_map(|&c| Heading::ALL.map(|h| moves_to_enter(field, table, c, h)))
                .collect()
        };
        checkpoint(budget, PHASE)?;
        let from_start = row(&distances_from(layout, start));
        let mut between = Vec::with_capacity(16 * p * p);
        for &c in cells {
            for h in Heading::ALL {
                checkpoint(budget, PHASE)?;
                between.extend(row(&distances_from(layout, Pose::new(c, h))));
            }
        }
        let mut tour = Tour {
            p,
            from_start,
            between,
            to_go: Vec::new(),
            order: Vec::new(),
            c_min: 0,
            exact: p <= EXACT_TOUR_WAYPOINTS,
        };
        let all = if p == 64 { u64::MAX } else { (1u64 << p) - 1 };
        if tour.exact {
            tour.to_go = tour.exact_to_go(budget)?;
        } else {
            tour.order = tour.best_order_found(budget)?;
        }
        let c_min = match tour.next_target(At::Start, all) {
            Some(j) => tour.leg_min(At::Start, j, &tour.tails(j, all & !(1 << j))),
            None => UNREACHABLE,
        };
        if c_min == UNREACHABLE {
            return Err(PlanError::NoPathFound { candidates: 0 });
        }
        tour.c_min = c_min as usize;
        Ok(tour)
    }

    /// Moves from `at` until a move enters waypoint j heading `h`.
    fn moves(&self, at: At, j: usize, h: usize) -> u32 {
        match at {
            At::Start => self.from_start[j * 4 + h],
            At::Waypoint(i, hi) => self.between[(i * 4 + hi.index()) * 4 * self.p + j * 4 + h],
        }
    }

    /// The exact table of moves still to go (see [`Tour::to_go`]): subsets in increasing order,
    /// each from the smaller ones.
    fn exact_to_go(&self, budget: &WorkBudget) -> Result<Vec<u32>, PlanError> {
        let states = 4 * self.p;
        let mut t = vec![UNREACHABLE; (1usize << self.p) * states];
        t[..states].fill(0);
        for left in 1..1usize << self.p {
            if left.is_multiple_of(256) {
                checkpoint(budget, PHASE)?;
            }
            for i in (0..self.p).filter(|&i| left >> i & 1 == 0) {
                for h in 0..4 {
                    let from = &self.between[(i * 4 + h) * states..(i * 4 + h + 1) * states];
                    let mut best = UNREACHABLE;
                    for j in bits(left as u64) {
                        let rest = (left & !(1 << j)) * states;
                        for hj in 0..4 {
                            best = best.min(add(from[j * 4 + hj], t[rest + j * 4 + hj]));
                        }
                    }
                    t[left * states + i * 4 + h] = best;
                }
            }
        }
        Ok(t)
    }

    /// Fewest moves from `at` entering the waypoints of `seq` in that order.
    fn along(&self, at: At, seq: impl IntoIterator<Item = usize>) -> u32 {
        let mut seq = seq.into_iter();
        let Some(first) = seq.next() else { return 0 };
        let mut cost: [u32; 4] = std::array::from_fn(|h| self.moves(at, first, h));
        let mut last = first;
        for j in seq {
            cost = std::array::from_fn(|hj| {
                (0..4)
                    .map(|h| {
                        add(
                            cost[h],
                            self.moves(At::Waypoint(last, Heading::from_index(h)), j, hj),
                        )
                    })
                    .min()
                    .unwrap_or(UNREACHABLE)
            });
            last = j;
        }
        cost.into_iter().min().unwrap_or(UNREACHABLE)
    }

    /// A large batch's order: nearest neighbour on the pose-to-pose distances, then or-opt moves
    /// (one waypoint to another place) while they shorten the tour.
    fn best_order_found(&self, budget: &WorkBudget) -> Result<Vec<usize>, PlanError> {
        let mut left: Vec<usize> = (0..self.p).collect();
        let mut order = Vec::with_capacity(self.p);
        let mut at = At::Start;
        while !left.is_empty() {
            let (k, h) = (0..left.len())
                .flat_map(|k| (0..4).map(move |h| (k, h)))
                .min_by_key(|&(k, h)| self.moves(at, left[k], h))
                .expect("left is not empty");
            let j = left.remove(k);
            at = At::Waypoint(j, Heading::from_index(h));
            order.push(j);
        }
        let mut best = self.along(At::Start, order.iter().copied());
        for _ in 0..IMPROVEMENT_PASSES {
            checkpoint(budget, PHASE)?;
            let mut improved = false;
            for from in 0..self.p {
                for to in (0..self.p).filter(|&to| to != from) {
                    let mut moved = order.clone();
                    let w = moved.remove(from);
                    moved.insert(to, w);
                    let cost = self.along(At::Start, moved.iter().copied());
                    if cost < best {
                        (best, order, improved) = (cost, moved, true);
                    }
                }
            }
            if !improved {
                break;
            }
        }
        Ok(order)
    }

    /// Fewest moves from waypoint i heading h that enter every waypoint of `left` (by the tour's
    /// order for a large batch).
    fn to_go(&self, left: u64, i: usize, h: Heading) -> u32 {
        if self.exact {
            self.to_go[left as usize * 4 * self.p + i * 4 + h.index()]
        } else {
            let seq = self.order.iter().copied().filter(|&j| left >> j & 1 == 1);
            self.along(At::Waypoint(i, h), seq)
        }
    }

    /// The waypoint of `left` a shortest way on from `at` enters first (the tour's order for a
    /// large batch); `None` when `left` is empty or unreachable.
    pub(crate) fn next_target(&self, at: At, left: u64) -> Option<usize> {
        if !self.exact {
            return self.order.iter().copied().find(|&j| left >> j & 1 == 1);
        }
        let mut best: Option<(u32, usize)> = None;
        for j in bits(left) {
            let cost = self.leg_min(at, j, &self.tails(j, left & !(1 << j)));
            if cost != UNREACHABLE && best.is_none_or(|(b, _)| cost < b) {
                best = Some((cost, j));
            }
        }
        best.map(|(_, j)| j)
    }

    /// Per arrival heading at waypoint j, the fewest moves still needed to enter every waypoint of
    /// `rest` afterwards ([`UNREACHABLE`] when none).
    pub(crate) fn tails(&self, j: usize, rest: u64) -> [u32; 4] {
        Heading::ALL.map(|h| self.to_go(rest, j, h))
    }

    /// Fewest moves from `at` entering waypoint j and then, by `tails`, the rest.
    pub(crate) fn leg_min(&self, at: At, j: usize, tails: &[u32; 4]) -> u32 {
        (0..4)
            .map(|h| add(self.moves(at, j, h), tails[h]))
            .min()
            .unwrap_or(UNREACHABLE)
    }
}
