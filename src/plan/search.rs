//! The exact search (DESIGN.md 5.6): depth-first over the junction graph in the canonical
//! heading order (N, E, S, W), scoring along the search tree. Each edge step appends its mobile
//! observations to one shared incremental Cholesky factor and backtracking truncates it, so a
//! shared prefix is factored once. A branch is pruned when its cost plus the admissible
//! cost-to-go exceeds B, or when its score plus the subadditivity bound on what the remaining
//! budget can add cannot reach the best complete score.
//!
//! Ties (scores within 1e-9 relative): shorter wins, then the first in canonical order, which
//! is the order the depth-first search meets candidates in. Also here: the plain visitor over
//! all candidates on the graph that the shortest and equi_sample strategies draw from.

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

struct Exact<'s, 'f> {
    space: &'s Space<'f>,
    scorer: &'s Scorer,
    limits: &'s Limits,
    bound: Vec<f64>,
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
    scorer: &Scorer,
    prefix: &[u32],
    limits: &Limits,
) -> Result<SearchOutcome, PlanError> {
    let cap = prefix.len() + space.budget + 1;
    let mut s = Exact {
        space,
        scorer,
        limits,
        bound: scorer.bound_table(space.budget),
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
        scorer.push(&mut s.chol, &mut s.obs, i, &mut s.cross)?;
    }
    s.visit(space.start_node, space.start.heading, 0, 0, 0.0)?;
    Ok(SearchOutcome {
        best: s.best,
        candidates: s.candidates,
        complete: !s.stopped,
    })
}

impl Exact<'_, '_> {
    fn visit(
        &mut self,
        node: u32,
        heading: Heading,
        cost: usize,
        visited: u64,
        score: f64,
    ) -> Result<(), PlanError> {
        let space = self.space;
        for mv in heading.allowed_moves() {
            if self.stopped {
                return Ok(());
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
            let remaining_goal = (space.goal & !new_visited).count_ones() as usize;
            if !done {
                let lb = space.lower_bound(space.node_cell(edge.target), edge.heading, new_visited);
                if lb == UNREACHABLE || new_cost + lb as usize > space.budget {
                    continue;
                }
            }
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
                let inc = self.best.as_ref().map(|b| (b.score, b.length));
                if improves(new_score, new_cost, inc) {
                    self.best = Some(Best {
                        edges: self.edges.clone(),
                        score: new_score,
                        length: new_cost,
                    });
                }
                if self.candidates >= self.limits.max_candidates {
                    self.stopped = true;
                }
            } else {
                // Future mobile observations: at most one per remaining move, minus the static
                // first entries of the remaining goal waypoints.
                let room = (space.budget - new_cost).saturating_sub(remaining_goal);
                let prune = self.best.as_ref().is_some_and(|b| {
                    new_score + self.bound[room] < b.score - 1e-9 * (1.0 + b.score.abs())
                });
                if !prune {
                    self.visit(edge.target, edge.heading, new_cost, new_visited, new_score)?;
                }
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
