//! Gaussian-process engine: the [`Kernel`] trait and its Matérn-3/2 ARD implementation, the
//! exact GP with per-observation noise and a shared nugget, incremental Cholesky conditioning,
//! the conditional covariance of candidates given the data and hypothetical observations
//! ([`ConditionalCovariance`]), Gaussian entropy, the log marginal likelihood with its analytic
//! gradient, and hyperparameter fitting (small box-bounded L-BFGS); and the multi-task GP over
//! several traits (intrinsic coregionalisation on heterotopic data, [`MultitaskGp`], DESIGN.md
//! section 11) with its gradient, fit and conditional covariance.
//!
//! Owns only numerics: no I/O, no fusion (see `crate::fusion`), no planning (see `crate::plan`).
//! Inputs are faer matrices with one ROW per point. Invariant: no NaN or infinity ever leaves
//! this module; non-finite inputs are rejected with [`GpError::NonFinite`].

mod acquire;
mod cholesky;
mod conditional;
mod entropy;
mod exact;
mod fit;

mod kernel;
mod lbfgs;

mod lml;
mod multitask;
mod posterior;
mod select;
mod starts;
pub mod vecchia;

pub use cholesky::IncrementalCholesky;
pub use entropy::{gaussian_entropy, gaussian_entropy_from_logdet};
pub use exact::ExactGp;
pub use fit::{FitOptions, FitResult, fit_hyperparameters, fit_hyperparameters_within};

pub(crate) use acquire::select_dense_within;
pub use acquire::{DENSE_SELECTION_MAX_POINTS, DenseObjective};
pub use conditional::ConditionalCovariance;
pub use kernel::{Kernel, Matern32};
pub use lml::LmlGradient;
pub use multitask::{
    Coregionalization, MAX_COREGIONALIZATION, MultitaskConditional, MultitaskFitOptions,
    MultitaskFitResult, MultitaskGp, MultitaskHyperparameters, MultitaskLmlGradient, Nugget,
    NuggetFit, TaskData, TaskObservations, WhitenedUnits, fit_multitask, fit_multitask_within,
};
pub(crate) use select::select_max_variance_within;

use serde::{Deserialize, Serialize};

/// Accepted outputscales s: below, kernel entries approach the subnormal range and every
/// factorisation fails; above, s times a squared feature distance overflows.
pub const OUTPUTSCALE_RANGE: (f64, f64) = (1e-12, 1e24);
/// Accepted lengthscales l_d: with features of magnitude at most 1e12 the scaled distances
/// x / l stay finite (and representable when squared) inside this range.
pub const LENGTHSCALE_RANGE: (f64, f64) = (1e-12, 1e12);
/// Largest accepted nugget (the square of the largest accepted reading magnitude).
pub const MAX_NUGGET: f64 = 1e24;

/// Kernel and noise hyperparameters: k(x, x') = s (1 + sqrt(3) r) exp(-sqrt(3) r) with
/// r^2 = sum_d ((x_d - x'_d) / l_d)^2, plus the nugget sigma_n^2 added to every observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Hyperparameters {
    /// Outputscale s (prior variance of f), > 0.
    pub outputscale: f64,
    /// ARD lengthscales l_d, one per feature, each > 0.
    pub lengthscales: Vec<f64>,
    /// Nugget sigma_n^2 shared by all observations, >= 0.
    pub nugget: f64,
}

impl Hyperparameters {
    /// Checks that every value lies in its accepted range ([`OUTPUTSCALE_RANGE`],
    /// [`LENGTHSCALE_RANGE`], 0..=[`MAX_NUGGET`]); `dim` is the expected number of lengthscales.
    pub fn validate(&self, dim: usize) -> Result<(), GpError> {
        if self.lengthscales.len() != dim {
            return Err(GpError::Dimension {
                what: "lengthscales".into(),
                expected: dim,
                got: self.lengthscales.len(),
            });
        }
        let within = |v: f64, (lo, hi): (f64, f64)| v.is_finite() && (lo..=hi).contains(&v);
        if !within(self.outputscale, OUTPUTSCALE_RANGE) {
            return Err(GpError::InvalidHyperparameter {
                name: "outputscale".into(),
                value: self.outputscale,
            });
        }
        for (d, &l) in self.lengthscales.iter().enumerate() {
            if !within(l, LENGTHSCALE_RANGE) {
                return Err(GpError::InvalidHyperparameter {
                    name: format!("lengthscales[{d}]"),
                    value: l,
                });
            }
        }
        if !within(self.nugget, (0.0, MAX_NUGGET)) {
            return Err(GpError::InvalidHyperparameter {
                name: "nugget".into(),
                value: self.nugget,
            });
        }
        Ok(())
    }

    /// The kernel these hyperparameters describe.
    pub fn kernel(&self) -> Matern32 {
        Matern32 {
            outputscale: self.outputscale,
            lengthscales: self.lengthscales.clone(),
        }
    }
}

/// The constant prior mean m.
///
/// Serialised as a JSON number (`Fixed`) or the string `"data"` (`Data`, the default: the mean
/// of the fused training targets, recomputed whenever the data change; never a fit parameter).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum MeanSpec {
    /// A fixed, finite prior mean in the units of the targets.
    Fixed(f64),
    /// The mean of the fused training targets (0 while there are none).
    #[default]
    Data,
}

impl Serialize for MeanSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            MeanSpec::Fixed(v) => s.serialize_f64(*v),
            MeanSpec::Data => s.serialize_str("data"),
        }
    }
}

impl<'de> Deserialize<'de> for MeanSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Repr {
            Number(f64),
            Text(String),
        }
        match Repr::deserialize(d)? {
            Repr::Number(v) if v.is_finite() => Ok(MeanSpec::Fixed(v)),
            Repr::Number(v) => Err(serde::de::Error::custom(format!(
                "mean must be finite, got {v}"
            ))),
            Repr::Text(t) if t == "data" => Ok(MeanSpec::Data),
            Repr::Text(t) => Err(serde::de::Error::custom(format!(
                "mean must be a number or \"data\", got \"{t}\""
            ))),
        }
    }
}

/// Errors of the GP engine. Every message names what failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GpError {
    /// A covariance matrix could not be factored even with the largest jitter.
    #[error(
        "{what} is not positive definite (pivot {index} failed, after jitter up to {jitter:e})"
    )]
    NotPositiveDefinite {
        /// Which matrix failed (e.g. "training covariance").
        what: String,
        /// Row/column of the pivot that was not positive.
        index: usize,
        /// Largest diagonal jitter added before giving up (0 when none is tried).
        jitter: f64,
    },
    /// An input or an intermediate result was NaN or infinite.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which input or result held the value, with its position where known.
        what: String,
    },
    /// Shapes do not agree.
    #[error("dimension mismatch in {what}: expected {expected}, got {got}")]
    Dimension {
        /// Which input has the wrong shape.
        what: String,
        /// The length or count the other inputs imply.
        expected: usize,
        /// The length or count given.
        got: usize,
    },
    /// A hyperparameter or noise variance is out of its domain.
    #[error("invalid {name}: {value}")]
    InvalidHyperparameter {
        /// The parameter, e.g. `outputscale`, `lengthscales[1]` or `noise[3]`.
        name: String,
        /// The rejected value.
        value: f64,
    },
    /// An observation index does not exist.
    #[error("observation index {index} out of range (have {len})")]
    IndexOutOfRange {
        /// The index asked for.
        index: usize,
        /// The number of observations held (valid indices are `0..len`).
        len: usize,
    },
    /// Fitting could not produce a finite likelihood from any start.
    #[error("hyperparameter fit failed: {reason}")]
    FitFailed {
        /// Why no start produced a usable optimum.
        reason: String,
    },
    /// The request's deadline passed or it was cancelled ([`crate::work::WorkBudget`]).
    #[error(transparent)]
    Interrupted(#[from] crate::work::Interrupted),
}

/// Rejects NaN/inf in a slice.
pub(crate) fn check_finite_slice(what: &str, v: &[f64]) -> Result<(), GpError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(GpError::NonFinite { what: what.into() })
    }
}

/// Rejects NaN/inf in a matrix.
pub(crate) fn check_finite_mat(what: &str, m: faer::MatRef<'_, f64>) -> Result<(), GpError> {
    for j in 0..m.ncols() {
        for i in 0..m.nrows() {
            if !m[(i, j)].is_finite() {
                return Err(GpError::NonFinite {
                    what: format!("{what} (row {i}, column {j})"),
                });
            }
        }
    }
    Ok(())
}

/// Rejects negative or non-finite noise variances.
pub(crate) fn check_noise(what: &str, v: &[f64]) -> Result<(), GpError> {
    check_finite_slice(what, v)?;
    if let Some((i, &x)) = v.iter().enumerate().find(|(_, x)| **x < 0.0) {
        return Err(GpError::InvalidHyperparameter {
            name: format!("{what}[{i}]"),
            value: x,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests;
