//! Planner benchmarks (plain harness, prints figures): one max-entropy plan (p = 4) on the
//! paper's field (375 plots, 40 readings, features = plot column and range) at slack 0, 5, 10,
//! 15 with the exact planner, the exhaustive enumeration for comparison, and a 10,000-plot field
//! (100 plot columns x 100 ranges, alleys every 10, 500 readings) with the auto planner, also
//! over other reading draws and start poses.
//! Run: `cargo bench --bench plan`.

use std::time::{Duration, Instant};

use faer::Mat;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use phenoplan::field::{Field, FieldLayout, Heading, LayoutSpec, Pose, RowsRangesSpec};
use phenoplan::gp::{ExactGp, Hyperparameters, MeanSpec};
use phenoplan::plan::{Criterion, Plan, PlanModel, PlanRequest, Planner, plan_next};

struct Setup {
    field: Field,
    features: Mat<f64>,
    gp: ExactGp,
    holdout: Vec<bool>,
    has_static: Vec<bool>,
}

fn setup(
    plot_columns: usize,
    ranges: usize,
    alley_every: usize,
    readings: usize,
    lengthscales: [f64; 2],
    seed: u64,
) -> Setup {
    let layout = FieldLayout::from_spec(&LayoutSpec::RowsRanges(RowsRangesSpec {
        plot_columns,
        ranges,
        alley_every: Some(alley_every),
        alleys_after: None,
    }))
    .expect("layout");
    let mut cells = Vec::new();
    let mut feats = Vec::new();
    for column in 0..plot_columns {
        for range in 1..=ranges {
            cells.push(layout.plot_position_cell(column, range).expect("cell"));
            feats.push([column as f64, range as f64]);
        }
    }
    let n = cells.len();
    let field = Field::new(layout, cells).expect("field");
    let features = Mat::from_fn(n, 2, |i, j| feats[i][j]);
    // Smooth synthetic truth: a sum of Gaussian bumps over (column, range).
    let truth = |i: usize| {
        let (c, r) = (feats[i][0], feats[i][1]);
        let bump = |c0: f64, r0: f64, s: f64, a: f64| {
            a * (-((c - c0).powi(2) + (r - r0).powi(2)) / (2.0 * s * s)).exp()
        };
        bump(0.3 * plot_columns as f64, 0.4 * ranges as f64, 4.0, 5.0)
            + bump(0.8 * plot_columns as f64, 0.7 * ranges as f64, 6.0, -3.0)
            + 10.0
    };
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut observed: Vec<usize> = Vec::new();
    while observed.len() < readings {
        let i = rng.random_range(0..n);
        if !observed.contains(&i) {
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
    let mut has_static = vec![false; n];
    for &i in &observed {
        has_static[i] = true;
    }
    Setup {
        field,
        features,
        gp,
        holdout: vec![false; n],
        has_static,
    }
}

impl Setup {
    fn model(&self) -> PlanModel<'_> {
        PlanModel {
            gp: &self.gp,
            plot_features: self.features.as_ref(),
            holdout: &self.holdout,
            has_static: &self.has_static,
            static_var: 0.25,
            mobile_var: 6.25,
        }
    }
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
        "{label:<44} {:>10.3} ms  candidates {:>9}  length {:>4} (budget {:>4})  mobile {:>3}  score {:>9.4}  complete {}",
        d.as_secs_f64() * 1e3,
        plan.candidates,
        plan.length,
        plan.budget,
        plan.mobile_count(),
        plan.score,
        plan.complete
    );
}

fn main() {
    // RUST_LOG=phenoplan=debug shows the planner's per-search and per-leg figures.
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    // `cargo bench --bench plan -- paper` (or `big`) runs one part only.
    let only: Option<String> = std::env::args()
        .skip(1)
        .find(|a| a == "paper" || a == "big");
    if only.as_deref() != Some("big") {
        paper_field();
    }
    if only.as_deref() != Some("paper") {
        big_field();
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
    for slack in [0, 15] {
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
