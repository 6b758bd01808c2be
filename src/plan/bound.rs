//! The exact search's bound on what the rest of a path can still add (DESIGN.md 5.6).
//!
//! `edge_gain[e]` bounds the score of the observations of edge e given D, A* (and so given
//! anything more: conditioning only lowers entropy, so block subadditivity holds edge by edge;
//! the correlation inside a corridor, which dominates, is thus accounted for). The tables then
//! bound a completion by the best sum of edge gains over the edge sequences that *could* complete
//! the path, found by dynamic programming over (node, heading, moves left):
//! - up to [`MASK_GOAL_LIMIT`] goal waypoints ([`MaskTable`]): the state also carries which goals
//!   are done, and a sequence must enter every remaining one and stop at the last, exactly as a
//!   candidate does;
//! - more goals ([`GoalTable`]): one table per goal waypoint w for the sequences that end by
//!   entering w; a node with remaining goals R takes the max over R (a completion ends on a
//!   member of R). Looser: such a sequence need not visit the other members of R.
//!
//! Each table keeps, per state, only the window of move counts a search can ask for: below the
//! admissible cost-to-go no sequence exists (-inf), above budget - (fewest moves from the start to
//! the state) no search arrives. On a low-slack plan most windows are empty or narrow, so tables
//! stay small on large fields. Owns no search (see `search`).

use std::cmp::Reverse;
use std::collections::BinaryHeap;

use crate::field::Heading;
use crate::field::distance::UNREACHABLE;
use crate::gp::IncrementalCholesky;

use super::score::Scorer;
use super::space::{NO_OBS, OUT_OF_REGION, Space};
use super::{PlanError, checkpoint};
use crate::work::WorkBudget;

/// Goal counts up to this use the mask-aware table (2^k masks per state).
pub(crate) const MASK_GOAL_LIMIT: usize = 6;
/// Per-goal tables are kept while goals x states x (budget + 1) stays under this many entries.
const PER_GOAL_TABLE_ENTRIES: usize = 1 << 24;

const PHASE: &str = "building the bound tables";

/// Upper bounds on the score still to come; see the module doc.
pub(crate) struct FutureBound {
    pub edge_gain: Vec<f64>,
    tables: Tables,
    goal: u64,
}

enum Tables {
    Masks(MaskTable),
    Goals {
        tables: Vec<GoalTable>,
        /// Table of each waypoint index (usize::MAX when not a goal), all 0 with one shared table.
        table_of: Vec<usize>,
    },
}

impl FutureBound {
    #[cfg(test)]
    /// The bound of `space`, mask-aware up to `mask_goal_limit` goals (the search passes
    /// [`MASK_GOAL_LIMIT`]; tests compare both kinds).
    pub(crate) fn new(
        space: &Space<'_>,
        scorer: &mut Scorer,
        mask_goal_limit: usize,
    ) -> Result<Self, PlanError> {
        Self::new_within(space, scorer, mask_goal_limit, &WorkBudget::unlimited())
    }

    /// [`FutureBound::new`], checking `budget` while the tables are filled.
    pub(crate) fn new_within(
        space: &Space<'_>,
        scorer: &mut Scorer,
        mask_goal_limit: usize,
        budget: &WorkBudget,
    ) -> Result<Self, PlanError> {
        checkpoint(budget, PHASE)?;
        let edge_gain = edge_gains(space, scorer)?;
        checkpoint(budget, PHASE)?;
        let goals: Vec<usize> = (0..space.waypoints.len())
            .filter(|&w| space.goal >> w & 1 == 1)
            .collect();
        let tables = if goals.len() <= mask_goal_limit {
            Tables::Masks(MaskTable::build(space, &edge_gain, goals, budget)?)
        } else {
            let states = space.out.len() * 4;
            let per_goal = goals.len() * states * (space.budget + 1) <= PER_GOAL_TABLE_ENTRIES;
            let mut table_of = vec![usize::MAX; space.waypoints.len()];
            let ends: Vec<u64> = if per_goal {
                for (t, &w) in goals.iter().enumerate() {
                    table_of[w] = t;
                }
                goals.iter().map(|&w| 1u64 << w).collect()
            } else {
                for &w in &goals {
                    table_of[w] = 0;
                }
                vec![space.goal]
            };
            let tables = ends
                .iter()
                .map(|&e| GoalTable::build(space, &edge_gain, e, budget))
                .collect::<Result<_, _>>()?;
            Tables::Goals { tables, table_of }
        };
        Ok(FutureBound {
            edge_gain,
            tables,
            goal: space.goal,
        })
    }

    /// Bound on the score still to come from (node, heading) with `room` moves left when the
    /// waypoints of `visited` are done: 0 when no goal remains, -inf when no completion exists.
    #[inline]
    pub(crate) fn at(&self, node: u32, heading: Heading, room: usize, visited: u64) -> f64 {
        let mut remaining = self.goal & !visited;
        if remaining == 0 {
            return 0.0;
        }
        let (s, r) = (node as usize * 4 + heading.index(), room as u32);
        match &self.tables {
            Tables::Masks(t) => t.get(s * t.masks + t.compact(visited & self.goal), r),
            Tables::Goals { tables, .. } if tables.len() == 1 => tables[0].get(s, r),
            Tables::Goals { tables, table_of } => {
                let mut best = f64::NEG_INFINITY;
                while remaining != 0 {
                    let w = remaining.trailing_zeros() as usize;
                    remaining &= remaining - 1;
                    best = best.max(tables[table_of[w]].get(s, r));
                }
                best
            }
        }
    }
}

/// Per edge, an upper bound on the score of its observations given D and A* (see the module doc).
fn edge_gains(space: &Space<'_>, scorer: &mut Scorer) -> Result<Vec<f64>, PlanError> {
    let mut edge_gain = vec![0.0; space.edges.len()];
    let mut chol = IncrementalCholesky::with_capacity(16);
    let mut obs = Vec::with_capacity(16);
    let mut cross = Vec::with_capacity(16);
    for (e, edge) in space.edges.iter().enumerate() {
        if edge.corridor.contains(&OUT_OF_REGION) {
            continue; // never on a candidate
        }
        chol.truncate(0);
        obs.clear();
        let mut without_end = 0.0;
        for &o in &edge.corridor {
            without_end += scorer.push(&mut chol, &mut obs, o, &mut cross)?;
        }
        let mut with_end = without_end;
        // An end outside the region can only be a final waypoint's (static) first entry.
        if edge.end != NO_OBS && edge.end != OUT_OF_REGION {
            with_end += scorer.push(&mut chol, &mut obs, edge.end, &mut cross)?;
        }
        // The end is static when it is a waypoint entered for the first time: either may occur.
        let g = if edge.end_waypoint().is_some() {
            with_end.max(without_end)
        } else {
            with_end
        };
        edge_gain[e] = g.max(0.0) + 1e-9 * (1.0 + g.abs());
    }
    Ok(edge_gain)
}

/// One move of a table's sweep: the edge's gain, the target state, the length and the compact
/// goal bit its end sets (0 when none).
struct Move {
    gain: f64,
    target: usize,
    length: u32,
    goal_bit: usize,
}

/// The moves out of state s = (node, heading).
fn moves_from(space: &Space<'_>, edge_gain: &[f64], s: usize, bit_of: &[usize]) -> Vec<Move> {
    let (node, h) = (s / 4, Heading::from_index(s % 4));
    h.allowed_moves()
        .filter_map(|mv| {
            let e = space.out[node][mv.index()];
            (e != u32::MAX).then(|| {
                let edge = &space.edges[e as usize];
                Move {
                    gain: edge_gain[e as usize],
                    target: edge.target as usize * 4 + edge.heading.index(),
                    length: edge.length as u32,
                    goal_bit: edge.end_waypoint().map_or(0, |w| bit_of[w]),
                }
            })
        })
        .collect()
}

/// Windowed values over keys (a state, or a state and a goal mask): the entries for r in
/// [lo, hi] of each key, -inf below lo, never asked above hi.
struct Windows {
    lo: Vec<u32>,
    hi: Vec<u32>,
    offset: Vec<usize>,
    values: Vec<f64>,
}

impl Windows {
    /// `window(key)` = Some((lo, hi)) (possibly empty, hi < lo), or None: -inf everywhere.
    fn new(keys: usize, window: impl Fn(usize) -> Option<(u32, u32)>) -> Self {
        let (mut lo, mut hi, mut offset) = (vec![UNREACHABLE; keys], vec![0; keys], vec![0; keys]);
        let mut len = 0usize;
        for k in 0..keys {
            offset[k] = len;
            if let Some((l, h)) = window(k) {
                lo[k] = l;
                hi[k] = h;
                if h >= l {
                    len += (h - l + 1) as usize;
                }
            }
        }
        Windows {
            lo,
            hi,
            offset,
            values: vec![f64::NEG_INFINITY; len],
        }
    }

    #[inline]
    fn get(&self, k: usize, r: u32) -> f64 {
        if r < self.lo[k] {
            return f64::NEG_INFINITY;
        }
        if r > self.hi[k] {
            // Never asked (see the module doc); +inf keeps the bound valid if it were.
            debug_assert!(false, "future bound asked beyond its window");
            return f64::INFINITY;
        }
        self.values[self.offset[k] + (r - self.lo[k]) as usize]
    }

    /// Fills every window for r = 1..=budget in increasing r (a value depends only on smaller
    /// r): entry (k, r) = max(entry (k, r - 1), `step(self, k, r)`).
    fn fill(
        &mut self,
        budget: usize,
        work: &WorkBudget,
        step: impl Fn(&Windows, usize, u32) -> f64,
    ) -> Result<(), PlanError> {
        let live: Vec<usize> = (0..self.lo.len())
            .filter(|&k| self.lo[k] != UNREACHABLE && self.hi[k] >= self.lo[k])
            .collect();
        for r in 1..=budget as u32 {
            checkpoint(work, PHASE)?;
            for &k in &live {
                if r < self.lo[k] || r > self.hi[k] {
                    continue;
                }
                let v = self.get(k, r - 1).max(step(self, k, r));
                let i = self.offset[k] + (r - self.lo[k]) as usize;
                self.values[i] = v;
            }
        }
        Ok(())
    }
}

/// The mask-aware table: key = state * 2^k + mask of the goals done (compact bits).
struct MaskTable {
    masks: usize,
    /// Compact bit (a power of two) of each waypoint index, 0 when not a goal.
    bit_of: Vec<usize>,
    windows: Windows,
}

impl MaskTable {
    fn build(
        space: &Space<'_>,
        edge_gain: &[f64],
        goals: Vec<usize>,
        work: &WorkBudget,
    ) -> Result<Self, PlanError> {
        let masks = 1usize << goals.len();
        let full = masks - 1;
        let mut bit_of = vec![0usize; space.waypoints.len()];
        for (i, &w) in goals.iter().enumerate() {
            bit_of[w] = 1 << i;
        }
        let states = space.out.len() * 4;
        let moves: Vec<Vec<Move>> = (0..states)
            .map(|s| moves_from(space, edge_gain, s, &bit_of))
            .collect();
        let from_start = fewest_moves_from_start(space, &moves, masks, work)?;
        let visited_bits = |m: usize| -> u64 {
            goals
                .iter()
                .enumerate()
                .filter(|&(i, _)| m >> i & 1 == 1)
                .fold(0u64, |acc, (_, &w)| acc | 1 << w)
        };
        let mut windows = Windows::new(states * masks, |key| {
            let (s, m) = (key / masks, key % masks);
            let d = from_start[key];
            if d == UNREACHABLE {
                return None;
            }
            let cell = space.node_cell((s / 4) as u32);
            let lb = space.lower_bound(cell, Heading::from_index(s % 4), visited_bits(m));
            (lb != UNREACHABLE).then(|| (lb, (space.budget - d as usize) as u32))
        });
        windows.fill(space.budget, work, |w, key, r| {
            let (s, m) = (key / masks, key % masks);
            let mut best = f64::NEG_INFINITY;
            for mv in moves[s].iter().filter(|mv| mv.length <= r) {
                let nm = m | mv.goal_bit;
                let after = if nm == full {
                    // The candidate ends on entering its last goal, if its tail fits.
                    if space.tail_fits(mv.target % 4, r - mv.length) {
                        0.0
                    } else {
                        f64::NEG_INFINITY
                    }
                } else {
                    w.get(mv.target * masks + nm, r - mv.length)
                };
                best = best.max(mv.gain + after);
            }
            best
        })?;
        Ok(MaskTable {
            masks,
            bit_of,
            windows,
        })
    }

    /// Compact mask of the goals done in `visited` (which [`FutureBound::at`] has already
    /// restricted to the goal bits).
    fn compact(&self, mut visited: u64) -> usize {
        let mut m = 0;
        while visited != 0 {
            m |= self.bit_of[visited.trailing_zeros() as usize];
            visited &= visited - 1;
        }
        m
    }

    fn get(&self, key: usize, r: u32) -> f64 {
        self.windows.get(key, r)
    }
}

/// Fewest moves from the start to each key (state * masks + mask of the goals done), masks
/// short of full only (Dijkstra over the moves).
fn fewest_moves_from_start(
    space: &Space<'_>,
    moves: &[Vec<Move>],
    masks: usize,
    work: &WorkBudget,
) -> Result<Vec<u32>, PlanError> {
    let full = masks - 1;
    let mut from_start = vec![UNREACHABLE; moves.len() * masks];
    let start = (space.start_node as usize * 4 + space.start.heading.index()) * masks;
    from_start[start] = 0;
    let mut heap = BinaryHeap::from([Reverse((0u32, start))]);
    let mut pops = 0u32;
    while let Some(Reverse((d, key))) = heap.pop() {
        pops = pops.wrapping_add(1);
        if pops.is_multiple_of(4096) {
            checkpoint(work, PHASE)?;
        }
        if d > from_start[key] {
            continue;
        }
        let (s, m) = (key / masks, key % masks);
        for mv in &moves[s] {
            let (nd, nm) = (d + mv.length, m | mv.goal_bit);
            let next = mv.target * masks + nm;
            if nm != full && nd as usize <= space.budget && nd < from_start[next] {
                from_start[next] = nd;
                heap.push(Reverse((nd, next)));
            }
        }
    }
    Ok(from_start)
}

/// A per-goal table (many goals), key = state: the window of state s is [fewest moves that enter
/// an end waypoint, budget - fewest moves from the start to s].
struct GoalTable {
    windows: Windows,
}

impl GoalTable {
    /// The best sum of edge gains over the edge sequences of at most r moves from s that end by
    /// entering a waypoint of `ends` (bit mask); -inf when there is none.
    fn build(
        space: &Space<'_>,
        edge_gain: &[f64],
        ends: u64,
        work: &WorkBudget,
    ) -> Result<Self, PlanError> {
        let states = space.out.len() * 4;
        // Bit 1 marks an edge whose end may end the sequence.
        let bit_of: Vec<usize> = (0..space.waypoints.len())
            .map(|w| usize::from(ends >> w & 1 == 1))
            .collect();
        let moves: Vec<Vec<Move>> = (0..states)
            .map(|s| moves_from(space, edge_gain, s, &bit_of))
            .collect();
        let mut windows = Windows::new(states, |s| {
            let (node, h) = ((s / 4) as u32, Heading::from_index(s % 4));
            let from_start = space.moves_from_start(node, h);
            if from_start == UNREACHABLE || from_start as usize > space.budget {
                return None;
            }
            let to_end = (0..space.waypoints.len())
                .filter(|&w| ends >> w & 1 == 1)
                .map(|w| space.moves_to_enter(w, node, h))
                .min()
                .unwrap_or(UNREACHABLE);
            (to_end != UNREACHABLE).then(|| (to_end, (space.budget - from_start as usize) as u32))
        });
        windows.fill(space.budget, work, |w, s, r| {
            let mut best = f64::NEG_INFINITY;
            for mv in moves[s].iter().filter(|mv| mv.length <= r) {
                let mut after = w.get(mv.target, r - mv.length);
                if mv.goal_bit != 0 && space.tail_fits(mv.target % 4, r - mv.length) {
                    after = after.max(0.0); // the sequence may end here
                }
                best = best.max(mv.gain + after);
            }
            best
        })?;
        Ok(GoalTable { windows })
    }

    fn get(&self, s: usize, r: u32) -> f64 {
        self.windows.get(s, r)
    }
}
