//! Tests of plans over several traits (`traits.rs`): the joint scores against the multi-task
//! GP's own posterior, the reductions to the single-trait planner (one trait; independent
//! traits), the exact search against enumeration, and the joint greedy selection.

use faer::Mat;

use super::fixture::rows_ranges_field;
use super::score::Scorer;
use super::tests::{check_plan, fixture};
use super::*;
use crate::field::Heading;
use crate::gp::{
    Coregionalization, MeanSpec, MultitaskGp, MultitaskHyperparameters, Nugget, TaskObservations,
    gaussian_entropy,
};

/// A small field, the single-trait fixture on it, and a 3-trait multi-task GP on readings of
/// some traits at some plots (heterotopic), correlations 0.8 / 0.5 / 0.3.
struct Case {
    fx: super::fixture::PlanFixture,
    mt: MultitaskGp,
}

const B: [[f64; 3]; 3] = [[4.0, 2.4, 0.9], [2.4, 2.25, 0.6], [0.9, 0.6, 1.0]];

fn case() -> Case {
    let (field, _) = rows_ranges_field(4, 8, 4);
    let observed = [0, 5, 9, 14, 20, 27];
    let fx = fixture(field, &observed, vec![false; 32], 2.0);
    let mut rows = Vec::new();
    let mut traits = Vec::new();
    for (k, &p) in observed.iter().enumerate() {
        for t in 0..3 {
            if (k + t) % 3 != 2 {
                rows.push(p);
                traits.push(t);
            }
        }
    }
    let x = Mat::from_fn(rows.len(), 2, |i, j| fx.features[(rows[i], j)]);
    let y: Vec<f64> = (0..rows.len())
        .map(|i| (x[(i, 0)] * 0.5).sin() + traits[i] as f64 + 0.1 * x[(i, 1)])
        .collect();
    let noise = vec![0.25; rows.len()];
    let hyper = MultitaskHyperparameters {
        outputscale: 1.0,
        lengthscales: vec![2.0, 2.0],
        coregionalization: Coregionalization::Full {
            b: B.iter().map(|r| r.to_vec()).collect(),
        },
        nugget: Nugget::PerTrait(vec![0.01, 0.02, 0.03]),
    };
    let mt = MultitaskGp::new(
        hyper,
        &[MeanSpec::Data; 3],
        TaskObservations {
            x: x.as_ref(),
            traits: &traits,
            y: &y,
            noise_var: &noise,
        },
    )
    .unwrap();
    Case { fx, mt }
}

fn trait_model<'a>(gp: TraitGp<'a>, measures: &[usize], weights: &[f64]) -> TraitModel<'a> {
    TraitModel {
        gp,
        measures: measures.to_vec(),
        weights: weights.to_vec(),
        static_var: measures.iter().map(|&t| 0.25 * (1.0 + t as f64)).collect(),
        mobile_var: measures.iter().map(|&t| 6.25 * (1.0 + t as f64)).collect(),
        pending: Vec::new(),
        cache: Default::default(),
    }
}

fn model_with<'a>(fx: &'a super::fixture::PlanFixture, tm: &'a TraitModel<'a>) -> PlanModel<'a> {
    PlanModel {
        traits: Some(tm),
        ..fx.model()
    }
}

#[test]
fn joint_entropy_of_a_path_equals_the_multitask_posterior_with_the_statics_appended() {
    let c = case();
    let tm = trait_model(TraitGp::Multitask(&c.mt), &[0, 2], &[1.0, 1.0]);
    let model = model_with(&c.fx, &tm);
    let region = vec![1, 2, 3, 10, 11];
    let statics = [4, 12];
    let mut scorer = Scorer::build(&model, region.clone(), &statics, Criterion::Entropy).unwrap();
    // Path: region plots 0, 1, 1 (a repeat), 3, 4.
    let obs = [0u32, 1, 1, 3, 4];
    let mut chol = crate::gp::IncrementalCholesky::with_capacity(16);
    let (mut list, mut cross) = (Vec::new(), Vec::new());
    let mut incremental = 0.0;
    for &o in &obs {
        incremental += scorer.push(&mut chol, &mut list, o, &mut cross).unwrap();
    }
    let scratch = scorer.score_from_scratch(&obs).unwrap();
    assert!((incremental - scratch).abs() < 1e-9 * scratch.abs().max(1.0));

    // Independently: the multi-task GP with the static observations appended as data, its
    // posterior covariance over the path's units plus each unit's mobile noise.
    let tm_obs = c.mt.observations();
    let (mut x, mut traits, mut y, mut noise) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..tm_obs.traits.len() {
        x.push([tm_obs.x[(i, 0)], tm_obs.x[(i, 1)]]);
        traits.push(tm_obs.traits[i]);
        y.push(tm_obs.y[i]);
        noise.push(tm_obs.noise_var[i]);
    }
    for &p in &statics {
        for (k, &t) in tm.measures.iter().enumerate() {
            x.push([c.fx.features[(p, 0)], c.fx.features[(p, 1)]]);
            traits.push(t);
            y.push(0.0);
            noise.push(tm.static_var[k]);
        }
    }
    let xm = Mat::from_fn(x.len(), 2, |i, j| x[i][j]);
    let with_statics = MultitaskGp::new(
        c.mt.hyperparameters().clone(),
        &[MeanSpec::Data; 3],
        TaskObservations {
            x: xm.as_ref(),
            traits: &traits,
            y: &y,
            noise_var: &noise,
        },
    )
    .unwrap();
    let units: Vec<(usize, usize)> = obs
        .iter()
        .flat_map(|&o| {
            let plot = region[o as usize];
            tm.measures
                .iter()
                .enumerate()
                .map(move |(k, &t)| (plot, k * 10 + t))
        })
        .collect();
    let q = Mat::from_fn(units.len(), 2, |i, j| c.fx.features[(units[i].0, j)]);
    let qt: Vec<usize> = units.iter().map(|u| u.1 % 10).collect();
    let mut cov = with_statics.posterior_covariance(q.as_ref(), &qt).unwrap();
    let nugget = [0.01, 0.02, 0.03];
    for (i, u) in units.iter().enumerate() {
        let (k, t) = (u.1 / 10, u.1 % 10);
        cov[(i, i)] += tm.mobile_var[k] + nugget[t] + c.mt.jitter();
    }
    let want = gaussian_entropy(cov.as_ref()).unwrap();
    assert!(
        (scratch - want).abs() < 1e-7 * want.abs().max(1.0),
        "{scratch} vs {want}"
    );
}

#[test]
fn weighted_scores_are_the_chain_rule_and_incremental_equals_scratch() {
    let c = case();
    for criterion in [Criterion::Entropy, Criterion::MutualInformation] {
        let tm = trait_model(TraitGp::Multitask(&c.mt), &[0, 1, 2], &[2.0, 0.5, 1.0]);
        let model = model_with(&c.fx, &tm);
        let mut scorer = Scorer::build(&model, vec![1, 2, 3, 6], &[7], criterion).unwrap();
        let obs = [3u32, 0, 2, 2, 1];
        let mut chol = crate::gp::IncrementalCholesky::with_capacity(16);
        let (mut list, mut cross) = (Vec::new(), Vec::new());
        let mut incremental = 0.0;
        for &o in &obs {
            incremental += scorer.push(&mut chol, &mut list, o, &mut cross).unwrap();
        }
        assert_eq!(chol.len(), scorer.factor_rows(obs.len()));
        let scratch = scorer.score_from_scratch(&obs).unwrap();
        assert!(
            (incremental - scratch).abs() < 1e-9 * scratch.abs().max(1.0),
            "{criterion:?}: {incremental} vs {scratch}"
        );
        // Doubling every weight doubles the score.
        let doubled = trait_model(TraitGp::Multitask(&c.mt), &[0, 1, 2], &[4.0, 1.0, 2.0]);
        let model2 = model_with(&c.fx, &doubled);
        let mut s2 = Scorer::build(&model2, vec![1, 2, 3, 6], &[7], criterion).unwrap();
        let twice = s2.score_from_scratch(&obs).unwrap();
        assert!((twice - 2.0 * scratch).abs() < 1e-9 * scratch.abs().max(1.0));
    }
}

#[test]
fn one_independent_trait_plans_exactly_as_the_single_trait_planner() {
    let c = case();
    let gps = [c.fx.gp.clone()];
    let mut tm = trait_model(TraitGp::Independent(&gps), &[0], &[1.0]);
    tm.static_var = vec![c.fx.static_var];
    tm.mobile_var = vec![c.fx.mobile_var];
    let joint = model_with(&c.fx, &tm);
    let single = c.fx.model();
    let pose = Pose::new((0, 0), Heading::S);
    for planner in [Planner::Exact, Planner::Segmented, Planner::Auto] {
        let req = PlanRequest {
            planner,
            ..PlanRequest::new(pose, 3, 4)
        };
        let a = plan_next(&c.fx.field, &single, &req).unwrap();
        let b = plan_next(&c.fx.field, &joint, &req).unwrap();
        assert_eq!(a.static_plots, b.static_plots, "{planner:?}");
        assert_eq!(a.path, b.path, "{planner:?}");
        assert!((a.score - b.score).abs() < 1e-9 * a.score.abs().max(1.0));
    }
}

#[test]
fn independent_traits_score_the_sum_of_their_single_trait_scores() {
    let c = case();
    let other = {
        let mut h = c.fx.gp.hyperparameters().clone();
        h.lengthscales = vec![1.0, 3.0];
        c.fx.gp.with_hyperparameters(h).unwrap()
    };
    let gps = [c.fx.gp.clone(), other];
    let tm = trait_model(TraitGp::Independent(&gps), &[0, 1], &[1.0, 1.0]);
    let joint = model_with(&c.fx, &tm);
    let observations: Vec<PathObservation> =
        [(1, false), (2, true), (3, false), (3, false), (10, false)]
            .iter()
            .map(|&(plot, s)| PathObservation {
                plot,
                kind: if s {
                    MeasurementKind::Static
                } else {
                    MeasurementKind::Mobile
                },
            })
            .collect();
    let both = score_observations(&joint, &observations, Criterion::Entropy).unwrap();
    let mut sum = 0.0;
    for (t, gp) in gps.iter().enumerate() {
        let one = PlanModel {
            gp,
            static_var: tm.static_var[t],
            mobile_var: tm.mobile_var[t],
            ..c.fx.model()
        };
        sum += score_observations(&one, &observations, Criterion::Entropy).unwrap();
    }
    assert!(
        (both - sum).abs() < 1e-9 * sum.abs().max(1.0),
        "{both} vs {sum}"
    );
}

#[test]
fn the_exact_search_over_several_traits_finds_the_enumerated_optimum() {
    let c = case();
    let tm = trait_model(TraitGp::Multitask(&c.mt), &[0, 1, 2], &[1.0, 2.0, 0.5]);
    let model = model_with(&c.fx, &tm);
    let pose = Pose::new((0, 0), Heading::S);
    for (p, slack) in [(2, 4), (3, 2)] {
        let mk = |planner| PlanRequest {
            planner,
            ..PlanRequest::new(pose, p, slack)
        };
        let exact = plan_next(&c.fx.field, &model, &mk(Planner::Exact)).unwrap();
        let all = plan_next(&c.fx.field, &model, &mk(Planner::Enumerate)).unwrap();
        check_plan(&c.fx.field, &model, &mk(Planner::Exact), &exact);
        assert!(exact.complete && all.complete);
        assert_eq!(exact.static_plots, all.static_plots);
        assert!(
            (exact.score - all.score).abs() < 1e-9 * all.score.abs().max(1.0),
            "p {p} slack {slack}: {} vs {}",
            exact.score,
            all.score
        );
        let rescored = score_observations(&model, &exact.observations, Criterion::Entropy).unwrap();
        assert!((rescored - exact.score).abs() < 1e-9 * rescored.abs().max(1.0));
    }
}

#[test]
fn joint_greedy_selection_maximises_each_plots_joint_static_entropy() {
    let c = case();
    let tm = trait_model(TraitGp::Multitask(&c.mt), &[0, 1, 2], &[1.0, 1.0, 1.0]);
    let model = model_with(&c.fx, &tm);
    let picks = select_static_plots(&model, 3).unwrap();
    assert_eq!(picks.len(), 3);
    // Brute force: at each pick, the plot whose three static observations have the largest
    // joint entropy given the data and the earlier picks (from the multi-task posterior).
    let mut chosen: Vec<usize> = Vec::new();
    for &pick in &picks {
        let mut best = (f64::NEG_INFINITY, usize::MAX);
        for p in 0..c.fx.field.plot_count() {
            if c.fx.has_static[p] || chosen.contains(&p) {
                continue;
            }
            let h = joint_static_entropy(&c, &tm, &chosen, p);
            if h > best.0 + 1e-12 {
                best = (h, p);
            }
        }
        assert_eq!(pick, best.1, "after {chosen:?}");
        chosen.push(pick);
    }
    // An invalid trait set is refused before any work.
    let bad = trait_model(TraitGp::Multitask(&c.mt), &[0, 3], &[1.0, 1.0]);
    let model = model_with(&c.fx, &bad);
    let pose = Pose::new((0, 0), Heading::S);
    assert!(matches!(
        plan_next(&c.fx.field, &model, &PlanRequest::new(pose, 2, 0)),
        Err(PlanError::InvalidRequest { .. })
    ));
}

/// Joint entropy of static observations of `tm`'s traits at `plot` given the data and static
/// observations of them at `given`, through the multi-task GP's posterior covariance.
fn joint_static_entropy(c: &Case, tm: &TraitModel<'_>, given: &[usize], plot: usize) -> f64 {
    let k = tm.measures.len();
    let mut plots: Vec<usize> = given.to_vec();
    plots.push(plot);
    let units: Vec<(usize, usize)> = plots
        .iter()
        .flat_map(|&p| (0..k).map(move |a| (p, a)))
        .collect();
    let q = Mat::from_fn(units.len(), 2, |i, j| c.fx.features[(units[i].0, j)]);
    let qt: Vec<usize> = units.iter().map(|u| tm.measures[u.1]).collect();
    let mut cov = c.mt.posterior_covariance(q.as_ref(), &qt).unwrap();
    let nugget = [0.01, 0.02, 0.03];
    for (i, u) in units.iter().enumerate() {
        cov[(i, i)] += tm.static_var[u.1] + nugget[qt[i]] + c.mt.jitter();
    }
    let all = gaussian_entropy(cov.as_ref()).unwrap();
    let g = given.len() * k;
    let before = if g == 0 {
        0.0
    } else {
        gaussian_entropy(cov.as_ref().submatrix(0, 0, g, g)).unwrap()
    };
    all - before
}
