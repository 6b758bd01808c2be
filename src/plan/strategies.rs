//! The strategies of DESIGN.md 5.9, each returning the same [`Plan`] shape: max_entropy (with the
//! exact, enumerate, segmented and auto planners), shortest, equi_sample and the naive
//! serpentine coverage. Each takes the request's `Ctx`. Seeded choices use
//! `ChaCha8Rng::seed_from_u64(req.seed)`. Every max-entropy planner budgets c_min + slack with
//! the same c_min (the exact shortest path through the batch), so a request means one thing
//! whichever planner answers it.

use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::field::{Cell, Field, Heading, Pose, pose::step};
use crate::fusion::MeasurementKind;

use super::enumerate::enumerate_cells;
use super::greedy::select_static_plots_by;
use super::score::{Scorer, observations_along, score_observations_within};
use super::search::{SearchOutcome, exact_search, exact_search_above, for_each_candidate};
use super::segmented::{SharedScorer, plan_segmented_with};
use super::space::Space;
use super::{
    Ctx, DEFAULT_NAIVE_DISTANCE, Found, Limits, MAX_EXACT_WAYPOINTS, PathObservation, Plan,
    PlanError, Planner,
};

/// Regions larger than this are not given to the exact planner (dense covariance of the region).
pub(crate) const MAX_EXACT_REGION: usize = 3000;

/// `auto`'s segmented plan stops its leg searches at 1/this of the time limit from the plan's
/// start, and no sooner than [`AUTO_SEGMENTED_AT_LEAST`] (312 ms of the default 5 s).
pub(crate) const AUTO_SEGMENTED_SHARE: u32 = 16;
/// The least time `auto`'s leg searches get from the plan's start (within the time limit).
pub(crate) const AUTO_SEGMENTED_AT_LEAST: Duration = Duration::from_millis(300);
/// `auto`'s exact search after the segmented plan ends at 1/this of the time limit from the
/// plan's start, and no sooner than [`AUTO_EXACT_AT_LEAST`] (156 ms of the default 5 s): what it
/// has not proved by then it rarely proves within the limit (on the benchmark's 2,500-plot
/// fields it finishes within milliseconds, or takes some 0.4 s, or seconds), and the segmented
/// plan it tries to beat is already within the budget.
pub(crate) const AUTO_EXACT_SHARE: u32 = 32;
/// The least time from the plan's start to the end of `auto`'s exact phase (within the limit).
pub(crate) const AUTO_EXACT_AT_LEAST: Duration = Duration::from_millis(150);
/// A whole-batch region of at most this many plots (the paper's field has 375) makes a search
/// space whose bound tables and candidates are few: `auto` runs its exact search first (the
/// segmented plan only when it does not finish), until 1/[`AUTO_SMALL_EXACT_SHARE`] of the time
/// limit from the plan's start, so that it finishes on a slow or busy machine too (in a release
/// build it takes milliseconds there).
pub(crate) const AUTO_SMALL_REGION: usize = 500;
/// See [`AUTO_SMALL_REGION`].
pub(crate) const AUTO_SMALL_EXACT_SHARE: u32 = 4;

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
    let length = found.path.len() - 1;
    Plan {
        static_plots,
        length,
        path: found.path,
        end_heading: found.end_heading,
        observations,
        budget: found.budget,
        c_min: found.c_min,
        c_min_exact: found.c_min_exact,
        slack_unused: found.budget.saturating_sub(length),
        score: found.score,
        candidates: found.candidates,
        complete: found.complete,
        elapsed: Default::default(),
    }
}

/// A path through the whole batch's `space` (whose c_min is exact).
fn found_in(
    space: &Space<'_>,
    (path, end_heading): (Vec<Cell>, Heading),
    score: f64,
    candidates: u64,
    complete: bool,
) -> Found {
    Found {
        path,
        end_heading,
        budget: space.budget,
        c_min: space.c_min,
        c_min_exact: true,
        score,
        candidates,
        complete,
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
    let budget = &cx.limits.budget;
    let all = all_bits(statics.len());
    let mut space = Space::new_within(cx.field, cx.req.pose, statics, all, cx.req.slack, budget)?;
    let region = space.region_plots(cx.model.holdout);
    if region.len() > MAX_EXACT_REGION {
        return Err(PlanError::InvalidRequest {
            reason: format!(
                "{} plots lie within the budget, more than the exact planners handle ({MAX_EXACT_REGION}); use the segmented planner",
                region.len()
            ),
        });
    }
    let scorer = Scorer::build_within(&cx.model, region, statics, cx.req.criterion, budget)?;
    let local = scorer.local_ids(cx.field.plot_count());
    space.attach_observations(&local, cx.model.holdout);
    Ok((space, scorer, local))
}

fn exact_plan(cx: &Ctx<'_, '_>, statics: &[usize]) -> Result<Plan, PlanError> {
    let (space, mut scorer, _) = full_space(cx, statics)?;
    let outcome = exact_search(&space, &mut scorer, &[], cx.limits)?;
    let candidates = outcome.candidates;
    searched_plan(cx, &space, statics, outcome).ok_or_else(|| no_path(candidates, cx.limits))
}

/// The plan of a search over the whole batch's `space`: its best candidate (`complete` when the
/// search finished); `None` when it found none.
fn searched_plan(
    cx: &Ctx<'_, '_>,
    space: &Space<'_>,
    statics: &[usize],
    outcome: SearchOutcome,
) -> Option<Plan> {
    let best = outcome.best?;
    let cells = space.path_cells(&best.edges);
    let found = found_in(
        space,
        cells,
        best.score,
        outcome.candidates,
        outcome.complete,
    );
    Some(finish(cx, statics.to_vec(), found))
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
    let cells = (best.path, best.end_heading);
    let found = found_in(&space, cells, best.score, candidates, complete);
    Ok(finish(cx, statics.to_vec(), found))
}

fn segmented_plan(cx: &Ctx<'_, '_>, statics: &[usize]) -> Result<Plan, PlanError> {
    let found = plan_segmented_with(cx, statics, None)?;
    Ok(finish(cx, statics.to_vec(), found))
}

/// `auto`: the whole batch's space and scorer first, when its region fits the exact planner
/// (one set-up for every phase). A region of at most [`AUTO_SMALL_REGION`] plots (the paper's
/// field) gets the exact search first, until [`AUTO_SMALL_EXACT_SHARE`] of the time limit from
/// the plan's start (at least [`AUTO_EXACT_AT_LEAST`]): when it finishes, its optimum is the
/// answer, with no segmented plan made. Otherwise the segmented plan (within the exact planner's
/// budget, its leg searches until [`AUTO_SEGMENTED_SHARE`] of the time limit from the plan's
/// start, at least [`AUTO_SEGMENTED_AT_LEAST`]), scored with that scorer; on a small region the
/// better of it and the exact search's best so far, on a larger one then the exact search for a
/// better candidate, pruned from its root on by the segmented plan's score, until
/// [`AUTO_EXACT_SHARE`] of the time limit from the plan's start (at least
/// [`AUTO_EXACT_AT_LEAST`]): an answer never waits long for a search that does not finish.
/// `complete: true` only for the optimum: the exact search finished (its plan is the exact
/// planner's), or proved that nothing beats the segmented plan.
fn auto_plan(cx: &Ctx<'_, '_>, statics: &[usize]) -> Result<Plan, PlanError> {
    let limits = cx.limits;
    let phase_end = auto_phase_end(cx);
    let searches = limits.sub(
        limits.max_candidates,
        phase_end(AUTO_SEGMENTED_SHARE, AUTO_SEGMENTED_AT_LEAST),
    );
    let mut whole = if statics.len() <= MAX_EXACT_WAYPOINTS {
        let _span = tracing::debug_span!("auto: the whole batch's scorer").entered();
        match full_space(&cx.within(&searches), statics) {
            Ok(whole) => Some(whole),
            // Too large a region for the exact planner, or no time for it: legs on their own.
            Err(PlanError::InvalidRequest { .. } | PlanError::TimeLimit { .. }) => None,
            Err(e) => return Err(e),
        }
    } else {
        None
    };
    let mut first = None;
    if let Some((space, scorer, _)) = whole.as_mut()
        && scorer.plots.len() <= AUTO_SMALL_REGION
    {
        let _span = tracing::debug_span!("auto: exact first").entered();
        let share = limits.sub(
            limits.max_candidates,
            phase_end(AUTO_SMALL_EXACT_SHARE, AUTO_EXACT_AT_LEAST),
        );
        match exact_search(space, scorer, &[], &share) {
            Ok(outcome) => match searched_plan(cx, space, statics, outcome) {
                Some(plan) if plan.complete => return Ok(plan),
                plan => first = plan,
            },
            // Out of time before a candidate: the segmented plan gets the rest.
            Err(PlanError::TimeLimit { .. }) if !limits.expired() => {}
            Err(e) => return Err(e),
        }
    }
    let spent = first.as_ref().map_or(0, |plan| plan.candidates);
    let searches = limits.sub(
        limits.max_candidates.saturating_sub(spent).max(1),
        searches.deadline,
    );
    let found = {
        let _span = tracing::debug_span!("auto: segmented").entered();
        match plan_segmented_with(&cx.within(&searches), statics, shared(&mut whole)) {
            // Its share ran out before a path existed: the rest of the plan's time.
            Err(PlanError::TimeLimit { .. }) if !limits.expired() => {
                plan_segmented_with(cx, statics, shared(&mut whole))?
            }
            other => other?,
        }
    };
    let mut segmented = finish(cx, statics.to_vec(), found);
    segmented.complete = false; // not known to be the optimum yet
    segmented.candidates += spent;
    if let Some(first) = first {
        return Ok(better_of(first, segmented));
    }
    let Some((space, mut scorer, _)) = whole else {
        return Ok(segmented);
    };
    let left = limits.max_candidates.saturating_sub(segmented.candidates);
    let exact = limits.sub(
        left.max(1),
        phase_end(AUTO_EXACT_SHARE, AUTO_EXACT_AT_LEAST),
    );
    if exact.expired() {
        return Ok(segmented);
    }
    let _span = tracing::debug_span!("auto: exact above the segmented plan").entered();
    match improve_exactly(&cx.within(&exact), &space, &mut scorer, segmented.clone()) {
        Ok(plan) => Ok(plan),
        // Out of time before a search: the segmented plan stands.
        Err(PlanError::TimeLimit { .. }) => Ok(segmented),
        Err(e) => Err(e),
    }
}

/// When `auto`'s phase with 1/`share` of the time limit (at least `at_least`) ends: counted
/// from the plan's start, never after its deadline.
fn auto_phase_end(cx: &Ctx<'_, '_>) -> impl Fn(u32, Duration) -> Instant {
    let (deadline, time_limit) = (cx.limits.deadline, cx.req.time_limit);
    let begun = deadline
        .checked_sub(time_limit)
        .unwrap_or_else(Instant::now);
    move |share, at_least| deadline.min(begun + (time_limit / share).max(at_least))
}

/// The unfinished exact search's best against the segmented plan (which already counts both
/// phases' candidates): the exact one only when it scores higher.
fn better_of(exact: Plan, segmented: Plan) -> Plan {
    let tol = 1e-9 * (1.0 + segmented.score.abs());
    if exact.score > segmented.score + tol {
        Plan {
            candidates: segmented.candidates,
            complete: false,
            ..exact
        }
    } else {
        segmented
    }
}

/// The whole batch's space, its scorer and the scorer's local ids.
type Whole<'c, 'm> = (Space<'c>, Scorer<'m>, Vec<u32>);

/// The scorer of `whole` for the legs to share.
fn shared<'s, 'm>(whole: &'s mut Option<Whole<'_, 'm>>) -> Option<SharedScorer<'s, 'm>> {
    whole
        .as_mut()
        .map(|(_, scorer, local)| SharedScorer { scorer, local })
}

/// The exact search over the whole batch's `space` for a candidate scoring above `incumbent`;
/// the incumbent when it finds none (the optimum, if the search finished).
fn improve_exactly(
    cx: &Ctx<'_, '_>,
    space: &Space<'_>,
    scorer: &mut Scorer<'_>,
    incumbent: Plan,
) -> Result<Plan, PlanError> {
    if space.budget != incumbent.budget {
        return Err(PlanError::Internal(format!(
            "the segmented budget {} differs from the exact budget {}",
            incumbent.budget, space.budget
        )));
    }
    let outcome = exact_search_above(space, scorer, cx.limits, incumbent.score)?;
    let candidates = incumbent.candidates + outcome.candidates;
    let tol = 1e-9 * (1.0 + incumbent.score.abs());
    match outcome.best {
        Some(best) if outcome.complete || best.score > incumbent.score + tol => {
            let cells = space.path_cells(&best.edges);
            let found = found_in(space, cells, best.score, candidates, outcome.complete);
            Ok(finish(cx, incumbent.static_plots, found))
        }
        _ => Ok(Plan {
            candidates,
            complete: outcome.complete,
            ..incumbent
        }),
    }
}

/// max_entropy with the requested planner.
pub(crate) fn max_entropy_with(cx: &Ctx<'_, '_>, statics: &[usize]) -> Result<Plan, PlanError> {
    match cx.req.planner {
        Planner::Exact => exact_plan(cx, statics),
        Planner::Enumerate => enumerate_plan(cx, statics),
        Planner::Segmented => segmented_plan(cx, statics),
        Planner::Auto => auto_plan(cx, statics),
    }
}

pub(crate) fn max_entropy(cx: &Ctx<'_, '_>) -> Result<Plan, PlanError> {
    let started = Instant::now();
    let statics = select_static_plots_by(&cx.model, cx.req.p, cx.req.selection, &cx.limits.budget)?;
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
    let statics = select_static_plots_by(&cx.model, cx.req.p, cx.req.selection, &limits.budget)?;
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
    let cells = space.path_cells(edges);
    let obs = observations_along(cx.field, cx.model.holdout, &cells.0, &statics);
    let score = score_observations_within(&cx.model, &obs, cx.req.criterion, &cx.limits.grace)?;
    Ok(finish(
        cx,
        statics,
        found_in(space, cells, score, candidates, complete),
    ))
}

/// A uniformly drawn (seeded) candidate with as many mobile samples as the max-entropy plan
/// (or, if a limit or the segmented planner makes that count unattainable, the closest count).
pub(crate) fn equi_sample(cx: &Ctx<'_, '_>) -> Result<Plan, PlanError> {
    let limits = cx.limits;
    let statics = select_static_plots_by(&cx.model, cx.req.p, cx.req.selection, &limits.budget)?;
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
    let (field, holdout) = (cx.field, cx.model.holdout);
    let distance = match cx.req.distance {
        Some(d) => d,
        None => default_naive_distance(cx),
    };
    let (path, end_heading) = serpentine(field, cx.req.pose, distance);
    cx.limits.check("walking the serpentine")?;
    let observations: Vec<PathObservation> = path
        .iter()
        .skip(1)
        .filter_map(|&cell| field.plot_at(cell))
        .filter(|&plot| !holdout[plot])
        .map(|plot| PathObservation { plot, kind })
        .collect();
    let mut static_plots: Vec<usize> = Vec::new();
    if kind == MeasurementKind::Static {
        for o in &observations {
            if !static_plots.contains(&o.plot) {
                static_plots.push(o.plot);
            }
        }
    }
    let score = score_observations_within(
        &cx.model,
        &observations,
        cx.req.criterion,
        &cx.limits.budget,
    )?;
    let length = path.len() - 1;
    Ok(Plan {
        static_plots,
        length,
        path,
        end_heading,
        observations,
        budget: distance,
        c_min: distance,
        c_min_exact: true,
        slack_unused: distance.saturating_sub(length),
        score,
        candidates: 1,
        complete: true,
        elapsed: Default::default(),
    })
}

fn default_naive_distance(cx: &Ctx<'_, '_>) -> usize {
    let (req, budget) = (cx.req, &cx.limits.budget);
    if req.p == 0 || req.p > MAX_EXACT_WAYPOINTS {
        return DEFAULT_NAIVE_DISTANCE;
    }
    select_static_plots_by(&cx.model, req.p, req.selection, budget)
        .ok()
        .and_then(|statics| {
            let all = all_bits(statics.len());
            Space::new_within(cx.field, req.pose, &statics, all, 0, budget).ok()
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
