//! Ingest and paging: atomic batches, idempotent retries, storage order, cursors.

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::backend_tests;
use crate::helpers::{Backend, TestApp, assert_problem, reading, test_field, with_database};

backend_tests!(
    ingest_is_idempotent_and_paged_in_storage_order,
    a_bad_reading_stores_nothing
);

async fn ingest_is_idempotent_and_paged_in_storage_order(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&test_field(true)).await;
        let batch = json!([reading("m1", 0, 1, "static"), reading("m2", 1, 2, "mobile"), reading("m3", 2, 3, "mobile")]);
        assert_eq!(api.ingest(&id, batch.clone()).await, (3, 0, 1));
        // A retry of the same batch stores nothing and keeps the version.
        assert_eq!(api.ingest(&id, batch).await, (0, 3, 1));
        // Partly new: only the new reading counts; an in-batch repeat is a duplicate.
        let batch = json!([reading("m3", 2, 3, "mobile"), reading("m4", 3, 4, "static"), reading("m4", 3, 4, "static")]);
        assert_eq!(api.ingest(&id, batch).await, (1, 2, 2));
        // Readings without an id get one from the server.
        let anonymous = json!([{"plot_id": "c1r1", "kind": "mobile", "value": 9.5, "std": 3.0, "robot_id": "r2",
            "measured_at": "2026-06-01T10:00:00Z"}]);
        assert_eq!(api.ingest(&id, anonymous).await, (1, 0, 3));

        let all = api.all_measurements(&id, 2).await;
        let ids: Vec<&str> = all.iter().map(|m| m["measurement_id"].as_str().unwrap()).collect();
        assert_eq!(&ids[..4], &["m1", "m2", "m3", "m4"]);
        assert_eq!(all.len(), 5);
        assert!(!ids[4].is_empty());
        let seqs: Vec<i64> = all.iter().map(|m| m["seq"].as_i64().unwrap()).collect();
        assert!(seqs.windows(2).all(|w| w[0] < w[1]), "storage order {seqs:?}");
        assert_eq!(all[4]["std"], 3.0);
        assert_eq!(all[4]["robot_id"], "r2");
        assert_eq!(all[4]["kind"], "mobile");
        assert_eq!(all[0]["kind"], "static");
        let page: Value = api.json_ok(api.get(&format!("/v1/fields/{id}/measurements")).await).await;
        assert_eq!(page["measurements"].as_array().unwrap().len(), 5);
        assert!(page["next"].is_null());

        let field = api.field(&id).await;
        assert_eq!(field["version"], 3);
        assert_eq!(field["measurement_count"], 5);
        app.stop().await;
    })
    .await;
}

async fn a_bad_reading_stores_nothing(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&test_field(true)).await;
        let mut batch: Vec<Value> = (0..5)
            .map(|i| reading(&format!("ok{i}"), 0, i + 1, "static"))
            .collect();
        batch[3]["value"] = json!("NaN");
        let resp = api
            .post_measurements(&id, Value::Array(batch.clone()))
            .await;
        assert_problem(
            resp,
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("/measurements/3/value"),
        )
        .await;
        batch[3] = reading("ok3", 0, 4, "static");
        batch[4]["plot_id"] = json!("nope");
        let resp = api.post_measurements(&id, Value::Array(batch)).await;
        let problem = assert_problem(
            resp,
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("/measurements/4/plot_id"),
        )
        .await;
        assert!(problem["detail"].as_str().unwrap().contains("nope"));
        assert!(api.all_measurements(&id, 100).await.is_empty());
        let field = api.field(&id).await;
        assert_eq!(field["version"], 0);
        app.stop().await;
    })
    .await;
}
