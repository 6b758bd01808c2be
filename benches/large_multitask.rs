//! The multi-task model on the Vecchia approximation (`cargo bench --bench large_multitask`;
//! prints its figures): a 10,000-plot field (100 plot columns x 100 ranges, the 4 features of
//! `benches/gp.rs`), 3 correlated traits (`benches/common/traits.rs`), each read at 2,000
//! plots of its own (heterotopic, 6,000 observations). Figures: the Vecchia multi-task fit
//! (default fit options: rank 1, per-trait nuggets, 3 starts; the multi-task default conditioning sets), its
//! predict-all time (every (plot, trait), 30,000 queries) and MAE against the generating truth
//! per trait; then the exact multi-task GP over all 6,000 observations at the Vecchia fit's
//! hyperparameters (one factorisation; an exact fit at n = 6,000 is out of reach), its posterior
//! at every 10th plot (3,000 queries) and both MAEs there (the Vecchia means those of the
//! predict-all run), and the two likelihoods.
//! `PHENOPLAN_BENCH_SKIP_EXACT=1` skips the exact GP.

use std::time::{Duration, Instant};

use faer::Mat;
use phenoplan::gp::vecchia::{VecchiaMultitaskGp, VecchiaOptions, fit_multitask_vecchia};
use phenoplan::gp::{MeanSpec, MultitaskFitOptions, MultitaskGp};
use phenoplan::work::WorkBudget;

#[path = "common/plots.rs"]
mod plots;
#[path = "common/traits.rs"]
mod traits;

use traits::{TRAITS, TraitField, trait_field};

/// Every (plot, trait) of `plots` of `data`, trait-major: the features and the trait indices.
fn queries_at(data: &TraitField, plots: &[usize]) -> (Mat<f64>, Vec<usize>) {
    let m = plots.len();
    let x = Mat::from_fn(m * TRAITS, 4, |r, k| data.plots[(plots[r % m], k)]);
    (x, (0..m * TRAITS).map(|r| r / m).collect())
}

/// The MAE against `data`'s truth per trait of trait-major `mean` at `plots`.
fn mae(data: &TraitField, plots: &[usize], mean: &[f64]) -> Vec<f64> {
    let m = plots.len();
    (0..TRAITS)
        .map(|t| {
            let sum: f64 = (plots.iter().enumerate())
                .map(|(j, &p)| (mean[t * m + j] - data.truth[t][p]).abs())
                .sum();
            sum / m as f64
        })
        .collect()
}

fn elapsed<T>(f: impl FnOnce() -> T) -> (Duration, T) {
    let start = Instant::now();
    let out = f();
    (start.elapsed(), out)
}

fn main() {
    let data = trait_field(100, 100, 2_000);
    let unlimited = WorkBudget::unlimited();
    let means = [MeanSpec::Data; TRAITS];
    let options = VecchiaOptions::multitask();
    let (fit_time, fit) = elapsed(|| {
        fit_multitask_vecchia(
            data.readings.observations(),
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
        VecchiaMultitaskGp::new(
            h.clone(),
            options,
            &means,
            data.readings.observations(),
            &unlimited,
        )
        .expect("Vecchia multi-task GP")
    });
    let every: Vec<usize> = (0..data.plots.nrows()).collect();
    let (queries, traits) = queries_at(&data, &every);
    let (predict_time, (mean, _)) = elapsed(|| {
        gp.posterior_mean_variance(queries.as_ref(), &traits, &unlimited)
            .expect("Vecchia multi-task posterior")
    });
    println!(
        "10,000 plots: Vecchia multi-task GP built in {build_time:.2?}; predict all 30,000 (plot, trait) {predict_time:.2?}; MAE vs truth per trait {:.4?}",
        mae(&data, &every, &mean)
    );
    if std::env::var_os("PHENOPLAN_BENCH_SKIP_EXACT").is_some() {
        return;
    }
    let (exact_time, exact) = elapsed(|| {
        MultitaskGp::new(h.clone(), &means, data.readings.observations())
            .expect("exact multi-task GP")
    });
    let some: Vec<usize> = (0..data.plots.nrows()).step_by(10).collect();
    let (queries, traits) = queries_at(&data, &some);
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
    let (exact_mae, approx_mae) = (
        mae(&data, &some, &exact_mean),
        mae(&data, &some, &approx_mean),
    );
    let gaps: Vec<String> = (exact_mae.iter().zip(&approx_mae))
        .map(|(e, a)| format!("{:+.2} %", 100.0 * (a - e) / e))
        .collect();
    println!(
        "10,000 plots: exact multi-task GP (n = 6,000) at the Vecchia fit's hyperparameters built in {exact_time:.2?}, 3,000 queries in {exact_predict:.2?}; on every 10th plot MAE vs truth exact {exact_mae:.4?}, Vecchia {approx_mae:.4?} ({gaps:?}); LML exact {:.1}, Vecchia {:.1}",
        exact.log_marginal_likelihood(),
        gp.log_marginal_likelihood()
    );
}
