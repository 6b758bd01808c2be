//! Planner tests: exact search vs exhaustive cell enumeration on random small fields, path
//! invariants, scores against an independent GP computation, strategies and limits.

use std::ops::Range;
use std::time::{Duration, Instant};

use faer::Mat;
use proptest::prelude::{
    Just, ProptestConfig, any, prop_assert, prop_assert_eq, prop_assume, prop_oneof, proptest,
};
use proptest::strategy::Strategy as _;

use super::bound::FutureBound;
use super::enumerate::enumerate_cells;
use super::fixture::{PlanFixture, rows_ranges_field};
use super::score::Scorer;
use super::search::exact_search_with;
use super::space::Space;
use super::*;
use crate::field::{FieldLayout, LayoutSpec, pose::step};
use crate::gp::IncrementalCholesky;
use crate::gp::{Hyperparameters, MeanSpec};

/// Features (row, col) of every plot; readings at `observed` with values from a smooth truth.
pub(super) fn fixture(
    field: Field,
    observed: &[usize],
    holdout: Vec<bool>,
    lengthscale: f64,
) -> PlanFixture {
    let n = field.plot_count();
    let features = Mat::from_fn(n, 2, |i, j| {
        let c = field.plot_cell(i);
        if j == 0 { c.0 as f64 } else { c.1 as f64 }
    });
    let truth =
        |i: usize| (features[(i, 0)] * 0.4).sin() * 3.0 + (features[(i, 1)] * 0.3).cos() * 2.0;
    let x = Mat::from_fn(observed.len(), 2, |i, j| features[(observed[i], j)]);
    let y: Vec<f64> = observed.iter().map(|&i| truth(i)).collect();
    let noise = vec![0.25; observed.len()];
    let hyper = Hyperparameters {
        outputscale: 4.0,
        lengthscales: vec![lengthscale, lengthscale],
        nugget: 0.01,
    };
    let gp = ExactGp::new(hyper, MeanSpec::Data, x.as_ref(), &y, &noise).unwrap();
    let holdout: Vec<usize> = (0..n).filter(|&i| holdout[i]).collect();
    PlanFixture::new(field, features, gp, observed, &holdout)
}

pub(super) fn paper_field() -> Field {
    rows_ranges_field(15, 25, 5).0
}

fn limits(max_candidates: u64) -> Limits {
    Limits::new(
        max_candidates,
        Instant::now() + Duration::from_secs(60),
        &crate::work::WorkBudget::unlimited(),
    )
}

/// Path invariants: starts at the pose, contiguous, no reversal, length within budget, every
/// waypoint first entered exactly at its static observation, and the last move enters the last
/// new waypoint.
pub(super) fn check_plan(field: &Field, model: &PlanModel<'_>, req: &PlanRequest, plan: &Plan) {
    assert_eq!(plan.path[0], req.pose.cell);
    assert_eq!(plan.length, plan.path.len() - 1);
    assert!(
        plan.length <= plan.budget,
        "length {} > budget {}",
        plan.length,
        plan.budget
    );
    let layout = field.layout();
    let mut heading = req.pose.heading;
    for pair in plan.path.windows(2) {
        let mv = Heading::ALL
            .into_iter()
            .find(|&h| step(pair[0], h, layout.height(), layout.width()) == Some(pair[1]))
            .unwrap_or_else(|| panic!("path jumps from {:?} to {:?}", pair[0], pair[1]));
        assert_ne!(mv, heading.opposite(), "reversal at {:?}", pair[0]);
        assert!(layout.is_free(pair[1]));
        heading = mv;
    }
    assert_eq!(heading, plan.end_heading);
    assert!(plan.score.is_finite());
    let statics: Vec<usize> = plan
        .observations
        .iter()
        .filter(|o| o.kind == MeasurementKind::Static)
        .map(|o| o.plot)
        .collect();
    let mut sorted = statics.clone();
    sorted.sort_unstable();
    let mut want = plan.static_plots.clone();
    want.sort_unstable();
    assert_eq!(sorted, want, "every waypoint measured static exactly once");
    let last = field.plot_at(*plan.path.last().unwrap());
    assert!(
        last.is_some_and(|p| plan.static_plots.contains(&p)),
        "the path ends on a waypoint"
    );
    assert_eq!(
        plan.observations.last().map(|o| o.kind),
        Some(MeasurementKind::Static)
    );
    assert_eq!(
        *plan.observations,
        observations_along(field, model.holdout, &plan.path, &plan.static_plots)
    );
}

/// A random connected small field: the component of a free seed cell; plots on most of it.
fn random_field(
    h: usize,
    w: usize,
    free: &[bool],
    plot_mask: &[bool],
    seed: usize,
) -> Option<(Field, Cell)> {
    let mut free = free.to_vec();
    let seed_cell = (seed % h, (seed / h) % w);
    free[seed_cell.0 * w + seed_cell.1] = true;
    let rows: Vec<String> = (0..h)
        .map(|r| {
            (0..w)
                .map(|c| if free[r * w + c] { '.' } else { '#' })
                .collect()
        })
        .collect();
    let layout = FieldLayout::from_spec(&LayoutSpec::Grid(rows)).ok()?;
    // Component of the seed.
    let mut seen = vec![false; h * w];
    let mut stack = vec![seed_cell];
    seen[seed_cell.0 * w + seed_cell.1] = true;
    let mut comp = Vec::new();
    while let Some(c) = stack.pop() {
        comp.push(c);
        for d in Heading::ALL {
            if let Some(n) = step(c, d, h, w).filter(|&n| layout.is_free(n))
                && !seen[n.0 * w + n.1]
            {
                seen[n.0 * w + n.1] = true;
                stack.push(n);
            }
        }
    }
    comp.sort_unstable();
    let plots: Vec<Cell> = comp
        .iter()
        .copied()
        .filter(|c| plot_mask[c.0 * w + c.1])
        .collect();
    if plots.len() < 4 {
        return None;
    }
    Some((Field::new(layout, plots).unwrap(), seed_cell))
}

/// A random test case: grid height and width, free-cell and plot masks, the seed cell, a heading
/// index, p, the slack and a data seed.
type Case = (
    usize,
    usize,
    Vec<bool>,
    Vec<bool>,
    usize,
    usize,
    usize,
    usize,
    u64,
);

/// Random cases on grids with sides drawn from `sides`, cells free with probability `free` and
/// plots with probability `plot`.
fn random_case<S>(
    sides: Range<usize>,
    free: f64,
    plot: f64,
    seeds: Range<usize>,
    ps: Range<usize>,
    slacks: S,
) -> impl proptest::strategy::Strategy<Value = Case>
where
    S: proptest::strategy::Strategy<Value = usize> + Clone,
{
    (sides.clone(), sides).prop_flat_map(move |(h, w)| {
        (
            Just(h),
            Just(w),
            proptest::collection::vec(proptest::bool::weighted(free), h * w),
            proptest::collection::vec(proptest::bool::weighted(plot), h * w),
            seeds.clone(),
            0usize..4,
            ps.clone(),
            slacks.clone(),
            any::<u64>(),
        )
    })
}

fn case() -> impl proptest::strategy::Strategy<Value = Case> {
    random_case(
        3..6,
        0.75,
        0.8,
        0..36,
        1..4,
        prop_oneof![Just(0usize), Just(2), Just(5)],
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(160))]
    #[test]
    fn exact_search_equals_cell_enumeration(
        (h, w, free, plot_mask, seed, hd, p, slack, data_seed) in case()
    ) {
        let Some((field, start)) = random_field(h, w, &free, &plot_mask, seed) else { return Ok(()) };
        let n = field.plot_count();
        // A few readings and a holdout plot chosen from the data seed.
        let observed: Vec<usize> = (0..n).filter(|i| (data_seed >> (i % 64)) & 1 == 1 && i % 3 == 0).collect();
        let mut holdout = vec![false; n];
        holdout[(data_seed as usize / 7) % n] = true;
        let fx = fixture(field, &observed, holdout, 1.0 + (data_seed % 3) as f64);
        let model = fx.model();
        let pose = Pose::new(start, Heading::from_index(hd));
        let Ok(statics) = select_static_plots(&model, p) else { return Ok(()) };
        let all = (1u64 << statics.len()) - 1;
        // The whole batch (the exact planner), then one goal waypoint with the others static on
        // first entry and a prefix of earlier mobile readings (a segmented leg).
        let leg_goal = 1u64 << (data_seed as usize % statics.len());
        for (goal, leg) in [(all, false), (leg_goal, true)] {
            let mut space = match Space::new(&fx.field, pose, &statics, goal, slack) {
                Ok(s) => s,
                Err(PlanError::NoPathFound { .. }) => continue,
                Err(e) => panic!("{e}"),
            };
            for criterion in [Criterion::Entropy, Criterion::MutualInformation] {
                let region = space.region_plots(model.holdout);
                let mut scorer = Scorer::build(&model, region, &statics, criterion).unwrap();
                let local = scorer.local_ids(n);
                space.attach_observations(&local, model.holdout);
                let prefix: Vec<u32> = if leg {
                    (0..scorer.plots.len().min(2) as u32).collect()
                } else {
                    Vec::new()
                };
                let (reference, ref_count, ref_done) = enumerate_cells(
                    &space, &mut scorer, &local, model.holdout, &prefix, &limits(100_000),
                ).unwrap();
                prop_assume!(ref_done);
                let reference = reference.expect("c_min is attained");
                // Both kinds of future bound are admissible at the root, the mask-aware one the
                // tighter; the search with either finds the optimum.
                let tol = 1e-9 * (1.0 + reference.score.abs());
                let root = |limit: usize, scorer: &mut Scorer| {
                    FutureBound::new(&space, scorer, limit)
                        .unwrap()
                        .at(space.start_node, pose.heading, space.budget, 0)
                };
                let (masks, goals) = (root(64, &mut scorer), root(0, &mut scorer));
                prop_assert!(masks >= reference.score - tol, "mask bound {} below {}", masks, reference.score);
                prop_assert!(goals >= reference.score - tol, "goal bound {} below {}", goals, reference.score);
                prop_assert!(masks <= goals + tol, "mask bound {} above goal bound {}", masks, goals);
                let other = exact_search_with(&space, &mut scorer, &prefix, &limits(u64::MAX), 0, f64::NEG_INFINITY).unwrap();
                let other_best = other.best.expect("exact finds a path");
                prop_assert!((other_best.score - reference.score).abs() <= tol,
                    "per-goal bound: exact {} vs enumeration {}", other_best.score, reference.score);
                prop_assert_eq!(other_best.length, reference.length);
                let outcome = exact_search_with(&space, &mut scorer, &prefix, &limits(u64::MAX), 64, f64::NEG_INFINITY).unwrap();
                prop_assert!(outcome.complete);
                let best = outcome.best.expect("exact finds a path");
                prop_assert!((best.score - reference.score).abs() <= tol,
                    "exact {} vs enumeration {} ({} candidates, leg {})", best.score, reference.score, ref_count, leg);
                prop_assert!(outcome.candidates <= ref_count);
                prop_assert_eq!(best.length, reference.length);
                if leg {
                    continue; // the plan checks below are for whole batches
                }
                // The exact path itself is a valid candidate with that score.
                let (cells, heading) = space.path_cells(&best.edges);
                let req = PlanRequest { criterion, ..PlanRequest::new(pose, p, slack) };
                let plan = Plan {
                    static_plots: statics.clone(), length: cells.len() - 1,
                    observations: observations_along(&fx.field, model.holdout, &cells, &statics),
                    path: cells, end_heading: heading, budget: space.budget, c_min: space.c_min,
                    c_min_exact: true, slack_unused: 0, score: best.score,
                    candidates: outcome.candidates, complete: true, elapsed: Duration::ZERO,
                };
                check_plan(&fx.field, &model, &req, &plan);
                prop_assert!(plan.length >= space.c_min);
                let rescored = score_observations(&model, &plan.observations, criterion).unwrap();
                prop_assert!((rescored - best.score).abs() <= 1e-8 * (1.0 + best.score.abs()),
                    "independent rescoring {} vs {}", rescored, best.score);
            }
        }
    }
}

/// c_min on the paper's field, checked by hand. Grid: 31 x 29, alley rows 0, 6, 12, 18, 24, 30,
/// plot column j at grid column 2j, range r at row r + (r - 1) / 5.
#[test]
fn paper_field_c_min_by_hand() {
    let field = paper_field();
    let plot = |column: usize, range: usize| {
        field
            .plot_at(field.layout().plot_position_cell(column, range).unwrap())
            .unwrap()
    };
    let c_min = |pose: Pose, plots: &[usize]| {
        Space::new(&field, pose, plots, (1u64 << plots.len()) - 1, 0)
            .unwrap()
            .c_min
    };
    let top_left_south = Pose::new((0, 0), Heading::S);
    // Column 0, range 3 = cell (3, 0): straight down 3 moves.
    assert_eq!(c_min(top_left_south, &[plot(0, 3)]), 3);
    // Range 25 of column 0 = cell (29, 0): 29 moves straight down.
    assert_eq!(c_min(top_left_south, &[plot(0, 25)]), 29);
    // Column 1, range 1 = cell (1, 2): heading south at (0,0) the robot may turn east in the
    // alley: E, E to (0, 2), then S: 3 moves.
    assert_eq!(c_min(top_left_south, &[plot(1, 1)]), 3);
    // Column 14, range 25 = (29, 28): down column 0 to the alley at row 24, east 28, down 5:
    // 24 + 28 + 5 = 57 = |dr| + |dc|, which no path can beat.
    assert_eq!(c_min(top_left_south, &[plot(14, 25)]), 57);
    // Facing north at (0, 0) the robot cannot go north or west; it must turn east:
    // (0,0) -> (0,2) east 2, down to (3,2): 5 moves for column 1 range 3.
    assert_eq!(c_min(Pose::new((0, 0), Heading::N), &[plot(1, 3)]), 5);
    // Behind the robot: at (7, 0) heading south (in column 0, range 6), the plot (5, 0) just
    // passed (range 5). Down to the alley at row 12 (5 moves), east to (12, 2) (2), north to
    // row 6 (6), west to (6, 0) (2), north to (5, 0) (1): 16 moves.
    assert_eq!(c_min(Pose::new((7, 0), Heading::S), &[plot(0, 5)]), 16);
    // Two waypoints in different columns, same block: (3, 0) then (3, 4). Down 3, then the
    // corridor forces the robot on to the alley at row 6 (3), east 4, north 3: 13 moves.
    assert_eq!(c_min(top_left_south, &[plot(0, 3), plot(2, 3)]), 13);
    // Order matters not for the set: the robot picks the cheaper order itself.
    assert_eq!(c_min(top_left_south, &[plot(2, 3), plot(0, 3)]), 13);
    // Three waypoints: (1,0) range 1, (29,28) range 25 of column 14, (13, 14) range 11 of
    // column 7: down column 0 to row 12 (12, passing (1,0)), east to column 14 (14),
    // down 1 to (13,14) (1), on down to row 18 (5), east to 28 (14), down 11 to (29,28): 57.
    assert_eq!(
        c_min(top_left_south, &[plot(0, 1), plot(14, 25), plot(7, 11)]),
        57
    );
}

/// The scorer's conditional covariance equals a GP that has the static plots appended as real
/// observations (noise sigma_s^2 + nugget), queried with `posterior_covariance`.
#[test]
fn scorer_covariance_matches_gp_with_statics_appended() {
    let field = paper_field();
    let observed: Vec<usize> = (0..375).step_by(9).collect();
    let fx = fixture(field, &observed, vec![false; 375], 3.0);
    let model = fx.model();
    let statics = select_static_plots(&model, 4).unwrap();
    let region: Vec<usize> = (0..375)
        .filter(|i| i % 7 == 0 && !statics.contains(i))
        .collect();
    let mut scorer = Scorer::build(&model, region.clone(), &statics, Criterion::Entropy).unwrap();
    let mut gp = fx.gp.clone();
    let xa = Mat::from_fn(4, 2, |i, j| fx.features[(statics[i], j)]);
    gp.append_observations(xa.as_ref(), &[0.0; 4], &[model.static_var; 4])
        .unwrap();
    let xr = Mat::from_fn(region.len(), 2, |i, j| fx.features[(region[i], j)]);
    let want = gp.posterior_covariance(xr.as_ref()).unwrap();
    for i in 0..region.len() {
        for j in 0..region.len() {
            let got = scorer.cov(i, j);
            assert!(
                (got - want[(i, j)]).abs() < 1e-9,
                "({i},{j}): {got} vs {}",
                want[(i, j)]
            );
        }
    }
}

/// Greedy selection: the first pick has the largest posterior variance given D; holdout plots
/// and plots with a static reading are never picked; ties go to the lowest index.
#[test]
fn greedy_selection_rules() {
    let field = paper_field();
    let observed: Vec<usize> = (0..375).step_by(11).collect();
    let mut holdout = vec![false; 375];
    for i in (3..375).step_by(13) {
        holdout[i] = true;
    }
    let fx = fixture(field, &observed, holdout.clone(), 3.0);
    let model = fx.model();
    let picks = select_static_plots(&model, 6).unwrap();
    assert_eq!(picks.len(), 6);
    for &p in &picks {
        assert!(!holdout[p] && !fx.has_static[p]);
    }
    let (_, var) = fx.gp.posterior_mean_variance(fx.features.as_ref()).unwrap();
    let eligible = (0..375).filter(|&i| !holdout[i] && !fx.has_static[i]);
    let first = eligible.fold(None, |b: Option<usize>, i| match b {
        Some(b) if var[b] >= var[i] => Some(b),
        _ => Some(i),
    });
    assert_eq!(Some(picks[0]), first);
    // With no data every plot has the prior variance: the lowest index wins the tie.
    let empty = fixture(paper_field(), &[], vec![false; 375], 3.0);
    assert_eq!(select_static_plots(&empty.model(), 1).unwrap(), vec![0]);
    assert_eq!(
        select_static_plots(&empty.model(), 376).unwrap_err(),
        PlanError::NotEnoughPlots {
            requested: 376,
            eligible: 375
        }
    );
}

/// The paper's bounding-box bound with its typo fixed (the second line uses the second
/// coordinate), and that it never exceeds the exact c_min.
#[test]
fn bounding_box_bound_is_the_fixed_formula_and_admissible() {
    let rows: Vec<String> = (0..12).map(|_| ".".repeat(12)).collect();
    let layout = FieldLayout::from_spec(&LayoutSpec::Grid(rows)).unwrap();
    let cells = vec![(0, 0), (10, 2), (3, 11), (7, 7)];
    let field = Field::new(layout, cells).unwrap();
    let pose = Pose::new((5, 5), Heading::N);
    let space = Space::new(&field, pose, &[0, 1], 0b11, 0).unwrap();
    // Box of x = (5, 5) and W = {(0, 0), (10, 2)}: rows 0..10, cols 0..5.
    // (10 - 0) + (5 - 0) + min(10 - 5, 5 - 0) + min(5 - 5, 5 - 0) = 10 + 5 + 5 + 0 = 20.
    assert_eq!(space.bounding_box((5, 5), 0b11), 20);
    assert_eq!(space.bounding_box((5, 5), 0b01), 5 + 5);
    assert!(space.lower_bound((5, 5), Heading::N, 0) as usize <= space.c_min);
    assert!(space.c_min >= 20);
    for (plots, goal) in [(vec![2, 3], 0b11u64), (vec![0, 1, 2, 3], 0b1111)] {
        let s = Space::new(&field, pose, &plots, goal, 0).unwrap();
        assert!(s.bounding_box(pose.cell, goal) as usize <= s.c_min);
        assert!(s.lower_bound(pose.cell, pose.heading, 0) as usize <= s.c_min);
    }
}

/// c_min by brute force: breadth-first search over (cell, heading, waypoints entered) on the
/// cell grid, the first state with every waypoint entered.
fn brute_force_c_min(field: &Field, pose: Pose, waypoints: &[Cell]) -> Option<usize> {
    let layout = field.layout();
    let (h, w, masks) = (layout.height(), layout.width(), 1usize << waypoints.len());
    let index = |c: Cell, hd: Heading, m: usize| ((c.0 * w + c.1) * 4 + hd.index()) * masks + m;
    let mut dist = vec![usize::MAX; h * w * 4 * masks];
    let mut queue = std::collections::VecDeque::from([(pose.cell, pose.heading, 0usize)]);
    dist[index(pose.cell, pose.heading, 0)] = 0;
    while let Some((c, hd, m)) = queue.pop_front() {
        let d = dist[index(c, hd, m)];
        if m == masks - 1 {
            return Some(d);
        }
        for mv in hd.allowed_moves() {
            let Some(next) = step(c, mv, h, w).filter(|&n| layout.is_free(n)) else {
                continue;
            };
            let entered = waypoints.iter().position(|&x| x == next);
            let nm = entered.map_or(m, |i| m | 1 << i);
            if dist[index(next, mv, nm)] == usize::MAX {
                dist[index(next, mv, nm)] = d + 1;
                queue.push_back((next, mv, nm));
            }
        }
    }
    None
}

fn budget_case() -> impl proptest::strategy::Strategy<Value = Case> {
    random_case(4..8, 0.8, 0.7, 0..64, 1..6, 0usize..9)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]
    /// One meaning of slack: for random poses, waypoint sets and slacks, every planner (and the
    /// shortest strategy) reports the budget brute-force c_min + slack and stays within it.
    #[test]
    fn every_planner_budgets_c_min_plus_slack(
        (h, w, free, plot_mask, seed, hd, p, slack, data_seed) in budget_case()
    ) {
        let Some((field, start)) = random_field(h, w, &free, &plot_mask, seed) else { return Ok(()) };
        let n = field.plot_count();
        let observed: Vec<usize> = (0..n).filter(|i| (data_seed >> (i % 64)) & 1 == 1 && i % 4 == 0).collect();
        let fx = fixture(field, &observed, vec![false; n], 1.0 + (data_seed % 3) as f64);
        let model = fx.model();
        let pose = Pose::new(start, Heading::from_index(hd));
        let Ok(statics) = select_static_plots(&model, p) else { return Ok(()) };
        let cells: Vec<Cell> = statics.iter().map(|&s| fx.field.plot_cell(s)).collect();
        let Some(c_min) = brute_force_c_min(&fx.field, pose, &cells) else { return Ok(()) };
        let mut planners = vec![Planner::Exact, Planner::Segmented, Planner::Auto];
        if slack <= 3 {
            planners.push(Planner::Enumerate);
        }
        for planner in planners {
            let req = PlanRequest { planner, time_limit: Duration::from_secs(60), ..PlanRequest::new(pose, p, slack) };
            let plan = plan_next(&fx.field, &model, &req)
                .unwrap_or_else(|e| panic!("{planner:?}: {e}"));
            prop_assert_eq!(plan.c_min, c_min, "{:?} c_min", planner);
            prop_assert!(plan.c_min_exact);
            prop_assert_eq!(plan.budget, c_min + slack, "{:?} budget", planner);
            prop_assert!(plan.length <= plan.budget, "{:?}: length {} > budget {}", planner, plan.length, plan.budget);
            prop_assert_eq!(plan.slack_unused, plan.budget - plan.length);
            check_plan(&fx.field, &model, &req, &plan);
        }
        let shortest = PlanRequest { strategy: Strategy::Shortest, ..PlanRequest::new(pose, p, slack) };
        let plan = plan_next(&fx.field, &model, &shortest).unwrap();
        prop_assert_eq!(plan.length, c_min);
        prop_assert_eq!(plan.budget, c_min);
    }
}

/// A batch beyond the exact tour (p = 14): the segmented planner names its c_min an upper bound
/// and still stays within c_min + slack.
#[test]
fn large_batches_name_their_c_min_a_bound() {
    let observed: Vec<usize> = (0..375).step_by(9).collect();
    let fx = fixture(paper_field(), &observed, vec![false; 375], 3.0);
    let pose = Pose::new((0, 0), Heading::S);
    for slack in [0, 6] {
        let req = PlanRequest {
            planner: Planner::Segmented,
            ..PlanRequest::new(pose, 14, slack)
        };
        let plan = plan_next(&fx.field, &fx.model(), &req).unwrap();
        check_plan(&fx.field, &fx.model(), &req, &plan);
        assert!(!plan.c_min_exact);
        assert_eq!(plan.budget, plan.c_min + slack);
        assert!(plan.length <= plan.budget);
    }
}

/// Every selection picks only plots neither holdout nor read static, distinct ones, the same
/// ones on every call, through the request's `selection`.
#[test]
fn every_selection_picks_only_eligible_plots_deterministically() {
    let observed: Vec<usize> = (0..375).step_by(11).collect();
    let mut holdout = vec![false; 375];
    for i in (3..375).step_by(13) {
        holdout[i] = true;
    }
    let fx = fixture(paper_field(), &observed, holdout.clone(), 3.0);
    let model = fx.model();
    let budget = crate::work::WorkBudget::unlimited();
    let mut sets = Vec::new();
    for selection in [
        Selection::MaxVariance,
        Selection::MutualInformation,
        Selection::VarianceReduction,
    ] {
        let picks = select_static_plots_by(&model, 6, selection, &budget).unwrap();
        assert_eq!(picks.len(), 6);
        for (k, &p) in picks.iter().enumerate() {
            assert!(!holdout[p] && !fx.has_static[p], "{selection:?} picked {p}");
            assert!(!picks[..k].contains(&p), "{selection:?} picked {p} twice");
        }
        assert_eq!(
            select_static_plots_by(&model, 6, selection, &budget).unwrap(),
            picks
        );
        let req = PlanRequest {
            selection,
            ..PlanRequest::new(Pose::new((0, 0), Heading::S), 4, 0)
        };
        let plan = plan_next(&fx.field, &model, &req).unwrap();
        assert_eq!(plan.static_plots, picks[..4].to_vec(), "{selection:?}");
        sets.push(picks);
    }
    // The paper's selection is unchanged (the plain greedy), the others choose otherwise here.
    assert_eq!(sets[0], select_static_plots(&model, 6).unwrap());
    assert_ne!(sets[0], sets[1]);
    assert_ne!(sets[0], sets[2]);
    let empty = fixture(paper_field(), &[], vec![false; 375], 3.0);
    assert_eq!(
        select_static_plots_by(&empty.model(), 376, Selection::VarianceReduction, &budget)
            .unwrap_err(),
        PlanError::NotEnoughPlots {
            requested: 376,
            eligible: 375
        }
    );
}

/// The variance-reduction path score: the scorer's incremental terms (with backtracking and
/// interleaved observation lists) sum to its from-scratch score, and that equals the drop of
/// the field's summed posterior variance (every plot, not only the region's) of a GP with the
/// static and mobile readings appended.
#[test]
fn variance_reduction_scores_match_an_independent_gp() {
    let observed: Vec<usize> = (0..375).step_by(9).collect();
    let fx = fixture(paper_field(), &observed, vec![false; 375], 3.0);
    let model = fx.model();
    let statics = select_static_plots(&model, 3).unwrap();
    let region: Vec<usize> = (0..375)
        .filter(|i| i % 5 == 0 && !statics.contains(i))
        .collect();
    let mut scorer = Scorer::build(
        &model,
        region.clone(),
        &statics,
        Criterion::VarianceReduction,
    )
    .unwrap();
    let rows = |ids: &[usize]| Mat::from_fn(ids.len(), 2, |i, j| fx.features[(ids[i], j)]);
    let mut with_statics = fx.gp.clone();
    with_statics
        .append_observations(rows(&statics).as_ref(), &[0.0; 3], &[model.static_var; 3])
        .unwrap();
    let (_, before) = with_statics
        .posterior_mean_variance(fx.features.as_ref())
        .unwrap();
    let mut chol = IncrementalCholesky::with_capacity(8);
    let mut obs: Vec<u32> = Vec::new();
    let mut cross = Vec::new();
    let mut terms: Vec<f64> = Vec::new();
    // A walk with backtracking: push, cut back, push others; a second list in between.
    for (cut, ids) in [
        (0, vec![3u32, 4, 4, 10]),
        (2, vec![20, 21]),
        (1, vec![40, 3, 7]),
    ] {
        chol.truncate(cut);
        obs.truncate(cut);
        terms.truncate(cut);
        for i in ids {
            terms.push(scorer.push(&mut chol, &mut obs, i, &mut cross).unwrap());
        }
        let mut other_chol = IncrementalCholesky::with_capacity(2);
        let mut other_obs = Vec::new();
        scorer
            .push(&mut other_chol, &mut other_obs, 50, &mut cross)
            .unwrap();
        let total: f64 = terms.iter().sum();
        let scratch = scorer.score_from_scratch(&obs).unwrap();
        assert!(
            (total - scratch).abs() < 1e-9 * (1.0 + scratch),
            "{total} vs {scratch}"
        );
        let mut gp = with_statics.clone();
        let plots: Vec<usize> = obs.iter().map(|&o| region[o as usize]).collect();
        gp.append_observations(
            rows(&plots).as_ref(),
            &vec![0.0; plots.len()],
            &vec![model.mobile_var; plots.len()],
        )
        .unwrap();
        let (_, after) = gp.posterior_mean_variance(fx.features.as_ref()).unwrap();
        let want: f64 = before.iter().zip(&after).map(|(b, a)| b - a).sum();
        assert!(
            (scratch - want).abs() < 1e-7 * (1.0 + want),
            "{scratch} vs {want}"
        );
        assert!(terms.iter().all(|&t| t >= 0.0));
    }
}

/// A variance-reduction plan is a valid max-entropy-shaped plan whose score is its rescored
/// variance reduction; searched, it never claims to be the proven optimum, and the plain
/// enumeration (which needs no bound) scores at least as high.
#[test]
fn variance_reduction_plans_are_valid_and_never_claim_optimality() {
    let observed: Vec<usize> = (0..375).step_by(9).collect();
    let fx = fixture(paper_field(), &observed, vec![false; 375], 3.0);
    let model = fx.model();
    let pose = Pose::new((0, 0), Heading::S);
    let mk = |planner| PlanRequest {
        criterion: Criterion::VarianceReduction,
        planner,
        ..PlanRequest::new(pose, 2, 2)
    };
    let exact = plan_next(&fx.field, &model, &mk(Planner::Exact)).unwrap();
    let reference = plan_next(&fx.field, &model, &mk(Planner::Enumerate)).unwrap();
    let auto = plan_next(&fx.field, &model, &mk(Planner::Auto)).unwrap();
    for (plan, complete) in [(&exact, false), (&reference, true), (&auto, false)] {
        check_plan(&fx.field, &model, &mk(Planner::Exact), plan);
        assert_eq!(plan.complete, complete);
        let rescored =
            score_observations(&model, &plan.observations, Criterion::VarianceReduction).unwrap();
        assert!(
            (rescored - plan.score).abs() < 1e-8 * (1.0 + plan.score),
            "{rescored} vs {}",
            plan.score
        );
        assert!(plan.score > 0.0);
        assert!(plan.score <= reference.score + 1e-9 * (1.0 + reference.score));
    }
}
