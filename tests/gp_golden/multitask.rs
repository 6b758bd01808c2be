//! The multi-task GP against GPyTorch's golden vectors (tests/golden/multitask_golden.json, made
//! by tests/golden/multitask_golden.py, whose docstring says how to regenerate them): heterotopic
//! data with 3 traits, rank 1, rank 2 and a B given directly, shared and per-trait nuggets, fixed
//! per-trait means. Every value is checked to 1e-8 relative.

use faer::Mat;
use phenoplan::gp::{
    Coregionalization, MeanSpec, MultitaskConditional, MultitaskGp, MultitaskHyperparameters,
    Nugget, TaskObservations,
};
use serde::Deserialize;

use super::{Expected, Golden, KernelSpec, Points, golden, rows};

const TOL: f64 = 1e-8;

#[derive(Deserialize)]
#[serde(untagged)]
enum Coreg {
    LowRank { w: Vec<Vec<f64>>, kappa: Vec<f64> },
    Full { b: Vec<Vec<f64>> },
}

#[derive(Deserialize)]
struct Grad {
    log_outputscale: f64,
    log_lengthscales: Vec<f64>,
    log_nugget: Vec<f64>,
    means: Vec<f64>,
    coregionalization: Vec<Vec<f64>>,
    w: Option<Vec<Vec<f64>>>,
    log_kappa: Option<Vec<f64>>,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    traits: usize,
    rank: usize,
    kernel: KernelSpec,
    #[serde(flatten)]
    points: Points,
    #[serde(flatten)]
    want: Expected,
    coregionalization: Coreg,
    b_matrix: Vec<Vec<f64>>,
    nugget: Nugget,
    means: Vec<f64>,
    train_traits: Vec<usize>,
    test_traits: Vec<usize>,
    lml_grad: Grad,
}

fn load() -> Golden<Case> {
    golden("multitask_golden.json")
}

/// [`super::assert_rel`] to 1e-8.
fn assert_rel(what: &str, got: f64, want: f64) {
    super::assert_rel(what, got, want, TOL);
}

fn assert_all(what: &str, got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert_rel(&format!("{what}[{i}]"), *g, *w);
    }
}

fn hyper(case: &Case) -> MultitaskHyperparameters {
    MultitaskHyperparameters {
        outputscale: case.kernel.outputscale,
        lengthscales: case.kernel.lengthscales.clone(),
        coregionalization: match &case.coregionalization {
            Coreg::LowRank { w, kappa } => Coregionalization::LowRank {
                w: w.clone(),
                kappa: kappa.clone(),
            },
            Coreg::Full { b } => Coregionalization::Full { b: b.clone() },
        },
        nugget: case.nugget.clone(),
    }
}

fn gp_for(case: &Case, x: &Mat<f64>) -> MultitaskGp {
    let means: Vec<MeanSpec> = case.means.iter().map(|&m| MeanSpec::Fixed(m)).collect();
    let obs = TaskObservations {
        x: x.as_ref(),
        traits: &case.train_traits,
        y: &case.points.train_y,
        noise_var: &case.points.noise_var,
    };
    let gp =
        MultitaskGp::new(hyper(case), &means, obs).unwrap_or_else(|e| panic!("{}: {e}", case.name));
    assert_eq!(gp.jitter(), 0.0, "{} needed jitter", case.name);
    gp
}

#[test]
fn golden_file_has_heterotopic_cases_of_rank_one_two_and_a_full_b() {
    let g = load();
    assert_eq!(g.cases.len(), 4);
    let ranks: Vec<usize> = g.cases.iter().map(|c| c.rank).collect();
    assert_eq!(ranks, [1, 2, 2, 3]);
    for case in &g.cases {
        assert_eq!(case.traits, 3);
        // every trait is observed somewhere and missing at some plot
        let plots: std::collections::BTreeSet<Vec<u64>> = case
            .points
            .train_x
            .iter()
            .map(|r| r.iter().map(|v| v.to_bits()).collect())
            .collect();
        for t in 0..3 {
            let count = case.train_traits.iter().filter(|&&u| u == t).count();
            assert!(count > 0 && count < plots.len(), "{} trait {t}", case.name);
        }
    }
}

#[test]
fn coregionalization_and_kernel_match_gpytorch() {
    for case in load().cases {
        let gp = gp_for(&case, &rows(&case.points.train_x));
        let b = gp.coregionalization_matrix();
        for (a, row) in case.b_matrix.iter().enumerate() {
            for (c, &want) in row.iter().enumerate() {
                assert_rel(&format!("{} B[{a},{c}]", case.name), b[(a, c)], want);
            }
        }
        let (x, xs) = (rows(&case.points.train_x), rows(&case.points.test_x));
        let k = gp
            .kernel_matrix(
                x.as_ref(),
                &case.train_traits,
                xs.as_ref(),
                &case.test_traits,
            )
            .unwrap();
        for (i, row) in case.want.kernel_train_test.iter().enumerate() {
            for (j, &want) in row.iter().enumerate() {
                assert_rel(&format!("{} K[{i},{j}]", case.name), k[(i, j)], want);
            }
        }
    }
}

#[test]
fn posterior_mean_variance_covariance_match_gpytorch() {
    for case in load().cases {
        let gp = gp_for(&case, &rows(&case.points.train_x));
        let xs = rows(&case.points.test_x);
        let (mean, var) = gp
            .posterior_mean_variance(xs.as_ref(), &case.test_traits)
            .unwrap();
        assert_all(
            &format!("{} mean", case.name),
            &mean,
            &case.want.posterior_mean,
        );
        assert_all(
            &format!("{} var", case.name),
            &var,
            &case.want.posterior_var,
        );
        let cov = gp
            .posterior_covariance(xs.as_ref(), &case.test_traits)
            .unwrap();
        // the conditional covariance with no hypotheticals is the same posterior
        let cond = MultitaskConditional::new(&gp, xs.as_ref(), &case.test_traits).unwrap();
        let cond = cond.matrix().unwrap();
        for (i, row) in case.want.posterior_cov.iter().enumerate() {
            for (j, &want) in row.iter().enumerate() {
                let what = format!("{} cov[{i},{j}]", case.name);
                assert_rel(&what, cov[(i, j)], want);
                assert_rel(&format!("{what} (conditional)"), cond[(i, j)], want);
            }
        }
    }
}

#[test]
fn log_marginal_likelihood_and_gradient_match_gpytorch() {
    for case in load().cases {
        let gp = gp_for(&case, &rows(&case.points.train_x));
        let name = &case.name;
        assert_rel(
            &format!("{name} lml"),
            gp.log_marginal_likelihood(),
            case.want.log_marginal_likelihood,
        );
        let g = gp.log_marginal_likelihood_gradient().unwrap();
        let want = &case.lml_grad;
        assert_rel(
            &format!("{name} dlml/dlog s"),
            g.log_outputscale,
            want.log_outputscale,
        );
        assert_all(
            &format!("{name} dlml/dlog l"),
            &g.log_lengthscales,
            &want.log_lengthscales,
        );
        assert_all(
            &format!("{name} dlml/dlog nugget"),
            &g.log_nugget,
            &want.log_nugget,
        );
        assert_all(&format!("{name} dlml/dm"), &g.means, &want.means);
        for (a, row) in want.coregionalization.iter().enumerate() {
            assert_all(
                &format!("{name} dlml/dB[{a}]"),
                &g.coregionalization[a],
                row,
            );
        }
        match (&want.w, &want.log_kappa) {
            (Some(w), Some(lk)) => {
                for (t, row) in w.iter().enumerate() {
                    assert_all(&format!("{name} dlml/dW[{t}]"), &g.w[t], row);
                }
                assert_all(&format!("{name} dlml/dlog kappa"), &g.log_kappa, lk);
            }
            _ => assert!(g.w.is_empty() && g.log_kappa.is_empty(), "{name}"),
        }
    }
}
