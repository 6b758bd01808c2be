//! Property tests of the multi-task GP: one trait equals today's single-task [`ExactGp`];
//! heterotopic data equal the dense computation on the observed subset (and, with a diagonal
//! B, independent single-task GPs per trait); the analytic gradient against central finite
//! differences; the fit; the conditional covariance against appending real observations; and
//! the error paths.

use faer::Mat;
use faer::linalg::solvers::Solve;
use proptest::prelude::*;

use super::super::posterior::QUERY_BLOCK;
use super::super::tests::points;
use super::super::{ExactGp, FitOptions, Hyperparameters, MeanSpec, fit_hyperparameters};
use super::*;
use crate::work::WorkBudget;

/// A smooth value per trait at row i of x.
fn truth(x: &Mat<f64>, i: usize, t: usize) -> f64 {
    let g = (x[(i, 0)]).sin() * 3.0 + x[(i, x.ncols() - 1)];
    [10.0 + g, 2.0 + 0.5 * g, -1.0 - 0.8 * g][t % 3] + 0.1 * t as f64
}

/// Heterotopic observations of 3 traits at the rows of `x`: trait t at row i unless
/// (i + 2 t) % 3 == 0, and never trait 2 at rows >= `drop_from`.
fn heterotopic(plots: &Mat<f64>, drop_from: usize) -> TaskData {
    let (mut rows, mut traits, mut y, mut noise) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..plots.nrows() {
        for t in 0..3 {
            if (i + 2 * t) % 3 == 0 || (t == 2 && i >= drop_from) {
                continue;
            }
            rows.push(i);
            traits.push(t);
            y.push(truth(plots, i, t) + 0.01 * ((i * 7 + t) % 5) as f64);
            noise.push(if (i + t) % 2 == 0 { 0.05 } else { 0.3 });
        }
    }
    TaskData::at_rows(plots.as_ref(), &rows, traits, y, noise)
}

fn hyper3(rank: usize, nugget: Nugget) -> MultitaskHyperparameters {
    let w = (0..3)
        .map(|t| {
            (0..rank)
                .map(|r| 0.8 - 0.6 * t as f64 + 0.3 * r as f64)
                .collect()
        })
        .collect();
    MultitaskHyperparameters {
        outputscale: 1.7,
        lengthscales: vec![1.3, 2.1],
        coregionalization: Coregionalization::LowRank {
            w,
            kappa: vec![0.3, 0.5, 0.2],
        },
        nugget,
    }
}

fn fixed_means() -> Vec<MeanSpec> {
    vec![
        MeanSpec::Fixed(9.0),
        MeanSpec::Fixed(2.5),
        MeanSpec::Fixed(-1.0),
    ]
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-300)
}

fn assert_close(what: &str, got: f64, want: f64, tol: f64) {
    let err = (got - want).abs() / want.abs().max(1.0);
    assert!(
        err <= tol,
        "{what}: got {got}, want {want} (error {err:e} > {tol:e})"
    );
}

fn one_trait(
    s: f64,
    ls: &[f64],
    nugget: f64,
    coreg: Coregionalization,
) -> MultitaskHyperparameters {
    MultitaskHyperparameters {
        outputscale: s,
        lengthscales: ls.to_vec(),
        coregionalization: coreg,
        nugget: Nugget::Shared(nugget),
    }
}

/// The multi-task GP with one trait (B = [[c]], s / c) against `ExactGp`, to 1e-10.
fn check_one_trait_equals_single(n: usize, d: usize, seed: u64, c: f64, mean: MeanSpec) {
    let x = points(n, d, seed);
    let y: Vec<f64> = (0..n).map(|i| truth(&x, i, 0)).collect();
    let noise: Vec<f64> = (0..n)
        .map(|i| if i % 3 == 0 { 0.25 } else { 1.5 })
        .collect();
    let ls: Vec<f64> = (0..d).map(|k| 1.0 + 0.5 * k as f64).collect();
    let single = ExactGp::new(
        Hyperparameters {
            outputscale: 4.0,
            lengthscales: ls.clone(),
            nugget: 0.02,
        },
        mean,
        x.as_ref(),
        &y,
        &noise,
    )
    .unwrap();
    let coregs = [
        Coregionalization::Full { b: vec![vec![c]] },
        Coregionalization::LowRank {
            w: vec![vec![c.sqrt()]],
            kappa: vec![0.0],
        },
    ];
    let traits = vec![0; n];
    let obs = TaskObservations {
        x: x.as_ref(),
        traits: &traits,
        y: &y,
        noise_var: &noise,
    };
    let q = points(7, d, seed + 99);
    let qt = vec![0; 7];
    let (m1, v1) = single.posterior_mean_variance(q.as_ref()).unwrap();
    let c1 = single.posterior_covariance(q.as_ref()).unwrap();
    let g1 = single.log_marginal_likelihood_gradient();
    for coreg in coregs {
        let mt = MultitaskGp::new(one_trait(4.0 / c, &ls, 0.02, coreg), &[mean], obs).unwrap();
        let (m2, v2) = mt.posterior_mean_variance(q.as_ref(), &qt).unwrap();
        let c2 = mt.posterior_covariance(q.as_ref(), &qt).unwrap();
        for j in 0..7 {
            assert_close("mean", m2[j], m1[j], 1e-10);
            assert_close("variance", v2[j], v1[j], 1e-10);
            for i in 0..7 {
                assert_close("covariance", c2[(i, j)], c1[(i, j)], 1e-10);
            }
        }
        assert_close(
            "lml",
            mt.log_marginal_likelihood(),
            single.log_marginal_likelihood(),
            1e-10,
        );
        let g2 = mt.log_marginal_likelihood_gradient().unwrap();
        assert_close("dlog s", g2.log_outputscale, g1.log_outputscale, 1e-10);
        for k in 0..d {
            assert_close(
                "dlog l",
                g2.log_lengthscales[k],
                g1.log_lengthscales[k],
                1e-10,
            );
        }
        assert_close("dlog nugget", g2.log_nugget[0], g1.log_nugget, 1e-10);
    }
}

#[test]
fn one_trait_equals_the_single_task_gp() {
    check_one_trait_equals_single(30, 2, 3, 1.0, MeanSpec::Fixed(9.5));
    check_one_trait_equals_single(25, 3, 4, 2.5, MeanSpec::Data);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn one_trait_equals_the_single_task_gp_everywhere(
        n in 1usize..40, d in 1usize..4, seed in 0u64..1000, c in 0.2f64..5.0, data_mean in any::<bool>()
    ) {
        let mean = if data_mean { MeanSpec::Data } else { MeanSpec::Fixed(3.0) };
        check_one_trait_equals_single(n, d, seed, c, mean);
    }
}

#[test]
fn one_trait_fit_reaches_the_single_task_optimum() {
    let x = points(40, 2, 17);
    let y: Vec<f64> = (0..40)
        .map(|i| truth(&x, i, 0) + 0.3 * ((i % 7) as f64 - 3.0))
        .collect();
    let noise = vec![0.2; 40];
    let single = fit_hyperparameters(
        x.as_ref(),
        &y,
        &noise,
        MeanSpec::Data,
        &FitOptions::default(),
    )
    .unwrap();
    let traits = vec![0; 40];
    let obs = TaskObservations {
        x: x.as_ref(),
        traits: &traits,
        y: &y,
        noise_var: &noise,
    };
    let opts = MultitaskFitOptions {
        nugget: NuggetFit::Shared,
        ..MultitaskFitOptions::default()
    };
    let multi = fit_multitask(obs, 1, &[MeanSpec::Data], &opts).unwrap();
    assert!(
        multi.log_marginal_likelihood >= single.log_marginal_likelihood - 1e-3,
        "multi-task {} < single-task {}",
        multi.log_marginal_likelihood,
        single.log_marginal_likelihood
    );
    let gp = MultitaskGp::new(multi.hyperparameters.clone(), &[MeanSpec::Data], obs).unwrap();
    assert!((gp.log_marginal_likelihood() - multi.log_marginal_likelihood).abs() < 1e-8);
}

/// mean, variance and LML of the dense computation: C from `kernel_matrix` on the observed
/// (x, t) pairs, solved by LU (no Cholesky, no whitening).
fn dense(
    gp: &MultitaskGp,
    het: &TaskData,
    q: &Mat<f64>,
    qt: &[usize],
) -> (Vec<f64>, Vec<f64>, f64) {
    let n = het.y.len();
    let nug = gp.hyperparameters().nugget.per_trait(3);
    let mut c = gp
        .kernel_matrix(het.x.as_ref(), &het.traits, het.x.as_ref(), &het.traits)
        .unwrap();
    for i in 0..n {
        c[(i, i)] += het.noise_var[i] + nug[het.traits[i]];
    }
    let m = gp.mean_values();
    let r = Mat::from_fn(n, 1, |i, _| het.y[i] - m[het.traits[i]]);
    let lu = c.partial_piv_lu();
    let alpha = lu.solve(&r);
    let k = gp
        .kernel_matrix(het.x.as_ref(), &het.traits, q.as_ref(), qt)
        .unwrap();
    let ck = lu.solve(&k);
    let prior = gp.kernel_matrix(q.as_ref(), qt, q.as_ref(), qt).unwrap();
    let mean = (0..qt.len())
        .map(|j| m[qt[j]] + (0..n).map(|i| k[(i, j)] * alpha[(i, 0)]).sum::<f64>())
        .collect();
    let var = (0..qt.len())
        .map(|j| prior[(j, j)] - (0..n).map(|i| k[(i, j)] * ck[(i, j)]).sum::<f64>())
        .collect();
    let quad: f64 = (0..n).map(|i| r[(i, 0)] * alpha[(i, 0)]).sum();
    let lml = -0.5 * quad
        - 0.5 * c.determinant().ln()
        - 0.5 * n as f64 * (2.0 * std::f64::consts::PI).ln();
    (mean, var, lml)
}

#[test]
fn heterotopic_data_equal_the_dense_computation_on_the_observed_subset() {
    let plots = points(14, 2, 5);
    // trait 2 is missing at the rows 6.. and at every third row
    let het = heterotopic(&plots, 6);
    let q = points(6, 2, 77);
    let queries = Mat::from_fn(18, 2, |r, k| q[(r / 3, k)]);
    let qt: Vec<usize> = (0..18).map(|r| r % 3).collect();
    for (rank, nugget) in [
        (1, Nugget::PerTrait(vec![0.02, 0.05, 0.1])),
        (2, Nugget::Shared(0.03)),
    ] {
        let gp = MultitaskGp::new(
            hyper3(rank, nugget),
            &[MeanSpec::Data; 3],
            het.observations(),
        )
        .unwrap();
        let (mean, var) = gp.posterior_mean_variance(queries.as_ref(), &qt).unwrap();
        let (dm, dv, dl) = dense(&gp, &het, &queries, &qt);
        for j in 0..18 {
            assert!(mean[j].is_finite() && var[j].is_finite() && var[j] > 0.0);
            assert!(
                rel(mean[j], dm[j]) < 1e-10,
                "mean[{j}] {} {}",
                mean[j],
                dm[j]
            );
            assert!(rel(var[j], dv[j]) < 1e-9, "var[{j}] {} {}", var[j], dv[j]);
        }
        assert!(rel(gp.log_marginal_likelihood(), dl) < 1e-10);
    }
}

/// More query pairs than one block: the blocks' answers equal the pairs' one at a time, and a
/// cancelled budget stops the prediction.
#[test]
fn predictions_in_blocks_equal_one_pair_at_a_time_and_stop_when_cancelled() {
    let het = heterotopic(&points(14, 2, 5), 6);
    let gp = MultitaskGp::new(
        hyper3(2, Nugget::Shared(0.03)),
        &[MeanSpec::Data; 3],
        het.observations(),
    )
    .unwrap();
    let m = 2 * QUERY_BLOCK + 37;
    let queries = points(m, 2, 91);
    let qt: Vec<usize> = (0..m).map(|r| (r * 7) % 3).collect();
    let (mean, var) = gp.posterior_mean_variance(queries.as_ref(), &qt).unwrap();
    for j in (0..m)
        .step_by(53)
        .chain([QUERY_BLOCK - 1, QUERY_BLOCK, m - 1])
    {
        let one = Mat::from_fn(1, 2, |_, k| queries[(j, k)]);
        let (m1, v1) = gp
            .posterior_mean_variance(one.as_ref(), &qt[j..=j])
            .unwrap();
        assert!(rel(mean[j], m1[0]) < 1e-12, "mean[{j}]");
        assert!(rel(var[j], v1[0]) < 1e-12, "var[{j}]");
    }
    let budget = WorkBudget::unlimited();
    budget.cancel();
    let stopped = gp.posterior_mean_variance_within(queries.as_ref(), &qt, &budget);
    assert!(matches!(stopped, Err(GpError::Interrupted(_))));
}

#[test]
fn diagonal_b_equals_independent_single_task_gps_per_trait() {
    let plots = points(15, 2, 8);
    let het = heterotopic(&plots, 9);
    let (s, ls, kappa, nug) = (1.3, vec![1.1, 1.9], [2.0, 0.7, 1.4], [0.02, 0.05, 0.1]);
    let b = (0..3)
        .map(|a| {
            (0..3)
                .map(|c| if a == c { kappa[a] } else { 0.0 })
                .collect()
        })
        .collect();
    let hyper = MultitaskHyperparameters {
        outputscale: s,
        lengthscales: ls.clone(),
        coregionalization: Coregionalization::Full { b },
        nugget: Nugget::PerTrait(nug.to_vec()),
    };
    let gp = MultitaskGp::new(hyper, &[MeanSpec::Data; 3], het.observations()).unwrap();
    let q = points(5, 2, 31);
    let mut lml_sum = 0.0;
    for t in 0..3 {
        let rows: Vec<usize> = (0..het.y.len()).filter(|&i| het.traits[i] == t).collect();
        let x = Mat::from_fn(rows.len(), 2, |r, k| het.x[(rows[r], k)]);
        let y: Vec<f64> = rows.iter().map(|&i| het.y[i]).collect();
        let v: Vec<f64> = rows.iter().map(|&i| het.noise_var[i]).collect();
        let single = ExactGp::new(
            Hyperparameters {
                outputscale: s * kappa[t],
                lengthscales: ls.clone(),
                nugget: nug[t],
            },
            MeanSpec::Data,
            x.as_ref(),
            &y,
            &v,
        )
        .unwrap();
        lml_sum += single.log_marginal_likelihood();
        let (m1, v1) = single.posterior_mean_variance(q.as_ref()).unwrap();
        let (m2, v2) = gp.posterior_mean_variance(q.as_ref(), &[t; 5]).unwrap();
        for j in 0..5 {
            assert_close("mean", m2[j], m1[j], 1e-10);
            assert_close("variance", v2[j], v1[j], 1e-10);
        }
    }
    assert_close("lml", gp.log_marginal_likelihood(), lml_sum, 1e-10);
}

#[test]
fn a_trait_with_no_observation_is_finite_and_learns_only_through_b() {
    let plots = points(12, 2, 9);
    // trait 2 never observed
    let het = heterotopic(&plots, 0);
    assert!(!het.traits.contains(&2));
    let gp = MultitaskGp::new(
        hyper3(1, Nugget::Shared(0.01)),
        &[MeanSpec::Data; 3],
        het.observations(),
    )
    .unwrap();
    assert_eq!(gp.mean_values()[2], 0.0);
    let q = points(4, 2, 3);
    let (mean, var) = gp.posterior_mean_variance(q.as_ref(), &[2; 4]).unwrap();
    let prior = 1.7 * gp.coregionalization_matrix()[(2, 2)];
    for j in 0..4 {
        assert!(mean[j].is_finite() && var[j].is_finite());
        assert!(var[j] < prior, "correlated traits inform trait 2");
    }
    let g = gp.log_marginal_likelihood_gradient().unwrap();
    assert!(g.is_finite());
    assert_eq!(g.means[2], 0.0);
    assert_eq!(g.log_kappa[2], 0.0);
}

/// LML of `hyper` with `means` (helper for finite differences).
fn lml_at(hyper: MultitaskHyperparameters, means: &[MeanSpec], het: &TaskData) -> f64 {
    MultitaskGp::new(hyper, means, het.observations())
        .unwrap()
        .log_marginal_likelihood()
}

/// A parameter's central difference (step h) by perturbing it through `set`.
fn central<F: Fn(f64) -> f64>(f: F, h: f64) -> f64 {
    (f(h) - f(-h)) / (2.0 * h)
}

#[test]
fn gradient_matches_finite_differences() {
    let plots = points(13, 2, 21);
    let het = heterotopic(&plots, 8);
    let means = fixed_means();
    for nugget in [
        Nugget::PerTrait(vec![0.02, 0.2, 0.08]),
        Nugget::Shared(0.05),
    ] {
        let base = hyper3(2, nugget.clone());
        let gp = MultitaskGp::new(base.clone(), &means, het.observations()).unwrap();
        let g = gp.log_marginal_likelihood_gradient().unwrap();
        let h = 1e-5;
        let check = |what: &str, fd: f64, an: f64| {
            assert!(
                (fd - an).abs() <= 1e-5 * an.abs().max(1.0),
                "{what}: finite difference {fd}, analytic {an}"
            );
        };
        let fd = central(
            |e| {
                let mut p = base.clone();
                p.outputscale *= e.exp();
                lml_at(p, &means, &het)
            },
            h,
        );
        check("log s", fd, g.log_outputscale);
        for k in 0..2 {
            let fd = central(
                |e| {
                    let mut p = base.clone();
                    p.lengthscales[k] *= e.exp();
                    lml_at(p, &means, &het)
                },
                h,
            );
            check("log l", fd, g.log_lengthscales[k]);
        }
        for t in 0..3 {
            for r in 0..2 {
                let fd = central(
                    |e| {
                        let mut p = base.clone();
                        if let Coregionalization::LowRank { w, .. } = &mut p.coregionalization {
                            w[t][r] += e;
                        }
                        lml_at(p, &means, &het)
                    },
                    h,
                );
                check("W", fd, g.w[t][r]);
            }
            let fd = central(
                |e| {
                    let mut p = base.clone();
                    if let Coregionalization::LowRank { kappa, .. } = &mut p.coregionalization {
                        kappa[t] *= e.exp();
                    }
                    lml_at(p, &means, &het)
                },
                h,
            );
            check("log kappa", fd, g.log_kappa[t]);
            let fd = central(
                |e| {
                    let mut m = means.clone();
                    if let MeanSpec::Fixed(v) = &mut m[t] {
                        *v += e;
                    }
                    lml_at(base.clone(), &m, &het)
                },
                h,
            );
            check("mean", fd, g.means[t]);
        }
        for k in 0..g.log_nugget.len() {
            let fd = central(
                |e| {
                    let mut p = base.clone();
                    p.nugget = match &p.nugget {
                        Nugget::Shared(v) => Nugget::Shared(v * e.exp()),
                        Nugget::PerTrait(v) => {
                            let mut v = v.clone();
                            v[k] *= e.exp();
                            Nugget::PerTrait(v)
                        }
                    };
                    lml_at(p, &means, &het)
                },
                h,
            );
            check("log nugget", fd, g.log_nugget[k]);
        }
        // dLML/dB of a full B (its entries independent) equals the low-rank G
        let full = MultitaskHyperparameters {
            coregionalization: Coregionalization::Full {
                b: (0..3)
                    .map(|a| {
                        (0..3)
                            .map(|c| gp.coregionalization_matrix()[(a, c)])
                            .collect()
                    })
                    .collect(),
            },
            ..base.clone()
        };
        let gf = MultitaskGp::new(full.clone(), &means, het.observations())
            .unwrap()
            .log_marginal_likelihood_gradient()
            .unwrap();
        for a in 0..3 {
            for c in 0..3 {
                assert!(rel(gf.coregionalization[a][c], g.coregionalization[a][c]) < 1e-9);
            }
            // a symmetric perturbation of B[a][c] and B[c][a] changes the LML by G_ac + G_ca
            let c = (a + 1) % 3;
            let fd = central(
                |e| {
                    let mut p = full.clone();
                    if let Coregionalization::Full { b } = &mut p.coregionalization {
                        b[a][c] += e;
                        b[c][a] += e;
                    }
                    lml_at(p, &means, &het)
                },
                h,
            );
            check("B", fd, 2.0 * gf.coregionalization[a][c]);
        }
    }
}

#[test]
fn fit_improves_the_likelihood_and_learns_the_cross_trait_correlation() {
    let plots = points(40, 2, 13);
    let het = heterotopic(&plots, 25);
    let means = [MeanSpec::Data; 3];
    let opts = MultitaskFitOptions {
        rank: 1,
        ..MultitaskFitOptions::default()
    };
    let fit = fit_multitask(het.observations(), 3, &means, &opts).unwrap();
    assert!(fit.iterations > 3, "{fit:?}");
    let gp = MultitaskGp::new(fit.hyperparameters.clone(), &means, het.observations()).unwrap();
    assert!((gp.log_marginal_likelihood() - fit.log_marginal_likelihood).abs() < 1e-8);
    // far better than the hyperparameters of the other tests
    let start = lml_at(hyper3(1, Nugget::PerTrait(vec![0.01; 3])), &means, &het);
    assert!(
        fit.log_marginal_likelihood > start + 10.0,
        "{} vs {start}",
        fit.log_marginal_likelihood
    );
    // the truth: trait 1 = +0.5 g, trait 2 = -0.8 g
    let b = gp.coregionalization_matrix();
    let corr = |a: usize, c: usize| b[(a, c)] / (b[(a, a)] * b[(c, c)]).sqrt();
    assert!(
        corr(0, 1) > 0.8 && corr(0, 2) < -0.8 && corr(1, 2) < -0.8,
        "{b:?}"
    );
    // a stationary point: the gradient is small next to its size at the start
    let g = gp.log_marginal_likelihood_gradient().unwrap();
    assert!(g.log_lengthscales.iter().all(|v| v.abs() < 1e-2), "{g:?}");
    // a fixed B keeps B and still fits the rest
    let fixed: Vec<Vec<f64>> = (0..3)
        .map(|a| (0..3).map(|c| b[(a, c)]).collect())
        .collect();
    let again = fit_multitask(
        het.observations(),
        3,
        &means,
        &MultitaskFitOptions {
            coregionalization: Some(fixed.clone()),
            nugget: NuggetFit::Shared,
            restarts: 1,
            ..MultitaskFitOptions::default()
        },
    )
    .unwrap();
    assert_eq!(
        again.hyperparameters.coregionalization,
        Coregionalization::Full { b: fixed }
    );
    assert!(again.log_marginal_likelihood.is_finite());
}

#[test]
fn conditional_covariance_equals_appending_the_hypotheticals_as_observations() {
    let plots = points(10, 2, 41);
    let het = heterotopic(&plots, 5);
    let hyper = hyper3(2, Nugget::PerTrait(vec![0.02, 0.05, 0.1]));
    let gp = MultitaskGp::new(hyper.clone(), &fixed_means(), het.observations()).unwrap();
    let c = points(4, 2, 43);
    let cand = Mat::from_fn(12, 2, |r, k| c[(r / 3, k)]);
    let ct: Vec<usize> = (0..12).map(|r| r % 3).collect();
    let mut cond = MultitaskConditional::new(&gp, cand.as_ref(), &ct).unwrap();
    // all three traits at a new point, then trait 1 of candidate 4
    let h = points(1, 2, 47);
    let hx = Mat::from_fn(3, 2, |_, k| h[(0, k)]);
    cond.condition_on_points(hx.as_ref(), &[0, 1, 2], 0.1)
        .unwrap();
    let predicted = cond.what_if_candidate(4, 0.2).unwrap();
    cond.condition_on_candidate(4, 0.2).unwrap();
    assert_eq!(cond.conditioned(), 4);
    // the same as real observations (the values do not matter to the covariance)
    let n = het.y.len();
    let x = Mat::from_fn(n + 4, 2, |i, k| match i {
        i if i < n => het.x[(i, k)],
        i if i < n + 3 => h[(0, k)],
        _ => cand[(4, k)],
    });
    let mut traits = het.traits.clone();
    traits.extend([0, 1, 2, ct[4]]);
    let mut y = het.y.clone();
    y.extend([0.0; 4]);
    let mut noise = het.noise_var.clone();
    noise.extend([0.1, 0.1, 0.1, 0.2]);
    let obs = TaskObservations {
        x: x.as_ref(),
        traits: &traits,
        y: &y,
        noise_var: &noise,
    };
    let full = MultitaskGp::new(hyper, &fixed_means(), obs).unwrap();
    let want = full.posterior_covariance(cand.as_ref(), &ct).unwrap();
    let got = cond.matrix().unwrap();
    for i in 0..12 {
        assert!(rel(predicted[i], want[(i, i)]) < 1e-9);
        assert!(rel(cond.variances()[i], want[(i, i)]) < 1e-9);
        for j in 0..12 {
            assert!((got[(i, j)] - want[(i, j)]).abs() < 1e-10 * want[(i, i)].max(1.0));
        }
    }
}

#[test]
fn bad_inputs_are_typed_errors() {
    let plots = points(6, 2, 1);
    let het = heterotopic(&plots, 6);
    let means = [MeanSpec::Data; 3];
    let with = |coreg: Coregionalization| MultitaskHyperparameters {
        coregionalization: coreg,
        ..hyper3(1, Nugget::Shared(0.01))
    };
    let not_symmetric = with(Coregionalization::Full {
        b: vec![
            vec![1.0, 0.5, 0.0],
            vec![0.4, 1.0, 0.0],
            vec![0.0, 0.0, 1.0],
        ],
    });
    let e = MultitaskGp::new(not_symmetric, &means, het.observations()).unwrap_err();
    assert!(
        matches!(&e, GpError::InvalidHyperparameter { name, .. } if name.contains("symmetric")),
        "{e}"
    );
    let not_pd = with(Coregionalization::Full {
        b: vec![
            vec![1.0, 2.0, 0.0],
            vec![2.0, 1.0, 0.0],
            vec![0.0, 0.0, 1.0],
        ],
    });
    let e = MultitaskGp::new(not_pd, &means, het.observations()).unwrap_err();
    assert!(
        matches!(&e, GpError::NotPositiveDefinite { what, .. } if what.contains("coregionalization")),
        "{e}"
    );
    let singular = with(Coregionalization::LowRank {
        w: vec![vec![1.0], vec![1.0], vec![1.0]],
        kappa: vec![0.0; 3],
    });
    assert!(matches!(
        MultitaskGp::new(singular, &means, het.observations()),
        Err(GpError::NotPositiveDefinite { .. })
    ));
    let wrong_size = with(Coregionalization::Full {
        b: vec![vec![1.0, 0.0], vec![0.0, 1.0]],
    });
    // 2 traits but observations of trait 2
    assert!(matches!(
        MultitaskGp::new(wrong_size, &[MeanSpec::Data; 2], het.observations()),
        Err(GpError::Dimension { .. })
    ));
    let ragged = with(Coregionalization::LowRank {
        w: vec![vec![1.0], vec![1.0, 2.0], vec![1.0]],
        kappa: vec![0.1; 3],
    });
    assert!(matches!(
        MultitaskGp::new(ragged, &means, het.observations()),
        Err(GpError::Dimension { .. })
    ));
    let negative_kappa = with(Coregionalization::LowRank {
        w: vec![vec![1.0]; 3],
        kappa: vec![0.1, -0.1, 0.1],
    });
    assert!(matches!(
        MultitaskGp::new(negative_kappa, &means, het.observations()),
        Err(GpError::InvalidHyperparameter { .. })
    ));
    let gp = MultitaskGp::new(hyper3(1, Nugget::Shared(0.01)), &means, het.observations()).unwrap();
    let q = points(2, 2, 3);
    assert!(matches!(
        gp.posterior_mean_variance(q.as_ref(), &[0, 3]),
        Err(GpError::Dimension { .. })
    ));
    let mut y = het.y.clone();
    y[0] = f64::NAN;
    let obs = TaskObservations {
        y: &y,
        ..het.observations()
    };
    assert!(matches!(
        MultitaskGp::new(hyper3(1, Nugget::Shared(0.01)), &means, obs),
        Err(GpError::NonFinite { .. })
    ));
    assert!(matches!(
        MultitaskGp::new(
            hyper3(1, Nugget::PerTrait(vec![0.1; 2])),
            &means,
            het.observations()
        ),
        Err(GpError::Dimension { .. })
    ));
}
