//! The segmented planner (DESIGN.md 5.8): order the waypoints by nearest neighbour on exact pose
//! distance, then plan each leg exactly, conditioning each leg on D, A* and the mobile samples of
//! the legs before it (**fix**: the code conditioned each leg on its own waypoint only).
//!
//! Slack: the request's slack is shared by the legs, each leg getting an even share of what is
//! left (unused slack carries over), so the whole path stays within sum(leg c_min) + slack.
//! A waypoint first entered during an earlier leg is measured static there and its own leg is
//! skipped. Each leg gets an even share of the remaining time; when a limit stops a leg before
//! any candidate, that leg falls back to a shortest path (and the plan says `complete: false`).
//! Once the plan's own time is out, the remaining legs are shortest paths without a search and
//! the whole path is scored at the end; past the plan's grace this is a
//! [`PlanError::TimeLimit`] naming the phase.

use crate::field::distance::{UNREACHABLE, state_index};
use crate::field::{Cell, Field, Heading, Pose, distances_from, distances_to_enter};
use crate::fusion::MeasurementKind;

use super::score::{Scorer, observations_along, score_observations_within};
use super::search::{SearchOutcome, exact_search};
use super::space::Space;
use super::{Ctx, Found, PathObservation, PlanError, checkpoint};

/// Nearest-neighbour order of `statics` (indices into it) from `pose` on exact distances.
pub(crate) fn nearest_neighbour_order(
    field: &Field,
    pose: Pose,
    statics: &[usize],
) -> Result<Vec<usize>, PlanError> {
    let layout = field.layout();
    let mut left: Vec<usize> = (0..statics.len()).collect();
    let mut order = Vec::with_capacity(statics.len());
    let mut at = pose;
    while !left.is_empty() {
        let fwd = distances_from(layout, at);
        let mut best: Option<(u32, usize, Heading)> = None;
        for (k, &i) in left.iter().enumerate() {
            let cell = field.plot_cell(statics[i]);
            for h in Heading::ALL {
                let mut d = fwd.raw(state_index(layout, cell, h));
                if d == 0 {
                    // Standing on it does not count: re-entry distance.
                    d = distances_to_enter(layout, cell)
                        .raw(state_index(layout, at.cell, at.heading));
                }
                if d != UNREACHABLE && best.is_none_or(|(bd, _, _)| d < bd) {
                    best = Some((d, k, h));
                }
            }
        }
        let (_, k, h) = best.ok_or(PlanError::NoPathFound { candidates: 0 })?;
        let i = left.remove(k);
        at = Pose::new(field.plot_cell(statics[i]), h);
        order.push(i);
    }
    Ok(order)
}

/// The path so far while the batch is planned leg by leg.
struct Legs<'x, 'c, 'm> {
    cx: &'x Ctx<'c, 'm>,
    statics: &'x [usize],
    visited: Vec<bool>,
    pose: Pose,
    path: Vec<Cell>,
    end_heading: Heading,
    mobile_plots: Vec<usize>,
    slack_left: usize,
    budget: usize,
    score: f64,
    candidates: u64,
    complete: bool,
    /// Some leg was not planned (out of time): the score is computed over the whole path.
    unscored: bool,
}

/// One leg: its target (index into the statics), the waypoints not yet entered and the goal's
/// bit among them, its share of the slack and how many legs are left including it.
struct Leg {
    target: usize,
    plots: Vec<usize>,
    goal_bit: usize,
    slack: usize,
    legs_left: usize,
}

/// Plans the batch leg by leg.
pub(crate) fn plan_segmented(cx: &Ctx<'_, '_>, statics: &[usize]) -> Result<Found, PlanError> {
    let req = cx.req;
    let order = nearest_neighbour_order(cx.field, req.pose, statics)?;
    let mut legs = Legs {
        cx,
        statics,
        visited: vec![false; statics.len()],
        pose: req.pose,
        path: vec![req.pose.cell],
        end_heading: req.pose.heading,
        mobile_plots: Vec::new(),
        slack_left: req.slack,
        budget: 0,
        score: 0.0,
        candidates: 0,
        complete: true,
        unscored: false,
    };
    for (pos, &target) in order.iter().enumerate() {
        if legs.visited[target] {
            continue;
        }
        let leg = legs.next_leg(&order[pos..], target);
        let leg_start = std::time::Instant::now();
        // Legs are planned while the plan's time lasts; once it is out (or a leg's set-up runs
        // out of it), the rest are shortest paths, within the plan's grace.
        let built = if cx.limits.expired() {
            None
        } else {
            match legs.build_leg(&leg) {
                Ok(built) => Some(built),
                Err(PlanError::TimeLimit { .. }) => None,
                Err(e) => return Err(e),
            }
        };
        match built {
            Some((space, mut scorer, local)) => {
                legs.search_leg(&leg, pos, leg_start, &space, &mut scorer, &local)?
            }
            None => legs.shortest_fallback(&leg)?,
        }
    }
    legs.finish()
}

impl<'c, 'm> Legs<'_, 'c, 'm> {
    fn next_leg(&self, order_left: &[usize], target: usize) -> Leg {
        let legs_left = order_left.iter().filter(|&&t| !self.visited[t]).count();
        let unvisited: Vec<usize> = (0..self.statics.len())
            .filter(|&i| !self.visited[i])
            .collect();
        Leg {
            target,
            plots: unvisited.iter().map(|&i| self.statics[i]).collect(),
            goal_bit: unvisited
                .iter()
                .position(|&i| i == target)
                .expect("target unvisited"),
            slack: self.slack_left / legs_left,
            legs_left,
        }
    }

    /// Out of time: the leg is a shortest path, scored with the whole path at the end.
    fn shortest_fallback(&mut self, leg: &Leg) -> Result<(), PlanError> {
        let (field, statics) = (self.cx.field, self.statics);
        checkpoint(
            &self.cx.limits.grace,
            "completing the segmented path with shortest legs",
        )?;
        let (leg_cells, leg_heading) =
            shortest_leg(field, self.pose, field.plot_cell(statics[leg.target]))?;
        self.complete = false;
        self.unscored = true;
        self.budget += leg_cells.len() - 1;
        let leg_obs = observations_along(field, self.cx.model.holdout, &leg_cells, &leg.plots);
        mark_leg(&leg_obs, statics, &mut self.visited, &mut self.mobile_plots);
        self.append(&leg_cells, leg_heading);
        Ok(())
    }

    /// The leg's exact search within its share of the time (a shortest leg when it finds
    /// nothing), appended to the path.
    fn search_leg(
        &mut self,
        leg: &Leg,
        pos: usize,
        leg_start: std::time::Instant,
        space: &Space<'_>,
        scorer: &mut Scorer<'_>,
        local: &[u32],
    ) -> Result<(), PlanError> {
        let (field, limits, statics) = (self.cx.field, self.cx.limits, self.statics);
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
            leg = pos,
            region = scorer.plots.len(),
            c_min = space.c_min,
            slack = leg.slack,
            build_ms = built.as_secs_f64() * 1e3,
            total_ms = leg_start.elapsed().as_secs_f64() * 1e3,
            candidates = outcome.candidates,
            complete = outcome.complete,
            "segmented leg"
        );
        self.candidates += outcome.candidates;
        self.complete &= outcome.complete;
        let (leg_cells, leg_heading, leg_len) = match &outcome.best {
            Some(best) => {
                self.score += best.score;
                let (cells, h) = space.path_cells(&best.edges);
                (cells, h, best.length)
            }
            None => {
                self.complete = false;
                let (cells, h) =
                    shortest_leg(field, self.pose, field.plot_cell(statics[leg.target]))?;
                let len = cells.len() - 1;
                (cells, h, len)
            }
        };
        self.budget += space.c_min;
        self.slack_left -= leg_len.saturating_sub(space.c_min).min(self.slack_left);
        // Mark the waypoints this leg first-entered and collect its mobile samples.
        let leg_obs = observations_along(field, self.cx.model.holdout, &leg_cells, &leg.plots);
        mark_leg(&leg_obs, statics, &mut self.visited, &mut self.mobile_plots);
        if outcome.best.is_none() && !self.unscored {
            // The fallback leg was not scored by a search: score it now, given the earlier legs.
            let ids: Vec<u32> = self.mobile_plots.iter().map(|&p| local[p]).collect();
            self.score += scorer.score_from_scratch(&ids)? - scorer.score_from_scratch(&prefix)?;
        }
        self.append(&leg_cells, leg_heading);
        Ok(())
    }

    fn append(&mut self, leg_cells: &[Cell], leg_heading: Heading) {
        self.path.extend_from_slice(&leg_cells[1..]);
        self.end_heading = leg_heading;
        self.pose = Pose::new(*self.path.last().expect("non-empty"), self.end_heading);
    }

    fn finish(self) -> Result<Found, PlanError> {
        let cx = self.cx;
        let mut score = self.score;
        if self.unscored {
            let observations =
                observations_along(cx.field, cx.model.holdout, &self.path, self.statics);
            score = score_observations_within(
                &cx.model,
                &observations,
                cx.req.criterion,
                &cx.limits.grace,
            )?;
        }
        Ok(Found {
            path: self.path,
            end_heading: self.end_heading,
            score,
            budget: self.budget + cx.req.slack,
            candidates: self.candidates,
            complete: self.complete,
        })
    }

    /// One leg's space (goal: its target) and its scorer over the leg's region plus the earlier
    /// legs' mobile plots, built within the plan's budget.
    fn build_leg(&self, leg: &Leg) -> Result<(Space<'c>, Scorer<'m>, Vec<u32>), PlanError> {
        let Ctx {
            field,
            model,
            req,
            limits,
        } = *self.cx;
        let mut space = Space::new_within(
            field,
            self.pose,
            &leg.plots,
            1u64 << leg.goal_bit,
            leg.slack,
            &limits.budget,
        )?;
        let mut region = space.region_plots(model.holdout);
        region.extend(self.mobile_plots.iter().copied());
        region.sort_unstable();
        region.dedup();
        let scorer =
            Scorer::build_within(&model, region, self.statics, req.criterion, &limits.budget)?;
        let local = scorer.local_ids(field.plot_count());
        space.attach_observations(&local, model.holdout);
        Ok((space, scorer, local))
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

/// A shortest path from `from` until entering `to`, following the exact distance table
/// (first move in canonical order among the ones that decrease the distance).
pub(crate) fn shortest_leg(
    field: &Field,
    from: Pose,
    to: Cell,
) -> Result<(Vec<Cell>, Heading), PlanError> {
    let layout = field.layout();
    let table = distances_to_enter(layout, to);
    let mut d = table.raw(state_index(layout, from.cell, from.heading));
    if d == UNREACHABLE {
        return Err(PlanError::NoPathFound { candidates: 0 });
    }
    let mut cells = vec![from.cell];
    let (mut cell, mut heading) = (from.cell, from.heading);
    while d > 0 {
        let next = heading
            .allowed_moves()
            .filter_map(|mv| {
                crate::field::pose::step(cell, mv, layout.height(), layout.width())
                    .filter(|&c| layout.is_free(c))
                    .map(|c| (c, mv))
            })
            .find(|&(c, mv)| {
                if d == 1 {
                    c == to
                } else {
                    table.raw(state_index(layout, c, mv)) == d - 1
                }
            })
            .ok_or_else(|| PlanError::Internal("distance table has no descent".into()))?;
        cell = next.0;
        heading = next.1;
        cells.push(cell);
        d -= 1;
    }
    Ok((cells, heading))
}
