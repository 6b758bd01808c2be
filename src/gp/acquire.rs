//! Greedy selections whose objective is a function of the whole field, not of the candidates
//! alone: mutual information between the chosen plots and the rest of the field (Krause, Singh
//! and Guestrin 2008) and the reduction of the field's summed posterior variance. Both work on
//! the dense posterior covariance of every field point given the data (one
//! [`ConditionalCovariance::matrix_within`]), conditioned on each pick by a rank-one update, so
//! a field is limited to [`DENSE_SELECTION_MAX_POINTS`] points.
//!
//! Owns the two objectives' greedy steps; owns no kernel algebra (the covariance is
//! `conditional`'s) and does not know which points are candidates for what reason: the caller
//! passes the eligible points, and every point of the field, eligible or not, counts in the
//! objective the same way (a test plot is just another unmeasured point).

use faer::{Mat, MatRef};

use super::cholesky::{factor_with_jitter, solve_lower_in_place};
use super::conditional::ConditionalCovariance;
use super::{ExactGp, GpError, check_finite_slice, check_noise};
use crate::work::WorkBudget;

/// Largest field (points) a dense selection takes: two m x m matrices of f64 (about 144 MB at
/// this size) and O(m^2) work per pick.
pub const DENSE_SELECTION_MAX_POINTS: usize = 3000;

/// Columns per block of the precision's solve and product (the budget is checked between).
const BLOCK: usize = 256;

/// The objective a dense greedy selection maximises, step by step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DenseObjective {
    /// MI(A) = I(Z_A; Z_{V \ A}) with Z_v = f_v + e_v a reading of point v (noise `noise_var`
    /// plus nugget and jitter) given the data. One step adds the y with the largest
    /// H(Z_y | Z_A) - H(Z_y | Z_{V \ A \ y}), i.e. the largest
    /// Var(Z_y | Z_A) / Var(Z_y | Z_{V \ A \ y}).
    MutualInformation,
    /// VR(A) = sum over every point v of Var(f_v | D) - Var(f_v | D, Z_A). One step adds the y
    /// with the largest sum_v Sigma_A(v, y)^2 / (Sigma_A(y, y) + noise).
    VarianceReduction,
}

/// Greedy selection of `count` of the `eligible` rows of `points` (the whole field: every row
/// counts in the objective) for `objective`; every pick is conditioned on as a reading with
/// noise variance `noise_var` (plus the nugget and the GP's jitter). Ties go to the lowest
/// point index. Returns point indices in selection order.
pub(crate) fn select_dense_within(
    gp: &ExactGp,
    points: MatRef<'_, f64>,
    eligible: &[usize],
    count: usize,
    noise_var: f64,
    objective: DenseObjective,
    budget: &WorkBudget,
) -> Result<Vec<usize>, GpError> {
    gp.check_query("field points", points)?;
    check_noise("hypothetical noise variance", &[noise_var])?;
    budget.check()?;
    let m = points.nrows();
    if m > DENSE_SELECTION_MAX_POINTS {
        return Err(GpError::Dimension {
            what: format!(
                "field points of a dense selection (at most {DENSE_SELECTION_MAX_POINTS})"
            ),
            expected: DENSE_SELECTION_MAX_POINTS,
            got: m,
        });
    }
    if let Some(&bad) = eligible.iter().find(|&&e| e >= m) {
        return Err(GpError::IndexOutOfRange { index: bad, len: m });
    }
    let mut open = vec![false; m];
    for &e in eligible {
        open[e] = true;
    }
    let mut order: Vec<usize> = (0..m).filter(|&i| open[i]).collect();
    order.sort_unstable();
    if count > order.len() {
        return Err(GpError::IndexOutOfRange {
            index: count,
            len: order.len(),
        });
    }
    let cov = ConditionalCovariance::new_within(gp, points, 0, budget)?;
    let noise = cov.observation_noise(noise_var);
    let mut sigma = cov.matrix_within(budget)?;
    drop(cov);
    let mut precision = match objective {
        DenseObjective::MutualInformation => Some(precision_of(&sigma, noise, budget)?),
        DenseObjective::VarianceReduction => None,
    };
    let mut chosen = Vec::with_capacity(count);
    for _ in 0..count {
        budget.check()?;
        let mut best: Option<(usize, f64)> = None;
        for &y in order.iter().filter(|&&y| open[y]) {
            let score = match &precision {
                None => {
                    let col = sigma.col(y);
                    let sumsq: f64 = (0..m).map(|v| col[v] * col[v]).sum();
                    sumsq / (sigma[(y, y)].max(0.0) + noise)
                }
                Some(p) => (sigma[(y, y)].max(0.0) + noise) * p[(y, y)],
            };
            check_finite_slice("selection objective", &[score])?;
            if best.is_none_or(|(_, b)| score > b) {
                best = Some((y, score));
            }
        }
        let (y, _) = best.expect("count <= eligible points");
        let denom = sigma[(y, y)].max(0.0) + noise;
        rank_one_downdate(&mut sigma, y, denom);
        if let Some(p) = precision.as_mut() {
            // Removing y from the rest: the precision of the remaining points is the Schur
            // complement, P - P(:, y) P(y, :) / P(y, y); row and column y become 0.
            let pyy = p[(y, y)];
            rank_one_downdate(p, y, pyy);
        }
        check_finite_slice("selection objective", &[sigma[(y, y)]])?;
        open[y] = false;
        chosen.push(y);
    }
    Ok(chosen)
}

/// `a - a(:, y) a(y, :) / denom` in place (a symmetric).
fn rank_one_downdate(a: &mut Mat<f64>, y: usize, denom: f64) {
    let m = a.nrows();
    let col: Vec<f64> = (0..m).map(|i| a[(i, y)]).collect();
    for j in 0..m {
        let cj = col[j] / denom;
        if cj == 0.0 {
            continue;
        }
        for (i, &ci) in col.iter().enumerate() {
            a[(i, j)] -= ci * cj;
        }
    }
}

/// (sigma + noise I)^-1 through its Cholesky factor.
fn precision_of(sigma: &Mat<f64>, noise: f64, budget: &WorkBudget) -> Result<Mat<f64>, GpError> {
    let m = sigma.nrows();
    let mut k = sigma.clone();
    for i in 0..m {
        k[(i, i)] += noise;
    }
    let (l, _) = factor_with_jitter(k.as_ref(), "field covariance of a dense selection")?;
    // X = L^-1 and P = X^T X, a block of columns at a time with the budget checked between
    // (a column of the solve does not depend on the others).
    let mut x = Mat::<f64>::identity(m, m);
    for start in (0..m).step_by(BLOCK) {
        budget.check()?;
        let cols = BLOCK.min(m - start);
        solve_lower_in_place(l.as_ref(), x.as_mut().subcols_mut(start, cols));
    }
    let mut p = Mat::<f64>::zeros(m, m);
    for start in (0..m).step_by(BLOCK) {
        budget.check()?;
        let cols = BLOCK.min(m - start);
        faer::linalg::matmul::matmul(
            p.as_mut().subcols_mut(start, cols),
            faer::Accum::Replace,
            x.transpose(),
            x.as_ref().subcols(start, cols),
            1.0,
            faer::Par::Seq,
        );
    }
    super::check_finite_mat("field precision", p.as_ref())?;
    Ok(p)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::{Hyperparameters, MeanSpec};

    /// Dense symmetric matrices as rows, for the brute-force objectives below.
    type Dense = Vec<Vec<f64>>;

    /// Inverse by Gauss-Jordan elimination with partial pivoting.
    fn inverse(a: &Dense) -> Dense {
        let n = a.len();
        let mut m: Dense = a
            .iter()
            .enumerate()
            .map(|(i, row)| {
                let mut r = row.clone();
                r.extend((0..n).map(|j| if i == j { 1.0 } else { 0.0 }));
                r
            })
            .collect();
        for c in 0..n {
            let p = (c..n)
                .max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))
                .unwrap();
            m.swap(c, p);
            let d = m[c][c];
            for v in m[c].iter_mut() {
                *v /= d;
            }
            for r in 0..n {
                if r != c {
                    let f = m[r][c];
                    let pivot_row = m[c].clone();
                    for (v, pv) in m[r].iter_mut().zip(&pivot_row) {
                        *v -= f * pv;
                    }
                }
            }
        }
        m.into_iter().map(|r| r[n..].to_vec()).collect()
    }

    /// ln det of an SPD matrix by elimination.
    fn logdet(a: &Dense) -> f64 {
        let n = a.len();
        let mut m = a.clone();
        let mut total = 0.0;
        for c in 0..n {
            total += m[c][c].ln();
            let pivot_row = m[c].clone();
            for row in m.iter_mut().skip(c + 1) {
                let f = row[c] / pivot_row[c];
                for (v, p) in row.iter_mut().zip(&pivot_row).skip(c) {
                    *v -= f * p;
                }
            }
        }
        total
    }

    fn sub(a: &Dense, rows: &[usize], cols: &[usize]) -> Dense {
        rows.iter()
            .map(|&i| cols.iter().map(|&j| a[i][j]).collect())
            .collect()
    }

    /// Sigma_D over `points` computed from the kernel and a dense inverse of the data's
    /// covariance (none of `ConditionalCovariance`'s algebra).
    fn posterior(gp: &ExactGp, points: MatRef<'_, f64>) -> Dense {
        let (x, _, noise) = gp.observations();
        let kern = gp.kernel();
        let nugget = gp.hyperparameters().nugget + gp.jitter();
        let kdd = kern.matrix(x, x);
        let n = x.nrows();
        let c: Dense = (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| kdd[(i, j)] + if i == j { noise[i] + nugget } else { 0.0 })
                    .collect()
            })
            .collect();
        let cinv = inverse(&c);
        let kvd = kern.matrix(points, x);
        let kvv = kern.matrix(points, points);
        let m = points.nrows();
        (0..m)
            .map(|i| {
                (0..m)
                    .map(|j| {
                        let mut v = kvv[(i, j)];
                        for a in 0..n {
                            for b in 0..n {
                                v -= kvd[(i, a)] * cinv[a][b] * kvd[(j, b)];
                            }
                        }
                        v
                    })
                    .collect()
            })
            .collect()
    }

    /// Sigma_D conditioned on readings (noise `noise`) of the points of `set`.
    fn conditioned(sigma: &Dense, set: &[usize], noise: f64) -> Dense {
        let m = sigma.len();
        if set.is_empty() {
            return sigma.clone();
        }
        let mut saa = sub(sigma, set, set);
        for (i, row) in saa.iter_mut().enumerate() {
            row[i] += noise;
        }
        let inv = inverse(&saa);
        let all: Vec<usize> = (0..m).collect();
        let sva = sub(sigma, &all, set);
        (0..m)
            .map(|i| {
                (0..m)
                    .map(|j| {
                        let mut v = sigma[i][j];
                        for a in 0..set.len() {
                            for b in 0..set.len() {
                                v -= sva[i][a] * inv[a][b] * sva[j][b];
                            }
                        }
                        v
                    })
                    .collect()
            })
            .collect()
    }

    /// The objective of a set, from scratch.
    fn objective_of(sigma: &Dense, set: &[usize], noise: f64, objective: DenseObjective) -> f64 {
        let m = sigma.len();
        match objective {
            DenseObjective::VarianceReduction => {
                let after = conditioned(sigma, set, noise);
                (0..m).map(|v| sigma[v][v] - after[v][v]).sum()
            }
            DenseObjective::MutualInformation => {
                let mut k = sigma.clone();
                for (i, row) in k.iter_mut().enumerate() {
                    row[i] += noise;
                }
                let rest: Vec<usize> = (0..m).filter(|v| !set.contains(v)).collect();
                let all: Vec<usize> = (0..m).collect();
                let ld = |s: &[usize]| {
                    if s.is_empty() {
                        0.0
                    } else {
                        logdet(&sub(&k, s, s))
                    }
                };
                0.5 * (ld(set) + ld(&rest) - ld(&all))
            }
        }
    }

    /// The greedy on the objective evaluated from scratch for every candidate at every step,
    /// from the field's dense posterior covariance `sigma` and a reading's noise variance
    /// `noise` (nugget and jitter included).
    fn brute_force(
        sigma: &Dense,
        noise: f64,
        eligible: &[usize],
        count: usize,
        objective: DenseObjective,
    ) -> Vec<usize> {
        let mut chosen: Vec<usize> = Vec::new();
        for _ in 0..count {
            let base = objective_of(sigma, &chosen, noise, objective);
            let mut best: Option<(usize, f64)> = None;
            for &y in eligible.iter().filter(|y| !chosen.contains(y)) {
                let mut with = chosen.clone();
                with.push(y);
                let gain = objective_of(sigma, &with, noise, objective) - base;
                if best.is_none_or(|(_, b)| gain > b) {
                    best = Some((y, gain));
                }
            }
            chosen.push(best.unwrap().0);
        }
        chosen
    }

    /// A small irregular field (no ties): `m` points in 3 features, data at every 5th one.
    fn case(m: usize, lengthscale: f64, noise: f64) -> (ExactGp, Mat<f64>) {
        let points = Mat::from_fn(m, 3, |i, k| match k {
            0 => (i % 7) as f64 + 0.13 * (i as f64 * 1.7).sin(),
            1 => (i / 7) as f64 + 0.11 * (i as f64 * 2.3).cos(),
            _ => (i as f64 * 0.77).sin(),
        });
        let data: Vec<usize> = (0..m).step_by(5).collect();
        let x = Mat::from_fn(data.len(), 3, |i, k| points[(data[i], k)]);
        let y: Vec<f64> = (0..data.len()).map(|i| (i as f64 * 0.9).cos()).collect();
        let hyper = Hyperparameters {
            outputscale: 3.0,
            lengthscales: vec![lengthscale, lengthscale * 1.3, 1.5],
            nugget: 1e-4,
        };
        let gp = ExactGp::new(
            hyper,
            MeanSpec::Data,
            x.as_ref(),
            &y,
            &vec![noise; data.len()],
        )
        .unwrap();
        (gp, points)
    }

    #[test]
    fn dense_selections_equal_the_brute_force_greedy() {
        for objective in [
            DenseObjective::VarianceReduction,
            DenseObjective::MutualInformation,
        ] {
            for (m, lengthscale, noise, sel_noise) in [
                (28, 1.5, 0.25, 0.25),
                (35, 3.0, 0.1, 0.5),
                (21, 0.8, 0.5, 0.05),
            ] {
                let (gp, points) = case(m, lengthscale, noise);
                // Every third point is not eligible (a holdout or a plot with a static reading).
                let eligible: Vec<usize> = (0..m).filter(|i| i % 3 != 1).collect();
                let select = || {
                    let budget = WorkBudget::unlimited();
                    select_dense_within(
                        &gp,
                        points.as_ref(),
                        &eligible,
                        6,
                        sel_noise,
                        objective,
                        &budget,
                    )
                    .unwrap()
                };
                let got = select();
                let sigma = posterior(&gp, points.as_ref());
                let noise = sel_noise + gp.hyperparameters().nugget + gp.jitter();
                let want = brute_force(&sigma, noise, &eligible, 6, objective);
                assert_eq!(got, want, "{objective:?}, m {m}");
                assert!(got.iter().all(|g| g % 3 != 1), "{got:?}");
                assert_eq!(got, select(), "deterministic");
            }
        }
    }

    /// Over several blocks (300 points): the dense covariance equals its entries one by one,
    /// and the precision is the inverse of covariance + noise.
    #[test]
    fn blocked_covariance_and_precision_are_exact() {
        let (gp, points) = case(300, 2.0, 0.25);
        let mut cov = ConditionalCovariance::new(&gp, points.as_ref(), 2).unwrap();
        cov.condition_on_candidate(17, 0.3).unwrap();
        cov.condition_on_candidate(250, 0.3).unwrap();
        let budget = WorkBudget::unlimited();
        let sigma = cov.matrix_within(&budget).unwrap();
        for i in (0..300).step_by(7) {
            for j in (0..300).step_by(5) {
                let want = if i == j {
                    cov.variance(i)
                } else {
                    cov.entry(i, j)
                };
                assert!((sigma[(i, j)] - want).abs() < 1e-10, "({i},{j})");
            }
        }
        let p = precision_of(&sigma, 0.5, &budget).unwrap();
        for i in (0..300).step_by(11) {
            for j in 0..300 {
                let v: f64 = (0..300)
                    .map(|k| p[(i, k)] * (sigma[(k, j)] + if k == j { 0.5 } else { 0.0 }))
                    .sum();
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((v - want).abs() < 1e-8, "({i},{j}): {v}");
            }
        }
    }

    #[test]
    fn dense_selection_refuses_too_many_picks_and_bad_indices() {
        let (gp, points) = case(10, 1.0, 0.25);
        let sel = |eligible: &[usize], count| {
            select_dense_within(
                &gp,
                points.as_ref(),
                eligible,
                count,
                0.25,
                DenseObjective::VarianceReduction,
                &WorkBudget::unlimited(),
            )
        };
        assert!(matches!(
            sel(&[1, 2], 3),
            Err(GpError::IndexOutOfRange { index: 3, len: 2 })
        ));
        assert!(matches!(
            sel(&[1, 12], 1),
            Err(GpError::IndexOutOfRange { index: 12, len: 10 })
        ));
        assert_eq!(sel(&[4], 1).unwrap(), vec![4]);
    }
}
