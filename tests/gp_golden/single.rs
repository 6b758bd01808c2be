//! The exact GP against scikit-learn's golden vectors (tests/golden/gp_golden.json, made by
//! tests/golden/gp_golden.py; tests/golden/README.md says how to regenerate them):
//! zero mean (`MeanSpec::Fixed(0.0)`), nugget 0, per-observation noise variances.

use phenoplan::gp::{
    ExactGp, FitOptions, Hyperparameters, Matern32, MeanSpec, fit_hyperparameters, gaussian_entropy,
};
use serde::Deserialize;

use super::{Expected, Golden, KernelSpec, Points, assert_rel, golden, rows};

#[derive(Deserialize)]
struct Grad {
    log_outputscale: f64,
    log_lengthscales: Vec<f64>,
}

#[derive(Deserialize)]
struct Fit {
    log_marginal_likelihood: f64,
}

#[derive(Deserialize)]
struct Case {
    name: String,
    kernel: KernelSpec,
    #[serde(flatten)]
    points: Points,
    #[serde(flatten)]
    want: Expected,
    entropy_test_set: f64,
    lml_grad: Grad,
    fit: Option<Fit>,
}

fn load() -> Golden<Case> {
    golden("gp_golden.json")
}

fn gp_for(case: &Case) -> ExactGp {
    let hyper = Hyperparameters {
        outputscale: case.kernel.outputscale,
        lengthscales: case.kernel.lengthscales.clone(),
        nugget: 0.0,
    };
    ExactGp::new(
        hyper,
        MeanSpec::Fixed(0.0),
        rows(&case.points.train_x).as_ref(),
        &case.points.train_y,
        &case.points.noise_var,
    )
    .unwrap_or_else(|e| panic!("{}: {e}", case.name))
}

#[test]
fn golden_file_has_the_expected_cases() {
    let g = load();
    assert_eq!(g.cases.len(), 4);
    assert_eq!(g.cases.iter().filter(|c| c.fit.is_some()).count(), 2);
}

#[test]
fn kernel_values_match_sklearn() {
    for case in load().cases {
        let k = Matern32 {
            outputscale: case.kernel.outputscale,
            lengthscales: case.kernel.lengthscales.clone(),
        };
        let m = k.matrix(
            rows(&case.points.train_x).as_ref(),
            rows(&case.points.test_x).as_ref(),
        );
        for (i, row) in case.want.kernel_train_test.iter().enumerate() {
            for (j, &want) in row.iter().enumerate() {
                assert_rel(&format!("{} K[{i},{j}]", case.name), m[(i, j)], want, 1e-8);
            }
        }
    }
}

#[test]
fn posterior_mean_variance_covariance_match_sklearn() {
    for case in load().cases {
        let gp = gp_for(&case);
        assert_eq!(gp.jitter(), 0.0, "{} needed jitter", case.name);
        let xs = rows(&case.points.test_x);
        let (mean, var) = gp.posterior_mean_variance(xs.as_ref()).unwrap();
        for j in 0..xs.nrows() {
            assert_rel(
                &format!("{} mean[{j}]", case.name),
                mean[j],
                case.want.posterior_mean[j],
                1e-8,
            );
            assert_rel(
                &format!("{} var[{j}]", case.name),
                var[j],
                case.want.posterior_var[j],
                1e-8,
            );
        }
        let cov = gp.posterior_covariance(xs.as_ref()).unwrap();
        let cross = gp
            .posterior_cross_covariance(xs.as_ref(), xs.as_ref())
            .unwrap();
        for (i, row) in case.want.posterior_cov.iter().enumerate() {
            for (j, &want) in row.iter().enumerate() {
                let what = format!("{} cov[{i},{j}]", case.name);
                assert_rel(&what, cov[(i, j)], want, 1e-8);
                assert_rel(&format!("{what} (cross)"), cross[(i, j)], want, 1e-8);
            }
        }
        let h = gaussian_entropy(cov.as_ref()).unwrap();
        assert_rel(
            &format!("{} entropy", case.name),
            h,
            case.entropy_test_set,
            1e-6,
        );
    }
}

#[test]
fn log_marginal_likelihood_and_gradient_match_sklearn() {
    for case in load().cases {
        let gp = gp_for(&case);
        assert_rel(
            &format!("{} lml", case.name),
            gp.log_marginal_likelihood(),
            case.want.log_marginal_likelihood,
            1e-6,
        );
        let g = gp.log_marginal_likelihood_gradient();
        assert_rel(
            &format!("{} dlml/dlog s", case.name),
            g.log_outputscale,
            case.lml_grad.log_outputscale,
            1e-6,
        );
        for (d, &want) in case.lml_grad.log_lengthscales.iter().enumerate() {
            assert_rel(
                &format!("{} dlml/dlog l[{d}]", case.name),
                g.log_lengthscales[d],
                want,
                1e-6,
            );
        }
        assert_eq!(g.log_nugget, 0.0);
    }
}

#[test]
fn fit_reaches_sklearns_optimum() {
    for case in load().cases {
        let Some(fit) = &case.fit else { continue };
        let opts = FitOptions {
            fix_nugget: Some(0.0),
            ..FitOptions::default()
        };
        let x = rows(&case.points.train_x);
        let res = fit_hyperparameters(
            x.as_ref(),
            &case.points.train_y,
            &case.points.noise_var,
            MeanSpec::Fixed(0.0),
            &opts,
        )
        .unwrap_or_else(|e| panic!("{}: {e}", case.name));
        assert!(
            res.log_marginal_likelihood >= fit.log_marginal_likelihood - 1e-3,
            "{}: fitted lml {} < sklearn {} - 1e-3 ({:?})",
            case.name,
            res.log_marginal_likelihood,
            fit.log_marginal_likelihood,
            res.hyperparameters
        );
        assert_eq!(res.hyperparameters.nugget, 0.0);
        // the reported likelihood is the one of the returned hyperparameters
        let gp = ExactGp::new(
            res.hyperparameters.clone(),
            MeanSpec::Fixed(0.0),
            x.as_ref(),
            &case.points.train_y,
            &case.points.noise_var,
        )
        .unwrap();
        assert!((gp.log_marginal_likelihood() - res.log_marginal_likelihood).abs() < 1e-8);
    }
}
