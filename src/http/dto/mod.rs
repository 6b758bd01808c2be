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

use serde::{Deserialize, Serialize};
use utoipa::ToSchema;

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
