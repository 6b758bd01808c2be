//! The exact search (DESIGN.md 5.6): depth-first branch and bound over the junction graph,
//! scoring along the search tree. Each edge step appends its mobile observations to one shared
//! incremental Cholesky factor and backtracking truncates it, so a shared prefix is factored
//! once. A branch is pruned when its cost plus the admissible cost-to-go exceeds B, or when its
//! score plus an upper bound on what the rest of the path can add (subadditivity, per edge, over
//! the edge sequences that still reach a goal waypoint within the budget, see [`FutureBound`])
//! cannot reach the best complete score. Children are tried most promising first.
//!
//! Ties (scores within 1e-9 relative): shorter wins, then the first in canonical heading order
//! (N, E, S, W, compared move by move), the order the reference enumeration meets candidates
//! in. Also here: the plain visitor over all candidates on the graph that the shortest and
//! equi_sample strategies draw from.

use crate::field::Heading;
use crate::field::distance::UNREACHABLE;
use crate::gp::IncrementalCholesky;

use super::score::Scorer;
use super::space::{NO_OBS, OUT_OF_REGION, Space};
use super::{Limits, PlanError};

/// The best complete candidate of a search.
#[derive(Clone, Debug)]
pub(crate) struct Best {
    pub edges: Vec<u32>,
    pub score: f64,
    pub length: usize,
}

/// Outcome of a search.
#[derive(Clone, Debug)]
pub(crate) struct SearchOutcome {
    pub best: Option<Best>,
    pub candidates: u64,
    /// False when a limit stopped the search early.
    pub complete: bool,
}

/// True when `score` at `length` beats the incumbent under the tie rule.
pub(crate) fn improves(score: f64, length: usize, best: Option<(f64, usize)>) -> bool {
    match best {
        None => true,
        Some((b, bl)) => {
            let tol = 1e-9 * (1.0 + b.abs());
            score > b + tol || (score >= b - tol && length < bl)
        }
    }
}

/// Upper bounds on what the rest of a path can add. `edge_gain[e]` bounds the score of the
/// observations of edge e given D, A* (and so given anything more: conditioning only lowers
/// entropy, so block subadditivity holds edge by edge; within-corridor correlation, which
/// dominates, is thus accounted for). A table entry `(state, r)` is the best sum of edge gains
/// over the edge sequences of at most r moves from state = (node, heading) that *end by entering
/// a goal waypoint*, found by dynamic programming: every completion of a candidate is such a
/// sequence (it ends the moment its last goal waypoint is entered), so the entry bounds it, and a
/// state that cannot reach a goal within r moves gets -inf. With few goals there is one table per
/// goal waypoint and a node with remaining goals R takes the max over R (the last waypoint of a
/// completion is in R); otherwise one table ends at any goal waypoint.
pub(crate) struct FutureBound {
    pub edge_gain: Vec<f64>,
    tables: Vec<GoalTable>,
    /// Table of each waypoint index (usize::MAX when not a goal), or all 0 with one shared table.
    table_of: Vec<usize>,
    goal: u64,
}

/// Per-goal tables are kept while goals x states x (budget + 1) stays under this many entries.
const PER_GOAL_TABLE_ENTRIES: usize = 1 << 24;

impl FutureBound {
    pub(crate) fn new(space: &Space<'_>, scorer: &mut Scorer) -> Result<Self, PlanError> {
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
        let states = space.out.len() * 4;
        let goals: Vec<usize> = (0..space.waypoints.len())
            .filter(|&w| space.goal >> w & 1 == 1)
            .collect();
        let per_goal = goals.len() * states * (space.budget + 1) <= PER_GOAL_TABLE_ENTRIES;
        let mut table_of = vec![usize::MAX; space.waypoints.len()];
        let targets: Vec<u64> = if per_goal {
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
        let tables = targets
            .iter()
            .map(|&ends| GoalTable::build(space, &edge_gain, ends))
            .collect();
        Ok(FutureBound {
            edge_gain,
            tables,
            table_of,
            goal: space.goal,
        })
    }

    /// Bound on the score still to come from (node, heading) with `room` moves left when the
    /// waypoints of `visited` are done: 0 when no goal remains, -inf when none can be reached.
    #[inline]
    pub(crate) fn at(&self, node: u32, heading: Heading, room: usize, visited: u64) -> f64 {
        let mut remaining = self.goal & !visited;
        if remaining == 0 {
            return 0.0;
        }
        let (s, r) = (node as usize * 4 + heading.index(), room as u32);
        if self.tables.len() == 1 {
            return self.tables[0].get(s, r);
        }
        let mut best = f64::NEG_INFINITY;
        while remaining != 0 {
            let w = remaining.trailing_zeros() as usize;
            remaining &= remaining - 1;
            best = best.max(self.tables[self.table_of[w]].get(s, r));
        }
        best
    }
}

/// One table of [`FutureBound`]: per state s = (node, heading), the entries for r in
/// [lo(s), hi(s)] only. Below lo(s) = fewest moves that enter an end waypoint no sequence exists
/// (-inf); above hi(s) = budget - (fewest moves from the start to s) no search ever asks, because
/// a search reaches s no earlier than that. On a low-slack plan most states have an empty or a
/// narrow window, so the table stays small on large fields.
struct GoalTable {
    lo: Vec<u32>,
    hi: Vec<u32>,
    offset: Vec<usize>,
    values: Vec<f64>,
}

impl GoalTable {
    /// The dynamic programme for sequences that end by entering a waypoint of `ends` (bit mask).
    fn build(space: &Space<'_>, edge_gain: &[f64], ends: u64) -> Self {
        let states = space.out.len() * 4;
        let (mut lo, mut hi, mut offset) = (vec![0; states], vec![0; states], vec![0; states]);
        let mut len = 0usize;
        for node in 0..space.out.len() as u32 {
            for h in Heading::ALL {
                let s = node as usize * 4 + h.index();
                let from_start = space.moves_from_start(node, h);
                let to_end = (0..space.waypoints.len())
                    .filter(|&w| ends >> w & 1 == 1)
                    .map(|w| space.moves_to_enter(w, node, h))
                    .min()
                    .unwrap_or(UNREACHABLE);
                offset[s] = len;
                // lo = UNREACHABLE: -inf everywhere (no end waypoint can be entered from s, or
                // no search reaches s). Otherwise the window may be empty (hi < lo): every r a
                // search can ask is then below lo.
                lo[s] = to_end;
                if from_start == UNREACHABLE || from_start as usize > space.budget {
                    lo[s] = UNREACHABLE;
                    continue;
                }
                hi[s] = (space.budget - from_start as usize) as u32;
                if to_end != UNREACHABLE && hi[s] >= lo[s] {
                    len += (hi[s] - lo[s] + 1) as usize;
                }
            }
        }
        let mut table = GoalTable {
            lo,
            hi,
            offset,
            values: vec![f64::NEG_INFINITY; len],
        };
        // The states with a non-empty window, each with its moves (gain, target state, length,
        // whether the sequence may end on arrival), so the sweep touches nothing else.
        struct Move {
            gain: f64,
            target: usize,
            length: u32,
            may_end: bool,
        }
        let mut live: Vec<(usize, Vec<Move>)> = Vec::new();
        for node in 0..space.out.len() {
            for h in Heading::ALL {
                let s = node * 4 + h.index();
                if table.lo[s] == UNREACHABLE || table.hi[s] < table.lo[s] {
                    continue;
                }
                let moves = h
                    .allowed_moves()
                    .filter_map(|mv| {
                        let e = space.out[node][mv.index()];
                        (e != u32::MAX).then(|| {
                            let edge = &space.edges[e as usize];
                            Move {
                                gain: edge_gain[e as usize],
                                target: edge.target as usize * 4 + edge.heading.index(),
                                length: edge.length as u32,
                                may_end: edge.end_waypoint().is_some_and(|w| ends >> w & 1 == 1),
                            }
                        })
                    })
                    .collect();
                live.push((s, moves));
            }
        }
        for r in 1..=space.budget as u32 {
            for (s, moves) in &live {
                let s = *s;
                if r < table.lo[s] || r > table.hi[s] {
                    continue;
                }
                let mut best = table.get(s, r - 1);
                for m in moves.iter().filter(|m| m.length <= r) {
                    let mut after = table.get(m.target, r - m.length);
                    if m.may_end {
                        after = after.max(0.0); // the sequence may end here
                    }
                    best = best.max(m.gain + after);
                }
                let i = table.offset[s] + (r - table.lo[s]) as usize;
                table.values[i] = best;
            }
        }
        table
    }

    #[inline]
    fn get(&self, s: usize, r: u32) -> f64 {
        if r < self.lo[s] {
            return f64::NEG_INFINITY;
        }
        if r > self.hi[s] {
            // Never asked (see the type's doc); +inf keeps the bound valid if it were.
            debug_assert!(false, "future bound asked beyond its window");
            return f64::INFINITY;
        }
        self.values[self.offset[s] + (r - self.lo[s]) as usize]
    }
}

struct Exact<'s, 'f> {
    space: &'s Space<'f>,
    scorer: &'s mut Scorer,
    limits: &'s Limits,
    bound: FutureBound,
    chol: IncrementalCholesky,
    obs: Vec<u32>,
    cross: Vec<f64>,
    edges: Vec<u32>,
    best: Option<Best>,
    candidates: u64,
    expansions: u64,
    stopped: bool,
}

/// Branch and bound for the max-score candidate. `prefix` = mobile observations (local ids)
/// already taken before this search (earlier legs); they condition the scores but do not count.
pub(crate) fn exact_search(
    space: &Space<'_>,
    scorer: &mut Scorer,
    prefix: &[u32],
    limits: &Limits,
) -> Result<SearchOutcome, PlanError> {
    let cap = prefix.len() + space.budget + 1;
    let bound_start = std::time::Instant::now();
    let bound = FutureBound::new(space, scorer)?;
    let bound_ms = bound_start.elapsed().as_secs_f64() * 1e3;
    let mut s = Exact {
        space,
        scorer,
        limits,
        bound,
        chol: IncrementalCholesky::with_capacity(cap),
        obs: Vec::with_capacity(cap),
        cross: Vec::with_capacity(cap),
        edges: Vec::new(),
        best: None,
        candidates: 0,
        expansions: 0,
        stopped: false,
    };
    for &i in prefix {
        s.scorer.push(&mut s.chol, &mut s.obs, i, &mut s.cross)?;
    }
    let root_bound = s
        .bound
        .at(space.start_node, space.start.heading, space.budget, 0);
    s.visit(space.start_node, space.start.heading, 0, 0, 0.0)?;
    tracing::debug!(
        bound_ms,
        search_ms = bound_start.elapsed().as_secs_f64() * 1e3 - bound_ms,
        root_bound,
        best = s.best.as_ref().map(|b| b.score),
        budget = space.budget,
        c_min = space.c_min,
        nodes = space.out.len(),
        expansions = s.expansions,
        candidates = s.candidates,
        complete = !s.stopped,
        "exact search"
    );
    Ok(SearchOutcome {
        best: s.best,
        candidates: s.candidates,
        complete: !s.stopped,
    })
}

/// A child of a search node that passed the budget test.
struct Child {
    edge: u32,
    optimistic: f64,
}

impl Exact<'_, '_> {
    fn tolerance(b: f64) -> f64 {
        1e-9 * (1.0 + b.abs())
    }

    /// Could a path reaching `optimistic` still win (or tie) against the incumbent?
    fn hopeful(&self, optimistic: f64) -> bool {
        self.best
            .as_ref()
            .is_none_or(|b| optimistic >= b.score - Self::tolerance(b.score))
    }

    /// The tie rule: higher score, then shorter, then first in canonical heading order.
    fn better_than_best(&self, score: f64, length: usize) -> bool {
        let Some(b) = &self.best else { return true };
        let tol = Self::tolerance(b.score);
        if score > b.score + tol {
            return true;
        }
        if score < b.score - tol || length > b.length {
            return false;
        }
        if length < b.length {
            return true;
        }
        let key = |edges: &[u32]| -> Vec<usize> {
            edges
                .iter()
                .map(|&e| self.space.edges[e as usize].heading.index())
                .collect()
        };
        key(&self.edges) < key(&b.edges)
    }

    fn visit(
        &mut self,
        node: u32,
        heading: Heading,
        cost: usize,
        visited: u64,
        score: f64,
    ) -> Result<(), PlanError> {
        let space = self.space;
        let mut children: Vec<Child> = Vec::with_capacity(3);
        for mv in heading.allowed_moves() {
            let e = space.out[node as usize][mv.index()];
            if e == u32::MAX {
                continue;
            }
            let edge = &space.edges[e as usize];
            let new_cost = cost + edge.length;
            if new_cost > space.budget {
                continue;
            }
            let mut new_visited = visited;
            if let Some(w) = edge.end_waypoint() {
                new_visited |= 1 << w;
            }
            let done = space.goal & !new_visited == 0;
            if !done {
                let lb = space.lower_bound(space.node_cell(edge.target), edge.heading, new_visited);
                if lb == UNREACHABLE || new_cost + lb as usize > space.budget {
                    continue;
                }
            }
            let rest = self.bound.at(
                edge.target,
                edge.heading,
                space.budget - new_cost,
                new_visited,
            );
            let optimistic = score + self.bound.edge_gain[e as usize] + rest;
            if self.hopeful(optimistic) {
                children.push(Child {
                    edge: e,
                    optimistic,
                });
            }
        }
        // Most promising first (a good incumbent early prunes more); stable, so ties keep N, E, S, W.
        children.sort_by(|a, b| b.optimistic.total_cmp(&a.optimistic));
        for child in children {
            if self.stopped {
                return Ok(());
            }
            if !self.hopeful(child.optimistic) {
                continue;
            }
            let e = child.edge;
            let edge = &space.edges[e as usize];
            let new_cost = cost + edge.length;
            let mut new_visited = visited;
            let mut end_static = false;
            if let Some(w) = edge.end_waypoint()
                && visited >> w & 1 == 0
            {
                new_visited |= 1 << w;
                end_static = true;
            }
            let done = space.goal & !new_visited == 0;
            self.expansions += 1;
            if self.expansions.is_multiple_of(256) && self.limits.expired() {
                self.stopped = true;
                return Ok(());
            }
            let mark = self.obs.len();
            let mut new_score = score;
            for &o in &edge.corridor {
                new_score += self.observe(o)?;
            }
            if edge.end != NO_OBS && !end_static {
                new_score += self.observe(edge.end)?;
            }
            self.edges.push(e);
            if done {
                self.candidates += 1;
                if self.better_than_best(new_score, new_cost) {
                    self.best = Some(Best {
                        edges: self.edges.clone(),
                        score: new_score,
                        length: new_cost,
                    });
                }
                if self.candidates >= self.limits.max_candidates {
                    self.stopped = true;
                }
            } else if self.hopeful(
                new_score
                    + self.bound.at(
                        edge.target,
                        edge.heading,
                        space.budget - new_cost,
                        new_visited,
                    ),
            ) {
                self.visit(edge.target, edge.heading, new_cost, new_visited, new_score)?;
            }
            self.edges.pop();
            self.chol.truncate(mark);
            self.obs.truncate(mark);
        }
        Ok(())
    }

    fn observe(&mut self, o: u32) -> Result<f64, PlanError> {
        if o == OUT_OF_REGION {
            return Err(PlanError::Internal(
                "a candidate path left the scored region".into(),
            ));
        }
        self.scorer
            .push(&mut self.chol, &mut self.obs, o, &mut self.cross)
    }
}

/// Visits every candidate (cost <= `space.budget`) in canonical order, handing the visitor the
/// edge list, the length and the number of mobile observations. Returns (candidates, complete).
pub(crate) fn for_each_candidate(
    space: &Space<'_>,
    limits: &Limits,
    visitor: &mut dyn FnMut(&[u32], usize, usize),
) -> (u64, bool) {
    struct Walk<'a, 's, 'f> {
        space: &'s Space<'f>,
        limits: &'s Limits,
        visitor: &'a mut dyn FnMut(&[u32], usize, usize),
        edges: Vec<u32>,
        candidates: u64,
        expansions: u64,
        stopped: bool,
    }
    impl Walk<'_, '_, '_> {
        fn visit(&mut self, node: u32, heading: Heading, cost: usize, visited: u64, mobile: usize) {
            let space = self.space;
            for mv in heading.allowed_moves() {
                if self.stopped {
                    return;
                }
                let e = space.out[node as usize][mv.index()];
                if e == u32::MAX {
                    continue;
                }
                let edge = &space.edges[e as usize];
                let new_cost = cost + edge.length;
                if new_cost > space.budget {
                    continue;
                }
                let mut new_visited = visited;
                let mut end_static = false;
                if let Some(w) = edge.end_waypoint()
                    && visited >> w & 1 == 0
                {
                    new_visited |= 1 << w;
                    end_static = true;
                }
                let done = space.goal & !new_visited == 0;
                if !done {
                    let lb =
                        space.lower_bound(space.node_cell(edge.target), edge.heading, new_visited);
                    if lb == UNREACHABLE || new_cost + lb as usize > space.budget {
                        continue;
                    }
                }
                self.expansions += 1;
                if self.expansions.is_multiple_of(256) && self.limits.expired() {
                    self.stopped = true;
                    return;
                }
                let mut new_mobile =
                    mobile + edge.corridor.iter().filter(|&&o| o != NO_OBS).count();
                if edge.end != NO_OBS && !end_static {
                    new_mobile += 1;
                }
                self.edges.push(e);
                if done {
                    self.candidates += 1;
                    (self.visitor)(&self.edges, new_cost, new_mobile);
                    if self.candidates >= self.limits.max_candidates {
                        self.stopped = true;
                    }
                } else {
                    self.visit(edge.target, edge.heading, new_cost, new_visited, new_mobile);
                }
                self.edges.pop();
            }
        }
    }
    let mut w = Walk {
        space,
        limits,
        visitor,
        edges: Vec::new(),
        candidates: 0,
        expansions: 0,
        stopped: false,
    };
    w.visit(space.start_node, space.start.heading, 0, 0, 0);
    (w.candidates, !w.stopped)
}
