//! Test and benchmark fixtures, not part of the API: a field with per-plot features, a GP on
//! some readings and the per-plot flags, lent out as a [`PlanModel`]. The one definition that
//! src/plan/tests.rs, tests/planner.rs and benches/plan.rs share.

use faer::Mat;

use super::PlanModel;
use crate::field::{Field, FieldLayout, LayoutSpec, RowsRangesSpec};
use crate::gp::ExactGp;

/// sigma_s^2 of the fixtures' static readings.
pub const STATIC_VAR: f64 = 0.25;
/// sigma_m^2 of the fixtures' mobile readings (sigma_m = 5 sigma_s).
pub const MOBILE_VAR: f64 = 6.25;

/// A field, its features and a GP conditioned on some readings.
pub struct PlanFixture {
    pub field: Field,
    /// One row per plot.
    pub features: Mat<f64>,
    pub gp: ExactGp,
    pub holdout: Vec<bool>,
    pub has_static: Vec<bool>,
    pub static_var: f64,
    pub mobile_var: f64,
}

impl PlanFixture {
    /// The fixture of `gp`, whose readings are the plots `observed`; `holdout` plots are never
    /// planned for.
    pub fn new(
        field: Field,
        features: Mat<f64>,
        gp: ExactGp,
        observed: &[usize],
        holdout: &[usize],
    ) -> Self {
        let n = field.plot_count();
        let flags = |plots: &[usize]| {
            let mut v = vec![false; n];
            for &i in plots {
                v[i] = true;
            }
            v
        };
        PlanFixture {
            has_static: flags(observed),
            holdout: flags(holdout),
            field,
            features,
            gp,
            static_var: STATIC_VAR,
            mobile_var: MOBILE_VAR,
        }
    }

    /// The planner's view of the fixture.
    pub fn model(&self) -> PlanModel<'_> {
        PlanModel {
            gp: &self.gp,
            plot_features: self.features.as_ref(),
            holdout: &self.holdout,
            has_static: &self.has_static,
            static_var: self.static_var,
            mobile_var: self.mobile_var,
            traits: None,
        }
    }
}

/// A `rows_ranges` field of `plot_columns` x `ranges` plots, alleys every `alley_every` ranges,
/// plots in (column, range) order, and their features (column, range).
pub fn rows_ranges_field(
    plot_columns: usize,
    ranges: usize,
    alley_every: usize,
) -> (Field, Mat<f64>) {
    let layout = FieldLayout::from_spec(&LayoutSpec::RowsRanges(RowsRangesSpec {
        plot_columns,
        ranges,
        alley_every: Some(alley_every),
        alleys_after: None,
    }))
    .expect("a valid rows_ranges layout");
    let mut cells = Vec::new();
    let mut features = Vec::new();
    for column in 0..plot_columns {
        for range in 1..=ranges {
            cells.push(
                layout
                    .plot_position_cell(column, range)
                    .expect("plot inside the layout"),
            );
            features.push([column as f64, range as f64]);
        }
    }
    let n = cells.len();
    let field = Field::new(layout, cells).expect("a valid field");
    (field, Mat::from_fn(n, 2, |i, j| features[i][j]))
}
