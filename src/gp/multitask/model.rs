//! [`MultitaskGp`]: the exact multi-task GP conditioned on heterotopic observations, and its
//! posterior at (x, t) query points: with V = L^-1 K((X, T), (X*, T*)),
//! mu_j = m_{t*_j} + V_j . z and Sigma = K** - V^T V (never an inverse).
//!
//! Invariant: the factor, the whitened residual and the per-trait means always match the
//! observations and hyperparameters the GP was built with (it is rebuilt, never patched).

use faer::{Mat, MatRef};

use super::super::cholesky::solve_lower_in_place;
use super::super::posterior::{QUERY_BLOCK, posterior_from_prior, symmetrise_clamped};
use super::super::{
    GpError, Matern32, MeanSpec, check_finite_mat, check_finite_slice, check_noise,
};
use super::lml::{Data, Factored, Setting, factorise, gradient};
use super::{MultitaskHyperparameters, MultitaskLmlGradient};
use crate::work::WorkBudget;

/// Heterotopic observations: row i of `x` is observation i's features, `traits[i]` its trait
/// (0-based, below the trait count), `y[i]` its value and `noise_var[i]` its noise variance
/// (the trait's nugget is added on top).
#[derive(Clone, Copy, Debug)]
pub struct TaskObservations<'a> {
    /// Features, one row per observation.
    pub x: MatRef<'a, f64>,
    /// Trait index of each observation.
    pub traits: &'a [usize],
    /// Observed values.
    pub y: &'a [f64],
    /// Per-observation noise variances (>= 0).
    pub noise_var: &'a [f64],
}

/// Owned heterotopic observations, what a [`TaskObservations`] views.
#[derive(Clone, Debug)]
pub struct TaskData {
    /// Features, one row per observation.
    pub x: Mat<f64>,
    /// Trait index of each observation.
    pub traits: Vec<usize>,
    /// Observed values.
    pub y: Vec<f64>,
    /// Per-observation noise variances (>= 0).
    pub noise_var: Vec<f64>,
}

impl TaskData {
    /// Observation i at the features of row `rows[i]` of `plots`, of trait `traits[i]`, value
    /// `y[i]` and noise variance `noise_var[i]` (unchecked: the models check what they take).
    pub fn at_rows(
        plots: MatRef<'_, f64>,
        rows: &[usize],
        traits: Vec<usize>,
        y: Vec<f64>,
        noise_var: Vec<f64>,
    ) -> Self {
        TaskData {
            x: Mat::from_fn(rows.len(), plots.ncols(), |r, c| plots[(rows[r], c)]),
            traits,
            y,
            noise_var,
        }
    }

    /// An owned copy of `obs`.
    pub fn copy_of(obs: TaskObservations<'_>) -> Self {
        TaskData {
            x: obs.x.to_owned(),
            traits: obs.traits.to_vec(),
            y: obs.y.to_vec(),
            noise_var: obs.noise_var.to_vec(),
        }
    }

    /// The observations `rows` of `obs`, in that order.
    pub fn select(obs: TaskObservations<'_>, rows: &[usize]) -> Self {
        let pick = |v: &[f64]| -> Vec<f64> { rows.iter().map(|&i| v[i]).collect() };
        let traits = rows.iter().map(|&i| obs.traits[i]).collect();
        Self::at_rows(obs.x, rows, traits, pick(obs.y), pick(obs.noise_var))
    }

    /// The borrowed view the models take.
    pub fn observations(&self) -> TaskObservations<'_> {
        TaskObservations {
            x: self.x.as_ref(),
            traits: &self.traits,
            y: &self.y,
            noise_var: &self.noise_var,
        }
    }
}

/// Exact multi-task GP (see the module doc of `gp::multitask`).
#[derive(Clone, Debug)]
pub struct MultitaskGp {
    hyper: MultitaskHyperparameters,
    pub(super) kernel: Matern32,
    pub(super) b: Mat<f64>,
    /// nugget_t, one per trait.
    pub(super) nugget: Vec<f64>,
    mean_specs: Vec<MeanSpec>,
    /// m_t in use, one per trait.
    means: Vec<f64>,
    /// The observations, in the order given.
    pub(super) data: TaskData,
    pub(super) x_scaled: Vec<f64>,
    pub(super) factored: Factored,
}

impl MultitaskGp {
    /// Conditions the GP on `obs`; `means` has one [`MeanSpec`] per trait (`Data`: the mean of
    /// that trait's observed values, 0 when it has none). `obs` may be empty (the prior).
    pub fn new(
        hyper: MultitaskHyperparameters,
        means: &[MeanSpec],
        obs: TaskObservations<'_>,
    ) -> Result<Self, GpError> {
        let (b, means_used) = checked_setting(&hyper, means, obs)?;
        let nt = hyper.traits();
        let kernel = hyper.kernel();
        let nugget = hyper.nugget.per_trait(nt);
        let x_scaled = kernel.scaled_rows(obs.x);
        let residual: Vec<f64> = (0..obs.y.len())
            .map(|i| obs.y[i] - means_used[obs.traits[i]])
            .collect();
        let factored = factorise(
            &Setting {
                kernel: &kernel,
                b: b.as_ref(),
                nugget: &nugget,
            },
            &Data {
                x_scaled: &x_scaled,
                traits: obs.traits,
                noise_var: obs.noise_var,
            },
            &residual,
        )?;
        check_finite_slice("multi-task whitened residual", &factored.whitened.z)?;
        Ok(MultitaskGp {
            hyper,
            kernel,
            b,
            nugget,
            mean_specs: means.to_vec(),
            means: means_used,
            data: TaskData::copy_of(obs),
            x_scaled,
            factored,
        })
    }

    /// The same observations and means under other hyperparameters (e.g. after a fit).
    pub fn with_hyperparameters(&self, hyper: MultitaskHyperparameters) -> Result<Self, GpError> {
        MultitaskGp::new(hyper, &self.mean_specs, self.observations())
    }

    /// Number of observations.
    pub fn len(&self) -> usize {
        self.data.y.len()
    }

    /// True when the GP has no observations.
    pub fn is_empty(&self) -> bool {
        self.data.y.is_empty()
    }

    /// Number of input features.
    pub fn dim(&self) -> usize {
        self.hyper.lengthscales.len()
    }

    /// Number of traits T.
    pub fn traits(&self) -> usize {
        self.b.nrows()
    }

    /// The hyperparameters the GP was built with (validated).
    pub fn hyperparameters(&self) -> &MultitaskHyperparameters {
        &self.hyper
    }

    /// B (T x T).
    pub fn coregionalization_matrix(&self) -> MatRef<'_, f64> {
        self.b.as_ref()
    }

    /// The prior mean m_t in use for each trait.
    pub fn mean_values(&self) -> &[f64] {
        &self.means
    }

    /// Absolute jitter that had to be added to C's diagonal (0 in the normal case).
    pub fn jitter(&self) -> f64 {
        self.factored.whitened.jitter
    }

    /// The lower Cholesky factor L of C (n x n).
    pub fn cholesky_factor(&self) -> MatRef<'_, f64> {
        self.factored.whitened.l.as_ref()
    }

    /// The observations the GP holds, in the order given.
    pub fn observations(&self) -> TaskObservations<'_> {
        self.data.observations()
    }

    /// Checks query points: `dim()` columns, finite, one trait index below T per row.
    pub(super) fn check_query(
        &self,
        what: &str,
        x: MatRef<'_, f64>,
        traits: &[usize],
    ) -> Result<(), GpError> {
        if x.ncols() != self.dim() {
            return Err(GpError::Dimension {
                what: format!("{what} features (columns)"),
                expected: self.dim(),
                got: x.ncols(),
            });
        }
        if traits.len() != x.nrows() {
            return Err(GpError::Dimension {
                what: format!("{what} trait indices"),
                expected: x.nrows(),
                got: traits.len(),
            });
        }
        check_trait_indices(what, traits, self.traits())?;
        check_finite_mat(what, x)
    }

    /// Prior cross-kernel K((a, ta), (b, tb)) = s B[ta_i, tb_j] m32(a_i, b_j).
    pub fn kernel_matrix(
        &self,
        a: MatRef<'_, f64>,
        ta: &[usize],
        b: MatRef<'_, f64>,
        tb: &[usize],
    ) -> Result<Mat<f64>, GpError> {
        self.check_query("first point set", a, ta)?;
        self.check_query("second point set", b, tb)?;
        let k = self.scaled_kernel(
            &self.kernel.scaled_rows(a),
            ta,
            &self.kernel.scaled_rows(b),
            tb,
        );
        check_finite_mat("multi-task kernel matrix", k.as_ref())?;
        Ok(k)
    }

    /// K between scaled row sets with trait indices.
    pub(super) fn scaled_kernel(
        &self,
        a: &[f64],
        ta: &[usize],
        b: &[f64],
        tb: &[usize],
    ) -> Mat<f64> {
        let (na, nb) = (ta.len(), tb.len());
        if na == 0 || nb == 0 {
            return Mat::zeros(na, nb);
        }
        // A point repeated in consecutive rows of `b` (one plot's traits) shares its spatial
        // column: the spatial kernel is evaluated once per run of equal rows.
        let d = self.dim();
        let mut column_of = Vec::with_capacity(nb);
        let mut distinct: Vec<f64> = Vec::with_capacity(b.len());
        for j in 0..nb {
            let row = &b[j * d..(j + 1) * d];
            if distinct.len() < d || &distinct[distinct.len() - d..] != row {
                distinct.extend_from_slice(row);
            }
            column_of.push(distinct.len() / d - 1);
        }
        let spatial = self.kernel.matrix_scaled(a, &distinct);
        Mat::from_fn(na, nb, |i, j| {
            spatial[(i, column_of[j])] * self.b[(ta[i], tb[j])]
        })
    }

    /// V = L^-1 K((X, T), queries) for scaled query rows (n x m).
    pub(super) fn whiten_scaled(&self, q: &[f64], tq: &[usize]) -> Mat<f64> {
        let mut v = self.scaled_kernel(&self.x_scaled, &self.data.traits, q, tq);
        solve_lower_in_place(self.cholesky_factor(), v.as_mut());
        v
    }

    /// Posterior mean and variance of the latent f at each (x_star row, trait) pair.
    pub fn posterior_mean_variance(
        &self,
        x_star: MatRef<'_, f64>,
        traits: &[usize],
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        self.posterior_mean_variance_within(x_star, traits, &WorkBudget::unlimited())
    }

    /// [`MultitaskGp::posterior_mean_variance`] in blocks of [`QUERY_BLOCK`] query pairs (which
    /// bound the whitened block's memory), checking `budget` before each.
    pub fn posterior_mean_variance_within(
        &self,
        x_star: MatRef<'_, f64>,
        traits: &[usize],
        budget: &WorkBudget,
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        self.check_query("query points", x_star, traits)?;
        budget.check()?;
        let s = self.kernel.diag_value();
        let prior: Vec<f64> = traits.iter().map(|&t| s * self.b[(t, t)]).collect();
        let mut mean: Vec<f64> = traits.iter().map(|&t| self.means[t]).collect();
        if self.is_empty() {
            return Ok((mean, prior));
        }
        let scaled = self.kernel.scaled_rows(x_star);
        let z = &self.factored.whitened.z;
        let d = self.dim();
        let mut var = Vec::with_capacity(traits.len());
        for (block, start) in scaled
            .chunks(QUERY_BLOCK * d)
            .zip((0..).step_by(QUERY_BLOCK))
        {
            budget.check()?;
            let tq = &traits[start..start + block.len() / d];
            let v = self.whiten_scaled(block, tq);
            for j in 0..tq.len() {
                let col = v.col(j);
                let (mut dot, mut sq) = (0.0, 0.0);
                for (i, zi) in z.iter().enumerate() {
                    dot += col[i] * zi;
                    sq += col[i] * col[i];
                }
                mean[start + j] += dot;
                var.push((prior[start + j] - sq).max(0.0));
            }
        }
        check_finite_slice("multi-task posterior mean", &mean)?;
        check_finite_slice("multi-task posterior variance", &var)?;
        Ok((mean, var))
    }

    /// Posterior cross-covariance of f between (a, ta) and (b, tb): K_ab - V_a^T V_b.
    pub fn posterior_cross_covariance(
        &self,
        a: MatRef<'_, f64>,
        ta: &[usize],
        b: MatRef<'_, f64>,
        tb: &[usize],
    ) -> Result<Mat<f64>, GpError> {
        self.check_query("first point set", a, ta)?;
        self.check_query("second point set", b, tb)?;
        let (sa, sb) = (self.kernel.scaled_rows(a), self.kernel.scaled_rows(b));
        let prior = self.scaled_kernel(&sa, ta, &sb, tb);
        let whitened = (!self.is_empty() && !ta.is_empty() && !tb.is_empty())
            .then(|| (self.whiten_scaled(&sa, ta), self.whiten_scaled(&sb, tb)));
        posterior_from_prior(prior, whitened, "multi-task posterior cross-covariance")
    }

    /// Full posterior covariance of f at the (x_star row, trait) pairs (symmetrised, the
    /// diagonal clamped at 0 against round-off).
    pub fn posterior_covariance(
        &self,
        x_star: MatRef<'_, f64>,
        traits: &[usize],
    ) -> Result<Mat<f64>, GpError> {
        let mut cov = self.posterior_cross_covariance(x_star, traits, x_star, traits)?;
        symmetrise_clamped(&mut cov);
        Ok(cov)
    }

    /// log p(y | X, T, theta) (the jitter, if any, is part of C).
    pub fn log_marginal_likelihood(&self) -> f64 {
        self.factored.whitened.lml
    }

    /// Analytic gradient of [`Self::log_marginal_likelihood`] (see [`MultitaskLmlGradient`]).
    /// O(n^3).
    pub fn log_marginal_likelihood_gradient(&self) -> Result<MultitaskLmlGradient, GpError> {
        gradient(
            &Setting {
                kernel: &self.kernel,
                b: self.b.as_ref(),
                nugget: &self.nugget,
            },
            &Data {
                x_scaled: &self.x_scaled,
                traits: &self.data.traits,
                noise_var: &self.data.noise_var,
            },
            &self.factored,
            &self.hyper.coregionalization,
            &self.hyper.nugget,
        )
    }
}

/// Checks `hyper` and `obs` against each other (at least one feature) and resolves `means`: B
/// and the means in use (the exact model's and the Vecchia one's).
pub(in crate::gp) fn checked_setting(
    hyper: &MultitaskHyperparameters,
    means: &[MeanSpec],
    obs: TaskObservations<'_>,
) -> Result<(Mat<f64>, Vec<f64>), GpError> {
    let d = obs.x.ncols();
    if d == 0 {
        return Err(GpError::Dimension {
            what: "feature count (a GP needs at least one feature)".into(),
            expected: 1,
            got: 0,
        });
    }
    let b = hyper.validate(d)?;
    check_observations(obs, d, hyper.traits())?;
    let means = resolve_means(means, hyper.traits(), obs.traits, obs.y)?;
    Ok((b, means))
}

/// m_t for each trait from the specs (`Data`: the mean of trait t's values, 0 when none).
pub(super) fn resolve_means(
    specs: &[MeanSpec],
    nt: usize,
    traits: &[usize],
    y: &[f64],
) -> Result<Vec<f64>, GpError> {
    if specs.len() != nt {
        return Err(GpError::Dimension {
            what: "means (one per trait)".into(),
            expected: nt,
            got: specs.len(),
        });
    }
    let (mut sum, mut count) = (vec![0.0; nt], vec![0usize; nt]);
    for (&t, &v) in traits.iter().zip(y) {
        sum[t] += v;
        count[t] += 1;
    }
    specs
        .iter()
        .enumerate()
        .map(|(t, spec)| match *spec {
            MeanSpec::Fixed(m) if m.is_finite() => Ok(m),
            MeanSpec::Fixed(_) => Err(GpError::NonFinite {
                what: format!("fixed mean of trait {t}"),
            }),
            MeanSpec::Data if count[t] == 0 => Ok(0.0),
            MeanSpec::Data => Ok(sum[t] / count[t] as f64),
        })
        .collect()
}

/// Every trait index below `nt`.
pub(in crate::gp) fn check_trait_indices(
    what: &str,
    traits: &[usize],
    nt: usize,
) -> Result<(), GpError> {
    match traits.iter().enumerate().find(|(_, t)| **t >= nt) {
        Some((i, &t)) => Err(GpError::Dimension {
            what: format!("{what}: trait index of row {i} is {t}, the trait count is"),
            expected: nt,
            got: t,
        }),
        None => Ok(()),
    }
}

/// Validates heterotopic observations against the feature dimension and trait count.
pub(super) fn check_observations(
    obs: TaskObservations<'_>,
    dim: usize,
    nt: usize,
) -> Result<(), GpError> {
    let n = obs.x.nrows();
    if obs.x.ncols() != dim {
        return Err(GpError::Dimension {
            what: "observation features (columns of x)".into(),
            expected: dim,
            got: obs.x.ncols(),
        });
    }
    for (what, len) in [
        ("observation trait indices", obs.traits.len()),
        ("observation targets y", obs.y.len()),
        ("observation noise variances", obs.noise_var.len()),
    ] {
        if len != n {
            return Err(GpError::Dimension {
                what: what.into(),
                expected: n,
                got: len,
            });
        }
    }
    check_trait_indices("observations", obs.traits, nt)?;
    check_finite_mat("observation features", obs.x)?;
    check_finite_slice("observation targets", obs.y)?;
    check_noise("observation noise variances", obs.noise_var)
}
