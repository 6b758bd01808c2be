//! The Vecchia GP on large fields (`cargo bench --bench large`; prints its figures): a
//! 10,000-plot field (100 plot columns x 100 ranges, 2,000 readings) and a 100,000-plot field
//! (250 plot columns x 400 ranges, 20,000 readings), the 4 features of `benches/gp.rs`.
//! For each: fit time (default fit options, default conditioning sets), predict-all time
//! (posterior mean and variance at every plot, in tiles sharing a conditioning set), and the
//! conditional variances greedy selection uses (set-up over every plot, then 20 max-variance
//! conditionings). On the 10,000-plot field also the exact GP (fit and predict), the MAE of both
//! posterior means against the generating truth, the Vecchia fit by the likelihood's set size
//! (`neighbours` 20-40: fit time and MAE gap, the fit's share of the gap), and a sweep over the
//! tiles' set size (`tile_neighbours`), then `tile_queries`, at the Vecchia fit's and at the
//! exact fit's hyperparameters (the latter: the prediction's share of the gap).
//! Targets (issue 17): 10k fit < 1 s and predict all < 200 ms; 100k fit < 30 s and predict all
//! < 2 s; the approximation's MAE within 2 % of the exact GP's.
//! `PHENOPLAN_BENCH_SKIP_EXACT=1` skips the exact fit at n = 2,000 (about a minute) and the sweeps;
//! `PHENOPLAN_BENCH_SKIP_TILES=1` only the tile sweeps.

use std::time::{Duration, Instant};

use faer::Mat;
use phenoplan::gp::vecchia::{VecchiaConditional, VecchiaGp, VecchiaOptions, fit_vecchia};
use phenoplan::gp::{
    ExactGp, FitOptions, FitResult, Hyperparameters, MeanSpec, fit_hyperparameters,
};
use phenoplan::work::WorkBudget;
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;

#[path = "common/plots.rs"]
mod plots;

/// Every plot's features and true value, and the readings (a random subset of the plots).
struct Field {
    plots: Mat<f64>,
    truth: Vec<f64>,
    x: Mat<f64>,
    y: Vec<f64>,
    noise_var: Vec<f64>,
}

fn field(columns: usize, ranges: usize, readings: usize) -> Field {
    let n = columns * ranges;
    let mut uniform = plots::uniform_stream();
    let mut features = Mat::zeros(n, 4);
    let mut truth = Vec::with_capacity(n);
    for i in 0..n {
        let f = plots::plot_features(i, columns, &mut uniform);
        for (k, v) in f.into_iter().enumerate() {
            features[(i, k)] = v;
        }
        truth.push(120.0 + plots::smooth_signal(f));
    }
    let mut read = sample(&mut ChaCha8Rng::seed_from_u64(1), n, readings).into_vec();
    read.sort_unstable();
    let x = Mat::from_fn(readings, 4, |r, k| features[(read[r], k)]);
    let noise_var: Vec<f64> = (0..readings)
        .map(|r| if r % 4 == 0 { 0.25 } else { 6.25 })
        .collect();
    let y = read
        .iter()
        .zip(&noise_var)
        .map(|(&i, v)| truth[i] + v.sqrt() * (2.0 * uniform() - 1.0))
        .collect();
    Field {
        plots: features,
        truth,
        x,
        y,
        noise_var,
    }
}

/// The median of `runs` timings of `f`, and its last result.
fn timed<T>(runs: usize, mut f: impl FnMut() -> T) -> (Duration, T) {
    let mut times = Vec::with_capacity(runs);
    let mut last = None;
    for _ in 0..runs {
        let start = Instant::now();
        last = Some(f());
        times.push(start.elapsed());
    }
    times.sort();
    (times[runs / 2], last.expect("at least one run"))
}

fn mae(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len() as f64
}

fn describe(fit: &FitResult) -> String {
    let h = &fit.hyperparameters;
    format!(
        "LML {:.1}, {} evaluations; s {:.3}, l {:?}, nugget {:.3e}",
        fit.log_marginal_likelihood,
        fit.evaluations,
        h.outputscale,
        h.lengthscales
            .iter()
            .map(|l| format!("{l:.3}"))
            .collect::<Vec<_>>(),
        h.nugget
    )
}

/// The Vecchia fit on `data`'s readings under `options`.
fn vecchia_fit(data: &Field, options: &VecchiaOptions) -> FitResult {
    fit_vecchia(
        data.x.as_ref(),
        &data.y,
        &data.noise_var,
        MeanSpec::Data,
        &FitOptions::default(),
        options,
        &WorkBudget::unlimited(),
    )
    .expect("Vecchia fit")
}

/// The Vecchia GP on `data`'s readings at `hyper` under `options`.
fn vecchia_gp(data: &Field, hyper: &Hyperparameters, options: VecchiaOptions) -> VecchiaGp {
    VecchiaGp::new(
        hyper.clone(),
        options,
        MeanSpec::Data,
        data.x.as_ref(),
        &data.y,
        &data.noise_var,
        &WorkBudget::unlimited(),
    )
    .expect("Vecchia GP")
}

/// Posterior mean and variance at every plot of `data`.
fn predict_all(gp: &VecchiaGp, data: &Field) -> (Vec<f64>, Vec<f64>) {
    gp.posterior_mean_variance(data.plots.as_ref(), &WorkBudget::unlimited())
        .expect("Vecchia posterior")
}

/// How much larger `approx` is than `exact`, in %.
fn gap(approx: f64, exact: f64) -> f64 {
    100.0 * (approx - exact) / exact
}

/// Fits and predicts every plot with the Vecchia GP; returns the posterior mean and the fit.
fn vecchia_run(
    name: &str,
    data: &Field,
    fit_runs: usize,
    predict_runs: usize,
) -> (Vec<f64>, Hyperparameters) {
    let options = VecchiaOptions::default();
    let (fit_time, fit) = timed(fit_runs, || vecchia_fit(data, &options));
    println!("{name}: Vecchia fit {fit_time:.2?} ({})", describe(&fit));
    let (build_time, gp) = timed(fit_runs, || vecchia_gp(data, &fit.hyperparameters, options));
    println!("{name}: Vecchia GP built at the fit {build_time:.2?}");
    let (predict_time, (mean, var)) = timed(predict_runs, || predict_all(&gp, data));
    println!(
        "{name}: Vecchia predict all {} plots {predict_time:.2?} (mean variance {:.3}); MAE vs truth {:.4}",
        data.plots.nrows(),
        var.iter().sum::<f64>() / var.len() as f64,
        mae(&mean, &data.truth)
    );
    greedy_steps(name, &gp, data);
    (mean, fit.hyperparameters)
}

/// Fit time and MAE gap to the exact GP's (`exact_mae`, posterior mean `exact`) of the Vecchia
/// GP on `data`, by the likelihood's conditioning-set size.
fn fit_sweep(data: &Field, exact: &[f64], exact_mae: f64) {
    for neighbours in [20, 25, 30, 35, 40] {
        let options = VecchiaOptions {
            neighbours,
            ..VecchiaOptions::default()
        };
        let (time, fit) = timed(1, || vecchia_fit(data, &options));
        let (mean, _) = predict_all(&vecchia_gp(data, &fit.hyperparameters, options), data);
        let approx_mae = mae(&mean, &data.truth);
        println!(
            "10,000 plots, likelihood sets of {neighbours}: Vecchia fit {time:.2?} ({}); MAE vs truth {approx_mae:.4} ({:+.2} % of exact); mean |exact - Vecchia| {:.4}",
            describe(&fit),
            gap(approx_mae, exact_mae),
            mae(&mean, exact)
        );
    }
}

/// Predict-all time and MAE gap to the exact GP's (`exact_mae`, posterior mean and variance
/// `exact`) of the Vecchia GP at `hyper` on `data`, over a sweep of the tile options.
fn tile_sweep(
    label: &str,
    hyper: &Hyperparameters,
    data: &Field,
    exact: (&[f64], &[f64]),
    exact_mae: f64,
) {
    let default = VecchiaOptions::default();
    let by_size = [128, 192, 256, 320, 384, 512].map(|m| VecchiaOptions {
        tile_neighbours: m,
        ..default
    });
    let by_tile = [32, 64, 128, 512].map(|t| VecchiaOptions {
        tile_queries: t,
        ..default
    });
    for options in by_size.into_iter().chain(by_tile) {
        let gp = vecchia_gp(data, hyper, options);
        let (time, (mean, var)) = timed(3, || predict_all(&gp, data));
        let approx_mae = mae(&mean, &data.truth);
        println!(
            "10,000 plots, {label}, tiles of <= {} queries sharing >= {} observations: predict all {time:.2?}; MAE vs truth {approx_mae:.4} ({:+.2} % of exact); mean |exact - Vecchia| {:.4}; variance {:+.1} % of exact",
            options.tile_queries,
            options.tile_neighbours,
            gap(approx_mae, exact_mae),
            mae(&mean, exact.0),
            gap(var.iter().sum(), exact.1.iter().sum())
        );
    }
}

/// Greedy max-variance selection of 20 plots on the conditional variances over every plot:
/// set-up time, and the time of the 20 conditionings (the argmax scan excluded).
fn greedy_steps(name: &str, gp: &VecchiaGp, data: &Field) {
    let (setup_time, mut cond) = timed(1, || {
        VecchiaConditional::new(gp, data.plots.as_ref(), &WorkBudget::unlimited())
            .expect("conditional variances")
    });
    let (mut conditioning, mut changed) = (Duration::ZERO, 0);
    for _ in 0..20 {
        let best = (0..cond.len())
            .max_by(|&a, &b| cond.variances()[a].total_cmp(&cond.variances()[b]))
            .expect("plots");
        let start = Instant::now();
        changed += cond
            .condition_on_candidate(best, 0.25)
            .expect("conditioning")
            .len();
        conditioning += start.elapsed();
    }
    println!(
        "{name}: conditional variances of every plot set up in {setup_time:.2?}; 20 greedy conditionings {conditioning:.2?} ({:.0} plots changed per step)",
        changed as f64 / 20.0
    );
}

fn main() {
    let small = field(100, 100, 2_000);
    let (approx, approx_fit) = vecchia_run("10,000 plots, 2,000 readings", &small, 3, 5);
    if std::env::var_os("PHENOPLAN_BENCH_SKIP_EXACT").is_none() {
        let (fit_time, fit) = timed(1, || {
            fit_hyperparameters(
                small.x.as_ref(),
                &small.y,
                &small.noise_var,
                MeanSpec::Data,
                &FitOptions::default(),
            )
            .expect("exact fit")
        });
        println!(
            "10,000 plots: exact fit {fit_time:.2?} ({})",
            describe(&fit)
        );
        let exact = ExactGp::new(
            fit.hyperparameters.clone(),
            MeanSpec::Data,
            small.x.as_ref(),
            &small.y,
            &small.noise_var,
        )
        .expect("exact GP");
        let (predict_time, (mean, exact_var)) = timed(1, || {
            exact
                .posterior_mean_variance(small.plots.as_ref())
                .expect("exact posterior")
        });
        let (exact_mae, approx_mae) = (mae(&mean, &small.truth), mae(&approx, &small.truth));
        println!(
            "10,000 plots: exact predict all {predict_time:.2?}; MAE vs truth exact {exact_mae:.4}, Vecchia {approx_mae:.4} ({:+.2} %); mean |exact - Vecchia| {:.4}",
            gap(approx_mae, exact_mae),
            mae(&mean, &approx)
        );
        fit_sweep(&small, &mean, exact_mae);
        if std::env::var_os("PHENOPLAN_BENCH_SKIP_TILES").is_some() {
            return large_run();
        }
        tile_sweep(
            "Vecchia fit's hyperparameters",
            &approx_fit,
            &small,
            (&mean, &exact_var),
            exact_mae,
        );
        // the prediction's share of the gap
        tile_sweep(
            "exact fit's hyperparameters",
            &fit.hyperparameters,
            &small,
            (&mean, &exact_var),
            exact_mae,
        );
    }
    large_run();
}

/// The 100,000-plot field's figures.
fn large_run() {
    let large = field(250, 400, 20_000);
    vecchia_run("100,000 plots, 20,000 readings", &large, 1, 3);
}
