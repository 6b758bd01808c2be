//! The sorghum-like plots the GP benchmarks share (`benches/gp.rs`, `benches/multitask.rs`,
//! `benches/large.rs`): plots on a `columns x ranges` grid with the features (plot column,
//! range, leaf fill, vegetation index), drawn from one seeded xorshift stream, and the smooth
//! signal their simulated phenotypes are built on.

/// A seeded stream of uniform draws in [0, 1).
pub fn uniform_stream() -> impl FnMut() -> f64 {
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The features of plot `i` (row-major over `columns`): column, range, leaf fill and vegetation
/// index (two draws from `uniform`, in that order).
pub fn plot_features(i: usize, columns: usize, uniform: &mut impl FnMut() -> f64) -> [f64; 4] {
    let (c, r) = ((i % columns) as f64, (i / columns) as f64);
    let leaf = 0.5 + 0.5 * (0.3 * c).sin() * (0.2 * r).cos() + 0.05 * uniform();
    let veg = 0.4 + 0.3 * (0.15 * (c + r)).sin() + 0.05 * uniform();
    [c, r, leaf, veg]
}

/// The smooth part of the plots' simulated phenotype at `features` (column, range, leaf fill):
/// 15 sin(0.4 c) + 10 cos(0.25 r) + 20 leaf.
pub fn smooth_signal(features: [f64; 4]) -> f64 {
    let [c, r, leaf, _] = features;
    15.0 * (0.4 * c).sin() + 10.0 * (0.25 * r).cos() + 20.0 * leaf
}
