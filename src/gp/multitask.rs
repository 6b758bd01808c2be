//! The multi-task GP of DESIGN.md section 11 (intrinsic coregionalisation, Bonilla et al. 2008;
//! GPyTorch's Hadamard multi-task GP): k((x, t), (x', t')) = s B[t, t'] m32(x, x'; l), with
//! B = W W^T + diag(kappa) (W of shape T x rank) or B given directly (symmetric positive
//! definite). Observations are heterotopic: each is (features, trait index, value, noise
//! variance), and a plot may carry some traits and not others. Observation i of trait t has
//! variance v_i + nugget_t; the prior mean is a constant per trait.
//!
//! Owns the multi-task hyperparameters and their validation (this file), the exact model and its
//! posterior ([`MultitaskGp`], `multitask/model.rs`), the log marginal likelihood and its
//! analytic gradient (`multitask/lml.rs`), fitting with the engine's L-BFGS
//! (`multitask/fit.rs`) and the conditional covariance of candidate (x, t) inputs given the data
//! and hypothetical observations ([`MultitaskConditional`], `multitask/conditional.rs`). The
//! spatial factor is the engine's [`Matern32`]; factorisations go through `cholesky.rs` (jitter
//! escalation, typed errors). No NaN or infinity leaves this module. The Vecchia approximation of
//! this model for large fields is `gp::vecchia`'s `VecchiaMultitaskGp`, which reuses the fit's
//! parameter layout (`Problem`) and the gradient's chain rule (`RawGradient`, `chain_rule`).

mod conditional;
mod fit;
mod lml;
mod model;

#[cfg(test)]
mod tests;

pub use conditional::{MultitaskConditional, WhitenedUnits};
pub use fit::{
    MultitaskFitOptions, MultitaskFitResult, NuggetFit, fit_multitask, fit_multitask_within,
};
pub(in crate::gp) use fit::{Problem as MultitaskProblem, problem as multitask_problem};
pub use lml::MultitaskLmlGradient;
pub(crate) use lml::{RawGradient, chain_rule};
pub use model::{MultitaskGp, TaskData, TaskObservations};
pub(in crate::gp) use model::{check_trait_indices, checked_setting};

use faer::Mat;
use serde::{Deserialize, Serialize};

use super::cholesky::cholesky_plain;
use super::{
    GpError, Hyperparameters, LENGTHSCALE_RANGE, MAX_NUGGET, Matern32, OUTPUTSCALE_RANGE,
    check_finite_slice,
};

/// Largest accepted |entry| of W, kappa or B (their products with s stay finite).
pub const MAX_COREGIONALIZATION: f64 = 1e12;

/// The cross-trait covariance B (T x T).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Coregionalization {
    /// B = W W^T + diag(kappa): `w` has one row of `rank` entries per trait, `kappa` one
    /// non-negative entry per trait.
    LowRank {
        /// W, one row per trait, each with `rank` >= 1 entries.
        w: Vec<Vec<f64>>,
        /// kappa, one entry >= 0 per trait.
        kappa: Vec<f64>,
    },
    /// B given directly: one row per trait, symmetric positive definite.
    Full {
        /// B, row-major, T rows of T entries.
        b: Vec<Vec<f64>>,
    },
}

impl Coregionalization {
    /// Number of traits T.
    pub fn traits(&self) -> usize {
        match self {
            Coregionalization::LowRank { w, .. } => w.len(),
            Coregionalization::Full { b } => b.len(),
        }
    }

    /// Rank of W (T for a full B).
    pub fn rank(&self) -> usize {
        match self {
            Coregionalization::LowRank { w, .. } => w.first().map_or(0, Vec::len),
            Coregionalization::Full { b } => b.len(),
        }
    }

    /// B as a matrix (no checks; see [`Coregionalization::validated_matrix`]).
    pub fn matrix(&self) -> Mat<f64> {
        match self {
            Coregionalization::LowRank { w, kappa } => {
                let t = w.len();
                Mat::from_fn(t, t, |a, b| {
                    let cross: f64 = w[a].iter().zip(&w[b]).map(|(x, y)| x * y).sum();
                    cross + if a == b { kappa[a] } else { 0.0 }
                })
            }
            Coregionalization::Full { b } => {
                let t = b.len();
                Mat::from_fn(t, t, |i, j| b[i][j])
            }
        }
    }

    /// Checks shapes, finiteness, ranges, symmetry and positive definiteness; returns B.
    pub fn validated_matrix(&self) -> Result<Mat<f64>, GpError> {
        let t = self.traits();
        if t == 0 {
            return Err(GpError::Dimension {
                what: "trait count (a multi-task GP needs at least one trait)".into(),
                expected: 1,
                got: 0,
            });
        }
        match self {
            Coregionalization::LowRank { w, kappa } => check_low_rank(w, kappa)?,
            Coregionalization::Full { b } => check_full(b)?,
        }
        let b = self.matrix();
        let mut l = b.clone();
        if let Err(index) = cholesky_plain(l.as_mut()) {
            return Err(GpError::NotPositiveDefinite {
                what: "coregionalization matrix B".into(),
                index,
                jitter: 0.0,
            });
        }
        Ok(b)
    }
}

fn check_entry(name: String, v: f64, lo: f64) -> Result<(), GpError> {
    if v.is_finite() && v >= lo && v.abs() <= MAX_COREGIONALIZATION {
        Ok(())
    } else {
        Err(GpError::InvalidHyperparameter { name, value: v })
    }
}

fn check_low_rank(w: &[Vec<f64>], kappa: &[f64]) -> Result<(), GpError> {
    let (t, rank) = (w.len(), w[0].len());
    if rank == 0 {
        return Err(GpError::Dimension {
            what: "rank of W (columns of coregionalization w)".into(),
            expected: 1,
            got: 0,
        });
    }
    for (a, row) in w.iter().enumerate() {
        if row.len() != rank {
            return Err(GpError::Dimension {
                what: format!("coregionalization w[{a}] (every row has the rank's length)"),
                expected: rank,
                got: row.len(),
            });
        }
        for (r, &v) in row.iter().enumerate() {
            check_entry(
                format!("coregionalization w[{a}][{r}]"),
                v,
                f64::NEG_INFINITY,
            )?;
        }
    }
    if kappa.len() != t {
        return Err(GpError::Dimension {
            what: "coregionalization kappa (one per trait)".into(),
            expected: t,
            got: kappa.len(),
        });
    }
    for (a, &v) in kappa.iter().enumerate() {
        check_entry(format!("coregionalization kappa[{a}]"), v, 0.0)?;
    }
    Ok(())
}

fn check_full(b: &[Vec<f64>]) -> Result<(), GpError> {
    let t = b.len();
    for (i, row) in b.iter().enumerate() {
        if row.len() != t {
            return Err(GpError::Dimension {
                what: format!("coregionalization b[{i}] (B is square, one row per trait)"),
                expected: t,
                got: row.len(),
            });
        }
        for (j, &v) in row.iter().enumerate() {
            check_entry(
                format!("coregionalization b[{i}][{j}]"),
                v,
                f64::NEG_INFINITY,
            )?;
        }
    }
    let scale = b
        .iter()
        .flatten()
        .fold(0.0f64, |m, v| m.max(v.abs()))
        .max(f64::MIN_POSITIVE);
    let asymmetric = (0..t).flat_map(|i| (0..i).map(move |j| (i, j)));
    match asymmetric
        .into_iter()
        .find(|&(i, j)| (b[i][j] - b[j][i]).abs() > 1e-12 * scale)
    {
        Some((i, j)) => Err(GpError::InvalidHyperparameter {
            name: format!(
                "coregionalization b[{i}][{j}] (B must be symmetric; b[{j}][{i}] = {})",
                b[j][i]
            ),
            value: b[i][j],
        }),
        None => Ok(()),
    }
}

/// The nugget: one value for every trait, or one per trait.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Nugget {
    /// The same nugget for every trait, >= 0.
    Shared(f64),
    /// nugget_t, one per trait, each >= 0.
    PerTrait(Vec<f64>),
}

impl Nugget {
    /// nugget_t for each of `traits` traits.
    pub fn per_trait(&self, traits: usize) -> Vec<f64> {
        match self {
            Nugget::Shared(v) => vec![*v; traits],
            Nugget::PerTrait(v) => v.clone(),
        }
    }

    fn validate(&self, traits: usize) -> Result<(), GpError> {
        let values = self.per_trait(traits);
        if values.len() != traits {
            return Err(GpError::Dimension {
                what: "nugget (one per trait)".into(),
                expected: traits,
                got: values.len(),
            });
        }
        check_finite_slice("nugget", &values)?;
        for (t, &v) in values.iter().enumerate() {
            if !(0.0..=MAX_NUGGET).contains(&v) {
                return Err(GpError::InvalidHyperparameter {
                    name: format!("nugget[{t}]"),
                    value: v,
                });
            }
        }
        Ok(())
    }
}

/// Hyperparameters of the multi-task kernel and noise.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MultitaskHyperparameters {
    /// Outputscale s (multiplies B), > 0.
    pub outputscale: f64,
    /// ARD lengthscales of the spatial Matérn-3/2 factor, one per feature.
    pub lengthscales: Vec<f64>,
    /// The cross-trait covariance B.
    pub coregionalization: Coregionalization,
    /// The nugget(s) added to every observation of a trait.
    pub nugget: Nugget,
}

impl MultitaskHyperparameters {
    /// Number of traits T.
    pub fn traits(&self) -> usize {
        self.coregionalization.traits()
    }

    /// Checks every value (the single-task ranges for s and l, [`MAX_COREGIONALIZATION`],
    /// B symmetric positive definite, nuggets in 0..=[`MAX_NUGGET`]); returns B.
    pub fn validate(&self, dim: usize) -> Result<Mat<f64>, GpError> {
        Hyperparameters {
            outputscale: self.outputscale,
            lengthscales: self.lengthscales.clone(),
            nugget: 0.0,
        }
        .validate(dim)?;
        let b = self.coregionalization.validated_matrix()?;
        self.nugget.validate(self.traits())?;
        Ok(b)
    }

    /// The spatial factor s m32(x, x'; l) (B multiplies it).
    pub fn kernel(&self) -> Matern32 {
        Matern32 {
            outputscale: self.outputscale,
            lengthscales: self.lengthscales.clone(),
        }
    }
}

/// Accepted (log) ranges are the single-task ones.
pub(crate) fn clamp_outputscale(v: f64) -> f64 {
    v.clamp(OUTPUTSCALE_RANGE.0, OUTPUTSCALE_RANGE.1)
}

pub(crate) fn clamp_lengthscale(v: f64) -> f64 {
    v.clamp(LENGTHSCALE_RANGE.0, LENGTHSCALE_RANGE.1)
}
