//! The strategies of DESIGN.md 5.9, each returning the same [`Plan`] shape: max_entropy (with the
//! exact, enumerate, segmented and auto planners), shortest, equi_sample and the naive
//! serpentine coverage. Seeded choices use `ChaCha8Rng::seed_from_u64(req.seed)`.

use std::time::Instant;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::field::{Cell, Field, Heading, Pose, pose::step};
use crate::fusion::MeasurementKind;

use super::enumerate::enumerate_cells;
use super::greedy::select_static_plots_within;
use super::score::{Scorer, observations_along, score_observations_within};
use super::search::{exact_search, for_each_candidate};
use super::segmented::plan_segmented;
use super::space::Space;
use super::{
    DEFAULT_NAIVE_DISTANCE, Limits, MAX_EXACT_WAYPOINTS, PathObservation, Plan, PlanError,
    PlanModel, PlanRequest, Planner,
};

/// Regions larger than this are not given to the exact planner (dense covariance of the region).
pub(crate) const MAX_EXACT_REGION: usize = 3000;

/// No path found: because the time ran out ([`PlanError::TimeLimit`]) or because none exists
/// within the other limits.
fn no_path(candidates: u64, limits: &Limits) -> PlanError {
    if limits.expired() {
        PlanError::TimeLimit {
            phase: format!("searching the paths ({candidates} candidates examined)"),
        }
    } else {
        PlanError::NoPathFound { candidates }
    }
}

fn all_bits(n: usize) -> u64 {
    if n >= 64 { u64::MAX } else { (1u64 << n) - 1 }
}

#[allow(clippy::too_many_arguments)]
fn finish(
    field: &Field,
    model: &PlanModel<'_>,
    static_plots: Vec<usize>,
    path: Vec<Cell>,
    end_heading: Heading,
    budget: usize,
    score: f64,
    candidates: u64,
    complete: bool,
) -> Plan {
    let observations = observations_along(field, model.holdout, &path, &static_plots);
    Plan {
        static_plots,
        length: path.len() - 1,
        path,
        end_heading,
        observations,
        budget,
        score,
        candidates,
        complete,
        elapsed: Default::default(),
    }
}

/// The full-batch space with its scorer attached.
fn full_space<'f, 'g>(
    field: &'f Field,
    model: &PlanModel<'g>,
    req: &PlanRequest,
    statics: &[usize],
    limits: &Limits,
) -> Result<(Space<'f>, Scorer<'g>, Vec<u32>), PlanError> {
    let mut space = Space::new_within(
        field,
        req.pose,
        statics,
        all_bits(statics.len()),
        req.slack,
        &limits.budget,
    )?;
    let region = space.region_plots(model.holdout);
    if region.len() > MAX_EXACT_REGION {
        return Err(PlanError::InvalidRequest {
            reason: format!(
                "{} plots lie within the budget, more than the exact planners handle ({MAX_EXACT_REGION}); use the segmented planner",
                region.len()
            ),
        });
    }
    let scorer = Scorer::build_within(model, region, statics, req.criterion, &limits.budget)?;
    let local = scorer.local_ids(field.plot_count());
    space.attach_observations(&local, model.holdout);
    Ok((space, scorer, local))
}

fn exact_plan(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    statics: &[usize],
    limits: &Limits,
) -> Result<Plan, PlanError> {
    let (space, mut scorer, _) = full_space(field, model, req, statics, limits)?;
    let outcome = exact_search(&space, &mut scorer, &[], limits)?;
    let best = outcome
        .best
        .ok_or_else(|| no_path(outcome.candidates, limits))?;
    let (path, heading) = space.path_cells(&best.edges);
    Ok(finish(
        field,
        model,
        statics.to_vec(),
        path,
        heading,
        space.budget,
        best.score,
        outcome.candidates,
        outcome.complete,
    ))
}

fn enumerate_plan(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    statics: &[usize],
    limits: &Limits,
) -> Result<Plan, PlanError> {
    let (space, mut scorer, local) = full_space(field, model, req, statics, limits)?;
    let (best, candidates, complete) =
        enumerate_cells(&space, &mut scorer, &local, model.holdout, &[], limits)?;
    let best = best.ok_or_else(|| no_path(candidates, limits))?;
    Ok(finish(
        field,
        model,
        statics.to_vec(),
        best.path,
        best.end_heading,
        space.budget,
        best.score,
        candidates,
        complete,
    ))
}

fn segmented_plan(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    statics: &[usize],
    limits: &Limits,
) -> Result<Plan, PlanError> {
    let s = plan_segmented(field, model, req, statics, limits)?;
    Ok(finish(
        field,
        model,
        statics.to_vec(),
        s.path,
        s.end_heading,
        s.budget,
        s.score,
        s.candidates,
        s.complete,
    ))
}

/// max_entropy with the requested planner. `auto`: exact within half the remaining time (when the
/// batch and the region are small enough), else segmented with what is left.
pub(crate) fn max_entropy_with(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    statics: &[usize],
    limits: &Limits,
) -> Result<Plan, PlanError> {
    match req.planner {
        Planner::Exact => exact_plan(field, model, req, statics, limits),
        Planner::Enumerate => enumerate_plan(field, model, req, statics, limits),
        Planner::Segmented => segmented_plan(field, model, req, statics, limits),
        Planner::Auto => {
            let mut partial = None;
            if statics.len() <= MAX_EXACT_WAYPOINTS {
                let now = Instant::now();
                let _span = tracing::debug_span!("auto: exact first").entered();
                let half = limits.deadline.saturating_duration_since(now) / 2;
                let first = limits.sub(limits.max_candidates, now + half);
                match exact_plan(field, model, req, statics, &first) {
                    Ok(plan) if plan.complete => return Ok(plan),
                    Ok(plan) => partial = Some(plan),
                    Err(PlanError::InvalidRequest { .. }) | Err(PlanError::NoPathFound { .. }) => {}
                    // The exact half ran out while setting up: the segmented planner gets the rest.
                    Err(PlanError::TimeLimit { .. }) if !limits.expired() => {}
                    Err(e) => return Err(e),
                }
            }
            match segmented_plan(field, model, req, statics, limits) {
                Ok(plan) => Ok(plan),
                Err(e) => partial.ok_or(e),
            }
        }
    }
}

pub(crate) fn max_entropy(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    limits: &Limits,
) -> Result<Plan, PlanError> {
    let started = Instant::now();
    let statics = select_static_plots_within(model, req.p, &limits.budget)?;
    tracing::debug!(
        greedy_ms = started.elapsed().as_secs_f64() * 1e3,
        p = req.p,
        "static set selected"
    );
    max_entropy_with(field, model, req, &statics, limits)
}

/// A uniformly drawn (seeded) minimum-cost path through the greedy static set.
pub(crate) fn shortest(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    limits: &Limits,
) -> Result<Plan, PlanError> {
    let statics = select_static_plots_within(model, req.p, &limits.budget)?;
    let mut space = Space::new_within(
        field,
        req.pose,
        &statics,
        all_bits(statics.len()),
        0,
        &limits.budget,
    )?;
    space.attach_observations(&vec![0; field.plot_count()], model.holdout);
    let mut rng = ChaCha8Rng::seed_from_u64(req.seed);
    let mut chosen: Option<Vec<u32>> = None;
    let mut seen = 0u64;
    let (candidates, complete) = for_each_candidate(&space, limits, &mut |edges, _, _| {
        seen += 1;
        if rng.random_range(0..seen) == 0 {
            chosen = Some(edges.to_vec());
        }
    })?;
    let edges = chosen.ok_or_else(|| no_path(candidates, limits))?;
    plan_along_edges(
        field, model, req, &space, statics, &edges, candidates, complete, limits,
    )
}

/// The plan that drives the candidate `edges` of `space`: its cells, observations and score.
#[allow(clippy::too_many_arguments)]
fn plan_along_edges(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    space: &Space,
    statics: Vec<usize>,
    edges: &[u32],
    candidates: u64,
    complete: bool,
    limits: &Limits,
) -> Result<Plan, PlanError> {
    let (path, heading) = space.path_cells(edges);
    let obs = observations_along(field, model.holdout, &path, &statics);
    let score = score_observations_within(model, &obs, req.criterion, &limits.grace)?;
    Ok(finish(
        field,
        model,
        statics,
        path,
        heading,
        space.budget,
        score,
        candidates,
        complete,
    ))
}

/// A uniformly drawn (seeded) candidate with as many mobile samples as the max-entropy plan
/// (or, if a limit or the segmented planner makes that count unattainable, the closest count).
pub(crate) fn equi_sample(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    limits: &Limits,
) -> Result<Plan, PlanError> {
    let statics = select_static_plots_within(model, req.p, &limits.budget)?;
    let reference = max_entropy_with(field, model, req, &statics, limits)?;
    let want = reference.mobile_count();
    let space = Space::new_within(
        field,
        req.pose,
        &statics,
        all_bits(statics.len()),
        req.slack,
        &limits.grace,
    );
    // Out of time after the reference plan: the reference has the wanted count by definition.
    let mut space = match space {
        Err(PlanError::TimeLimit { .. }) => {
            let mut plan = reference;
            plan.complete = false;
            return Ok(plan);
        }
        other => other?,
    };
    space.attach_observations(&vec![0; field.plot_count()], model.holdout);
    let mut rng = ChaCha8Rng::seed_from_u64(req.seed);
    let mut chosen: Option<Vec<u32>> = None;
    let mut best_diff = usize::MAX;
    let mut ties = 0u64;
    let (candidates, complete) = for_each_candidate(&space, limits, &mut |edges, _, mobile| {
        let diff = mobile.abs_diff(want);
        if diff < best_diff {
            best_diff = diff;
            ties = 0;
        }
        if diff == best_diff {
            ties += 1;
            if rng.random_range(0..ties) == 0 {
                chosen = Some(edges.to_vec());
            }
        }
    })?;
    let Some(edges) = chosen else {
        // No candidate examined in time: the max-entropy path itself has the wanted count.
        let mut plan = reference;
        plan.complete = false;
        return Ok(plan);
    };
    plan_along_edges(
        field,
        model,
        req,
        &space,
        statics,
        &edges,
        candidates,
        complete && best_diff == 0,
        limits,
    )
}

/// Serpentine coverage from the pose: down the current column, along the alley to the next free
/// column, up it, and so on (reversing the sweep at the field's edge). Every plot entered is
/// measured with `kind`; advances `req.distance` cells (default: the max-entropy batch's c_min).
pub(crate) fn naive(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    limits: &Limits,
    kind: MeasurementKind,
) -> Result<Plan, PlanError> {
    let distance = match req.distance {
        Some(d) => d,
        None => default_naive_distance(field, model, req, limits),
    };
    let (path, end_heading) = serpentine(field, req.pose, distance);
    limits.check("walking the serpentine")?;
    let mut observations = Vec::new();
    for &cell in path.iter().skip(1) {
        if let Some(plot) = field.plot_at(cell)
            && !model.holdout[plot]
        {
            observations.push(PathObservation { plot, kind });
        }
    }
    let mut static_plots: Vec<usize> = Vec::new();
    if kind == MeasurementKind::Static {
        for o in &observations {
            if !static_plots.contains(&o.plot) {
                static_plots.push(o.plot);
            }
        }
    }
    let score = score_observations_within(model, &observations, req.criterion, &limits.budget)?;
    Ok(Plan {
        static_plots,
        length: path.len() - 1,
        path,
        end_heading,
        observations,
        budget: distance,
        score,
        candidates: 1,
        complete: true,
        elapsed: Default::default(),
    })
}

fn default_naive_distance(
    field: &Field,
    model: &PlanModel<'_>,
    req: &PlanRequest,
    limits: &Limits,
) -> usize {
    if req.p == 0 || req.p > MAX_EXACT_WAYPOINTS {
        return DEFAULT_NAIVE_DISTANCE;
    }
    let budget = &limits.budget;
    select_static_plots_within(model, req.p, budget)
        .ok()
        .and_then(|statics| {
            Space::new_within(
                field,
                req.pose,
                &statics,
                all_bits(statics.len()),
                0,
                budget,
            )
            .ok()
        })
        .map_or(DEFAULT_NAIVE_DISTANCE, |s| s.c_min)
}

/// The serpentine walk of up to `distance` moves (stops early only when boxed in).
pub(crate) fn serpentine(field: &Field, start: Pose, distance: usize) -> (Vec<Cell>, Heading) {
    let layout = field.layout();
    let free_step = |c: Cell, h: Heading| {
        step(c, h, layout.height(), layout.width()).filter(|&n| layout.is_free(n))
    };
    let mut path = vec![start.cell];
    let (mut cell, mut heading) = (start.cell, start.heading);
    // Vertical sweep direction in the current column, horizontal sweep between columns.
    let (mut vertical, mut sweep) = if heading.is_vertical() {
        (heading, Heading::E)
    } else {
        (Heading::S, heading)
    };
    let mut in_column = heading.is_vertical();
    let mut moved_across = false;
    while path.len() - 1 < distance {
        let mv = if in_column {
            if free_step(cell, vertical).is_some() {
                Some(vertical)
            } else {
                // End of the column: cross towards the next one, then sweep the other way.
                vertical = vertical.opposite();
                in_column = false;
                moved_across = false;
                if free_step(cell, sweep).is_none() {
                    sweep = sweep.opposite();
                }
                free_step(cell, sweep).map(|_| sweep)
            }
        } else if moved_across && free_step(cell, vertical).is_some() {
            in_column = true;
            Some(vertical)
        } else if free_step(cell, sweep).is_some() {
            Some(sweep)
        } else {
            // End of the alley: go down the old direction (a turn, never a reversal).
            sweep = sweep.opposite();
            let back = vertical.opposite();
            [vertical, back]
                .into_iter()
                .find(|&h| h != heading.opposite() && free_step(cell, h).is_some())
                .inspect(|&h| {
                    vertical = h;
                    in_column = true;
                })
        };
        let Some(mv) = mv.filter(|&m| m != heading.opposite()) else {
            break;
        };
        let Some(next) = free_step(cell, mv) else {
            break;
        };
        if !in_column {
            moved_across = true;
        }
        cell = next;
        heading = mv;
        path.push(cell);
    }
    (path, heading)
}
