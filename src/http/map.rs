//! `GET /v1/fields/{id}/map.svg`: a picture of the field for a person.
//!
//! Each plot's cell is coloured by the chosen layer (posterior mean, posterior std, or number of
//! readings) on a viridis-like scale with a labelled colour bar; blocked cells are dark, free
//! cells without a plot light grey. Plots with a static reading get a black ring, plots with only
//! mobile readings a white dot, holdout plots a dashed outline. The last stored plan's path is
//! drawn in red from its start (open circle) to its end (arrow), its static plots boxed.
//! Rendering is a pure function of [`MapInput`] so it can be tested without a server.

use std::fmt::Write as _;

use axum::extract::{Path, State};
use axum::http::header;
use axum::response::IntoResponse;

use super::dto::{MapLayer, MapQuery, PlanResponse};
use super::error::{ApiError, Problem};
use super::extract::ApiQuery;
use super::live::{Work, with_session_as};
use super::state::AppState;
use crate::fusion::MeasurementKind;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;
/// This resource's routes, merged into `/v1` by [`super::router`].
pub(super) fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(map_svg))
}

/// What one plot looks like on the map.
#[derive(Clone, Debug, PartialEq)]
pub struct MapPlot {
    pub id: String,
    pub cell: (usize, usize),
    /// The layer's value (None: no model yet).
    pub value: Option<f64>,
    pub static_readings: usize,
    pub mobile_readings: usize,
    pub holdout: bool,
}

/// Everything the picture shows.
#[derive(Clone, Debug, PartialEq)]
pub struct MapInput {
    pub title: String,
    pub layer: MapLayer,
    pub height: usize,
    pub width: usize,
    /// Row-major, `height * width`.
    pub free: Vec<bool>,
    pub plots: Vec<MapPlot>,
    /// The last plan's path (cells, start first) and the cells of its static plots.
    pub path: Vec<(usize, usize)>,
    pub waypoints: Vec<(usize, usize)>,
}

/// The map of a field.
#[utoipa::path(get, path = "/v1/fields/{id}/map.svg", tag = "model", security(("bearer" = [])),
    params(("id" = String, Path, description = "Field id"), MapQuery),
    responses(
        (status = 200, description = "SVG image", body = String, content_type = "image/svg+xml"),
        (status = 404, description = "Unknown field", body = Problem, content_type = "application/problem+json"),
        (status = 422, description = "Unknown layer", body = Problem, content_type = "application/problem+json"),
    ))]
pub async fn map_svg(
    State(state): State<AppState>,
    Path(id): Path<String>,
    ApiQuery(query): ApiQuery<MapQuery>,
) -> Result<impl IntoResponse, ApiError> {
    let layer = query.layer.unwrap_or_default();
    super::extract::check_field_id(&id)?;
    let last_plan = state.store.last_plan(&id).await?;
    let plan: Option<PlanResponse> =
        last_plan.and_then(|p| serde_json::from_str(&p.response_json).ok());
    let work = Work::Predict {
        plots: state.field_meta(&id).await?.config.plots.len(),
    };
    let (svg, _) = with_session_as(&state, &id, None, work, move |session, meta, budget| {
        let n = session.plot_count();
        let mut statics = vec![0usize; n];
        let mut mobiles = vec![0usize; n];
        for r in session.readings() {
            match r.kind {
                MeasurementKind::Static => statics[r.plot] += 1,
                MeasurementKind::Mobile => mobiles[r.plot] += 1,
            }
        }
        let values: Vec<Option<f64>> = match layer {
            MapLayer::Samples => (0..n)
                .map(|p| Some((statics[p] + mobiles[p]) as f64))
                .collect(),
            _ if !session.is_fitted() => vec![None; n],
            _ => {
                let all: Vec<usize> = (0..n).collect();
                session
                    .predict(&all, budget)?
                    .into_iter()
                    .map(|p| {
                        Some(if layer == MapLayer::Std {
                            p.variance.max(0.0).sqrt()
                        } else {
                            p.mean
                        })
                    })
                    .collect()
            }
        };
        let layout = session.field().layout();
        let (height, width) = (layout.height(), layout.width());
        let free = (0..height * width)
            .map(|i| layout.is_free((i / width, i % width)))
            .collect();
        let plots = meta
            .config
            .plots
            .iter()
            .enumerate()
            .map(|(p, spec)| MapPlot {
                id: spec.id.clone(),
                cell: spec.cell,
                value: values[p],
                static_readings: statics[p],
                mobile_readings: mobiles[p],
                holdout: spec.holdout,
            })
            .collect();
        let (path, waypoints) = match &plan {
            Some(plan) => (
                plan.path.iter().map(|&[r, c]| (r, c)).collect(),
                plan.static_plots
                    .iter()
                    .filter_map(|id| meta.plot_index(id).map(|p| meta.config.plots[p].cell))
                    .collect(),
            ),
            None => (Vec::new(), Vec::new()),
        };
        let title = format!("field {}", meta.config.name);
        Ok(render_svg(&MapInput {
            title,
            layer,
            height,
            width,
            free,
            plots,
            path,
            waypoints,
        }))
    })
    .await?;
    Ok(([(header::CONTENT_TYPE, "image/svg+xml")], svg))
}

/// Viridis-like colour for t in [0, 1].
fn colour(t: f64) -> String {
    const STOPS: [(f64, f64, f64); 5] = [
        (68.0, 1.0, 84.0),
        (59.0, 82.0, 139.0),
        (33.0, 145.0, 140.0),
        (94.0, 201.0, 98.0),
        (253.0, 231.0, 37.0),
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    };
    let x = t * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (STOPS[i], STOPS[i + 1]);
    let mix = |u: f64, v: f64| (u + (v - u) * f).round() as u8;
    format!(
        "#{:02x}{:02x}{:02x}",
        mix(a.0, b.0),
        mix(a.1, b.1),
        mix(a.2, b.2)
    )
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn label(v: f64) -> String {
    if v.abs() >= 1000.0 || (v != 0.0 && v.abs() < 0.01) {
        format!("{v:.2e}")
    } else {
        format!("{v:.2}")
    }
}

/// Renders the map as a standalone SVG document.
pub fn render_svg(input: &MapInput) -> String {
    let cell = (720.0 / input.height.max(input.width).max(1) as f64).clamp(4.0, 28.0);
    let (left, top) = (40.0, 60.0);
    let grid_w = cell * input.width as f64;
    let grid_h = cell * input.height as f64;
    let legend_x = left + grid_w + 30.0;
    let (bar_y, bar_h) = (top + 16.0, 160.0);
    let key_y = bar_y + bar_h + 28.0;
    let title = escape(&input.title);
    let total_w = (legend_x + 200.0).max(left + 10.5 * input.title.chars().count() as f64 + 20.0);
    let total_h = (top + grid_h + 30.0).max(key_y + 6.0 * 18.0 + 10.0);
    let values: Vec<f64> = input
        .plots
        .iter()
        .filter_map(|p| p.value)
        .filter(|v| v.is_finite())
        .collect();
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let span = if hi > lo { hi - lo } else { 1.0 };
    let layer_name = match input.layer {
        MapLayer::Mean => "posterior mean",
        MapLayer::Std => "posterior std",
        MapLayer::Samples => "readings per plot",
    };
    let mut s = String::new();
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{total_w:.0}" height="{total_h:.0}" viewBox="0 0 {total_w:.0} {total_h:.0}" font-family="sans-serif" font-size="12">"#
    );
    let _ = write!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = write!(
        s,
        r#"<text x="{left}" y="22" font-size="16" font-weight="bold">{title}</text>"#
    );
    let _ = write!(
        s,
        r##"<text x="{left}" y="42" fill="#444">layer: {layer_name}; north is up; hover a plot for its values</text>"##
    );
    // Grid: blocked and free cells.
    for r in 0..input.height {
        for c in 0..input.width {
            let free = input
                .free
                .get(r * input.width + c)
                .copied()
                .unwrap_or(false);
            let fill = if free { "#e8e8e8" } else { "#555555" };
            let (x, y) = (left + c as f64 * cell, top + r as f64 * cell);
            let _ = write!(
                s,
                r#"<rect x="{x:.1}" y="{y:.1}" width="{cell:.1}" height="{cell:.1}" fill="{fill}"/>"#
            );
        }
    }
    // Plots.
    for p in &input.plots {
        let (x, y) = (left + p.cell.1 as f64 * cell, top + p.cell.0 as f64 * cell);
        let fill = p
            .value
            .map_or_else(|| "#bbbbbb".to_string(), |v| colour((v - lo) / span));
        let value = p.value.map_or_else(|| "no model".to_string(), label);
        let dash = if p.holdout {
            r##" stroke="#000" stroke-dasharray="2,2""##
        } else {
            r##" stroke="#fff" stroke-width="0.5""##
        };
        let _ = write!(
            s,
            r#"<rect x="{x:.1}" y="{y:.1}" width="{cell:.1}" height="{cell:.1}" fill="{fill}"{dash}><title>{} {}: {value}; {} static, {} mobile readings{}</title></rect>"#,
            escape(&p.id),
            layer_name,
            p.static_readings,
            p.mobile_readings,
            if p.holdout { "; holdout" } else { "" }
        );
        let (cx, cy) = (x + cell / 2.0, y + cell / 2.0);
        if p.static_readings > 0 {
            let _ = write!(
                s,
                r#"<circle cx="{cx:.1}" cy="{cy:.1}" r="{:.1}" fill="none" stroke="black" stroke-width="1.5"/>"#,
                cell * 0.32
            );
        } else if p.mobile_readings > 0 {
            let _ = write!(
                s,
                r#"<circle cx="{cx:.1}" cy="{cy:.1}" r="{:.1}" fill="white" stroke="black" stroke-width="0.5"/>"#,
                cell * 0.12
            );
        }
    }
    // The last plan.
    for &(r, c) in &input.waypoints {
        let (x, y) = (left + c as f64 * cell + 1.0, top + r as f64 * cell + 1.0);
        let side = cell - 2.0;
        let _ = write!(
            s,
            r##"<rect x="{x:.1}" y="{y:.1}" width="{side:.1}" height="{side:.1}" fill="none" stroke="#d62728" stroke-width="2"/>"##
        );
    }
    if let Some(first) = input.path.first() {
        let centre = |&(r, c): &(usize, usize)| {
            (
                left + (c as f64 + 0.5) * cell,
                top + (r as f64 + 0.5) * cell,
            )
        };
        let points: Vec<String> = input
            .path
            .iter()
            .map(centre)
            .map(|(x, y)| format!("{x:.1},{y:.1}"))
            .collect();
        let _ = write!(
            s,
            r##"<defs><marker id="arrow" viewBox="0 0 10 10" refX="8" refY="5" markerWidth="6" markerHeight="6" orient="auto-start-reverse"><path d="M 0 0 L 10 5 L 0 10 z" fill="#d62728"/></marker></defs>"##
        );
        let _ = write!(
            s,
            r##"<polyline points="{}" fill="none" stroke="#d62728" stroke-width="{:.1}" stroke-linejoin="round" marker-end="url(#arrow)" opacity="0.85"/>"##,
            points.join(" "),
            (cell * 0.12).max(1.5)
        );
        let (sx, sy) = centre(first);
        let _ = write!(
            s,
            r##"<circle cx="{sx:.1}" cy="{sy:.1}" r="{:.1}" fill="white" stroke="#d62728" stroke-width="2"/>"##,
            cell * 0.25
        );
    }
    // Colour bar with ticks.
    let (bar_x, bar_y, bar_h) = (legend_x, top, 160.0);
    let _ = write!(
        s,
        r#"<text x="{bar_x}" y="{:.1}" font-weight="bold">{layer_name}</text>"#,
        bar_y - 8.0
    );
    let steps = 40;
    for i in 0..steps {
        let t = 1.0 - i as f64 / steps as f64;
        let y = bar_y + i as f64 * bar_h / steps as f64;
        let _ = write!(
            s,
            r#"<rect x="{bar_x}" y="{y:.1}" width="18" height="{:.1}" fill="{}"/>"#,
            bar_h / steps as f64 + 0.5,
            colour(t)
        );
    }
    if values.is_empty() {
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}">no model yet</text>"#,
            bar_x + 24.0,
            bar_y + 12.0
        );
    } else {
        for k in 0..=4 {
            let t = k as f64 / 4.0;
            let y = bar_y + bar_h * (1.0 - t);
            let _ = write!(
                s,
                r#"<line x1="{:.1}" x2="{:.1}" y1="{y:.1}" y2="{y:.1}" stroke="black"/>"#,
                bar_x + 18.0,
                bar_x + 22.0
            );
            let _ = write!(
                s,
                r#"<text x="{:.1}" y="{:.1}">{}</text>"#,
                bar_x + 25.0,
                y + 4.0,
                label(lo + t * span)
            );
        }
    }
    // Key.
    let keys = [
        (
            r#"<circle cx="9" cy="0" r="5" fill="none" stroke="black" stroke-width="1.5"/>"#,
            "static reading",
        ),
        (
            r#"<circle cx="9" cy="0" r="2.5" fill="white" stroke="black" stroke-width="0.5"/>"#,
            "mobile readings only",
        ),
        (
            r##"<rect x="2" y="-6" width="14" height="12" fill="none" stroke="#d62728" stroke-width="2"/>"##,
            "planned static plot",
        ),
        (
            r##"<line x1="0" x2="18" y1="0" y2="0" stroke="#d62728" stroke-width="2.5"/>"##,
            "last plan's path",
        ),
        (
            r##"<rect x="2" y="-6" width="14" height="12" fill="#bbbbbb" stroke="#000" stroke-dasharray="2,2"/>"##,
            "holdout plot",
        ),
        (
            r##"<rect x="2" y="-6" width="14" height="12" fill="#555555"/>"##,
            "blocked cell",
        ),
    ];
    for (i, (shape, text)) in keys.iter().enumerate() {
        let y = key_y + i as f64 * 18.0;
        let _ = write!(
            s,
            r#"<g transform="translate({bar_x},{y:.1})">{shape}<text x="24" y="4">{text}</text></g>"#
        );
    }
    s.push_str("</svg>");
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(layer: MapLayer) -> MapInput {
        MapInput {
            title: "demo <field>".into(),
            layer,
            height: 2,
            width: 3,
            free: vec![true, false, true, true, true, true],
            plots: vec![
                MapPlot {
                    id: "a".into(),
                    cell: (0, 0),
                    value: Some(1.0),
                    static_readings: 1,
                    mobile_readings: 0,
                    holdout: false,
                },
                MapPlot {
                    id: "b".into(),
                    cell: (1, 2),
                    value: Some(3.0),
                    static_readings: 0,
                    mobile_readings: 2,
                    holdout: true,
                },
            ],
            path: vec![(0, 0), (1, 0), (1, 1), (1, 2)],
            waypoints: vec![(1, 2)],
        }
    }

    #[test]
    fn svg_has_cells_plots_legend_and_path() {
        let svg = render_svg(&input(MapLayer::Mean));
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>"));
        assert!(svg.contains("demo &lt;field&gt;"), "title is escaped");
        assert!(svg.contains("posterior mean"));
        assert!(svg.contains("<polyline"), "path drawn");
        assert!(
            svg.contains("static reading") && svg.contains("holdout plot"),
            "key present"
        );
        assert!(
            svg.contains(&colour(0.0)) && svg.contains(&colour(1.0)),
            "min and max colours used"
        );
        assert!(
            svg.contains(">1.00<") && svg.contains(">3.00<"),
            "colour bar labelled with the range"
        );
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
        assert_eq!(svg.matches("<title>").count(), 2);
    }

    #[test]
    fn no_model_says_so() {
        let mut i = input(MapLayer::Std);
        for p in &mut i.plots {
            p.value = None;
        }
        i.path.clear();
        let svg = render_svg(&i);
        assert!(svg.contains("no model yet"));
        assert!(!svg.contains("<polyline"));
    }

    #[test]
    fn colour_scale_endpoints() {
        assert_eq!(colour(0.0), "#440154");
        assert_eq!(colour(1.0), "#fde725");
        assert_eq!(colour(f64::NAN), colour(0.0));
    }
}
