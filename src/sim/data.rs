//! Ground truth for the simulator: a per-plot CSV (row, range, features, target) laid out as a
//! `rows_ranges` field.
//!
//! Owns CSV parsing and the mapping from the breeding field's (row, range) numbering to plot
//! columns and ranges; it does not build the session (see `protocol`). The mapping is the original
//! code's: plot column j = (row - first_row) / row_step (first_row 2, step 2 for the sorghum
//! table), ranges 1..=max_range kept, everything else dropped. Cells of absent plots stay
//! driveable and measure nothing.

use std::path::Path;

use super::SimError;

/// A numeric CSV table: one header line, then one line of numbers per record.
#[derive(Clone, Debug, PartialEq)]
pub struct CsvTable {
    /// Column names, in file order.
    pub header: Vec<String>,
    /// One row per record, same length as `header`.
    pub rows: Vec<Vec<f64>>,
}

impl CsvTable {
    /// Reads and parses a file (see [`CsvTable::parse`]).
    pub fn read(path: &Path) -> Result<Self, SimError> {
        let text = std::fs::read_to_string(path).map_err(|source| SimError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses comma-separated numbers under a header line (the `csv` crate does the CSV part:
    /// quoting, trimming, blank lines). Every value must be a finite number.
    pub fn parse(text: &str, source: &str) -> Result<Self, SimError> {
        let err = |line: u64, message: String| SimError::Csv {
            file: source.to_string(),
            line: line as usize,
            message,
        };
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .from_reader(text.as_bytes());
        let header: Vec<String> = reader
            .headers()
            .map_err(|e| err(1, e.to_string()))?
            .iter()
            .map(str::to_string)
            .collect();
        if header.iter().all(String::is_empty) {
            return Err(err(
                1,
                "the file is empty (a header line is required)".into(),
            ));
        }
        let mut rows = Vec::new();
        for record in reader.records() {
            let record = record.map_err(|e| {
                let line = e.position().map_or(0, |p| p.line());
                err(line, e.to_string())
            })?;
            let line = record.position().map_or(0, |p| p.line());
            let mut row = Vec::with_capacity(record.len());
            for (name, field) in header.iter().zip(record.iter()) {
                let value: f64 = field.parse().map_err(|_| {
                    err(line, format!("column `{name}`: `{field}` is not a number"))
                })?;
                if !value.is_finite() {
                    return Err(err(line, format!("column `{name}`: value is not finite")));
                }
                row.push(value);
            }
            rows.push(row);
        }
        Ok(Self { header, rows })
    }

    /// Index of a named column.
    pub fn column(&self, name: &str) -> Result<usize, SimError> {
        self.header
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| SimError::MissingColumn {
                column: name.to_string(),
                available: self.header.join(","),
            })
    }
}

/// How the CSV's (row, range) numbering becomes a `rows_ranges` layout.
#[derive(Clone, Debug, PartialEq)]
pub struct LayoutOptions {
    /// Keep ranges 1..=max_range (capped at the largest range in the file; None: all of them).
    pub max_range: Option<usize>,
    /// An alley row after every `alley_every` ranges (ignored when `alleys_after` is given).
    pub alley_every: Option<usize>,
    /// Explicit alley positions: range counts after which an alley sits (0 = before range 1).
    pub alleys_after: Option<Vec<usize>>,
    /// The `row` value of plot column 0.
    pub first_row: i64,
    /// The `row` step between plot columns (2: every plot has two planting rows).
    pub row_step: i64,
}

impl Default for LayoutOptions {
    /// The original code's layout of the sorghum field: ranges 1-35, an alley every 7 ranges.
    fn default() -> Self {
        Self {
            max_range: Some(35),
            alley_every: Some(7),
            alleys_after: None,
            first_row: 2,
            row_step: 2,
        }
    }
}

/// The `rows_ranges` geometry the ground truth lives on.
#[derive(Clone, Debug, PartialEq)]
pub struct FieldGeometry {
    /// Number of plot columns: one more than the largest plot column of any kept record.
    pub plot_columns: usize,
    /// Number of ranges kept (ranges 1..=ranges).
    pub ranges: usize,
    /// An alley before range 1 and after every `alley_every` ranges (None when
    /// `alleys_after` is given).
    pub alley_every: Option<usize>,
    /// Explicit alley positions: range counts after which an alley sits (0 = before range 1).
    pub alleys_after: Option<Vec<usize>>,
    /// The CSV `row` of plot column 0.
    pub first_row: i64,
    /// The CSV `row` step between plot columns (> 0).
    pub row_step: i64,
}

impl FieldGeometry {
    /// The range counts after which an alley row sits (0 = before range 1), sorted.
    pub fn alleys(&self) -> Vec<usize> {
        let mut alleys = match (&self.alleys_after, self.alley_every) {
            (Some(a), _) => a.clone(),
            (None, Some(every)) if every > 0 => (0..=self.ranges).step_by(every).collect(),
            (None, _) => vec![0],
        };
        alleys.sort_unstable();
        alleys.dedup();
        alleys
    }
}

/// One plot with its true target value.
#[derive(Clone, Debug, PartialEq)]
pub struct TruthPlot {
    /// `"{row}-{range}"`, the field's numbering.
    pub id: String,
    /// The CSV's row number.
    pub row: i64,
    /// Plot column j (0-based).
    pub column: usize,
    /// Range (1-based).
    pub range: usize,
    /// Feature values in the chosen feature order.
    pub features: Vec<f64>,
    /// Ground-truth target value.
    pub truth: f64,
}

/// Ground truth on a field: plots in CSV order (the plot index is the position in `plots`).
#[derive(Clone, Debug, PartialEq)]
pub struct GroundTruth {
    /// Where the table came from (for messages and the README table).
    pub source: String,
    /// Name of the CSV column holding the target (what the GP predicts).
    pub target: String,
    /// Names of the CSV columns used as GP features, in [`TruthPlot::features`] order.
    pub feature_names: Vec<String>,
    /// The rows_ranges layout the plots lie on.
    pub geometry: FieldGeometry,
    /// The kept plots, in CSV order; each (column, range) appears once.
    pub plots: Vec<TruthPlot>,
    /// Records of the file that lie outside the kept ranges.
    pub dropped: usize,
}

impl GroundTruth {
    /// Reads a CSV file and lays it out (see [`GroundTruth::from_table`]).
    pub fn read(
        path: &Path,
        target: &str,
        features: &[String],
        layout: &LayoutOptions,
    ) -> Result<Self, SimError> {
        let table = CsvTable::read(path)?;
        Self::from_table(
            &table,
            &path.display().to_string(),
            target,
            features,
            layout,
        )
    }

    /// Maps every record to (plot column, range); records beyond `max_range` are dropped.
    /// Errors: missing columns, non-integer or unmappable row/range, two records on one plot.
    pub fn from_table(
        table: &CsvTable,
        source: &str,
        target: &str,
        features: &[String],
        layout: &LayoutOptions,
    ) -> Result<Self, SimError> {
        if features.is_empty() {
            return Err(SimError::Invalid("at least one feature is required".into()));
        }
        if layout.row_step <= 0 {
            return Err(SimError::Invalid("row step must be positive".into()));
        }
        let row_col = table.column("row")?;
        let range_col = table.column("range")?;
        let target_col = table.column(target)?;
        let feature_cols = features
            .iter()
            .map(|f| table.column(f))
            .collect::<Result<Vec<_>, _>>()?;
        let largest = table
            .rows
            .iter()
            .map(|r| r[range_col].max(0.0) as usize)
            .max()
            .unwrap_or(0);
        // A field smaller than max_range gets no empty ranges appended.
        let max_range = layout.max_range.map_or(largest, |m| m.min(largest));
        if max_range == 0 {
            return Err(SimError::Invalid(
                "no range to keep (max range is 0)".into(),
            ));
        }
        let mut plots = Vec::new();
        let mut dropped = 0;
        let mut seen = std::collections::HashSet::new();
        for (i, rec) in table.rows.iter().enumerate() {
            let line = i + 2;
            let row = integer(rec[row_col], "row", source, line)?;
            let range = integer(rec[range_col], "range", source, line)?;
            if range < 1 {
                return Err(csv_err(source, line, format!("range {range} is below 1")));
            }
            let offset = row - layout.first_row;
            if offset < 0 || offset % layout.row_step != 0 {
                return Err(csv_err(
                    source,
                    line,
                    format!(
                        "row {row} is not {} + a multiple of {}",
                        layout.first_row, layout.row_step
                    ),
                ));
            }
            let range = range as usize;
            if range > max_range {
                dropped += 1;
                continue;
            }
            let column = (offset / layout.row_step) as usize;
            if !seen.insert((column, range)) {
                return Err(csv_err(
                    source,
                    line,
                    format!("a second record for row {row}, range {range}"),
                ));
            }
            plots.push(TruthPlot {
                id: format!("{row}-{range}"),
                row,
                column,
                range,
                features: feature_cols.iter().map(|&c| rec[c]).collect(),
                truth: rec[target_col],
            });
        }
        if plots.is_empty() {
            return Err(SimError::Invalid(format!(
                "{source}: no plot in ranges 1..={max_range}"
            )));
        }
        let plot_columns = plots.iter().map(|p| p.column).max().unwrap_or(0) + 1;
        let (alley_every, alleys_after) = match &layout.alleys_after {
            Some(a) => (None, Some(a.clone())),
            None => (layout.alley_every, None),
        };
        Ok(Self {
            source: source.to_string(),
            target: target.to_string(),
            feature_names: features.to_vec(),
            geometry: FieldGeometry {
                plot_columns,
                ranges: max_range,
                alley_every,
                alleys_after,
                first_row: layout.first_row,
                row_step: layout.row_step,
            },
            plots,
            dropped,
        })
    }

    /// The layout in words, with the flags that set each part: for error messages.
    pub fn layout_description(&self) -> String {
        let g = &self.geometry;
        let alleys = g.alleys();
        let list = alleys
            .iter()
            .map(usize::to_string)
            .collect::<Vec<_>>()
            .join(",");
        let how = match g.alley_every {
            Some(every) if g.alleys_after.is_none() => format!("--alley-every {every}"),
            _ => format!("--alleys-after {list}"),
        };
        format!(
            "{source}: {cols} plot columns (plot column = (row - {first}) / {step}: --first-row \
             {first} --row-step {step}) x {ranges} ranges (--max-range {ranges}), alley rows after \
             ranges {list} ({how})",
            source = self.source,
            cols = g.plot_columns,
            first = g.first_row,
            step = g.row_step,
            ranges = g.ranges,
        )
    }

    /// Rejects a layout whose first or last block of ranges has no alley beyond it: its
    /// corridors are dead ends, and a robot that never reverses cannot leave them, so the
    /// planner would find no path (typically a CSV laid out with another field's alleys).
    pub fn check_layout(&self) -> Result<(), SimError> {
        let g = &self.geometry;
        let alleys = g.alleys();
        let first = alleys.first().copied().unwrap_or(0);
        let last = alleys.last().copied().unwrap_or(0);
        if first == 0 && last >= g.ranges {
            return Ok(());
        }
        let dead = if first > 0 {
            format!("ranges 1-{first} have no alley before them")
        } else {
            format!(
                "ranges {}-{} have no alley after them (the robot never reverses, so it cannot \
                 leave those corridors)",
                last + 1,
                g.ranges
            )
        };
        let divisors: Vec<String> = (1..=g.ranges)
            .filter(|&d| g.ranges.is_multiple_of(d))
            .map(|d| d.to_string())
            .collect();
        Err(SimError::Layout(format!(
            "{dead}\n  layout assumed: {}\n  an alley must sit before range 1 and after the last \
             range: --alley-every must divide {} ({}), or give --alleys-after 0,...,{} or a \
             --max-range that the alleys close; {}",
            self.layout_description(),
            g.ranges,
            divisors.join(", "),
            g.ranges,
            super::LAYOUT_FLAGS
        )))
    }

    /// Ground-truth values in plot order.
    pub fn truth(&self) -> Vec<f64> {
        self.plots.iter().map(|p| p.truth).collect()
    }
}

fn integer(v: f64, name: &str, source: &str, line: usize) -> Result<i64, SimError> {
    if v.fract() != 0.0 || v.abs() > 1e9 {
        return Err(csv_err(
            source,
            line,
            format!("{name} {v} is not an integer"),
        ));
    }
    Ok(v as i64)
}

fn csv_err(source: &str, line: usize, message: String) -> SimError {
    SimError::Csv {
        file: source.to_string(),
        line,
        message,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feats() -> Vec<String> {
        vec!["row".into(), "range".into(), "a".into()]
    }

    #[test]
    fn parses_and_maps_rows_to_plot_columns() {
        let t = CsvTable::parse("row,range,a,h\n2,1,0.5,10\n4,2,0.25,20\n6,40,1,30\n", "t")
            .expect("parse");
        let g = GroundTruth::from_table(&t, "t", "h", &feats(), &LayoutOptions::default())
            .expect("layout");
        assert_eq!(g.plots.len(), 2);
        assert_eq!(g.dropped, 1);
        assert_eq!((g.plots[1].column, g.plots[1].range), (1, 2));
        assert_eq!(g.plots[1].features, vec![4.0, 2.0, 0.25]);
        assert_eq!(g.truth(), vec![10.0, 20.0]);
        assert_eq!(g.geometry.plot_columns, 2);
        assert_eq!(g.geometry.ranges, 35);
        let t = CsvTable::parse("row,range,a,h\n2,1,0.5,10\n4,2,0.25,20\n", "t").expect("parse");
        let g = GroundTruth::from_table(&t, "t", "h", &feats(), &LayoutOptions::default())
            .expect("layout");
        assert_eq!(g.geometry.ranges, 2, "no empty ranges beyond the data");
        assert_eq!(g.plots[0].id, "2-1");
    }

    #[test]
    fn rejects_bad_input_with_line_numbers() {
        let t = CsvTable::parse("row,range,a,h\n3,1,0.5,10\n", "t").expect("parse");
        let e = GroundTruth::from_table(&t, "t", "h", &feats(), &LayoutOptions::default())
            .expect_err("odd row");
        assert!(e.to_string().contains("line 2"), "{e}");
        let e = CsvTable::parse("row,range\n2,x\n", "t").expect_err("not a number");
        assert!(e.to_string().contains("`x`"), "{e}");
        let e = CsvTable::parse("row,range\n2\n", "t").expect_err("short");
        assert!(e.to_string().contains("1 fields"), "{e}");
        let t = CsvTable::parse("row,range,a,h\n2,1,0.5,10\n2,1,0.5,11\n", "t").expect("parse");
        let e = GroundTruth::from_table(&t, "t", "h", &feats(), &LayoutOptions::default())
            .expect_err("duplicate");
        assert!(e.to_string().contains("second record"), "{e}");
        let e = GroundTruth::from_table(&t, "t", "nope", &feats(), &LayoutOptions::default())
            .expect_err("missing column");
        assert!(e.to_string().contains("nope"), "{e}");
    }

    #[test]
    fn sorghum_default_layout_keeps_347_plots() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/data/sorghum_2018.csv");
        let features: Vec<String> = ["row", "range", "leaf_fill", "vegetation_index"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let g = GroundTruth::read(
            Path::new(path),
            "plant_height",
            &features,
            &LayoutOptions::default(),
        )
        .unwrap_or_else(|e| panic!("the sorghum CSV must be at {path}: {e}"));
        assert_eq!(g.plots.len(), 347);
        assert_eq!(g.dropped, 21);
        assert_eq!(g.geometry.plot_columns, 15);
        assert_eq!(g.geometry.alleys(), vec![0, 7, 14, 21, 28, 35]);
        g.check_layout().expect("the sorghum field's own layout");
        let embedded = CsvTable::parse(super::super::SORGHUM_CSV, "embedded").expect("parse");
        assert_eq!(embedded, CsvTable::read(Path::new(path)).expect("read"));
    }

    #[test]
    fn a_layout_with_dead_end_ranges_names_itself_and_the_flags() {
        let text: String = std::iter::once("row,range,a,h\n".to_string())
            .chain((1..=20).map(|r| format!("2,{r},0.5,10\n4,{r},0.5,11\n")))
            .collect();
        let t = CsvTable::parse(&text, "t.csv").expect("parse");
        let g = GroundTruth::from_table(&t, "t.csv", "h", &feats(), &LayoutOptions::default())
            .expect("layout");
        let e = g
            .check_layout()
            .expect_err("20 ranges, an alley every 7")
            .to_string();
        for part in [
            "ranges 15-20 have no alley after them",
            "t.csv: 2 plot columns",
            "x 20 ranges",
            "alley rows after ranges 0,7,14 (--alley-every 7)",
            "--first-row 2 --row-step 2",
            "must divide 20 (1, 2, 4, 5, 10, 20)",
            "--alleys-after",
            "--max-range",
        ] {
            assert!(e.contains(part), "`{part}` missing from: {e}");
        }
        let every5 = LayoutOptions {
            alley_every: Some(5),
            ..LayoutOptions::default()
        };
        let g = GroundTruth::from_table(&t, "t.csv", "h", &feats(), &every5).expect("layout");
        g.check_layout().expect("an alley every 5 closes 20 ranges");
        let after = LayoutOptions {
            alleys_after: Some(vec![3, 20]),
            ..LayoutOptions::default()
        };
        let g = GroundTruth::from_table(&t, "t.csv", "h", &feats(), &after).expect("layout");
        let e = g
            .check_layout()
            .expect_err("no alley before range 1")
            .to_string();
        assert!(e.contains("ranges 1-3 have no alley before them"), "{e}");
        assert!(e.contains("(--alleys-after 3,20)"), "{e}");
    }
}
