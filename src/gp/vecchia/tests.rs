//! The Vecchia GP against the exact GP: equal when every earlier observation is a neighbour
//! (and every tile's set holds every observation), close with realistic conditioning sets, its gradient against finite differences, its fit
//! against the exact fit, and bounded work.

use std::time::{Duration, Instant};

use faer::Mat;

use super::*;
use crate::gp::tests::points;
use crate::gp::{ExactGp, FitOptions, FitResult, fit_hyperparameters};
use crate::work::Interrupted;

fn hyper(d: usize) -> Hyperparameters {
    Hyperparameters {
        outputscale: 3.0,
        lengthscales: (0..d).map(|k| 1.2 + 0.4 * k as f64).collect(),
        nugget: 0.05,
    }
}

/// A smooth target of the first two features plus a small effect of the last, and alternating
/// precise and noisy readings.
fn data(x: &Mat<f64>) -> (Vec<f64>, Vec<f64>) {
    let d = x.ncols();
    let y = (0..x.nrows())
        .map(|i| 2.0 * (0.9 * x[(i, 0)]).sin() + (0.6 * x[(i, 1 % d)]).cos() + 0.3 * x[(i, d - 1)])
        .collect();
    let v = (0..x.nrows())
        .map(|i| if i % 3 == 0 { 0.02 } else { 0.2 })
        .collect();
    (y, v)
}

/// A Vecchia GP without a deadline.
fn vecchia(
    h: Hyperparameters,
    options: VecchiaOptions,
    mean: MeanSpec,
    x: faer::MatRef<'_, f64>,
    y: &[f64],
    v: &[f64],
) -> Result<VecchiaGp, GpError> {
    VecchiaGp::new(h, options, mean, x, y, v, &WorkBudget::unlimited())
}

/// A Vecchia fit without a deadline.
fn fit(
    x: faer::MatRef<'_, f64>,
    y: &[f64],
    v: &[f64],
    mean: MeanSpec,
    opts: &FitOptions,
    options: &VecchiaOptions,
) -> Result<FitResult, GpError> {
    fit_vecchia(x, y, v, mean, opts, options, &WorkBudget::unlimited())
}

/// Every observation in every conditioning set; small prediction tiles (several per query set).
fn all_neighbours(n: usize) -> VecchiaOptions {
    VecchiaOptions {
        neighbours: n,
        prediction_neighbours: n,
        seed: 7,
        tile_queries: 4,
        tile_neighbours: n,
    }
}

fn rel_close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-300)
}

#[test]
fn vecchia_with_every_neighbour_equals_the_exact_gp() {
    let (n, d) = (45, 3);
    let x = points(n, d, 11);
    let (y, v) = data(&x);
    let query = points(20, d, 12);
    for mean in [MeanSpec::Data, MeanSpec::Fixed(0.5)] {
        let exact = ExactGp::new(hyper(d), mean, x.as_ref(), &y, &v).unwrap();
        assert_eq!(exact.jitter(), 0.0);
        let approx = vecchia(hyper(d), all_neighbours(n), mean, x.as_ref(), &y, &v).unwrap();
        let (le, la) = (
            exact.log_marginal_likelihood(),
            approx.log_marginal_likelihood(),
        );
        assert!(rel_close(le, la, 1e-8), "LML exact {le} vecchia {la}");
        let ge = exact.log_marginal_likelihood_gradient();
        let ga = approx.log_marginal_likelihood_gradient().unwrap();
        let flat = |g: &LmlGradient| {
            let mut v = vec![g.log_outputscale, g.log_nugget];
            v.extend(&g.log_lengthscales);
            v
        };
        for (k, (a, b)) in flat(&ge).into_iter().zip(flat(&ga)).enumerate() {
            assert!(
                rel_close(a, b, 1e-8),
                "gradient entry {k}: exact {a} vecchia {b}"
            );
        }
        let (me, ve) = exact.posterior_mean_variance(query.as_ref()).unwrap();
        let (ma, va) = approx
            .posterior_mean_variance(query.as_ref(), &WorkBudget::unlimited())
            .unwrap();
        for j in 0..me.len() {
            assert!(
                rel_close(me[j], ma[j], 1e-8),
                "mean[{j}] {} {}",
                me[j],
                ma[j]
            );
            assert!(
                rel_close(ve[j], va[j], 1e-8),
                "var[{j}] {} {}",
                ve[j],
                va[j]
            );
        }
        // tiles whose means condition on every observation but whose variances condition on
        // the queries' own 3 nearest: exact means, larger variances
        let few = VecchiaOptions {
            prediction_neighbours: 3,
            ..all_neighbours(n)
        };
        let approx = vecchia(hyper(d), few, mean, x.as_ref(), &y, &v).unwrap();
        let (mf, vf) = approx
            .posterior_mean_variance(query.as_ref(), &WorkBudget::unlimited())
            .unwrap();
        for j in 0..me.len() {
            assert!(
                rel_close(me[j], mf[j], 1e-8),
                "mean[{j}] {} {}",
                me[j],
                mf[j]
            );
            assert!(
                vf[j] >= ve[j] * (1.0 - 1e-9),
                "var[{j}] {} {}",
                ve[j],
                vf[j]
            );
        }
        assert!(vf.iter().zip(&ve).any(|(a, e)| a > &(e * 1.01)));
    }
}

#[test]
fn vecchia_gradient_matches_central_differences() {
    let (n, d) = (150, 3);
    let x = points(n, d, 21);
    let (y, v) = data(&x);
    let mean = y.iter().sum::<f64>() / n as f64;
    let residual: Vec<f64> = y.iter().map(|t| t - mean).collect();
    let base = hyper(d);
    // the conditioning sets stay those of the base lengthscales (a fit stage's), so the
    // likelihood is smooth in every parameter
    let base_scaled = base.kernel().scaled_rows(x.as_ref());
    let order = maxmin_order(&base_scaled, d, 3, &WorkBudget::unlimited()).unwrap();
    let sets = NeighbourSets::new(&base_scaled, d, order, 8, &WorkBudget::unlimited()).unwrap();
    let at = |theta: &[f64], want_gradient: bool| {
        let h = Hyperparameters {
            outputscale: theta[0].exp(),
            lengthscales: theta[2..].iter().map(|t| t.exp()).collect(),
            nugget: theta[1].exp(),
        };
        let kernel = h.kernel();
        let inputs = Inputs {
            kernel: &kernel,
            x_scaled: &kernel.scaled_rows(x.as_ref()),
            residual: &residual,
            noise_var: &v,
            nugget: h.nugget,
            sets: &sets,
        };
        log_likelihood(&inputs, want_gradient, &WorkBudget::unlimited()).unwrap()
    };
    let mut theta = vec![base.outputscale.ln(), base.nugget.ln()];
    theta.extend(base.lengthscales.iter().map(|l| l.ln()));
    let g = at(&theta, true).1.unwrap();
    let mut analytic = vec![g.log_outputscale, g.log_nugget];
    analytic.extend(&g.log_lengthscales);
    let h = 1e-5;
    for k in 0..theta.len() {
        let (mut up, mut down) = (theta.clone(), theta.clone());
        up[k] += h;
        down[k] -= h;
        let numeric = (at(&up, false).0 - at(&down, false).0) / (2.0 * h);
        assert!(
            (numeric - analytic[k]).abs() <= 1e-5 * numeric.abs().max(1.0),
            "entry {k}: analytic {} numeric {numeric}",
            analytic[k]
        );
    }
}

/// A 30 x 30 grid of plots with a covariate; readings on two thirds of them.
fn smooth_field() -> (Mat<f64>, Mat<f64>, Vec<f64>, Vec<f64>) {
    let plots = Mat::from_fn(900, 3, |i, k| match k {
        0 => (i % 30) as f64,
        1 => (i / 30) as f64,
        _ => 0.5 + 0.4 * (0.3 * (i % 30) as f64).sin() * (0.2 * (i / 30) as f64).cos(),
    });
    let read: Vec<usize> = (0..900).filter(|i| i % 3 != 1).collect();
    let x = Mat::from_fn(read.len(), 3, |r, k| plots[(read[r], k)]);
    let y = read
        .iter()
        .enumerate()
        .map(|(r, &i)| {
            let (c, g) = ((i % 30) as f64, (i / 30) as f64);
            let wobble = ((r * 7919) % 101) as f64 / 101.0 - 0.5;
            100.0 + 6.0 * (0.25 * c).sin() + 4.0 * (0.2 * g).cos() + 5.0 * x[(r, 2)] + wobble
        })
        .collect();
    let v = (0..read.len())
        .map(|r| if r % 4 == 0 { 0.05 } else { 0.3 })
        .collect();
    (plots, x, y, v)
}

/// The plots of [`smooth_field`] and the exact and Vecchia GPs on its readings under smooth
/// hyperparameters.
fn smooth_field_gps(options: VecchiaOptions) -> (Mat<f64>, ExactGp, VecchiaGp) {
    let (plots, x, y, v) = smooth_field();
    let h = Hyperparameters {
        outputscale: 30.0,
        lengthscales: vec![4.0, 5.0, 0.6],
        nugget: 0.05,
    };
    let exact = ExactGp::new(h.clone(), MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    let approx = vecchia(h, options, MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    (plots, exact, approx)
}

/// Mean |exact - approx| of the posterior means, the worst gap, and the mean |exact - m|.
fn mean_gaps(exact: &[f64], approx: &[f64], m: f64) -> (f64, f64, f64) {
    let n = exact.len() as f64;
    let gaps = || exact.iter().zip(approx).map(|(a, b)| (a - b).abs());
    let spread = exact.iter().map(|a| (a - m).abs()).sum::<f64>() / n;
    (gaps().sum::<f64>() / n, gaps().fold(0.0, f64::max), spread)
}

#[test]
fn vecchia_posterior_with_realistic_neighbours_stays_close_to_exact() {
    let (plots, exact, approx) = smooth_field_gps(VecchiaOptions::default());
    let (me, ve) = exact.posterior_mean_variance(plots.as_ref()).unwrap();
    let (ma, va) = approx
        .posterior_mean_variance(plots.as_ref(), &WorkBudget::unlimited())
        .unwrap();
    let (mean_gap, worst, spread) = mean_gaps(&me, &ma, exact.mean_value());
    assert!(
        mean_gap < 0.002 * spread && worst < 0.01 * spread,
        "mean |exact - vecchia| {mean_gap}, worst {worst}, mean |exact - m| {spread}"
    );
    // tiles sharing 256 observations beat each query's own 30 alone (tiles of one query)
    let (_, _, alone) = smooth_field_gps(VecchiaOptions {
        tile_queries: 1,
        tile_neighbours: 1,
        ..VecchiaOptions::default()
    });
    let (mo, _) = alone
        .posterior_mean_variance(plots.as_ref(), &WorkBudget::unlimited())
        .unwrap();
    let (alone_gap, _, _) = mean_gaps(&me, &mo, exact.mean_value());
    assert!(
        mean_gap < 0.5 * alone_gap,
        "tiled {mean_gap}, 30 neighbours alone {alone_gap}"
    );
    // the approximation conditions on less, so its variance is no smaller (up to round-off)
    // and close to the exact one
    let var_gap =
        ve.iter().zip(&va).map(|(a, b)| (a - b).abs()).sum::<f64>() / ve.iter().sum::<f64>();
    assert!(var_gap < 0.01, "relative variance gap {var_gap}");
    assert!(ve.iter().zip(&va).all(|(e, a)| *a >= e - 1e-9 * e.max(1.0)));
    // the likelihoods agree to a fraction of a percent
    let (le, la) = (
        exact.log_marginal_likelihood(),
        approx.log_marginal_likelihood(),
    );
    assert!(
        (le - la).abs() < 0.01 * le.abs(),
        "LML exact {le} vecchia {la}"
    );
}

#[test]
fn vecchia_fit_with_every_neighbour_reaches_the_exact_optimum() {
    let (n, d) = (40, 2);
    let x = points(n, d, 31);
    let (y, v) = data(&x);
    let opts = FitOptions {
        restarts: 2,
        ..FitOptions::default()
    };
    let exact = fit_hyperparameters(x.as_ref(), &y, &v, MeanSpec::Data, &opts).unwrap();
    let approx = fit(
        x.as_ref(),
        &y,
        &v,
        MeanSpec::Data,
        &opts,
        &all_neighbours(n),
    )
    .unwrap();
    assert!(
        (exact.log_marginal_likelihood - approx.log_marginal_likelihood).abs() < 1e-6,
        "exact {} vecchia {}",
        exact.log_marginal_likelihood,
        approx.log_marginal_likelihood
    );
    // its reported likelihood is the model's at the fitted hyperparameters
    let gp = vecchia(
        approx.hyperparameters.clone(),
        all_neighbours(n),
        MeanSpec::Data,
        x.as_ref(),
        &y,
        &v,
    )
    .unwrap();
    assert!(rel_close(
        gp.log_marginal_likelihood(),
        approx.log_marginal_likelihood,
        1e-10
    ));
}

#[test]
fn vecchia_fit_with_few_neighbours_improves_its_likelihood() {
    let (_, x, y, v) = smooth_field();
    let options = VecchiaOptions::default();
    let opts = FitOptions {
        restarts: 1,
        max_iterations: 60,
        ..FitOptions::default()
    };
    let fit = fit(x.as_ref(), &y, &v, MeanSpec::Data, &opts, &options).unwrap();
    let h = &fit.hyperparameters;
    assert!(h.validate(3).is_ok());
    // the smooth field: lengthscales of several plots along both grid axes
    assert!(h.lengthscales[0] > 1.5 && h.lengthscales[1] > 1.5, "{h:?}");
    let start = Hyperparameters {
        outputscale: 1.0,
        lengthscales: vec![1.0; 3],
        nugget: 1.0,
    };
    let at_start = vecchia(start, options, MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    assert!(fit.log_marginal_likelihood > at_start.log_marginal_likelihood());
}

#[test]
fn vecchia_work_stops_at_the_deadline() {
    let (n, d) = (4000, 3);
    let x = points(n, d, 41);
    let (y, v) = data(&x);
    let options = VecchiaOptions::default();
    let past = WorkBudget::until(Instant::now());
    let interrupted = |r: GpError| matches!(r, GpError::Interrupted(Interrupted::DeadlineExceeded));
    let opts = FitOptions::default();
    let fit_until = |budget: &WorkBudget| {
        fit_vecchia(x.as_ref(), &y, &v, MeanSpec::Data, &opts, &options, budget)
    };
    assert!(interrupted(fit_until(&past).unwrap_err()));
    let built = VecchiaGp::new(hyper(d), options, MeanSpec::Data, x.as_ref(), &y, &v, &past);
    assert!(interrupted(built.unwrap_err()));
    // a deadline that passes in the middle of a fit stops it soon after
    let started = Instant::now();
    let soon = WorkBudget::within(Duration::from_millis(50));
    assert!(interrupted(fit_until(&soon).unwrap_err()));
    assert!(started.elapsed() < Duration::from_secs(10));
    let gp = vecchia(hyper(d), options, MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    let query = points(3000, d, 42);
    let predicted = gp.posterior_mean_variance(query.as_ref(), &past);
    assert!(interrupted(predicted.unwrap_err()));
    let cancelled = WorkBudget::unlimited();
    cancelled.cancel();
    let predicted = gp.posterior_mean_variance(query.as_ref(), &cancelled);
    assert!(matches!(
        predicted.unwrap_err(),
        GpError::Interrupted(Interrupted::Cancelled)
    ));
    // a deadline that passes in the middle of a prediction (hundreds of tiles) stops it
    let many = points(20_000, d, 43);
    let started = Instant::now();
    let soon = WorkBudget::within(Duration::from_millis(20));
    let predicted = gp.posterior_mean_variance(many.as_ref(), &soon);
    assert!(interrupted(predicted.unwrap_err()));
    assert!(started.elapsed() < Duration::from_secs(10));
}

#[test]
fn vecchia_rejects_bad_options_and_inputs() {
    let x = points(10, 2, 51);
    let (y, v) = data(&x);
    for (neighbours, prediction_neighbours, tile_queries, tile_neighbours) in [
        (0, 5, 8, 8),
        (5, 0, 8, 8),
        (MAX_NEIGHBOURS + 1, 5, 8, 8),
        (5, 5, 0, 8),
        (5, 5, MAX_TILE_QUERIES + 1, 8),
        (5, 5, 8, 0),
        (5, 5, 8, MAX_NEIGHBOURS + 1),
    ] {
        let options = VecchiaOptions {
            neighbours,
            prediction_neighbours,
            seed: 0,
            tile_queries,
            tile_neighbours,
        };
        let err = vecchia(hyper(2), options, MeanSpec::Data, x.as_ref(), &y, &v);
        assert!(matches!(err, Err(GpError::InvalidHyperparameter { .. })));
    }
    // options stored before the tiles existed read with the default tiles (and keep their sets)
    let stored: VecchiaOptions =
        serde_json::from_str(r#"{"neighbours": 20, "prediction_neighbours": 30, "seed": 0}"#)
            .unwrap();
    let before = VecchiaOptions {
        neighbours: 20,
        ..VecchiaOptions::default()
    };
    assert_eq!(stored, before);
    let options = VecchiaOptions::default();
    let err = vecchia(hyper(3), options, MeanSpec::Data, x.as_ref(), &y, &v);
    assert!(matches!(err, Err(GpError::Dimension { .. })));
    let gp = vecchia(hyper(2), options, MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    let bad = Mat::from_fn(2, 2, |i, _| if i == 1 { f64::NAN } else { 0.0 });
    assert!(matches!(
        gp.posterior_mean_variance(bad.as_ref(), &WorkBudget::unlimited()),
        Err(GpError::NonFinite { .. })
    ));
    // no observations: the prior
    let empty = vecchia(
        hyper(2),
        options,
        MeanSpec::Fixed(1.5),
        x.as_ref().subrows(0, 0),
        &[],
        &[],
    )
    .unwrap();
    let (m, s) = empty
        .posterior_mean_variance(x.as_ref(), &WorkBudget::unlimited())
        .unwrap();
    assert!(m.iter().all(|&v| v == 1.5) && s.iter().all(|&v| v == 3.0));
    assert_eq!(empty.log_marginal_likelihood(), 0.0);
}

#[test]
fn vecchia_conditional_with_every_neighbour_equals_the_exact_one() {
    let (n, d) = (30, 3);
    let x = points(n, d, 61);
    let (y, v) = data(&x);
    let candidates = points(25, d, 62);
    let exact = ExactGp::new(hyper(d), MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    let approx = vecchia(
        hyper(d),
        all_neighbours(n + 5),
        MeanSpec::Data,
        x.as_ref(),
        &y,
        &v,
    )
    .unwrap();
    let mut ce = crate::gp::ConditionalCovariance::new(&exact, candidates.as_ref(), 5).unwrap();
    let mut cv =
        VecchiaConditional::new(&approx, candidates.as_ref(), &WorkBudget::unlimited()).unwrap();
    let same = |a: &[f64], b: &[f64], step: &str| {
        for (j, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                rel_close(*x, *y, 1e-8),
                "{step}: variance[{j}] exact {x} vecchia {y}"
            );
        }
    };
    same(ce.variances(), cv.variances(), "data only");
    let what_if = cv.what_if_candidate(9, 0.3).unwrap();
    same(&ce.what_if_candidate(9, 0.3).unwrap(), &what_if, "what if");
    assert_eq!(cv.conditioned(), 0);
    for (j, noise) in [(3, 0.1), (17, 0.0), (3, 0.5)] {
        ce.condition_on_candidate(j, noise).unwrap();
        let changed = cv.condition_on_candidate(j, noise).unwrap();
        // with every point a neighbour, every candidate changes
        assert_eq!(changed, (0..25).collect::<Vec<_>>());
        same(
            ce.variances(),
            cv.variances(),
            &format!("after candidate {j}"),
        );
    }
    let raw = [1.0, 2.0, 0.5];
    ce.condition(&raw, 0.2).unwrap();
    cv.condition(&raw, 0.2).unwrap();
    same(ce.variances(), cv.variances(), "after a raw point");
    assert_eq!(cv.conditioned(), 4);
}

#[test]
fn vecchia_conditional_is_local_and_close_to_exact() {
    let (plots, exact, approx) = smooth_field_gps(VecchiaOptions::default());
    let mut ce = crate::gp::ConditionalCovariance::new(&exact, plots.as_ref(), 8).unwrap();
    let mut cv =
        VecchiaConditional::new(&approx, plots.as_ref(), &WorkBudget::unlimited()).unwrap();
    for j in [1usize, 31, 454, 898, 610] {
        let before = cv.variances().to_vec();
        let what_if = cv.what_if_candidate(j, 0.1).unwrap();
        ce.condition_on_candidate(j, 0.1).unwrap();
        let changed = cv.condition_on_candidate(j, 0.1).unwrap();
        assert_eq!(what_if, cv.variances(), "what-if of candidate {j}");
        assert!(
            changed.contains(&j) && changed.len() < 100,
            "{} changed",
            changed.len()
        );
        for (c, (a, b)) in before.iter().zip(cv.variances()).enumerate() {
            if changed.contains(&c) {
                assert!(*b <= a + 1e-12, "candidate {c}: {a} -> {b}");
            } else {
                assert_eq!(a, b, "candidate {c} not reached but changed");
            }
        }
    }
    let (ve, va) = (ce.variances(), cv.variances());
    let gap = ve.iter().zip(va).map(|(a, b)| (a - b).abs()).sum::<f64>() / ve.iter().sum::<f64>();
    assert!(gap < 0.05, "relative variance gap {gap}");
}

#[test]
fn nearest_observations_are_the_union_of_each_points_nearest() {
    let (plots, _, gp) = smooth_field_gps(VecchiaOptions::default());
    let budget = WorkBudget::unlimited();
    let x = &gp.x;
    // Every observation is its own nearest: asking for 1 at the observations returns them all.
    let all = gp.nearest_observations(x.as_ref(), 1, &budget).unwrap();
    assert_eq!(all, (0..gp.len()).collect::<Vec<_>>());
    // k at one point: k distinct rows, the k smallest scaled distances.
    let q = plots.as_ref().subrows(3, 1);
    let near = gp.nearest_observations(q, 5, &budget).unwrap();
    assert_eq!(near.len(), 5);
    let dist = |i: usize| -> f64 {
        (0..gp.dim())
            .map(|c| ((q[(0, c)] - x[(i, c)]) / gp.hyperparameters().lengthscales[c]).powi(2))
            .sum()
    };
    let mut order: Vec<usize> = (0..gp.len()).collect();
    order.sort_by(|&a, &b| dist(a).total_cmp(&dist(b)));
    let mut expected = order[..5].to_vec();
    expected.sort_unstable();
    assert_eq!(near, expected);
    // More than there are: every observation; none asked: none.
    assert_eq!(
        gp.nearest_observations(q, 10_000, &budget).unwrap().len(),
        gp.len()
    );
    assert!(gp.nearest_observations(q, 0, &budget).unwrap().is_empty());
}
