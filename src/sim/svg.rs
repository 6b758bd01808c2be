//! `curves.svg`: test-set MAE against distance travelled, one panel per experiment, a light band
//! (mean +- std over the simulations, its edges dotted) and a mean line per setting, the paper's
//! final value as a diamond with its std bar where the paper gives one. Every setting has its
//! own colour, dash pattern and marker (markers staggered along the line), so a series that
//! runs on top of another stays visible; the MAE axis names the target's unit; a table beside
//! each MAE panel gives the final values (mean +- std, and the paper's), which the curves'
//! ends cannot show apart.
//!
//! Owns only drawing; the statistics come from `output::band`. Plain SVG 1.1 text, no scripts,
//! deterministic (fixed number formatting).

use std::fmt::Write as _;

use super::output::{ExperimentOutput, band, summarize};

/// The figures' layout (pixels) and line colours, shared by every simulator figure.
pub(super) const WIDTH: f64 = 1060.0;
pub(super) const PANEL_HEIGHT: f64 = 500.0;
pub(super) const LEFT: f64 = 80.0;
pub(super) const RIGHT: f64 = 300.0;
pub(super) const TOP: f64 = 50.0;
pub(super) const BOTTOM: f64 = 60.0;
pub(super) const COLOURS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];
/// Dash patterns, one per setting (solid first).
const DASHES: [&str; 6] = ["none", "9 4", "2 3", "12 3 3 3", "5 5", "1 6"];
/// Markers drawn along each line.
const MARKERS: usize = 6;

/// The target's unit, for the MAE axis (the embedded sorghum data measure plant height in cm).
pub(super) fn unit_of(target: &str) -> String {
    match target {
        "plant_height" => "cm".into(),
        other => format!("units of {}", escape(other)),
    }
}

/// Marker `kind` (circle, square, triangle, diamond, cross, plus) centred on (x, y).
fn marker(s: &mut String, kind: usize, x: f64, y: f64, colour: &str) {
    let shape = match kind % 6 {
        0 => format!(r#"<circle cx="{x:.1}" cy="{y:.1}" r="4""#),
        1 => format!(
            r#"<rect x="{:.1}" y="{:.1}" width="7" height="7""#,
            x - 3.5,
            y - 3.5
        ),
        2 => format!(
            r#"<path d="M {x:.1} {:.1} L {:.1} {:.1} L {:.1} {:.1} Z""#,
            y - 4.5,
            x + 4.5,
            y + 3.5,
            x - 4.5,
            y + 3.5
        ),
        3 => format!(
            r#"<path d="M {x:.1} {:.1} L {:.1} {y:.1} L {x:.1} {:.1} L {:.1} {y:.1} Z""#,
            y - 5.0,
            x + 4.0,
            y + 5.0,
            x - 4.0
        ),
        4 => format!(
            r#"<path d="M {:.1} {:.1} L {:.1} {:.1} M {:.1} {:.1} L {:.1} {:.1}""#,
            x - 4.0,
            y - 4.0,
            x + 4.0,
            y + 4.0,
            x - 4.0,
            y + 4.0,
            x + 4.0,
            y - 4.0
        ),
        _ => format!(
            r#"<path d="M {:.1} {y:.1} L {:.1} {y:.1} M {x:.1} {:.1} L {x:.1} {:.1}""#,
            x - 4.5,
            x + 4.5,
            y - 4.5,
            y + 4.5
        ),
    };
    let open = kind % 6 >= 4;
    let fill = if open { "none" } else { "white" };
    let _ = write!(
        s,
        r#"{shape} fill="{fill}" stroke="{colour}" stroke-width="{}"/>"#,
        if open { 2.0 } else { 1.6 }
    );
}

/// Renders all experiments, stacked vertically; the strategy comparison also gets the paper's
/// second plot, readings taken against distance.
pub fn render(experiments: &[ExperimentOutput], target: &str) -> String {
    let panels: Vec<(&ExperimentOutput, bool)> = experiments
        .iter()
        .flat_map(|e| {
            let samples = (e.experiment == "strategies").then_some((e, true));
            std::iter::once((e, false)).chain(samples)
        })
        .collect();
    let height = PANEL_HEIGHT * panels.len().max(1) as f64;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" viewBox="0 0 {WIDTH} {height}" font-family="Helvetica, Arial, sans-serif" font-size="13">"#
    );
    let _ = writeln!(
        s,
        r#"<rect x="0" y="0" width="{WIDTH}" height="{height}" fill="white"/>"#
    );
    for (i, &(exp, samples)) in panels.iter().enumerate() {
        panel(&mut s, exp, target, i as f64 * PANEL_HEIGHT, samples);
    }
    s.push_str("</svg>\n");
    s
}

/// One panel: the MAE band and mean per setting, or (`samples`) the mean number of readings.
fn panel(s: &mut String, exp: &ExperimentOutput, target: &str, y0: f64, samples: bool) {
    let plot_w = WIDTH - LEFT - RIGHT;
    let plot_h = PANEL_HEIGHT - TOP - BOTTOM;
    let bands: Vec<Vec<(usize, f64, f64, f64)>> = exp
        .settings
        .iter()
        .map(|st| {
            let b = band(st);
            if samples {
                b.into_iter().map(|(d, _, _, n)| (d, n, 0.0, n)).collect()
            } else {
                b
            }
        })
        .collect();
    let sims = exp.settings.first().map_or(0, |st| st.curves.len());
    let x_max = exp.distance.max(1) as f64;
    let mut y_top = bands
        .iter()
        .flatten()
        .map(|&(_, m, sd, _)| m + sd)
        .chain(
            exp.settings
                .iter()
                .filter_map(|st| st.paper.filter(|_| !samples).map(|p| p.mean + p.std)),
        )
        .filter(|v| v.is_finite())
        .fold(0.0_f64, f64::max);
    if y_top <= 0.0 {
        y_top = 1.0;
    }
    let y_step = nice_step(y_top, 6);
    let y_max = (y_top / y_step).ceil() * y_step;
    let x_step = nice_step(x_max, 8);
    let px = |d: f64| LEFT + d / x_max * plot_w;
    let py = |v: f64| y0 + TOP + plot_h - v.clamp(0.0, y_max) / y_max * plot_h;

    let title = if samples {
        format!("readings taken vs distance (mean over {sims} simulations, pilots included)")
    } else {
        format!(
            "test-set MAE of {} vs distance (mean &#177; std over {sims} simulations)",
            escape(target)
        )
    };
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" font-size="16" font-weight="bold">{}: {title}</text>"#,
        LEFT,
        y0 + 28.0,
        escape(&exp.experiment),
    );
    // Grid and ticks.
    let mut v = 0.0;
    while v <= y_max + 1e-9 {
        let y = py(v);
        let _ = writeln!(
            s,
            r##"<line x1="{:.1}" y1="{y:.1}" x2="{:.1}" y2="{y:.1}" stroke="#e0e0e0"/><text x="{:.1}" y="{:.1}" text-anchor="end">{}</text>"##,
            LEFT,
            LEFT + plot_w,
            LEFT - 8.0,
            y + 4.0,
            tick_label(v, y_step)
        );
        v += y_step;
    }
    let mut d = 0.0;
    while d <= x_max + 1e-9 {
        let x = px(d);
        let _ = writeln!(
            s,
            r##"<line x1="{x:.1}" y1="{:.1}" x2="{x:.1}" y2="{:.1}" stroke="#e0e0e0"/><text x="{x:.1}" y="{:.1}" text-anchor="middle">{}</text>"##,
            y0 + TOP,
            y0 + TOP + plot_h,
            y0 + TOP + plot_h + 18.0,
            tick_label(d, x_step)
        );
        d += x_step;
    }
    let _ = writeln!(
        s,
        r#"<rect x="{LEFT:.1}" y="{:.1}" width="{plot_w:.1}" height="{plot_h:.1}" fill="none" stroke="black"/>"#,
        y0 + TOP
    );
    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" text-anchor="middle">distance travelled (cells)</text>"#,
        LEFT + plot_w / 2.0,
        y0 + PANEL_HEIGHT - 18.0
    );
    let _ = writeln!(
        s,
        r#"<text transform="translate({:.1},{:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
        22.0,
        y0 + TOP + plot_h / 2.0,
        if samples {
            "readings in the model".to_string()
        } else {
            format!("MAE on the test plots ({})", unit_of(target))
        }
    );
    // Bands, then lines on top.
    for (i, b) in bands.iter().enumerate() {
        if b.is_empty() || samples {
            continue;
        }
        let c = COLOURS[i % COLOURS.len()];
        let mut pts = String::new();
        for &(d, m, sd, _) in b {
            let _ = write!(pts, "{:.1},{:.1} ", px(d as f64), py(m + sd));
        }
        for &(d, m, sd, _) in b.iter().rev() {
            let _ = write!(pts, "{:.1},{:.1} ", px(d as f64), py(m - sd));
        }
        let _ = writeln!(
            s,
            r#"<polygon points="{}" fill="{c}" fill-opacity="0.06" stroke="{c}" stroke-opacity="0.6" stroke-width="0.8" stroke-dasharray="1 3"/>"#,
            pts.trim_end()
        );
    }
    // Lines: the first settings widest, so one drawn over another still shows at its sides.
    let n = bands.len();
    for (i, b) in bands.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        let pts: Vec<String> = b
            .iter()
            .map(|&(d, m, _, _)| format!("{:.1},{:.1}", px(d as f64), py(m)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{c}" stroke-width="{:.1}" stroke-dasharray="{}"/>"#,
            pts.join(" "),
            1.6 + 1.4 * (n - 1 - i) as f64 / n.max(2) as f64,
            DASHES[i % DASHES.len()]
        );
    }
    // Markers, staggered per setting so coinciding lines show every marker.
    for (i, b) in bands.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        if b.len() < 2 {
            continue;
        }
        for k in 0..MARKERS {
            let f = (k as f64 + (i as f64 + 1.0) / (n as f64 + 1.0)) / MARKERS as f64;
            let idx = ((b.len() - 1) as f64 * f).round() as usize;
            let (d, m, _, _) = b[idx.min(b.len() - 1)];
            marker(s, i, px(d as f64), py(m), c);
        }
    }
    // The paper's values at the final distance, spread a little so they do not overlap.
    let with_paper: Vec<_> = exp
        .settings
        .iter()
        .enumerate()
        .filter_map(|(i, st)| st.paper.filter(|_| !samples).map(|p| (i, p)))
        .collect();
    for (k, &(i, p)) in with_paper.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        let x = px(x_max) - 6.0 * (with_paper.len() - 1 - k) as f64 - 4.0;
        let (y, y_lo, y_hi) = (py(p.mean), py(p.mean - p.std), py(p.mean + p.std));
        let _ = writeln!(
            s,
            r#"<line x1="{x:.1}" y1="{y_lo:.1}" x2="{x:.1}" y2="{y_hi:.1}" stroke="{c}" stroke-width="1.5"/><path d="M {x:.1} {:.1} L {:.1} {y:.1} L {x:.1} {:.1} L {:.1} {y:.1} Z" fill="{c}" stroke="black" stroke-width="0.7"/>"#,
            y - 5.0,
            x + 5.0,
            y + 5.0,
            x - 5.0
        );
    }
    // Legend.
    let lx = LEFT + plot_w + 20.0;
    let mut ly = y0 + TOP + 10.0;
    for (i, st) in exp.settings.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        let _ = writeln!(
            s,
            r#"<line x1="{lx:.1}" y1="{ly:.1}" x2="{:.1}" y2="{ly:.1}" stroke="{c}" stroke-width="2.2" stroke-dasharray="{}"/><text x="{:.1}" y="{:.1}">{}</text>"#,
            lx + 30.0,
            DASHES[i % DASHES.len()],
            lx + 38.0,
            ly + 4.0,
            escape(&st.name)
        );
        marker(s, i, lx + 15.0, ly, c);
        ly += 22.0;
    }
    if !with_paper.is_empty() {
        let _ = writeln!(
            s,
            r#"<path d="M {:.1} {:.1} l 5 5 l -5 5 l -5 -5 Z" fill="grey" stroke="black" stroke-width="0.7"/><text x="{:.1}" y="{:.1}">paper, mean &#177; std</text>"#,
            lx + 13.0,
            ly - 5.0,
            lx + 34.0,
            ly + 4.0
        );
        ly += 22.0;
    }
    if !samples {
        end_values(s, exp, lx, ly + 14.0);
    }
}

/// The final MAE of each setting as a table (best first): mean +- std, and the paper's.
fn end_values(s: &mut String, exp: &ExperimentOutput, x: f64, y: f64) {
    let mut rows: Vec<(usize, super::output::SummaryRow)> =
        summarize(exp).into_iter().enumerate().collect();
    rows.sort_by(|a, b| a.1.mae_mean.total_cmp(&b.1.mae_mean));
    let _ = writeln!(
        s,
        r#"<text x="{x:.1}" y="{y:.1}" font-weight="bold">MAE at distance {}</text>"#,
        exp.distance
    );
    let _ = writeln!(
        s,
        r##"<g font-size="11" fill="#555"><text x="{:.1}" y="{hy:.1}">setting</text><text x="{:.1}" y="{hy:.1}" text-anchor="end">mean &#177; std</text><text x="{:.1}" y="{hy:.1}" text-anchor="end">paper</text></g>"##,
        x + 14.0,
        x + 188.0,
        x + 276.0,
        hy = y + 16.0
    );
    for (k, (i, row)) in rows.iter().enumerate() {
        let ry = y + 34.0 + 17.0 * k as f64;
        let c = COLOURS[i % COLOURS.len()];
        let paper = row.paper.map_or_else(String::new, |p| {
            format!("{:.2} &#177; {:.2}", p.mean, p.std)
        });
        marker(s, *i, x + 4.0, ry - 4.0, c);
        let _ = writeln!(
            s,
            r#"<text x="{:.1}" y="{ry:.1}" font-size="12">{}</text><text x="{:.1}" y="{ry:.1}" font-size="12" text-anchor="end">{:.2} &#177; {:.2}</text><text x="{:.1}" y="{ry:.1}" font-size="12" text-anchor="end">{paper}</text>"#,
            x + 14.0,
            escape(&row.setting),
            x + 188.0,
            row.mae_mean,
            row.mae_std,
            x + 276.0
        );
    }
}

/// A 1-2-5 step giving at most about `target` intervals over [0, span].
pub(super) fn nice_step(span: f64, target: usize) -> f64 {
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * mag >= raw {
            return m * mag;
        }
    }
    10.0 * mag
}

pub(super) fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{v:.decimals$}")
}

pub(super) fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

#[cfg(test)]
mod tests {
    use super::super::output::{CurvePoint, PaperValue, SettingResults};
    use super::*;

    #[test]
    fn steps_are_1_2_5() {
        assert_eq!(nice_step(250.0, 8), 50.0);
        assert_eq!(nice_step(9.0, 6), 2.0);
        assert_eq!(nice_step(0.7, 6), 0.2);
        assert_eq!(tick_label(0.4, 0.2), "0.4");
        assert_eq!(tick_label(50.0, 50.0), "50");
    }

    #[test]
    fn renders_bands_lines_legend_and_paper_marks() {
        let exp = ExperimentOutput {
            experiment: "noise-ratio".into(),
            distance: 20,
            settings: vec![SettingResults {
                name: "k=1".into(),
                paper: Some(PaperValue {
                    mean: 4.08,
                    std: 0.7,
                }),
                curves: vec![vec![
                    CurvePoint {
                        distance: 0,
                        mae: 8.0,
                        samples: 5,
                    },
                    CurvePoint {
                        distance: 20,
                        mae: 5.0,
                        samples: 9,
                    },
                ]],
            }],
        };
        let svg = render(std::slice::from_ref(&exp), "plant_height");
        assert!(svg.starts_with("<svg"));
        assert!(svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polygon").count(), 1);
        assert_eq!(svg.matches("<polyline").count(), 1);
        assert!(svg.contains(">k=1</text>"));
        assert!(svg.contains("paper, mean"));
        assert!(svg.contains("distance travelled"));
        assert!(
            svg.contains("MAE on the test plots (cm)"),
            "the axis has a unit"
        );
        assert!(svg.contains("MAE at distance 20") && svg.contains("5.00 &#177; 0.00"));
        assert!(
            svg.contains("4.08 &#177; 0.70"),
            "the paper's value in the table"
        );
        assert!(!svg.contains("NaN"));
        // The strategy comparison adds a readings-vs-distance panel (lines, no band, no paper).
        let strategies = ExperimentOutput {
            experiment: "strategies".into(),
            ..exp
        };
        let svg = render(&[strategies], "plant_height");
        assert_eq!(svg.matches("<polyline").count(), 2);
        assert_eq!(svg.matches("<polygon").count(), 1);
        assert!(svg.contains("readings in the model"));
        assert!(svg.contains(r#"height="1000""#));
    }
}
