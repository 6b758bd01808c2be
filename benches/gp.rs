//! GP engine benchmarks (`cargo bench --bench gp`): posterior mean + variance for all plots at
//! n = 375 and n = 5000 observations (4 features), one incremental append (1 and 4
//! observations) at n = 5000, and one hyperparameter fit at n = 375.
//! Targets (task-gp): posterior n=375 < 2 ms, append at n=5000 < 20 ms, fit n=375 < 300 ms.

use divan::{Bencher, black_box};
use faer::Mat;
use phenoplan::gp::{ExactGp, FitOptions, Hyperparameters, MeanSpec, fit_hyperparameters};

#[path = "common/plots.rs"]
mod plots;

fn main() {
    divan::main();
}

/// A sorghum-like field: plots on a `columns x ranges` grid with features
/// (plot column, range, leaf fill, vegetation index) and a smooth target plus noise.
struct FieldData {
    x: Mat<f64>,
    y: Vec<f64>,
    noise_var: Vec<f64>,
}

fn field(columns: usize, ranges: usize) -> FieldData {
    let n = columns * ranges;
    let mut uniform = plots::uniform_stream();
    let mut x = Mat::zeros(n, 4);
    let mut y = Vec::with_capacity(n);
    let mut noise_var = Vec::with_capacity(n);
    for i in 0..n {
        let features = plots::plot_features(i, columns, &mut uniform);
        for (k, v) in features.into_iter().enumerate() {
            x[(i, k)] = v;
        }
        let truth = 120.0 + plots::smooth_signal(features);
        let mobile = i % 4 != 0;
        let var: f64 = if mobile { 6.25 } else { 0.25 };
        y.push(truth + var.sqrt() * (2.0 * uniform() - 1.0));
        noise_var.push(var);
    }
    FieldData { x, y, noise_var }
}

fn hyper() -> Hyperparameters {
    Hyperparameters {
        outputscale: 150.0,
        lengthscales: vec![3.0, 4.0, 0.5, 0.5],
        nugget: 0.1,
    }
}

fn gp_on(data: &FieldData) -> ExactGp {
    ExactGp::new(
        hyper(),
        MeanSpec::Data,
        data.x.as_ref(),
        &data.y,
        &data.noise_var,
    )
    .expect("benchmark GP")
}

#[divan::bench(sample_count = 20)]
fn lml_and_gradient_n375(bencher: Bencher) {
    let data = field(15, 25);
    let gp = gp_on(&data);
    bencher.bench_local(|| {
        (
            black_box(&gp).log_marginal_likelihood(),
            gp.log_marginal_likelihood_gradient(),
        )
    });
}

#[divan::bench(sample_count = 50)]
fn posterior_all_plots_n375(bencher: Bencher) {
    let data = field(15, 25);
    let gp = gp_on(&data);
    bencher.bench_local(|| {
        gp.posterior_mean_variance(black_box(data.x.as_ref()))
            .unwrap()
    });
}

#[divan::bench(sample_count = 3, sample_size = 1)]
fn posterior_all_plots_n5000(bencher: Bencher) {
    let data = field(50, 100);
    let gp = gp_on(&data);
    bencher.bench_local(|| {
        gp.posterior_mean_variance(black_box(data.x.as_ref()))
            .unwrap()
    });
}

/// Appends to a GP that already holds 5000 observations; it grows by `k` per iteration (room
/// for 1000 more is reserved up front), drawing the new rows from a pool of 1000 fresh plots.
fn append_at_5000(bencher: Bencher, k: usize) {
    let data = field(50, 120);
    let n = 5000;
    let pool = data.y.len() - n;
    let mut gp = ExactGp::new(
        hyper(),
        MeanSpec::Data,
        data.x.as_ref().subrows(0, n),
        &data.y[..n],
        &data.noise_var[..n],
    )
    .expect("benchmark GP");
    gp.reserve(pool);
    let mut next = 0;
    bencher.bench_local(|| {
        let start = n + next % (pool - k);
        gp.append_observations(
            data.x.as_ref().subrows(start, k),
            &data.y[start..start + k],
            &data.noise_var[start..start + k],
        )
        .unwrap();
        next += k;
    });
}

#[divan::bench(sample_count = 20, sample_size = 1)]
fn append_one_at_n5000(bencher: Bencher) {
    append_at_5000(bencher, 1);
}

#[divan::bench(sample_count = 20, sample_size = 1)]
fn append_batch_of_4_at_n5000(bencher: Bencher) {
    append_at_5000(bencher, 4);
}

#[divan::bench(sample_count = 5, sample_size = 1)]
fn fit_n375(bencher: Bencher) {
    let data = field(15, 25);
    let once = fit_hyperparameters(
        data.x.as_ref(),
        &data.y,
        &data.noise_var,
        MeanSpec::Data,
        &FitOptions::default(),
    )
    .unwrap();
    eprintln!(
        "fit n=375: lml {:.4}, {} iterations, {} evaluations, {:?}",
        once.log_marginal_likelihood, once.iterations, once.evaluations, once.hyperparameters
    );
    bencher.bench_local(|| {
        fit_hyperparameters(
            data.x.as_ref(),
            black_box(&data.y),
            &data.noise_var,
            MeanSpec::Data,
            &FitOptions::default(),
        )
        .unwrap()
    });
}
