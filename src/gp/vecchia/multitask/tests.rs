//! The multi-task Vecchia GP against the exact multi-task GP: equal (likelihood, gradient,
//! posterior) when every earlier observation is a neighbour and every tile's set holds every
//! observation; its gradient against central differences with small sets; its fit against the
//! exact fit; and its errors.

use faer::Mat;

use super::*;
use crate::gp::tests::points;
use crate::gp::{Coregionalization, Nugget, fit_multitask};
use crate::work::Interrupted;

/// Heterotopic observations of 3 traits at the rows of `plots`: trait t at plot i unless
/// (i + t) % 4 == 3; trait 1 follows trait 0, trait 2 its opposite, plus a little of their own.
fn heterotopic(plots: &Mat<f64>) -> TaskData {
    let (mut rows, mut traits, mut y, mut noise) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for i in 0..plots.nrows() {
        let g = 2.0 * (0.8 * plots[(i, 0)]).sin() + (0.5 * plots[(i, 1)]).cos();
        for t in 0..3 {
            if (i + t) % 4 == 3 {
                continue;
            }
            rows.push(i);
            traits.push(t);
            let own = 0.2 * (1.3 * plots[(i, 1)] + t as f64).sin();
            y.push([5.0 + g, 1.0 + 0.6 * g, -2.0 - 0.9 * g][t] + own);
            noise.push(if (i + t) % 2 == 0 { 0.02 } else { 0.1 });
        }
    }
    TaskData::at_rows(plots.as_ref(), &rows, traits, y, noise)
}

fn hyper(nugget: Nugget) -> MultitaskHyperparameters {
    MultitaskHyperparameters {
        outputscale: 1.4,
        lengthscales: vec![1.1, 1.9],
        coregionalization: Coregionalization::LowRank {
            w: vec![vec![0.9, 0.2], vec![0.5, -0.3], vec![-0.8, 0.1]],
            kappa: vec![0.2, 0.3, 0.1],
        },
        nugget,
    }
}

fn means() -> Vec<MeanSpec> {
    vec![MeanSpec::Fixed(4.5), MeanSpec::Data, MeanSpec::Fixed(-1.5)]
}

/// Every observation in every conditioning set; small prediction tiles.
fn all_neighbours(n: usize) -> VecchiaOptions {
    VecchiaOptions {
        neighbours: n,
        prediction_neighbours: n,
        seed: 3,
        tile_queries: 5,
        tile_neighbours: n,
    }
}

fn vecchia(
    h: MultitaskHyperparameters,
    options: VecchiaOptions,
    means: &[MeanSpec],
    het: &TaskData,
) -> VecchiaMultitaskGp {
    VecchiaMultitaskGp::new(
        h,
        options,
        means,
        het.observations(),
        &WorkBudget::unlimited(),
    )
    .unwrap()
}

fn close(what: &str, got: f64, want: f64, tol: f64) {
    let err = (got - want).abs() / want.abs().max(1.0);
    assert!(err <= tol, "{what}: got {got}, want {want} ({err:e})");
}

/// Every entry of two gradients to `tol`.
fn gradients_close(got: &MultitaskLmlGradient, want: &MultitaskLmlGradient, tol: f64) {
    close("log s", got.log_outputscale, want.log_outputscale, tol);
    let pairs = [
        ("log l", &got.log_lengthscales, &want.log_lengthscales),
        ("log kappa", &got.log_kappa, &want.log_kappa),
        ("log nugget", &got.log_nugget, &want.log_nugget),
        ("mean", &got.means, &want.means),
    ];
    for (what, a, b) in pairs {
        assert_eq!(a.len(), b.len(), "{what}");
        for (x, y) in a.iter().zip(b) {
            close(what, *x, *y, tol);
        }
    }
    for (what, a, b) in [
        ("W", &got.w, &want.w),
        ("B", &got.coregionalization, &want.coregionalization),
    ] {
        for (x, y) in a.iter().flatten().zip(b.iter().flatten()) {
            close(what, *x, *y, tol);
        }
    }
}

#[test]
fn multitask_vecchia_with_every_neighbour_equals_the_exact_gp() {
    let het = heterotopic(&points(24, 2, 5));
    let n = het.y.len();
    let query = points(13, 2, 6);
    let query_traits: Vec<usize> = (0..13).map(|j| j % 3).collect();
    for nugget in [
        Nugget::PerTrait(vec![0.01, 0.05, 0.02]),
        Nugget::Shared(0.03),
    ] {
        let h = hyper(nugget);
        let exact = MultitaskGp::new(h.clone(), &means(), het.observations()).unwrap();
        let approx = vecchia(h, all_neighbours(n), &means(), &het);
        close(
            "LML",
            approx.log_marginal_likelihood(),
            exact.log_marginal_likelihood(),
            1e-8,
        );
        gradients_close(
            &approx.log_marginal_likelihood_gradient().unwrap(),
            &exact.log_marginal_likelihood_gradient().unwrap(),
            1e-8,
        );
        let (em, ev) = exact
            .posterior_mean_variance(query.as_ref(), &query_traits)
            .unwrap();
        let (am, av) = approx
            .posterior_mean_variance(query.as_ref(), &query_traits, &WorkBudget::unlimited())
            .unwrap();
        for j in 0..13 {
            close("posterior mean", am[j], em[j], 1e-8);
            close("posterior variance", av[j], ev[j], 1e-8);
        }
    }
}

#[test]
fn multitask_vecchia_gradient_matches_central_differences() {
    let het = heterotopic(&points(40, 2, 8));
    let options = VecchiaOptions {
        neighbours: 6,
        ..all_neighbours(6)
    };
    let base = hyper(Nugget::PerTrait(vec![0.01, 0.05, 0.02]));
    let lml = |h: MultitaskHyperparameters, m: &[MeanSpec]| {
        vecchia(h, options, m, &het).log_marginal_likelihood()
    };
    let g = vecchia(base.clone(), options, &means(), &het)
        .log_marginal_likelihood_gradient()
        .unwrap();
    let step = 1e-5;
    let central = |f: &dyn Fn(f64) -> f64| (f(step) - f(-step)) / (2.0 * step);
    let check = |what: &str, fd: f64, an: f64| {
        assert!(
            (fd - an).abs() <= 1e-5 * an.abs().max(1.0),
            "{what}: finite difference {fd}, analytic {an}"
        );
    };
    // the central difference of the LML with the hyperparameters moved by `change`
    let fd = |change: &dyn Fn(&mut MultitaskHyperparameters, f64)| {
        central(&|e| {
            let mut h = base.clone();
            change(&mut h, e);
            lml(h, &means())
        })
    };
    check(
        "log s",
        fd(&|h, e| h.outputscale *= e.exp()),
        g.log_outputscale,
    );
    for k in 0..2 {
        let moved = fd(&|h, e| h.lengthscales[k] *= e.exp());
        check("log l", moved, g.log_lengthscales[k]);
    }
    for t in 0..3 {
        for r in 0..2 {
            let moved = fd(&|h, e| {
                if let Coregionalization::LowRank { w, .. } = &mut h.coregionalization {
                    w[t][r] += e;
                }
            });
            check("W", moved, g.w[t][r]);
        }
        let moved = fd(&|h, e| {
            if let Coregionalization::LowRank { kappa, .. } = &mut h.coregionalization {
                kappa[t] *= e.exp();
            }
        });
        check("log kappa", moved, g.log_kappa[t]);
        let moved = fd(&|h, e| {
            if let Nugget::PerTrait(v) = &mut h.nugget {
                v[t] *= e.exp();
            }
        });
        check("log nugget", moved, g.log_nugget[t]);
        // the means as fixed values (the data mean of trait 1 is its value)
        let fixed: Vec<f64> = vecchia(base.clone(), options, &means(), &het)
            .mean_values()
            .to_vec();
        let shifted = |e: f64| -> Vec<MeanSpec> {
            (0..3)
                .map(|c| MeanSpec::Fixed(fixed[c] + if c == t { e } else { 0.0 }))
                .collect()
        };
        check(
            "mean",
            central(&|e| lml(base.clone(), &shifted(e))),
            g.means[t],
        );
    }
}

#[test]
fn multitask_vecchia_fit_recovers_the_exact_fits_coregionalization() {
    let het = heterotopic(&points(36, 2, 13));
    let n = het.y.len();
    let means = [MeanSpec::Data; 3];
    let opts = MultitaskFitOptions {
        rank: 1,
        restarts: 2,
        ..MultitaskFitOptions::default()
    };
    let exact = fit_multitask(het.observations(), 3, &means, &opts).unwrap();
    let unlimited = WorkBudget::unlimited();
    // every neighbour: the exact likelihood, and within a few hundredths of a nat of the exact
    // optimum (the restarts run on the first stage's small sets, so the last start may settle
    // in a neighbouring optimum)
    let full = fit_multitask_vecchia(
        het.observations(),
        3,
        &means,
        &opts,
        &all_neighbours(n),
        &unlimited,
    )
    .unwrap();
    let at_full =
        MultitaskGp::new(full.hyperparameters.clone(), &means, het.observations()).unwrap();
    close(
        "exact LML at the fit",
        at_full.log_marginal_likelihood(),
        full.log_marginal_likelihood,
        1e-8,
    );
    let shortfall = exact.log_marginal_likelihood - full.log_marginal_likelihood;
    assert!(
        shortfall.abs() < 0.1,
        "every neighbour: {shortfall} nats below the exact fit"
    );
    // a quarter of the observations as neighbours: roughly the exact B
    let few = VecchiaOptions {
        neighbours: n / 4,
        ..VecchiaOptions::default()
    };
    let fit =
        fit_multitask_vecchia(het.observations(), 3, &means, &opts, &few, &unlimited).unwrap();
    assert!(fit.iterations > 3, "{fit:?}");
    let (be, ba) = (
        exact.hyperparameters.coregionalization.matrix(),
        fit.hyperparameters.coregionalization.matrix(),
    );
    let corr = |b: &Mat<f64>, a: usize, c: usize| b[(a, c)] / (b[(a, a)] * b[(c, c)]).sqrt();
    for (a, c) in [(0, 1), (0, 2), (1, 2)] {
        let (e, v) = (corr(&be, a, c), corr(&ba, a, c));
        assert!(
            (e - v).abs() < 0.1,
            "correlation {a},{c}: exact {e}, Vecchia {v}"
        );
        assert!(e.abs() > 0.8, "the data correlate every pair: {e}");
    }
    // s and B are one product: each trait's prior variance s B_tt within a factor of 2
    let (se, sa) = (
        exact.hyperparameters.outputscale,
        fit.hyperparameters.outputscale,
    );
    for t in 0..3 {
        let (e, v) = (se * be[(t, t)], sa * ba[(t, t)]);
        assert!(
            (v / e).ln().abs() < 2f64.ln(),
            "s B[{t}][{t}]: exact {e}, Vecchia {v}"
        );
    }
}

#[test]
fn multitask_vecchia_rejects_bad_inputs_and_stops_at_the_deadline() {
    let het = heterotopic(&points(30, 2, 9));
    let h = hyper(Nugget::Shared(0.01));
    let unlimited = WorkBudget::unlimited();
    let bad_traits = vec![0; het.y.len() - 1];
    let obs = TaskObservations {
        traits: &bad_traits,
        ..het.observations()
    };
    assert!(matches!(
        VecchiaMultitaskGp::new(
            h.clone(),
            VecchiaOptions::default(),
            &means(),
            obs,
            &unlimited
        ),
        Err(GpError::Dimension { .. })
    ));
    let zero = VecchiaOptions {
        neighbours: 0,
        ..VecchiaOptions::default()
    };
    assert!(matches!(
        VecchiaMultitaskGp::new(h.clone(), zero, &means(), het.observations(), &unlimited),
        Err(GpError::InvalidHyperparameter { .. })
    ));
    let gp = vecchia(h, VecchiaOptions::default(), &means(), &het);
    let q = points(4, 2, 1);
    assert!(matches!(
        gp.posterior_mean_variance(q.as_ref(), &[0, 1, 3, 0], &unlimited),
        Err(GpError::Dimension { .. })
    ));
    assert!(matches!(
        gp.posterior_mean_variance(q.as_ref(), &[0, 1], &unlimited),
        Err(GpError::Dimension { .. })
    ));
    let expired = WorkBudget::until(std::time::Instant::now());
    assert!(matches!(
        gp.posterior_mean_variance(q.as_ref(), &[0, 1, 2, 0], &expired),
        Err(GpError::Interrupted(Interrupted::DeadlineExceeded))
    ));
    let opts = MultitaskFitOptions::default();
    let fitted = fit_multitask_vecchia(het.observations(), 3, &means(), &opts, &zero, &unlimited);
    assert!(matches!(fitted, Err(GpError::InvalidHyperparameter { .. })));
    let fitted = fit_multitask_vecchia(
        het.observations(),
        3,
        &means(),
        &opts,
        &VecchiaOptions::default(),
        &expired,
    );
    assert!(matches!(fitted, Err(GpError::Interrupted(_))), "{fitted:?}");
}
