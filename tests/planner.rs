//! Planner integration tests through the public API (`plan_next`): every strategy and planner on
//! small breeding fields, path invariants, determinism under a seed, limits and errors.

use std::time::Duration;

use faer::Mat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use phenoplan::field::{Cell, Heading, Pose};
use phenoplan::fusion::MeasurementKind;
use phenoplan::gp::{ExactGp, Hyperparameters, MeanSpec};
use phenoplan::plan::fixture::{PlanFixture as Fixture, rows_ranges_field};
use phenoplan::plan::{
    Criterion, Plan, PlanError, PlanModel, PlanRequest, Planner, Strategy, observations_along,
    plan_next, score_observations,
};

/// A rows_ranges field; features (plot column, range); readings on `observed`.
fn fixture(
    plot_columns: usize,
    ranges: usize,
    alley_every: usize,
    observed: &[usize],
    holdout: &[usize],
) -> Fixture {
    fixture_with_lengthscales(
        plot_columns,
        ranges,
        alley_every,
        observed,
        holdout,
        [1.5, 3.0],
    )
}

/// [`fixture`] with the kernel's lengthscales (plot columns, ranges) given.
fn fixture_with_lengthscales(
    plot_columns: usize,
    ranges: usize,
    alley_every: usize,
    observed: &[usize],
    holdout: &[usize],
    lengthscales: [f64; 2],
) -> Fixture {
    let (field, features) = rows_ranges_field(plot_columns, ranges, alley_every);
    let x = Mat::from_fn(observed.len(), 2, |i, j| features[(observed[i], j)]);
    let y: Vec<f64> = observed
        .iter()
        .map(|&i| (features[(i, 0)] * 0.7).sin() + (features[(i, 1)] * 0.3).cos())
        .collect();
    let hyper = Hyperparameters {
        outputscale: 2.0,
        lengthscales: lengthscales.to_vec(),
        nugget: 0.01,
    };
    let gp = ExactGp::new(
        hyper,
        MeanSpec::Data,
        x.as_ref(),
        &y,
        &vec![0.25; observed.len()],
    )
    .unwrap();
    Fixture::new(field, features, gp, observed, holdout)
}

fn request(
    pose: Pose,
    p: usize,
    slack: usize,
    strategy: Strategy,
    planner: Planner,
) -> PlanRequest {
    PlanRequest {
        strategy,
        planner,
        time_limit: Duration::from_secs(30),
        ..PlanRequest::new(pose, p, slack)
    }
}

/// Contiguous, no reversal, within budget, starts at the pose; observations follow the rule.
fn check_path(fx: &Fixture, req: &PlanRequest, plan: &Plan) {
    let layout = fx.field.layout();
    assert_eq!(plan.path[0], req.pose.cell);
    assert_eq!(plan.length + 1, plan.path.len());
    assert!(
        plan.length <= plan.budget,
        "length {} over budget {}",
        plan.length,
        plan.budget
    );
    let mut heading = req.pose.heading;
    for w in plan.path.windows(2) {
        let (a, b): (Cell, Cell) = (w[0], w[1]);
        let mv = match (b.0 as isize - a.0 as isize, b.1 as isize - a.1 as isize) {
            (-1, 0) => Heading::N,
            (0, 1) => Heading::E,
            (1, 0) => Heading::S,
            (0, -1) => Heading::W,
            d => panic!("jump {a:?} -> {b:?} ({d:?})"),
        };
        assert_ne!(mv, heading.opposite(), "reversal at {a:?}");
        assert!(layout.is_free(b), "blocked cell {b:?}");
        heading = mv;
    }
    assert_eq!(plan.end_heading, heading);
    assert!(plan.score.is_finite());
    for o in &plan.observations {
        assert!(!fx.holdout[o.plot], "holdout plot {} measured", o.plot);
    }
}

fn check_max_entropy_shape(fx: &Fixture, req: &PlanRequest, plan: &Plan) {
    check_path(fx, req, plan);
    assert_eq!(plan.static_plots.len(), req.p);
    assert_eq!(
        plan.observations,
        observations_along(&fx.field, &fx.holdout, &plan.path, &plan.static_plots)
    );
    let statics = plan
        .observations
        .iter()
        .filter(|o| o.kind == MeasurementKind::Static)
        .count();
    assert_eq!(statics, req.p, "each waypoint measured static once");
    assert_eq!(
        plan.observations.last().unwrap().kind,
        MeasurementKind::Static,
        "ends on its last waypoint"
    );
}

#[test]
fn exact_enumerate_and_auto_agree_on_a_small_field() {
    let fx = fixture(4, 6, 3, &[0, 7, 13, 22], &[5, 18]);
    let pose = Pose::new((0, 0), Heading::S);
    for criterion in [Criterion::Entropy, Criterion::MutualInformation] {
        for slack in [0, 2, 4] {
            let mk = |planner| PlanRequest {
                criterion,
                ..request(pose, 3, slack, Strategy::MaxEntropy, planner)
            };
            let exact = plan_next(&fx.field, &fx.model(), &mk(Planner::Exact)).unwrap();
            let reference = plan_next(&fx.field, &fx.model(), &mk(Planner::Enumerate)).unwrap();
            let auto = plan_next(&fx.field, &fx.model(), &mk(Planner::Auto)).unwrap();
            for plan in [&exact, &reference, &auto] {
                check_max_entropy_shape(&fx, &mk(Planner::Exact), plan);
                assert!(plan.complete);
            }
            assert!((exact.score - reference.score).abs() < 1e-9 * (1.0 + reference.score.abs()));
            assert_eq!(exact.path, reference.path, "same tie-break");
            assert_eq!(auto.path, exact.path);
            assert_eq!(exact.budget, reference.budget);
            // The score is the criterion of the plan's own observations, recomputed independently.
            let again = score_observations(&fx.model(), &exact.observations, criterion).unwrap();
            assert!((again - exact.score).abs() < 1e-8 * (1.0 + again.abs()));
        }
    }
}

#[test]
fn more_slack_never_scores_less() {
    let fx = fixture(5, 8, 4, &[3, 11, 30], &[]);
    let pose = Pose::new((0, 0), Heading::S);
    let mut last = f64::NEG_INFINITY;
    for slack in [0, 2, 4, 6, 8] {
        let plan = plan_next(
            &fx.field,
            &fx.model(),
            &request(pose, 3, slack, Strategy::MaxEntropy, Planner::Exact),
        )
        .unwrap();
        assert!(
            plan.score >= last - 1e-9,
            "slack {slack}: {} < {last}",
            plan.score
        );
        last = plan.score;
    }
}

#[test]
fn segmented_plan_visits_every_waypoint_within_its_budget() {
    let fx = fixture(6, 10, 5, &[1, 25, 44], &[9]);
    for slack in [0, 3, 7] {
        let req = request(
            Pose::new((0, 0), Heading::S),
            4,
            slack,
            Strategy::MaxEntropy,
            Planner::Segmented,
        );
        let plan = plan_next(&fx.field, &fx.model(), &req).unwrap();
        check_max_entropy_shape(&fx, &req, &plan);
        assert!(plan.complete);
        let again =
            score_observations(&fx.model(), &plan.observations, Criterion::Entropy).unwrap();
        assert!(
            (again - plan.score).abs() < 1e-8 * (1.0 + again.abs()),
            "{again} vs {}",
            plan.score
        );
    }
}

#[test]
fn shortest_is_minimal_and_seeded() {
    let fx = fixture(6, 10, 5, &[2, 30], &[]);
    let pose = Pose::new((0, 0), Heading::S);
    let exact0 = plan_next(
        &fx.field,
        &fx.model(),
        &request(pose, 1, 0, Strategy::MaxEntropy, Planner::Exact),
    )
    .unwrap();
    // The far corner plot (column 5, range 10 at cell (11, 10)) has 6 shortest routes: east
    // along the top alley to plot column c = 0..5, down to the middle alley, east, down.
    assert_eq!(exact0.static_plots, vec![59]);
    assert_eq!(exact0.budget, 21);
    let mut paths = std::collections::BTreeSet::new();
    for seed in 0..12 {
        let req = PlanRequest {
            seed,
            ..request(pose, 1, 6, Strategy::Shortest, Planner::Auto)
        };
        let plan = plan_next(&fx.field, &fx.model(), &req).unwrap();
        check_max_entropy_shape(&fx, &req, &plan);
        assert_eq!(
            plan.length, exact0.budget,
            "a shortest path has length c_min"
        );
        let again = plan_next(&fx.field, &fx.model(), &req).unwrap();
        assert_eq!(plan.path, again.path, "same seed, same path");
        assert_eq!(plan.candidates, 6);
        paths.insert(plan.path);
    }
    assert!(
        paths.len() > 1,
        "ties are broken by the seed ({} distinct)",
        paths.len()
    );
}

#[test]
fn equi_sample_matches_the_mobile_count() {
    let fx = fixture(6, 10, 5, &[2, 30, 47], &[]);
    let pose = Pose::new((0, 0), Heading::S);
    for slack in [0, 4] {
        let maxent = plan_next(
            &fx.field,
            &fx.model(),
            &request(pose, 3, slack, Strategy::MaxEntropy, Planner::Exact),
        )
        .unwrap();
        let req = PlanRequest {
            seed: 5,
            ..request(pose, 3, slack, Strategy::EquiSample, Planner::Exact)
        };
        let plan = plan_next(&fx.field, &fx.model(), &req).unwrap();
        check_max_entropy_shape(&fx, &req, &plan);
        assert_eq!(plan.mobile_count(), maxent.mobile_count());
        assert!(
            plan.score <= maxent.score + 1e-9,
            "max entropy is the best of the candidates"
        );
        assert_eq!(
            plan.path,
            plan_next(&fx.field, &fx.model(), &req).unwrap().path
        );
    }
}

#[test]
fn naive_serpentine_covers_columns_in_order() {
    let fx = fixture(3, 4, 2, &[], &[1]);
    // Grid: 7 rows (alleys at 0, 3, 6) x 5 columns; plot columns at grid columns 0, 2, 4.
    let pose = Pose::new((0, 0), Heading::S);
    for (strategy, kind) in [
        (Strategy::NaiveStatic, MeasurementKind::Static),
        (Strategy::NaiveMobile, MeasurementKind::Mobile),
    ] {
        let req = PlanRequest {
            distance: Some(16),
            ..request(pose, 0, 0, strategy, Planner::Auto)
        };
        let plan = plan_next(&fx.field, &fx.model(), &req).unwrap();
        check_path(&fx, &req, &plan);
        assert_eq!(plan.length, 16);
        let expect: Vec<Cell> = vec![
            (0, 0),
            (1, 0),
            (2, 0),
            (3, 0),
            (4, 0),
            (5, 0),
            (6, 0), // down column 0
            (6, 1),
            (6, 2), // along the bottom alley
            (5, 2),
            (4, 2),
            (3, 2),
            (2, 2),
            (1, 2),
            (0, 2), // up column 2
            (0, 3),
            (0, 4), // along the top alley to column 4
        ];
        assert_eq!(plan.path, expect);
        // Plots entered: column 0 ranges 1-4 (plot 1 is holdout), column 1 ranges 4..1.
        let plots: Vec<usize> = plan.observations.iter().map(|o| o.plot).collect();
        assert_eq!(plots, vec![0, 2, 3, 7, 6, 5, 4]);
        assert!(plan.observations.iter().all(|o| o.kind == kind));
        if kind == MeasurementKind::Static {
            assert_eq!(plan.static_plots, plots);
            assert_eq!(plan.score, 0.0, "no mobile observation to score");
        } else {
            assert!(plan.static_plots.is_empty());
            assert!(plan.score > 0.0);
        }
    }
    // Default distance: the max-entropy batch's c_min.
    let req = request(pose, 2, 0, Strategy::NaiveMobile, Planner::Auto);
    let maxent = plan_next(
        &fx.field,
        &fx.model(),
        &request(pose, 2, 0, Strategy::MaxEntropy, Planner::Exact),
    )
    .unwrap();
    let plan = plan_next(&fx.field, &fx.model(), &req).unwrap();
    assert_eq!(plan.length, maxent.budget);
}

#[test]
fn limits_stop_the_search_and_say_so() {
    let fx = fixture(6, 10, 5, &[2, 30], &[]);
    let pose = Pose::new((0, 0), Heading::S);
    let full = plan_next(
        &fx.field,
        &fx.model(),
        &request(pose, 4, 8, Strategy::MaxEntropy, Planner::Enumerate),
    )
    .unwrap();
    assert!(full.complete && full.candidates > 1);
    let req = PlanRequest {
        max_candidates: 1,
        ..request(pose, 4, 8, Strategy::MaxEntropy, Planner::Enumerate)
    };
    let one = plan_next(&fx.field, &fx.model(), &req).unwrap();
    assert!(!one.complete);
    assert_eq!(one.candidates, 1);
    check_max_entropy_shape(&fx, &req, &one);
    // No time at all: the time limit bounds every phase, so either a path found in the first
    // steps or a clear TimeLimit naming the phase (NoPathFound when the search had no time).
    for planner in [Planner::Exact, Planner::Enumerate, Planner::Segmented] {
        let req = PlanRequest {
            time_limit: Duration::ZERO,
            ..request(pose, 4, 8, Strategy::MaxEntropy, planner)
        };
        match plan_next(&fx.field, &fx.model(), &req) {
            Ok(plan) => check_max_entropy_shape(&fx, &req, &plan),
            Err(PlanError::NoPathFound { .. }) => {}
            Err(PlanError::TimeLimit { phase }) => assert!(!phase.is_empty()),
            Err(e) => panic!("unexpected error {e}"),
        }
    }
}

#[test]
fn bad_requests_are_refused() {
    let fx = fixture(3, 4, 2, &[0], &[]);
    let model = fx.model();
    let blocked = request(
        Pose::new((1, 1), Heading::S),
        1,
        0,
        Strategy::MaxEntropy,
        Planner::Auto,
    );
    assert_eq!(
        plan_next(&fx.field, &model, &blocked).unwrap_err(),
        PlanError::PoseNotFree { cell: (1, 1) }
    );
    let zero = request(
        Pose::new((0, 0), Heading::S),
        0,
        0,
        Strategy::MaxEntropy,
        Planner::Auto,
    );
    assert!(matches!(
        plan_next(&fx.field, &model, &zero),
        Err(PlanError::InvalidRequest { .. })
    ));
    let many = request(
        Pose::new((0, 0), Heading::S),
        12,
        0,
        Strategy::MaxEntropy,
        Planner::Auto,
    );
    assert_eq!(
        plan_next(&fx.field, &model, &many).unwrap_err(),
        PlanError::NotEnoughPlots {
            requested: 12,
            eligible: 11
        }
    );
    let short = vec![false; 3];
    let bad = PlanModel {
        holdout: &short,
        ..model
    };
    let req = request(
        Pose::new((0, 0), Heading::S),
        1,
        0,
        Strategy::MaxEntropy,
        Planner::Auto,
    );
    assert!(matches!(
        plan_next(&fx.field, &bad, &req),
        Err(PlanError::ModelMismatch { .. })
    ));
    // Zero mobile noise and zero nugget would make repeated mobile readings singular.
    let mut hyper = fx.gp.hyperparameters().clone();
    hyper.nugget = 0.0;
    let gp0 = fx.gp.with_hyperparameters(hyper).unwrap();
    let noiseless = PlanModel {
        gp: &gp0,
        mobile_var: 0.0,
        ..model
    };
    assert!(matches!(
        plan_next(&fx.field, &noiseless, &req),
        Err(PlanError::InvalidRequest { .. })
    ));
}

#[test]
fn large_batches_go_segmented() {
    let fx = fixture(6, 10, 5, &[2, 30], &[7]);
    let pose = Pose::new((0, 0), Heading::S);
    let exact = request(pose, 14, 0, Strategy::MaxEntropy, Planner::Exact);
    assert!(matches!(
        plan_next(&fx.field, &fx.model(), &exact),
        Err(PlanError::InvalidRequest { .. })
    ));
    let auto = request(pose, 14, 3, Strategy::MaxEntropy, Planner::Auto);
    let plan = plan_next(&fx.field, &fx.model(), &auto).unwrap();
    check_max_entropy_shape(&fx, &auto, &plan);
    // Beyond the exact tour: c_min is the best tour found, named as such, and still the budget.
    assert!(!plan.c_min_exact);
    assert_eq!(plan.budget, plan.c_min + 3);
    assert!(!plan.complete, "not known to be the optimum");
}

/// Long legs finish exactly: the future bound counts only what a path can still measure on its
/// way to its goal waypoint, so a leg across the 10,000-plot field of benches/plan.rs prunes
/// nearly all of its exponentially many equally short routes. The old, goal-blind bound was
/// still searching when the request's 30 s ran out; the candidate cap here is never reached.
/// (The segmented planner itself: `auto` stops its leg searches at 1/4 of the time limit.)
#[test]
fn long_legs_finish_exactly_on_a_large_field() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut observed: Vec<usize> = Vec::new();
    while observed.len() < 500 {
        let i = rng.random_range(0..10_000);
        if !observed.contains(&i) {
            observed.push(i);
        }
    }
    let fx = fixture_with_lengthscales(100, 100, 10, &observed, &[], [8.0, 8.0]);
    let req = PlanRequest {
        max_candidates: 5_000,
        ..request(
            Pose::new((0, 0), Heading::S),
            4,
            4,
            Strategy::MaxEntropy,
            Planner::Segmented,
        )
    };
    let plan = plan_next(&fx.field, &fx.model(), &req).unwrap();
    check_max_entropy_shape(&fx, &req, &plan);
    assert!(
        plan.complete,
        "stopped after {} candidates",
        plan.candidates
    );
    assert!(plan.candidates < 100, "{} candidates", plan.candidates);
    assert!(
        plan.length > 300,
        "a path across the field: {}",
        plan.length
    );
}

/// The case: on the paper's 15 x 25 field with 40 readings, over 3 poses x 4 slacks, the
/// segmented planner's budget is the exact planner's (c_min + slack), and auto's plan is the
/// exact optimum whenever it says `complete`.
#[test]
fn segmented_and_auto_budget_like_exact_on_the_paper_field() {
    let observed: Vec<usize> = (0..375).step_by(9).take(40).collect();
    let fx = fixture_with_lengthscales(15, 25, 5, &observed, &[], [3.0, 5.0]);
    for pose in [
        Pose::new((0, 0), Heading::S),
        Pose::new((12, 14), Heading::E),
        Pose::new((18, 6), Heading::W),
    ] {
        for slack in [0, 5, 10, 15] {
            let plan = |planner| {
                let req = request(pose, 4, slack, Strategy::MaxEntropy, planner);
                let plan = plan_next(&fx.field, &fx.model(), &req).unwrap();
                check_max_entropy_shape(&fx, &req, &plan);
                plan
            };
            let exact = plan(Planner::Exact);
            let segmented = plan(Planner::Segmented);
            let auto = plan(Planner::Auto);
            assert_eq!(exact.budget, exact.c_min + slack);
            for other in [&segmented, &auto] {
                assert_eq!(other.c_min, exact.c_min, "{pose:?} slack {slack}");
                assert_eq!(other.budget, exact.budget, "{pose:?} slack {slack}");
                assert_eq!(other.slack_unused, other.budget - other.length);
                assert!(other.score <= exact.score + 1e-9 * (1.0 + exact.score.abs()));
            }
            if auto.complete {
                assert_eq!(auto.path, exact.path, "{pose:?} slack {slack}");
            }
        }
    }
}
