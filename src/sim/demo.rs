//! The project's own demo field: a seeded, smooth synthetic plant height (a sum of Gaussian bumps
//! over plot columns x ranges, plus a per-plot "genotype" effect that the leaf-fill feature
//! partly explains), written in the sorghum CSV's shape so the simulator reads it, and a ready
//! `POST /v1/fields` body for the README's walk-through.
//!
//! Owns generation and the two file formats; fitting the body's GP hyperparameters is done by the
//! caller (`sim::run_demo_field`) through the engine's fit. Deterministic for a seed.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde_json::{Value, json};

/// Shape and seed of the demo field.
#[derive(Clone, Debug, PartialEq)]
pub struct DemoOptions {
    /// Number of plot columns (CSV rows 2, 4, .., 2 * plot_columns).
    pub plot_columns: usize,
    /// Number of ranges (1..=ranges); every (column, range) holds one plot.
    pub ranges: usize,
    /// An alley before range 1 and after every `alley_every` ranges (>= 1).
    pub alley_every: usize,
    /// Number of Gaussian bumps summed into the smooth height field (and into the vegetation
    /// index field).
    pub bumps: usize,
    /// Generator seed: equal options give byte-identical output.
    pub seed: u64,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            plot_columns: 10,
            ranges: 20,
            alley_every: 5,
            bumps: 7,
            seed: 2019,
        }
    }
}

/// One plot of the demo field (sorghum CSV numbering: row = 2 + 2 * column).
#[derive(Clone, Debug, PartialEq)]
pub struct DemoPlot {
    /// The CSV's row number, `2 + 2 * column`.
    pub row: i64,
    /// Range (1-based).
    pub range: usize,
    /// Vegetation index, in 0.01..=0.2 (5 decimals).
    pub vegetation_index: f64,
    /// Leaf fill fraction, in 0.02..=0.98 (5 decimals).
    pub leaf_fill: f64,
    /// The ground-truth target, in 15..=90 (3 decimals).
    pub plant_height: f64,
}

impl DemoPlot {
    /// Plot column j (0-based) of the rows_ranges layout.
    fn column(&self) -> usize {
        ((self.row - 2) / 2) as usize
    }

    /// The field's feature order: row, range, leaf_fill, vegetation_index.
    pub fn features(&self) -> [f64; 4] {
        [
            self.row as f64,
            self.range as f64,
            self.leaf_fill,
            self.vegetation_index,
        ]
    }
}

/// Feature names of the demo field's GP inputs (the simulator's default too).
pub const DEMO_FEATURES: [&str; 4] = ["row", "range", "leaf_fill", "vegetation_index"];

struct Bump {
    column: f64,
    range: f64,
    width_c: f64,
    width_r: f64,
    height: f64,
}

impl Bump {
    fn at(&self, c: f64, r: f64) -> f64 {
        let dc = (c - self.column) / self.width_c;
        let dr = (r - self.range) / self.width_r;
        self.height * (-0.5 * (dc * dc + dr * dr)).exp()
    }
}

fn bumps(rng: &mut ChaCha8Rng, opts: &DemoOptions, lo: f64, hi: f64) -> Vec<Bump> {
    (0..opts.bumps)
        .map(|_| Bump {
            column: rng.random_range(0.0..opts.plot_columns as f64),
            range: rng.random_range(1.0..=opts.ranges as f64),
            width_c: rng.random_range(1.5..3.5),
            width_r: rng.random_range(2.5..6.0),
            height: rng.random_range(lo..hi),
        })
        .collect()
}

fn round_to(v: f64, decimals: i32) -> f64 {
    let f = 10f64.powi(decimals);
    (v * f).round() / f
}

/// Generates the plots, sorted by row then range (like the sorghum CSV).
pub fn generate(opts: &DemoOptions) -> Vec<DemoPlot> {
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let height_bumps = bumps(&mut rng, opts, -14.0, 22.0);
    let vi_bumps = bumps(&mut rng, opts, -1.0, 1.0);
    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    let mut plots = Vec::with_capacity(opts.plot_columns * opts.ranges);
    for column in 0..opts.plot_columns {
        for range in 1..=opts.ranges {
            let (c, r) = (column as f64, range as f64);
            let spatial = 45.0 + height_bumps.iter().map(|b| b.at(c, r)).sum::<f64>();
            let genotype = 3.0 * unit.sample(&mut rng);
            let height = (spatial + genotype).clamp(15.0, 90.0);
            // Leaf fill tracks the height (incl. the genotype effect) with its own noise; the
            // vegetation index is a second smooth field plus a weak height signal.
            let leaf_fill =
                (0.22 + 0.006 * (height - 45.0) + 0.015 * unit.sample(&mut rng)).clamp(0.02, 0.98);
            let vi = 0.083
                + 0.006 * vi_bumps.iter().map(|b| b.at(c, r)).sum::<f64>()
                + 0.0002 * (height - 45.0)
                + 0.002 * unit.sample(&mut rng);
            plots.push(DemoPlot {
                row: 2 + 2 * column as i64,
                range,
                vegetation_index: round_to(vi.clamp(0.01, 0.2), 5),
                leaf_fill: round_to(leaf_fill, 5),
                plant_height: round_to(height, 3),
            });
        }
    }
    plots
}

/// `demo_field.csv`: row,range,vegetation_index,leaf_fill,plant_height.
pub fn csv(plots: &[DemoPlot]) -> String {
    let mut out = String::from("row,range,vegetation_index,leaf_fill,plant_height\n");
    for p in plots {
        out.push_str(&format!(
            "{},{},{},{},{}\n",
            p.row, p.range, p.vegetation_index, p.leaf_fill, p.plant_height
        ));
    }
    out
}

/// The `POST /v1/fields` body: rows_ranges layout, plots by position with their features, the
/// noise model and (when given) the GP hyperparameters.
pub fn field_body(
    plots: &[DemoPlot],
    opts: &DemoOptions,
    static_std: f64,
    mobile_std: f64,
    gp: Option<Value>,
) -> Value {
    let plots_json: Vec<Value> = plots
        .iter()
        .map(|p| {
            json!({
                "id": format!("{}-{}", p.row, p.range),
                "position": {"column": p.column(), "range": p.range},
                "features": p.features(),
                "holdout": false,
            })
        })
        .collect();
    let mut body = json!({
        "name": "demo-field",
        "layout": {"rows_ranges": {
            "plot_columns": opts.plot_columns,
            "ranges": opts.ranges,
            "alley_every": opts.alley_every,
        }},
        "features": DEMO_FEATURES,
        "plots": plots_json,
        "noise": {"static_std": static_std, "mobile_std": mobile_std},
        "fusion": "precision",
    });
    if let Some(gp) = gp {
        body["gp"] = gp;
    }
    body
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn generation_is_seeded_smooth_and_in_range() {
        let opts = DemoOptions::default();
        let a = generate(&opts);
        assert_eq!(a, generate(&opts));
        assert_eq!(a.len(), 200);
        let other = generate(&DemoOptions {
            seed: 7,
            ..opts.clone()
        });
        assert_ne!(a, other);
        for p in &a {
            assert!((15.0..=90.0).contains(&p.plant_height));
            assert!((0.0..=1.0).contains(&p.leaf_fill));
            assert!(p.vegetation_index > 0.0);
        }
        // Leaf fill carries height information (the GP feature is useful).
        let n = a.len() as f64;
        let mh = a.iter().map(|p| p.plant_height).sum::<f64>() / n;
        let ml = a.iter().map(|p| p.leaf_fill).sum::<f64>() / n;
        let cov: f64 = a
            .iter()
            .map(|p| (p.plant_height - mh) * (p.leaf_fill - ml))
            .sum();
        assert!(cov > 0.0);
    }

    #[test]
    fn body_has_layout_plots_and_noise() {
        let opts = DemoOptions::default();
        let plots = generate(&opts);
        let body = field_body(&plots, &opts, 0.5, 2.5, Some(json!({"nugget": 0.1})));
        assert_eq!(body["layout"]["rows_ranges"]["plot_columns"], 10);
        assert_eq!(body["plots"].as_array().map(Vec::len), Some(200));
        assert_eq!(body["plots"][21]["position"]["column"], 1);
        assert_eq!(body["plots"][21]["id"], "4-2");
        assert_eq!(body["gp"]["nugget"], 0.1);
        let text = csv(&plots);
        assert_eq!(text.lines().count(), 201);
        assert!(text.starts_with("row,range,vegetation_index,leaf_fill,plant_height\n2,1,"));
    }
}
