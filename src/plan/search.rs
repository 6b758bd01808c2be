//! The exact search (DESIGN.md 5.6): depth-first branch and bound over the junction graph,
//! scoring along the search tree. Each edge step appends its mobile observations to one shared
//! incremental Cholesky factor and backtracking truncates it, so a shared prefix is factored
//! once. A branch is pruned when its cost plus the admissible cost-to-go exceeds B, or when its
//! score plus an upper bound on what the rest of the path can add (see [`FutureBound`]) cannot
//! reach the best complete score. Children are tried most promising first.
//!
//! Ties (scores within 1e-9 relative): shorter wins, then the first in canonical heading order
//! (N, E, S, W, compared move by move), the order the reference enumeration meets candidates
//! in. Also here: the plain visitor over all candidates on the graph that the shortest and
//! equi_sample strategies draw from.

use crate::field::Heading;
use crate::field::distance::UNREACHABLE;
use crate::gp::IncrementalCholesky;

use super::bound::{FutureBound, MASK_GOAL_LIMIT};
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

struct Exact<'s, 'f, 'g> {
    space: &'s Space<'f>,
    scorer: &'s mut Scorer<'g>,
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
    exact_search_with(space, scorer, prefix, limits, MASK_GOAL_LIMIT)
}

/// [`exact_search`] whose bound uses the mask-aware table only up to `mask_goal_limit` goals.
pub(crate) fn exact_search_with(
    space: &Space<'_>,
    scorer: &mut Scorer,
    prefix: &[u32],
    limits: &Limits,
    mask_goal_limit: usize,
) -> Result<SearchOutcome, PlanError> {
    let cap = prefix.len() + space.budget + 1;
    let bound_start = std::time::Instant::now();
    let bound = FutureBound::new_within(space, scorer, mask_goal_limit, &limits.budget)?;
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

impl Exact<'_, '_, '_> {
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
