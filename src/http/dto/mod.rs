//! Request and response bodies of the HTTP API (serde + utoipa schemas with examples).
//!
//! These types are the wire contract: member names are fixed by the API (api/openapi.json is
//! generated from them). They are deliberately separate from the domain types (`session`,
//! `field`, `plan`, `fusion`) so the wire format does not move when the engine does; handlers
//! convert between the two. Numbers arrive as f64 and are checked for finiteness by the
//! handlers, since serde accepts any f64 JSON can spell.

mod field;
mod measurement;
mod model;

pub use field::*;
pub use measurement::*;
pub use model::*;

use std::borrow::Cow;

use serde::{Deserialize, Serialize};
use utoipa::openapi::RefOr;
use utoipa::openapi::schema::{
    ArrayBuilder, KnownFormat, ObjectBuilder, Schema, SchemaFormat, Type,
};
use utoipa::{PartialSchema, ToSchema};

/// The schema of a grid cell `[row, col]`: exactly two non-negative integers. Wire types hold
/// cells as `[usize; 2]` and name this type with `#[schema(value_type = Cell)]`.
pub struct Cell;

impl PartialSchema for Cell {
    fn schema() -> RefOr<Schema> {
        let index = ObjectBuilder::new()
            .schema_type(Type::Integer)
            .minimum(Some(0));
        ArrayBuilder::new()
            .items(index)
            .min_items(Some(2))
            .max_items(Some(2))
            .description(Some(
                "A grid cell `[row, col]`, both 0-based, row 0 the north edge.",
            ))
            .examples([serde_json::json!([1, 0])])
            .into()
    }
}

impl ToSchema for Cell {
    fn name() -> Cow<'static, str> {
        Cow::Borrowed("Cell")
    }
}

/// The largest magnitude the server accepts for a value, std, feature or hyperparameter
/// (`measurements::MAX_ABS_VALUE`; the contract test checks the two agree).
pub const SCHEMA_MAX_ABS: f64 = 1e12;

/// The schema of a double between `low` and `high`.
fn number_within(low: f64, high: f64) -> RefOr<Schema> {
    ObjectBuilder::new()
        .schema_type(Type::Number)
        .format(Some(SchemaFormat::KnownFormat(KnownFormat::Double)))
        .minimum(Some(low))
        .maximum(Some(high))
        .into()
}

/// Schema of a finite number of magnitude at most 1e12 (item type of feature values).
pub struct Bounded;

impl PartialSchema for Bounded {
    fn schema() -> RefOr<Schema> {
        number_within(-SCHEMA_MAX_ABS, SCHEMA_MAX_ABS)
    }
}

impl ToSchema for Bounded {}

/// Schema of a lengthscale: within [`crate::gp::LENGTHSCALE_RANGE`] (item type of lengthscales).
pub struct Lengthscale;

impl PartialSchema for Lengthscale {
    fn schema() -> RefOr<Schema> {
        let (low, high) = crate::gp::LENGTHSCALE_RANGE;
        number_within(low, high)
    }
}

impl ToSchema for Lengthscale {}

/// Schema of a nugget variance: 0 to [`crate::gp::MAX_NUGGET`].
pub struct NuggetValue;

impl PartialSchema for NuggetValue {
    fn schema() -> RefOr<Schema> {
        number_within(0.0, crate::gp::MAX_NUGGET)
    }
}

impl ToSchema for NuggetValue {}

/// Schema of a feature name: a non-empty string.
pub struct FeatureName;

impl PartialSchema for FeatureName {
    fn schema() -> RefOr<Schema> {
        ObjectBuilder::new()
            .schema_type(Type::String)
            .min_length(Some(1))
            .into()
    }
}

impl ToSchema for FeatureName {}

/// `GET /healthz`: the process is up.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"status": "ok"}))]
pub struct Health {
    pub status: String,
}

/// `GET /readyz`: the store answered a ping.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[schema(example = json!({"status": "ready", "store": "sqlite"}))]
pub struct Ready {
    pub status: String,
    /// `sqlite` or `postgres`.
    pub store: String,
}
