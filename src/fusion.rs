//! Readings and their per-plot fusion into one GP observation per plot (DESIGN.md section 4).
//!
//! Owns the one rule set a reading must pass to be accepted ([`check_value`], [`check_std`],
//! [`check_label`], with [`MAX_ABS_VALUE`] and [`MAX_ID_LEN`]; the kind is typed as
//! [`MeasurementKind`]), used alike by the HTTP edge, the session and the store, and the fusion
//! formulas. Knows nothing of the GP, of HTTP or of SQL.
//!
//! `precision` (default): var = 1 / sum(1/sigma_i^2), value = var * sum(y_i / sigma_i^2), so
//! repeats shrink the variance (DESIGN.md 4, **fix**). `paper`: mean of each kind, then the
//! paper's two-source formula; the variance does not shrink with repeats. Results do not depend
//! on the order of the readings (each plot's readings are sorted before summation).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// How a reading was taken: with the robot stopped at the plot, or while driving past.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeasurementKind {
    /// Taken with the robot stopped at the plot (`"static"`).
    Static,
    /// Taken while the robot drove past the plot (`"mobile"`).
    Mobile,
}

impl MeasurementKind {
    /// The kind's one spelling, on the wire and in the store: `"static"` or `"mobile"`.
    pub fn as_str(self) -> &'static str {
        match self {
            MeasurementKind::Static => "static",
            MeasurementKind::Mobile => "mobile",
        }
    }
}

impl std::fmt::Display for MeasurementKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A text that names no [`MeasurementKind`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("kind '{0}' is neither 'static' nor 'mobile'")]
pub struct UnknownKind(pub String);

impl std::str::FromStr for MeasurementKind {
    type Err = UnknownKind;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        [MeasurementKind::Static, MeasurementKind::Mobile]
            .into_iter()
            .find(|kind| kind.as_str() == s)
            .ok_or_else(|| UnknownKind(s.to_string()))
    }
}

impl TryFrom<String> for MeasurementKind {
    type Error = UnknownKind;

    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

/// Largest magnitude accepted for a reading's value or std (and for plot features, noise and a
/// fixed GP mean): beyond it squares overflow in the GP, and no phenotype is measured in such
/// units.
pub const MAX_ABS_VALUE: f64 = 1e12;
/// Longest accepted id, name or timestamp string, in characters.
pub const MAX_ID_LEN: usize = 200;

/// The member of a reading a rule is about.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReadingMember {
    /// `plot_id`: the plot the reading is of.
    PlotId,
    /// `value`: the measured phenotype.
    Value,
    /// `std`: the reading's own standard deviation.
    Std,
    /// `measurement_id`: the reading's idempotency key within its field.
    MeasurementId,
    /// `robot_id`: the robot that took the reading.
    RobotId,
    /// `measured_at`: the client's timestamp.
    MeasuredAt,
    /// `trait`: the trait (phenotype) the reading measures.
    Trait,
}

impl ReadingMember {
    /// The member's name (as the API and the store spell it).
    pub fn name(self) -> &'static str {
        match self {
            ReadingMember::PlotId => "plot_id",
            ReadingMember::Value => "value",
            ReadingMember::Std => "std",
            ReadingMember::MeasurementId => "measurement_id",
            ReadingMember::RobotId => "robot_id",
            ReadingMember::MeasuredAt => "measured_at",
            ReadingMember::Trait => "trait",
        }
    }
}

/// Why a reading is refused: the member and a reason for the client.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{reason}")]
pub struct ReadingProblem {
    /// The member the refused value was given for.
    pub member: ReadingMember,
    /// What is wrong with it, in words for the client (naming the value and the rule).
    pub reason: String,
}

/// True when `s` holds a control character (NUL, newline, DEL, ...): never valid in an id or a
/// name (PostgreSQL cannot store NUL in text, and logs would be forged by newlines).
pub fn has_control(s: &str) -> bool {
    s.chars().any(char::is_control)
}

/// True for an acceptable id or label: 1 to [`MAX_ID_LEN`] characters, no control character.
pub fn is_label(s: &str) -> bool {
    !s.is_empty() && s.chars().count() <= MAX_ID_LEN && !has_control(s)
}

/// A reading's value: finite, of magnitude at most [`MAX_ABS_VALUE`].
pub fn check_value(value: f64) -> Result<(), ReadingProblem> {
    if value.is_finite() && value.abs() <= MAX_ABS_VALUE {
        return Ok(());
    }
    Err(ReadingProblem {
        member: ReadingMember::Value,
        reason: format!(
            "value {value} is not a finite number of magnitude at most {MAX_ABS_VALUE:e}"
        ),
    })
}

/// A reading's own standard deviation, when it gives one: finite, > 0, at most
/// [`MAX_ABS_VALUE`].
pub fn check_std(std: Option<f64>) -> Result<(), ReadingProblem> {
    match std {
        Some(s) if !(s.is_finite() && s > 0.0 && s <= MAX_ABS_VALUE) => Err(ReadingProblem {
            member: ReadingMember::Std,
            reason: format!("std {s} must be a positive finite number"),
        }),
        _ => Ok(()),
    }
}

/// An id or timestamp string of a reading ([`is_label`]).
pub fn check_label(member: ReadingMember, s: &str) -> Result<(), ReadingProblem> {
    if is_label(s) {
        return Ok(());
    }
    let name = member.name();
    Err(ReadingProblem {
        member,
        reason: format!(
            "{name} must be 1 to {MAX_ID_LEN} characters long without control characters, got {}",
            s.chars().count()
        ),
    })
}

/// Value and std of a reading ([`check_value`], [`check_std`]).
pub fn check_measure(value: f64, std: Option<f64>) -> Result<(), ReadingProblem> {
    check_value(value)?;
    check_std(std)
}

/// Which fusion formula to use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FusionMode {
    /// Precision-weighted mean of every reading; the variance shrinks with repeats (default).
    #[default]
    Precision,
    /// The paper's two-source formula over the mean of each kind; repeats do not shrink the
    /// variance.
    Paper,
}

/// The field's default reading noise (standard deviations) per measurement kind.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct NoiseModel {
    /// Standard deviation of a static reading that gives none of its own, in the phenotype's
    /// units: finite and >= 0 (a field's configuration requires > 0).
    pub static_std: f64,
    /// Standard deviation of a mobile reading that gives none of its own, in the phenotype's
    /// units: finite and >= 0 (a field's configuration requires > 0).
    pub mobile_std: f64,
}

impl NoiseModel {
    /// Default standard deviation of a reading of this kind.
    pub fn std(&self, kind: MeasurementKind) -> f64 {
        match kind {
            MeasurementKind::Static => self.static_std,
            MeasurementKind::Mobile => self.mobile_std,
        }
    }

    /// Default variance of a reading of this kind.
    pub fn variance(&self, kind: MeasurementKind) -> f64 {
        let s = self.std(kind);
        s * s
    }

    /// Both standard deviations must be finite and >= 0.
    pub fn validate(&self) -> Result<(), FusionError> {
        for (name, v) in [
            ("static_std", self.static_std),
            ("mobile_std", self.mobile_std),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(FusionError::InvalidStd {
                    what: name.into(),
                    value: v,
                });
            }
        }
        Ok(())
    }
}

/// One accepted reading of one plot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Reading {
    /// Index of the plot in the field's plot list.
    pub plot: usize,
    /// How the reading was taken (selects the default noise).
    pub kind: MeasurementKind,
    /// The measured phenotype, in its own units.
    pub value: f64,
    /// The reading's own standard deviation; `None` = the field's default for its kind.
    pub std: Option<f64>,
    /// Index of the trait measured, in the field's trait list (0 on a field of one trait).
    pub trait_index: usize,
}

impl Reading {
    /// A reading of `plot`'s first trait with the field's default noise for its kind
    /// (`std: None`).
    pub fn new(plot: usize, kind: MeasurementKind, value: f64) -> Reading {
        Reading {
            plot,
            kind,
            value,
            std: None,
            trait_index: 0,
        }
    }

    /// The reading's variance, falling back on the noise model.
    pub fn variance(&self, noise: &NoiseModel) -> f64 {
        let s = self.std.unwrap_or_else(|| noise.std(self.kind));
        s * s
    }
}

/// The fused observation of one plot.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FusedObservation {
    /// Index of the plot in the field's plot list.
    pub plot: usize,
    /// The fused phenotype value (the GP target of the plot).
    pub value: f64,
    /// Variance of `value`, >= 0 (0 when an exact reading dominates).
    pub variance: f64,
    /// Number of static readings fused.
    pub static_count: usize,
    /// Number of mobile readings fused.
    pub mobile_count: usize,
}

/// Why a reading or noise model cannot be fused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusionError {
    /// A reading's value is NaN or infinite.
    #[error("reading of plot {plot} has a non-finite value {value}")]
    NonFiniteValue {
        /// Index of the reading's plot.
        plot: usize,
        /// The offending value.
        value: f64,
    },
    /// A standard deviation is NaN, infinite or negative.
    #[error("invalid standard deviation {what}: {value} (must be finite and >= 0)")]
    InvalidStd {
        /// Which one: `static_std`, `mobile_std` or `of a reading of plot i`.
        what: String,
        /// The offending standard deviation.
        value: f64,
    },
}

/// Checks that a reading can be fused: finite value, finite non-negative standard deviation
/// (its own or the noise model's). Readings failing this are skipped by [`fuse_measurements`].
pub fn check_reading(reading: &Reading, noise: &NoiseModel) -> Result<(), FusionError> {
    if !reading.value.is_finite() {
        return Err(FusionError::NonFiniteValue {
            plot: reading.plot,
            value: reading.value,
        });
    }
    let std = reading.std.unwrap_or_else(|| noise.std(reading.kind));
    if !std.is_finite() || std < 0.0 {
        return Err(FusionError::InvalidStd {
            what: format!("of a reading of plot {}", reading.plot),
            value: std,
        });
    }
    Ok(())
}

/// One observation per plot that has (valid) readings, sorted by plot index.
/// Readings rejected by [`check_reading`] are skipped, so no NaN or infinity is ever returned.
pub fn fuse_measurements(
    readings: &[Reading],
    noise: &NoiseModel,
    mode: FusionMode,
) -> Vec<FusedObservation> {
    let mut by_plot: BTreeMap<usize, Vec<(MeasurementKind, f64, f64)>> = BTreeMap::new();
    for r in readings {
        if check_reading(r, noise).is_ok() {
            by_plot
                .entry(r.plot)
                .or_default()
                .push((r.kind, r.value, r.variance(noise)));
        }
    }
    by_plot
        .into_iter()
        .map(|(plot, mut group)| {
            // a canonical order makes the floating-point sums order-independent
            group.sort_by(|a, b| {
                a.0.cmp(&b.0)
                    .then(a.1.total_cmp(&b.1))
                    .then(a.2.total_cmp(&b.2))
            });
            let static_count = group
                .iter()
                .filter(|g| g.0 == MeasurementKind::Static)
                .count();
            let (value, variance) = match mode {
                FusionMode::Precision => precision_weighted(&group),
                FusionMode::Paper => paper_two_source(&group),
            };
            FusedObservation {
                plot,
                value,
                variance,
                static_count,
                mobile_count: group.len() - static_count,
            }
        })
        .collect()
}

/// var = 1 / sum(1/sigma_i^2), y = var * sum(y_i / sigma_i^2); exact readings (variance 0)
/// dominate: their mean with variance 0.
fn precision_weighted(group: &[(MeasurementKind, f64, f64)]) -> (f64, f64) {
    let exact: Vec<f64> = group.iter().filter(|g| g.2 == 0.0).map(|g| g.1).collect();
    if !exact.is_empty() {
        return (mean(&exact), 0.0);
    }
    let precision: f64 = group.iter().map(|g| 1.0 / g.2).sum();
    let weighted: f64 = group.iter().map(|g| g.1 / g.2).sum();
    let var = 1.0 / precision;
    (var * weighted, var)
}

/// Mean of each kind (with the mean variance of that kind), then
/// y = (sm2 ys + ss2 ym) / (ss2 + sm2), var = ss2 sm2 / (ss2 + sm2) (the paper's formula).
fn paper_two_source(group: &[(MeasurementKind, f64, f64)]) -> (f64, f64) {
    let kind_mean = |kind: MeasurementKind| -> Option<(f64, f64)> {
        let values: Vec<f64> = group.iter().filter(|g| g.0 == kind).map(|g| g.1).collect();
        let vars: Vec<f64> = group.iter().filter(|g| g.0 == kind).map(|g| g.2).collect();
        (!values.is_empty()).then(|| (mean(&values), mean(&vars)))
    };
    match (
        kind_mean(MeasurementKind::Static),
        kind_mean(MeasurementKind::Mobile),
    ) {
        (Some((ys, ss2)), Some((ym, sm2))) => {
            let total = ss2 + sm2;
            if total == 0.0 {
                (0.5 * (ys + ym), 0.0)
            } else {
                ((sm2 * ys + ss2 * ym) / total, ss2 * sm2 / total)
            }
        }
        (Some(one), None) | (None, Some(one)) => one,
        (None, None) => unreachable!("a fused group is never empty"),
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const NOISE: NoiseModel = NoiseModel {
        static_std: 0.5,
        mobile_std: 2.5,
    };

    #[test]
    fn a_kind_has_one_spelling_in_text_and_json() {
        for kind in [MeasurementKind::Static, MeasurementKind::Mobile] {
            assert_eq!(kind.as_str().parse::<MeasurementKind>(), Ok(kind));
            assert_eq!(kind.to_string(), kind.as_str());
            let json = serde_json::to_string(&kind).unwrap();
            assert_eq!(json, format!("\"{}\"", kind.as_str()));
        }
        let err = "sideways".parse::<MeasurementKind>().unwrap_err();
        assert_eq!(
            err.to_string(),
            "kind 'sideways' is neither 'static' nor 'mobile'"
        );
    }

    #[test]
    fn one_static_plus_one_mobile_is_the_papers_formula_in_both_modes() {
        let rs = [
            Reading::new(3, MeasurementKind::Static, 10.0),
            Reading::new(3, MeasurementKind::Mobile, 14.0),
        ];
        let (ss2, sm2) = (0.25, 6.25);
        let y = (sm2 * 10.0 + ss2 * 14.0) / (ss2 + sm2);
        let v = ss2 * sm2 / (ss2 + sm2);
        for mode in [FusionMode::Precision, FusionMode::Paper] {
            let f = fuse_measurements(&rs, &NOISE, mode);
            assert_eq!(f.len(), 1);
            assert_eq!((f[0].plot, f[0].static_count, f[0].mobile_count), (3, 1, 1));
            assert!((f[0].value - y).abs() < 1e-12, "{mode:?}");
            assert!((f[0].variance - v).abs() < 1e-12, "{mode:?}");
        }
    }

    #[test]
    fn repeats_shrink_in_precision_mode_but_not_in_paper_mode() {
        let rs = [
            Reading::new(0, MeasurementKind::Mobile, 1.0),
            Reading::new(0, MeasurementKind::Mobile, 3.0),
            Reading::new(0, MeasurementKind::Mobile, 5.0),
            Reading::new(1, MeasurementKind::Static, 7.0),
        ];
        let p = fuse_measurements(&rs, &NOISE, FusionMode::Precision);
        assert_eq!(p.len(), 2);
        assert!((p[0].value - 3.0).abs() < 1e-12);
        assert!((p[0].variance - 6.25 / 3.0).abs() < 1e-12);
        assert_eq!((p[1].plot, p[1].value, p[1].variance), (1, 7.0, 0.25));
        let q = fuse_measurements(&rs, &NOISE, FusionMode::Paper);
        assert!((q[0].value - 3.0).abs() < 1e-12);
        assert!((q[0].variance - 6.25).abs() < 1e-12);
        assert_eq!(q[0].mobile_count, 3);
    }

    #[test]
    fn own_std_overrides_noise_model_and_invalid_readings_are_skipped() {
        let rs = [
            Reading {
                plot: 2,
                kind: MeasurementKind::Mobile,
                value: 4.0,
                std: Some(1.0),
                trait_index: 0,
            },
            Reading::new(2, MeasurementKind::Static, f64::NAN),
            Reading {
                plot: 5,
                kind: MeasurementKind::Static,
                value: 1.0,
                std: Some(-1.0),
                trait_index: 0,
            },
        ];
        let f = fuse_measurements(&rs, &NOISE, FusionMode::Precision);
        assert_eq!(f.len(), 1);
        assert_eq!((f[0].plot, f[0].value, f[0].variance), (2, 4.0, 1.0));
        assert!(check_reading(&rs[1], &NOISE).is_err());
        assert!(check_reading(&rs[2], &NOISE).is_err());
        assert!(
            NoiseModel {
                static_std: f64::INFINITY,
                mobile_std: 1.0
            }
            .validate()
            .is_err()
        );
    }

    fn arb_readings() -> impl Strategy<Value = Vec<Reading>> {
        prop::collection::vec(
            (
                0usize..4,
                any::<bool>(),
                -50.0f64..50.0,
                prop::option::of(0.1f64..5.0),
            ),
            1..24,
        )
        .prop_map(|v| {
            v.into_iter()
                .map(|(plot, is_static, value, std)| Reading {
                    plot,
                    kind: if is_static {
                        MeasurementKind::Static
                    } else {
                        MeasurementKind::Mobile
                    },
                    value,
                    std,
                    trait_index: 0,
                })
                .collect()
        })
    }

    proptest! {
        #[test]
        fn fusion_is_order_independent(rs in arb_readings(), seed in any::<u64>()) {
            let mut shuffled = rs.clone();
            // deterministic Fisher-Yates from the seed
            let mut state = seed | 1;
            for i in (1..shuffled.len()).rev() {
                state ^= state << 13; state ^= state >> 7; state ^= state << 17;
                shuffled.swap(i, (state % (i as u64 + 1)) as usize);
            }
            for mode in [FusionMode::Precision, FusionMode::Paper] {
                prop_assert_eq!(
                    fuse_measurements(&rs, &NOISE, mode),
                    fuse_measurements(&shuffled, &NOISE, mode)
                );
            }
        }

        #[test]
        fn precision_fused_variance_is_below_each_inputs(rs in arb_readings()) {
            let fused = fuse_measurements(&rs, &NOISE, FusionMode::Precision);
            for f in &fused {
                let inputs: Vec<&Reading> = rs.iter().filter(|r| r.plot == f.plot).collect();
                prop_assert_eq!(inputs.len(), f.static_count + f.mobile_count);
                for r in &inputs {
                    let v = r.variance(&NOISE);
                    prop_assert!(f.variance <= v * (1.0 + 1e-12));
                    if inputs.len() > 1 {
                        prop_assert!(f.variance < v);
                    }
                }
                let lo = inputs.iter().map(|r| r.value).fold(f64::INFINITY, f64::min);
                let hi = inputs.iter().map(|r| r.value).fold(f64::NEG_INFINITY, f64::max);
                prop_assert!(f.value >= lo - 1e-9 && f.value <= hi + 1e-9);
                prop_assert!(f.value.is_finite() && f.variance.is_finite());
            }
        }
    }
}
