//! `GET /v1/fields/{id}/map.svg` (and `map.png`, the same picture rasterised by
//! [`super::png`]): a picture of the field for a person.
//!
//! Each plot's cell is coloured by the chosen layer (posterior mean, posterior std, or number of
//! readings) on a viridis-like scale; the colour bar names the layer, the field's unit and the
//! scale (`fixed`: the prior's range, the same in every snapshot of the field; `auto`: this
//! picture's range; counts are labelled as integers). Columns and rows that hold no plot (the
//! blocked crop rows between plot columns, the alleys) are drawn narrow, so the plots read as one
//! heat map; the axes carry plot column and range labels (grid column and row for grid layouts).
//! Plots with a static reading get a ring, plots with only mobile readings a dot, holdout plots a
//! dashed outline; every marker has a white halo (or, in the raster, the contrasting colour of its
//! cell) so it stays visible on every colour. The last stored plan is drawn on top: its path, its
//! static plots numbered in visit order, and the robot's start and end pose as triangles pointing
//! their heading. The title names the field, the version shown and the plan (id, version, time).
//!
//! Fields with more than [`VECTOR_MAX_PLOTS`] plots are drawn as one embedded PNG (one block of
//! pixels per cell, markers included) with the plan and the axes as vectors on top, so a
//! 20,000-plot field stays a few hundred kilobytes instead of tens of thousands of elements.
//! Rendering is a pure function of [`MapInput`] so it can be tested without a server. The
//! response carries an `ETag` (version and plan) and `Cache-Control: no-cache`; a matching
//! `If-None-Match` is a 304 without rendering.

use std::fmt::Write as _;

use axum::extract::{Path, State};
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

use super::dto::{HeadingBody, MapLayer, MapQuery, MapScale, PlanBody, PlanResponse, PngImage};
use super::error::{ApiError, Problem};
use super::extract::ApiQuery;
use super::live::{Work, with_session_as};
use super::state::AppState;
use crate::field::LayoutSpec;
use crate::fusion::MeasurementKind;
use crate::gp::MeanSpec;
use crate::session::FieldSession;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

/// This resource's routes, merged into `/v1` by [`super::router`].
pub(super) fn routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(map_svg))
        .routes(routes!(map_png))
}

/// Above this many plots the cells are drawn as one embedded raster image.
pub const VECTOR_MAX_PLOTS: usize = 2500;

/// Largest side of the grid drawing, in pixels.
const MAP_PX: f64 = 760.0;

/// Colour of the plan's path and of the numbered static plots: the first robot's (by id).
const PATH_COLOUR: &str = "#e7298a";
/// One colour per robot, by robot id (the first is [`PATH_COLOUR`]; more robots reuse them):
/// distinct from each other and from the viridis cells under them.
const ROBOT_COLOURS: [&str; 6] = [
    PATH_COLOUR,
    "#d95f02",
    "#e6e6e6",
    "#e41a1c",
    "#a6761d",
    "#ff7f00",
];

fn robot_colour(k: usize) -> &'static str {
    ROBOT_COLOURS[k % ROBOT_COLOURS.len()]
}
const BLOCKED_COLOUR: &str = "#c8c8c8";
const FREE_COLOUR: &str = "#f1f1f1";
const NO_MODEL_COLOUR: &str = "#a9a9a9";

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

/// A pose of the robot on the map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MapPose {
    pub cell: (usize, usize),
    pub heading: HeadingBody,
}

/// A robot's latest stored plan, as drawn.
#[derive(Clone, Debug, PartialEq)]
pub struct MapPlan {
    pub plan_id: i64,
    pub robot_id: String,
    /// Still active: its path and static plots are drawn; otherwise only where it ended (the
    /// robot's last known pose).
    pub active: bool,
    /// Its status's name (`active`, `done`, ...), for the key.
    pub status: String,
    /// The field version the plan was computed against.
    pub version: i64,
    pub created_at: String,
    /// The path's cells, start first.
    pub path: Vec<(usize, usize)>,
    /// The static plots' cells in visit order (numbered 1, 2, ... on the map).
    pub waypoints: Vec<(usize, usize)>,
    pub start: MapPose,
    pub end: MapPose,
}

/// One axis: its title and the labels of some grid rows (or columns), by grid index.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MapAxis {
    pub title: String,
    pub labels: Vec<(usize, String)>,
}

/// Everything the picture shows.
#[derive(Clone, Debug, PartialEq)]
pub struct MapInput {
    pub title: String,
    /// The field version the picture shows.
    pub version: i64,
    pub layer: MapLayer,
    /// The trait's unit (None: unitless).
    pub unit: Option<String>,
    pub scale: MapScale,
    /// The colour range of the fixed scale (None: from the values shown).
    pub fixed_range: Option<(f64, f64)>,
    pub height: usize,
    pub width: usize,
    /// Row-major, `height * width`.
    pub free: Vec<bool>,
    pub plots: Vec<MapPlot>,
    /// Each robot's latest plan, by robot id (a colour each, in this order).
    pub plans: Vec<MapPlan>,
    pub rows: MapAxis,
    pub columns: MapAxis,
}

/// The route of one of the two pictures ([`ImageFormat`]): its handler and its spec, which
/// differ only in the format, the path, the body type and content type, and the 422's causes.
macro_rules! map_route {
    ($(#[$doc:meta])* $name:ident($format:ident): $path:literal, $body:ty, $content:literal,
        $image:literal, $refused:literal) => {
        $(#[$doc])*
        #[utoipa::path(get, path = $path, tag = "model", security(("bearer" = [])),
            params(("id" = String, Path, description = "Field id"), MapQuery),
            responses(
                (status = 200, description = $image, body = $body, content_type = $content,
                    headers(("etag" = String, description = "Changes with the field version, the last plan and the query"),
                        ("cache-control" = String, description = "`no-cache`: revalidate with `If-None-Match`"))),
                (status = 304, description = "`If-None-Match` matched: the picture has not changed"),
                (status = 422, description = $refused, body = Problem, content_type = "application/problem+json"),
            ))]
        pub async fn $name(
            State(state): State<AppState>,
            Path(id): Path<String>,
            request_headers: HeaderMap,
            ApiQuery(query): ApiQuery<MapQuery>,
        ) -> Result<Response, ApiError> {
            map_image(&state, &id, &request_headers, &query, ImageFormat::$format).await
        }
    };
}

map_route!(
    /// The map of a field.
    map_svg(Svg): "/v1/fields/{id}/map.svg", String, "image/svg+xml", "SVG image",
    "Unknown layer or scale"
);

map_route!(
    /// The map of a field as a PNG: the SVG's picture rasterised (twice its size, the longer side
    /// at most 4,096 pixels), for reports and viewers without SVG.
    map_png(Png): "/v1/fields/{id}/map.png", PngImage, "image/png", "PNG image",
    "Unknown layer or scale, or the image would exceed the request's memory limit"
);

/// The two pictures of a field: the same drawing, as vectors or rasterised.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum ImageFormat {
    Svg,
    Png,
}

impl ImageFormat {
    /// The name in the map's entity tag.
    fn as_str(self) -> &'static str {
        match self {
            Self::Svg => "svg",
            Self::Png => "png",
        }
    }
}

/// A map response: 304 when `If-None-Match` matches, else the picture in `format` with its
/// `ETag` and `Cache-Control`.
async fn map_image(
    state: &AppState,
    id: &str,
    request_headers: &HeaderMap,
    query: &MapQuery,
    format: ImageFormat,
) -> Result<Response, ApiError> {
    let (input, team) = match draw(state, id, request_headers, query, format.as_str()).await? {
        Drawn::NotModified(response) => return Ok(response),
        Drawn::Input(drawn) => *drawn,
    };
    // The session may be ahead of the version first read: tag what was drawn.
    let etag = map_etag(input.version, team, query, format.as_str());
    let mut response = match format {
        ImageFormat::Svg => (
            [(header::CONTENT_TYPE, "image/svg+xml")],
            render_svg(&input),
        )
            .into_response(),
        ImageFormat::Png => {
            let max_bytes = state.limits.max_request_bytes;
            // Rasterising takes tens of milliseconds on large fields: off the async threads.
            let png = tokio::task::spawn_blocking(move || {
                super::png::svg_to_png(&render_svg(&input), max_bytes)
            })
            .await
            .map_err(ApiError::internal)?
            .map_err(|e| match e {
                super::png::RasterError::TooLarge { bytes, max, .. } => {
                    super::convert::too_much_memory("", "this picture", bytes, max)
                }
                other => ApiError::internal(other),
            })?;
            PngImage(png).into_response()
        }
    };
    set_cache_headers(response.headers_mut(), &etag);
    Ok(response)
}

impl IntoResponse for PngImage {
    fn into_response(self) -> Response {
        ([(header::CONTENT_TYPE, "image/png")], self.0).into_response()
    }
}

/// A map request's outcome before rendering: a 304, or what to draw.
enum Drawn {
    NotModified(Response),
    /// What to draw and the team tag it was drawn with.
    Input(Box<(MapInput, u64)>),
}

/// Answers a matching `If-None-Match` with a 304 before any work; otherwise gathers what the
/// map of `id` shows (layer values, readings, the last plan) from the caught-up session.
async fn draw(
    state: &AppState,
    id: &str,
    request_headers: &HeaderMap,
    query: &MapQuery,
    format: &str,
) -> Result<Drawn, ApiError> {
    let layer = query.layer.unwrap_or_default();
    let scale = query.scale.unwrap_or_default();
    super::extract::check_field_id(id)?;
    let version = state
        .store
        .field_version(id)
        .await?
        .ok_or_else(|| super::error::unknown_field(id))?;
    let mut latest = state.store.latest_plans(id).await?;
    latest.sort_by(|a, b| a.robot_id.cmp(&b.robot_id));
    let team = super::convert::team_tag(&latest);
    let etag = map_etag(version, team, query, format);
    if if_none_match(request_headers, &etag) {
        return Ok(Drawn::NotModified(not_modified(&etag)));
    }
    let meta = state.field_meta(id).await?;
    let plans: Vec<_> = latest
        .iter()
        .filter_map(|stored| {
            let response: PlanResponse = serde_json::from_str(&stored.response_json).ok()?;
            let request: PlanBody = serde_json::from_str(&stored.request_json).ok()?;
            Some((stored.clone(), request, response))
        })
        .collect();
    let work = Work::Predict {
        plots: meta.config.plots.len(),
    };
    let t = match &query.trait_name {
        None => 0,
        Some(name) => meta
            .config
            .trait_index(Some(name))
            .map_err(|e| ApiError::validation("/trait", e.reason))?,
    };
    let traits = meta.config.trait_specs();
    let unit = traits[t].unit.clone().or_else(|| meta.config.unit.clone());
    let title = match traits.len() {
        1 => format!("field {}", meta.config.name),
        _ => format!("field {}: {}", meta.config.name, traits[t].name),
    };
    let (mut input, seen) =
        with_session_as(state, id, None, work, move |session, _meta, budget| {
            let values = layer_values(session, layer, t, budget)?;
            let mut input = map_input(session, layer, values);
            input.title = title;
            input.unit = unit;
            input.scale = scale;
            input.fixed_range = match scale {
                MapScale::Fixed => fixed_range(session, layer, t, &input.plots),
                MapScale::Auto => None,
            };
            input.plans = plans
                .iter()
                .map(|(stored, request, response)| map_plan(session, stored, request, response))
                .collect();
            Ok(input)
        })
        .await?;
    input.version = seen;
    Ok(Drawn::Input(Box::new((input, team))))
}

/// The map's entity tag: it changes with the field version, the robots' latest plans (`team`,
/// [`super::convert::team_tag`]), the query and the format (`svg`, `png`).
fn map_etag(version: i64, team: u64, query: &MapQuery, format: &str) -> String {
    let layer = match query.layer.unwrap_or_default() {
        MapLayer::Mean => "mean",
        MapLayer::Std => "std",
        MapLayer::Samples => "samples",
    };
    let scale = match query.scale.unwrap_or_default() {
        MapScale::Fixed => "fixed",
        MapScale::Auto => "auto",
    };
    let tag = format!("map-{version}-{team:016x}-{layer}-{scale}-{format}");
    match &query.trait_name {
        None => format!("\"{tag}\""),
        Some(name) => format!(
            "\"{tag}-{:016x}\"",
            super::convert::content_hash(name.as_bytes())
        ),
    }
}

/// Whether `If-None-Match` names `etag` (or is `*`); weak tags match too (RFC 9110 13.1.2).
pub fn if_none_match(headers: &HeaderMap, etag: &str) -> bool {
    headers
        .get_all(header::IF_NONE_MATCH)
        .iter()
        .filter_map(|v| v.to_str().ok())
        .flat_map(|v| v.split(','))
        .map(|tag| tag.trim().trim_start_matches("W/"))
        .any(|tag| tag == "*" || tag == etag)
}

/// `ETag` and `Cache-Control: no-cache` (store, but revalidate every time).
pub fn set_cache_headers(headers: &mut HeaderMap, etag: &str) {
    if let Ok(value) = HeaderValue::from_str(etag) {
        headers.insert(header::ETAG, value);
    }
    headers.insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
}

/// A 304 with the entity's tag.
pub fn not_modified(etag: &str) -> Response {
    let mut response = StatusCode::NOT_MODIFIED.into_response();
    set_cache_headers(response.headers_mut(), etag);
    response
}

/// The layer's value per plot for trait `t` (None for every plot without a model).
fn layer_values(
    session: &FieldSession,
    layer: MapLayer,
    t: usize,
    budget: &crate::work::WorkBudget,
) -> Result<Vec<Option<f64>>, ApiError> {
    let n = session.plot_count();
    if layer == MapLayer::Samples {
        let mut counts = vec![0usize; n];
        for r in session.readings().iter().filter(|r| r.trait_index == t) {
            counts[r.plot] += 1;
        }
        return Ok(counts.into_iter().map(|c| Some(c as f64)).collect());
    }
    if !session.is_fitted() {
        return Ok(vec![None; n]);
    }
    let all: Vec<usize> = (0..n).collect();
    Ok(session
        .predict_trait(&all, t, budget)?
        .into_iter()
        .map(|p| {
            Some(if layer == MapLayer::Std {
                p.variance.max(0.0).sqrt()
            } else {
                p.mean
            })
        })
        .collect())
}

/// The map of `session` with the given values (no plan, default title and scale).
pub fn map_input(session: &FieldSession, layer: MapLayer, values: Vec<Option<f64>>) -> MapInput {
    let n = session.plot_count();
    let mut statics = vec![0usize; n];
    let mut mobiles = vec![0usize; n];
    for r in session.readings() {
        match r.kind {
            MeasurementKind::Static => statics[r.plot] += 1,
            MeasurementKind::Mobile => mobiles[r.plot] += 1,
        }
    }
    let mut holdout = vec![false; n];
    for p in session.holdout_plots() {
        holdout[p] = true;
    }
    let field = session.field();
    let layout = field.layout();
    let (height, width) = (layout.height(), layout.width());
    let free = (0..height * width)
        .map(|i| layout.is_free((i / width, i % width)))
        .collect();
    let plots = (0..n)
        .map(|p| MapPlot {
            id: session.plot_id(p).to_string(),
            cell: field.plot_cell(p),
            value: values.get(p).copied().flatten(),
            static_readings: statics[p],
            mobile_readings: mobiles[p],
            holdout: holdout[p],
        })
        .collect();
    let (rows, columns) = axes(session);
    MapInput {
        title: String::new(),
        version: 0,
        layer,
        unit: None,
        scale: MapScale::Auto,
        fixed_range: None,
        height,
        width,
        free,
        plots,
        plans: Vec::new(),
        rows,
        columns,
    }
}

/// Row and column labels: ranges and plot columns for rows_ranges fields, grid indices otherwise.
fn axes(session: &FieldSession) -> (MapAxis, MapAxis) {
    let layout = session.field().layout();
    match &session.config().layout {
        LayoutSpec::RowsRanges(spec) => {
            let rows = (1..=spec.ranges)
                .filter_map(|r| {
                    layout
                        .plot_position_cell(0, r)
                        .ok()
                        .map(|(row, _)| (row, r.to_string()))
                })
                .collect();
            let columns = (0..spec.plot_columns)
                .map(|c| (2 * c, c.to_string()))
                .collect();
            (
                MapAxis {
                    title: "range".into(),
                    labels: rows,
                },
                MapAxis {
                    title: "plot column".into(),
                    labels: columns,
                },
            )
        }
        LayoutSpec::Grid(_) => (
            MapAxis {
                title: "grid row".into(),
                labels: (0..layout.height()).map(|r| (r, r.to_string())).collect(),
            },
            MapAxis {
                title: "grid column".into(),
                labels: (0..layout.width()).map(|c| (c, c.to_string())).collect(),
            },
        ),
    }
}

/// The prior's range for `layer`: mean +- 2 prior std, 0 to the prior std, 0 to the most
/// readings of a plot. None without hyperparameters (mean and std).
pub fn fixed_range(
    session: &FieldSession,
    layer: MapLayer,
    t: usize,
    plots: &[MapPlot],
) -> Option<(f64, f64)> {
    if layer == MapLayer::Samples {
        let most = plots.iter().filter_map(|p| p.value).fold(0.0_f64, f64::max);
        return Some((0.0, most.max(1.0)));
    }
    let config = session.config();
    let gp = match config.traits.get(t) {
        Some(spec) => config.gp.as_ref()?.for_trait(&spec.name),
        None => config.gp.as_ref()?,
    };
    let prior_std = gp.outputscale.max(0.0).sqrt();
    if layer == MapLayer::Std {
        return Some((0.0, prior_std));
    }
    let mean = match gp.mean {
        MeanSpec::Fixed(m) => m,
        MeanSpec::Data => {
            let (sum, count) = (0..session.plot_count())
                .filter_map(|p| session.fused_trait(p, t))
                .fold((0.0, 0usize), |(s, c), f| (s + f.value, c + 1));
            if count == 0 { 0.0 } else { sum / count as f64 }
        }
    };
    Some((mean - 2.0 * prior_std, mean + 2.0 * prior_std))
}

/// A stored plan as the map draws it: static plots in the order the path reaches them.
fn map_plan(
    session: &FieldSession,
    stored: &crate::store::StoredPlan,
    request: &PlanBody,
    response: &PlanResponse,
) -> MapPlan {
    let cell_of = |id: &str| session.plot_index(id).map(|p| session.field().plot_cell(p));
    let waypoints = response
        .observations
        .iter()
        .filter(|o| o.kind == super::dto::KindBody::Static)
        .filter_map(|o| cell_of(&o.plot_id))
        .collect();
    let path: Vec<(usize, usize)> = response.path.iter().map(|&[r, c]| (r, c)).collect();
    let start_cell = (request.pose.cell[0], request.pose.cell[1]);
    MapPlan {
        plan_id: stored.id,
        robot_id: stored.robot_id.clone(),
        active: stored.status == crate::store::PlanStatus::Active,
        status: stored.status.as_str().to_string(),
        version: response.version,
        created_at: stored.created_at.clone(),
        end: MapPose {
            cell: path.last().copied().unwrap_or(start_cell),
            heading: response.end_heading,
        },
        start: MapPose {
            cell: start_cell,
            heading: request.pose.heading,
        },
        path,
        waypoints,
    }
}

/// Viridis-like colour for t in [0, 1], as RGB.
fn rgb(t: f64) -> [u8; 3] {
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
    [mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2)]
}

/// Viridis-like colour for t in [0, 1], as `#rrggbb`.
fn colour(t: f64) -> String {
    hex(rgb(t))
}

fn hex([r, g, b]: [u8; 3]) -> String {
    format!("#{r:02x}{g:02x}{b:02x}")
}

fn parse_hex(colour: &str) -> [u8; 3] {
    let channel = |i: usize| u8::from_str_radix(&colour[i..i + 2], 16).unwrap_or(0);
    [channel(1), channel(3), channel(5)]
}

/// Black or white, whichever stands out on `background`.
fn contrast([r, g, b]: [u8; 3]) -> [u8; 3] {
    let luminance = 0.2126 * r as f64 + 0.7152 * g as f64 + 0.0722 * b as f64;
    if luminance > 140.0 {
        [0, 0, 0]
    } else {
        [255, 255, 255]
    }
}

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

/// A value for a label: 3 significant digits, scientific when very large or small.
fn label(v: f64) -> String {
    if v == 0.0 {
        "0".into()
    } else if v.abs() >= 1e5 || v.abs() < 0.01 {
        format!("{v:.2e}")
    } else if v.abs() >= 100.0 {
        format!("{v:.0}")
    } else if v.abs() >= 10.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// Where each grid row and column lies: columns and rows without a plot are drawn narrow.
struct Geometry {
    left: f64,
    top: f64,
    /// x of each column's left edge, then the grid's right edge (`width + 1` entries).
    xs: Vec<f64>,
    ys: Vec<f64>,
    /// The size of a plot's cell.
    cell: f64,
}

impl Geometry {
    fn new(input: &MapInput, left: f64, top: f64, raster: bool) -> Self {
        let mut col_has = vec![false; input.width];
        let mut row_has = vec![false; input.height];
        for p in &input.plots {
            if p.cell.0 < input.height && p.cell.1 < input.width {
                row_has[p.cell.0] = true;
                col_has[p.cell.1] = true;
            }
        }
        let weights = |has: &[bool], narrow: f64| -> Vec<f64> {
            let any = has.iter().any(|&h| h);
            has.iter()
                .map(|&h| if h || !any { 1.0 } else { narrow })
                .collect()
        };
        let col_w = weights(&col_has, 0.35);
        let row_w = weights(&row_has, 0.5);
        let units = col_w.iter().sum::<f64>().max(row_w.iter().sum::<f64>());
        let mut cell = (MAP_PX / units.max(1.0)).clamp(2.0, 28.0);
        if raster {
            cell = cell.floor();
        }
        let edges = |w: &[f64], origin: f64| {
            let mut at = origin;
            let mut out = Vec::with_capacity(w.len() + 1);
            out.push(at);
            for &u in w {
                at += if raster {
                    (u * cell).round().max(1.0)
                } else {
                    u * cell
                };
                out.push(at);
            }
            out
        };
        Self {
            left,
            top,
            xs: edges(&col_w, left),
            ys: edges(&row_w, top),
            cell,
        }
    }

    fn grid_w(&self) -> f64 {
        self.xs.last().copied().unwrap_or(self.left) - self.left
    }

    fn grid_h(&self) -> f64 {
        self.ys.last().copied().unwrap_or(self.top) - self.top
    }

    /// x, y, width, height of a cell (a zero rectangle for a cell off the grid).
    fn rect(&self, (r, c): (usize, usize)) -> (f64, f64, f64, f64) {
        match (self.xs.get(c..c + 2), self.ys.get(r..r + 2)) {
            (Some(x), Some(y)) => (x[0], y[0], x[1] - x[0], y[1] - y[0]),
            _ => (self.left, self.top, 0.0, 0.0),
        }
    }

    fn centre(&self, cell: (usize, usize)) -> (f64, f64) {
        let (x, y, w, h) = self.rect(cell);
        (x + w / 2.0, y + h / 2.0)
    }
}

fn layer_name(layer: MapLayer) -> &'static str {
    match layer {
        MapLayer::Mean => "posterior mean",
        MapLayer::Std => "posterior std",
        MapLayer::Samples => "readings per plot",
    }
}

/// The colour range and whether values fall outside it (below, above).
fn colour_range(input: &MapInput) -> Option<((f64, f64), bool, bool)> {
    let values: Vec<f64> = input
        .plots
        .iter()
        .filter_map(|p| p.value)
        .filter(|v| v.is_finite())
        .collect();
    if values.is_empty() {
        return None;
    }
    let (lo, hi) = values
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
    let (lo_s, hi_s) = match (input.layer, input.fixed_range) {
        (_, Some((a, b))) if a.is_finite() && b.is_finite() && b > a => (a, b),
        (MapLayer::Samples, _) => (0.0, hi.max(1.0)),
        _ if hi > lo => (lo, hi),
        _ => (lo - 0.5, lo + 0.5),
    };
    Some(((lo_s, hi_s), lo < lo_s, hi > hi_s))
}

/// Renders the map as a standalone SVG document.
pub fn render_svg(input: &MapInput) -> String {
    let raster = input.plots.len() > VECTOR_MAX_PLOTS;
    let (left, top) = (66.0, 104.0);
    let geo = Geometry::new(input, left, top, raster);
    let (grid_w, grid_h) = (geo.grid_w(), geo.grid_h());
    let legend_x = left + grid_w + 34.0;
    let range = colour_range(input);
    let t_of = |v: f64| match range {
        Some(((lo, hi), _, _)) => (v - lo) / (hi - lo),
        None => 0.0,
    };
    let unit = input.unit.as_deref().filter(|u| !u.is_empty());
    let layer_name = layer_name(input.layer);
    let heading = match (input.layer, unit) {
        (MapLayer::Samples, _) | (_, None) => layer_name.to_string(),
        (_, Some(u)) => format!("{layer_name} ({u})"),
    };
    let plan_line = plan_line(input);
    let title = format!("{} — {heading}", input.title);
    let text_w = |s: &str, px: f64| s.chars().count() as f64 * px;
    let total_w = (legend_x + 310.0)
        .max(left + text_w(&title, 9.5) + 20.0)
        .max(left + text_w(&plan_line, 6.6) + 20.0);
    let team_rows = if input.plans.len() > 1 {
        input.plans.len()
    } else {
        0
    };
    let legend_rows = 10.0 + team_rows as f64;
    let total_h = (top + grid_h + 24.0).max(top + 220.0 + legend_rows * 20.0);
    let mut s = String::with_capacity(64 * 1024);
    let _ = write!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{total_w:.0}" height="{total_h:.0}" viewBox="0 0 {total_w:.0} {total_h:.0}" font-family="sans-serif" font-size="12" data-version="{}">"#,
        input.version
    );
    let _ = write!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    let _ = write!(
        s,
        r#"<text x="{left}" y="24" font-size="16" font-weight="bold">{}</text>"#,
        escape(&title)
    );
    let _ = write!(
        s,
        r##"<text x="{left}" y="44" fill="#333">{}</text>"##,
        escape(&plan_line)
    );
    write_hint(&mut s, left, raster);
    write_axes(&mut s, input, &geo);
    if raster {
        write_raster(&mut s, input, &geo, &t_of);
    } else {
        // Crisp edges: no hairline seams between neighbouring cells.
        s.push_str(r#"<g shape-rendering="crispEdges">"#);
        write_vector_cells(&mut s, input, &geo, &t_of, layer_name);
        s.push_str("</g>");
    }
    for (k, plan) in input.plans.iter().enumerate() {
        if plan.active {
            write_plan(&mut s, plan, &geo, robot_colour(k));
        } else {
            write_ended_plan(&mut s, plan, &geo, robot_colour(k));
        }
    }
    write_colour_bar(&mut s, input, range, legend_x, top, &heading);
    write_key(
        &mut s,
        legend_x,
        top + 240.0,
        raster,
        !input.plans.is_empty(),
    );
    if input.plans.len() > 1 {
        write_team_key(&mut s, legend_x, top + 240.0 + 10.0 * 20.0, &input.plans);
    }
    s.push_str("</svg>");
    s
}

/// The reading hint under the plan line (how to get each plot's values).
fn write_hint(s: &mut String, left: f64, raster: bool) {
    let hint = if raster {
        "north is up; drawn as an image (large field): the page's table and the API give each plot's values"
    } else {
        "north is up; hover a plot for its values"
    };
    let _ = write!(
        s,
        r##"<text x="{left}" y="62" fill="#666" font-size="11">{hint}</text>"##
    );
}

/// The line under the title: the version shown and the newest plan (robot, status, when), and
/// how many robots the map shows.
fn plan_line(input: &MapInput) -> String {
    let last = input.plans.iter().max_by_key(|p| p.plan_id);
    let robots = match input.plans.len() {
        0 | 1 => String::new(),
        n => format!(
            " · {n} robots, {} with an active plan",
            input.plans.iter().filter(|p| p.active).count()
        ),
    };
    match last {
        Some(p) => format!(
            "version {} · last plan #{} (robot {}, {}, computed at version {}, {}){robots}",
            input.version, p.plan_id, p.robot_id, p.status, p.version, p.created_at
        ),
        None => format!("version {} · no plan yet", input.version),
    }
}

/// Column labels above the grid, row labels on its left, thinned to stay legible.
fn write_axes(s: &mut String, input: &MapInput, geo: &Geometry) {
    let top = geo.top;
    let _ = write!(
        s,
        r##"<text x="{:.1}" y="{:.1}" text-anchor="middle" fill="#333">{}</text>"##,
        geo.left + geo.grid_w() / 2.0,
        top - 24.0,
        escape(&input.columns.title)
    );
    let mut last = f64::NEG_INFINITY;
    for (c, text) in &input.columns.labels {
        let (x, _) = geo.centre((0, *c));
        let w = 7.0 * text.len() as f64 + 6.0;
        if *c >= input.width || x - last < w {
            continue;
        }
        last = x;
        let _ = write!(
            s,
            r##"<text x="{x:.1}" y="{:.1}" text-anchor="middle" font-size="10" fill="#333">{}</text>"##,
            top - 6.0,
            escape(text)
        );
    }
    let (mid_x, mid_y) = (14.0, top + geo.grid_h() / 2.0);
    let _ = write!(
        s,
        r##"<text x="{mid_x}" y="{mid_y:.1}" text-anchor="middle" fill="#333" transform="rotate(-90 {mid_x} {mid_y:.1})">{}</text>"##,
        escape(&input.rows.title)
    );
    let mut last = f64::NEG_INFINITY;
    for (r, text) in &input.rows.labels {
        let (_, y) = geo.centre((*r, 0));
        if *r >= input.height || y - last < 13.0 {
            continue;
        }
        last = y;
        let _ = write!(
            s,
            r##"<text x="{:.1}" y="{:.1}" text-anchor="end" font-size="10" fill="#333">{}</text>"##,
            geo.left - 5.0,
            y + 3.5,
            escape(text)
        );
    }
}

/// Cells as rectangles: blocked runs, plots with tooltips, reading and holdout markers.
fn write_vector_cells(
    s: &mut String,
    input: &MapInput,
    geo: &Geometry,
    t_of: &dyn Fn(f64) -> f64,
    layer_name: &str,
) {
    let _ = write!(
        s,
        r#"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="{FREE_COLOUR}"/>"#,
        geo.left,
        geo.top,
        geo.grid_w(),
        geo.grid_h()
    );
    write_blocked_runs(s, input, geo);
    let counts = input.layer == MapLayer::Samples;
    for p in &input.plots {
        let (x, y, w, h) = geo.rect(p.cell);
        let fill = p
            .value
            .map_or_else(|| NO_MODEL_COLOUR.to_string(), |v| colour(t_of(v)));
        let value = match p.value {
            None => "no model".to_string(),
            Some(v) if counts => format!("{v:.0}"),
            Some(v) => label(v),
        };
        let _ = write!(
            s,
            r#"<rect x="{x:.1}" y="{y:.1}" width="{w:.1}" height="{h:.1}" fill="{fill}"><title>{} {}: {value}; {} static, {} mobile readings{}</title></rect>"#,
            escape(&p.id),
            layer_name,
            p.static_readings,
            p.mobile_readings,
            if p.holdout { "; holdout" } else { "" }
        );
        write_plot_markers(s, p, (x, y, w, h));
    }
}

/// The blocked cells, one rectangle per vertical run.
fn write_blocked_runs(s: &mut String, input: &MapInput, geo: &Geometry) {
    for c in 0..input.width {
        let mut r = 0;
        while r < input.height {
            let blocked = |r: usize| {
                !input
                    .free
                    .get(r * input.width + c)
                    .copied()
                    .unwrap_or(false)
            };
            if !blocked(r) {
                r += 1;
                continue;
            }
            let start = r;
            while r < input.height && blocked(r) {
                r += 1;
            }
            let (x, y, w, _) = geo.rect((start, c));
            let bottom = geo.ys[r];
            let _ = write!(
                s,
                r#"<rect x="{x:.1}" y="{y:.1}" width="{w:.1}" height="{:.1}" fill="{BLOCKED_COLOUR}"/>"#,
                bottom - y
            );
        }
    }
}

/// A plot's holdout outline and its reading marker (a ring: static readings; a dot: mobile only).
fn write_plot_markers(s: &mut String, p: &MapPlot, (x, y, w, h): (f64, f64, f64, f64)) {
    if p.holdout {
        let i = (w.min(h) * 0.12).max(1.0);
        let _ = write!(
            s,
            r##"<rect x="{:.1}" y="{:.1}" width="{:.1}" height="{:.1}" fill="none" stroke="#fff" stroke-width="1.2"/><rect x="{0:.1}" y="{1:.1}" width="{2:.1}" height="{3:.1}" fill="none" stroke="#000" stroke-width="1.2" stroke-dasharray="2,2"/>"##,
            x + i,
            y + i,
            (w - 2.0 * i).max(0.5),
            (h - 2.0 * i).max(0.5)
        );
    }
    let (cx, cy) = (x + w / 2.0, y + h / 2.0);
    let size = w.min(h);
    if p.static_readings > 0 {
        let r = (size * 0.3).max(2.5);
        let _ = write!(
            s,
            r##"<circle cx="{cx:.1}" cy="{cy:.1}" r="{r:.1}" fill="none" stroke="#fff" stroke-width="3.2"/><circle cx="{cx:.1}" cy="{cy:.1}" r="{r:.1}" fill="none" stroke="#000" stroke-width="1.4"/>"##
        );
    } else if p.mobile_readings > 0 {
        let r = (size * 0.13).max(1.6);
        let _ = write!(
            s,
            r##"<circle cx="{cx:.1}" cy="{cy:.1}" r="{r:.1}" fill="#fff" stroke="#000" stroke-width="0.9"/>"##
        );
    }
}

/// Cells as one PNG (one block of pixels per cell), markers in the cell's contrasting colour.
fn write_raster(s: &mut String, input: &MapInput, geo: &Geometry, t_of: &dyn Fn(f64) -> f64) {
    let px = |v: f64| v.round() as usize;
    let mut raster = Raster::new(px(geo.grid_w()).max(1), px(geo.grid_h()).max(1));
    let free = parse_hex(FREE_COLOUR);
    let blocked = parse_hex(BLOCKED_COLOUR);
    for r in 0..input.height {
        for c in 0..input.width {
            let (x, y, cw, ch) = geo.rect((r, c));
            let is_free = input
                .free
                .get(r * input.width + c)
                .copied()
                .unwrap_or(false);
            let (x0, y0) = (px(x - geo.left), px(y - geo.top));
            let colour = if is_free { free } else { blocked };
            raster.fill(x0, y0, x0 + px(cw), y0 + px(ch), colour);
        }
    }
    let no_model = parse_hex(NO_MODEL_COLOUR);
    for p in &input.plots {
        let (x, y, cw, ch) = geo.rect(p.cell);
        let cell = (px(x - geo.left), px(y - geo.top), px(cw), px(ch));
        let bg = p.value.map_or(no_model, |v| rgb(t_of(v)));
        raster.fill(cell.0, cell.1, cell.0 + cell.2, cell.1 + cell.3, bg);
        raster.plot_marks(p, cell, contrast(bg));
    }
    let png = encode_png(raster.w, raster.h, &raster.image);
    let _ = write!(
        s,
        r#"<image x="{:.1}" y="{:.1}" width="{}" height="{}" image-rendering="pixelated" href="data:image/png;base64,"#,
        geo.left, geo.top, raster.w, raster.h
    );
    base64_into(s, &png);
    s.push_str(r#""/>"#);
}

/// An RGB image, `w x h` pixels, row by row.
struct Raster {
    w: usize,
    h: usize,
    image: Vec<u8>,
}

impl Raster {
    fn new(w: usize, h: usize) -> Self {
        Raster {
            w,
            h,
            image: vec![0u8; w * h * 3],
        }
    }

    /// Paints the pixels `x0..x1` x `y0..y1` (clipped to the image).
    fn fill(&mut self, x0: usize, y0: usize, x1: usize, y1: usize, rgb: [u8; 3]) {
        for y in y0..y1.min(self.h) {
            for x in x0..x1.min(self.w) {
                let i = (y * self.w + x) * 3;
                self.image[i..i + 3].copy_from_slice(&rgb);
            }
        }
    }

    /// A plot's markers in `mark` inside its cell `(x0, y0, cw, ch)`: a square ring (static
    /// readings), a centre block (mobile only), dotted top and bottom edges (holdout).
    fn plot_marks(
        &mut self,
        p: &MapPlot,
        (x0, y0, cw, ch): (usize, usize, usize, usize),
        mark: [u8; 3],
    ) {
        let side = cw.min(ch);
        if p.static_readings > 0 {
            if side >= 4 {
                // A square ring one pixel inside the cell.
                self.fill(x0 + 1, y0 + 1, x0 + cw - 1, y0 + 2, mark);
                self.fill(x0 + 1, y0 + ch - 2, x0 + cw - 1, y0 + ch - 1, mark);
                self.fill(x0 + 1, y0 + 1, x0 + 2, y0 + ch - 1, mark);
                self.fill(x0 + cw - 2, y0 + 1, x0 + cw - 1, y0 + ch - 1, mark);
            } else {
                self.fill(x0, y0, x0 + cw, y0 + ch, mark);
            }
        } else if p.mobile_readings > 0 {
            let d = (side / 3).max(1);
            let (cx, cy) = (x0 + (cw - d) / 2, y0 + (ch - d) / 2);
            self.fill(cx, cy, cx + d, cy + d, mark);
        }
        if p.holdout && side >= 3 {
            // Dotted top and bottom edges.
            for x in (x0..x0 + cw).step_by(2) {
                self.fill(x, y0, x + 1, y0 + 1, mark);
                self.fill(x, y0 + ch - 1, x + 1, y0 + ch, mark);
            }
        }
    }
}

/// A robot's plan that has ended (done, superseded, abandoned, expired): where it went, dashed
/// and thin, and where the robot stopped; its plots are not numbered (nothing is pending).
fn write_ended_plan(s: &mut String, plan: &MapPlan, geo: &Geometry, colour: &str) {
    let width = (geo.cell * 0.08).clamp(1.0, 2.0);
    if plan.path.len() > 1 {
        let _ = write!(
            s,
            r##"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="{width:.1}" stroke-dasharray="4,3" stroke-linejoin="round"/>"##,
            path_points(plan, geo)
        );
    }
    let size = (geo.cell * 0.9).max(12.0);
    write_robot(s, geo.centre(plan.end.cell), plan.end.heading, size, colour);
}

/// The SVG `points` of a plan's path: its cells' centres.
fn path_points(plan: &MapPlan, geo: &Geometry) -> String {
    let points: Vec<String> = plan
        .path
        .iter()
        .map(|&c| geo.centre(c))
        .map(|(x, y)| format!("{x:.1},{y:.1}"))
        .collect();
    points.join(" ")
}

/// One row per robot: its colour, id, latest plan and that plan's status.
fn write_team_key(s: &mut String, x: f64, y0: f64, plans: &[MapPlan]) {
    for (k, plan) in plans.iter().enumerate() {
        let y = y0 + k as f64 * 20.0;
        let colour = robot_colour(k);
        let _ = write!(
            s,
            r##"<g transform="translate({x},{y:.1})"><line x1="0" x2="18" y1="0" y2="0" stroke="#555" stroke-width="5"/><line x1="0" x2="18" y1="0" y2="0" stroke="{colour}" stroke-width="3"/><text x="24" y="4">robot {}: plan #{} ({})</text></g>"##,
            escape(&plan.robot_id),
            plan.plan_id,
            plan.status
        );
    }
}

/// A plan: the path with a white halo, the robot's start and end poses, numbered static plots,
/// all in the robot's `colour`.
fn write_plan(s: &mut String, plan: &MapPlan, geo: &Geometry, colour: &str) {
    let width = (geo.cell * 0.16).clamp(1.8, 4.0);
    if plan.path.len() > 1 {
        let points = path_points(plan, geo);
        let _ = write!(
            s,
            r##"<polyline points="{points}" fill="none" stroke="#fff" stroke-width="{:.1}" stroke-linejoin="round" stroke-linecap="round"/><polyline points="{points}" fill="none" stroke="{colour}" stroke-width="{width:.1}" stroke-linejoin="round" stroke-linecap="round"/>"##,
            width + 2.6
        );
    }
    let robot = (geo.cell * 0.9).max(12.0);
    let r = (geo.cell * 0.42).max(7.5);
    // A pose on a numbered plot is drawn just ahead of its badge, pointing the same way.
    let place = |pose: &MapPose| {
        let (x, y) = geo.centre(pose.cell);
        if !plan.waypoints.contains(&pose.cell) {
            return (x, y);
        }
        let ahead = r + robot * 0.6;
        match pose.heading {
            HeadingBody::N => (x, y - ahead),
            HeadingBody::E => (x + ahead, y),
            HeadingBody::S => (x, y + ahead),
            HeadingBody::W => (x - ahead, y),
        }
    };
    write_robot(s, place(&plan.start), plan.start.heading, robot, "#000");
    write_robot(s, place(&plan.end), plan.end.heading, robot, colour);
    for (i, &cell) in plan.waypoints.iter().enumerate() {
        let (cx, cy) = geo.centre(cell);
        let _ = write!(
            s,
            r##"<g><circle cx="{cx:.1}" cy="{cy:.1}" r="{r:.1}" fill="#fff" stroke="{colour}" stroke-width="2"/><text x="{cx:.1}" y="{:.1}" text-anchor="middle" font-size="{:.1}" font-weight="bold" fill="#000">{}</text></g>"##,
            cy + r * 0.42,
            r * 1.15,
            i + 1
        );
    }
}

/// A hollow triangle at `(x, y)` pointing `heading` (the ring of a reading under it stays visible).
fn write_robot(s: &mut String, (x, y): (f64, f64), heading: HeadingBody, size: f64, stroke: &str) {
    let angle = match heading {
        HeadingBody::N => 0,
        HeadingBody::E => 90,
        HeadingBody::S => 180,
        HeadingBody::W => 270,
    };
    let h = size / 2.0;
    let _ = write!(
        s,
        r##"<g transform="translate({x:.1},{y:.1}) rotate({angle})"><path d="M0,{:.1} L{:.1},{:.1} L{:.1},{:.1} Z" fill="none" stroke="#fff" stroke-width="4.5" stroke-linejoin="round"/><path d="M0,{0:.1} L{1:.1},{2:.1} L{3:.1},{4:.1} Z" fill="none" stroke="{stroke}" stroke-width="2" stroke-linejoin="round"/></g>"##,
        -h * 1.2,
        h * 0.8,
        h * 0.8,
        -h * 0.8,
        h * 0.8
    );
}

/// The colour bar: layer, unit and scale above it, ticks beside it.
fn write_colour_bar(
    s: &mut String,
    input: &MapInput,
    range: Option<((f64, f64), bool, bool)>,
    x: f64,
    top: f64,
    heading: &str,
) {
    let _ = write!(
        s,
        r#"<text x="{x}" y="{:.1}" font-weight="bold">{}</text>"#,
        top - 8.0,
        escape(heading)
    );
    let scale = scale_caption(input);
    let _ = write!(
        s,
        r##"<text x="{x}" y="{:.1}" font-size="11" fill="#444">{scale}</text>"##,
        top + 8.0
    );
    let (bar_y, bar_h) = (top + 20.0, 170.0);
    let steps = 48;
    for i in 0..steps {
        let t = 1.0 - (i as f64 + 0.5) / steps as f64;
        let y = bar_y + i as f64 * bar_h / steps as f64;
        let _ = write!(
            s,
            r#"<rect x="{x}" y="{y:.1}" width="18" height="{:.2}" fill="{}"/>"#,
            bar_h / steps as f64 + 0.4,
            colour(t)
        );
    }
    let Some(((lo, hi), below, above)) = range else {
        let _ = write!(
            s,
            r#"<text x="{:.1}" y="{:.1}">no model yet:</text><text x="{0:.1}" y="{:.1}">fit the field or give</text><text x="{0:.1}" y="{:.1}">hyperparameters</text>"#,
            x + 26.0,
            bar_y + 14.0,
            bar_y + 30.0,
            bar_y + 46.0
        );
        return;
    };
    let ticks = colour_bar_ticks(input.layer, lo, hi);
    for v in ticks {
        let t = ((v - lo) / (hi - lo)).clamp(0.0, 1.0);
        let y = bar_y + bar_h * (1.0 - t);
        let mut text = if input.layer == MapLayer::Samples {
            format!("{v:.0}")
        } else {
            label(v)
        };
        if above && t >= 1.0 {
            text = format!("≥ {text}");
        }
        if below && t <= 0.0 {
            text = format!("≤ {text}");
        }
        let _ = write!(
            s,
            r#"<line x1="{:.1}" x2="{:.1}" y1="{y:.1}" y2="{y:.1}" stroke="black"/><text x="{:.1}" y="{:.1}">{}</text>"#,
            x + 18.0,
            x + 22.0,
            x + 25.0,
            y + 4.0,
            escape(&text)
        );
    }
}

/// How the colour bar's range was chosen.
fn scale_caption(input: &MapInput) -> &'static str {
    match (input.layer, input.scale, input.fixed_range) {
        (MapLayer::Samples, _, _) => "scale: 0 to the most readings of a plot",
        (_, MapScale::Fixed, Some(_)) if input.layer == MapLayer::Std => {
            "scale: fixed, 0 to the prior std"
        }
        (_, MapScale::Fixed, Some(_)) => "scale: fixed, prior mean ± 2 prior std",
        _ => "scale: auto, this map's range",
    }
}

/// The colour bar's tick values: whole counts for the samples layer, else five even steps.
fn colour_bar_ticks(layer: MapLayer, lo: f64, hi: f64) -> Vec<f64> {
    if layer == MapLayer::Samples {
        let top = hi.round().max(1.0) as u64;
        let step = top.div_ceil(4).max(1);
        (0..=top)
            .step_by(step as usize)
            .chain(std::iter::once(top))
            .collect::<std::collections::BTreeSet<u64>>()
            .into_iter()
            .map(|v| v as f64)
            .collect()
    } else {
        (0..=4).map(|k| lo + (hi - lo) * k as f64 / 4.0).collect()
    }
}

/// The key of every mark the map uses.
fn write_key(s: &mut String, x: f64, y0: f64, raster: bool, has_plan: bool) {
    let mut keys: Vec<(String, &str)> = Vec::new();
    if raster {
        keys.push((
            r##"<rect x="2" y="-6" width="14" height="12" fill="#3b528b"/><rect x="3.5" y="-4.5" width="11" height="9" fill="none" stroke="#fff" stroke-width="1.5"/>"##.into(),
            "static reading (square, black on light cells)",
        ));
        keys.push((
            r##"<rect x="2" y="-6" width="14" height="12" fill="#3b528b"/><rect x="7.5" y="-1.5" width="3" height="3" fill="#fff"/>"##.into(),
            "mobile readings only (dot)",
        ));
    } else {
        keys.push((
            r##"<rect x="2" y="-6" width="14" height="12" fill="#3b528b"/><circle cx="9" cy="0" r="4" fill="none" stroke="#fff" stroke-width="3.2"/><circle cx="9" cy="0" r="4" fill="none" stroke="#000" stroke-width="1.4"/>"##.into(),
            "static reading",
        ));
        keys.push((
            r##"<rect x="2" y="-6" width="14" height="12" fill="#3b528b"/><circle cx="9" cy="0" r="2" fill="#fff" stroke="#000" stroke-width="0.9"/>"##.into(),
            "mobile readings only",
        ));
    }
    keys.push((
        r##"<rect x="2" y="-6" width="14" height="12" fill="#a9a9a9"/><rect x="3.5" y="-4.5" width="11" height="9" fill="none" stroke="#000" stroke-dasharray="2,2"/>"##.into(),
        "holdout plot",
    ));
    keys.push((
        format!(r#"<rect x="2" y="-6" width="14" height="12" fill="{BLOCKED_COLOUR}"/>"#),
        "blocked (crop row)",
    ));
    keys.push((
        format!(
            r##"<rect x="2" y="-6" width="14" height="12" fill="{FREE_COLOUR}" stroke="#999" stroke-width="0.5"/>"##
        ),
        "free, no plot (alley)",
    ));
    if has_plan {
        keys.push((
            format!(
                r#"<line x1="0" x2="18" y1="0" y2="0" stroke="{PATH_COLOUR}" stroke-width="3"/>"#
            ),
            "active plan's path (a colour per robot; dashed: ended)",
        ));
        keys.push((
            format!(
                r##"<circle cx="9" cy="0" r="7" fill="#fff" stroke="{PATH_COLOUR}" stroke-width="2"/><text x="9" y="3.5" text-anchor="middle" font-size="9" font-weight="bold">1</text>"##
            ),
            "static plot, numbered in visit order",
        ));
        keys.push((
            r##"<g transform="translate(9,0) rotate(90)"><path d="M0,-7 L5,5 L-5,5 Z" fill="none" stroke="#000" stroke-width="2"/></g>"##.into(),
            "robot at the plan's start (points its heading)",
        ));
        keys.push((
            format!(
                r#"<g transform="translate(9,0) rotate(90)"><path d="M0,-7 L5,5 L-5,5 Z" fill="none" stroke="{PATH_COLOUR}" stroke-width="2"/></g>"#
            ),
            "robot at the plan's end (ahead of a numbered plot)",
        ));
    }
    for (i, (shape, text)) in keys.iter().enumerate() {
        let y = y0 + i as f64 * 20.0;
        let _ = write!(
            s,
            r#"<g transform="translate({x},{y:.1})">{shape}<text x="24" y="4">{text}</text></g>"#
        );
    }
}

/// A PNG of `rgb` (8-bit RGB, row-major, `width * height * 3` bytes), at the fast level.
fn encode_png(width: usize, height: usize, rgb: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut encoder = png::Encoder::new(&mut out, width as u32, height as u32);
    encoder.set_color(png::ColorType::Rgb);
    encoder.set_depth(png::BitDepth::Eight);
    encoder.set_compression(png::Compression::Fast);
    // Writing into a Vec fails only on a size mismatch, which the raster rules out.
    let written = encoder
        .write_header()
        .and_then(|mut writer| writer.write_image_data(rgb));
    debug_assert!(written.is_ok(), "{written:?}");
    out
}

/// Appends the standard base64 of `bytes` to `s`.
fn base64_into(s: &mut String, bytes: &[u8]) {
    use base64::Engine as _;
    base64::engine::general_purpose::STANDARD.encode_string(bytes, s);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(layer: MapLayer) -> MapInput {
        MapInput {
            title: "demo <field>".into(),
            version: 3,
            layer,
            unit: Some("cm".into()),
            scale: MapScale::Auto,
            fixed_range: None,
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
            plans: vec![MapPlan {
                plan_id: 7,
                robot_id: "default".into(),
                active: true,
                status: "active".into(),
                version: 2,
                created_at: "2026-01-01T00:00:00.000Z".into(),
                path: vec![(0, 0), (1, 0), (1, 1), (1, 2)],
                waypoints: vec![(1, 2)],
                start: MapPose {
                    cell: (0, 0),
                    heading: HeadingBody::S,
                },
                end: MapPose {
                    cell: (1, 2),
                    heading: HeadingBody::E,
                },
            }],
            rows: MapAxis {
                title: "range".into(),
                labels: vec![(0, "1".into()), (1, "2".into())],
            },
            columns: MapAxis {
                title: "plot column".into(),
                labels: vec![(0, "0".into()), (2, "1".into())],
            },
        }
    }

    #[test]
    fn svg_has_cells_plots_legend_axes_and_plan() {
        let svg = render_svg(&input(MapLayer::Mean));
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>"));
        assert!(svg.contains("demo &lt;field&gt;"), "title is escaped");
        assert!(svg.contains("posterior mean (cm)"), "layer and unit");
        assert!(
            svg.contains(
                "version 3 · last plan #7 (robot default, active, computed at version 2, 2026-01-01"
            ),
            "which version and plan"
        );
        assert!(svg.contains("<polyline"), "path drawn");
        assert!(
            svg.contains(">plot column<") && svg.contains(">range<"),
            "axis titles"
        );
        assert!(
            svg.contains("static reading") && svg.contains("holdout plot"),
            "key present"
        );
        assert!(
            svg.contains("robot at the plan's start") && svg.contains("rotate(180)"),
            "start pose in the key and pointing south"
        );
        assert!(svg.contains(">1</text></g>"), "the static plot is numbered");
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
    fn each_robot_has_a_colour_and_an_ended_plan_only_its_last_pose() {
        let mut i = input(MapLayer::Mean);
        let mut other = i.plans[0].clone();
        other.plan_id = 9;
        other.robot_id = "r2".into();
        i.plans.push(other.clone());
        other.plan_id = 8;
        other.robot_id = "r3".into();
        other.active = false;
        other.status = "done".into();
        i.plans.push(other);
        let svg = render_svg(&i);
        assert!(
            svg.contains("last plan #9 (robot r2, active"),
            "the newest plan titles the map"
        );
        assert!(svg.contains("3 robots, 2 with an active plan"));
        for (k, key) in [
            "robot default: plan #7 (active)",
            "robot r2: plan #9 (active)",
            "robot r3: plan #8 (done)",
        ]
        .iter()
        .enumerate()
        {
            assert!(svg.contains(key), "{key}");
            assert!(svg.contains(robot_colour(k)), "colour {k}");
        }
        // Two active paths (each a halo and a line), numbered waypoints for both; r3's ended
        // path dashed, unnumbered.
        assert_eq!(svg.matches("<polyline").count(), 5);
        assert_eq!(svg.matches(r#"stroke-dasharray="4,3""#).count(), 1);
        assert_eq!(
            svg.matches(">1</text></g>").count(),
            2,
            "each active plan's waypoint is numbered"
        );
        let third = robot_colour(2);
        assert!(
            svg.matches(&format!("stroke=\"{third}\"")).count() >= 1,
            "r3's last pose is drawn in its colour"
        );
    }

    #[test]
    fn no_model_says_so_below_the_heading() {
        let mut i = input(MapLayer::Std);
        for p in &mut i.plots {
            p.value = None;
        }
        i.plans.clear();
        let svg = render_svg(&i);
        assert!(svg.contains("no model yet"));
        assert!(svg.contains("no plan yet"));
        assert!(!svg.contains("<polyline"));
    }

    #[test]
    fn counts_are_labelled_as_integers_from_zero() {
        let mut i = input(MapLayer::Samples);
        i.plots[0].value = Some(1.0);
        i.plots[1].value = Some(7.0);
        let svg = render_svg(&i);
        assert!(
            svg.contains(">0</text>") && svg.contains(">7</text>"),
            "{svg}"
        );
        assert!(!svg.contains(">0.50<") && !svg.contains(">1.75<"));
        assert!(!svg.contains("(cm)"), "a count has no unit");
    }

    #[test]
    fn a_fixed_range_keeps_colours_comparable_and_marks_overflow() {
        let mut i = input(MapLayer::Mean);
        i.scale = MapScale::Fixed;
        i.fixed_range = Some((0.0, 2.0));
        let svg = render_svg(&i);
        assert!(svg.contains("scale: fixed"));
        assert!(
            svg.contains(">≥ 2.00<"),
            "values above the range are flagged"
        );
        assert!(svg.contains(&colour(0.5)), "1.0 sits in the middle of 0..2");
    }

    #[test]
    fn a_large_field_is_one_raster_image_under_a_megabyte() {
        // 100 plot columns x 200 ranges: 20,000 plots on a 199 x 221 grid.
        let (columns, ranges) = (100usize, 200usize);
        let height = ranges + ranges / 10 + 1;
        let width = 2 * columns - 1;
        let row_of = |r: usize| r + (r - 1) / 10 + 1;
        let mut free = vec![false; height * width];
        let mut plots = Vec::new();
        for r in 1..=ranges {
            for c in 0..columns {
                free[row_of(r) * width + 2 * c] = true;
                let k = plots.len();
                plots.push(MapPlot {
                    id: format!("{c}-{r}"),
                    cell: (row_of(r), 2 * c),
                    value: Some((k as f64 * 0.37).sin()),
                    static_readings: usize::from(k.is_multiple_of(97)),
                    mobile_readings: k % 3,
                    holdout: k.is_multiple_of(50),
                });
            }
        }
        for r in 0..height {
            if (1..=ranges).all(|x| row_of(x) != r) {
                for c in 0..width {
                    free[r * width + c] = true;
                }
            }
        }
        let mut i = input(MapLayer::Mean);
        i.height = height;
        i.width = width;
        i.free = free;
        i.plots = plots;
        let svg = render_svg(&i);
        assert!(svg.len() < 1_000_000, "{} bytes", svg.len());
        assert_eq!(svg.matches("<image").count(), 1);
        assert!(svg.matches("<rect").count() < 200, "no rectangle per plot");
        assert!(svg.contains("<polyline"), "the plan is still drawn");
    }

    #[test]
    fn markers_contrast_with_their_cell() {
        assert_eq!(contrast(rgb(0.0)), [255, 255, 255], "white on dark purple");
        assert_eq!(contrast(rgb(1.0)), [0, 0, 0], "black on yellow");
    }

    #[test]
    fn png_and_base64_are_well_formed() {
        let png = encode_png(2, 1, &[255, 0, 0, 0, 0, 255]);
        assert!(png.starts_with(b"\x89PNG\r\n\x1a\n"));
        let decoded = resvg::tiny_skia::Pixmap::decode_png(&png).expect("decodes");
        assert_eq!((decoded.width(), decoded.height()), (2, 1));
        let blue = decoded.pixel(1, 0).unwrap();
        assert_eq!((blue.red(), blue.green(), blue.blue()), (0, 0, 255));
        let mut s = String::new();
        base64_into(&mut s, b"Man");
        base64_into(&mut s, b"Ma");
        base64_into(&mut s, b"M");
        assert_eq!(s, "TWFuTWE=TQ==");
    }

    #[test]
    fn colour_scale_endpoints() {
        assert_eq!(colour(0.0), "#440154");
        assert_eq!(colour(1.0), "#fde725");
        assert_eq!(colour(f64::NAN), colour(0.0));
    }
}
