//! Simulator outputs: `curves.csv` (one line per recorded point), `summary.csv` (mean and std of
//! the MAE at the final distance per setting, with the paper's number) and the printed table.
//!
//! Owns the result types the writers read and the statistics; it does not run simulations.
//! Numbers are written deterministically (shortest round-trip form for curves, fixed decimals for
//! the summary), so one seed gives byte-identical files. Std is the population std (numpy's
//! default, as the paper's code used).

use std::collections::BTreeMap;
use std::fmt::Write as _;

/// One recorded point of a simulation: the test-set MAE after `distance` units of travel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CurvePoint {
    /// Cells travelled since the start (0 = after the pilots, before the first batch).
    pub distance: usize,
    /// Mean absolute error of the posterior mean over the test plots, in target units.
    pub mae: f64,
    /// Readings in the model (pilots included) at that distance.
    pub samples: usize,
}

/// A number the paper reports: mean (std) over its 20 simulations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperValue {
    /// Mean MAE over the paper's simulations.
    pub mean: f64,
    /// Std of the MAE over the paper's simulations.
    pub std: f64,
}

/// All simulations of one setting (e.g. `max_entropy`, `k=5`, `slack=10`).
#[derive(Clone, Debug, PartialEq)]
pub struct SettingResults {
    /// The name the setting is reported under (the `setting` column of the outputs).
    pub name: String,
    /// The paper's number for the setting; None when it gives none or the run's conditions
    /// differ from the paper's.
    pub paper: Option<PaperValue>,
    /// One curve per simulation, simulation order.
    pub curves: Vec<Vec<CurvePoint>>,
}

/// One experiment's results.
#[derive(Clone, Debug, PartialEq)]
pub struct ExperimentOutput {
    /// `strategies`, `noise-ratio` or `slack`.
    pub experiment: String,
    /// The distance budget (the final recorded distance).
    pub distance: usize,
    /// The experiment's settings, in report order.
    pub settings: Vec<SettingResults>,
}

/// One line of `summary.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct SummaryRow {
    /// `strategies`, `noise-ratio` or `slack`.
    pub experiment: String,
    /// The setting's name (e.g. `max_entropy`, `k=5`).
    pub setting: String,
    /// Simulations with a recorded MAE at `distance`.
    pub sims: usize,
    /// The distance the MAE is taken at (the experiment's budget).
    pub distance: usize,
    /// Mean MAE at `distance` over the simulations.
    pub mae_mean: f64,
    /// Population std of the MAE at `distance` over the simulations.
    pub mae_std: f64,
    /// The paper's number for the setting, if any (see [`SettingResults::paper`]).
    pub paper: Option<PaperValue>,
}

/// Mean and population std; (0, 0) for no values.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (0.0, 0.0);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n;
    (mean, var.max(0.0).sqrt())
}

/// MAE of one curve at the largest recorded distance <= `distance`.
pub fn mae_at(curve: &[CurvePoint], distance: usize) -> Option<f64> {
    curve
        .iter()
        .filter(|p| p.distance <= distance)
        .max_by_key(|p| p.distance)
        .map(|p| p.mae)
}

/// Per recorded distance: (distance, mean MAE, std MAE, mean samples) over the simulations.
pub fn band(setting: &SettingResults) -> Vec<(usize, f64, f64, f64)> {
    let mut by_distance: BTreeMap<usize, (Vec<f64>, Vec<f64>)> = BTreeMap::new();
    for curve in &setting.curves {
        for p in curve {
            let e = by_distance.entry(p.distance).or_default();
            e.0.push(p.mae);
            e.1.push(p.samples as f64);
        }
    }
    by_distance
        .into_iter()
        .map(|(d, (maes, samples))| {
            let (m, s) = mean_std(&maes);
            (d, m, s, mean_std(&samples).0)
        })
        .collect()
}

/// The summary rows of an experiment (MAE at its final distance).
pub fn summarize(exp: &ExperimentOutput) -> Vec<SummaryRow> {
    exp.settings
        .iter()
        .map(|s| {
            let finals: Vec<f64> = s
                .curves
                .iter()
                .filter_map(|c| mae_at(c, exp.distance))
                .collect();
            let (mae_mean, mae_std) = mean_std(&finals);
            SummaryRow {
                experiment: exp.experiment.clone(),
                setting: s.name.clone(),
                sims: finals.len(),
                distance: exp.distance,
                mae_mean,
                mae_std,
                paper: s.paper,
            }
        })
        .collect()
}

/// Appends one CSV line: the fields' `Display` forms joined by commas, then a newline. Every
/// CSV the simulator writes goes through it (no field needs quoting: names are identifiers).
pub fn push_csv_line(out: &mut String, fields: &[&dyn std::fmt::Display]) {
    for (i, field) in fields.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        let _ = write!(out, "{field}");
    }
    out.push('\n');
}

/// `v` with six decimals, the fixed form of the summaries' statistics.
pub fn fixed6(v: f64) -> String {
    format!("{v:.6}")
}

/// `curves.csv`: experiment,setting,sim,distance,mae,samples.
pub fn curves_csv(experiments: &[ExperimentOutput]) -> String {
    let mut out = String::from("experiment,setting,sim,distance,mae,samples\n");
    for exp in experiments {
        for s in &exp.settings {
            for (sim, curve) in s.curves.iter().enumerate() {
                for p in curve {
                    push_csv_line(
                        &mut out,
                        &[
                            &exp.experiment,
                            &s.name,
                            &sim,
                            &p.distance,
                            &p.mae,
                            &p.samples,
                        ],
                    );
                }
            }
        }
    }
    out
}

/// `summary.csv`: experiment,setting,sims,distance,mae_mean,mae_std,paper_mae (empty when the
/// paper gives no number for the setting).
pub fn summary_csv(rows: &[SummaryRow]) -> String {
    let mut out = String::from("experiment,setting,sims,distance,mae_mean,mae_std,paper_mae\n");
    for r in rows {
        let paper = r
            .paper
            .map(|p| format!("{:.2}", p.mean))
            .unwrap_or_default();
        push_csv_line(
            &mut out,
            &[
                &r.experiment,
                &r.setting,
                &r.sims,
                &r.distance,
                &fixed6(r.mae_mean),
                &fixed6(r.mae_std),
                &paper,
            ],
        );
    }
    out
}

/// The printed table: MAE mean (std) at the final distance, the paper's value beside it, and
/// whether the difference exceeds the paper's std.
pub fn format_table(rows: &[SummaryRow]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<12} {:<14} {:>5} {:>8} {:>16} {:>14} {:>8}",
        "experiment", "setting", "sims", "distance", "MAE mean (std)", "paper", "diff"
    );
    for r in rows {
        let ours = format!("{:.2} ({:.2})", r.mae_mean, r.mae_std);
        let (paper, diff) = match r.paper {
            Some(p) => {
                let d = r.mae_mean - p.mean;
                let flag = if d.abs() > p.std { " *" } else { "" };
                (
                    format!("{:.2} ({:.2})", p.mean, p.std),
                    format!("{d:+.2}{flag}"),
                )
            }
            None => ("-".to_string(), String::new()),
        };
        let _ = writeln!(
            out,
            "{:<12} {:<14} {:>5} {:>8} {:>16} {:>14} {:>8}",
            r.experiment, r.setting, r.sims, r.distance, ours, paper, diff
        );
    }
    if rows.iter().any(|r| r.paper.is_some()) {
        out.push_str("(* = differs from the paper's mean by more than the paper's std)\n");
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(distance: usize, mae: f64, samples: usize) -> CurvePoint {
        CurvePoint {
            distance,
            mae,
            samples,
        }
    }

    fn sample() -> ExperimentOutput {
        ExperimentOutput {
            experiment: "slack".into(),
            distance: 20,
            settings: vec![SettingResults {
                name: "slack=0".into(),
                paper: Some(PaperValue {
                    mean: 4.22,
                    std: 0.58,
                }),
                curves: vec![
                    vec![pt(0, 9.0, 5), pt(10, 6.0, 8), pt(20, 4.0, 12)],
                    vec![pt(0, 9.0, 5), pt(10, 5.0, 9), pt(20, 6.0, 13)],
                ],
            }],
        }
    }

    #[test]
    fn statistics_are_population_mean_and_std() {
        assert_eq!(mean_std(&[4.0, 6.0]), (5.0, 1.0));
        assert_eq!(mean_std(&[]), (0.0, 0.0));
        let b = band(&sample().settings[0]);
        assert_eq!(b.len(), 3);
        assert_eq!(b[1], (10, 5.5, 0.5, 8.5));
        assert_eq!(mae_at(&sample().settings[0].curves[0], 15), Some(6.0));
    }

    #[test]
    fn files_have_headers_and_one_line_per_point() {
        let exp = sample();
        let curves = curves_csv(std::slice::from_ref(&exp));
        let lines: Vec<&str> = curves.lines().collect();
        assert_eq!(lines[0], "experiment,setting,sim,distance,mae,samples");
        assert_eq!(lines.len(), 7);
        assert_eq!(lines[6], "slack,slack=0,1,20,6,13");
        let rows = summarize(&exp);
        assert_eq!(rows[0].mae_mean, 5.0);
        assert_eq!(rows[0].sims, 2);
        let summary = summary_csv(&rows);
        assert_eq!(
            summary.lines().nth(1),
            Some("slack,slack=0,2,20,5.000000,1.000000,4.22")
        );
        let table = format_table(&rows);
        assert!(table.contains("5.00 (1.00)"), "{table}");
        assert!(table.contains("4.22 (0.58)"), "{table}");
        assert!(table.contains("+0.78 *"), "{table}");
    }
}
