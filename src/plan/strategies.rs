//! The strategies of DESIGN.md 5.9, each returning the same [`Plan`] shape: max_entropy (with the
//! exact, enumerate, segmented and auto planners), shortest, equi_sample and the naive
//! serpentine coverage. Each takes the request's `Ctx`. Seeded choices use
//! `ChaCha8Rng::seed_from_u64(req.seed)`.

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
    Ctx, DEFAULT_NAIVE_DISTANCE, Found, Limits, MAX_EXACT_WAYPOINTS, PathObservation, Plan,
    PlanError, Planner,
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

fn finish(cx: &Ctx<'_, '_>, static_plots: Vec<usize>, found: Found) -> Plan {
    let observations = observations_along(cx.field, cx.model.holdout, &found.path, &static_plots);
    Plan {
        static_plots,
        length: found.path.len() - 1,
        path: found.path,
        end_heading: found.end_heading,
        observations,
        budget: found.budget,
        score: found.score,
        candidates: found.candidates,
        complete: found.complete,
        elapsed: Default::default(),
    }
}

/// The whole batch's space (slack `slack`) without a scorer: every plot observed as id 0.
fn unscored_space<'c>(
    cx: &Ctx<'c, '_>,
    statics: &[usize],
    slack: usize,
    budget: &crate::work::WorkBudget,
) -> Result<Space<'c>, PlanError> {
    let mut space = Space::new_within(
        cx.field,
        cx.req.pose,
        statics,
        all_bits(statics.len()),
        slack,
        budget,
    )?;
    space.attach_observations(&vec![0; cx.field.plot_count()], cx.model.holdout);
    Ok(space)
}

/// The full-batch space with its scorer attached.
fn full_space<'c, 'm>(
    cx: &Ctx<'c, 'm>,
    statics: &[usize],
) -> Result<(Space<'c>, Scorer<'m>, Vec<u32>), PlanError> {
    let Ctx {
        field,
        model,
        req,
        limits,
    } = *cx;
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
    let scorer = Scorer::build_within(&model, region, statics, req.criterion, &limits.budget)?;
    let local = scorer.local_ids(field.plot_count());
    space.attach_observations(&local, model.holdout);
    Ok((space, scorer, local))
}

fn exact_plan(cx: &Ctx<'_, '_>, statics: &[usize]) -> Result<Plan, PlanError> {
    let (space, mut scorer, _) = full_space(cx, statics)?;
    let outcome = exact_search(&space, &mut scorer, &[], cx.limits)?;
    let best = outcome
        .best
        .ok_or_else(|| no_path(outcome.candidates, cx.limits))?;
    let (path, end_heading) = space.path_cells(&best.edges);
    let found = Found {
        path,
        end_heading,
        budget: space.budget,
        score: best.score,
        candidates: outcome.candidates,
        complete: outcome.complete,
    };
    Ok(finish(cx, statics.to_vec(), found))
}

fn enumerate_plan(cx: &Ctx<'_, '_>, statics: &[usize]) -> Result<Plan, PlanError> {
    let (space, mut scorer, local) = full_space(cx, statics)?;
    let (best, candidates, complete) = enumerate_cells(
        &space,
        &mut scorer,
        &local,
        cx.model.holdout,
        &[],
        cx.limits,
    )?;
    let best = best.ok_or_else(|| no_path(candidates, cx.limits))?;
    let found = Found {
        path: best.path,
        end_heading: best.end_heading,
        budget: space.budget,
        score: best.score,
        candidates,
        complete,
    };
    Ok(finish(cx, statics.to_vec(), found))
}

fn segmented_plan(cx: &Ctx<'_, '_>, statics: &[usize]) -> Result<Plan, PlanError> {
    let found = plan_segmented(cx, statics)?;
    Ok(finish(cx, statics.to_vec(), found))
}

/// max_entropy with the requested planner. `auto`: exact within half the remaining time (when the
/// batch and the region are small enough), else segmented with what is left.
pub(crate) fn max_entropy_with(cx: &Ctx<'_, '_>, statics: &[usize]) -> Result<Plan, PlanError> {
    let limits = cx.limits;
    match cx.req.planner {
        Planner::Exact => exact_plan(cx, statics),
        Planner::Enumerate => enumerate_plan(cx, statics),
        Planner::Segmented => segmented_plan(cx, statics),
        Planner::Auto => {
            let mut partial = None;
            if statics.len() <= MAX_EXACT_WAYPOINTS {
                let now = Instant::now();
                let _span = tracing::debug_span!("auto: exact first").entered();
                let half = limits.deadline.saturating_duration_since(now) / 2;
                let first = limits.sub(limits.max_candidates, now + half);
                match exact_plan(&cx.within(&first), statics) {
                    Ok(plan) if plan.complete => return Ok(plan),
                    Ok(plan) => partial = Some(plan),
                    Err(PlanError::InvalidRequest { .. }) | Err(PlanError::NoPathFound { .. }) => {}
                    // The exact half ran out while setting up: the segmented planner gets the rest.
                    Err(PlanError::TimeLimit { .. }) if !limits.expired() => {}
                    Err(e) => return Err(e),
                }
            }
            match segmented_plan(cx, statics) {
                Ok(plan) => Ok(plan),
                Err(e) => partial.ok_or(e),
            }
        }
    }
}

pub(crate) fn max_entropy(cx: &Ctx<'_, '_>) -> Result<Plan, PlanError> {
    let started = Instant::now();
    let statics = select_static_plots_within(&cx.model, cx.req.p, &cx.limits.budget)?;
    tracing::debug!(
        greedy_ms = started.elapsed().as_secs_f64() * 1e3,
        p = cx.req.p,
        "static set selected"
    );
    max_entropy_with(cx, &statics)
}

/// A uniformly drawn (seeded) minimum-cost path through the greedy static set.
pub(crate) fn shortest(cx: &Ctx<'_, '_>) -> Result<Plan, PlanError> {
    let limits = cx.limits;
    let statics = select_static_plots_within(&cx.model, cx.req.p, &limits.budget)?;
    let space = unscored_space(cx, &statics, 0, &limits.budget)?;
    let mut rng = ChaCha8Rng::seed_from_u64(cx.req.seed);
    let mut chosen: Option<Vec<u32>> = None;
    let mut seen = 0u64;
    let (candidates, complete) = for_each_candidate(&space, limits, &mut |edges, _, _| {
        seen += 1;
        if rng.random_range(0..seen) == 0 {
            chosen = Some(edges.to_vec());
        }
    })?;
    let edges = chosen.ok_or_else(|| no_path(candidates, limits))?;
    plan_along_edges(cx, &space, statics, &edges, candidates, complete)
}

/// The plan that drives the candidate `edges` of `space`: its cells, observations and score.
fn plan_along_edges(
    cx: &Ctx<'_, '_>,
    space: &Space,
    statics: Vec<usize>,
    edges: &[u32],
    candidates: u64,
    complete: bool,
) -> Result<Plan, PlanError> {
    let (path, end_heading) = space.path_cells(edges);
    let obs = observations_along(cx.field, cx.model.holdout, &path, &statics);
    let score = score_observations_within(&cx.model, &obs, cx.req.criterion, &cx.limits.grace)?;
    let found = Found {
        path,
        end_heading,
        budget: space.budget,
        score,
        candidates,
        complete,
    };
    Ok(finish(cx, statics, found))
}

/// A uniformly drawn (seeded) candidate with as many mobile samples as the max-entropy plan
/// (or, if a limit or the segmented planner makes that count unattainable, the closest count).
pub(crate) fn equi_sample(cx: &Ctx<'_, '_>) -> Result<Plan, PlanError> {
    let limits = cx.limits;
    let statics = select_static_plots_within(&cx.model, cx.req.p, &limits.budget)?;
    let reference = max_entropy_with(cx, &statics)?;
    let want = reference.mobile_count();
    // Out of time after the reference plan: the reference has the wanted count by definition.
    let space = match unscored_space(cx, &statics, cx.req.slack, &limits.grace) {
        Err(PlanError::TimeLimit { .. }) => {
            let mut plan = reference;
            plan.complete = false;
            return Ok(plan);
        }
        other => other?,
    };
    let mut rng = ChaCha8Rng::seed_from_u64(cx.req.seed);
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
    let complete = complete && best_diff == 0;
    plan_along_edges(cx, &space, statics, &edges, candidates, complete)
}

/// Serpentine coverage from the pose: down the current column, along the alley to the next free
/// column, up it, and so on (reversing the sweep at the field's edge). Every plot entered is
/// measured with `kind`; advances `req.distance` cells (default: the max-entropy batch's c_min).
pub(crate) fn naive(cx: &Ctx<'_, '_>, kind: MeasurementKind) -> Result<Plan, PlanError> {
    let Ctx {
        field,
        model,
        req,
        limits,
    } = *cx;
    let distance = match req.distance {
        Some(d) => d,
        None => default_naive_distance(cx),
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
    let score = score_observations_within(&model, &observations, req.criterion, &limits.budget)?;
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

fn default_naive_distance(cx: &Ctx<'_, '_>) -> usize {
    let Ctx {
        field,
        model,
        req,
        limits,
    } = *cx;
    if req.p == 0 || req.p > MAX_EXACT_WAYPOINTS {
        return DEFAULT_NAIVE_DISTANCE;
    }
    let budget = &limits.budget;
    select_static_plots_within(&model, req.p, budget)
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
