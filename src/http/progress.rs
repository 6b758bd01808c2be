//! The progress log: per field, the states this server has summarised (readings, planned
//! distance, mean posterior std) and the mean absolute errors of the predictions sent with
//! ground truth, for the live page's progress charts.
//!
//! It owns the bounded in-memory history only (at most [`HISTORY_POINTS`] points for each of the
//! [`HISTORY_FIELDS`] most recently touched fields); it does not compute anything: `live.json`
//! records the counts and the mean std it computed, `predict` the MAE it computed. The history
//! starts empty after a restart and is this instance's own.

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::sync::{Mutex, MutexGuard, PoisonError};

use serde::{Deserialize, Serialize};

/// Points of progress history kept per field (the oldest go first).
pub const HISTORY_POINTS: usize = 2000;
/// Fields whose history is kept (the least recently touched go first).
pub const HISTORY_FIELDS: usize = 256;

/// One summarised state of a field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProgressPoint {
    pub version: i64,
    /// Plans this server has seen for the field up to this point.
    pub plans: usize,
    /// Sum of the lengths of those plans (moves).
    pub distance: usize,
    pub static_readings: usize,
    pub mobile_readings: usize,
    /// Mean posterior std over the non-holdout plots (None: no model, or not computed here).
    pub mean_std: Option<f64>,
    /// Mean absolute error of the latest prediction with ground truth at this version.
    pub mae: Option<f64>,
    /// Plots that MAE was taken over.
    pub truth_plots: Option<usize>,
}

impl ProgressPoint {
    /// A point with these counts and nothing measured yet (plans and distance are the log's).
    pub fn counts(version: i64, static_readings: usize, mobile_readings: usize) -> Self {
        ProgressPoint {
            version,
            plans: 0,
            distance: 0,
            static_readings,
            mobile_readings,
            mean_std: None,
            mae: None,
            truth_plots: None,
        }
    }
}

#[derive(Default)]
struct FieldProgress {
    points: VecDeque<ProgressPoint>,
    /// Plan id -> length, for the plans seen.
    plans: BTreeMap<i64, usize>,
    /// Errors (MAE) recorded so far: part of the live feed's entity tag, since a new error
    /// changes the history without changing the field.
    errors: u64,
}

#[derive(Default)]
struct Fields {
    fields: HashMap<String, FieldProgress>,
    /// Field ids, least recently touched first.
    order: VecDeque<String>,
}

/// The progress history of the fields this server has summarised.
#[derive(Default)]
pub struct ProgressLog(Mutex<Fields>);

impl ProgressLog {
    fn lock(&self) -> MutexGuard<'_, Fields> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner)
    }

    /// Records `point` (with the plan just seen, if any) and returns the field's history. A point
    /// at the version and plan count of the last one is merged into it (its measured values
    /// replace the last one's where given), so repeated summaries add nothing.
    pub fn record(
        &self,
        id: &str,
        plan: Option<(i64, usize)>,
        mut point: ProgressPoint,
    ) -> Vec<ProgressPoint> {
        let mut all = self.lock();
        let Fields { fields, order } = &mut *all;
        order.retain(|f| f != id);
        order.push_back(id.to_string());
        while order.len() > HISTORY_FIELDS {
            if let Some(old) = order.pop_front() {
                fields.remove(&old);
            }
        }
        let field = fields.entry(id.to_string()).or_default();
        if let Some((plan_id, length)) = plan {
            field.plans.insert(plan_id, length);
        }
        if point.mae.is_some() {
            field.errors += 1;
        }
        point.plans = field.plans.len();
        point.distance = field.plans.values().sum();
        match field.points.back_mut() {
            Some(last) if last.version == point.version && last.plans == point.plans => {
                last.mean_std = point.mean_std.or(last.mean_std);
                if point.mae.is_some() {
                    (last.mae, last.truth_plots) = (point.mae, point.truth_plots);
                }
            }
            _ => {
                field.points.push_back(point);
                if field.points.len() > HISTORY_POINTS {
                    field.points.pop_front();
                }
            }
        }
        field.points.iter().cloned().collect()
    }

    /// How many errors (MAE) have been recorded for the field (0 for a field with no history).
    pub fn errors_recorded(&self, id: &str) -> u64 {
        self.lock().fields.get(id).map_or(0, |f| f.errors)
    }

    /// Drops the field's history (the field is gone).
    pub fn forget(&self, id: &str) {
        let mut all = self.lock();
        all.fields.remove(id);
        all.order.retain(|f| f != id);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(version: i64) -> ProgressPoint {
        ProgressPoint {
            mean_std: Some(1.0),
            ..ProgressPoint::counts(version, 0, 0)
        }
    }

    #[test]
    fn history_adds_a_point_per_version_or_plan_and_sums_plan_lengths() {
        let progress = ProgressLog::default();
        assert_eq!(progress.record("f", None, point(0)).len(), 1);
        assert_eq!(progress.record("f", None, point(0)).len(), 1, "same state");
        let h = progress.record("f", Some((1, 30)), point(0));
        assert_eq!(h.len(), 2, "a new plan is progress");
        assert_eq!((h[1].plans, h[1].distance), (1, 30));
        let h = progress.record("f", Some((1, 30)), point(1));
        assert_eq!((h[2].plans, h[2].distance), (1, 30), "a plan counts once");
        let h = progress.record("f", Some((2, 12)), point(2));
        assert_eq!(h[3].distance, 42);
        progress.forget("f");
        assert_eq!(progress.record("f", None, point(3)).len(), 1);
    }

    #[test]
    fn an_error_and_a_std_at_one_version_share_a_point() {
        let progress = ProgressLog::default();
        let mae = |version, mae| ProgressPoint {
            mae: Some(mae),
            truth_plots: Some(10),
            ..ProgressPoint::counts(version, 0, 0)
        };
        progress.record("f", None, mae(3, 2.5));
        let h = progress.record("f", None, point(3));
        assert_eq!(h.len(), 1);
        assert_eq!(
            (h[0].mean_std, h[0].mae, h[0].truth_plots),
            (Some(1.0), Some(2.5), Some(10))
        );
        assert_eq!(progress.errors_recorded("f"), 1);
        let h = progress.record("f", None, mae(3, 2.0));
        assert_eq!(progress.errors_recorded("f"), 2);
        assert_eq!(
            (h[0].mean_std, h[0].mae),
            (Some(1.0), Some(2.0)),
            "the latest error"
        );
        let h = progress.record("f", None, mae(4, 1.5));
        assert_eq!((h.len(), h[1].mean_std, h[1].mae), (2, None, Some(1.5)));
    }

    #[test]
    fn keeps_a_bounded_number_of_fields_and_points() {
        let progress = ProgressLog::default();
        for v in 0..(HISTORY_POINTS as i64 + 5) {
            progress.record("f", None, point(v));
        }
        assert_eq!(progress.record("f", None, point(0)).len(), HISTORY_POINTS);
        for k in 0..HISTORY_FIELDS {
            progress.record(&format!("g{k}"), None, point(0));
        }
        assert_eq!(
            progress.record("f", None, point(1)).len(),
            1,
            "f was the oldest"
        );
    }
}
