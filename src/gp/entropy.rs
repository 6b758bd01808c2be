//! Differential entropy of a Gaussian: H = k/2 ln(2 pi e) + 1/2 logdet(Sigma).
//! Owns only the formula; conditional covariances come from `posterior.rs` or the planner.

use faer::MatRef;

use super::cholesky::{factor_with_jitter, logdet_of_factor};
use super::{GpError, check_finite_mat};

/// ln(2 pi e).
pub(crate) const LN_2PI_E: f64 = 2.837_877_066_409_345_3;

/// Entropy of a k-dimensional Gaussian from its log-determinant.
pub fn gaussian_entropy_from_logdet(k: usize, logdet: f64) -> f64 {
    0.5 * k as f64 * LN_2PI_E + 0.5 * logdet
}

/// H = k/2 ln(2 pi e) + 1/2 logdet(cov); 0 for an empty set. The Cholesky uses the module's
/// jitter escalation; a covariance that is not (numerically) SPD is an error.
pub fn gaussian_entropy(cov: MatRef<'_, f64>) -> Result<f64, GpError> {
    if cov.nrows() != cov.ncols() {
        return Err(GpError::Dimension {
            what: "covariance (must be square)".into(),
            expected: cov.nrows(),
            got: cov.ncols(),
        });
    }
    check_finite_mat("covariance", cov)?;
    let (l, _) = factor_with_jitter(cov, "covariance of the entropy set")?;
    let h = gaussian_entropy_from_logdet(cov.nrows(), logdet_of_factor(l.as_ref()));
    if h.is_finite() {
        Ok(h)
    } else {
        Err(GpError::NonFinite {
            what: "entropy".into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faer::Mat;

    #[test]
    fn entropy_of_diagonal_gaussian() {
        let cov = Mat::from_fn(2, 2, |i, j| if i == j { [2.0, 3.0][i] } else { 0.0 });
        let expected = LN_2PI_E + 0.5 * (6.0f64).ln();
        assert!((gaussian_entropy(cov.as_ref()).unwrap() - expected).abs() < 1e-12);
        assert_eq!(
            gaussian_entropy(Mat::<f64>::zeros(0, 0).as_ref()).unwrap(),
            0.0
        );
    }

    #[test]
    fn entropy_rejects_nan_and_indefinite() {
        let nan = Mat::from_fn(2, 2, |i, j| if i == j { f64::NAN } else { 0.0 });
        assert!(matches!(
            gaussian_entropy(nan.as_ref()),
            Err(GpError::NonFinite { .. })
        ));
        let bad = Mat::from_fn(2, 2, |i, j| if i == j { 1.0 } else { 2.0 });
        assert!(matches!(
            gaussian_entropy(bad.as_ref()),
            Err(GpError::NotPositiveDefinite { .. })
        ));
    }
}
