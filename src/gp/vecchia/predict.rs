//! Tiled prediction: the posterior of f at many queries, grouped into tiles (the leaves of a
//! kd-tree over the lengthscale-scaled queries, at most `tile_queries` each) that share one
//! conditioning set: U, the union of each query's `prediction_neighbours` nearest observations,
//! then the tile centre's nearest up to `tile_neighbours` observations.
//!
//! Per tile one Cholesky C = L L^T of the set's covariance and alpha = C^-1 r give every mean
//! m + k_j . alpha; the variances s - |L_UU^-1 k_Uj|^2 condition on U only (a leading block of
//! the set, so L_UU is L's leading block), one triangular solve with a column per query. The
//! mean needs the many neighbours (the readings are noisy, so a few do not screen the rest; on
//! the 10,000-plot bench field 256 bring the MAE within 1.4 % of the exact GP's, 30 per query
//! left it 30 % above); the variance on U is within 1 % of the exact one there, for a quarter of
//! the solve. A set holding every observation, with U holding every observation, gives the
//! exact posterior.

use faer::{Mat, MatRef};

use super::tree::{KdTree, Nearest};
use super::{VecchiaGp, VecchiaOptions};
use crate::gp::GpError;
use crate::gp::cholesky::{
    factor_with_jitter, solve_lower_in_place, solve_lower_transpose_in_place,
};
use crate::work::WorkBudget;

/// Posterior mean and variance of f at the rows of `x_star` (checked by the caller), one
/// budget check per tile.
pub(super) fn posterior_tiled(
    gp: &VecchiaGp,
    x_star: MatRef<'_, f64>,
    budget: &WorkBudget,
) -> Result<(Vec<f64>, Vec<f64>), GpError> {
    let d = gp.dim();
    let m = x_star.nrows();
    let kernel = &gp.kernel;
    let s = kernel.outputscale;
    let n = gp.len();
    let (mut mean, mut var) = (vec![gp.mean; m], vec![s; m]);
    if n == 0 || m == 0 {
        budget.check()?;
        return Ok((mean, var));
    }
    let queries = kernel.scaled_rows(x_star);
    let (mut set_points, mut tile_points) = (Vec::new(), Vec::new());
    for_each_tile(&gp.tree, n, &queries, d, &gp.options, budget, |tile| {
        let (set, own) = (tile.set, tile.own);
        set_points.clear();
        set_points.extend(set.iter().flat_map(|&i| &gp.x_scaled[i * d..(i + 1) * d]));
        tile_points.clear();
        tile_points.extend(
            tile.queries
                .iter()
                .flat_map(|&j| &queries[j * d..(j + 1) * d]),
        );
        // C = K + diag(v) + nugget I over the set, C = L L^T; alpha = C^-1 r
        let mut c = kernel.matrix_scaled(&set_points, &set_points);
        for (a, &i) in set.iter().enumerate() {
            c[(a, a)] = s + gp.noise_var[i] + gp.hyper.nugget;
        }
        let what = format!("prediction tile {}", tile.index);
        let (l, _) = factor_with_jitter(c.as_ref(), &what)?;
        let mut alpha = Mat::from_fn(set.len(), 1, |a, _| gp.y[set[a]] - gp.mean);
        solve_lower_in_place(l.as_ref(), alpha.as_mut());
        solve_lower_transpose_in_place(l.as_ref(), alpha.as_mut());
        let alpha = column(alpha.as_ref(), 0);
        // mean_j = m + k_j . alpha over the whole set; variance s - |L_UU^-1 k_Uj|^2 over the
        // queries' own nearest U (a leading block of the set, so L_UU is L's leading block)
        let cross = kernel.matrix_scaled(&set_points, &tile_points);
        let mut w = cross.subrows(0, own).to_owned();
        solve_lower_in_place(l.submatrix(0, 0, own, own), w.as_mut());
        for (col, &j) in tile.queries.iter().enumerate() {
            let k_j = column(cross.as_ref(), col);
            mean[j] += k_j.iter().zip(alpha).map(|(a, b)| a * b).sum::<f64>();
            let w_j = column(w.as_ref(), col);
            var[j] = (s - w_j.iter().map(|a| a * a).sum::<f64>()).max(0.0);
        }
        Ok(())
    })?;
    Ok((mean, var))
}

/// One prediction tile: its queries (rows of the query set) and the observations it conditions
/// on, the first `own` of them the queries' own nearest.
pub(super) struct Tile<'t> {
    /// Position of the tile in the tiling (names it in errors).
    pub index: usize,
    pub queries: &'t [usize],
    pub set: &'t [usize],
    pub own: usize,
}

/// Tiles the scaled queries `queries` (row-major, `d` >= 1 coordinates each, as the tree's points) and calls `each` on
/// every tile with its set over the `n` observations of `tree` (each query's
/// `prediction_neighbours` nearest, then the tile centre's nearest up to `tile_neighbours`),
/// checking `budget` before each tile.
pub(super) fn for_each_tile(
    tree: &KdTree,
    n: usize,
    queries: &[f64],
    d: usize,
    options: &VecchiaOptions,
    budget: &WorkBudget,
    mut each: impl FnMut(Tile<'_>) -> Result<(), GpError>,
) -> Result<(), GpError> {
    let m = queries.len() / d;
    let (k, set_size) = (
        options.prediction_neighbours.min(n),
        options.tile_neighbours.min(n),
    );
    let tiles = KdTree::with_leaf(queries, d, &vec![0; m], options.tile_queries);
    let mut in_set = vec![false; n];
    let mut set = Vec::new();
    let mut centre = vec![0.0; d];
    // a leaf exceeds `tile_queries` only when its queries coincide; split it all the same
    for (t, tile) in (tiles.leaves())
        .flat_map(|leaf| leaf.chunks(options.tile_queries))
        .enumerate()
    {
        budget.check()?;
        // the set: each query's k nearest (the first `own` entries), then the centre's nearest
        // up to `set_size`
        set.clear();
        centre.fill(0.0);
        for &j in tile {
            let q = &queries[j * d..(j + 1) * d];
            centre.iter_mut().zip(q).for_each(|(c, v)| *c += v);
            let mut near = Nearest::new(k);
            tree.search(q, usize::MAX, &mut near);
            join(&mut set, &mut in_set, near.indices());
        }
        let own = set.len();
        if own < set_size {
            centre.iter_mut().for_each(|c| *c /= tile.len() as f64);
            let mut near = Nearest::new(set_size);
            tree.search(&centre, usize::MAX, &mut near);
            let top_up: Vec<usize> = (near.indices())
                .filter(|&i| !in_set[i])
                .take(set_size - own)
                .collect();
            join(&mut set, &mut in_set, top_up);
        }
        set.iter().for_each(|&i| in_set[i] = false);
        each(Tile {
            index: t,
            queries: tile,
            set: &set,
            own,
        })?;
    }
    Ok(())
}

/// Appends to `set` the indices not yet marked in `in_set`, marking them.
fn join(set: &mut Vec<usize>, in_set: &mut [bool], indices: impl IntoIterator<Item = usize>) {
    for i in indices {
        if !in_set[i] {
            in_set[i] = true;
            set.push(i);
        }
    }
}

/// Column `j` of an owned (column-major) matrix as a slice.
fn column<'a>(a: MatRef<'a, f64>, j: usize) -> &'a [f64] {
    a.col(j)
        .try_as_col_major()
        .expect("owned matrix columns are contiguous")
        .as_slice()
}
