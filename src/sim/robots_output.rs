//! Outputs of the robot-team experiment: `robots.csv` (every run's MAE against time and against
//! total distance), `robots_summary.csv` and the printed table (per robot count and mode: the
//! targets' statistics, waits and conflicts), and `robots.svg` (mean MAE against time and
//! against total distance, 1..k robots, both modes).
//!
//! Owns the statistics of the targets and their pairing (see [`summarize`]) and the writers; it
//! runs nothing. Numbers are formatted deterministically, so one seed gives byte-identical files.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use super::output::{fixed6, push_csv_line};
use super::robots::{Coordination, TeamPoint, TeamRun};
use super::svg::{
    BOTTOM, COLOURS, LEFT, PANEL_HEIGHT, RIGHT, TOP, WIDTH, escape, nice_step, tick_label, unit_of,
};

/// Mean and standard error (sample std / sqrt(n)) of paired or per-simulation values.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MeanSe {
    /// Mean over the simulations.
    pub mean: f64,
    /// Sample standard deviation / sqrt(n) (0 for n < 2).
    pub se: f64,
    /// Number of simulations.
    pub n: usize,
}

impl MeanSe {
    /// Of `values` (None when there are none).
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let n = values.len() as f64;
        let mean = values.iter().sum::<f64>() / n;
        let se = if values.len() < 2 {
            0.0
        } else {
            let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
            (var.max(0.0) / n).sqrt()
        };
        Some(Self {
            mean,
            se,
            n: values.len(),
        })
    }

    /// mean / se, the paired difference in standard errors (0 when se is 0).
    pub fn z(&self) -> f64 {
        if self.se > 0.0 {
            self.mean / self.se
        } else {
            0.0
        }
    }
}

/// One row of the summary: a robot count in one mode over all simulations.
#[derive(Clone, Debug, PartialEq)]
pub struct TeamSummary {
    /// The mode.
    pub coordination: Coordination,
    /// Number of robots.
    pub robots: usize,
    /// Simulations.
    pub sims: usize,
    /// The simulated time T (also the total distance the modes are compared at).
    pub horizon: usize,
    /// MAE at time T.
    pub mae_at_time: MeanSe,
    /// MAE at total distance T, over the runs that drove that far.
    pub mae_at_distance: Option<MeanSe>,
    /// Per simulation, the first recorded time the run's MAE is <= that simulation's 1-robot
    /// MAE at T, as a share of T (a run that never gets there counts as 1); None without a
    /// 1-robot run.
    pub reach_share: Option<MeanSe>,
    /// Runs that never reached their simulation's 1-robot MAE at T.
    pub unreached: usize,
    /// The first recorded time the mean curve is <= the mean 1-robot MAE at T, as a share of T.
    pub mean_curve_share: Option<f64>,
    /// `none` minus `team` MAE at total distance T, paired per simulation (positive: the team
    /// is better); only on `team` rows when `none` ran too.
    pub vs_none_at_distance: Option<MeanSe>,
    /// `none` minus `team` MAE at time T, paired per simulation.
    pub vs_none_at_time: Option<MeanSe>,
    /// Mean total distance driven by T.
    pub total_distance: f64,
    /// Mean plans per run.
    pub plans: f64,
    /// Mean waits per run.
    pub waits: f64,
    /// Time steps x robot pairs in one corridor segment, summed over the runs.
    pub segment_conflicts: usize,
    /// Static plots planned by two active plans, summed over the runs.
    pub static_conflicts: usize,
}

/// MAE of a curve at the largest recorded x <= `x`, if the curve reaches `x`.
fn value_at(curve: &[TeamPoint], x: usize) -> Option<f64> {
    if curve.last().is_none_or(|p| p.x < x) {
        return None;
    }
    curve
        .iter()
        .filter(|p| p.x <= x)
        .max_by_key(|p| p.x)
        .map(|p| p.mae)
}

/// The first recorded time at which the curve is <= `target`.
fn first_time_at_most(curve: &[TeamPoint], target: f64) -> Option<usize> {
    curve.iter().find(|p| p.mae <= target).map(|p| p.x)
}

/// Mean MAE per x over `runs`, at the x every run has recorded.
fn mean_curve(curves: &[&[TeamPoint]]) -> Vec<(usize, f64)> {
    let mut by_x: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
    for c in curves {
        for p in c.iter() {
            by_x.entry(p.x).or_default().push(p.mae);
        }
    }
    by_x.into_iter()
        .filter(|(_, v)| v.len() == curves.len())
        .map(|(x, v)| (x, v.iter().sum::<f64>() / v.len() as f64))
        .collect()
}

/// The summary rows, in (mode, robots) order of first appearance. The time-to-reach share is
/// paired per simulation: the reference is simulation i's own 1-robot MAE at T (the
/// coordinated run; with one robot both modes are the same), and the share is the first
/// recorded time the k-robot curve of simulation i is at or below it.
pub fn summarize(runs: &[TeamRun], horizon: usize) -> Vec<TeamSummary> {
    let mut groups: Vec<(Coordination, usize)> = Vec::new();
    for r in runs {
        if !groups.contains(&(r.coordination, r.robots)) {
            groups.push((r.coordination, r.robots));
        }
    }
    let find = |mode: Coordination, robots: usize, sim: usize| {
        runs.iter()
            .find(|r| r.coordination == mode && r.robots == robots && r.sim == sim)
    };
    let reference = |sim: usize| {
        find(Coordination::Team, 1, sim)
            .or_else(|| find(Coordination::None, 1, sim))
            .and_then(|r| value_at(&r.by_time, horizon))
    };
    let one_robot: Vec<&[TeamPoint]> = runs
        .iter()
        .filter(|r| r.robots == 1)
        .filter(|r| {
            r.coordination == Coordination::Team || find(Coordination::Team, 1, r.sim).is_none()
        })
        .map(|r| r.by_time.as_slice())
        .collect();
    let mean_reference = value_at_mean(&mean_curve(&one_robot), horizon);
    groups
        .into_iter()
        .map(|(mode, robots)| {
            let group: Vec<&TeamRun> = runs
                .iter()
                .filter(|r| r.coordination == mode && r.robots == robots)
                .collect();
            let at_time: Vec<f64> = group
                .iter()
                .filter_map(|r| value_at(&r.by_time, horizon))
                .collect();
            let at_distance: Vec<f64> = group
                .iter()
                .filter_map(|r| value_at(&r.by_distance, horizon))
                .collect();
            let mut shares = Vec::new();
            let mut unreached = 0;
            for r in &group {
                let Some(target) = reference(r.sim) else {
                    continue;
                };
                match first_time_at_most(&r.by_time, target) {
                    Some(t) => shares.push(t as f64 / horizon as f64),
                    None => {
                        unreached += 1;
                        shares.push(1.0);
                    }
                }
            }
            let curves: Vec<&[TeamPoint]> = group.iter().map(|r| r.by_time.as_slice()).collect();
            let mean_curve_share = mean_reference.and_then(|target| {
                mean_curve(&curves)
                    .iter()
                    .find(|(_, m)| *m <= target)
                    .map(|(t, _)| *t as f64 / horizon as f64)
            });
            let paired = |pick: &dyn Fn(&TeamRun) -> Option<f64>| {
                if mode != Coordination::Team {
                    return None;
                }
                let diffs: Vec<f64> = group
                    .iter()
                    .filter_map(|r| {
                        let none = find(Coordination::None, robots, r.sim)?;
                        Some(pick(none)? - pick(r)?)
                    })
                    .collect();
                MeanSe::of(&diffs)
            };
            let n = group.len().max(1) as f64;
            TeamSummary {
                coordination: mode,
                robots,
                sims: group.len(),
                horizon,
                mae_at_time: MeanSe::of(&at_time).unwrap_or(MeanSe {
                    mean: 0.0,
                    se: 0.0,
                    n: 0,
                }),
                mae_at_distance: MeanSe::of(&at_distance),
                reach_share: MeanSe::of(&shares),
                unreached,
                mean_curve_share,
                vs_none_at_distance: paired(&|r| value_at(&r.by_distance, horizon)),
                vs_none_at_time: paired(&|r| value_at(&r.by_time, horizon)),
                total_distance: group.iter().map(|r| r.total_distance as f64).sum::<f64>() / n,
                plans: group.iter().map(|r| r.plans.len() as f64).sum::<f64>() / n,
                waits: group.iter().map(|r| r.waits as f64).sum::<f64>() / n,
                segment_conflicts: group.iter().map(|r| r.segment_conflicts).sum(),
                static_conflicts: group.iter().map(|r| r.static_conflicts).sum(),
            }
        })
        .collect()
}

fn value_at_mean(curve: &[(usize, f64)], x: usize) -> Option<f64> {
    curve.iter().rev().find(|(cx, _)| *cx <= x).map(|(_, m)| *m)
}

/// `robots.csv`: coordination,robots,sim,axis,x,mae,samples (axis `time` or `distance`).
pub fn robots_csv(runs: &[TeamRun]) -> String {
    let mut out = String::from("coordination,robots,sim,axis,x,mae,samples\n");
    for r in runs {
        for (axis, curve) in [("time", &r.by_time), ("distance", &r.by_distance)] {
            for p in curve {
                push_csv_line(
                    &mut out,
                    &[
                        &r.coordination.name(),
                        &r.robots,
                        &r.sim,
                        &axis,
                        &p.x,
                        &p.mae,
                        &p.samples,
                    ],
                );
            }
        }
    }
    out
}

fn opt6(v: Option<f64>) -> String {
    v.map(fixed6).unwrap_or_default()
}

/// `robots_summary.csv`, one line per summary row (empty fields where a statistic does not
/// apply).
pub fn summary_csv(rows: &[TeamSummary]) -> String {
    let mut out = String::from(
        "coordination,robots,sims,horizon,mae_time_mean,mae_time_se,mae_distance_mean,\
         mae_distance_se,reach_share_mean,reach_share_se,unreached,mean_curve_share,\
         none_minus_team_distance,none_minus_team_distance_se,none_minus_team_time,\
         none_minus_team_time_se,total_distance,plans,waits,segment_conflicts,static_conflicts\n",
    );
    for r in rows {
        let fixed3 = |v: f64| format!("{v:.3}");
        push_csv_line(
            &mut out,
            &[
                &r.coordination.name(),
                &r.robots,
                &r.sims,
                &r.horizon,
                &fixed6(r.mae_at_time.mean),
                &fixed6(r.mae_at_time.se),
                &opt6(r.mae_at_distance.map(|m| m.mean)),
                &opt6(r.mae_at_distance.map(|m| m.se)),
                &opt6(r.reach_share.map(|m| m.mean)),
                &opt6(r.reach_share.map(|m| m.se)),
                &r.unreached,
                &opt6(r.mean_curve_share),
                &opt6(r.vs_none_at_distance.map(|m| m.mean)),
                &opt6(r.vs_none_at_distance.map(|m| m.se)),
                &opt6(r.vs_none_at_time.map(|m| m.mean)),
                &opt6(r.vs_none_at_time.map(|m| m.se)),
                &fixed3(r.total_distance),
                &fixed3(r.plans),
                &fixed3(r.waits),
                &r.segment_conflicts,
                &r.static_conflicts,
            ],
        );
    }
    out
}

fn mean_se_text(m: Option<MeanSe>, scale: f64, decimals: usize) -> String {
    match m {
        Some(m) => format!(
            "{:.decimals$} ({:.decimals$})",
            m.mean * scale,
            m.se * scale
        ),
        None => "-".into(),
    }
}

/// The printed table.
pub fn format_table(rows: &[TeamSummary]) -> String {
    let horizon = rows.first().map_or(0, |r| r.horizon);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<5} {:>6} {:>5} {:>14} {:>14} {:>15} {:>6} {:>14} {:>8} {:>6} {:>6} {:>8} {:>8}",
        "mode",
        "robots",
        "sims",
        format!("MAE t={horizon}"),
        format!("MAE d={horizon}"),
        "reach % (SE)",
        "mean %",
        "none-team d",
        "z",
        "plans",
        "waits",
        "seg.conf",
        "stat.conf"
    );
    for r in rows {
        let reach = match r.reach_share {
            Some(m) => format!(
                "{:.1} ({:.1}){}",
                100.0 * m.mean,
                100.0 * m.se,
                if r.unreached > 0 {
                    format!(" {}x", r.unreached)
                } else {
                    String::new()
                }
            ),
            None => "-".into(),
        };
        let _ = writeln!(
            out,
            "{:<5} {:>6} {:>5} {:>14} {:>14} {:>15} {:>6} {:>14} {:>8} {:>6.1} {:>6.1} {:>8} {:>8}",
            r.coordination.name(),
            r.robots,
            r.sims,
            mean_se_text(Some(r.mae_at_time), 1.0, 3),
            mean_se_text(r.mae_at_distance, 1.0, 3),
            reach,
            r.mean_curve_share
                .map(|s| format!("{:.1}", 100.0 * s))
                .unwrap_or_else(|| "-".into()),
            mean_se_text(r.vs_none_at_distance, 1.0, 3),
            r.vs_none_at_distance
                .map(|m| format!("{:.1}", m.z()))
                .unwrap_or_else(|| "-".into()),
            r.plans,
            r.waits,
            r.segment_conflicts,
            r.static_conflicts,
        );
    }
    let _ = writeln!(
        out,
        "(MAE: mean (SE) over the simulations at time {horizon} and at total distance {horizon}; \
         reach %: per simulation, the first recorded time the MAE is at or below that \
         simulation's 1-robot MAE at time {horizon}, in % of {horizon}, mean (paired SE), Nx = \
         N runs that never got there, counted as 100 %; mean %: the same for the mean curves; \
         none-team d: paired MAE difference at total distance {horizon}, z = mean / SE)"
    );
    out
}

/// One line of the figure: mode, robot count, (x, mean MAE) points.
type Series = (Coordination, usize, Vec<(usize, f64)>);

/// `robots.svg`: mean MAE against time (top) and against total distance (bottom), one colour
/// per robot count, solid coordinated, dashed `none`, the 1-robot MAE at T as a grey line.
pub fn render_svg(runs: &[TeamRun], horizon: usize, target: &str) -> String {
    let mut groups: Vec<(Coordination, usize)> = Vec::new();
    for r in runs {
        if !groups.contains(&(r.coordination, r.robots)) {
            groups.push((r.coordination, r.robots));
        }
    }
    let mut counts: Vec<usize> = groups.iter().map(|g| g.1).collect();
    counts.sort_unstable();
    counts.dedup();
    let series = |time: bool| -> Vec<Series> {
        groups
            .iter()
            .map(|&(mode, k)| {
                let curves: Vec<&[TeamPoint]> = runs
                    .iter()
                    .filter(|r| r.coordination == mode && r.robots == k)
                    .map(|r| {
                        if time {
                            r.by_time.as_slice()
                        } else {
                            r.by_distance.as_slice()
                        }
                    })
                    .collect();
                (mode, k, mean_curve(&curves))
            })
            .collect()
    };
    let by_time = series(true);
    let reference = by_time
        .iter()
        .find(|(m, k, _)| *k == 1 && *m == Coordination::Team)
        .or_else(|| by_time.iter().find(|(_, k, _)| *k == 1))
        .and_then(|(_, _, c)| value_at_mean(c, horizon));
    let by_distance = series(false);
    let height = 2.0 * PANEL_HEIGHT;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" viewBox="0 0 {WIDTH} {height}" font-family="Helvetica, Arial, sans-serif" font-size="13">"#
    );
    let _ = writeln!(
        s,
        r#"<rect x="0" y="0" width="{WIDTH}" height="{height}" fill="white"/>"#
    );
    let sims = runs.iter().map(|r| r.sim + 1).max().unwrap_or(0);
    let unit = unit_of(target);
    panel(
        &mut s,
        &by_time,
        &counts,
        reference,
        0.0,
        &format!("Test-set MAE against elapsed time, mean of {sims} simulations"),
        "time steps (one cell per step per robot)",
        &unit,
    );
    panel(
        &mut s,
        &by_distance,
        &counts,
        reference,
        PANEL_HEIGHT,
        &format!("Test-set MAE against total distance of all robots, mean of {sims} simulations"),
        "total distance (cells, all robots)",
        &unit,
    );
    s.push_str("</svg>\n");
    s
}

#[allow(clippy::too_many_arguments)]
fn panel(
    s: &mut String,
    series: &[Series],
    counts: &[usize],
    reference: Option<f64>,
    y0: f64,
    title: &str,
    x_label: &str,
    unit: &str,
) {
    let plot_w = WIDTH - LEFT - RIGHT;
    let plot_h = PANEL_HEIGHT - TOP - BOTTOM;
    let x_max = series
        .iter()
        .flat_map(|(_, _, c)| c.iter().map(|p| p.0))
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    // The axis starts after the first record: at 0 every run has the pilots only, far above
    // where the curves separate (that value is printed instead, and the lines are clipped).
    let start_value = series.iter().find_map(|(_, _, c)| c.first().map(|p| p.1));
    let values: Vec<f64> = series
        .iter()
        .flat_map(|(_, _, c)| c.iter().skip(1).map(|p| p.1))
        .chain(reference)
        .collect();
    let (mut lo, mut hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() || !hi.is_finite() {
        (lo, hi) = (0.0, 1.0);
    }
    let y_step = nice_step((hi - lo).max(1e-9), 6);
    let y_lo = (lo / y_step).floor() * y_step;
    let y_hi = ((hi / y_step).ceil() * y_step).max(y_lo + y_step);
    let px = |x: f64| LEFT + plot_w * x / x_max;
    let py = |y: f64| y0 + TOP + plot_h * (1.0 - (y - y_lo) / (y_hi - y_lo));
    let _ = writeln!(
        s,
        r#"<text x="{LEFT}" y="{:.1}" font-size="15" font-weight="bold">{}</text>"#,
        y0 + 28.0,
        escape(title)
    );
    let _ = writeln!(
        s,
        r##"<rect x="{LEFT}" y="{:.1}" width="{plot_w}" height="{plot_h}" fill="none" stroke="#333"/>"##,
        y0 + TOP
    );
    let x_step = nice_step(x_max, 8);
    let mut x = 0.0;
    while x <= x_max + 1e-9 {
        let _ = writeln!(
            s,
            r##"<line x1="{0:.1}" y1="{1:.1}" x2="{0:.1}" y2="{2:.1}" stroke="#ddd"/><text x="{0:.1}" y="{3:.1}" text-anchor="middle">{4}</text>"##,
            px(x),
            y0 + TOP,
            y0 + TOP + plot_h,
            y0 + TOP + plot_h + 18.0,
            tick_label(x, x_step)
        );
        x += x_step;
    }
    let mut y = y_lo;
    while y <= y_hi + 1e-9 {
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT}" y1="{0:.1}" x2="{1:.1}" y2="{0:.1}" stroke="#ddd"/><text x="{2:.1}" y="{3:.1}" text-anchor="end">{4}</text>"##,
            py(y),
            LEFT + plot_w,
            LEFT - 8.0,
            py(y) + 4.0,
            tick_label(y, y_step)
        );
        y += y_step;
    }
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">{}</text>"#,
        LEFT + plot_w / 2.0,
        y0 + PANEL_HEIGHT - 15.0,
        escape(x_label)
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate(22 {:.1}) rotate(-90)" text-anchor="middle">test-set MAE ({})</text>"#,
        y0 + TOP + plot_h / 2.0,
        escape(unit)
    );
    if let Some(v) = start_value.filter(|&v| v > y_hi) {
        let _ = writeln!(
            s,
            r##"<text x="{:.1}" y="{:.1}" font-size="12" fill="#555" text-anchor="end">at 0 (pilots only): {v:.2}, above the axis</text>"##,
            LEFT + plot_w,
            y0 + TOP - 6.0
        );
    }
    let clip = format!("clip{}", y0.round() as i64);
    let _ = writeln!(
        s,
        r#"<clipPath id="{clip}"><rect x="{LEFT}" y="{:.1}" width="{plot_w}" height="{plot_h}"/></clipPath>"#,
        y0 + TOP
    );
    if let Some(r) = reference {
        let _ = writeln!(
            s,
            r##"<line x1="{LEFT}" y1="{0:.1}" x2="{1:.1}" y2="{0:.1}" stroke="#888" stroke-dasharray="2 3"/>"##,
            py(r),
            LEFT + plot_w
        );
    }
    for (mode, k, curve) in series {
        let colour = COLOURS[counts.iter().position(|c| c == k).unwrap_or(0) % COLOURS.len()];
        let dash = match mode {
            Coordination::Team => "none",
            Coordination::None => "7 4",
        };
        let points: Vec<String> = curve
            .iter()
            .map(|&(x, m)| format!("{:.1},{:.1}", px(x as f64), py(m)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="2" stroke-dasharray="{dash}" clip-path="url(#{clip})"/>"#,
            points.join(" ")
        );
    }
    // The key: one row per series, then the reference line.
    let key_x = LEFT + plot_w + 20.0;
    let mut key_y = y0 + TOP + 10.0;
    for (mode, k, _) in series {
        let colour = COLOURS[counts.iter().position(|c| c == k).unwrap_or(0) % COLOURS.len()];
        let dash = match mode {
            Coordination::Team => "none",
            Coordination::None => "7 4",
        };
        let label = format!(
            "{k} robot{}, {}",
            if *k == 1 { "" } else { "s" },
            match mode {
                Coordination::Team => "coordinated",
                Coordination::None => "none",
            }
        );
        let _ = writeln!(
            s,
            r#"<line x1="{key_x:.1}" y1="{key_y:.1}" x2="{:.1}" y2="{key_y:.1}" stroke="{colour}" stroke-width="2" stroke-dasharray="{dash}"/><text x="{:.1}" y="{:.1}">{}</text>"#,
            key_x + 30.0,
            key_x + 38.0,
            key_y + 4.0,
            escape(&label)
        );
        key_y += 20.0;
    }
    if reference.is_some() {
        let _ = writeln!(
            s,
            r##"<line x1="{key_x:.1}" y1="{key_y:.1}" x2="{:.1}" y2="{key_y:.1}" stroke="#888" stroke-dasharray="2 3"/><text x="{:.1}" y="{:.1}">1 robot at the end</text>"##,
            key_x + 30.0,
            key_x + 38.0,
            key_y + 4.0,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pt(x: usize, mae: f64) -> TeamPoint {
        TeamPoint { x, mae, samples: 0 }
    }

    fn run(mode: Coordination, robots: usize, sim: usize, maes: &[f64]) -> TeamRun {
        let curve: Vec<TeamPoint> = maes
            .iter()
            .enumerate()
            .map(|(i, &m)| pt(10 * i, m))
            .collect();
        TeamRun {
            sim,
            robots,
            coordination: mode,
            by_time: curve.clone(),
            by_distance: curve,
            total_distance: 10 * (maes.len() - 1),
            waits: 0,
            plans: Vec::new(),
            segment_conflicts: 0,
            static_conflicts: 0,
            arrivals: Vec::new(),
        }
    }

    #[test]
    fn shares_are_paired_per_simulation_and_differences_are_none_minus_team() {
        let runs = vec![
            run(Coordination::Team, 1, 0, &[9.0, 7.0, 5.0]),
            run(Coordination::Team, 1, 1, &[9.0, 8.0, 6.0]),
            run(Coordination::Team, 2, 0, &[9.0, 5.0, 4.0]),
            run(Coordination::Team, 2, 1, &[9.0, 7.0, 6.5]),
            run(Coordination::None, 2, 0, &[9.0, 6.0, 5.0]),
            run(Coordination::None, 2, 1, &[9.0, 8.0, 7.0]),
        ];
        let rows = summarize(&runs, 20);
        assert_eq!(rows.len(), 3);
        let one = &rows[0];
        assert_eq!(one.reach_share.map(|m| m.mean), Some(1.0));
        let two = &rows[1];
        // sim 0 reaches 5.0 at t=10 (share 0.5); sim 1 never reaches 6.0 (counted as 1).
        let share = two.reach_share.expect("share");
        assert!((share.mean - 0.75).abs() < 1e-12);
        assert!((share.se - 0.25).abs() < 1e-12);
        assert_eq!(two.unreached, 1);
        let diff = two.vs_none_at_distance.expect("paired");
        assert!((diff.mean - 0.75).abs() < 1e-12, "{diff:?}");
        assert!((diff.se - 0.25).abs() < 1e-12);
        assert!((diff.z() - 3.0).abs() < 1e-12);
        assert_eq!(rows[2].vs_none_at_distance, None);
        // The mean 1-robot curve ends at 5.5; the mean 2-robot curve is 6.0 then 5.25.
        assert_eq!(two.mean_curve_share, Some(1.0));
        let csv = summary_csv(&rows);
        assert_eq!(csv.lines().count(), 4);
        assert!(
            csv.lines()
                .nth(2)
                .is_some_and(|l| l.starts_with("team,2,2,20,"))
        );
        let table = format_table(&rows);
        assert!(table.contains("75.0 (25.0) 1x"), "{table}");
        let curves = robots_csv(&runs);
        assert_eq!(curves.lines().count(), 1 + 6 * 6);
        assert!(curves.contains("\nnone,2,1,distance,20,7,0\n"));
        let svg = render_svg(&runs, 20, "plant_height");
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"));
        assert_eq!(svg.matches("<polyline").count(), 6);
    }

    #[test]
    fn values_need_the_curve_to_reach_x() {
        let c = [pt(0, 3.0), pt(10, 2.0)];
        assert_eq!(value_at(&c, 10), Some(2.0));
        assert_eq!(value_at(&c, 5), Some(3.0));
        assert_eq!(value_at(&c, 11), None);
        assert_eq!(first_time_at_most(&c, 2.5), Some(10));
        assert_eq!(MeanSe::of(&[]), None);
    }
}
