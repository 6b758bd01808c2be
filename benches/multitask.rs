//! Multi-task GP benchmarks (`cargo bench --bench multitask`) on a paper-field-sized set: 375
//! plots (15 x 25, the 4 features of `benches/gp.rs`), 3 correlated traits, each trait read at
//! 100 of the plots (heterotopic, n = 300 observations): one LML + analytic gradient, the
//! posterior of every (plot, trait), and a full fit (rank 1 and rank 2, per-trait nuggets,
//! 3 starts). Also one LML + gradient with every trait at every plot (n = 1125), and plans
//! (p = 4, slack 5, auto planner, from the top-left alley) over the paper field's corridors:
//! one trait (trait 0's GP alone) against the joint readings of all three traits, multi-task
//! and independent.
//! Targets (issue 16): a 3-trait fit on the paper field under 2 s; a 3-trait plan at most 10x
//! the single-trait plan's time.

use divan::{Bencher, black_box};
use faer::Mat;
use phenoplan::field::{Heading, Pose};
use phenoplan::gp::{
    Coregionalization, ExactGp, Hyperparameters, MeanSpec, MultitaskFitOptions, MultitaskGp,
    MultitaskHyperparameters, Nugget, TaskData, fit_multitask,
};
use phenoplan::plan::fixture::rows_ranges_field;
use phenoplan::plan::{PlanModel, PlanRequest, TraitGp, TraitModel, plan_next};

#[path = "common/plots.rs"]
mod plots;
#[path = "common/traits.rs"]
mod traits;

use traits::{TRAITS, TraitField, trait_field};

fn main() {
    divan::main();
}

fn hyper() -> MultitaskHyperparameters {
    MultitaskHyperparameters {
        outputscale: 1.0,
        lengthscales: vec![3.0, 4.0, 0.5, 0.5],
        coregionalization: Coregionalization::LowRank {
            w: vec![vec![12.0, 1.0], vec![5.0, 3.0], vec![-1.5, 1.0]],
            kappa: vec![4.0, 2.0, 0.5],
        },
        nugget: Nugget::PerTrait(vec![0.1, 0.1, 0.05]),
    }
}

fn gp_on(data: &TraitField) -> MultitaskGp {
    MultitaskGp::new(
        hyper(),
        &[MeanSpec::Data; TRAITS],
        data.readings.observations(),
    )
    .expect("benchmark GP")
}

#[divan::bench(sample_count = 20)]
fn lml_and_gradient_3_traits_n300(bencher: Bencher) {
    let data = trait_field(15, 25, 100);
    let gp = gp_on(&data);
    bencher.bench_local(|| {
        (
            black_box(&gp).log_marginal_likelihood(),
            gp.log_marginal_likelihood_gradient().unwrap(),
        )
    });
}

#[divan::bench(sample_count = 5, sample_size = 1)]
fn lml_and_gradient_3_traits_n1125(bencher: Bencher) {
    let data = trait_field(15, 25, 375);
    bencher.bench_local(|| {
        let gp = gp_on(black_box(&data));
        (
            gp.log_marginal_likelihood(),
            gp.log_marginal_likelihood_gradient().unwrap(),
        )
    });
}

#[divan::bench(sample_count = 20)]
fn posterior_every_plot_and_trait_n300(bencher: Bencher) {
    let data = trait_field(15, 25, 100);
    let gp = gp_on(&data);
    let n = data.plots.nrows();
    let queries = Mat::from_fn(n * TRAITS, 4, |r, k| data.plots[(r / TRAITS, k)]);
    let traits: Vec<usize> = (0..n * TRAITS).map(|r| r % TRAITS).collect();
    bencher.bench_local(|| {
        gp.posterior_mean_variance(black_box(queries.as_ref()), &traits)
            .unwrap()
    });
}

fn fit_bench(bencher: Bencher, rank: usize) {
    let data = trait_field(15, 25, 100);
    let opts = MultitaskFitOptions {
        rank,
        ..MultitaskFitOptions::default()
    };
    let means = [MeanSpec::Data; TRAITS];
    let started = std::time::Instant::now();
    let once = fit_multitask(data.readings.observations(), TRAITS, &means, &opts).unwrap();
    eprintln!(
        "multi-task fit, 3 traits, rank {rank}, n={}: {:.3} s, lml {:.4}, {} iterations, {} \
         evaluations, {:?}",
        data.readings.y.len(),
        started.elapsed().as_secs_f64(),
        once.log_marginal_likelihood,
        once.iterations,
        once.evaluations,
        once.hyperparameters
    );
    bencher.bench_local(|| {
        fit_multitask(
            black_box(data.readings.observations()),
            TRAITS,
            &means,
            &opts,
        )
        .unwrap()
    });
}

#[divan::bench(sample_count = 5, sample_size = 1)]
fn fit_3_traits_rank1_n300(bencher: Bencher) {
    fit_bench(bencher, 1);
}

#[divan::bench(sample_count = 5, sample_size = 1)]
fn fit_3_traits_rank2_n300(bencher: Bencher) {
    fit_bench(bencher, 2);
}

/// Trait `t`'s GP alone: its observations, the multi-task kernel's marginal for that trait.
fn single_trait_gp(data: &TraitField, t: usize) -> ExactGp {
    let rows: Vec<usize> = (0..data.readings.traits.len())
        .filter(|&i| data.readings.traits[i] == t)
        .collect();
    let own = TaskData::select(data.readings.observations(), &rows);
    let h = hyper();
    let b = h.coregionalization.matrix();
    let hyper = Hyperparameters {
        outputscale: h.outputscale * b[(t, t)],
        lengthscales: h.lengthscales.clone(),
        nugget: h.nugget.per_trait(TRAITS)[t],
    };
    ExactGp::new(
        hyper,
        MeanSpec::Data,
        own.x.as_ref(),
        &own.y,
        &own.noise_var,
    )
    .expect("benchmark GP")
}

/// How many traits a benchmarked plan reads, and through which model.
#[derive(Clone, Copy)]
enum Traits {
    One,
    Multitask,
    Independent,
}

fn plan_bench(bencher: Bencher, traits: Traits) {
    let data = trait_field(15, 25, 100);
    let (layout_field, _) = rows_ranges_field(15, 25, 5);
    let mt = gp_on(&data);
    let gps: Vec<ExactGp> = (0..TRAITS).map(|t| single_trait_gp(&data, t)).collect();
    let n = data.plots.nrows();
    // The plots trait 0 was read at are measured static; the batch comes from the others.
    let mut has_static = vec![false; n];
    for (i, &t) in data.readings.traits.iter().enumerate() {
        if t == 0 {
            let plot = (0..n)
                .find(|&p| (0..4).all(|k| data.plots[(p, k)] == data.readings.x[(i, k)]))
                .expect("an observed plot");
            has_static[plot] = true;
        }
    }
    let holdout = vec![false; n];
    let trait_model = |gp| TraitModel {
        gp,
        measures: vec![0, 1, 2],
        weights: vec![1.0; TRAITS],
        static_var: vec![0.25; TRAITS],
        mobile_var: vec![4.0; TRAITS],
        pending: Vec::new(),
        cache: Default::default(),
    };
    // A fresh trait model per plan, as the session makes one per request (its cache is the
    // plan's).
    let joint = || match traits {
        Traits::One => None,
        Traits::Multitask => Some(trait_model(TraitGp::Multitask(&mt))),
        Traits::Independent => Some(trait_model(TraitGp::Independent(&gps))),
    };
    let req = PlanRequest::new(Pose::new((0, 0), Heading::S), 4, 5);
    let plan_once = || {
        let joint = joint();
        let model = PlanModel {
            gp: &gps[0],
            plot_features: data.plots.as_ref(),
            holdout: &holdout,
            has_static: &has_static,
            static_var: 0.25,
            mobile_var: 4.0,
            traits: joint.as_ref(),
        };
        plan_next(&layout_field, black_box(&model), &req).expect("a plan")
    };
    let plan = plan_once();
    eprintln!(
        "plan p=4 slack 5, {} trait(s): score {:.4}, length {}, complete {}, {} candidates",
        if matches!(traits, Traits::One) {
            1
        } else {
            TRAITS
        },
        plan.score,
        plan.length,
        plan.complete,
        plan.candidates
    );
    bencher.bench_local(plan_once);
}

#[divan::bench(sample_count = 10, sample_size = 1)]
fn plan_p4_slack5_1_trait(bencher: Bencher) {
    plan_bench(bencher, Traits::One);
}

#[divan::bench(sample_count = 10, sample_size = 1)]
fn plan_p4_slack5_3_traits_multitask(bencher: Bencher) {
    plan_bench(bencher, Traits::Multitask);
}

#[divan::bench(sample_count = 10, sample_size = 1)]
fn plan_p4_slack5_3_traits_independent(bencher: Bencher) {
    plan_bench(bencher, Traits::Independent);
}
