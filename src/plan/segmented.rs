//! The segmented planner (DESIGN.md 5.8): the waypoints in the order of the batch's shortest
//! tour, each leg planned exactly, conditioning each leg on D, A* and the mobile samples of the
//! legs before it (**fix**: the code conditioned each leg on its own waypoint only).
//!
//! Slack: the whole path stays within B = c_min + slack, c_min the batch's [`Tour`] (the same
//! budget as the exact planner's). Each leg goes to the waypoint the tour enters first from where
//! the path ends; its search reserves, by the heading it arrives with, the moves the tour needs
//! for the waypoints after it, and gets an even share of the slack still left (what a leg does
//! not use carries over; what the last leg cannot use the plan reports as `slack_unused`). So
//! every leg has a candidate, and the rest of the batch always fits. A waypoint first entered
//! during an earlier leg is measured static there and its own leg is skipped. Each leg gets an
//! even share of the remaining time; when a limit stops a leg before any candidate, or its
//! scorer cannot be set up within 3/4 of the time left (the rest is its search's), that leg
//! falls back to a shortest path within the reserve (and the plan says `complete: false`).
//! `auto` hands the legs the whole batch's scorer, so they set up none of their own.
//! Once the plan's own time is out, the remaining legs are such shortest paths without a search
//! and the whole path is scored at the end; past the plan's grace this is a
//! [`PlanError::TimeLimit`] naming the phase.

use crate::field::distance::UNREACHABLE;
use crate::field::pose::step;
use crate::field::{Cell, Field, Heading, Pose, distances_from};
use crate::fusion::MeasurementKind;

use super::score::{Scorer, observations_along, score_observations_within};
use super::search::{SearchOutcome, exact_search};
use super::space::{OUT_OF_REGION, Space};
use super::tour::{At, Tour};
use super::{Ctx, Found, PathObservation, PlanError, checkpoint};

/// The path so far while the batch is planned leg by leg.
struct Legs<'x, 'c, 'm> {
    cx: &'x Ctx<'c, 'm>,
    statics: &'x [usize],
    tour: &'x Tour,
    visited: Vec<bool>,
    /// Where the path ends: the pose, or the waypoint last entered.
    at: At,
    pose: Pose,
    path: Vec<Cell>,
    end_heading: Heading,
    mobile_plots: Vec<usize>,
    /// B = c_min + slack: the whole path stays within it.
    budget: usize,
    score: f64,
    candidates: u64,
    complete: bool,
    /// Some leg was not planned (out of time): the score is computed over the whole path.
    unscored: bool,
}

/// One leg: its target (index into the statics), the waypoints not yet entered and the goal's
/// bit among them, the moves the tour still needs after it by arrival heading, its share of the
/// slack, the moves of the budget left and how many waypoints are left including it.
struct Leg {
    target: usize,
    plots: Vec<usize>,
    goal_bit: usize,
    tails: [u32; 4],
    slack: usize,
    room: usize,
    legs_left: usize,
}

/// A scorer over a region that holds every leg's (the whole batch's region, which `auto` builds
/// once for its exact phase too) and the local ids of its plots: the legs share its whitened
/// rows and its cache of covariances instead of setting up their own.
pub(crate) struct SharedScorer<'s, 'm> {
    pub scorer: &'s mut Scorer<'m>,
    pub local: &'s [u32],
}

/// Plans the batch leg by leg within c_min + slack, c_min from the batch's [`Tour`]; the legs
/// are scored with `shared` where it holds their regions (the numbers are the same as with a
/// scorer of their own: an entry depends only on its two plots).
pub(crate) fn plan_segmented_with(
    cx: &Ctx<'_, '_>,
    statics: &[usize],
    mut shared: Option<SharedScorer<'_, '_>>,
) -> Result<Found, PlanError> {
    let req = cx.req;
    let cells: Vec<Cell> = statics.iter().map(|&p| cx.field.plot_cell(p)).collect();
    let tour_start = std::time::Instant::now();
    let tour = Tour::new_within(cx.field, req.pose, &cells, &cx.limits.budget)?;
    tracing::debug!(
        tour_ms = tour_start.elapsed().as_secs_f64() * 1e3,
        c_min = tour.c_min,
        "segmented tour"
    );
    let mut legs = Legs {
        cx,
        statics,
        tour: &tour,
        visited: vec![false; statics.len()],
        at: At::Start,
        pose: req.pose,
        path: vec![req.pose.cell],
        end_heading: req.pose.heading,
        mobile_plots: Vec::new(),
        budget: tour.c_min + req.slack,
        score: 0.0,
        candidates: 0,
        complete: true,
        unscored: false,
    };
    while legs.visited.contains(&false) {
        let leg = legs.next_leg()?;
        let leg_start = std::time::Instant::now();
        // Legs are planned while the plan's time lasts; once it is out (or a leg's set-up runs
        // out of it), the rest are shortest paths, within the plan's grace.
        let built = if cx.limits.expired() {
            None
        } else {
            match legs.build_leg(&leg, shared.as_ref()) {
                Ok(built) => Some(built),
                Err(PlanError::TimeLimit { .. }) => None,
                Err(e) => return Err(e),
            }
        };
        match built {
            Some((space, Some(mut own), local)) => {
                legs.search_leg(&leg, leg_start, &space, &mut own, &local)?
            }
            Some((space, None, local)) => {
                let shared = shared
                    .as_mut()
                    .expect("a leg without a scorer uses the shared one");
                legs.search_leg(&leg, leg_start, &space, shared.scorer, &local)?
            }
            None => legs.shortest_fallback(&leg)?,
        }
    }
    legs.finish()
}

impl<'c, 'm> Legs<'_, 'c, 'm> {
    /// The next leg: the waypoint the tour enters first from here, given an even share of the
    /// slack still left (what earlier legs did not use carries over).
    fn next_leg(&self) -> Result<Leg, PlanError> {
        let left = (0..self.statics.len())
            .filter(|&i| !self.visited[i])
            .fold(0u64, |acc, i| acc | 1 << i);
        let target = self
            .tour
            .next_target(self.at, left)
            .ok_or(PlanError::NoPathFound { candidates: 0 })?;
        let tails = self.tour.tails(target, left & !(1 << target));
        let least = self.tour.leg_min(self.at, target, &tails);
        let room = self.budget.saturating_sub(self.path.len() - 1);
        if least == UNREACHABLE || least as usize > room {
            return Err(PlanError::Internal(format!(
                "the segmented path left {room} moves for a rest of at least {least}"
            )));
        }
        let unvisited: Vec<usize> = (0..self.statics.len())
            .filter(|&i| !self.visited[i])
            .collect();
        let legs_left = unvisited.len();
        Ok(Leg {
            target,
            plots: unvisited.iter().map(|&i| self.statics[i]).collect(),
            goal_bit: unvisited
                .iter()
                .position(|&i| i == target)
                .expect("target unvisited"),
            tails,
            slack: (room - least as usize) / legs_left,
            room,
            legs_left,
        })
    }

    /// Out of time: the leg is a shortest path (within its tails), scored with the whole path at
    /// the end.
    fn shortest_fallback(&mut self, leg: &Leg) -> Result<(), PlanError> {
        checkpoint(
            &self.cx.limits.grace,
            "completing the segmented path with shortest legs",
        )?;
        let to = self.cx.field.plot_cell(self.statics[leg.target]);
        let (leg_cells, leg_heading) = shortest_leg(self.cx.field, self.pose, to, &leg.tails)?;
        self.complete = false;
        self.unscored = true;
        self.append_leg(leg, &leg_cells, leg_heading);
        Ok(())
    }

    /// The leg's exact search within its share of the time (a shortest leg when it finds
    /// nothing), appended to the path.
    fn search_leg(
        &mut self,
        leg: &Leg,
        leg_start: std::time::Instant,
        space: &Space<'_>,
        scorer: &mut Scorer<'_>,
        local: &[u32],
    ) -> Result<(), PlanError> {
        let limits = self.cx.limits;
        let prefix: Vec<u32> = self.mobile_plots.iter().map(|&p| local[p]).collect();
        // Each leg gets an even share of the time left, so one long leg cannot starve the rest.
        let now = std::time::Instant::now();
        let share = limits.deadline.saturating_duration_since(now) / leg.legs_left as u32;
        let leg_limits = limits.sub(
            limits.max_candidates.saturating_sub(self.candidates).max(1),
            now + share,
        );
        let built = leg_start.elapsed();
        let outcome = match exact_search(space, scorer, &prefix, &leg_limits) {
            // The leg's share ran out while its bound was built: a shortest leg, like a search
            // that found nothing in time.
            Err(PlanError::TimeLimit { .. }) => SearchOutcome {
                best: None,
                candidates: 0,
                complete: false,
            },
            other => other?,
        };
        tracing::debug!(
            target = leg.target,
            region = local.iter().filter(|&&l| l != OUT_OF_REGION).count(),
            c_min = space.c_min,
            budget = space.budget,
            slack = leg.slack,
            build_ms = built.as_secs_f64() * 1e3,
            total_ms = leg_start.elapsed().as_secs_f64() * 1e3,
            candidates = outcome.candidates,
            complete = outcome.complete,
            "segmented leg"
        );
        self.candidates += outcome.candidates;
        self.complete &= outcome.complete;
        let (leg_cells, leg_heading) = match &outcome.best {
            Some(best) => {
                self.score += best.score;
                space.path_cells(&best.edges)
            }
            None => {
                self.complete = false;
                let to = self.cx.field.plot_cell(self.statics[leg.target]);
                shortest_leg(self.cx.field, self.pose, to, &leg.tails)?
            }
        };
        let mobile_before = self.mobile_plots.len();
        self.append_leg(leg, &leg_cells, leg_heading);
        if outcome.best.is_none() && !self.unscored {
            // The fallback leg was not scored by a search: score it now, given the earlier legs.
            let ids: Vec<u32> = self.mobile_plots.iter().map(|&p| local[p]).collect();
            self.score += scorer.score_from_scratch(&ids)?
                - scorer.score_from_scratch(&ids[..mobile_before])?;
        }
        Ok(())
    }

    /// Appends a leg's cells: marks the waypoints it first-entered, collects its mobile samples
    /// and moves on to its end.
    fn append_leg(&mut self, leg: &Leg, leg_cells: &[Cell], leg_heading: Heading) {
        let leg_obs =
            observations_along(self.cx.field, self.cx.model.holdout, leg_cells, &leg.plots);
        mark_leg(
            &leg_obs,
            self.statics,
            &mut self.visited,
            &mut self.mobile_plots,
        );
        self.path.extend_from_slice(&leg_cells[1..]);
        self.end_heading = leg_heading;
        self.pose = Pose::new(*self.path.last().expect("non-empty"), self.end_heading);
        self.at = At::Waypoint(leg.target, leg_heading);
    }

    fn finish(self) -> Result<Found, PlanError> {
        let cx = self.cx;
        let mut score = self.score;
        if self.unscored {
            let started = std::time::Instant::now();
            let observations =
                observations_along(cx.field, cx.model.holdout, &self.path, self.statics);
            score = score_observations_within(
                &cx.model,
                &observations,
                cx.req.criterion,
                &cx.limits.grace,
            )?;
            tracing::debug!(
                score_ms = started.elapsed().as_secs_f64() * 1e3,
                observations = observations.len(),
                "segmented path scored whole"
            );
        }
        Ok(Found {
            path: self.path,
            end_heading: self.end_heading,
            score,
            budget: self.budget,
            c_min: self.tour.c_min,
            c_min_exact: self.tour.exact,
            candidates: self.candidates,
            complete: self.complete,
        })
    }

    /// One leg's space (goal: its target; the tour's rest reserved by arrival heading; budget
    /// within the room left) and its scorer over the leg's region plus the earlier legs' mobile
    /// plots, built within the plan's budget; `None` for the scorer when `shared` holds that
    /// region (the local ids are then the shared scorer's, other plots out of the region).
    #[allow(clippy::type_complexity)]
    fn build_leg(
        &self,
        leg: &Leg,
        shared: Option<&SharedScorer<'_, '_>>,
    ) -> Result<(Space<'c>, Option<Scorer<'m>>, Vec<u32>), PlanError> {
        let Ctx {
            field,
            model,
            req,
            limits,
        } = *self.cx;
        let mut space = Space::with_tail_within(
            field,
            self.pose,
            &leg.plots,
            1u64 << leg.goal_bit,
            leg.tails,
            leg.slack,
            &limits.budget,
        )?;
        if space.c_min > leg.room {
            return Err(PlanError::Internal(format!(
                "a segmented leg needs {} moves, {} are left",
                space.c_min, leg.room
            )));
        }
        space.budget = space.budget.min(leg.room);
        let mut region = space.region_plots(model.holdout);
        region.extend(self.mobile_plots.iter().copied());
        region.sort_unstable();
        region.dedup();
        if let Some(shared) = shared
            && region.iter().all(|&p| shared.local[p] != OUT_OF_REGION)
        {
            let mut local = vec![OUT_OF_REGION; field.plot_count()];
            for &p in &region {
                local[p] = shared.local[p];
            }
            space.attach_observations(&local, model.holdout);
            return Ok((space, None, local));
        }
        // A scorer that leaves the leg no time to search is of no use: its set-up ends (and,
        // projected past that, stops early) at 3/4 of the time left, a quarter kept for the
        // search.
        let now = std::time::Instant::now();
        let setup = limits
            .budget
            .narrowed(now + limits.deadline.saturating_duration_since(now) * 3 / 4);
        let scorer = Scorer::build_within(&model, region, self.statics, req.criterion, &setup)?;
        let local = scorer.local_ids(field.plot_count());
        space.attach_observations(&local, model.holdout);
        Ok((space, Some(scorer), local))
    }
}

/// Marks the waypoints a leg first-entered as visited and collects its mobile samples.
fn mark_leg(
    leg_obs: &[PathObservation],
    statics: &[usize],
    visited: &mut [bool],
    mobile_plots: &mut Vec<usize>,
) {
    for o in leg_obs {
        match o.kind {
            MeasurementKind::Static => {
                let i = statics
                    .iter()
                    .position(|&s| s == o.plot)
                    .expect("static is a waypoint");
                visited[i] = true;
            }
            MeasurementKind::Mobile => mobile_plots.push(o.plot),
        }
    }
}

/// The heading of the move from `a` to the adjacent cell `b`.
fn move_heading(a: Cell, b: Cell) -> Heading {
    match (b.0 as isize - a.0 as isize, b.1 as isize - a.1 as isize) {
        (-1, 0) => Heading::N,
        (0, 1) => Heading::E,
        (1, 0) => Heading::S,
        _ => Heading::W,
    }
}

/// A path from `from` until it first enters `to` with the fewest moves plus `tails[h]` (h the
/// heading of its last move), along the BFS tree of `from` (ties: first heading in canonical
/// order). The shortest way into `to` with one heading may pass `to` with another first; it is
/// then cut there, which never costs more (from that entry the rest of the way is one option).
pub(crate) fn shortest_leg(
    field: &Field,
    from: Pose,
    to: Cell,
    tails: &[u32; 4],
) -> Result<(Vec<Cell>, Heading), PlanError> {
    let layout = field.layout();
    let (height, width) = (layout.height(), layout.width());
    let fwd = distances_from(layout, from);
    let mut best: Option<(usize, Cell, Heading)> = None;
    for h in Heading::ALL {
        let tail = tails[h.index()];
        let Some(behind) = step(to, h.opposite(), height, width).filter(|&c| layout.is_free(c))
        else {
            continue;
        };
        for before in Heading::ALL.into_iter().filter(|&b| b != h.opposite()) {
            if let Some(d) = fwd.get(behind, before).filter(|_| tail != UNREACHABLE) {
                let total = d + 1 + tail as usize;
                if best.is_none_or(|(b, _, _)| total < b) {
                    best = Some((total, behind, before));
                }
            }
        }
    }
    let (_, behind, before) = best.ok_or(PlanError::NoPathFound { candidates: 0 })?;
    let mut cells = vec![to, behind];
    let (mut cell, mut heading) = (behind, before);
    let mut d = fwd.get(cell, heading).expect("reached");
    while d > 0 {
        let prev = step(cell, heading.opposite(), height, width);
        let prev_heading = prev.and_then(|prev| {
            Heading::ALL
                .into_iter()
                .filter(|&b| b != heading.opposite())
                .find(|&b| fwd.get(prev, b) == Some(d - 1))
        });
        let (Some(prev), Some(prev_heading)) = (prev, prev_heading) else {
            return Err(PlanError::Internal("distance table has no descent".into()));
        };
        cells.push(prev);
        (cell, heading, d) = (prev, prev_heading, d - 1);
    }
    cells.reverse();
    let first = 1 + cells[1..]
        .iter()
        .position(|&c| c == to)
        .expect("the path ends on `to`");
    cells.truncate(first + 1);
    let end_heading = move_heading(cells[first - 1], cells[first]);
    Ok((cells, end_heading))
}
