//! Plain exhaustive enumeration over the cell grid (DESIGN.md 5.3 + 5.5): the reference the
//! exact search is tested against and the `enumerate` planner.
//!
//! Walks every no-reversal move sequence from the pose in the canonical order (N, E, S, W),
//! pruned only by the budget with the same admissible cost-to-go, and scores every complete
//! candidate from scratch with a dense factorisation. It shares nothing with the exact search
//! except the space's distance tables and the scorer's covariance.

use crate::field::distance::UNREACHABLE;
use crate::field::pose::step;
use crate::field::{Cell, Heading};

use super::score::Scorer;
use super::search::improves;
use super::space::{OUT_OF_REGION, Space};
use super::{Limits, PlanError};

/// The best candidate found by enumeration.
#[derive(Clone, Debug)]
pub(crate) struct CellBest {
    pub path: Vec<Cell>,
    pub end_heading: Heading,
    pub score: f64,
    pub length: usize,
}

/// Enumerates every candidate of `space`; `local[plot]` maps plots to the scorer's ids.
/// `prefix`: earlier mobile observations the score is conditioned on.
pub(crate) fn enumerate_cells(
    space: &Space<'_>,
    scorer: &mut Scorer<'_>,
    local: &[u32],
    holdout: &[bool],
    prefix: &[u32],
    limits: &Limits,
) -> Result<(Option<CellBest>, u64, bool), PlanError> {
    let prefix_score = scorer.score_from_scratch(prefix)?;
    let mut w = CellWalk {
        space,
        scorer,
        local,
        holdout,
        limits,
        prefix_score,
        path: vec![space.start.cell],
        obs: prefix.to_vec(),
        best: None,
        candidates: 0,
        expansions: 0,
        stopped: false,
    };
    w.visit(space.start.cell, space.start.heading, 0, 0)?;
    Ok((w.best, w.candidates, !w.stopped))
}

/// The walk over the cell grid.
struct CellWalk<'s, 'f, 'g> {
    space: &'s Space<'f>,
    scorer: &'s mut Scorer<'g>,
    local: &'s [u32],
    holdout: &'s [bool],
    limits: &'s Limits,
    prefix_score: f64,
    path: Vec<Cell>,
    obs: Vec<u32>,
    best: Option<CellBest>,
    candidates: u64,
    expansions: u64,
    stopped: bool,
}
impl CellWalk<'_, '_, '_> {
    fn visit(
        &mut self,
        cell: Cell,
        heading: Heading,
        cost: usize,
        visited: u64,
    ) -> Result<(), PlanError> {
        let layout = self.space.field.layout();
        for mv in heading.allowed_moves() {
            if self.stopped {
                return Ok(());
            }
            let Some(next) = step(cell, mv, layout.height(), layout.width()) else {
                continue;
            };
            if !layout.is_free(next) || cost + 1 > self.space.budget {
                continue;
            }
            let mut new_visited = visited;
            let mut is_static = false;
            if let Some(w) = self.space.waypoint_at_cell(next)
                && visited >> w & 1 == 0
            {
                new_visited |= 1 << w;
                is_static = true;
            }
            let done = self.space.goal & !new_visited == 0;
            if done && !self.space.ends_within(cost + 1, mv) {
                continue;
            }
            if !done {
                let lb = self.space.lower_bound(next, mv, new_visited);
                if lb == UNREACHABLE || cost + 1 + lb as usize > self.space.budget {
                    continue;
                }
            }
            self.expansions += 1;
            if self.expansions.is_multiple_of(1024) && self.limits.expired() {
                self.stopped = true;
                return Ok(());
            }
            let mark = self.obs.len();
            if let Some(plot) = self.space.field.plot_at(next)
                && !self.holdout[plot]
                && !is_static
            {
                let id = self.local[plot];
                if id == OUT_OF_REGION {
                    return Err(PlanError::Internal(
                        "an enumerated path left the scored region".into(),
                    ));
                }
                self.obs.push(id);
            }
            self.path.push(next);
            if done {
                self.candidates += 1;
                let score = self.scorer.score_from_scratch(&self.obs)? - self.prefix_score;
                let inc = self.best.as_ref().map(|b| (b.score, b.length));
                if improves(score, cost + 1, inc) {
                    self.best = Some(CellBest {
                        path: self.path.clone(),
                        end_heading: mv,
                        score,
                        length: cost + 1,
                    });
                }
                if self.candidates >= self.limits.max_candidates {
                    self.stopped = true;
                }
            } else {
                self.visit(next, mv, cost + 1, new_visited)?;
            }
            self.path.pop();
            self.obs.truncate(mark);
        }
        Ok(())
    }
}
