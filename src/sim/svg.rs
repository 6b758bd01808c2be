//! `curves.svg`: test-set MAE against distance travelled, one panel per experiment, a band
//! (mean +- std over the simulations) and a mean line per setting, the paper's final value as a
//! diamond with its std bar where the paper gives one.
//!
//! Owns only drawing; the statistics come from `output::band`. Plain SVG 1.1 text, no scripts,
//! deterministic (fixed number formatting).

use std::fmt::Write as _;

use super::output::{ExperimentOutput, band};

const WIDTH: f64 = 960.0;
const PANEL_HEIGHT: f64 = 500.0;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 210.0;
const TOP: f64 = 50.0;
const BOTTOM: f64 = 60.0;
const COLOURS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf",
];

/// Renders all experiments, stacked vertically.
pub fn render(experiments: &[ExperimentOutput], target: &str) -> String {
    let height = PANEL_HEIGHT * experiments.len().max(1) as f64;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{height}" viewBox="0 0 {WIDTH} {height}" font-family="Helvetica, Arial, sans-serif" font-size="13">"#
    );
    let _ = writeln!(
        s,
        r#"<rect x="0" y="0" width="{WIDTH}" height="{height}" fill="white"/>"#
    );
    for (i, exp) in experiments.iter().enumerate() {
        panel(&mut s, exp, target, i as f64 * PANEL_HEIGHT);
    }
    s.push_str("</svg>\n");
    s
}

fn panel(s: &mut String, exp: &ExperimentOutput, target: &str, y0: f64) {
    let plot_w = WIDTH - LEFT - RIGHT;
    let plot_h = PANEL_HEIGHT - TOP - BOTTOM;
    let bands: Vec<_> = exp.settings.iter().map(band).collect();
    let sims = exp.settings.first().map_or(0, |st| st.curves.len());
    let x_max = exp.distance.max(1) as f64;
    let mut y_top = bands
        .iter()
        .flatten()
        .map(|&(_, m, sd, _)| m + sd)
        .chain(
            exp.settings
                .iter()
                .filter_map(|st| st.paper.map(|p| p.mean + p.std)),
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

    let _ = writeln!(
        s,
        r#"<text x="{:.1}" y="{:.1}" font-size="16" font-weight="bold">{}: test-set MAE of {} vs distance (mean &#177; std over {} simulations)</text>"#,
        LEFT,
        y0 + 28.0,
        escape(&exp.experiment),
        escape(target),
        sims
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
        r#"<text transform="translate({:.1},{:.1}) rotate(-90)" text-anchor="middle">MAE on the test plots</text>"#,
        22.0,
        y0 + TOP + plot_h / 2.0
    );
    // Bands, then lines on top.
    for (i, b) in bands.iter().enumerate() {
        if b.is_empty() {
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
            r#"<polygon points="{}" fill="{c}" fill-opacity="0.15" stroke="none"/>"#,
            pts.trim_end()
        );
    }
    for (i, b) in bands.iter().enumerate() {
        let c = COLOURS[i % COLOURS.len()];
        let pts: Vec<String> = b
            .iter()
            .map(|&(d, m, _, _)| format!("{:.1},{:.1}", px(d as f64), py(m)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{c}" stroke-width="2"/>"#,
            pts.join(" ")
        );
    }
    // The paper's values at the final distance, spread a little so they do not overlap.
    let with_paper: Vec<_> = exp
        .settings
        .iter()
        .enumerate()
        .filter_map(|(i, st)| st.paper.map(|p| (i, p)))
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
            r#"<rect x="{lx:.1}" y="{:.1}" width="26" height="12" fill="{c}" fill-opacity="0.15"/><line x1="{lx:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{c}" stroke-width="2"/><text x="{:.1}" y="{:.1}">{}</text>"#,
            ly - 6.0,
            ly,
            lx + 26.0,
            ly,
            lx + 34.0,
            ly + 4.0,
            escape(&st.name)
        );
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
    }
}

/// A 1-2-5 step giving at most about `target` intervals over [0, span].
fn nice_step(span: f64, target: usize) -> f64 {
    let raw = span / target.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    for m in [1.0, 2.0, 5.0, 10.0] {
        if m * mag >= raw {
            return m * mag;
        }
    }
    10.0 * mag
}

fn tick_label(v: f64, step: f64) -> String {
    let decimals = if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()) as usize
    };
    format!("{v:.decimals$}")
}

fn escape(s: &str) -> String {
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
        let svg = render(&[exp], "plant_height");
        assert!(svg.starts_with("<svg"));
        assert!(svg.trim_end().ends_with("</svg>"));
        assert_eq!(svg.matches("<polygon").count(), 1);
        assert_eq!(svg.matches("<polyline").count(), 1);
        assert!(svg.contains(">k=1</text>"));
        assert!(svg.contains("paper, mean"));
        assert!(svg.contains("distance travelled"));
        assert!(!svg.contains("NaN"));
    }
}
