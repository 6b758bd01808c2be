//! The `acquisition` experiment: every static selection x path criterion from the same starts
//! as the paper's MaxEnt (`max_variance/entropy`), and its paired report: at every recorded
//! distance, the mean MAE of each combination with its standard error and the paired difference
//! to MaxEnt (same simulation, same test set, fit and pilots) with the difference's standard
//! error; the default-change rule of the planner evaluated on it; `acquisition.csv`, the printed
//! table and `acquisition.svg` (MaxEnt and the best few combinations).
//!
//! Owns the experiment's settings and its paired statistics; the simulations are `protocol`'s
//! and the drawing is `svg`'s. Numbers are written with fixed decimals, so one seed gives
//! byte-identical files whatever `--threads`.

use std::fmt::Write as _;

use super::output::{ExperimentOutput, fixed6, mae_at, push_csv_line};
use super::protocol::Setting;
use crate::plan::{Criterion, Selection, Strategy};

/// The experiment's name (the `experiment` column of the outputs).
pub const NAME: &str = "acquisition";

/// Simulations when `--sims` is not given.
pub const DEFAULT_SIMS: usize = 200;

/// The paper's MaxEnt, the baseline every difference is taken against.
pub const BASELINE: (Selection, Criterion) = (Selection::MaxVariance, Criterion::Entropy);

/// Combinations drawn in the figure besides MaxEnt (the best by MAE at the final distance).
const FIGURE_BEST: usize = 3;

/// A new default must beat MaxEnt by this many paired SE at the final distance ...
const BEAT_SE: f64 = 3.0;
/// ... and be worse by no more than this many paired SE at any distance from `RULE_FROM` on.
const WORSE_SE: f64 = 2.0;
const RULE_FROM: usize = 50;

/// The name a combination is reported under: `selection/criterion`.
pub fn setting_name(selection: Selection, criterion: Criterion) -> String {
    format!("{}/{}", selection.name(), criterion.name())
}

/// Every selection x criterion as a max-entropy-strategy setting, MaxEnt first.
pub fn settings(mobile_std: f64) -> Vec<(String, Setting)> {
    let selections = [
        Selection::MaxVariance,
        Selection::MutualInformation,
        Selection::VarianceReduction,
    ];
    let criteria = [
        Criterion::Entropy,
        Criterion::MutualInformation,
        Criterion::VarianceReduction,
    ];
    selections
        .iter()
        .flat_map(|&s| criteria.iter().map(move |&c| (s, c)))
        .map(|(selection, criterion)| {
            (
                setting_name(selection, criterion),
                Setting {
                    strategy: Strategy::MaxEntropy,
                    mobile_std,
                    slack: 0,
                    acquisition: Some((selection, criterion)),
                },
            )
        })
        .collect()
}

/// One combination at one recorded distance.
#[derive(Clone, Debug, PartialEq)]
pub struct PairedPoint {
    /// Cells travelled.
    pub distance: usize,
    /// Simulations with a value at this distance (for this setting and MaxEnt).
    pub sims: usize,
    /// Mean MAE.
    pub mae_mean: f64,
    /// Standard error of the mean MAE.
    pub mae_se: f64,
    /// Mean of (this setting's MAE - MaxEnt's MAE) over the same simulations.
    pub diff_mean: f64,
    /// Standard error of that paired difference.
    pub diff_se: f64,
}

/// One combination's curve of paired points.
#[derive(Clone, Debug, PartialEq)]
pub struct PairedCurve {
    /// The setting's name.
    pub setting: String,
    /// Per recorded distance, ascending.
    pub points: Vec<PairedPoint>,
}

impl PairedCurve {
    /// The point at `distance`, if recorded.
    pub fn at(&self, distance: usize) -> Option<&PairedPoint> {
        self.points.iter().find(|p| p.distance == distance)
    }
}

/// Mean and standard error of the mean (sample std / sqrt n; 0 below two values).
pub(crate) fn mean_se(values: &[f64]) -> (f64, f64) {
    let n = values.len();
    if n == 0 {
        return (0.0, 0.0);
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    if n < 2 {
        return (mean, 0.0);
    }
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
    (mean, (var.max(0.0) / n as f64).sqrt())
}

/// The paired curves of the acquisition experiment (None for any other experiment or without
/// the MaxEnt setting).
pub fn paired(exp: &ExperimentOutput) -> Option<Vec<PairedCurve>> {
    if exp.experiment != NAME {
        return None;
    }
    let base_name = setting_name(BASELINE.0, BASELINE.1);
    let base = exp.settings.iter().find(|s| s.name == base_name)?;
    let mut distances: Vec<usize> = base
        .curves
        .iter()
        .flat_map(|c| c.iter().map(|p| p.distance))
        .collect();
    distances.sort_unstable();
    distances.dedup();
    Some(
        exp.settings
            .iter()
            .map(|s| PairedCurve {
                setting: s.name.clone(),
                points: distances
                    .iter()
                    .map(|&d| {
                        let pairs: Vec<(f64, f64)> = s
                            .curves
                            .iter()
                            .zip(&base.curves)
                            .filter_map(|(c, b)| Some((mae_at(c, d)?, mae_at(b, d)?)))
                            .collect();
                        let maes: Vec<f64> = pairs.iter().map(|p| p.0).collect();
                        let diffs: Vec<f64> = pairs.iter().map(|p| p.0 - p.1).collect();
                        let (mae_mean, mae_se) = mean_se(&maes);
                        let (diff_mean, diff_se) = mean_se(&diffs);
                        PairedPoint {
                            distance: d,
                            sims: pairs.len(),
                            mae_mean,
                            mae_se,
                            diff_mean,
                            diff_se,
                        }
                    })
                    .collect(),
            })
            .collect(),
    )
}

/// Whether a combination passes the default-change rule: at the final distance its paired
/// difference to MaxEnt is at most -3 SE, and at no recorded distance from 50 on is it worse
/// than +2 SE.
pub fn passes_default_rule(curve: &PairedCurve, final_distance: usize) -> bool {
    let Some(end) = curve.at(final_distance) else {
        return false;
    };
    let beats = end.diff_mean <= -BEAT_SE * end.diff_se && end.diff_mean < 0.0;
    let never_worse = curve
        .points
        .iter()
        .filter(|p| p.distance >= RULE_FROM && p.distance <= final_distance)
        .all(|p| p.diff_mean <= WORSE_SE * p.diff_se);
    beats && never_worse
}

/// The smallest distance at which a curve's mean MAE reaches `target` (linear between recorded
/// points), if it does.
pub fn distance_to_reach(curve: &PairedCurve, target: f64) -> Option<f64> {
    let mut prev: Option<&PairedPoint> = None;
    for p in &curve.points {
        if p.mae_mean <= target {
            return Some(match prev {
                Some(q) if q.mae_mean > p.mae_mean => {
                    let t = (q.mae_mean - target) / (q.mae_mean - p.mae_mean);
                    q.distance as f64 + t * (p.distance - q.distance) as f64
                }
                _ => p.distance as f64,
            });
        }
        prev = Some(p);
    }
    None
}

/// `acquisition.csv`: setting,distance,sims,mae_mean,mae_se,diff_mean,diff_se.
pub fn csv(curves: &[PairedCurve]) -> String {
    let mut out = String::from("setting,distance,sims,mae_mean,mae_se,diff_mean,diff_se\n");
    for c in curves {
        for p in &c.points {
            push_csv_line(
                &mut out,
                &[
                    &c.setting,
                    &p.distance,
                    &p.sims,
                    &fixed6(p.mae_mean),
                    &fixed6(p.mae_se),
                    &fixed6(p.diff_mean),
                    &fixed6(p.diff_se),
                ],
            );
        }
    }
    out
}

/// The distances the printed table shows: every 50 units and the final one.
fn table_distances(final_distance: usize) -> Vec<usize> {
    let mut d: Vec<usize> = (1..)
        .map(|k| k * 50)
        .take_while(|&d| d < final_distance)
        .collect();
    d.push(final_distance);
    d
}

/// The printed table: per combination, MAE (SE) at the final distance, the paired difference to
/// MaxEnt (SE) at every 50 units, the distance at which it reaches MaxEnt's final MAE, and
/// whether it passes the default-change rule; then the best combination and the verdict.
pub fn table(curves: &[PairedCurve], final_distance: usize) -> String {
    let mut out = String::new();
    let base_name = setting_name(BASELINE.0, BASELINE.1);
    let Some(base) = curves.iter().find(|c| c.setting == base_name) else {
        return out;
    };
    let target = base.at(final_distance).map(|p| p.mae_mean);
    let ds = table_distances(final_distance);
    let _ = write!(
        out,
        "{:<38} {:>5} {:>14}",
        "acquisition (selection/criterion)", "sims", "MAE (se)"
    );
    for d in &ds {
        let _ = write!(out, " {:>16}", format!("diff@{d} (se)"));
    }
    let _ = writeln!(out, " {:>12} {:>6}", "to MaxEnt's", "rule");
    for c in curves {
        let end = c.at(final_distance);
        let _ = write!(
            out,
            "{:<38} {:>5} {:>14}",
            c.setting,
            end.map_or(0, |p| p.sims),
            end.map_or("-".into(), |p| format!(
                "{:.3} ({:.3})",
                p.mae_mean, p.mae_se
            ))
        );
        for &d in &ds {
            let cell = match c.at(d) {
                Some(p) if c.setting != base_name => {
                    format!("{:+.3} ({:.3})", p.diff_mean, p.diff_se)
                }
                Some(_) => "0".into(),
                None => "-".into(),
            };
            let _ = write!(out, " {cell:>16}");
        }
        let reach = target
            .and_then(|t| distance_to_reach(c, t))
            .map_or("-".into(), |d| format!("{d:.0}"));
        let rule = if c.setting == base_name {
            "base"
        } else if passes_default_rule(c, final_distance) {
            "yes"
        } else {
            "no"
        };
        let _ = writeln!(out, " {reach:>12} {rule:>6}");
    }
    let best = best_combinations(curves, final_distance, 1);
    if let Some(b) = best
        .first()
        .and_then(|n| curves.iter().find(|c| &c.setting == n))
        && let Some(p) = b.at(final_distance)
    {
        let base_mae = target.unwrap_or(0.0);
        let _ = writeln!(
            out,
            "best at {final_distance}: {} ({:+.3} +- {:.3} vs MaxEnt's {:.3}, {:+.1} %); default-change rule (-{BEAT_SE} SE at {final_distance}, never +{WORSE_SE} SE from {RULE_FROM}): {}",
            b.setting,
            p.diff_mean,
            p.diff_se,
            base_mae,
            if base_mae > 0.0 {
                100.0 * p.diff_mean / base_mae
            } else {
                0.0
            },
            if passes_default_rule(b, final_distance) {
                "passed"
            } else {
                "not passed"
            }
        );
    }
    out
}

/// The `count` combinations other than MaxEnt with the lowest mean MAE at the final distance
/// (ties: report order).
pub fn best_combinations(
    curves: &[PairedCurve],
    final_distance: usize,
    count: usize,
) -> Vec<String> {
    let base_name = setting_name(BASELINE.0, BASELINE.1);
    let mut ranked: Vec<(f64, usize)> = curves
        .iter()
        .enumerate()
        .filter(|(_, c)| c.setting != base_name)
        .filter_map(|(i, c)| Some((c.at(final_distance)?.mae_mean, i)))
        .collect();
    ranked.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    ranked
        .into_iter()
        .take(count)
        .map(|(_, i)| curves[i].setting.clone())
        .collect()
}

/// The experiment restricted to MaxEnt and the best few combinations, for the figure.
pub fn figure_experiment(exp: &ExperimentOutput, curves: &[PairedCurve]) -> ExperimentOutput {
    let base_name = setting_name(BASELINE.0, BASELINE.1);
    let mut keep = vec![base_name];
    keep.extend(best_combinations(curves, exp.distance, FIGURE_BEST));
    ExperimentOutput {
        experiment: exp.experiment.clone(),
        distance: exp.distance,
        settings: keep
            .iter()
            .filter_map(|name| exp.settings.iter().find(|s| &s.name == name).cloned())
            .collect(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::output::{CurvePoint, SettingResults};

    fn curve(maes: &[f64]) -> Vec<CurvePoint> {
        maes.iter()
            .enumerate()
            .map(|(i, &mae)| CurvePoint {
                distance: i * 50,
                mae,
                samples: i,
            })
            .collect()
    }

    fn exp() -> ExperimentOutput {
        let base = setting_name(BASELINE.0, BASELINE.1);
        let other = setting_name(Selection::VarianceReduction, Criterion::Entropy);
        ExperimentOutput {
            experiment: NAME.into(),
            distance: 100,
            settings: vec![
                SettingResults {
                    name: base,
                    paper: None,
                    curves: vec![curve(&[8.0, 6.0, 5.0]), curve(&[8.0, 6.5, 5.5])],
                },
                SettingResults {
                    name: other,
                    paper: None,
                    curves: vec![curve(&[8.0, 5.0, 4.0]), curve(&[8.0, 5.5, 4.4])],
                },
            ],
        }
    }

    #[test]
    fn paired_differences_and_their_standard_errors() {
        let curves = paired(&exp()).unwrap();
        assert_eq!(curves.len(), 2);
        let p = curves[1].at(100).unwrap();
        assert_eq!(p.sims, 2);
        assert!((p.mae_mean - 4.2).abs() < 1e-12);
        // diffs -1.0 and -1.1: mean -1.05, sample std 0.0707.., se 0.05
        assert!((p.diff_mean + 1.05).abs() < 1e-12);
        assert!((p.diff_se - 0.05).abs() < 1e-12);
        assert_eq!(curves[0].at(100).unwrap().diff_mean, 0.0);
        assert!(passes_default_rule(&curves[1], 100));
        assert!(!passes_default_rule(&curves[0], 100));
        // MaxEnt's final 5.25 is reached between 0 (8.0) and 50 (5.25).
        let d = distance_to_reach(&curves[1], 5.25).unwrap();
        assert!((d - 50.0).abs() < 1e-9, "{d}");
        let text = table(&curves, 100);
        assert!(text.contains("-1.050 (0.050)"), "{text}");
        assert!(text.contains("passed"), "{text}");
        let lines = csv(&curves);
        assert_eq!(
            lines.lines().next(),
            Some("setting,distance,sims,mae_mean,mae_se,diff_mean,diff_se")
        );
        assert_eq!(lines.lines().count(), 1 + 2 * 3);
        assert_eq!(figure_experiment(&exp(), &curves).settings.len(), 2);
    }

    #[test]
    fn nine_combinations_maxent_first() {
        let s = settings(2.5);
        assert_eq!(s.len(), 9);
        assert_eq!(s[0].0, "max_variance/entropy");
        assert_eq!(s[0].1.acquisition, Some(BASELINE));
        let mut keys: Vec<String> = s.iter().map(|(_, st)| st.key()).collect();
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), 9);
    }
}
