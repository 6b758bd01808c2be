//! Corridor segments and their reservation (DESIGN.md section 10, "Corridors").
//!
//! A corridor segment is a maximal run of straight corridor cells (free cells whose only free
//! neighbours are the two opposite ones, [`is_corridor_cell`]) that holds at least one plot: in
//! a rows_ranges field, the cells of one plot column between two alleys. Robots cannot pass
//! each other inside one. Runs without plots (alleys, headlands) and junction cells are shared.
//!
//! A plan for robot R avoids every segment another robot has reserved: R's planner gets the
//! field with those segments blocked and without their plots (a sub-field whose plot indices
//! are mapped back), so `src/plan` needs no notion of reservations.

use std::collections::{BTreeSet, VecDeque};

use crate::field::graph::is_corridor_cell;
use crate::field::{Cell, Field, FieldLayout, Heading, LayoutSpec, pose::step};

const NO_SEGMENT: u32 = u32::MAX;

/// The corridor segments of a field.
#[derive(Clone, Debug)]
pub struct Corridors {
    width: usize,
    segment_of_cell: Vec<u32>,
    segments: Vec<Vec<Cell>>,
}

impl Corridors {
    /// The segments of `field` (one scan of the grid).
    pub fn of(field: &Field) -> Self {
        let layout = field.layout();
        let (h, w) = (layout.height(), layout.width());
        let corridor = |c: Cell| layout.is_free(c) && is_corridor_cell(layout, c);
        let mut segment_of_cell = vec![NO_SEGMENT; h * w];
        let mut segments = Vec::new();
        for start in (0..h).flat_map(|r| (0..w).map(move |c| (r, c))) {
            if !corridor(start) || segment_of_cell[start.0 * w + start.1] != NO_SEGMENT {
                continue;
            }
            // The run through `start`: corridor cells reached through corridor cells.
            let mut run = vec![start];
            let mut queue = VecDeque::from([start]);
            segment_of_cell[start.0 * w + start.1] = segments.len() as u32;
            while let Some(cell) = queue.pop_front() {
                for heading in [Heading::N, Heading::E, Heading::S, Heading::W] {
                    let Some(next) = step(cell, heading, h, w) else {
                        continue;
                    };
                    if corridor(next) && segment_of_cell[next.0 * w + next.1] == NO_SEGMENT {
                        segment_of_cell[next.0 * w + next.1] = segments.len() as u32;
                        run.push(next);
                        queue.push_back(next);
                    }
                }
            }
            if run.iter().any(|&c| field.plot_at(c).is_some()) {
                segments.push(run);
            } else {
                for c in run {
                    segment_of_cell[c.0 * w + c.1] = NO_SEGMENT;
                }
            }
        }
        Corridors {
            width: w,
            segment_of_cell,
            segments,
        }
    }

    /// Number of segments.
    pub fn len(&self) -> usize {
        self.segments.len()
    }

    /// True when the field has no corridor segment.
    pub fn is_empty(&self) -> bool {
        self.segments.is_empty()
    }

    /// The segment `cell` lies in, if any (`None` for alleys, junctions, blocked cells).
    pub fn segment_at(&self, cell: Cell) -> Option<usize> {
        let index = cell.0.checked_mul(self.width)?.checked_add(cell.1)?;
        match self.segment_of_cell.get(index) {
            Some(&s) if s != NO_SEGMENT && cell.1 < self.width => Some(s as usize),
            _ => None,
        }
    }

    /// The cells of segment `segment`.
    pub fn cells(&self, segment: usize) -> &[Cell] {
        &self.segments[segment]
    }

    /// The segments any of `cells` lies in.
    pub fn segments_of(&self, cells: &[Cell]) -> BTreeSet<usize> {
        cells.iter().filter_map(|&c| self.segment_at(c)).collect()
    }
}

/// `field` with `blocked` cells blocked and only the plots on cells left free: the sub-field and
/// the original index of each of its plots. `None` when nothing would be left free.
pub fn without_cells(field: &Field, blocked: &BTreeSet<Cell>) -> Option<(Field, Vec<usize>)> {
    let layout = field.layout();
    let rows: Vec<String> = layout
        .to_grid_strings()
        .into_iter()
        .enumerate()
        .map(|(r, row)| {
            row.chars()
                .enumerate()
                .map(|(c, ch)| if blocked.contains(&(r, c)) { '#' } else { ch })
                .collect()
        })
        .collect();
    let reduced = FieldLayout::from_spec(&LayoutSpec::Grid(rows)).ok()?;
    let kept: Vec<usize> = (0..field.plot_count())
        .filter(|&p| !blocked.contains(&field.plot_cell(p)))
        .collect();
    let cells = kept.iter().map(|&p| field.plot_cell(p)).collect();
    let sub = Field::new(reduced, cells).ok()?;
    Some((sub, kept))
}

impl super::FieldSession {
    /// The part of a plan's `path` its robot may still be on or drive: from the cell of the
    /// plan's last measured observation before its first pending one (the whole path when the
    /// first is pending, the end cell when none is), `measured[k]` telling per observation in
    /// path order. Observation k is the k-th cell after the start with a plot that is not
    /// holdout ([`crate::plan::observations_along`]); taking the first pending one keeps the
    /// reservation on the safe side when readings arrive out of order.
    pub fn remaining_path<'p>(&self, path: &'p [Cell], measured: &[bool]) -> &'p [Cell] {
        let first_pending = match measured.iter().position(|m| !m) {
            Some(0) => return path,
            Some(k) => k,
            None => return path.len().checked_sub(1).map_or(path, |end| &path[end..]),
        };
        let mut seen = 0;
        for (i, &cell) in path.iter().enumerate().skip(1) {
            let Some(plot) = self.field.plot_at(cell) else {
                continue;
            };
            if self.holdout[plot] {
                continue;
            }
            seen += 1;
            if seen == first_pending {
                return &path[i..];
            }
        }
        path
    }
}
