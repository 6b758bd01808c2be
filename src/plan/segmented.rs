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
use super::{Limits, PathObservation, PlanError, PlanModel, PlanRequest, checkpoint};

/// A finished multi-leg path.
pub(crate) struct Segmented {
    pub path: Vec<Cell>,
    pub end_heading: Heading,
    pub score: f64,
    pub budget: usize,
    pub candidates: u64,
    pub complete: bool,
}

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

/// Plans the batch leg by leg.
pub(crate) fn plan_segmented(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    statics: &[usize],
    limits: &Limits,
) -> Result<Segmented, PlanError> {
    let order = nearest_neighbour_order(field, req.pose, statics)?;
    let mut visited = vec![false; statics.len()];
    let mut pose = req.pose;
    let mut path = vec![req.pose.cell];
    let mut end_heading = req.pose.heading;
    let mut mobile_plots: Vec<usize> = Vec::new();
    let mut slack_left = req.slack;
    let mut budget = 0usize;
    let mut score = 0.0;
    let mut candidates = 0u64;
    let mut complete = true;
    // Some leg was not planned (out of time): the score is computed over the whole path.
    let mut unscored = false;
    for (pos, &target) in order.iter().enumerate() {
        if visited[target] {
            continue;
        }
        let legs_left = order[pos..].iter().filter(|&&t| !visited[t]).count();
        let leg_slack = slack_left / legs_left;
        let unvisited: Vec<usize> = (0..statics.len()).filter(|&i| !visited[i]).collect();
        let leg_plots: Vec<usize> = unvisited.iter().map(|&i| statics[i]).collect();
        let goal_bit = unvisited
            .iter()
            .position(|&i| i == target)
            .expect("target unvisited");
        let leg_start = std::time::Instant::now();
        // Legs are planned while the plan's time lasts; once it is out (or a leg's set-up runs
        // out of it), the rest are shortest paths, within the plan's grace.
        let built = if limits.expired() {
            None
        } else {
            match build_leg(
                field,
                model,
                req,
                statics,
                &leg_plots,
                goal_bit,
                pose,
                leg_slack,
                &mobile_plots,
                limits,
            ) {
                Ok(built) => Some(built),
                Err(PlanError::TimeLimit { .. }) => None,
                Err(e) => return Err(e),
            }
        };
        let Some((space, mut scorer, local)) = built else {
            checkpoint(
                &limits.grace,
                "completing the segmented path with shortest legs",
            )?;
            let (leg_cells, leg_heading) =
                shortest_leg(field, pose, field.plot_cell(statics[target]))?;
            complete = false;
            unscored = true;
            budget += leg_cells.len() - 1;
            let leg_obs = observations_along(field, model.holdout, &leg_cells, &leg_plots);
            mark_leg(&leg_obs, statics, &mut visited, &mut mobile_plots);
            path.extend_from_slice(&leg_cells[1..]);
            end_heading = leg_heading;
            pose = Pose::new(*path.last().expect("non-empty"), end_heading);
            continue;
        };
        let prefix: Vec<u32> = mobile_plots.iter().map(|&p| local[p]).collect();
        // Each leg gets an even share of the time left, so one long leg cannot starve the rest.
        let now = std::time::Instant::now();
        let share = limits.deadline.saturating_duration_since(now) / legs_left as u32;
        let leg_limits = limits.sub(
            limits.max_candidates.saturating_sub(candidates).max(1),
            now + share,
        );
        let built = leg_start.elapsed();
        let outcome = match exact_search(&space, &mut scorer, &prefix, &leg_limits) {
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
            slack = leg_slack,
            build_ms = built.as_secs_f64() * 1e3,
            total_ms = leg_start.elapsed().as_secs_f64() * 1e3,
            candidates = outcome.candidates,
            complete = outcome.complete,
            "segmented leg"
        );
        candidates += outcome.candidates;
        complete &= outcome.complete;
        let (leg_cells, leg_heading, leg_len) = match &outcome.best {
            Some(best) => {
                score += best.score;
                let (cells, h) = space.path_cells(&best.edges);
                (cells, h, best.length)
            }
            None => {
                complete = false;
                let (cells, h) = shortest_leg(field, pose, field.plot_cell(statics[target]))?;
                let len = cells.len() - 1;
                (cells, h, len)
            }
        };
        budget += space.c_min;
        slack_left -= leg_len.saturating_sub(space.c_min).min(slack_left);
        // Mark the waypoints this leg first-entered and collect its mobile samples.
        let leg_obs = observations_along(field, model.holdout, &leg_cells, &leg_plots);
        mark_leg(&leg_obs, statics, &mut visited, &mut mobile_plots);
        if outcome.best.is_none() && !unscored {
            // The fallback leg was not scored by a search: score it now, given the earlier legs.
            let ids: Vec<u32> = mobile_plots.iter().map(|&p| local[p]).collect();
            score += scorer.score_from_scratch(&ids)? - scorer.score_from_scratch(&prefix)?;
        }
        path.extend_from_slice(&leg_cells[1..]);
        end_heading = leg_heading;
        pose = Pose::new(*path.last().expect("non-empty"), end_heading);
    }
    if unscored {
        let observations = observations_along(field, model.holdout, &path, statics);
        score = score_observations_within(model, &observations, req.criterion, &limits.grace)?;
    }
    Ok(Segmented {
        path,
        end_heading,
        score,
        budget: budget + req.slack,
        candidates,
        complete,
    })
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

/// One leg's space (goal: waypoint `goal_bit` of `leg_plots`) and its scorer over the leg's
/// region plus the earlier legs' mobile plots, built within the plan's budget.
#[allow(clippy::too_many_arguments)]
fn build_leg<'f, 'g>(
    field: &'f Field,
    model: &PlanModel<'g>,
    req: &PlanRequest,
    statics: &[usize],
    leg_plots: &[usize],
    goal_bit: usize,
    pose: Pose,
    leg_slack: usize,
    mobile_plots: &[usize],
    limits: &Limits,
) -> Result<(Space<'f>, Scorer<'g>, Vec<u32>), PlanError> {
    let mut space = Space::new_within(
        field,
        pose,
        leg_plots,
        1u64 << goal_bit,
        leg_slack,
        &limits.budget,
    )?;
    let mut region = space.region_plots(model.holdout);
    region.extend(mobile_plots.iter().copied());
    region.sort_unstable();
    region.dedup();
    let scorer = Scorer::build_within(model, region, statics, req.criterion, &limits.budget)?;
    let local = scorer.local_ids(field.plot_count());
    space.attach_observations(&local, model.holdout);
    Ok((space, scorer, local))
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
