//! The GP engine against golden vectors from independent implementations, kept in
//! `tests/golden/` with the scripts that made them (tests/golden/README.md): the exact GP
//! against scikit-learn (`single.rs`), the multi-task GP against GPyTorch (`multitask.rs`).
//! One test binary; the shared reading and comparing is here.

use faer::Mat;
use serde::Deserialize;
use serde::de::DeserializeOwned;

mod multitask;
mod single;

/// A golden file: its cases.
#[derive(Deserialize)]
struct Golden<C> {
    cases: Vec<C>,
}

/// A Matern 3/2 ARD kernel's parameters as the generators write them.
#[derive(Deserialize)]
struct KernelSpec {
    outputscale: f64,
    lengthscales: Vec<f64>,
}

/// A case's training data and test points (the multi-task cases add each point's trait).
#[derive(Deserialize)]
struct Points {
    train_x: Vec<Vec<f64>>,
    train_y: Vec<f64>,
    noise_var: Vec<f64>,
    test_x: Vec<Vec<f64>>,
}

/// What the independent implementation computed: the kernel between training and test points,
/// the posterior at the test points, the log marginal likelihood.
#[derive(Deserialize)]
struct Expected {
    kernel_train_test: Vec<Vec<f64>>,
    posterior_mean: Vec<f64>,
    posterior_var: Vec<f64>,
    posterior_cov: Vec<Vec<f64>>,
    log_marginal_likelihood: f64,
}

/// Reads and parses `tests/golden/<name>` (the files are required, not optional).
fn golden<T: DeserializeOwned>(name: &str) -> T {
    let path = format!("{}/tests/golden/{name}", env!("CARGO_MANIFEST_DIR"));
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("golden vectors missing at {path} ({e}); they are required"));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name} does not parse: {e}"))
}

/// Row-major nested vectors as a matrix (one row per point).
fn rows(v: &[Vec<f64>]) -> Mat<f64> {
    Mat::from_fn(v.len(), v[0].len(), |i, j| v[i][j])
}

/// |got - want| <= tol x |want| (plain relative error; an exact 0 must be met to `tol`).
fn assert_rel(what: &str, got: f64, want: f64, tol: f64) {
    let err = if want == 0.0 {
        got.abs()
    } else {
        (got - want).abs() / want.abs()
    };
    assert!(
        err <= tol,
        "{what}: got {got}, want {want} (relative error {err:e} > {tol:e})"
    );
}
