//! [`ExactGp`]: the exact GP conditioned on a set of observations, each with its own noise
//! variance v_i plus the shared nugget: C = K + diag(v) + (nugget + jitter) I = L L^T.
//!
//! Invariant: observations are in insertion order and the factor `l` (plus the whitened targets
//! `zy = L^-1 y`, `z1 = L^-1 1`) always matches them. Appends block-extend the factor; a change of
//! one observation's noise is a rank-1 update. Posterior queries live in `posterior.rs`, the
//! likelihood in `lml.rs`.

use faer::{Mat, MatRef};

use super::cholesky::{MIN_PIVOT_REL, cholesky_plain, factor_with_jitter, solve_lower_in_place};
use super::{
    GpError, Hyperparameters, Matern32, MeanSpec, check_finite_mat, check_finite_slice, check_noise,
};

/// Exact Gaussian process with constant mean, heteroscedastic noise and a nugget.
#[derive(Clone, Debug)]
pub struct ExactGp {
    pub(crate) hyper: Hyperparameters,
    pub(crate) kernel: Matern32,
    pub(crate) mean_spec: MeanSpec,
    pub(crate) mean: f64,
    /// Training inputs, one row per observation.
    pub(crate) x: Mat<f64>,
    /// Training inputs divided by the lengthscales, row-major.
    pub(crate) x_scaled: Vec<f64>,
    pub(crate) y: Vec<f64>,
    pub(crate) noise_var: Vec<f64>,
    /// Lower Cholesky factor of C; may have spare capacity (see `capacity`).
    pub(crate) l: Mat<f64>,
    /// Rows/columns reserved in `l` and `x`.
    capacity: usize,
    /// Absolute jitter added to the diagonal of C (0 unless the factorisation needed it).
    pub(crate) jitter: f64,
    /// L^-1 y.
    pub(crate) zy: Vec<f64>,
    /// L^-1 1.
    pub(crate) z1: Vec<f64>,
}

impl ExactGp {
    /// Conditions the GP on `x` (one row per observation), targets `y` and per-observation noise
    /// variances. `n` may be 0 (posterior = prior; mean = the Fixed value, or 0 for Data).
    pub fn new(
        hyper: Hyperparameters,
        mean: MeanSpec,
        x: MatRef<'_, f64>,
        y: &[f64],
        noise_var: &[f64],
    ) -> Result<Self, GpError> {
        if x.ncols() == 0 {
            return Err(GpError::Dimension {
                what: "feature count (a GP needs at least one feature)".into(),
                expected: 1,
                got: 0,
            });
        }
        hyper.validate(x.ncols())?;
        if let MeanSpec::Fixed(m) = mean
            && !m.is_finite()
        {
            return Err(GpError::NonFinite {
                what: "fixed mean".into(),
            });
        }
        check_observations(x, y, noise_var, x.ncols())?;
        let kernel = hyper.kernel();
        let mut gp = ExactGp {
            x_scaled: kernel.scaled_rows(x),
            kernel,
            hyper,
            mean_spec: mean,
            mean: 0.0,
            x: x.to_owned(),
            y: y.to_vec(),
            noise_var: noise_var.to_vec(),
            l: Mat::zeros(0, 0),
            capacity: x.nrows(),
            jitter: 0.0,
            zy: Vec::new(),
            z1: Vec::new(),
        };
        gp.refactor()?;
        Ok(gp)
    }

    /// The same observations under other hyperparameters (e.g. after a fit).
    pub fn with_hyperparameters(&self, hyper: Hyperparameters) -> Result<Self, GpError> {
        let n = self.len();
        ExactGp::new(
            hyper,
            self.mean_spec,
            self.x.as_ref().subrows(0, n),
            &self.y,
            &self.noise_var,
        )
    }

    /// Number of observations.
    pub fn len(&self) -> usize {
        self.y.len()
    }

    /// True when the GP has no observations.
    pub fn is_empty(&self) -> bool {
        self.y.is_empty()
    }

    /// Number of input features.
    pub fn dim(&self) -> usize {
        self.hyper.lengthscales.len()
    }

    /// The hyperparameters the GP was built with (validated, `dim()` lengthscales).
    pub fn hyperparameters(&self) -> &Hyperparameters {
        &self.hyper
    }

    /// The Matérn-3/2 kernel of [`ExactGp::hyperparameters`].
    pub fn kernel(&self) -> &Matern32 {
        &self.kernel
    }

    /// How the prior mean is chosen; [`ExactGp::mean_value`] is the value it gives now.
    pub fn mean_spec(&self) -> MeanSpec {
        self.mean_spec
    }

    /// The constant prior mean m in use (the data mean when `MeanSpec::Data`).
    pub fn mean_value(&self) -> f64 {
        self.mean
    }

    /// Absolute jitter that had to be added to C's diagonal (0 in the normal case).
    pub fn jitter(&self) -> f64 {
        self.jitter
    }

    /// Training inputs (one row per observation), targets and noise variances (without nugget).
    pub fn observations(&self) -> (MatRef<'_, f64>, &[f64], &[f64]) {
        (
            self.x.as_ref().subrows(0, self.len()),
            &self.y,
            &self.noise_var,
        )
    }

    /// The lower Cholesky factor L of C (n x n).
    pub fn cholesky_factor(&self) -> MatRef<'_, f64> {
        let n = self.len();
        self.l.as_ref().submatrix(0, 0, n, n)
    }

    /// Reserves room for `additional` more observations so appends do not reallocate.
    pub fn reserve(&mut self, additional: usize) {
        let want = self.len() + additional;
        if want > self.capacity {
            self.l.reserve(want, want);
            self.x.reserve(want, self.dim());
            self.x_scaled.reserve(additional * self.dim());
            self.capacity = want;
        }
    }

    /// The whitened residual z = L^-1 (y - m), so that y^T C^-1 y-type terms are |z|^2.
    pub(crate) fn whitened_residual(&self) -> Vec<f64> {
        self.zy
            .iter()
            .zip(&self.z1)
            .map(|(a, b)| a - self.mean * b)
            .collect()
    }

    /// Diagonal entry of C for observation i (noise + nugget + jitter on top of s).
    fn c_diag_extra(&self, noise_var: f64) -> f64 {
        noise_var + self.hyper.nugget + self.jitter
    }

    /// Rebuilds the factor from scratch (with jitter escalation) and the whitened targets.
    /// On error nothing is changed.
    fn refactor(&mut self) -> Result<(), GpError> {
        let n = self.len();
        let mut c = self.kernel.matrix_scaled(&self.x_scaled, &self.x_scaled);
        for i in 0..n {
            c[(i, i)] += self.noise_var[i] + self.hyper.nugget;
        }
        let (mut l, jitter) = factor_with_jitter(c.as_ref(), "observation covariance C")?;
        let (zy, z1) = whitened_targets(l.as_ref(), &self.y)?;
        if self.capacity > n {
            l.reserve(self.capacity, self.capacity);
        }
        self.l = l;
        self.jitter = jitter;
        self.zy = zy;
        self.z1 = z1;
        self.update_mean();
        Ok(())
    }

    /// Recomputes zy, z1 and the mean from the current factor (O(n^2)).
    fn refresh_whitened(&mut self) -> Result<(), GpError> {
        let (zy, z1) = whitened_targets(self.cholesky_factor(), &self.y)?;
        self.zy = zy;
        self.z1 = z1;
        self.update_mean();
        Ok(())
    }

    fn update_mean(&mut self) {
        self.mean = match self.mean_spec {
            MeanSpec::Fixed(m) => m,
            MeanSpec::Data if self.y.is_empty() => 0.0,
            MeanSpec::Data => self.y.iter().sum::<f64>() / self.y.len() as f64,
        };
    }

    /// Appends k observations by block-extending the factor:
    /// L_new = [[L, 0], [Y^T, chol(S)]], Y = L^-1 K(X, X_new), S = C_new,new - Y^T Y.
    /// Falls back to a full refactorisation (with jitter escalation) only if S is not SPD.
    pub fn append_observations(
        &mut self,
        x: MatRef<'_, f64>,
        y: &[f64],
        noise_var: &[f64],
    ) -> Result<(), GpError> {
        check_observations(x, y, noise_var, self.dim())?;
        let k = x.nrows();
        if k == 0 {
            return Ok(());
        }
        let n = self.len();
        let new_scaled = self.kernel.scaled_rows(x);
        // Y = L^-1 K(X, X_new), n x k
        let mut cross = self.kernel.matrix_scaled(&self.x_scaled, &new_scaled);
        solve_lower_in_place(self.cholesky_factor(), cross.as_mut());
        // S = K(X_new, X_new) + diag - Y^T Y
        let mut schur = self.kernel.matrix_scaled(&new_scaled, &new_scaled);
        for i in 0..k {
            schur[(i, i)] += self.c_diag_extra(noise_var[i]);
        }
        if n > 0 {
            faer::linalg::matmul::matmul(
                schur.as_mut(),
                faer::Accum::Add,
                cross.transpose(),
                cross.as_ref(),
                -1.0,
                faer::Par::Seq,
            );
        }
        let schur_ok = cholesky_plain(schur.as_mut()).is_ok();

        // commit the data
        let new_n = n + k;
        if new_n > self.capacity {
            let cap = (new_n).max(self.capacity * 3 / 2).max(16);
            self.l.reserve(cap, cap);
            self.x.reserve(cap, self.dim());
            self.capacity = cap;
        }
        let d = self.dim();
        self.x.resize_with(new_n, d, |i, j| x[(i - n, j)]);
        self.x_scaled.extend_from_slice(&new_scaled);
        self.y.extend_from_slice(y);
        self.noise_var.extend_from_slice(noise_var);

        if !schur_ok {
            // S is not SPD at the current jitter: refactor everything with escalation; if even
            // that fails, drop the new rows again so the GP stays consistent
            if let Err(e) = self.refactor() {
                self.truncate_data(n);
                return Err(e);
            }
            return Ok(());
        }
        self.l.resize_with(new_n, new_n, |i, j| {
            if i < n {
                0.0 // upper block of the new columns
            } else if j < n {
                cross[(j, i - n)]
            } else if j <= i {
                schur[(i - n, j - n)]
            } else {
                0.0
            }
        });
        // whitened targets extend the same way: z_new = chol(S)^-1 (b_new - Y^T z)
        let mut tail = Mat::from_fn(k, 2, |i, j| if j == 0 { y[i] } else { 1.0 });
        if n > 0 {
            let z = Mat::from_fn(n, 2, |i, j| if j == 0 { self.zy[i] } else { self.z1[i] });
            faer::linalg::matmul::matmul(
                tail.as_mut(),
                faer::Accum::Add,
                cross.transpose(),
                z.as_ref(),
                -1.0,
                faer::Par::Seq,
            );
        }
        solve_lower_in_place(schur.as_ref(), tail.as_mut());
        self.zy.extend((0..k).map(|i| tail[(i, 0)]));
        self.z1.extend((0..k).map(|i| tail[(i, 1)]));
        self.update_mean();
        check_finite_slice("whitened targets", &self.zy)?;
        check_finite_slice("whitened ones", &self.z1)
    }

    /// Changes observation `index` (e.g. a plot got more readings, so its fused value and
    /// variance moved). The noise change is a rank-1 update/downdate of the factor's trailing
    /// block; if a downdate would lose definiteness, the factor is rebuilt from scratch.
    pub fn update_observation(
        &mut self,
        index: usize,
        y: f64,
        noise_var: f64,
    ) -> Result<(), GpError> {
        let n = self.len();
        if index >= n {
            return Err(GpError::IndexOutOfRange { index, len: n });
        }
        if !y.is_finite() {
            return Err(GpError::NonFinite {
                what: "observation value".into(),
            });
        }
        check_noise("observation noise variance", &[noise_var])?;
        let (old_y, old_noise) = (self.y[index], self.noise_var[index]);
        let delta = noise_var - old_noise;
        self.y[index] = y;
        self.noise_var[index] = noise_var;
        if delta != 0.0 {
            let m = n - index;
            let mut w = Mat::<f64>::zeros(m, 1);
            w[(0, 0)] = 1.0;
            let mut alpha = faer::Col::<f64>::from_fn(1, |_| delta);
            let trailing = self.l.as_mut().submatrix_mut(index, index, m, m);
            let updated = faer::linalg::cholesky::llt::update::rank_r_update_clobber(
                trailing,
                w.as_mut(),
                alpha.as_diagonal_mut(),
            )
            .is_ok();
            let min_pivot = MIN_PIVOT_REL
                * (self.hyper.outputscale
                    + self.hyper.nugget
                    + self.jitter
                    + self.noise_var.iter().sum::<f64>() / n as f64);
            let healthy = updated
                && (index..n).all(|i| {
                    let d = self.l[(i, i)];
                    d.is_finite() && d > 0.0 && d * d >= min_pivot
                });
            if !healthy {
                // the factor is clobbered: rebuild it; on failure restore the old observation
                // (whose covariance was factorable) so the GP stays consistent
                if let Err(e) = self.refactor() {
                    self.y[index] = old_y;
                    self.noise_var[index] = old_noise;
                    self.refactor()?;
                    return Err(e);
                }
                return Ok(());
            }
        }
        self.refresh_whitened()
    }

    /// Drops observations from `n` on (data only; the caller keeps the factor consistent).
    fn truncate_data(&mut self, n: usize) {
        let d = self.dim();
        self.x.truncate(n, d);
        self.x_scaled.truncate(n * d);
        self.y.truncate(n);
        self.noise_var.truncate(n);
        self.update_mean();
    }
}

/// (L^-1 y, L^-1 1), checked finite.
fn whitened_targets(l: MatRef<'_, f64>, y: &[f64]) -> Result<(Vec<f64>, Vec<f64>), GpError> {
    let n = y.len();
    let mut rhs = Mat::from_fn(n, 2, |i, j| if j == 0 { y[i] } else { 1.0 });
    solve_lower_in_place(l, rhs.as_mut());
    let zy: Vec<f64> = (0..n).map(|i| rhs[(i, 0)]).collect();
    let z1: Vec<f64> = (0..n).map(|i| rhs[(i, 1)]).collect();
    check_finite_slice("whitened targets", &zy)?;
    check_finite_slice("whitened ones", &z1)?;
    Ok((zy, z1))
}

/// Validates a batch of observations against the feature dimension.
pub(crate) fn check_observations(
    x: MatRef<'_, f64>,
    y: &[f64],
    noise_var: &[f64],
    dim: usize,
) -> Result<(), GpError> {
    if x.ncols() != dim {
        return Err(GpError::Dimension {
            what: "observation features (columns of x)".into(),
            expected: dim,
            got: x.ncols(),
        });
    }
    if y.len() != x.nrows() {
        return Err(GpError::Dimension {
            what: "observation targets y".into(),
            expected: x.nrows(),
            got: y.len(),
        });
    }
    if noise_var.len() != x.nrows() {
        return Err(GpError::Dimension {
            what: "observation noise variances".into(),
            expected: x.nrows(),
            got: noise_var.len(),
        });
    }
    check_finite_mat("observation features", x)?;
    check_finite_slice("observation targets", y)?;
    check_noise("observation noise variances", noise_var)
}
