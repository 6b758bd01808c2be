//! The multi-task model on the Vecchia approximation (`cargo bench --bench large_multitask`;
//! prints its figures): a 10,000-plot field (100 plot columns x 100 ranges, the 4 features of
//! `benches/gp.rs`), 3 correlated traits (those of `benches/multitask.rs`), each read at 2,000
//! plots of its own (heterotopic, 6,000 observations). Figures: the Vecchia multi-task fit
//! (default fit options: rank 1, per-trait nuggets, 3 starts; default conditioning sets), its
//! predict-all time (every (plot, trait), 30,000 queries) and MAE against the generating truth
//! per trait; then the exact multi-task GP over all 6,000 observations at the Vecchia fit's
//! hyperparameters (one factorisation; an exact fit at n = 6,000 is out of reach), its posterior
//! at every 10th plot (3,000 queries) and both MAEs there (the Vecchia means those of the
//! predict-all run), and the two likelihoods.
//! `PHENOPLAN_BENCH_SKIP_EXACT=1` skips the exact GP.

use std::time::{Duration, Instant};

use faer::Mat;
use phenoplan::gp::vecchia::{VecchiaMultitaskGp, VecchiaOptions, fit_multitask_vecchia};
use phenoplan::gp::{MeanSpec, MultitaskFitOptions, MultitaskGp, TaskObservations};
use phenoplan::work::WorkBudget;
use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;

#[path = "common/plots.rs"]
mod plots;

const TRAITS: usize = 3;

/// Every plot's features and true values (per trait), and the readings.
struct Field {
    plots: Mat<f64>,
    /// truth[t][plot].
    truth: Vec<Vec<f64>>,
    x: Mat<f64>,
    traits: Vec<usize>,
    y: Vec<f64>,
    noise_var: Vec<f64>,
}

fn field(columns: usize, ranges: usize, per_trait: usize) -> Field {
    let n = columns * ranges;
    let mut uniform = plots::uniform_stream();
    let mut features = Mat::zeros(n, 4);
    let mut truth = vec![Vec::new(); TRAITS];
    for i in 0..n {
        let f = plots::plot_features(i, columns, &mut uniform);
        for (k, v) in f.into_iter().enumerate() {
            features[(i, k)] = v;
        }
        let g = plots::smooth_signal(f);
        let h = 5.0 * (0.3 * f[1]).sin();
        for (values, v) in
            truth
                .iter_mut()
                .zip([120.0 + g, 30.0 + 0.4 * g + h, 8.0 - 0.1 * g + 0.5 * h])
        {
            values.push(v);
        }
    }
    let (mut rows, mut traits, mut y, mut noise_var) = (vec![], vec![], vec![], vec![]);
    for (t, values) in truth.iter().enumerate() {
        let mut read =
            sample(&mut ChaCha8Rng::seed_from_u64(1 + t as u64), n, per_trait).into_vec();
        read.sort_unstable();
        for i in read {
            let var: f64 = if i % 4 == 0 { 0.25 } else { 4.0 };
            rows.push(i);
            traits.push(t);
            y.push(values[i] + var.sqrt() * (2.0 * uniform() - 1.0));
            noise_var.push(var);
        }
    }
    let x = Mat::from_fn(rows.len(), 4, |r, k| features[(rows[r], k)]);
    Field {
        plots: features,
        truth,
        x,
        traits,
        y,
        noise_var,
    }
}

impl Field {
    fn obs(&self) -> TaskObservations<'_> {
        TaskObservations {
            x: self.x.as_ref(),
            traits: &self.traits,
            y: &self.y,
            noise_var: &self.noise_var,
        }
    }

    /// Every (plot, trait) of `plots`, trait-major: the features and the trait indices.
    fn queries(&self, plots: &[usize]) -> (Mat<f64>, Vec<usize>) {
        let m = plots.len();
        let x = Mat::from_fn(m * TRAITS, 4, |r, k| self.plots[(plots[r % m], k)]);
        (x, (0..m * TRAITS).map(|r| r / m).collect())
    }

    /// The MAE against the truth per trait of trait-major `mean` at `plots`.
    fn mae(&self, plots: &[usize], mean: &[f64]) -> Vec<f64> {
        let m = plots.len();
        (0..TRAITS)
            .map(|t| {
                let sum: f64 = (plots.iter().enumerate())
                    .map(|(j, &p)| (mean[t * m + j] - self.truth[t][p]).abs())
                    .sum();
                sum / m as f64
            })
            .collect()
    }
}

fn elapsed<T>(f: impl FnOnce() -> T) -> (Duration, T) {
    let start = Instant::now();
    let out = f();
    (start.elapsed(), out)
}

fn main() {
    let data = field(100, 100, 2_000);
    let unlimited = WorkBudget::unlimited();
    let means = [MeanSpec::Data; TRAITS];
    let options = VecchiaOptions::default();
    let (fit_time, fit) = elapsed(|| {
        fit_multitask_vecchia(
            data.obs(),
            TRAITS,
            &means,
            &MultitaskFitOptions::default(),
            &options,
            &unlimited,
        )
        .expect("Vecchia multi-task fit")
    });
    let h = &fit.hyperparameters;
    let b = h.coregionalization.matrix();
    let corr = |a: usize, c: usize| b[(a, c)] / (b[(a, a)] * b[(c, c)]).sqrt();
    println!(
        "10,000 plots, 3 traits x 2,000 readings: Vecchia multi-task fit {fit_time:.2?} (LML {:.1}, {} evaluations; s {:.3}, l {:?}, B correlations {:.3} {:.3} {:.3})",
        fit.log_marginal_likelihood,
        fit.evaluations,
        h.outputscale,
        (h.lengthscales.iter().map(|l| format!("{l:.3}"))).collect::<Vec<_>>(),
        corr(0, 1),
        corr(0, 2),
        corr(1, 2),
    );
    let (build_time, gp) = elapsed(|| {
        VecchiaMultitaskGp::new(h.clone(), options, &means, data.obs(), &unlimited)
            .expect("Vecchia multi-task GP")
    });
    let every: Vec<usize> = (0..data.plots.nrows()).collect();
    let (queries, traits) = data.queries(&every);
    let (predict_time, (mean, _)) = elapsed(|| {
        gp.posterior_mean_variance(queries.as_ref(), &traits, &unlimited)
            .expect("Vecchia multi-task posterior")
    });
    println!(
        "10,000 plots: Vecchia multi-task GP built in {build_time:.2?}; predict all 30,000 (plot, trait) {predict_time:.2?}; MAE vs truth per trait {:.4?}",
        data.mae(&every, &mean)
    );
    if std::env::var_os("PHENOPLAN_BENCH_SKIP_EXACT").is_some() {
        return;
    }
    let (exact_time, exact) =
        elapsed(|| MultitaskGp::new(h.clone(), &means, data.obs()).expect("exact multi-task GP"));
    let some: Vec<usize> = (0..data.plots.nrows()).step_by(10).collect();
    let (queries, traits) = data.queries(&some);
    let (exact_predict, (exact_mean, _)) = elapsed(|| {
        exact
            .posterior_mean_variance(queries.as_ref(), &traits)
            .expect("exact multi-task posterior")
    });
    // the Vecchia means of the predict-all run at those plots (its tiles over every plot)
    let n = every.len();
    let approx_mean: Vec<f64> = (0..TRAITS)
        .flat_map(|t| some.iter().map(move |&p| t * n + p))
        .map(|r| mean[r])
        .collect();
    let (exact_mae, approx_mae) = (data.mae(&some, &exact_mean), data.mae(&some, &approx_mean));
    let gaps: Vec<String> = (exact_mae.iter().zip(&approx_mae))
        .map(|(e, a)| format!("{:+.2} %", 100.0 * (a - e) / e))
        .collect();
    println!(
        "10,000 plots: exact multi-task GP (n = 6,000) at the Vecchia fit's hyperparameters built in {exact_time:.2?}, 3,000 queries in {exact_predict:.2?}; on every 10th plot MAE vs truth exact {exact_mae:.4?}, Vecchia {approx_mae:.4?} ({gaps:?}); LML exact {:.1}, Vecchia {:.1}",
        exact.log_marginal_likelihood(),
        gp.log_marginal_likelihood()
    );
}
