//! Bodies of `POST/GET /v1/fields/{id}/measurements`.

use serde::{Deserialize, Serialize};
use utoipa::{IntoParams, ToSchema};

/// Which sensor took a reading.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum KindBody {
    /// The robot stopped at the plot (precise sensor, sigma_s).
    Static,
    /// Taken while driving past (noisy sensor, sigma_m).
    Mobile,
}

/// One reading posted by a robot.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"plot_id": "A1", "kind": "static", "value": 112.5, "std": 0.5,
    "measurement_id": "robot7-000123", "robot_id": "robot7", "measured_at": "2026-06-01T10:15:00Z"}))]
pub struct MeasurementBody {
    /// The id of one of the field's plots.
    #[schema(min_length = 1, max_length = 200)]
    pub plot_id: String,
    pub kind: KindBody,
    /// The measured trait value (finite, magnitude at most 1e12).
    #[schema(minimum = -1e12, maximum = 1e12)]
    pub value: f64,
    /// Standard deviation of this reading (positive); default: the field's static_std or mobile_std.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(exclusive_minimum = 0.0, maximum = 1e12)]
    pub std: Option<f64>,
    /// Client-chosen idempotency key: a reading whose id the field has seen is not stored again.
    /// When omitted the server assigns one (and a retry would be stored twice).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(min_length = 1, max_length = 200)]
    pub measurement_id: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(min_length = 1, max_length = 200)]
    pub robot_id: Option<String>,
    /// Client timestamp, stored verbatim (RFC 3339 recommended; 1 to 200 characters).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(min_length = 1, max_length = 200)]
    pub measured_at: Option<String>,
    /// The plan the reading was taken for: one of this field's plans, of the reading's robot
    /// (`robot_id`, absent = `default`). It measures that plan's pending observation of the
    /// plot and kind even when the plan is not the robot's newest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(minimum = 1)]
    pub plan_id: Option<i64>,
    /// The trait measured: one of the field's trait names; required when the field has more
    /// than one trait (default: its only trait).
    #[serde(rename = "trait", default, skip_serializing_if = "Option::is_none")]
    #[schema(min_length = 1, max_length = 200)]
    pub trait_name: Option<String>,
}

/// `POST /v1/fields/{id}/measurements`: validated whole and stored whole or not at all.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[schema(example = json!({"measurements": [
    {"plot_id": "A1", "kind": "static", "value": 112.5, "measurement_id": "r7-1"},
    {"plot_id": "A2", "kind": "mobile", "value": 108.0, "measurement_id": "r7-2"}
]}))]
pub struct MeasurementBatch {
    /// At most the server's --max-batch (default 10000) readings.
    #[schema(max_items = 10000)]
    pub measurements: Vec<MeasurementBody>,
}

/// What an ingest did. `accepted + duplicates` is the batch size.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"accepted": 2, "duplicates": 0, "version": 4}))]
pub struct IngestResult {
    /// Readings newly stored (committed before this response was sent).
    pub accepted: usize,
    /// Readings skipped because their measurement_id was already stored.
    pub duplicates: usize,
    /// The field version after this batch.
    pub version: i64,
}

/// A stored reading.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"seq": 17, "measurement_id": "r7-1", "plot_id": "A1", "kind": "static", "value": 112.5,
    "std": null, "robot_id": null, "measured_at": null, "plan_id": null, "trait": "value", "received_at": "2026-06-01T10:15:01.120Z", "version": 4}))]
pub struct StoredMeasurementBody {
    /// Storage order within the field.
    pub seq: i64,
    pub measurement_id: String,
    pub plot_id: String,
    pub kind: KindBody,
    pub value: f64,
    /// The reading's own std (null: the field's default for its kind).
    #[schema(required = true)]
    pub std: Option<f64>,
    #[schema(required = true)]
    pub robot_id: Option<String>,
    /// The client's timestamp, verbatim.
    #[schema(required = true)]
    pub measured_at: Option<String>,
    /// The plan the reading named.
    #[schema(required = true)]
    pub plan_id: Option<i64>,
    /// The trait measured (`value` on a field created without traits).
    #[serde(rename = "trait")]
    pub trait_name: String,
    /// When the server stored the reading.
    #[schema(format = DateTime)]
    pub received_at: String,
    /// The field version the batch holding this reading produced.
    pub version: i64,
}

/// `GET /v1/fields/{id}/measurements`: one page in storage order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"measurements": [], "next": null}))]
pub struct MeasurementPage {
    pub measurements: Vec<StoredMeasurementBody>,
    /// Pass as `cursor` to get the next page; null on the last page.
    #[schema(required = true)]
    pub next: Option<String>,
}

/// Paging of `GET /v1/fields/{id}/measurements`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PageQuery {
    /// Page size (default 1000, at most the server's --max-page, default 10000).
    #[param(minimum = 1, maximum = 10000)]
    pub limit: Option<usize>,
    /// The `next` of the previous page.
    #[param(pattern = r"^[0-9]{0,18}$")]
    pub cursor: Option<String>,
}
