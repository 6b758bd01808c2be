//! Field layouts: the occupancy grid (free / blocked cells) and the standard rows-and-ranges
//! breeding field of the paper.
//!
//! Owns parsing and validating a [`LayoutSpec`] into a [`FieldLayout`]; a `FieldLayout` value
//! always has at least one free cell and a rectangular grid. Knows nothing of plots (see
//! [`super::Field`]) or of movement (see [`super::pose`]).
//!
//! rows_ranges mapping (DESIGN.md section 2): plot column j is grid column 2j, odd grid columns are
//! blocked crop rows except on alley rows, an alley row (full width, free) sits before range 1 and
//! after every `alley_every` ranges (or after each range count listed in `alleys_after`), and
//! range r lies at grid row (r - 1) + (number of alleys after fewer than r ranges).

use serde::{Deserialize, Serialize};

use super::{Cell, FieldError};

/// Largest accepted grid (cells); keeps per-plan tables (4 states per cell) bounded.
pub const MAX_CELLS: usize = 1 << 22;

/// How a client describes a layout. JSON: `{"grid": [..]}` or `{"rows_ranges": {..}}`.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LayoutSpec {
    /// One string per grid row, `.` free, `#` blocked; row 0 is the north edge.
    Grid(Vec<String>),
    /// The standard breeding field: plot columns separated by crop rows, alleys across.
    RowsRanges(RowsRangesSpec),
}

/// The standard breeding field (see the module doc for the exact cell mapping).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct RowsRangesSpec {
    /// Number of plot columns (grid width is `2 * plot_columns - 1`).
    pub plot_columns: usize,
    /// Number of ranges (plots per plot column).
    pub ranges: usize,
    /// An alley before range 1 and after every `alley_every` ranges.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alley_every: Option<usize>,
    /// Explicit alley positions: range counts after which an alley row sits (0 = before range 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alleys_after: Option<Vec<usize>>,
}

impl LayoutSpec {
    /// `(height, width)` of the grid this spec builds, from its numbers alone (nothing is
    /// allocated). Meaningful for a spec [`FieldLayout::from_spec`] accepts.
    pub fn grid_size(&self) -> (usize, usize) {
        match self {
            LayoutSpec::Grid(rows) => (rows.len(), rows.first().map_or(0, |r| r.chars().count())),
            LayoutSpec::RowsRanges(rr) => {
                let alleys = match (rr.alley_every, &rr.alleys_after) {
                    (Some(every), None) if every > 0 => rr.ranges / every + 1,
                    (_, Some(list)) => list.len(),
                    _ => 0,
                };
                (
                    rr.ranges.saturating_add(alleys),
                    rr.plot_columns.saturating_mul(2).saturating_sub(1),
                )
            }
        }
    }
}

/// Geometry of a rows_ranges layout, kept for [`FieldLayout::plot_position_cell`].
#[derive(Clone, Debug, PartialEq, Eq)]
struct RowsRangesGeometry {
    plot_columns: usize,
    /// `range_rows[r - 1]` = grid row of range r.
    range_rows: Vec<usize>,
}

/// A validated occupancy grid: rectangular, at least one free cell.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FieldLayout {
    height: usize,
    width: usize,
    free: Vec<bool>,
    rows_ranges: Option<RowsRangesGeometry>,
}

impl FieldLayout {
    /// Parses and validates a layout description (at most [`MAX_CELLS`] cells).
    pub fn from_spec(spec: &LayoutSpec) -> Result<Self, FieldError> {
        Self::from_spec_within(spec, MAX_CELLS)
    }

    /// Like [`FieldLayout::from_spec`] with at most `max_cells` cells (capped at [`MAX_CELLS`]).
    /// The cell count is computed arithmetically (checked) before anything is allocated.
    pub fn from_spec_within(spec: &LayoutSpec, max_cells: usize) -> Result<Self, FieldError> {
        let limit = max_cells.min(MAX_CELLS);
        match spec {
            LayoutSpec::Grid(rows) => Self::from_grid(rows, limit),
            LayoutSpec::RowsRanges(rr) => Self::from_rows_ranges(rr, limit),
        }
    }

    /// The number of cells a rows_ranges spec with nonzero dimensions describes, from its
    /// numbers alone (`None`: beyond `usize`).
    fn rows_ranges_cells(rr: &RowsRangesSpec) -> Result<Option<usize>, FieldError> {
        let Some(width) = rr
            .plot_columns
            .checked_mul(2)
            .and_then(|w| w.checked_sub(1))
        else {
            return Ok(None);
        };
        let alleys = match (rr.alley_every, &rr.alleys_after) {
            (Some(0), None) => {
                return Err(FieldError::ZeroDimension {
                    what: "alley_every",
                });
            }
            (Some(every), None) => (rr.ranges / every).checked_add(1),
            (None, Some(list)) => Some(list.len()),
            _ => return Err(FieldError::AlleySpec),
        };
        Ok(alleys
            .and_then(|a| rr.ranges.checked_add(a))
            .and_then(|h| h.checked_mul(width)))
    }

    fn too_large(cells: Option<usize>, limit: usize) -> Result<usize, FieldError> {
        match cells {
            Some(cells) if cells <= limit => Ok(cells),
            _ => Err(FieldError::TooLarge {
                cells: cells.map_or_else(|| "more than 2^64".into(), |c| c.to_string()),
                limit,
            }),
        }
    }

    fn from_grid(rows: &[String], limit: usize) -> Result<Self, FieldError> {
        let height = rows.len();
        if height == 0 {
            return Err(FieldError::EmptyGrid);
        }
        let width = rows[0].chars().count();
        if width == 0 {
            return Err(FieldError::NoFreeCell);
        }
        let cells = Self::too_large(height.checked_mul(width), limit)?;
        let mut free = Vec::with_capacity(cells);
        for (row, line) in rows.iter().enumerate() {
            let len = line.chars().count();
            if len != width {
                return Err(FieldError::RaggedGrid {
                    row,
                    len,
                    expected: width,
                });
            }
            for (col, ch) in line.chars().enumerate() {
                match ch {
                    '.' => free.push(true),
                    '#' => free.push(false),
                    found => return Err(FieldError::BadGridChar { row, col, found }),
                }
            }
        }
        Self::checked(height, width, free, None)
    }

    fn from_rows_ranges(spec: &RowsRangesSpec, limit: usize) -> Result<Self, FieldError> {
        if spec.plot_columns == 0 {
            return Err(FieldError::ZeroDimension {
                what: "plot_columns",
            });
        }
        if spec.ranges == 0 {
            return Err(FieldError::ZeroDimension { what: "ranges" });
        }
        let ranges = spec.ranges;
        // The size first, from the numbers alone: nothing below allocates more than it.
        let cells = Self::too_large(Self::rows_ranges_cells(spec)?, limit)?;
        let alleys: Vec<usize> = match (spec.alley_every, &spec.alleys_after) {
            (Some(every), None) => (0..=ranges / every).map(|k| k * every).collect(),
            (None, Some(list)) => {
                if let Some(&value) = list.iter().find(|&&a| a > ranges) {
                    return Err(FieldError::AlleyOutOfRange { value, ranges });
                }
                let mut sorted = list.clone();
                sorted.sort_unstable();
                for pair in sorted.windows(2) {
                    if pair[0] == pair[1] {
                        return Err(FieldError::DuplicateAlley { value: pair[0] });
                    }
                }
                sorted
            }
            _ => return Err(FieldError::AlleySpec),
        };
        let height = ranges + alleys.len();
        let width = 2 * spec.plot_columns - 1;
        // range r (1-based) sits below every alley placed after fewer than r ranges (one merge
        // over the sorted alleys, linear in ranges + alleys).
        let mut range_rows = Vec::with_capacity(ranges);
        let mut before = 0;
        for r in 1..=ranges {
            while before < alleys.len() && alleys[before] < r {
                before += 1;
            }
            range_rows.push((r - 1) + before);
        }
        // alley k (sorted) after a ranges sits at grid row a + k.
        let mut alley_row = vec![false; height];
        for (k, &a) in alleys.iter().enumerate() {
            alley_row[a + k] = true;
        }
        let mut free = Vec::with_capacity(cells);
        for is_alley in &alley_row {
            for col in 0..width {
                free.push(*is_alley || col % 2 == 0);
            }
        }
        let geometry = RowsRangesGeometry {
            plot_columns: spec.plot_columns,
            range_rows,
        };
        Self::checked(height, width, free, Some(geometry))
    }

    fn checked(
        height: usize,
        width: usize,
        free: Vec<bool>,
        rows_ranges: Option<RowsRangesGeometry>,
    ) -> Result<Self, FieldError> {
        if !free.iter().any(|&f| f) {
            return Err(FieldError::NoFreeCell);
        }
        Ok(FieldLayout {
            height,
            width,
            free,
            rows_ranges,
        })
    }

    /// Number of grid rows.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Number of grid columns.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Number of free cells.
    pub fn free_count(&self) -> usize {
        self.free.iter().filter(|&&f| f).count()
    }

    /// True when `c` is inside the grid and free.
    pub fn is_free(&self, c: Cell) -> bool {
        c.0 < self.height && c.1 < self.width && self.free[c.0 * self.width + c.1]
    }

    /// True when `c` is inside the grid.
    pub fn contains(&self, c: Cell) -> bool {
        c.0 < self.height && c.1 < self.width
    }

    /// Row-major index of a cell inside the grid.
    pub fn cell_index(&self, c: Cell) -> usize {
        c.0 * self.width + c.1
    }

    /// Inverse of [`FieldLayout::cell_index`].
    pub fn cell_at(&self, index: usize) -> Cell {
        (index / self.width, index % self.width)
    }

    /// rows_ranges only: the cell of plot column `column` (0-based), range `range` (1-based).
    pub fn plot_position_cell(&self, column: usize, range: usize) -> Result<Cell, FieldError> {
        let g = self.rows_ranges.as_ref().ok_or(FieldError::NotRowsRanges)?;
        if column >= g.plot_columns || range == 0 || range > g.range_rows.len() {
            return Err(FieldError::PlotPositionOutOfRange {
                column,
                range,
                plot_columns: g.plot_columns,
                ranges: g.range_rows.len(),
            });
        }
        Ok((g.range_rows[range - 1], 2 * column))
    }

    /// The grid as `.`/`#` strings (row 0 first), e.g. for pictures and debugging.
    pub fn to_grid_strings(&self) -> Vec<String> {
        (0..self.height)
            .map(|r| {
                (0..self.width)
                    .map(|c| if self.is_free((r, c)) { '.' } else { '#' })
                    .collect()
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rr(
        plot_columns: usize,
        ranges: usize,
        every: Option<usize>,
        after: Option<Vec<usize>>,
    ) -> LayoutSpec {
        LayoutSpec::RowsRanges(RowsRangesSpec {
            plot_columns,
            ranges,
            alley_every: every,
            alleys_after: after,
        })
    }

    #[test]
    fn grid_size_is_the_size_of_the_built_grid() {
        let specs = [
            rr(3, 7, Some(3), None),
            rr(1, 1, None, Some(vec![0, 1])),
            rr(4, 5, None, Some(vec![])),
            LayoutSpec::Grid(vec!["..#".into(), "...".into()]),
        ];
        for spec in specs {
            let layout = FieldLayout::from_spec(&spec).unwrap();
            assert_eq!(
                spec.grid_size(),
                (layout.height(), layout.width()),
                "{spec:?}"
            );
        }
    }

    #[test]
    fn paper_field_is_31_by_29() {
        let l = FieldLayout::from_spec(&rr(15, 25, Some(5), None)).unwrap();
        assert_eq!((l.height(), l.width()), (31, 29));
        // Alley rows 0, 6, 12, 18, 24, 30 are fully free; others block the odd columns.
        for row in 0..31 {
            let alley = row % 6 == 0;
            for col in 0..29 {
                assert_eq!(
                    l.is_free((row, col)),
                    alley || col % 2 == 0,
                    "cell ({row},{col})"
                );
            }
        }
        assert_eq!(l.plot_position_cell(0, 1).unwrap(), (1, 0));
        assert_eq!(l.plot_position_cell(0, 5).unwrap(), (5, 0));
        assert_eq!(l.plot_position_cell(3, 6).unwrap(), (7, 6));
        assert_eq!(l.plot_position_cell(14, 25).unwrap(), (29, 28));
        assert!(l.plot_position_cell(15, 1).is_err());
        assert!(l.plot_position_cell(0, 26).is_err());
        assert!(l.plot_position_cell(0, 0).is_err());
    }

    #[test]
    fn a_huge_field_is_refused_before_anything_is_allocated() {
        for spec in [
            rr(2_444_817, 1 << 63, Some(112), None),
            rr(usize::MAX, 3, Some(1), None),
            rr(2, usize::MAX, Some(1), None),
        ] {
            let err = FieldLayout::from_spec(&spec).unwrap_err();
            assert!(matches!(err, FieldError::TooLarge { .. }), "{err}");
        }
    }

    #[test]
    fn alleys_after_matches_alley_every() {
        let a = FieldLayout::from_spec(&rr(4, 12, Some(5), None)).unwrap();
        let b = FieldLayout::from_spec(&rr(4, 12, None, Some(vec![10, 0, 5]))).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.height(), 12 + 12 / 5 + 1);
    }

    #[test]
    fn explicit_alleys_place_ranges() {
        // alleys after 0, 15, 24, 33 ranges of 33: 37 rows.
        let l = FieldLayout::from_spec(&rr(2, 33, None, Some(vec![0, 15, 24, 33]))).unwrap();
        assert_eq!(l.height(), 37);
        assert_eq!(l.plot_position_cell(0, 15).unwrap(), (15, 0));
        assert_eq!(l.plot_position_cell(0, 16).unwrap(), (17, 0));
        assert_eq!(l.plot_position_cell(0, 25).unwrap(), (27, 0));
        assert!(l.is_free((16, 1)) && l.is_free((26, 1)) && l.is_free((36, 1)));
        assert!(!l.is_free((17, 1)));
    }

    #[test]
    fn bad_layouts_are_rejected_with_the_reason() {
        assert_eq!(
            FieldLayout::from_spec(&LayoutSpec::Grid(vec![])),
            Err(FieldError::EmptyGrid)
        );
        let all_blocked = LayoutSpec::Grid(vec!["##".into(), "##".into()]);
        assert_eq!(
            FieldLayout::from_spec(&all_blocked),
            Err(FieldError::NoFreeCell)
        );
        let ragged = LayoutSpec::Grid(vec!["...".into(), "..".into()]);
        assert_eq!(
            FieldLayout::from_spec(&ragged),
            Err(FieldError::RaggedGrid {
                row: 1,
                len: 2,
                expected: 3
            })
        );
        let bad = LayoutSpec::Grid(vec!["..x".into()]);
        assert_eq!(
            FieldLayout::from_spec(&bad),
            Err(FieldError::BadGridChar {
                row: 0,
                col: 2,
                found: 'x'
            })
        );
        assert_eq!(
            FieldLayout::from_spec(&rr(3, 5, None, None)),
            Err(FieldError::AlleySpec)
        );
        assert_eq!(
            FieldLayout::from_spec(&rr(3, 5, Some(2), Some(vec![0]))),
            Err(FieldError::AlleySpec)
        );
        assert_eq!(
            FieldLayout::from_spec(&rr(3, 5, None, Some(vec![0, 6]))),
            Err(FieldError::AlleyOutOfRange {
                value: 6,
                ranges: 5
            })
        );
        assert_eq!(
            FieldLayout::from_spec(&rr(3, 5, None, Some(vec![2, 2]))),
            Err(FieldError::DuplicateAlley { value: 2 })
        );
        assert!(matches!(
            FieldLayout::from_spec(&rr(0, 5, Some(1), None)),
            Err(FieldError::ZeroDimension { .. })
        ));
    }

    #[test]
    fn huge_layouts_are_refused_from_their_numbers() {
        for (columns, ranges) in [
            (1, 1_000_000_000_000),
            (1, 1 << 63),
            (1, usize::MAX),
            (usize::MAX, 1),
            (1 << 62, 3),
        ] {
            assert!(
                matches!(
                    FieldLayout::from_spec(&rr(columns, ranges, Some(1), None)),
                    Err(FieldError::TooLarge { .. })
                ),
                "{columns} x {ranges}"
            );
        }
        let many = (0..=3000).collect::<Vec<_>>();
        assert!(matches!(
            FieldLayout::from_spec_within(&rr(1, 3000, None, Some(many.clone())), 6000),
            Err(FieldError::TooLarge { .. })
        ));
        assert_eq!(
            FieldLayout::from_spec_within(&rr(1, 3000, None, Some(many)), 6001)
                .unwrap()
                .height(),
            6001
        );
        assert!(matches!(
            FieldLayout::from_spec_within(&rr(2, 10, Some(5), None), 38),
            Err(FieldError::TooLarge { .. })
        ));
        assert!(FieldLayout::from_spec_within(&rr(2, 10, Some(5), None), 39).is_ok());
    }

    #[test]
    fn grid_spec_round_trips_through_json() {
        let spec: LayoutSpec = serde_json::from_str(r#"{"grid":["..#","..."]}"#).unwrap();
        let l = FieldLayout::from_spec(&spec).unwrap();
        assert!(!l.is_free((0, 2)) && l.is_free((1, 2)));
        assert_eq!(
            l.to_grid_strings(),
            vec!["..#".to_string(), "...".to_string()]
        );
        let rr: LayoutSpec = serde_json::from_str(
            r#"{"rows_ranges":{"plot_columns":15,"ranges":25,"alley_every":5}}"#,
        )
        .unwrap();
        assert_eq!(FieldLayout::from_spec(&rr).unwrap().height(), 31);
    }
}
