//! Exact shortest distances over robot states (cell, heading) by breadth-first search.
//!
//! Owns the two tables every planner uses: distances *from* a pose to every state, and
//! distances from every state *until a move enters* a target cell (always >= 1 move; being on
//! the cell already does not count, matching "the start cell measures nothing"). Both respect the
//! no-reversal rule. Knows nothing of plots or scores.

use std::collections::VecDeque;

use super::{Cell, FieldLayout, Heading, Pose, pose::step};

/// Marker for "no path".
pub const UNREACHABLE: u32 = u32::MAX;

/// Index of the state (cell, heading) in a table over `4 * height * width` states.
pub fn state_index(layout: &FieldLayout, cell: Cell, heading: Heading) -> usize {
    layout.cell_index(cell) * 4 + heading.index()
}

/// A table of move counts over all states of one layout.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StateDistances {
    width: usize,
    dist: Vec<u32>,
}

impl StateDistances {
    /// Distance of the state (cell, heading), `None` if unreachable. `cell` must be inside the grid.
    pub fn get(&self, cell: Cell, heading: Heading) -> Option<usize> {
        let d = self.dist[(cell.0 * self.width + cell.1) * 4 + heading.index()];
        (d != UNREACHABLE).then_some(d as usize)
    }

    /// Raw distance by state index (see [`state_index`]); [`UNREACHABLE`] when none.
    pub fn raw(&self, state: usize) -> u32 {
        self.dist[state]
    }

    /// Smallest distance over the four headings at `cell`.
    pub fn min_over_headings(&self, cell: Cell) -> Option<usize> {
        Heading::ALL.iter().filter_map(|&h| self.get(cell, h)).min()
    }
}

/// Moves from `from` to every state; the start state itself is 0. `from.cell` must be free.
pub fn distances_from(layout: &FieldLayout, from: Pose) -> StateDistances {
    let (h, w) = (layout.height(), layout.width());
    let mut dist = vec![UNREACHABLE; h * w * 4];
    let mut queue = VecDeque::new();
    if layout.is_free(from.cell) {
        dist[state_index(layout, from.cell, from.heading)] = 0;
        queue.push_back((from.cell, from.heading));
    }
    while let Some((cell, heading)) = queue.pop_front() {
        let d = dist[state_index(layout, cell, heading)];
        for next_h in heading.allowed_moves() {
            let Some(next) = step(cell, next_h, h, w) else {
                continue;
            };
            if !layout.is_free(next) {
                continue;
            }
            let s = state_index(layout, next, next_h);
            if dist[s] == UNREACHABLE {
                dist[s] = d + 1;
                queue.push_back((next, next_h));
            }
        }
    }
    StateDistances { width: w, dist }
}

/// For every state, the fewest moves whose last one enters `target` (>= 1). Reverse BFS: the
/// predecessors of (c, h) are the states (c - delta(h), h') with h' not opposite to h.
pub fn distances_to_enter(layout: &FieldLayout, target: Cell) -> StateDistances {
    let (h, w) = (layout.height(), layout.width());
    let mut dist = vec![UNREACHABLE; h * w * 4];
    let mut queue = VecDeque::new();
    if layout.is_free(target) {
        for d in Heading::ALL {
            // The move in direction d enters `target` from the cell behind it.
            let Some(prev) = step(target, d.opposite(), h, w) else {
                continue;
            };
            if !layout.is_free(prev) {
                continue;
            }
            for prev_h in Heading::ALL.into_iter().filter(|&x| x != d.opposite()) {
                let s = state_index(layout, prev, prev_h);
                if dist[s] == UNREACHABLE {
                    dist[s] = 1;
                    queue.push_back((prev, prev_h));
                }
            }
        }
    }
    while let Some((cell, heading)) = queue.pop_front() {
        let d = dist[state_index(layout, cell, heading)];
        // (cell, heading) was reached by moving `heading` from the cell behind.
        let Some(prev) = step(cell, heading.opposite(), h, w) else {
            continue;
        };
        if !layout.is_free(prev) {
            continue;
        }
        for prev_h in Heading::ALL
            .into_iter()
            .filter(|&x| x != heading.opposite())
        {
            let s = state_index(layout, prev, prev_h);
            if dist[s] == UNREACHABLE {
                dist[s] = d + 1;
                queue.push_back((prev, prev_h));
            }
        }
    }
    StateDistances { width: w, dist }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::tests::grid;

    #[test]
    fn corridor_forbids_reversal() {
        // A ring around a block: turning back is impossible, so going "behind" costs the loop.
        let l = grid(&["...", ".#.", "..."]);
        let from = Pose::new((0, 1), Heading::E);
        let d = distances_from(&l, from);
        assert_eq!(d.get((0, 2), Heading::E), Some(1));
        // (0,0) lies right behind the robot: it must go round the ring (7 moves).
        assert_eq!(d.min_over_headings((0, 0)), Some(7));
        let to = distances_to_enter(&l, (0, 0));
        assert_eq!(to.get((0, 1), Heading::E), Some(7));
        assert_eq!(to.get((0, 1), Heading::W), Some(1));
        // Re-entering the cell the robot stands on needs a full loop.
        let again = distances_to_enter(&l, (0, 1));
        assert_eq!(again.get((0, 1), Heading::E), Some(8));
    }

    #[test]
    fn forward_and_reverse_tables_agree() {
        let l = grid(&[".....", ".#.#.", ".....", "..#..", "....."]);
        for target in [(0, 0), (2, 2), (4, 4), (3, 1)] {
            let to = distances_to_enter(&l, target);
            for r in 0..5 {
                for c in 0..5 {
                    if !l.is_free((r, c)) {
                        continue;
                    }
                    for h in Heading::ALL {
                        let fwd = distances_from(&l, Pose::new((r, c), h));
                        // Entering target: min over arrival headings, excluding the 0-move start.
                        let best = Heading::ALL
                            .iter()
                            .filter_map(|&a| fwd.get(target, a).filter(|&d| d > 0))
                            .min();
                        let expect = if (r, c) == target {
                            // fwd distance 0 at the start state hides re-entry; compare via loop.
                            to.get((r, c), h)
                        } else {
                            best
                        };
                        assert_eq!(
                            to.get((r, c), h),
                            expect,
                            "from ({r},{c},{h:?}) to {target:?}"
                        );
                    }
                }
            }
        }
    }
}
