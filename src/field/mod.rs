//! Field geometry: layouts (occupancy grid), poses and the no-reversal movement rule, exact
//! state distances, the compressed junction graph, and [`Field`] = layout + plot cells.
//!
//! Owns everything about *where* the robot can go; nothing about what it measures or how
//! informative that is (see `plan`) and nothing about the GP. Invariant: a [`Field`] value has
//! every plot on its own free cell and all plots mutually connected by free cells.

pub mod distance;
mod error;
pub mod graph;
mod layout;
pub mod pose;

pub use distance::{StateDistances, distances_from, distances_to_enter};
pub use error::FieldError;
pub use graph::{JunctionGraph, JunctionNode, Run};
pub use layout::{FieldLayout, LayoutSpec, MAX_CELLS, RowsRangesSpec};
pub use pose::{Cell, Heading, Pose};

use std::collections::VecDeque;

/// A layout with its plots: `plot_cells[i]` is where plot i is measured.
#[derive(Clone, Debug)]
pub struct Field {
    layout: FieldLayout,
    plot_cells: Vec<Cell>,
    plot_of_cell: Vec<u32>,
    junctions: JunctionGraph,
}

const NO_PLOT: u32 = u32::MAX;

impl Field {
    /// Validates the plots: inside the grid, on a free cell, one plot per cell, all plots
    /// connected through free cells. Errors name the plot index.
    pub fn new(layout: FieldLayout, plot_cells: Vec<Cell>) -> Result<Self, FieldError> {
        let (h, w) = (layout.height(), layout.width());
        let mut plot_of_cell = vec![NO_PLOT; h * w];
        for (plot, &cell) in plot_cells.iter().enumerate() {
            if !layout.contains(cell) {
                return Err(FieldError::PlotOutOfBounds {
                    plot,
                    cell,
                    height: h,
                    width: w,
                });
            }
            if !layout.is_free(cell) {
                return Err(FieldError::PlotOnBlockedCell { plot, cell });
            }
            let slot = &mut plot_of_cell[layout.cell_index(cell)];
            if *slot != NO_PLOT {
                return Err(FieldError::DuplicatePlotCell {
                    first: *slot as usize,
                    second: plot,
                    cell,
                });
            }
            *slot = plot as u32;
        }
        check_connected(&layout, &plot_cells, &plot_of_cell)?;
        let junctions = JunctionGraph::build(&layout, &[]);
        Ok(Field {
            layout,
            plot_cells,
            plot_of_cell,
            junctions,
        })
    }

    /// The occupancy grid the plots lie on.
    pub fn layout(&self) -> &FieldLayout {
        &self.layout
    }

    /// Number of plots; plot indices are `0..plot_count()`.
    pub fn plot_count(&self) -> usize {
        self.plot_cells.len()
    }

    /// Cell of plot `plot`. Panics if `plot >= plot_count()`.
    pub fn plot_cell(&self, plot: usize) -> Cell {
        self.plot_cells[plot]
    }

    /// Every plot's cell, indexed by plot (all distinct, all free).
    pub fn plot_cells(&self) -> &[Cell] {
        &self.plot_cells
    }

    /// The plot measured at `c`, if any.
    pub fn plot_at(&self, c: Cell) -> Option<usize> {
        if !self.layout.contains(c) {
            return None;
        }
        let p = self.plot_of_cell[self.layout.cell_index(c)];
        (p != NO_PLOT).then_some(p as usize)
    }

    /// The junction graph without extra nodes (planners add start and waypoints per plan).
    pub fn junction_graph(&self) -> &JunctionGraph {
        &self.junctions
    }

    /// Exact fewest moves from `from` until a move enters `to` (>= 1), `None` if impossible.
    pub fn shortest_distance(&self, from: Pose, to: Cell) -> Option<usize> {
        if !self.layout.is_free(from.cell) || !self.layout.is_free(to) {
            return None;
        }
        distances_to_enter(&self.layout, to).get(from.cell, from.heading)
    }
}

/// All plots must lie in one 4-connected component of free cells; the reported plot is the
/// lowest-index plot outside the component holding the most plots.
fn check_connected(
    layout: &FieldLayout,
    plots: &[Cell],
    plot_of_cell: &[u32],
) -> Result<(), FieldError> {
    if plots.len() < 2 {
        return Ok(());
    }
    let (h, w) = (layout.height(), layout.width());
    let mut component = vec![u32::MAX; h * w];
    let mut plot_count: Vec<(usize, usize)> = Vec::new(); // (plots in component, lowest plot)
    for &seed in plots {
        if component[layout.cell_index(seed)] != u32::MAX {
            continue;
        }
        let id = plot_count.len() as u32;
        let mut count = 0usize;
        let mut lowest = usize::MAX;
        let mut queue = VecDeque::from([seed]);
        component[layout.cell_index(seed)] = id;
        while let Some(cell) = queue.pop_front() {
            let p = plot_of_cell[layout.cell_index(cell)];
            if p != NO_PLOT {
                count += 1;
                lowest = lowest.min(p as usize);
            }
            for d in Heading::ALL {
                if let Some(n) = pose::step(cell, d, h, w) {
                    let k = layout.cell_index(n);
                    if layout.is_free(n) && component[k] == u32::MAX {
                        component[k] = id;
                        queue.push_back(n);
                    }
                }
            }
        }
        plot_count.push((count, lowest));
    }
    if plot_count.len() == 1 {
        return Ok(());
    }
    let main = (0..plot_count.len())
        .max_by_key(|&i| (plot_count[i].0, std::cmp::Reverse(plot_count[i].1)))
        .unwrap_or(0);
    let reference = plot_count[main].1;
    let (plot, &cell) = plots
        .iter()
        .enumerate()
        .find(|(_, c)| component[layout.cell_index(**c)] as usize != main)
        .expect("more than one component holds plots");
    Err(FieldError::UnreachablePlot {
        plot,
        cell,
        reference,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The layout of a `Grid` spec with these rows (the field tests' shorthand).
    pub(super) fn grid(rows: &[&str]) -> FieldLayout {
        FieldLayout::from_spec(&LayoutSpec::Grid(
            rows.iter().map(|s| s.to_string()).collect(),
        ))
        .unwrap()
    }

    #[test]
    fn plots_are_validated_with_their_index() {
        let l = grid(&["..#..", "..#..", "....."]);
        let f = Field::new(l.clone(), vec![(0, 0), (0, 4)]).unwrap();
        assert_eq!(f.plot_count(), 2);
        assert_eq!(f.plot_at((0, 4)), Some(1));
        assert_eq!(f.plot_at((1, 1)), None);
        assert_eq!(
            Field::new(l.clone(), vec![(0, 0), (0, 2)]).unwrap_err(),
            FieldError::PlotOnBlockedCell {
                plot: 1,
                cell: (0, 2)
            }
        );
        assert_eq!(
            Field::new(l.clone(), vec![(0, 0), (1, 1), (0, 0)]).unwrap_err(),
            FieldError::DuplicatePlotCell {
                first: 0,
                second: 2,
                cell: (0, 0)
            }
        );
        assert!(matches!(
            Field::new(l, vec![(5, 0)]).unwrap_err(),
            FieldError::PlotOutOfBounds { plot: 0, .. }
        ));
    }

    #[test]
    fn unreachable_plot_is_named() {
        let l = grid(&["..#..", "..#..", "..#.."]);
        let err = Field::new(l, vec![(0, 0), (1, 1), (2, 4), (2, 0)]).unwrap_err();
        assert_eq!(
            err,
            FieldError::UnreachablePlot {
                plot: 2,
                cell: (2, 4),
                reference: 0
            }
        );
        assert!(err.to_string().contains("plot 2"));
    }

    #[test]
    fn shortest_distance_respects_start_heading() {
        let l = grid(&["...", ".#.", "..."]);
        let f = Field::new(l, vec![(0, 0), (2, 2)]).unwrap();
        assert_eq!(
            f.shortest_distance(Pose::new((0, 0), Heading::E), (2, 2)),
            Some(4)
        );
        assert_eq!(
            f.shortest_distance(Pose::new((0, 1), Heading::E), (0, 0)),
            Some(7)
        );
        assert_eq!(
            f.shortest_distance(Pose::new((1, 1), Heading::E), (0, 0)),
            None
        );
    }
}
