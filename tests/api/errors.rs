//! Every client error is application/problem+json with the right status and, for validation,
//! a JSON pointer to the bad member; nothing is half-stored.

use phenoplan::http::Limits;
use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::backend_tests;
use crate::helpers::{Backend, TestApp, assert_problem, reading, test_field, with_database};

backend_tests!(reading_errors, field_errors, transport_errors);

/// A change to the valid test field that makes it invalid.
type Edit = Box<dyn Fn(&mut Value) + Send + Sync>;

async fn reading_errors(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&test_field(true)).await;
        let path = format!("/v1/fields/{id}/measurements");
        let post = |m: Value| {
            let api = api.clone();
            let id = id.clone();
            async move {
                api.post_measurements(&id, json!([reading("a", 0, 1, "static"), m]))
                    .await
            }
        };
        let mut m = reading("b", 0, 2, "static");
        m["plot_id"] = json!("no-such-plot");
        assert_problem(
            post(m).await,
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("/measurements/1/plot_id"),
        )
        .await;
        for std in [json!(0.0), json!(-1.0)] {
            let mut m = reading("b", 0, 2, "static");
            m["std"] = std;
            assert_problem(
                post(m).await,
                StatusCode::UNPROCESSABLE_ENTITY,
                Some("/measurements/1/std"),
            )
            .await;
        }
        let mut m = reading("b", 0, 2, "static");
        m["value"] = json!(1e13);
        assert_problem(
            post(m).await,
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("/measurements/1/value"),
        )
        .await;
        let mut m = reading("b", 0, 2, "static");
        m["stdev"] = json!(1.0);
        assert_problem(
            post(m).await,
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("/measurements/1/stdev"),
        )
        .await;
        let mut m = reading("b", 0, 2, "static");
        m["kind"] = json!("drone");
        assert_problem(
            post(m).await,
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("/measurements/1/kind"),
        )
        .await;
        // JSON cannot carry NaN or infinity: 1e400 overflows f64 and NaN is not JSON at all.
        let overflow = r#"{"measurements":[{"plot_id":"c0r1","kind":"static","value":1e400}]}"#;
        let resp = api.post_raw(&path, "application/json", overflow).await;
        assert_problem(
            resp,
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("/measurements/0/value"),
        )
        .await;
        let nan = r#"{"measurements":[{"plot_id":"c0r1","kind":"static","value":NaN}]}"#;
        assert_problem(
            api.post_raw(&path, "application/json", nan).await,
            StatusCode::BAD_REQUEST,
            None,
        )
        .await;
        let resp = api
            .post_measurements("no-such-field", json!([reading("a", 0, 1, "static")]))
            .await;
        assert_problem(resp, StatusCode::NOT_FOUND, None).await;
        assert!(
            api.all_measurements(&id, 10).await.is_empty(),
            "nothing stored by failed batches"
        );
        let resp = api.get(&format!("{path}?limit=0")).await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/limit")).await;
        let resp = api.get(&format!("{path}?cursor=abc")).await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/cursor")).await;
        let resp = api.get(&format!("{path}?limit=-3")).await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/limit")).await;
        app.stop().await;
    })
    .await;
}

async fn field_errors(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let cases: Vec<(Edit, &str)> = vec![
            (
                Box::new(|f| f["plots"][1]["features"] = json!([1.0])),
                "/plots/1/features",
            ),
            (
                Box::new(|f| f["plots"][2]["id"] = json!("c0r1")),
                "/plots/2/id",
            ),
            (
                Box::new(|f| f["plots"][0]["position"]["range"] = json!(99)),
                "/plots/0/position",
            ),
            // Grid column 1 is a blocked crop row outside the alleys.
            (
                Box::new(|f| {
                    f["plots"][0] = json!({"id": "x", "cell": [2, 1], "features": [0.0, 0.0]})
                }),
                "/plots/0/cell",
            ),
            (
                Box::new(|f| {
                    f["plots"][0] = json!({"id": "x", "cell": [50, 0], "features": [0.0, 0.0]})
                }),
                "/plots/0/cell",
            ),
            (
                Box::new(|f| f["plots"][1]["cell"] = json!([1, 0])),
                "/plots/1",
            ),
            (
                Box::new(|f| f["noise"]["mobile_std"] = json!(0.0)),
                "/noise/mobile_std",
            ),
            (
                Box::new(|f| f["gp"]["lengthscales"] = json!([1.0])),
                "/gp/lengthscales",
            ),
            (
                Box::new(|f| f["gp"]["outputscale"] = json!(-1.0)),
                "/gp/outputscale",
            ),
            (Box::new(|f| f["gp"]["mean"] = json!("median")), "/gp/mean"),
            (
                Box::new(|f| f["layout"] = json!({"grid": ["..", "#"]})),
                "/layout",
            ),
            (Box::new(|f| f["features"] = json!([])), "/features"),
            (Box::new(|f| f["plots"] = json!([])), "/plots"),
            (Box::new(|f| f["name"] = json!(" ")), "/name"),
            (
                Box::new(|f| f["plots"][2]["holdot"] = json!(true)),
                "/plots/2/holdot",
            ),
        ];
        for (edit, pointer) in cases {
            let mut field = test_field(true);
            edit(&mut field);
            let resp = api.post_json("/v1/fields", &field).await;
            assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
        }
        let mut field = test_field(true);
        field["plots"][3] = json!({"id": "dup-cell", "cell": [1, 0], "features": [0.0, 0.0]});
        let resp = api.post_json("/v1/fields", &field).await;
        let p = assert_problem(
            resp,
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("/plots/3/cell"),
        )
        .await;
        assert!(p["detail"].as_str().unwrap().contains("share"), "{p}");
        let list = api.json_ok(api.get("/v1/fields").await).await;
        assert!(
            list["fields"].as_array().unwrap().is_empty(),
            "no field stored by a failed create"
        );
        app.stop().await;
    })
    .await;
}

async fn transport_errors(backend: Backend) {
    with_database(backend, |db| async move {
        let limits = Limits { max_body_bytes: 4096, max_batch: 3, ..Limits::default() };
        let app = TestApp::spawn_with(&db, limits, None).await;
        let api = app.api();
        let small = json!({"name": "g", "layout": {"grid": ["...", "..."]}, "features": ["x"],
            "plots": [{"id": "a", "cell": [0, 0], "features": [0.0]}], "noise": {"static_std": 1.0, "mobile_std": 2.0}});
        let (id, _) = api.create_field(&small).await;
        let path = format!("/v1/fields/{id}/measurements");
        let big = "x".repeat(10_000);
        let resp = api.post_raw(&path, "application/json", format!("{{\"measurements\":[],\"pad\":\"{big}\"}}")).await;
        assert_problem(resp, StatusCode::PAYLOAD_TOO_LARGE, None).await;
        let resp = api.post_raw(&path, "application/json", "{\"measurements\": [").await;
        assert_problem(resp, StatusCode::BAD_REQUEST, None).await;
        let resp = api.post_raw(&path, "text/plain", "{\"measurements\": []}").await;
        assert_problem(resp, StatusCode::UNSUPPORTED_MEDIA_TYPE, None).await;
        let four = json!([
            {"plot_id": "a", "kind": "static", "value": 1.0}, {"plot_id": "a", "kind": "static", "value": 1.0},
            {"plot_id": "a", "kind": "static", "value": 1.0}, {"plot_id": "a", "kind": "static", "value": 1.0}]);
        assert_problem(api.post_measurements(&id, four).await, StatusCode::UNPROCESSABLE_ENTITY, Some("/measurements")).await;
        assert_problem(api.get("/v1/nothing-here").await, StatusCode::NOT_FOUND, None).await;
        let resp = api.client.put(api.url("/v1/fields")).send().await.unwrap();
        assert!(resp.headers().contains_key("allow"));
        assert_problem(resp, StatusCode::METHOD_NOT_ALLOWED, None).await;
        assert!(api.all_measurements(&id, 10).await.is_empty());
        app.stop().await;
    })
    .await;
}
