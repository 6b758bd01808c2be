//! Plans on an approximated field against the exact GP's (`cargo bench --bench large_plans`;
//! prints its figures): the 10,000-plot field of `benches/large.rs` (100 plot columns x 100
//! ranges, alleys every 10, 2,000 readings, a quarter static) as two sessions, one on the
//! exact GP and one on the Vecchia approximation, each fitted on its own likelihood. From the
//! same poses each plans p = 4, slack 5 (max-entropy, the default planner): the exact session
//! with every plot a candidate and with the approximated field's window (its static plots
//! among the `PLAN_WINDOW_PLOTS` nearest the robot, `PlanRequest::window`), the Vecchia
//! session (which always has that window), and the Vecchia plan's route is re-scored on the
//! exact session ([`FieldSession::score_route`]: the entropy of its mobile readings given the
//! data and its static ones, under the exact GP). Target (issue 17): the Vecchia plans' exact
//! scores within 2 % of the exact GP's plans' (the same planner, the same window: what the
//! approximation costs); the whole-field exact plans are printed for reference (they drive
//! across the field for its highest variances: longer paths, higher scores).
//! `PHENOPLAN_BENCH_POSES=K` plans from the first K of the poses (default all).

use std::time::{Duration, Instant};

use phenoplan::field::{FieldLayout, Heading, LayoutSpec, Pose, RowsRangesSpec};
use phenoplan::fusion::{MeasurementKind, NoiseModel, Reading};
use phenoplan::gp::{FitOptions, MeanSpec};
use phenoplan::plan::{Plan, PlanRequest};
use phenoplan::session::{
    Approximation, FieldConfig, FieldSession, GpConfig, PLAN_WINDOW_PLOTS, PlotSpec,
};
use phenoplan::work::WorkBudget;
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;

#[path = "common/plots.rs"]
mod plots;

const COLUMNS: usize = 100;
const RANGES: usize = 100;
const READINGS: usize = 2_000;

/// The field's configuration under `approximation`, and every plot's true value.
fn config(approximation: Approximation) -> (FieldConfig, Vec<f64>) {
    let spec = LayoutSpec::RowsRanges(RowsRangesSpec {
        plot_columns: COLUMNS,
        ranges: RANGES,
        alley_every: Some(10),
        alleys_after: None,
    });
    let layout = FieldLayout::from_spec(&spec).expect("layout");
    let mut uniform = plots::uniform_stream();
    let mut plot_specs = Vec::with_capacity(COLUMNS * RANGES);
    let mut truth = Vec::with_capacity(COLUMNS * RANGES);
    for i in 0..COLUMNS * RANGES {
        let f = plots::plot_features(i, COLUMNS, &mut uniform);
        let (column, range) = (i % COLUMNS, i / COLUMNS + 1);
        plot_specs.push(PlotSpec {
            id: format!("p{i}"),
            cell: layout.plot_position_cell(column, range).expect("plot cell"),
            features: f.to_vec(),
            holdout: false,
        });
        truth.push(120.0 + plots::smooth_signal(f));
    }
    let config = FieldConfig {
        name: format!("large plans ({approximation:?})"),
        layout: spec,
        features: ["column", "range", "leaf", "veg"]
            .map(String::from)
            .to_vec(),
        plots: plot_specs,
        noise: NoiseModel {
            static_std: 0.5,
            mobile_std: 2.5,
        },
        gp: Some(GpConfig {
            outputscale: 100.0,
            lengthscales: vec![8.0, 8.0, 0.3, 0.3],
            nugget: 0.01,
            mean: MeanSpec::Data,
            approximation,
            ..GpConfig::default()
        }),
        fusion: Default::default(),
        unit: None,
        traits: Vec::new(),
    };
    (config, truth)
}

/// A seeded random subset of the plots (as `benches/large.rs`), a quarter static.
fn readings(truth: &[f64]) -> Vec<Reading> {
    let mut read = sample(&mut ChaCha8Rng::seed_from_u64(1), truth.len(), READINGS).into_vec();
    read.sort_unstable();
    (read.iter().enumerate())
        .map(|(k, &i)| {
            let (kind, noise) = match k % 4 {
                0 => (MeasurementKind::Static, 0.5),
                _ => (MeasurementKind::Mobile, 2.5),
            };
            let wobble = noise * (((i * 7919) % 1000) as f64 / 500.0 - 1.0);
            Reading::new(i, kind, truth[i] + wobble)
        })
        .collect()
}

/// A session on `approximation`, its readings applied and its hyperparameters fitted.
fn fitted_session(approximation: Approximation) -> (FieldSession, Duration) {
    let (config, truth) = config(approximation);
    let mut session = FieldSession::new(config).expect("session");
    session.apply_readings(&readings(&truth)).expect("readings");
    let start = Instant::now();
    let fit = (session.fit(&FitOptions::default(), &WorkBudget::unlimited())).expect("fit");
    let gp = session.gp_config_from_fit(&fit);
    session.set_gp(gp).expect("set the fitted GP");
    (session, start.elapsed())
}

fn ms(d: Duration) -> String {
    format!("{:.0} ms", d.as_secs_f64() * 1e3)
}

fn plan(session: &FieldSession, req: &PlanRequest) -> (Plan, Duration) {
    let start = Instant::now();
    let plan = session.plan(req, &WorkBudget::unlimited()).expect("plan");
    (plan, start.elapsed())
}

fn main() {
    let (exact, exact_fit) = fitted_session(Approximation::Exact);
    let (vecchia, vecchia_fit) = fitted_session(Approximation::Vecchia);
    println!(
        "{} plots, {READINGS} readings: fit exact {} ({:?}), Vecchia {} ({:?})",
        COLUMNS * RANGES,
        ms(exact_fit),
        exact.approximation_in_use(),
        ms(vecchia_fit),
        vecchia.approximation_in_use(),
    );
    let layout = exact.field().layout();
    let poses: Vec<Pose> = [
        ((0, 0), Heading::E),
        ((0, 2 * COLUMNS - 2), Heading::W),
        ((0, COLUMNS), Heading::E),
        ((layout.height() - 1, 0), Heading::E),
        ((layout.height() / 2, 0), Heading::S),
        ((layout.height() - 1, COLUMNS + 1), Heading::W),
    ]
    .into_iter()
    .map(|(cell, heading)| Pose { cell, heading })
    .filter(|pose| layout.is_free(pose.cell))
    .take(std::env::var("PHENOPLAN_BENCH_POSES").map_or(usize::MAX, |v| v.parse().unwrap()))
    .collect();
    let budget = WorkBudget::unlimited();
    let mut ratios = Vec::new();
    for pose in poses {
        let mut whole = PlanRequest::new(pose, 4, 5);
        whole.time_limit = Duration::from_secs(120);
        // The batch an approximated field plans: among the PLAN_WINDOW_PLOTS nearest plots.
        let windowed = PlanRequest {
            window: Some(PLAN_WINDOW_PLOTS),
            ..whole.clone()
        };
        let (g, g_time) = plan(&exact, &whole);
        let (e, e_time) = plan(&exact, &windowed);
        let (v, v_time) = plan(&vecchia, &whole);
        let rescored = (exact.score_route(&windowed, &v.observations, &budget))
            .expect("exact score of the Vecchia plan");
        let ratio = rescored / e.score;
        ratios.push(ratio);
        println!(
            "pose {:?} {:?}: exact, every plot a candidate: {} (length {}, {} mobile, score {:.3}, {:.3} per move, complete {})",
            pose.cell,
            pose.heading,
            ms(g_time),
            g.length,
            g.mobile_count(),
            g.score,
            g.score / g.length.max(1) as f64,
            g.complete,
        );
        println!(
            "    exact, window {PLAN_WINDOW_PLOTS}: {} (length {}, {} mobile, score {:.3}, {:.3} per move); \
             Vecchia: {} (length {}, {} mobile, own score {:.3}, exact score {:.3}, {:.3} per move); exact score ratio {:.4}",
            ms(e_time),
            e.length,
            e.mobile_count(),
            e.score,
            e.score / e.length.max(1) as f64,
            ms(v_time),
            v.length,
            v.mobile_count(),
            v.score,
            rescored,
            rescored / v.length.max(1) as f64,
            ratio
        );
    }
    let mean = ratios.iter().sum::<f64>() / ratios.len().max(1) as f64;
    let worst = ratios.iter().copied().fold(f64::INFINITY, f64::min);
    println!(
        "Vecchia plans' exact scores / the exact GP's plans' (same window): mean {mean:.4}, worst {worst:.4} over {} poses (target: within 2 %)",
        ratios.len()
    );
}
