//! The store's plan types (DESIGN.md section 10): a plan to save ([`NewPlan`]) and what makes it
//! one robot's ([`PlanClaim`]), a stored plan with its lifecycle ([`StoredPlan`],
//! [`PlanStatus`]) and observations ([`PlanObservationRow`]), the listing filter
//! ([`PlanQuery`]) and what a new plan must respect ([`PlanSnapshot`]).
//!
//! Invariant: a robot has at most one active plan per field (a commit supersedes the robot's
//! previous one in the same transaction); an observation is pending while `measured_seq` is
//! `None`.

use serde::{Deserialize, Serialize};

use super::{MeasurementKind, StoreError};
use crate::fusion::is_label;

/// A plan to save: computed against `version`; request and response JSON owned by the caller.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NewPlan {
    /// The field version the plan was computed against.
    pub version: i64,
    /// The plan request, JSON text owned by the caller.
    pub request_json: String,
    /// The plan the service answered, JSON text owned by the caller.
    pub response_json: String,
}

/// Where a plan is in its lifecycle (DESIGN.md section 10). Only active plans condition or
/// constrain other plans.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlanStatus {
    /// From its commit until one of the others.
    Active,
    /// The same robot got a newer plan on the field.
    Superseded,
    /// The robot said so, or every observation of the plan was measured.
    Done,
    /// The robot said so.
    Abandoned,
    /// Its time to live passed while it was active (evaluated against the database's clock
    /// whenever it is read, so every instance agrees).
    Expired,
}

impl PlanStatus {
    /// The name stored and answered (`active`, `superseded`, ...).
    pub fn as_str(self) -> &'static str {
        match self {
            PlanStatus::Active => "active",
            PlanStatus::Superseded => "superseded",
            PlanStatus::Done => "done",
            PlanStatus::Abandoned => "abandoned",
            PlanStatus::Expired => "expired",
        }
    }

    /// The status named `s`, if it is one.
    pub fn parse(s: &str) -> Option<Self> {
        [
            PlanStatus::Active,
            PlanStatus::Superseded,
            PlanStatus::Done,
            PlanStatus::Abandoned,
            PlanStatus::Expired,
        ]
        .into_iter()
        .find(|status| status.as_str() == s)
    }
}

/// One observation a plan asks for (in path order), and the reading that measured it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, sqlx::FromRow)]
pub struct PlanObservationRow {
    /// The plot to measure.
    pub plot_id: String,
    /// How.
    #[sqlx(try_from = "String")]
    pub kind: MeasurementKind,
    /// `seq` of the first reading that measured it; `None` while it is pending.
    pub measured_seq: Option<i64>,
}

/// What makes a committed plan one robot's: [`Store::commit_plan`]'s second argument.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PlanClaim {
    /// The robot the plan is for ([`crate::fusion::is_label`]).
    pub robot_id: String,
    /// Seconds the plan stays active unless something ends it earlier (at least 1).
    pub ttl_s: i64,
    /// The observations of the plan, in path order: (plot id, kind).
    pub observations: Vec<(String, MeasurementKind)>,
    /// Ids of the other active plans the plan was conditioned on.
    pub conditioned_on: Vec<i64>,
    /// The field's latest plan id when the plan was computed (0: none yet); a newer plan
    /// makes the commit [`StoreError::Stale`]. `None`: commit whatever came in between.
    pub after_plan: Option<i64>,
}

impl PlanClaim {
    /// The claim of a plan saved without a robot: robot `default`, one hour, no observations.
    pub fn default_robot() -> Self {
        PlanClaim {
            robot_id: DEFAULT_ROBOT.to_string(),
            ttl_s: 3600,
            observations: Vec::new(),
            conditioned_on: Vec::new(),
            after_plan: None,
        }
    }
}

/// The robot of plans and readings that name none.
pub const DEFAULT_ROBOT: &str = "default";

/// Which plans [`Store::plans`] lists: ids above `after_id` in id order, at most `limit`.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct PlanQuery {
    /// Only the plans active now.
    pub active_only: bool,
    /// Only this robot's plans.
    pub robot_id: Option<String>,
    /// Paging: plans with a larger id.
    pub after_id: i64,
    /// Paging: at most this many.
    pub limit: i64,
}

/// The plans a new plan for one robot must respect, read in one snapshot:
/// [`Store::plan_snapshot`]. The robot's own plans are not in it.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct PlanSnapshot {
    /// The field's latest plan id (0: none; any robot's), for [`PlanClaim::after_plan`].
    pub latest_plan: i64,
    /// The other robots' plans active now, in id order, with their observations.
    pub active: Vec<StoredPlan>,
    /// Each other robot's latest plan (whatever its status), by robot id, without
    /// observations: where each robot last stopped.
    pub latest_per_robot: Vec<StoredPlan>,
}

/// A saved plan (request and response JSON owned by the caller).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StoredPlan {
    /// The plan's id, assigned by the store, increasing in save order.
    pub id: i64,
    /// The field the plan is for.
    pub field_id: String,
    /// The field version the plan was computed against.
    pub version: i64,
    /// The plan request, JSON text owned by the caller.
    pub request_json: String,
    /// The plan the service answered, JSON text owned by the caller.
    pub response_json: String,
    /// RFC 3339 UTC timestamp of the save.
    pub created_at: String,
    /// The robot the plan is for.
    pub robot_id: String,
    /// Where the plan is in its lifecycle now.
    pub status: PlanStatus,
    /// RFC 3339 UTC time at which an active plan expires.
    pub expires_at: String,
    /// RFC 3339 UTC time the plan stopped being active (`None` while it is).
    pub finished_at: Option<String>,
    /// Ids of the other plans it was conditioned on.
    pub conditioned_on: Vec<i64>,
    /// Its observations in path order.
    pub observations: Vec<PlanObservationRow>,
}

impl StoredPlan {
    /// The observations not measured yet (all of them, once the plan is not active, are
    /// history: callers look at `status` first).
    pub fn pending(&self) -> impl Iterator<Item = &PlanObservationRow> {
        self.observations
            .iter()
            .filter(|o| o.measured_seq.is_none())
    }
}

pub(super) fn plan_not_found(field_id: &str, plan_id: i64) -> StoreError {
    StoreError::NotFound {
        entity: "plan",
        id: format!("{plan_id} of field {field_id}"),
    }
}

/// Longest accepted robot id of a plan, in characters.
pub const MAX_ROBOT_ID_LEN: usize = 128;

/// Refuse a claim the store cannot keep: a robot id that is not 1 to [`MAX_ROBOT_ID_LEN`]
/// characters without control characters, a time to live below one second.
pub(super) fn check_claim(claim: &PlanClaim) -> Result<(), StoreError> {
    if !is_label(&claim.robot_id) || claim.robot_id.chars().count() > MAX_ROBOT_ID_LEN {
        return Err(StoreError::Invalid(format!(
            "robot_id must be 1 to {MAX_ROBOT_ID_LEN} characters without control characters"
        )));
    }
    if claim.ttl_s < 1 {
        return Err(StoreError::Invalid(format!(
            "ttl_s must be at least 1, got {}",
            claim.ttl_s
        )));
    }
    Ok(())
}
