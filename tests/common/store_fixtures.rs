//! Small builders shared by the store-level test binaries (include with
//! `#[path = "common/store_fixtures.rs"] mod fixtures;`).
#![allow(dead_code)]

use std::sync::Arc;

use phenoplan::store::{NewField, NewMeasurement, NewPlan, Store, open};

pub fn new_field(id: Option<&str>, name: &str) -> NewField {
    NewField {
        id: id.map(str::to_owned),
        name: name.to_owned(),
        config_json: format!(r#"{{"name":"{name}","plots":[{{"id":"p1"}}],"ü":"✓"}}"#),
        config_format: 2,
        hyperparameters_json: None,
        plot_count: 3,
    }
}

pub fn reading(id: &str, plot: &str, kind: &str, value: f64) -> NewMeasurement {
    NewMeasurement {
        measurement_id: id.to_owned(),
        plot_id: plot.to_owned(),
        kind: kind.parse().expect("static or mobile"),
        value,
        std: None,
        robot_id: None,
        measured_at: None,
        plan_id: None,
        trait_name: "value".into(),
    }
}

pub fn plan(version: i64, request_json: &str, response_json: &str) -> NewPlan {
    NewPlan {
        version,
        request_json: request_json.to_owned(),
        response_json: response_json.to_owned(),
    }
}

pub async fn connect(url: &str) -> Arc<dyn Store> {
    open(url)
        .await
        .unwrap_or_else(|e| panic!("open {url}: {e}"))
}
