//! The three correlated traits the multi-task benchmarks share (`benches/multitask.rs`,
//! `benches/large_multitask.rs`), on the plots of `plots.rs`: with g the smooth signal and
//! h = 5 sin(0.3 r), the truths 120 + g, 30 + 0.4 g + h and 8 - 0.1 g + 0.5 h; each trait read
//! at plots of its own (heterotopic, a shuffle drawn from the plots' stream), with noise
//! variance 0.25 at every 4th plot and 4 elsewhere.

use faer::Mat;
use phenoplan::gp::TaskData;

use super::plots;

pub const TRAITS: usize = 3;

/// Every plot's features and true values, and the readings.
pub struct TraitField {
    pub plots: Mat<f64>,
    /// truth[t][plot].
    #[allow(
        dead_code,
        reason = "read by the benches that score means, not by every one"
    )]
    pub truth: [Vec<f64>; TRAITS],
    pub readings: TaskData,
}

/// A `columns x ranges` field whose traits are each read at `per_trait` plots.
pub fn trait_field(columns: usize, ranges: usize, per_trait: usize) -> TraitField {
    let n = columns * ranges;
    let mut uniform = plots::uniform_stream();
    let mut features = Mat::zeros(n, 4);
    let mut truth: [Vec<f64>; TRAITS] = Default::default();
    for i in 0..n {
        let f = plots::plot_features(i, columns, &mut uniform);
        for (k, v) in f.into_iter().enumerate() {
            features[(i, k)] = v;
        }
        let g = plots::smooth_signal(f);
        let h = 5.0 * (0.3 * f[1]).sin();
        for (values, v) in
            truth
                .iter_mut()
                .zip([120.0 + g, 30.0 + 0.4 * g + h, 8.0 - 0.1 * g + 0.5 * h])
        {
            values.push(v);
        }
    }
    let (mut rows, mut traits, mut y, mut noise_var) = (vec![], vec![], vec![], vec![]);
    for (t, values) in truth.iter().enumerate() {
        let mut order: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            order.swap(i, (uniform() * (i + 1) as f64) as usize % (i + 1));
        }
        order.truncate(per_trait.min(n));
        order.sort_unstable();
        for i in order {
            let var: f64 = if i % 4 == 0 { 0.25 } else { 4.0 };
            rows.push(i);
            traits.push(t);
            y.push(values[i] + var.sqrt() * (2.0 * uniform() - 1.0));
            noise_var.push(var);
        }
    }
    let readings = TaskData::at_rows(features.as_ref(), &rows, traits, y, noise_var);
    TraitField {
        plots: features,
        truth,
        readings,
    }
}
