//! Errors of layout and field construction. Every message names the offending cell, row,
//! range or plot index so a client can fix its request.

use super::Cell;

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FieldError {
    #[error("the layout grid has no rows")]
    EmptyGrid,
    #[error("layout grid row {row} has {len} cells, expected {expected} like row 0")]
    RaggedGrid {
        row: usize,
        len: usize,
        expected: usize,
    },
    #[error(
        "layout grid row {row}, column {col}: unexpected character {found:?} (use '.' free, '#' blocked)"
    )]
    BadGridChar { row: usize, col: usize, found: char },
    #[error("the layout has no free cell")]
    NoFreeCell,
    #[error("the layout has {cells} cells, more than the limit of {limit}")]
    TooLarge { cells: String, limit: usize },
    #[error("rows_ranges: {what} must be at least 1")]
    ZeroDimension { what: &'static str },
    #[error("rows_ranges: give exactly one of alley_every and alleys_after")]
    AlleySpec,
    #[error(
        "rows_ranges: alleys_after entry {value} is larger than the number of ranges ({ranges})"
    )]
    AlleyOutOfRange { value: usize, ranges: usize },
    #[error("rows_ranges: alleys_after lists {value} twice")]
    DuplicateAlley { value: usize },
    #[error("plot positions by column and range exist only for rows_ranges layouts")]
    NotRowsRanges,
    #[error(
        "plot column {column} (0-based), range {range} (1-based) is outside the layout ({plot_columns} columns, {ranges} ranges)"
    )]
    PlotPositionOutOfRange {
        column: usize,
        range: usize,
        plot_columns: usize,
        ranges: usize,
    },
    #[error("plot {plot}: cell [{}, {}] is outside the {height} x {width} layout", cell.0, cell.1)]
    PlotOutOfBounds {
        plot: usize,
        cell: Cell,
        height: usize,
        width: usize,
    },
    #[error("plot {plot}: cell [{}, {}] is blocked", cell.0, cell.1)]
    PlotOnBlockedCell { plot: usize, cell: Cell },
    #[error("plots {first} and {second} share cell [{}, {}] (at most one plot per cell)", cell.0, cell.1)]
    DuplicatePlotCell {
        first: usize,
        second: usize,
        cell: Cell,
    },
    #[error("plot {plot} at cell [{}, {}] cannot be reached from the rest of the field (no free path to plot {reference})", cell.0, cell.1)]
    UnreachablePlot {
        plot: usize,
        cell: Cell,
        reference: usize,
    },
}
