//! The exact search (DESIGN.md 5.6): depth-first branch and bound over the junction graph,
//! scoring along the search tree. Each edge step appends its mobile observations to one shared
//! incremental Cholesky factor and backtracking truncates it, so a shared prefix is factored
//! once. A branch is pruned when its cost plus the admissible cost-to-go exceeds B, or when its
//! score plus an upper bound on what the rest of the path can add (see [`FutureBound`]) cannot
//! reach the best complete score. Children are tried most promising first.
//!
//! Ties (scores within 1e-9 relative): shorter wins, then the first in canonical heading order
//! (N, E, S, W, compared move by move), the order the reference enumeration meets candidates
//! in. Both this search and the plain visitor over all candidates that the shortest and
//! equi_sample strategies draw from are sinks of the one walk in `super::walk`.

use crate::gp::IncrementalCholesky;

use super::bound::{FutureBound, MASK_GOAL_LIMIT};
use super::score::Scorer;
use super::space::{NO_OBS, OUT_OF_REGION, Space};
use super::walk::{Flow, Sink, Step, walk};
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

/// The exact search as a sink of the walk: scores along the tree, prunes by the bound.
struct Exact<'s, 'f, 'g> {
    space: &'s Space<'f>,
    scorer: &'s mut Scorer<'g>,
    bound: FutureBound,
    chol: IncrementalCholesky,
    obs: Vec<u32>,
    cross: Vec<f64>,
    /// Score of the path so far after each entered edge, with the observation count before it.
    stack: Vec<(f64, usize)>,
    best: Option<Best>,
    /// A score some other plan already reaches: only candidates within the tie tolerance of
    /// it or better count (-inf: none).
    floor: f64,
}

/// Branch and bound for the max-score candidate. `prefix` = mobile observations (local ids)
/// already taken before this search (earlier legs); they condition the scores but do not count.
pub(crate) fn exact_search(
    space: &Space<'_>,
    scorer: &mut Scorer<'_>,
    prefix: &[u32],
    limits: &Limits,
) -> Result<SearchOutcome, PlanError> {
    exact_search_with(
        space,
        scorer,
        prefix,
        limits,
        MASK_GOAL_LIMIT,
        f64::NEG_INFINITY,
    )
}

/// [`exact_search`] for a candidate scoring at least `floor` (within the tie tolerance): the
/// score of a plan found another way, which prunes from the root on. `best: None` with
/// `complete: true` means no candidate beats `floor`.
pub(crate) fn exact_search_above(
    space: &Space<'_>,
    scorer: &mut Scorer<'_>,
    limits: &Limits,
    floor: f64,
) -> Result<SearchOutcome, PlanError> {
    exact_search_with(space, scorer, &[], limits, MASK_GOAL_LIMIT, floor)
}

/// [`exact_search`] whose bound uses the mask-aware table only up to `mask_goal_limit` goals,
/// above `floor` (see [`exact_search_above`]).
pub(crate) fn exact_search_with(
    space: &Space<'_>,
    scorer: &mut Scorer<'_>,
    prefix: &[u32],
    limits: &Limits,
    mask_goal_limit: usize,
    floor: f64,
) -> Result<SearchOutcome, PlanError> {
    let cap = prefix.len() + space.budget + 1;
    let rows = scorer.factor_rows(cap);
    let bound_start = std::time::Instant::now();
    let bound = FutureBound::new_within(space, scorer, mask_goal_limit, &limits.budget)?;
    let bound_ms = bound_start.elapsed().as_secs_f64() * 1e3;
    let mut s = Exact {
        space,
        scorer,
        bound,
        chol: IncrementalCholesky::with_capacity(rows),
        obs: Vec::with_capacity(cap),
        cross: Vec::with_capacity(rows),
        stack: Vec::with_capacity(space.budget + 1),
        best: None,
        floor,
    };
    for &i in prefix {
        s.scorer.push(&mut s.chol, &mut s.obs, i, &mut s.cross)?;
    }
    let root_bound = s
        .bound
        .at(space.start_node, space.start.heading, space.budget, 0);
    let end = walk(space, limits, &mut s)?;
    tracing::debug!(
        bound_ms,
        search_ms = bound_start.elapsed().as_secs_f64() * 1e3 - bound_ms,
        root_bound,
        best = s.best.as_ref().map(|b| b.score),
        budget = space.budget,
        c_min = space.c_min,
        nodes = space.out.len(),
        expansions = end.expansions,
        candidates = end.candidates,
        complete = end.complete,
        "exact search"
    );
    Ok(SearchOutcome {
        best: s.best,
        candidates: end.candidates,
        complete: end.complete,
    })
}

impl Exact<'_, '_, '_> {
    fn tolerance(b: f64) -> f64 {
        1e-9 * (1.0 + b.abs())
    }

    /// Could a score reach `target` within the tie tolerance?
    fn reaches(score: f64, target: f64) -> bool {
        target == f64::NEG_INFINITY || score >= target - Self::tolerance(target)
    }

    /// Could a path reaching `optimistic` still win (or tie) against the incumbent?
    fn hopeful(&self, optimistic: f64) -> bool {
        match &self.best {
            Some(b) => Self::reaches(optimistic, b.score),
            None => Self::reaches(optimistic, self.floor),
        }
    }

    /// The tie rule: higher score, then shorter, then first in canonical heading order.
    fn better_than_best(&self, edges: &[u32], score: f64, length: usize) -> bool {
        let Some(b) = &self.best else {
            return Self::reaches(score, self.floor);
        };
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
        key(edges) < key(&b.edges)
    }

    /// Score of the path walked so far.
    fn score(&self) -> f64 {
        self.stack.last().map_or(0.0, |&(score, _)| score)
    }

    /// Score bound of what the rest of a path can add after `step`.
    fn rest(&self, step: &Step) -> f64 {
        let edge = &self.space.edges[step.edge as usize];
        self.bound.at(
            edge.target,
            edge.heading,
            self.space.budget - step.cost,
            step.visited,
        )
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

impl Sink for Exact<'_, '_, '_> {
    fn promise(&mut self, step: &Step) -> Option<f64> {
        let optimistic = self.score() + self.bound.edge_gain[step.edge as usize] + self.rest(step);
        self.hopeful(optimistic).then_some(optimistic)
    }

    fn still_wanted(&mut self, step: &Step) -> bool {
        self.hopeful(step.promise)
    }

    fn edge(&mut self, step: &Step, _edges: &[u32]) -> Result<Flow, PlanError> {
        let space = self.space;
        let edge = &space.edges[step.edge as usize];
        let mark = self.obs.len();
        let mut score = self.score();
        for &o in &edge.corridor {
            score += self.observe(o)?;
        }
        if edge.end != NO_OBS && !step.end_static {
            score += self.observe(edge.end)?;
        }
        self.stack.push((score, mark));
        let descend = !step.done && self.hopeful(score + self.rest(step));
        Ok(if descend { Flow::Descend } else { Flow::Prune })
    }

    fn complete(&mut self, step: &Step, edges: &[u32]) {
        let score = self.score();
        if self.better_than_best(edges, score, step.cost) {
            self.best = Some(Best {
                edges: edges.to_vec(),
                score,
                length: step.cost,
            });
        }
    }

    fn leave(&mut self, _step: &Step) {
        if let Some((_, mark)) = self.stack.pop() {
            self.chol.truncate(self.scorer.factor_rows(mark));
            self.obs.truncate(mark);
        }
    }
}

/// The plain visitor as a sink: counts the mobile observations along the path.
struct Visit<'v, 's, 'f> {
    space: &'s Space<'f>,
    visitor: &'v mut dyn FnMut(&[u32], usize, usize),
    /// Mobile observations after each entered edge.
    mobile: Vec<usize>,
}

impl Sink for Visit<'_, '_, '_> {
    fn edge(&mut self, step: &Step, _edges: &[u32]) -> Result<Flow, PlanError> {
        let edge = &self.space.edges[step.edge as usize];
        let mut mobile = self.mobile.last().copied().unwrap_or(0)
            + edge.corridor.iter().filter(|&&o| o != NO_OBS).count();
        if edge.end != NO_OBS && !step.end_static {
            mobile += 1;
        }
        self.mobile.push(mobile);
        Ok(Flow::Descend)
    }

    fn complete(&mut self, step: &Step, edges: &[u32]) {
        let mobile = self.mobile.last().copied().unwrap_or(0);
        (self.visitor)(edges, step.cost, mobile);
    }

    fn leave(&mut self, _step: &Step) {
        self.mobile.pop();
    }
}

/// Visits every candidate (cost <= `space.budget`) in canonical order, handing the visitor the
/// edge list, the length and the number of mobile observations. Returns (candidates, complete);
/// never fails (the walk's `Result` is the sinks').
pub(crate) fn for_each_candidate(
    space: &Space<'_>,
    limits: &Limits,
    visitor: &mut dyn FnMut(&[u32], usize, usize),
) -> Result<(u64, bool), PlanError> {
    let mut sink = Visit {
        space,
        visitor,
        mobile: Vec::with_capacity(space.budget + 1),
    };
    let end = walk(space, limits, &mut sink)?;
    Ok((end.candidates, end.complete))
}
