//! Validation of a session's configuration: the error constructors and pointers, positive
//! noise, and GP hyperparameters within the ranges that keep the kernel computable
//! ([`crate::gp::OUTPUTSCALE_RANGE`], [`crate::gp::LENGTHSCALE_RANGE`], [`crate::gp::MAX_NUGGET`]).

use super::{GpConfig, SessionError};
use crate::field::FieldError;
use crate::gp::{LENGTHSCALE_RANGE, MAX_NUGGET, MeanSpec, OUTPUTSCALE_RANGE};

/// Where in the create-field body a layout or plot error points.
pub(super) fn field_error_pointer(e: &FieldError) -> String {
    match e {
        FieldError::PlotOutOfBounds { plot, .. }
        | FieldError::PlotOnBlockedCell { plot, .. }
        | FieldError::DuplicatePlotCell { second: plot, .. }
        | FieldError::UnreachablePlot { plot, .. } => format!("/plots/{plot}/cell"),
        FieldError::PlotPositionOutOfRange { .. } | FieldError::NotRowsRanges => "/plots".into(),
        _ => "/layout".into(),
    }
}

pub(super) fn invalid(
    what: &'static str,
    pointer: String,
    reason: impl Into<String>,
) -> SessionError {
    SessionError::InvalidConfig {
        what,
        pointer,
        reason: reason.into(),
    }
}

pub(super) fn check_positive(
    what: &'static str,
    pointer: &str,
    v: f64,
) -> Result<(), SessionError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(
            what,
            pointer.into(),
            format!("must be a finite number > 0, got {v}"),
        ))
    }
}

pub(super) fn check_range(
    what: &'static str,
    pointer: &str,
    v: f64,
    (lo, hi): (f64, f64),
) -> Result<(), SessionError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(invalid(
            what,
            pointer.into(),
            format!("must lie in [{lo:e}, {hi:e}], got {v:e}"),
        ))
    }
}

pub(super) fn validate_gp(gp: &GpConfig, dims: usize) -> Result<(), SessionError> {
    check_range(
        "outputscale",
        "/gp/outputscale",
        gp.outputscale,
        OUTPUTSCALE_RANGE,
    )?;
    if gp.lengthscales.len() != dims {
        return Err(invalid(
            "lengthscales",
            "/gp/lengthscales".into(),
            format!(
                "expected {dims} (one per feature), got {}",
                gp.lengthscales.len()
            ),
        ));
    }
    for (d, &l) in gp.lengthscales.iter().enumerate() {
        check_range(
            "lengthscale",
            &format!("/gp/lengthscales/{d}"),
            l,
            LENGTHSCALE_RANGE,
        )?;
    }
    check_range("nugget", "/gp/nugget", gp.nugget, (0.0, MAX_NUGGET))?;
    if let MeanSpec::Fixed(m) = gp.mean
        && !m.is_finite()
    {
        return Err(invalid("mean", "/gp/mean".into(), "must be finite"));
    }
    Ok(())
}
