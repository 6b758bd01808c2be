//! The project's own demo field: a seeded, smooth synthetic plant height (a sum of Gaussian bumps
//! over plot columns x ranges, plus a per-plot "genotype" effect that the leaf-fill feature
//! partly explains), written in the sorghum CSV's shape so the simulator reads it, and a ready
//! `POST /v1/fields` body for the README's walk-through.
//!
//! With `traits` = T > 1 the field measures T traits `trait_1..trait_T` of known cross-trait
//! correlation r (`correlation`, in [0, 1]): one shared smooth field S and T own smooth fields
//! O_t (each a sum of `bumps` Gaussian bumps) are centred and orthonormalised over the field's
//! plots (Gram-Schmidt, S first), so each has empirical mean 0 and variance 1 and any two are
//! uncorrelated; trait t's smooth part is sqrt(r) S + sqrt(1 - r) O_t, whose empirical
//! correlation with any other trait's is exactly r. Its value is 45 + 10 * that smooth part plus
//! its own per-plot effect N(0, 1.5^2), clamped to 15..=90 (rarely active): the values'
//! correlation is about r * 100 / 102.25. The features follow trait_1 as they follow the height
//! of the one-trait field. The one-trait field (the default) is generated exactly as before.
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
    /// Number of traits, at least 1 (1: the plant-height field of before).
    pub traits: usize,
    /// The cross-trait correlation of the smooth parts when `traits` > 1, in [0, 1].
    pub correlation: f64,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            plot_columns: 10,
            ranges: 20,
            alley_every: 5,
            bumps: 7,
            seed: 2019,
            traits: 1,
            correlation: 0.8,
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
    /// The ground-truth traits in [`trait_names`] order (one: the plant height), each in
    /// 15..=90 (3 decimals).
    pub traits: Vec<f64>,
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

/// The CSV columns (and field trait names) of `count` traits: `plant_height` for one,
/// `trait_1..trait_count` for several.
pub fn trait_names(count: usize) -> Vec<String> {
    if count <= 1 {
        return vec!["plant_height".to_string()];
    }
    (1..=count).map(|t| format!("trait_{t}")).collect()
}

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
    if opts.traits > 1 {
        return generate_traits(opts);
    }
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
            plots.push(plot_with_features(
                column,
                range,
                vec![height],
                &vi_bumps,
                &mut rng,
            ));
        }
    }
    plots
}

/// The plot at (column, range) with `traits` (the first drives the features): leaf fill tracks
/// it with its own noise; the vegetation index is a second smooth field plus a weak signal of it.
fn plot_with_features(
    column: usize,
    range: usize,
    traits: Vec<f64>,
    vi_bumps: &[Bump],
    rng: &mut ChaCha8Rng,
) -> DemoPlot {
    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    let (c, r) = (column as f64, range as f64);
    let height = traits.first().copied().unwrap_or(45.0);
    let leaf_fill = (0.22 + 0.006 * (height - 45.0) + 0.015 * unit.sample(rng)).clamp(0.02, 0.98);
    let vi = 0.083
        + 0.006 * vi_bumps.iter().map(|b| b.at(c, r)).sum::<f64>()
        + 0.0002 * (height - 45.0)
        + 0.002 * unit.sample(rng);
    DemoPlot {
        row: 2 + 2 * column as i64,
        range,
        vegetation_index: round_to(vi.clamp(0.01, 0.2), 5),
        leaf_fill: round_to(leaf_fill, 5),
        traits: traits.into_iter().map(|v| round_to(v, 3)).collect(),
    }
}

/// The smooth parts of `opts.traits` traits over the plots (column-major like [`generate`]),
/// `[trait][plot]`: sqrt(r) S + sqrt(1 - r) O_t of orthonormalised S and O_t (module doc).
pub fn smooth_traits(opts: &DemoOptions, rng: &mut ChaCha8Rng) -> Vec<Vec<f64>> {
    let r = opts.correlation.clamp(0.0, 1.0);
    let cells: Vec<(f64, f64)> = (0..opts.plot_columns)
        .flat_map(|c| (1..=opts.ranges).map(move |r| (c as f64, r as f64)))
        .collect();
    let mut basis: Vec<Vec<f64>> = Vec::with_capacity(opts.traits + 1);
    for _ in 0..=opts.traits {
        let field = bumps(rng, opts, -1.0, 1.0);
        let mut v: Vec<f64> = cells
            .iter()
            .map(|&(c, r)| field.iter().map(|b| b.at(c, r)).sum())
            .collect();
        let n = v.len().max(1) as f64;
        let mean = v.iter().sum::<f64>() / n;
        v.iter_mut().for_each(|x| *x -= mean);
        for u in &basis {
            let dot: f64 = v.iter().zip(u).map(|(a, b)| a * b).sum::<f64>() / n;
            v.iter_mut().zip(u).for_each(|(a, b)| *a -= dot * b);
        }
        let sd = (v.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
        // A degenerate field (no bumps) stays 0 rather than dividing by 0.
        let scale = if sd > 1e-12 { 1.0 / sd } else { 0.0 };
        v.iter_mut().for_each(|x| *x *= scale);
        basis.push(v);
    }
    let shared = &basis[0];
    basis[1..]
        .iter()
        .map(|own| {
            shared
                .iter()
                .zip(own)
                .map(|(s, o)| r.sqrt() * s + (1.0 - r).sqrt() * o)
                .collect()
        })
        .collect()
}

/// [`generate`] of a field of several traits (module doc).
fn generate_traits(opts: &DemoOptions) -> Vec<DemoPlot> {
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let smooth = smooth_traits(opts, &mut rng);
    let vi_bumps = bumps(&mut rng, opts, -1.0, 1.0);
    let unit = Normal::new(0.0, 1.0).expect("unit normal");
    let mut plots = Vec::with_capacity(opts.plot_columns * opts.ranges);
    for column in 0..opts.plot_columns {
        for range in 1..=opts.ranges {
            let i = column * opts.ranges + range - 1;
            let traits = smooth
                .iter()
                .map(|s| (45.0 + 10.0 * s[i] + 1.5 * unit.sample(&mut rng)).clamp(15.0, 90.0))
                .collect();
            plots.push(plot_with_features(
                column, range, traits, &vi_bumps, &mut rng,
            ));
        }
    }
    plots
}

/// `demo_field.csv`: row,range,vegetation_index,leaf_fill, then the traits ([`trait_names`]:
/// plant_height for one).
pub fn csv(plots: &[DemoPlot]) -> String {
    let count = plots.first().map_or(1, |p| p.traits.len());
    let mut out = format!(
        "row,range,vegetation_index,leaf_fill,{}\n",
        trait_names(count).join(",")
    );
    for p in plots {
        let mut fields: Vec<&dyn std::fmt::Display> =
            vec![&p.row, &p.range, &p.vegetation_index, &p.leaf_fill];
        fields.extend(p.traits.iter().map(|v| v as &dyn std::fmt::Display));
        super::output::push_csv_line(&mut out, &fields);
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
    if opts.traits > 1 {
        let traits: Vec<Value> = trait_names(opts.traits)
            .into_iter()
            .map(|name| json!({"name": name}))
            .collect();
        body["traits"] = Value::Array(traits);
    }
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
            assert!((15.0..=90.0).contains(&p.traits[0]));
            assert!((0.0..=1.0).contains(&p.leaf_fill));
            assert!(p.vegetation_index > 0.0);
        }
        // Leaf fill carries height information (the GP feature is useful).
        let n = a.len() as f64;
        let mh = a.iter().map(|p| p.traits[0]).sum::<f64>() / n;
        let ml = a.iter().map(|p| p.leaf_fill).sum::<f64>() / n;
        let cov: f64 = a
            .iter()
            .map(|p| (p.traits[0] - mh) * (p.leaf_fill - ml))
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

    /// Pearson correlation of two equally long series.
    fn correlation(a: &[f64], b: &[f64]) -> f64 {
        let n = a.len() as f64;
        let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
        let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
        let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
        let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
        cov / (va * vb).sqrt()
    }

    #[test]
    fn several_traits_have_the_asked_correlation() {
        let opts = DemoOptions {
            plot_columns: 30,
            ranges: 40,
            alley_every: 5,
            bumps: 30,
            seed: 5,
            traits: 3,
            correlation: 0.8,
        };
        let smooth = smooth_traits(&opts, &mut ChaCha8Rng::seed_from_u64(opts.seed));
        assert_eq!(smooth.len(), 3);
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            let r = correlation(&smooth[a], &smooth[b]);
            assert!((r - 0.8).abs() < 1e-9, "smooth parts {a}, {b}: {r}");
        }
        let plots = generate(&opts);
        assert_eq!(plots.len(), 1200);
        assert!(plots.iter().all(|p| p.traits.len() == 3));
        let values: Vec<Vec<f64>> = (0..3)
            .map(|t| plots.iter().map(|p| p.traits[t]).collect())
            .collect();
        for (a, b) in [(0, 1), (0, 2), (1, 2)] {
            let r = correlation(&values[a], &values[b]);
            assert!(
                (r - 0.8 * 100.0 / 102.25).abs() < 0.03,
                "traits {a}, {b}: {r}"
            );
        }
        assert_eq!(generate(&opts), plots, "seeded");
        let uncorrelated = DemoOptions {
            correlation: 0.0,
            ..opts.clone()
        };
        let smooth = smooth_traits(&uncorrelated, &mut ChaCha8Rng::seed_from_u64(5));
        assert!(correlation(&smooth[0], &smooth[1]).abs() < 1e-9);
        let text = csv(&plots);
        assert!(
            text.starts_with("row,range,vegetation_index,leaf_fill,trait_1,trait_2,trait_3\n2,1,")
        );
        let body = field_body(&plots, &opts, 0.5, 2.5, None);
        assert_eq!(body["traits"][2]["name"], "trait_3");
    }
}
