//! Health, readiness, metrics, request ids, docs, and bearer authentication.

use phenoplan::http::Limits;
use reqwest::StatusCode;
use serde_json::Value;

use crate::backend_tests;
use crate::helpers::{Backend, TestApp, assert_problem, reading, test_field, with_database};

backend_tests!(health_ready_metrics_and_request_ids, auth_on_and_off);

async fn health_ready_metrics_and_request_ids(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let resp = api.get("/healthz").await;
        assert!(resp.headers().contains_key("x-request-id"));
        assert_eq!(api.json_ok(resp).await["status"], "ok");
        let ready = api.json_ok(api.get("/readyz").await).await;
        assert_eq!(ready["store"], if backend == Backend::Sqlite { "sqlite" } else { "postgres" });
        // A client's request id is echoed back.
        let resp = api.client.get(api.url("/healthz")).header("x-request-id", "robot-7-42").send().await.unwrap();
        assert_eq!(resp.headers()["x-request-id"], "robot-7-42");
        // Errors carry one too.
        let resp = api.get("/v1/fields/missing").await;
        assert!(resp.headers().contains_key("x-request-id"));

        let (id, _) = api.create_field(&test_field(true)).await;
        api.ingest(&id, serde_json::json!([reading("a", 0, 1, "static"), reading("b", 0, 2, "mobile")])).await;
        api.ingest(&id, serde_json::json!([reading("a", 0, 1, "static")])).await;
        let text = api.get("/metrics").await.text().await.unwrap();
        assert!(text.contains("phenoplan_http_requests_total{route=\"/v1/fields/{id}/measurements\",method=\"POST\",status=\"200\"} 2"), "{text}");
        assert!(text.contains("phenoplan_http_requests_total{route=\"/v1/fields/{id}\",method=\"GET\",status=\"404\"} 1"), "{text}");
        assert!(text.contains("phenoplan_readings_accepted_total 2"), "{text}");
        assert!(text.contains("phenoplan_readings_duplicate_total 1"), "{text}");
        assert!(text.contains("phenoplan_fields 1"), "{text}");
        assert!(text.contains("phenoplan_http_request_duration_seconds_bucket"), "{text}");

        let spec: Value = api.json_ok(api.get("/openapi.json").await).await;
        assert_eq!(spec["openapi"], "3.1.0");
        let docs = api.get("/docs/").await;
        assert_eq!(docs.status(), StatusCode::OK);
        assert!(docs.text().await.unwrap().to_lowercase().contains("swagger"));
        app.stop().await;
    })
    .await;
}

async fn auth_on_and_off(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn_with(&db, Limits::default(), Some("s3cret-token")).await;
        let mut api = app.api();
        let (id, _) = api.create_field(&test_field(true)).await;
        let anonymous = reqwest::Client::new();
        let resp = anonymous.get(api.url("/v1/fields")).send().await.unwrap();
        assert!(
            resp.headers()["www-authenticate"]
                .to_str()
                .unwrap()
                .starts_with("Bearer")
        );
        assert_problem(resp, StatusCode::UNAUTHORIZED, None).await;
        let resp = anonymous
            .get(api.url("/v1/fields"))
            .bearer_auth("wrong")
            .send()
            .await
            .unwrap();
        assert_problem(resp, StatusCode::UNAUTHORIZED, None).await;
        let resp = anonymous
            .post(api.url(&format!("/v1/fields/{id}/measurements")))
            .bearer_auth("s3cret-tokenX")
            .json(&serde_json::json!({"measurements": []}))
            .send()
            .await
            .unwrap();
        assert_problem(resp, StatusCode::UNAUTHORIZED, None).await;
        // Operational routes stay open.
        assert_eq!(
            anonymous
                .get(api.url("/healthz"))
                .send()
                .await
                .unwrap()
                .status(),
            StatusCode::OK
        );
        assert_eq!(
            anonymous
                .get(api.url("/metrics"))
                .send()
                .await
                .unwrap()
                .status(),
            StatusCode::OK
        );
        assert_eq!(api.get("/v1/fields").await.status(), StatusCode::OK);
        api.token = None;
        assert_eq!(
            api.get("/v1/fields").await.status(),
            StatusCode::UNAUTHORIZED
        );
        app.stop().await;

        // Auth off: the same store, no token needed.
        let app = TestApp::spawn(&db).await;
        let list = app.api().json_ok(app.api().get("/v1/fields").await).await;
        assert_eq!(list["fields"][0]["id"], id.as_str());
        app.stop().await;
    })
    .await;
}
