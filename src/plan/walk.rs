//! The one depth-first walk over the junction graph of a [`Space`] (ripgrep's Searcher + Sink
//! shape): [`walk`] enumerates the candidate paths (cost <= B, every goal waypoint entered, a
//! leg's tail within B) in canonical heading order (N, E, S, W), prunes children that cannot
//! reach the goal within the budget, counts candidates and stops at the request's limits; a
//! [`Sink`] decides what an edge means (observations, a score, a bound) and what to do with a
//! complete candidate. The exact search and the shortest / equi_sample draws are sinks
//! (src/plan/search.rs). Owns no scoring.

use crate::field::Heading;
use crate::field::distance::UNREACHABLE;

use super::space::Space;
use super::{Limits, PlanError};

/// One edge the walk may take from the current node.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct Step {
    /// The edge's id in `space.edges`.
    pub edge: u32,
    /// Path cost after the edge.
    pub cost: usize,
    /// Goal waypoints entered after the edge (bit mask).
    pub visited: u64,
    /// The edge ends in a waypoint entered for the first time (its static reading).
    pub end_static: bool,
    /// Every goal waypoint has been entered: the path is a complete candidate.
    pub done: bool,
    /// The sink's ordering key (see [`Sink::promise`]).
    pub promise: f64,
}

/// What the walk does after [`Sink::edge`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Flow {
    /// Walk on below the edge.
    Descend,
    /// Do not walk below the edge (ignored for complete candidates).
    Prune,
}

/// What a walk reports to.
pub(crate) trait Sink {
    /// Whether to try `step` at all and, if so, its promise: children are tried in descending
    /// promise (stably, so equal promises keep the canonical order). Default: all, in order.
    fn promise(&mut self, _step: &Step) -> Option<f64> {
        Some(0.0)
    }
    /// Whether to still enter `step` once its earlier siblings have been walked.
    fn still_wanted(&mut self, _step: &Step) -> bool {
        true
    }
    /// The walk enters `step` (`edges` ends with it).
    fn edge(&mut self, step: &Step, edges: &[u32]) -> Result<Flow, PlanError>;
    /// `edges` (ending with `step`) is a complete candidate.
    fn complete(&mut self, step: &Step, edges: &[u32]);
    /// The walk leaves `step` again: undo what [`Sink::edge`] recorded.
    fn leave(&mut self, step: &Step);
}

/// How a walk ended.
#[derive(Clone, Copy, Debug)]
pub(crate) struct WalkEnd {
    /// Complete candidates met.
    pub candidates: u64,
    /// Edges entered.
    pub expansions: u64,
    /// False when a limit stopped the walk early.
    pub complete: bool,
}

struct Walker<'w, 'f, S> {
    space: &'w Space<'f>,
    limits: &'w Limits,
    sink: &'w mut S,
    edges: Vec<u32>,
    candidates: u64,
    expansions: u64,
    stopped: bool,
}

/// Walks every candidate of `space` from its start pose, reporting to `sink`.
pub(crate) fn walk<S: Sink>(
    space: &Space<'_>,
    limits: &Limits,
    sink: &mut S,
) -> Result<WalkEnd, PlanError> {
    let mut w = Walker {
        space,
        limits,
        sink,
        edges: Vec::with_capacity(space.budget + 1),
        candidates: 0,
        expansions: 0,
        stopped: false,
    };
    w.visit(space.start_node, space.start.heading, 0, 0)?;
    Ok(WalkEnd {
        candidates: w.candidates,
        expansions: w.expansions,
        complete: !w.stopped,
    })
}

impl<S: Sink> Walker<'_, '_, S> {
    /// The edge along `mv`'s slot of `node`, if it stays within the budget and can still reach
    /// the goal.
    fn step(&self, node: u32, slot: usize, cost: usize, visited: u64) -> Option<Step> {
        let space = self.space;
        let e = space.out[node as usize][slot];
        if e == u32::MAX {
            return None;
        }
        let edge = &space.edges[e as usize];
        let new_cost = cost + edge.length;
        if new_cost > space.budget {
            return None;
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
        if done && !space.ends_within(new_cost, edge.heading) {
            return None;
        }
        if !done {
            let lb = space.lower_bound(space.node_cell(edge.target), edge.heading, new_visited);
            if lb == UNREACHABLE || new_cost + lb as usize > space.budget {
                return None;
            }
        }
        Some(Step {
            edge: e,
            cost: new_cost,
            visited: new_visited,
            end_static,
            done,
            promise: 0.0,
        })
    }

    fn visit(
        &mut self,
        node: u32,
        heading: Heading,
        cost: usize,
        visited: u64,
    ) -> Result<(), PlanError> {
        let mut children = [Step::default(); 3];
        let mut count = 0;
        for mv in heading.allowed_moves() {
            if let Some(mut step) = self.step(node, mv.index(), cost, visited)
                && let Some(promise) = self.sink.promise(&step)
            {
                step.promise = promise;
                children[count] = step;
                count += 1;
            }
        }
        let children = &mut children[..count];
        children.sort_by(|a, b| b.promise.total_cmp(&a.promise));
        for step in children.iter() {
            if self.stopped {
                return Ok(());
            }
            if !self.sink.still_wanted(step) {
                continue;
            }
            self.expansions += 1;
            if self.expansions.is_multiple_of(256) && self.limits.expired() {
                self.stopped = true;
                return Ok(());
            }
            self.enter(step)?;
        }
        Ok(())
    }

    fn enter(&mut self, step: &Step) -> Result<(), PlanError> {
        self.edges.push(step.edge);
        let flow = self.sink.edge(step, &self.edges)?;
        if step.done {
            self.candidates += 1;
            self.sink.complete(step, &self.edges);
            if self.candidates >= self.limits.max_candidates {
                self.stopped = true;
            }
        } else if flow == Flow::Descend {
            let edge = &self.space.edges[step.edge as usize];
            self.visit(edge.target, edge.heading, step.cost, step.visited)?;
        }
        self.edges.pop();
        self.sink.leave(step);
        Ok(())
    }
}
