//! Field CRUD: create (201 + Location), read, list, delete.

use reqwest::StatusCode;
use serde_json::json;

use crate::backend_tests;
use crate::helpers::{
    Backend, COLUMNS, RANGES, TestApp, assert_problem, test_field, with_database,
};

backend_tests!(
    create_read_list_delete,
    field_without_gp_says_it_is_not_fitted
);

async fn create_read_list_delete(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, created) = api.create_field(&test_field(true)).await;
        assert_eq!(created["version"], 0);
        assert_eq!(created["plot_count"], (COLUMNS * RANGES) as u64);
        assert_eq!(created["holdout_count"], 2);
        assert_eq!(created["fitted"], true);
        // 6 ranges, alley every 3: H = 6 + 2 + 1 = 9, W = 2 * 4 - 1 = 7.
        assert_eq!(created["grid"], json!({"height": 9, "width": 7}));
        // Range 1 of column 0 lies below the first alley; range 4 below the second.
        let plots = created["plots"].as_array().unwrap();
        assert_eq!(plots[0]["id"], "c0r1");
        assert_eq!(plots[0]["cell"], json!([1, 0]));
        assert_eq!(plots[3]["cell"], json!([5, 0]));
        assert_eq!(plots[RANGES]["cell"], json!([1, 2]));

        let got = api.field(&id).await;
        assert_eq!(got, created);

        let (id2, _) = api.create_field(&test_field(false)).await;
        let list = api.json_ok(api.get("/v1/fields").await).await;
        let ids: Vec<&str> = list["fields"]
            .as_array()
            .unwrap()
            .iter()
            .map(|f| f["id"].as_str().unwrap())
            .collect();
        assert_eq!(ids, vec![id.as_str(), id2.as_str()]);
        assert_eq!(list["fields"][1]["fitted"], false);

        let resp = api.delete(&format!("/v1/fields/{id}")).await;
        assert_eq!(resp.status(), StatusCode::NO_CONTENT);
        assert_problem(
            api.get(&format!("/v1/fields/{id}")).await,
            StatusCode::NOT_FOUND,
            None,
        )
        .await;
        assert_problem(
            api.delete(&format!("/v1/fields/{id}")).await,
            StatusCode::NOT_FOUND,
            None,
        )
        .await;
        let list = api.json_ok(api.get("/v1/fields").await).await;
        assert_eq!(list["fields"].as_array().unwrap().len(), 1);
        app.stop().await;
    })
    .await;
}

async fn field_without_gp_says_it_is_not_fitted(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, created) = api.create_field(&test_field(false)).await;
        assert_eq!(created["fitted"], false);
        assert!(created["gp"].is_null());
        let got = api.field(&id).await;
        assert_eq!(got["fitted"], false);
        app.stop().await;
    })
    .await;
}
