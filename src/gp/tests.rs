//! Cross-cutting tests of the GP engine: incremental paths (append, rank-1 update, what-if)
//! against from-scratch factorisation, error paths, and property tests.

use faer::Mat;
use proptest::prelude::*;

use super::*;

fn hyper(d: usize) -> Hyperparameters {
    Hyperparameters {
        outputscale: 4.0,
        lengthscales: (0..d).map(|k| 1.0 + 0.5 * k as f64).collect(),
        nugget: 0.01,
    }
}

/// Deterministic pseudo-random points in [0, 5)^d (also the multi-task tests').
pub(super) fn points(n: usize, d: usize, seed: u64) -> Mat<f64> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    Mat::from_fn(n, d, |_, _| {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s % 10_000) as f64 / 2000.0
    })
}

fn targets(x: &Mat<f64>) -> Vec<f64> {
    (0..x.nrows())
        .map(|i| (x[(i, 0)]).sin() * 3.0 + x[(i, x.ncols() - 1)] + 10.0)
        .collect()
}

fn noise(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| if i % 3 == 0 { 0.25 } else { 6.25 })
        .collect()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * a.abs().max(b.abs()).max(1.0)
}

fn assert_same_gp(a: &ExactGp, b: &ExactGp, query: &Mat<f64>) {
    let la = a.cholesky_factor();
    let lb = b.cholesky_factor();
    assert_eq!(la.nrows(), lb.nrows());
    for i in 0..la.nrows() {
        for j in 0..la.ncols() {
            assert!(close(la[(i, j)], lb[(i, j)], 1e-9), "L[{i},{j}]");
        }
    }
    assert!(close(a.mean_value(), b.mean_value(), 1e-12));
    let (ma, va) = a.posterior_mean_variance(query.as_ref()).unwrap();
    let (mb, vb) = b.posterior_mean_variance(query.as_ref()).unwrap();
    for j in 0..ma.len() {
        assert!(close(ma[j], mb[j], 1e-9), "mean[{j}] {} {}", ma[j], mb[j]);
        assert!(close(va[j], vb[j], 1e-9), "var[{j}] {} {}", va[j], vb[j]);
    }
    assert!(close(
        a.log_marginal_likelihood(),
        b.log_marginal_likelihood(),
        1e-10
    ));
}

#[test]
fn append_equals_from_scratch_for_both_mean_specs() {
    let x = points(30, 3, 1);
    let y = targets(&x);
    let v = noise(30);
    let q = points(7, 3, 2);
    for mean in [MeanSpec::Data, MeanSpec::Fixed(2.0)] {
        let full = ExactGp::new(hyper(3), mean, x.as_ref(), &y, &v).unwrap();
        // start empty, then batches of 1, 4 and the rest
        let mut inc = ExactGp::new(hyper(3), mean, x.as_ref().subrows(0, 0), &[], &[]).unwrap();
        for (start, len) in [(0, 1), (1, 4), (5, 25)] {
            inc.append_observations(
                x.as_ref().subrows(start, len),
                &y[start..start + len],
                &v[start..start + len],
            )
            .unwrap();
        }
        assert_eq!(inc.len(), 30);
        assert_same_gp(&inc, &full, &q);
        let (gx, gy, gv) = inc.observations();
        assert_eq!((gx.nrows(), gy, gv), (30, &y[..], &v[..]));
    }
}

#[test]
fn update_observation_equals_from_scratch_for_up_and_down_dates() {
    let x = points(20, 2, 3);
    let mut y = targets(&x);
    let mut v = noise(20);
    let q = points(5, 2, 4);
    let mut gp = ExactGp::new(hyper(2), MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    // downdate (variance shrinks), update (grows), value-only change, first and last index
    for (index, value, var) in [
        (4, 1.5, 0.05),
        (0, -3.0, 9.0),
        (19, 12.0, v[19]),
        (7, 0.0, 0.0),
    ] {
        gp.update_observation(index, value, var).unwrap();
        y[index] = value;
        v[index] = var;
        let fresh = ExactGp::new(hyper(2), MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
        assert_same_gp(&gp, &fresh, &q);
    }
    assert!(matches!(
        gp.update_observation(20, 1.0, 1.0),
        Err(GpError::IndexOutOfRange { index: 20, len: 20 })
    ));
    assert!(gp.update_observation(1, f64::NAN, 1.0).is_err());
    assert!(gp.update_observation(1, 1.0, -1.0).is_err());
}

#[test]
fn downdate_that_loses_definiteness_falls_back_to_a_jittered_refactorisation() {
    // two exact duplicates: C is singular once both noises reach 0 with no nugget
    let x = Mat::from_fn(3, 1, |i, _| if i < 2 { 1.0 } else { 3.0 });
    let h = Hyperparameters {
        outputscale: 2.0,
        lengthscales: vec![1.0],
        nugget: 0.0,
    };
    let y = [1.0, 1.2, 3.0];
    let mut gp = ExactGp::new(h.clone(), MeanSpec::Data, x.as_ref(), &y, &[1.0, 1.0, 1.0]).unwrap();
    gp.update_observation(0, 1.0, 0.0).unwrap();
    assert_eq!(gp.jitter(), 0.0);
    gp.update_observation(1, 1.2, 0.0).unwrap();
    assert!(
        gp.jitter() > 0.0,
        "singular C must have been rebuilt with jitter"
    );
    let fresh = ExactGp::new(h, MeanSpec::Data, x.as_ref(), &y, &[0.0, 0.0, 1.0]).unwrap();
    assert_eq!(gp.jitter(), fresh.jitter());
    assert_same_gp(&gp, &fresh, &Mat::from_fn(4, 1, |i, _| i as f64));
}

#[test]
fn what_if_variance_equals_committing_the_observation() {
    let x = points(25, 2, 5);
    let y = targets(&x);
    let v = noise(25);
    let gp = ExactGp::new(hyper(2), MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    let cands = points(9, 2, 6);
    let x_new = [1.3, 2.7];
    let what_if = gp.what_if_variance(cands.as_ref(), &x_new, 0.5).unwrap();
    let mut committed = gp.clone();
    committed
        .append_observations(Mat::from_fn(1, 2, |_, j| x_new[j]).as_ref(), &[0.0], &[0.5])
        .unwrap();
    let (_, want) = committed.posterior_mean_variance(cands.as_ref()).unwrap();
    for j in 0..9 {
        assert!(
            close(what_if[j], want[j], 1e-9),
            "{j}: {} {}",
            what_if[j],
            want[j]
        );
    }
    // the GP itself is untouched
    assert_eq!(gp.len(), 25);
}

#[test]
fn conditional_variance_chain_equals_appending_each_observation() {
    let x = points(15, 3, 7);
    let y = targets(&x);
    let v = noise(15);
    let gp = ExactGp::new(hyper(3), MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    let cands = points(12, 3, 8);
    let mut cv = ConditionalCovariance::new(&gp, cands.as_ref(), 0).unwrap();
    let mut reference = gp.clone();
    // two candidates (one repeated: a second reading of the same plot) and one free point
    let steps: [(Option<usize>, [f64; 3], f64); 4] = [
        (Some(3), [0.0; 3], 0.25),
        (None, [2.0, 1.0, 4.0], 6.25),
        (Some(3), [0.0; 3], 6.25),
        (Some(10), [0.0; 3], 0.25),
    ];
    for (cand, point, nv) in steps {
        let row: Vec<f64> = match cand {
            Some(j) => (0..3).map(|k| cands[(j, k)]).collect(),
            None => point.to_vec(),
        };
        let preview = match cand {
            Some(j) => cv.what_if_candidate(j, nv).unwrap(),
            None => cv.what_if(&row, nv).unwrap(),
        };
        match cand {
            Some(j) => cv.condition_on_candidate(j, nv).unwrap(),
            None => cv.condition(&row, nv).unwrap(),
        }
        assert_eq!(preview, cv.variances());
        reference
            .append_observations(Mat::from_fn(1, 3, |_, k| row[k]).as_ref(), &[0.0], &[nv])
            .unwrap();
        let (_, want) = reference.posterior_mean_variance(cands.as_ref()).unwrap();
        for (j, (got, want)) in cv.variances().iter().zip(&want).enumerate() {
            assert!(close(*got, *want, 1e-9), "candidate {j}");
        }
    }
    assert_eq!(cv.conditioned(), 4);
}

#[test]
fn large_query_sets_are_processed_in_blocks_with_identical_results() {
    let x = points(12, 2, 14);
    let gp = ExactGp::new(
        hyper(2),
        MeanSpec::Data,
        x.as_ref(),
        &targets(&x),
        &noise(12),
    )
    .unwrap();
    let q = points(1100, 2, 15);
    let (mean, var) = gp.posterior_mean_variance(q.as_ref()).unwrap();
    assert_eq!((mean.len(), var.len()), (1100, 1100));
    for start in (0..1100).step_by(100) {
        let (m, v) = gp
            .posterior_mean_variance(q.as_ref().subrows(start, 100))
            .unwrap();
        for j in 0..100 {
            assert!(close(mean[start + j], m[j], 1e-12));
            assert!(close(var[start + j], v[j], 1e-12));
        }
    }
    let cov = gp
        .posterior_covariance(q.as_ref().subrows(1000, 100))
        .unwrap();
    for j in 0..100 {
        assert!(close(cov[(j, j)], var[1000 + j], 1e-9));
    }
}

#[test]
fn empty_gp_is_the_prior() {
    let x = points(0, 2, 0);
    let gp = ExactGp::new(hyper(2), MeanSpec::Data, x.as_ref(), &[], &[]).unwrap();
    assert!(gp.is_empty());
    let q = points(3, 2, 9);
    let (m, v) = gp.posterior_mean_variance(q.as_ref()).unwrap();
    assert_eq!(m, vec![0.0; 3]);
    assert_eq!(v, vec![4.0; 3]);
    let fixed = ExactGp::new(hyper(2), MeanSpec::Fixed(7.0), x.as_ref(), &[], &[]).unwrap();
    assert_eq!(
        fixed.posterior_mean_variance(q.as_ref()).unwrap().0,
        vec![7.0; 3]
    );
    assert_eq!(fixed.log_marginal_likelihood(), 0.0);
}

#[test]
fn nan_inputs_are_errors_not_panics() {
    let mut x = points(5, 2, 10);
    let y = targets(&x);
    let v = noise(5);
    let mut bad_y = y.clone();
    bad_y[2] = f64::NAN;
    assert!(matches!(
        ExactGp::new(hyper(2), MeanSpec::Data, x.as_ref(), &bad_y, &v),
        Err(GpError::NonFinite { .. })
    ));
    let mut bad_v = v.clone();
    bad_v[0] = f64::INFINITY;
    assert!(ExactGp::new(hyper(2), MeanSpec::Data, x.as_ref(), &y, &bad_v).is_err());
    let mut bad_h = hyper(2);
    bad_h.lengthscales[1] = f64::NAN;
    assert!(matches!(
        ExactGp::new(bad_h, MeanSpec::Data, x.as_ref(), &y, &v),
        Err(GpError::InvalidHyperparameter { .. })
    ));
    assert!(matches!(
        ExactGp::new(hyper(3), MeanSpec::Data, x.as_ref(), &y, &v),
        Err(GpError::Dimension { .. })
    ));
    let mut gp = ExactGp::new(hyper(2), MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    let mut q = points(2, 2, 11);
    q[(1, 0)] = f64::NAN;
    assert!(gp.posterior_mean_variance(q.as_ref()).is_err());
    assert!(gp.posterior_covariance(q.as_ref()).is_err());
    assert!(
        gp.what_if_variance(points(2, 2, 1).as_ref(), &[f64::NAN, 0.0], 1.0)
            .is_err()
    );
    x[(0, 0)] = f64::NEG_INFINITY;
    assert!(
        gp.append_observations(x.as_ref().subrows(0, 1), &[1.0], &[1.0])
            .is_err()
    );
    assert_eq!(gp.len(), 5, "a rejected append leaves the GP unchanged");
    assert!(matches!(
        fit_hyperparameters(x.as_ref(), &y, &v, MeanSpec::Data, &FitOptions::default()),
        Err(GpError::NonFinite { .. })
    ));
}

#[test]
fn non_pd_covariance_is_an_error_not_a_panic() {
    // an indefinite "covariance" fails even after the whole jitter ladder
    let bad = Mat::from_fn(3, 3, |i, j| if i == j { 1.0 } else { -0.9 });
    assert!(matches!(
        gaussian_entropy(bad.as_ref()),
        Err(GpError::NotPositiveDefinite { .. })
    ));
    // exact duplicates without noise are rescued by the jitter, which is reported
    let x = Mat::from_fn(4, 1, |i, _| (i / 2) as f64);
    let h = Hyperparameters {
        outputscale: 1.0,
        lengthscales: vec![1.0],
        nugget: 0.0,
    };
    let gp = ExactGp::new(
        h.clone(),
        MeanSpec::Data,
        x.as_ref(),
        &[1.0, 1.0, 2.0, 2.0],
        &[0.0; 4],
    )
    .unwrap();
    assert!(gp.jitter() > 0.0);
    // a negative nugget is refused up front
    let neg = Hyperparameters { nugget: -1.0, ..h };
    assert!(ExactGp::new(neg, MeanSpec::Data, x.as_ref(), &[1.0; 4], &[0.0; 4]).is_err());
    // IncrementalCholesky on a non-PD sequence
    let mut inc = IncrementalCholesky::with_capacity(2);
    inc.push(&[], 1.0).unwrap();
    assert!(matches!(
        inc.push(&[2.0], 1.0),
        Err(GpError::NotPositiveDefinite { .. })
    ));
}

#[test]
fn fit_learns_a_nugget_and_improves_the_likelihood() {
    let x = points(40, 2, 12);
    let y = targets(&x);
    let v = vec![0.1; 40];
    let start = ExactGp::new(hyper(2), MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    let res =
        fit_hyperparameters(x.as_ref(), &y, &v, MeanSpec::Data, &FitOptions::default()).unwrap();
    assert!(res.log_marginal_likelihood > start.log_marginal_likelihood());
    assert!(res.hyperparameters.nugget > 0.0);
    assert!(res.iterations > 0);
    // deterministic for a seed
    let again =
        fit_hyperparameters(x.as_ref(), &y, &v, MeanSpec::Data, &FitOptions::default()).unwrap();
    assert_eq!(res, again);
    let refit = start
        .with_hyperparameters(res.hyperparameters.clone())
        .unwrap();
    assert!(close(
        refit.log_marginal_likelihood(),
        res.log_marginal_likelihood,
        1e-9
    ));
}

#[test]
fn lml_gradient_matches_finite_differences_including_nugget() {
    let x = points(18, 2, 13);
    let y = targets(&x);
    let v = noise(18);
    let h = Hyperparameters {
        outputscale: 3.0,
        lengthscales: vec![1.2, 0.8],
        nugget: 0.3,
    };
    let gp = ExactGp::new(h.clone(), MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    let g = gp.log_marginal_likelihood_gradient();
    let lml_at = |h: Hyperparameters| {
        ExactGp::new(h, MeanSpec::Data, x.as_ref(), &y, &v)
            .unwrap()
            .log_marginal_likelihood()
    };
    let eps: f64 = 1e-5;
    let fd = |f: &dyn Fn(f64) -> Hyperparameters| {
        (lml_at(f(eps.exp())) - lml_at(f((-eps).exp()))) / (2.0 * eps)
    };
    let gs = fd(&|m| Hyperparameters {
        outputscale: h.outputscale * m,
        ..h.clone()
    });
    let gn = fd(&|m| Hyperparameters {
        nugget: h.nugget * m,
        ..h.clone()
    });
    let gl1 = fd(&|m| {
        let mut hh = h.clone();
        hh.lengthscales[1] *= m;
        hh
    });
    assert!(
        close(g.log_outputscale, gs, 1e-6),
        "{} {gs}",
        g.log_outputscale
    );
    assert!(close(g.log_nugget, gn, 1e-6), "{} {gn}", g.log_nugget);
    assert!(close(g.log_lengthscales[1], gl1, 1e-6));
}

#[test]
fn mean_spec_serde_is_number_or_data() {
    assert_eq!(serde_json::to_string(&MeanSpec::Data).unwrap(), "\"data\"");
    assert_eq!(serde_json::to_string(&MeanSpec::Fixed(1.5)).unwrap(), "1.5");
    assert_eq!(
        serde_json::from_str::<MeanSpec>("2").unwrap(),
        MeanSpec::Fixed(2.0)
    );
    assert_eq!(
        serde_json::from_str::<MeanSpec>("\"data\"").unwrap(),
        MeanSpec::Data
    );
    assert!(serde_json::from_str::<MeanSpec>("\"mean\"").is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(32))]

    #[test]
    fn incremental_factor_equals_full(n in 1usize..25, k in 1usize..6, seed in 0u64..1000) {
        let x = points(n + k, 2, seed);
        let y = targets(&x);
        let v = noise(n + k);
        let full = ExactGp::new(hyper(2), MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
        let mut inc = ExactGp::new(
            hyper(2), MeanSpec::Data, x.as_ref().subrows(0, n), &y[..n], &v[..n],
        ).unwrap();
        inc.append_observations(x.as_ref().subrows(n, k), &y[n..], &v[n..]).unwrap();
        let (lf, li) = (full.cholesky_factor(), inc.cholesky_factor());
        for i in 0..n + k {
            for j in 0..=i {
                prop_assert!(close(lf[(i, j)], li[(i, j)], 1e-9));
            }
        }
        // and the packed IncrementalCholesky of C agrees with both
        let mut c = hyper(2).kernel().matrix(x.as_ref(), x.as_ref());
        for i in 0..n + k {
            c[(i, i)] += v[i] + 0.01;
        }
        let mut packed = IncrementalCholesky::with_capacity(n + k);
        for i in 0..n + k {
            let cross: Vec<f64> = (0..i).map(|j| c[(i, j)]).collect();
            packed.push(&cross, c[(i, i)]).unwrap();
        }
        let lp = packed.to_mat();
        for i in 0..n + k {
            for j in 0..=i {
                prop_assert!(close(lf[(i, j)], lp[(i, j)], 1e-9));
            }
        }
    }

    #[test]
    fn posterior_variance_never_increases_when_observing(
        n in 0usize..20, seed in 0u64..1000, nv in 0.0f64..10.0,
    ) {
        let x = points(n + 1, 3, seed);
        let y = targets(&x);
        let v = noise(n + 1);
        let q = points(10, 3, seed + 1);
        let mut gp = ExactGp::new(
            hyper(3), MeanSpec::Data, x.as_ref().subrows(0, n), &y[..n], &v[..n],
        ).unwrap();
        let (_, before) = gp.posterior_mean_variance(q.as_ref()).unwrap();
        gp.append_observations(x.as_ref().subrows(n, 1), &y[n..], &[nv]).unwrap();
        let (_, after) = gp.posterior_mean_variance(q.as_ref()).unwrap();
        for j in 0..10 {
            prop_assert!(after[j] <= before[j] + 1e-9 * before[j].max(1.0));
            prop_assert!(after[j] >= 0.0);
        }
    }
}

#[test]
fn conditional_covariance_entries_equal_the_posterior_with_the_hypotheticals_appended() {
    let x = points(10, 2, 21);
    let v = noise(10);
    let gp = ExactGp::new(hyper(2), MeanSpec::Data, x.as_ref(), &targets(&x), &v).unwrap();
    let cands = points(6, 2, 22);
    let extra = points(3, 2, 23);
    // no room reserved: the rows are re-laid out as hypotheticals arrive
    let mut cov = ConditionalCovariance::new(&gp, cands.as_ref(), 0).unwrap();
    cov.condition_on_points(extra.as_ref(), 0.3).unwrap();
    cov.condition_on_candidate(4, 0.7).unwrap();
    assert_eq!(cov.conditioned(), 4);
    let mut reference = gp.clone();
    let added = Mat::from_fn(
        4,
        2,
        |i, k| {
            if i < 3 { extra[(i, k)] } else { cands[(4, k)] }
        },
    );
    reference
        .append_observations(added.as_ref(), &[0.0; 4], &[0.3, 0.3, 0.3, 0.7])
        .unwrap();
    let want = reference.posterior_covariance(cands.as_ref()).unwrap();
    for i in 0..6 {
        assert!(close(cov.variance(i), want[(i, i)], 1e-9), "variance {i}");
        for j in 0..6 {
            if i != j {
                assert!(close(cov.entry(i, j), want[(i, j)], 1e-9), "entry {i} {j}");
            }
        }
    }
    assert!(cov.condition_on_candidate(6, 0.1).is_err());
    assert_eq!(cov.conditioned(), 4);
}

#[test]
fn conditional_covariance_of_a_large_set_equals_that_of_its_parts_exactly() {
    let x = points(40, 2, 31);
    let gp = ExactGp::new(
        hyper(2),
        MeanSpec::Data,
        x.as_ref(),
        &targets(&x),
        &noise(40),
    )
    .unwrap();
    let cands = points(700, 2, 32);
    let extra = points(2, 2, 33);
    // 700 candidates are whitened in blocks, 300 in one solve: the same numbers
    let mut whole = ConditionalCovariance::new(&gp, cands.as_ref(), 2).unwrap();
    let mut part = ConditionalCovariance::new(&gp, cands.as_ref().subrows(200, 300), 2).unwrap();
    whole.condition_on_points(extra.as_ref(), 0.2).unwrap();
    part.condition_on_points(extra.as_ref(), 0.2).unwrap();
    assert_eq!(&whole.variances()[200..500], part.variances());
    assert_eq!(
        whole.entry(210, 420).to_bits(),
        part.entry(10, 220).to_bits()
    );
}
