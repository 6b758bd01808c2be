//! The contract's HTTP behaviour: field, fit, plan and predict responses carry the version as a
//! strong `ETag`; `If-Match` takes it back (quoted, bare or `*`); the optional fit and predict
//! bodies may be absent or empty, but what is sent is an object (not `null`, not an array);
//! members documented as always sent are sent.

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::backend_tests;
use crate::helpers::*;

backend_tests!(
    etags_name_the_version_and_if_match_takes_them_back,
    optional_bodies_may_be_absent_or_empty_but_not_null
);

fn etag(resp: &reqwest::Response) -> String {
    resp.headers()
        .get("etag")
        .expect("an ETag header")
        .to_str()
        .expect("an ASCII ETag")
        .to_string()
}

async fn etags_name_the_version_and_if_match_takes_them_back(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let resp = api.post_json("/v1/fields", &test_field(true)).await;
        assert_eq!(resp.status(), StatusCode::CREATED);
        assert_eq!(etag(&resp), "\"0\"");
        let id = resp.json::<Value>().await.unwrap()["id"]
            .as_str()
            .unwrap()
            .to_string();
        let batch = json!([reading("r1", 0, 1, "static"), reading("r2", 1, 2, "static")]);
        api.ingest(&id, batch).await;
        let resp = api.get(&format!("/v1/fields/{id}")).await;
        assert_eq!(resp.status(), StatusCode::OK);
        let tag = etag(&resp);
        assert_eq!(tag, "\"1\"");
        let body: Value = resp.json().await.unwrap();
        assert!(body.get("gp").is_some(), "gp is always sent: {body}");

        let plan_path = format!("/v1/fields/{id}/plan");
        let pose = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 2});
        for if_match in [tag.as_str(), "1", "W/\"1\"", "*"] {
            let resp = api.post_json_if_match(&plan_path, &pose, if_match).await;
            assert_eq!(resp.status(), StatusCode::OK, "If-Match: {if_match}");
            assert_eq!(etag(&resp), tag);
        }
        let resp = api.post_json_if_match(&plan_path, &pose, "\"0\"").await;
        assert_problem(resp, StatusCode::PRECONDITION_FAILED, None).await;
        let resp = api.post_json_if_match(&plan_path, &pose, "\"v1\"").await;
        let p = assert_problem(resp, StatusCode::BAD_REQUEST, None).await;
        assert_eq!(p["type"], "urn:phenoplan:problem:bad-if-match");

        let predict_path = format!("/v1/fields/{id}/predict");
        let resp = api
            .post_json_if_match(&predict_path, &json!({}), &tag)
            .await;
        assert_eq!(resp.status(), StatusCode::OK);
        assert_eq!(etag(&resp), tag);
        let body: Value = resp.json().await.unwrap();
        assert!(body.get("mae").is_none(), "no truth, no mae: {body}");
        let resp = api
            .post_json_if_match(&predict_path, &json!({}), "\"7\"")
            .await;
        assert_problem(resp, StatusCode::PRECONDITION_FAILED, None).await;

        let resp = api
            .post_json(&format!("/v1/fields/{id}/fit"), &json!({"restarts": 1}))
            .await;
        assert_eq!(resp.status(), StatusCode::OK);
        assert_eq!(etag(&resp), "\"2\"");
        app.stop().await;
    })
    .await;
}

async fn optional_bodies_may_be_absent_or_empty_but_not_null(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&test_field(true)).await;
        api.ingest(
            &id,
            json!([
                reading("r1", 0, 1, "static"),
                reading("r2", 1, 2, "static"),
                reading("r3", 2, 3, "mobile")
            ]),
        )
        .await;
        for op in ["predict", "fit"] {
            let url = api.url(&format!("/v1/fields/{id}/{op}"));
            let absent = api.client.post(&url).send().await.unwrap();
            assert_eq!(absent.status(), StatusCode::OK, "{op} without a body");
            let empty = api
                .client
                .post(&url)
                .header("content-type", "application/json")
                .body("")
                .send()
                .await
                .unwrap();
            assert_eq!(empty.status(), StatusCode::OK, "{op} with an empty body");
            let body: Value = empty.json().await.unwrap();
            if op == "predict" {
                let n = body["predictions"].as_array().unwrap().len();
                assert_eq!(n, COLUMNS * RANGES, "no body predicts every plot");
            } else {
                let lml = body["log_marginal_likelihood"].as_f64().unwrap();
                assert!(lml.is_finite(), "{body}");
            }
            for not_an_object in ["null", "[]", "[1]", "3"] {
                let resp = api
                    .client
                    .post(&url)
                    .header("content-type", "application/json")
                    .body(not_an_object)
                    .send()
                    .await
                    .unwrap();
                let p = assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("")).await;
                assert!(p["detail"].as_str().unwrap().contains("object"), "{p}");
            }
        }
        // Integers may carry a zero fraction (JSON Schema's `integer`); seeds stay in int64.
        let fit = format!("/v1/fields/{id}/fit");
        let resp = api.post_json(&fit, &json!({"restarts": 1.0})).await;
        assert_eq!(resp.status(), StatusCode::OK);
        let resp = api
            .post_json(&fit, &json!({"seed": 9_223_372_036_854_775_808_u64}))
            .await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/seed")).await;
        let page = api
            .json_ok(api.get(&format!("/v1/fields/{id}/measurements")).await)
            .await;
        assert!(page.get("next").is_some_and(Value::is_null), "{page}");
        let first = &page["measurements"][0];
        for member in ["std", "robot_id", "measured_at"] {
            assert!(
                first.get(member).is_some(),
                "{member} is always sent: {first}"
            );
        }
        app.stop().await;
    })
    .await;
}
