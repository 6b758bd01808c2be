//! Planner benchmarks (plain harness, prints figures): one max-entropy plan (p = 4) on the
//! paper's field (375 plots, 40 readings, features = plot column and range) at slack 0, 5, 10,
//! 15 with the exact planner, the exhaustive enumeration for comparison and the segmented
//! planner (same budget c_min + slack); a 10,000-plot field (100 plot columns x 100 ranges,
//! alleys every 10, 500 readings) with the auto planner, also over other reading draws and start
//! poses; and the latency table of `auto` with default limits on fields of 2,500 to 20,000 plots
//! with 500 to 2,000 readings, against the exact optimum (30 s limit) where it finishes.
//! `-- acquisition` times the auto plan (slack 0, default limits) on the paper's field for every
//! static selection x path criterion.
//! `-- paper-slack0` times 400 plans each of the exact and the auto planner at slack 0 there.
//! Run: `cargo bench --bench plan` (`-- paper`, `-- big` or `-- latency` for one part;
//! `-- latency-auto` for the latency table without the exact planner's column).

use std::time::{Duration, Instant};

use faer::Mat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use phenoplan::field::{Heading, Pose};
use phenoplan::gp::{ExactGp, Hyperparameters, MeanSpec};
use phenoplan::plan::fixture::{PlanFixture as Setup, rows_ranges_field};
use phenoplan::plan::{
    Criterion, Plan, PlanRequest, Planner, Selection, plan_next, score_observations,
};

/// A `rows_ranges` field with features (plot column, range) and a GP on `readings` random plots
/// of a smooth synthetic truth.
fn setup(
    plot_columns: usize,
    ranges: usize,
    alley_every: usize,
    readings: usize,
    lengthscales: [f64; 2],
    seed: u64,
) -> Setup {
    let (field, features) = rows_ranges_field(plot_columns, ranges, alley_every);
    let n = field.plot_count();
    // Smooth synthetic truth: a sum of Gaussian bumps over (column, range).
    let truth = |i: usize| {
        let (c, r) = (features[(i, 0)], features[(i, 1)]);
        let bump = |c0: f64, r0: f64, s: f64, a: f64| {
            a * (-((c - c0).powi(2) + (r - r0).powi(2)) / (2.0 * s * s)).exp()
        };
        bump(0.3 * plot_columns as f64, 0.4 * ranges as f64, 4.0, 5.0)
            + bump(0.8 * plot_columns as f64, 0.7 * ranges as f64, 6.0, -3.0)
            + 10.0
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut observed: Vec<usize> = Vec::new();
    let mut seen = vec![false; n];
    while observed.len() < readings {
        let i = rng.random_range(0..n);
        if !seen[i] {
            seen[i] = true;
            observed.push(i);
        }
    }
    let x = Mat::from_fn(readings, 2, |i, j| features[(observed[i], j)]);
    let y: Vec<f64> = observed
        .iter()
        .map(|&i| truth(i) + rng.random_range(-0.5..0.5))
        .collect();
    let noise = vec![0.25; readings];
    let hyper = Hyperparameters {
        outputscale: 4.0,
        lengthscales: lengthscales.to_vec(),
        nugget: 0.01,
    };
    let gp = ExactGp::new(hyper, MeanSpec::Data, x.as_ref(), &y, &noise).expect("gp");
    Setup::new(field, features, gp, &observed, &[])
}

/// Median wall time over `reps` runs, and the last plan.
fn time(setup: &Setup, req: &PlanRequest, reps: usize) -> (Duration, Plan) {
    let mut times = Vec::new();
    let mut last = None;
    for _ in 0..reps {
        let t = Instant::now();
        let plan = plan_next(&setup.field, &setup.model(), req).expect("plan");
        times.push(t.elapsed());
        last = Some(plan);
    }
    times.sort();
    (times[times.len() / 2], last.expect("reps > 0"))
}

fn report(label: &str, d: Duration, plan: &Plan) {
    println!(
        "{label:<44} {:>10.3} ms  candidates {:>9}  length {:>4} (budget {:>4} = c_min {:>4} + slack)  mobile {:>3}  score {:>9.4}  complete {}",
        d.as_secs_f64() * 1e3,
        plan.candidates,
        plan.length,
        plan.budget,
        plan.c_min,
        plan.mobile_count(),
        plan.score,
        plan.complete
    );
}

fn main() {
    // RUST_LOG=phenoplan=debug shows the planner's per-search and per-leg figures.
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_span_events(tracing_subscriber::fmt::format::FmtSpan::CLOSE)
        .with_writer(std::io::stderr)
        .init();
    // `cargo bench --bench plan -- paper` (or `big`, `latency`, `latency-auto`) runs one part
    // only; `latency-auto` skips the exact planner's runs (up to 30 s each).
    let only: Option<String> = std::env::args().skip(1).find(|a| {
        [
            "paper",
            "paper-slack0",
            "big",
            "latency",
            "latency-auto",
            "acquisition",
        ]
        .contains(&a.as_str())
    });
    let run = |part: &str| only.as_deref().is_none_or(|o| o == part);
    if run("paper") {
        paper_field();
    }
    if only.as_deref() == Some("paper-slack0") {
        paper_slack0();
    }
    if run("big") {
        big_field();
    }
    if run("latency") {
        latency(true);
    }
    if only.as_deref() == Some("latency-auto") {
        latency(false);
    }
    if run("acquisition") {
        acquisition();
    }
}

/// The auto plan on the paper's field at slack 0 for every selection x criterion.
fn acquisition() {
    let paper = setup(15, 25, 5, 40, [3.0, 5.0], 7);
    let pose = Pose::new((0, 0), Heading::S);
    println!("paper field, auto planner, slack 0, p = 4: every selection x criterion");
    for selection in [
        Selection::MaxVariance,
        Selection::MutualInformation,
        Selection::VarianceReduction,
    ] {
        for criterion in [
            Criterion::Entropy,
            Criterion::MutualInformation,
            Criterion::VarianceReduction,
        ] {
            let req = PlanRequest {
                selection,
                criterion,
                ..PlanRequest::new(pose, 4, 0)
            };
            let (d, plan) = time(&paper, &req, 9);
            report(
                &format!("auto {} / {}", selection.name(), criterion.name()),
                d,
                &plan,
            );
        }
    }
}

/// The paper's field at slack 0 with the exact and the auto planner, 400 plans each, twice in
/// alternation: the figure the single plans of [`paper_field`] are too few to pin down.
fn paper_slack0() {
    let paper = setup(15, 25, 5, 40, [3.0, 5.0], 7);
    let pose = Pose::new((0, 0), Heading::S);
    println!("paper field, slack 0, p = 4: median of 400 plans");
    for planner in [Planner::Exact, Planner::Auto, Planner::Exact, Planner::Auto] {
        let req = PlanRequest {
            planner,
            time_limit: Duration::from_secs(60),
            ..PlanRequest::new(pose, 4, 0)
        };
        let (d, plan) = time(&paper, &req, 400);
        report(&format!("{planner:?} slack 0"), d, &plan);
    }
}

fn paper_field() {
    let paper = setup(15, 25, 5, 40, [3.0, 5.0], 7);
    let pose = Pose::new((0, 0), Heading::S);
    println!("paper field: 31 x 29 grid, 375 plots, 40 readings, p = 4, start (0,0) heading S");
    for criterion in [Criterion::Entropy, Criterion::MutualInformation] {
        for slack in [0, 5, 10, 15] {
            let req = PlanRequest {
                planner: Planner::Exact,
                criterion,
                time_limit: Duration::from_secs(60),
                ..PlanRequest::new(pose, 4, slack)
            };
            let (d, plan) = time(&paper, &req, 5);
            report(&format!("exact {criterion:?} slack {slack}"), d, &plan);
        }
    }
    for slack in [0, 5, 10, 15] {
        let req = PlanRequest {
            planner: Planner::Enumerate,
            time_limit: Duration::from_secs(60),
            max_candidates: u64::MAX,
            ..PlanRequest::new(pose, 4, slack)
        };
        let (d, plan) = time(&paper, &req, 1);
        report(
            &format!("enumerate (cells, from scratch) slack {slack}"),
            d,
            &plan,
        );
    }
    for slack in [0, 15] {
        let req = PlanRequest {
            planner: Planner::Auto,
            ..PlanRequest::new(pose, 4, slack)
        };
        let (d, plan) = time(&paper, &req, 5);
        report(&format!("auto slack {slack}"), d, &plan);
    }
    for slack in [0, 5, 10, 15] {
        let req = PlanRequest {
            planner: Planner::Segmented,
            ..PlanRequest::new(pose, 4, slack)
        };
        let (d, plan) = time(&paper, &req, 5);
        report(&format!("segmented slack {slack}"), d, &plan);
    }
}

fn big_field() {
    let pose = Pose::new((0, 0), Heading::S);
    let t = Instant::now();
    let big = setup(100, 100, 10, 500, [8.0, 8.0], 7);
    println!(
        "\n10,000-plot field: {} x {} grid, 500 readings (setup {:.0} ms)",
        big.field.layout().height(),
        big.field.layout().width(),
        t.elapsed().as_secs_f64() * 1e3
    );
    for slack in [0, 5, 10, 15] {
        let req = PlanRequest {
            planner: Planner::Auto,
            time_limit: Duration::from_millis(1000),
            ..PlanRequest::new(pose, 4, slack)
        };
        let (d, plan) = time(&big, &req, 3);
        report(&format!("auto slack {slack}, time limit 1000 ms"), d, &plan);
    }
    // The same field with other reading draws and start poses (corner, middle, far corner).
    let mut times = Vec::new();
    let mut incomplete = 0;
    for seed in [7, 8, 9] {
        let field = setup(100, 100, 10, 500, [8.0, 8.0], seed);
        for pose in [
            Pose::new((0, 0), Heading::S),
            Pose::new((55, 100), Heading::E),
            Pose::new((110, 198), Heading::N),
        ] {
            for slack in [0, 10] {
                let req = PlanRequest {
                    planner: Planner::Auto,
                    time_limit: Duration::from_millis(1000),
                    ..PlanRequest::new(pose, 4, slack)
                };
                let (d, plan) = time(&field, &req, 1);
                times.push(d);
                incomplete += usize::from(!plan.complete);
            }
        }
    }
    times.sort();
    println!(
        "auto, 3 reading draws x 3 start poses x slack 0/10: {} plans, {:.0} to {:.0} ms (median {:.0}), {} incomplete",
        times.len(),
        times[0].as_secs_f64() * 1e3,
        times[times.len() - 1].as_secs_f64() * 1e3,
        times[times.len() / 2].as_secs_f64() * 1e3,
        incomplete
    );
}

/// `auto` with default limits (p = 4, slack 5) on fields of 2,500 to 20,000 plots with 500 to
/// 2,000 readings from three start poses (corner, middle, far corner), against the exact
/// optimum with a 30 s limit where it finishes; both plans re-scored from their observations.
/// The latency table; `with_exact`: also the exact optimum (30 s limit) and auto's ratio to it.
fn latency(with_exact: bool) {
    println!(
        "\nauto, default limits, p = 4, slack 5 (exact: 30 s limit, - where it cannot finish)"
    );
    println!(
        "{:>7} {:>8}  {:<16} {:>9} {:>9}  {:>9} {:>9}  {:>8}",
        "plots", "readings", "pose", "auto ms", "complete", "exact ms", "complete", "ratio"
    );
    let mut times = Vec::new();
    let mut worst_ratio = f64::INFINITY;
    for (columns, ranges, readings) in [
        (50, 50, 500),
        (50, 50, 1000),
        (50, 100, 500),
        (100, 100, 500),
        (100, 100, 2000),
        (100, 200, 500),
    ] {
        let fx = setup(columns, ranges, 10, readings, [8.0, 8.0], 7);
        let (h, w) = (fx.field.layout().height(), fx.field.layout().width());
        let middle_alley = (h - 1) / 2 / 11 * 11;
        for pose in [
            Pose::new((0, 0), Heading::S),
            Pose::new((middle_alley, (w - 1) / 4 * 2), Heading::E),
            Pose::new((h - 1, w - 1), Heading::N),
        ] {
            let auto = PlanRequest::new(pose, 4, 5);
            let (d, plan) = time(&fx, &auto, 1);
            times.push(d);
            let rescore = |plan: &Plan| {
                score_observations(&fx.model(), &plan.observations, auto.criterion).expect("score")
            };
            let exact = PlanRequest {
                planner: Planner::Exact,
                time_limit: Duration::from_secs(30),
                ..auto.clone()
            };
            let t = Instant::now();
            let optimum = with_exact
                .then(|| plan_next(&fx.field, &fx.model(), &exact).ok())
                .flatten()
                .filter(|p| p.complete);
            let exact_ms = t.elapsed().as_secs_f64() * 1e3;
            let (exact_col, ratio_col) = match &optimum {
                Some(best) => {
                    let ratio = rescore(&plan) / rescore(best);
                    worst_ratio = worst_ratio.min(ratio);
                    assert_eq!(best.budget, plan.budget, "one budget, c_min + slack");
                    (
                        format!("{exact_ms:>9.0} {:>9}", true),
                        format!("{ratio:>8.4}"),
                    )
                }
                None => (format!("{:>9} {:>9}", "-", "-"), format!("{:>8}", "-")),
            };
            println!(
                "{:>7} {:>8}  {:<16} {:>9.0} {:>9}  {exact_col}  {ratio_col}",
                fx.field.plot_count(),
                readings,
                format!("({},{}) {:?}", pose.cell.0, pose.cell.1, pose.heading),
                d.as_secs_f64() * 1e3,
                plan.complete,
            );
        }
    }
    times.sort();
    let ratio = if worst_ratio.is_finite() {
        format!("{worst_ratio:.4}")
    } else {
        "- (no exact optimum)".to_string()
    };
    println!(
        "auto: {} plans, {:.0} to {:.0} ms (median {:.0}); worst re-scored ratio to the exact optimum {ratio}",
        times.len(),
        times[0].as_secs_f64() * 1e3,
        times[times.len() - 1].as_secs_f64() * 1e3,
        times[times.len() / 2].as_secs_f64() * 1e3,
    );
}
