//! Errors of layout and field construction. Every message names the offending cell, row,
//! range or plot index so a client can fix its request.

use super::Cell;

/// Why a layout spec or a set of plot cells was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum FieldError {
    /// A `grid` layout with no row strings.
    #[error("the layout grid has no rows")]
    EmptyGrid,
    #[error("layout grid row {row} has {len} cells, expected {expected} like row 0")]
    /// A `grid` row whose length differs from row 0's.
    RaggedGrid {
        /// The offending row (0-based).
        row: usize,
        /// Its number of cells.
        len: usize,
        /// The number of cells of row 0.
        expected: usize,
    },
    #[error(
        "layout grid row {row}, column {col}: unexpected character {found:?} (use '.' free, '#' blocked)"
    )]
    /// A `grid` character other than `.` (free) or `#` (blocked).
    BadGridChar {
        /// Row of the character (0-based).
        row: usize,
        /// Column of the character (0-based, in characters).
        col: usize,
        /// The character found.
        found: char,
    },
    /// The layout has no free cell (every cell is blocked, or the rows are empty).
    #[error("the layout has no free cell")]
    NoFreeCell,
    #[error("the layout has {cells} cells, more than the limit of {limit}")]
    /// The layout would have more cells than allowed (checked before anything is allocated).
    TooLarge {
        /// The cell count the spec describes, as text ("more than 2^64" when it overflows).
        cells: String,
        /// The largest accepted cell count.
        limit: usize,
    },
    #[error("rows_ranges: {what} must be at least 1")]
    /// A rows_ranges dimension is 0.
    ZeroDimension {
        /// The field: `plot_columns`, `ranges` or `alley_every`.
        what: &'static str,
    },
    /// A rows_ranges spec with both or neither of `alley_every` and `alleys_after`.
    #[error("rows_ranges: give exactly one of alley_every and alleys_after")]
    AlleySpec,
    #[error(
        "rows_ranges: alleys_after entry {value} is larger than the number of ranges ({ranges})"
    )]
    /// An `alleys_after` entry larger than the number of ranges.
    AlleyOutOfRange {
        /// The entry (a range count).
        value: usize,
        /// The number of ranges of the spec.
        ranges: usize,
    },
    #[error("rows_ranges: alleys_after lists {value} twice")]
    /// An `alleys_after` entry listed more than once.
    DuplicateAlley {
        /// The repeated entry.
        value: usize,
    },
    /// A plot given by column and range on a layout that is not rows_ranges.
    #[error("plot positions by column and range exist only for rows_ranges layouts")]
    NotRowsRanges,
    #[error(
        "plot column {column} (0-based), range {range} (1-based) is outside the layout ({plot_columns} columns, {ranges} ranges)"
    )]
    /// A plot column or range outside the rows_ranges layout.
    PlotPositionOutOfRange {
        /// The plot column asked for (0-based).
        column: usize,
        /// The range asked for (1-based).
        range: usize,
        /// Number of plot columns of the layout (valid columns are `0..plot_columns`).
        plot_columns: usize,
        /// Number of ranges of the layout (valid ranges are `1..=ranges`).
        ranges: usize,
    },
    #[error("plot {plot}: cell [{}, {}] is outside the {height} x {width} layout", cell.0, cell.1)]
    /// A plot cell outside the grid.
    PlotOutOfBounds {
        /// Index of the plot.
        plot: usize,
        /// Its cell `(row, col)`.
        cell: Cell,
        /// Number of grid rows.
        height: usize,
        /// Number of grid columns.
        width: usize,
    },
    #[error("plot {plot}: cell [{}, {}] is blocked", cell.0, cell.1)]
    /// A plot on a blocked cell.
    PlotOnBlockedCell {
        /// Index of the plot.
        plot: usize,
        /// Its cell `(row, col)`.
        cell: Cell,
    },
    #[error("plots {first} and {second} share cell [{}, {}] (at most one plot per cell)", cell.0, cell.1)]
    /// Two plots on the same cell.
    DuplicatePlotCell {
        /// The lower plot index on the cell.
        first: usize,
        /// The later plot on the same cell (the one reported as wrong).
        second: usize,
        /// The shared cell `(row, col)`.
        cell: Cell,
    },
    #[error("plot {plot} at cell [{}, {}] cannot be reached from the rest of the field (no free path to plot {reference})", cell.0, cell.1)]
    /// A plot not connected through free cells to the field's main group of plots (the
    /// group holding the most plots, ties broken by the lowest plot index).
    UnreachablePlot {
        /// The lowest-indexed plot outside the main group.
        plot: usize,
        /// Its cell `(row, col)`.
        cell: Cell,
        /// The lowest plot index of the main group.
        reference: usize,
    },
}
