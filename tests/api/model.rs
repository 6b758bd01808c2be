//! The full loop (create, ingest, fit, plan, ingest the plan's readings, predict), plan limits
//! and errors, predictions surviving a restart, the map.

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::backend_tests;
use crate::helpers::{
    Api, Backend, COLUMNS, RANGES, TestApp, assert_problem, reading, test_field, truth,
    with_database,
};

backend_tests!(
    full_loop,
    unfitted_field_fits_then_plans,
    plan_limits_and_errors,
    predictions_survive_a_restart
);

/// (column, range) of a plot id "c{c}r{r}".
fn position(plot_id: &str) -> (usize, usize) {
    let (c, r) = plot_id[1..].split_once('r').unwrap();
    (c.parse().unwrap(), r.parse().unwrap())
}

/// The readings a plan asks for, with values from the truth.
fn readings_of(plan: &Value, tag: &str) -> Value {
    let observations = plan["observations"].as_array().unwrap();
    Value::Array(
        observations
            .iter()
            .enumerate()
            .map(|(i, o)| {
                let (c, r) = position(o["plot_id"].as_str().unwrap());
                reading(&format!("{tag}-{i}"), c, r, o["kind"].as_str().unwrap())
            })
            .collect(),
    )
}

async fn plan(api: &Api, id: &str, body: Value) -> Value {
    api.json_ok(api.post_json(&format!("/v1/fields/{id}/plan"), &body).await)
        .await
}

async fn full_loop(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&test_field(true)).await;
        let pilots = json!([
            reading("p1", 1, 2, "static"),
            reading("p2", 2, 5, "static"),
            reading("p3", 3, 3, "static")
        ]);
        assert_eq!(api.ingest(&id, pilots).await, (3, 0, 1));

        let first = plan(&api, &id, json!({"pose": {"cell": [0, 0], "heading": "S"}})).await;
        assert_eq!(first["version"], 1);
        let statics = first["static_plots"].as_array().unwrap();
        assert_eq!(statics.len(), 4, "default p is 4");
        for s in statics {
            assert!(
                !["c1r2", "c2r5", "c3r3", "c0r6", "c3r1"].contains(&s.as_str().unwrap()),
                "{s} already static or holdout"
            );
        }
        let path = first["path"].as_array().unwrap();
        assert_eq!(path[0], json!([0, 0]));
        assert_eq!(first["length"].as_u64().unwrap() as usize, path.len() - 1);
        assert!(first["length"].as_u64() <= first["budget"].as_u64());
        assert!(first["score"].as_f64().unwrap().is_finite());
        assert_eq!(first["complete"], true);
        assert!(first["plan_id"].as_i64().unwrap() > 0);
        let observed_static: Vec<&str> = first["observations"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|o| o["kind"] == "static")
            .map(|o| o["plot_id"].as_str().unwrap())
            .collect();
        let mut want: Vec<&str> = statics.iter().map(|s| s.as_str().unwrap()).collect();
        let mut got = observed_static.clone();
        want.sort_unstable();
        got.sort_unstable();
        assert_eq!(
            got, want,
            "each static plot is measured static once along the path"
        );

        let (accepted, _, version) = api.ingest(&id, readings_of(&first, "plan1")).await;
        assert_eq!(
            accepted as usize,
            first["observations"].as_array().unwrap().len()
        );
        assert_eq!(version, 2);
        let end = path.last().unwrap().clone();
        let second = plan(
            &api,
            &id,
            json!({"pose": {"cell": end, "heading": first["end_heading"]}, "p": 2, "slack": 2,
            "criterion": "mutual_information", "planner": "exact", "seed": 3}),
        )
        .await;
        assert_eq!(second["version"], 2);
        assert_eq!(second["static_plots"].as_array().unwrap().len(), 2);
        for s in second["static_plots"].as_array().unwrap() {
            assert!(
                !want.contains(&s.as_str().unwrap()),
                "plot {s} was measured static in the first batch"
            );
        }
        // The other acquisition: variance-reduction selection and path score.
        let third = plan(
            &api,
            &id,
            json!({"pose": {"cell": end, "heading": first["end_heading"]}, "p": 2, "slack": 2,
            "selection": "variance_reduction", "criterion": "variance_reduction"}),
        )
        .await;
        assert_eq!(third["static_plots"].as_array().unwrap().len(), 2);
        for s in third["static_plots"].as_array().unwrap() {
            assert!(
                !want.contains(&s.as_str().unwrap()),
                "{s} was measured static"
            );
        }
        assert!(third["score"].as_f64().unwrap() > 0.0);
        assert_eq!(
            third["complete"], false,
            "no proven optimum for variance reduction"
        );

        let all = api
            .json_ok(
                api.post_json(&format!("/v1/fields/{id}/predict"), &json!({}))
                    .await,
            )
            .await;
        assert_eq!(
            all["predictions"].as_array().unwrap().len(),
            COLUMNS * RANGES
        );
        assert_eq!(all["version"], 2);
        for p in all["predictions"].as_array().unwrap() {
            assert!(p["mean"].as_f64().unwrap().is_finite());
            assert!(p["variance"].as_f64().unwrap() >= 0.0);
        }
        // A plot measured static is predicted close to its reading, with small variance.
        let one = api
            .json_ok(
                api.post_json(
                    &format!("/v1/fields/{id}/predict"),
                    &json!({"plot_ids": ["c1r2"]}),
                )
                .await,
            )
            .await;
        let p = &one["predictions"][0];
        assert_eq!(p["plot_id"], "c1r2");
        assert!(
            (p["mean"].as_f64().unwrap() - truth(1, 2)).abs() < 1.0,
            "{p}"
        );
        assert!(p["variance"].as_f64().unwrap() < 0.5, "{p}");
        let holdout = api
            .json_ok(
                api.post_json(
                    &format!("/v1/fields/{id}/predict"),
                    &json!({"holdout": true, "truth": {"c0r6": truth(0, 6), "c3r1": truth(3, 1)}}),
                )
                .await,
            )
            .await;
        let ids: Vec<&str> = holdout["predictions"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["plot_id"].as_str().unwrap())
            .collect();
        assert_eq!(ids, vec!["c0r6", "c3r1"]);
        let mae = holdout["mae"].as_f64().unwrap();
        assert!(mae.is_finite() && mae < 3.0, "mae {mae}");
        // Without a body: all plots.
        let resp = api
            .client
            .post(api.url(&format!("/v1/fields/{id}/predict")))
            .send()
            .await
            .unwrap();
        assert_eq!(
            api.json_ok(resp).await["predictions"]
                .as_array()
                .unwrap()
                .len(),
            COLUMNS * RANGES
        );

        for layer in ["mean", "std", "samples"] {
            let resp = api
                .get(&format!("/v1/fields/{id}/map.svg?layer={layer}"))
                .await;
            assert_eq!(resp.status(), StatusCode::OK);
            assert_eq!(resp.headers()["content-type"], "image/svg+xml");
            let svg = resp.text().await.unwrap();
            assert!(
                svg.starts_with("<svg") && svg.contains("<polyline") && !svg.contains("NaN"),
                "{layer}"
            );
        }
        let resp = api
            .get(&format!("/v1/fields/{id}/map.svg?layer=height"))
            .await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/layer")).await;
        let field = api.field(&id).await;
        assert_eq!(field["plan_count"], 3);
        app.stop().await;
    })
    .await;
}

async fn unfitted_field_fits_then_plans(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&test_field(false)).await;
        let pose = json!({"pose": {"cell": [0, 0], "heading": "S"}});
        let resp = api.post_json(&format!("/v1/fields/{id}/plan"), &pose).await;
        let p = assert_problem(resp, StatusCode::CONFLICT, None).await;
        assert_eq!(p["type"], "urn:phenoplan:problem:not-fitted");
        let resp = api
            .post_json(&format!("/v1/fields/{id}/predict"), &json!({}))
            .await;
        assert_problem(resp, StatusCode::CONFLICT, None).await;
        let resp = api
            .post_json(&format!("/v1/fields/{id}/fit"), &json!({}))
            .await;
        let p = assert_problem(resp, StatusCode::CONFLICT, None).await;
        assert_eq!(p["type"], "urn:phenoplan:problem:cannot-fit");
        let mut survey = Vec::new();
        for c in 0..COLUMNS {
            for r in 1..=RANGES {
                if (c + r) % 2 == 0 {
                    survey.push(reading(&format!("s{c}-{r}"), c, r, "static"));
                }
            }
        }
        api.ingest(&id, Value::Array(survey)).await;
        let resp = api
            .post_json(
                &format!("/v1/fields/{id}/fit"),
                &json!({"restarts": 2, "fix_nugget": 0.001, "seed": 1}),
            )
            .await;
        let fit = api.json_ok(resp).await;
        assert!(fit["log_marginal_likelihood"].as_f64().unwrap().is_finite());
        assert_eq!(
            fit["hyperparameters"]["lengthscales"]
                .as_array()
                .unwrap()
                .len(),
            2
        );
        assert_eq!(fit["hyperparameters"]["nugget"], 0.001);
        assert_eq!(fit["version"], 2);
        let field = api.field(&id).await;
        assert_eq!(field["fitted"], true);
        assert_eq!(field["gp"], fit["hyperparameters"]);
        let planned = plan(&api, &id, pose.clone()).await;
        assert_eq!(planned["version"], 2);
        // A fit with no body at all also works.
        let resp = api
            .client
            .post(api.url(&format!("/v1/fields/{id}/fit")))
            .send()
            .await
            .unwrap();
        assert_eq!(api.json_ok(resp).await["version"], 3);
        let resp = api
            .post_json(&format!("/v1/fields/{id}/fit"), &json!({"restarts": 0}))
            .await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/restarts")).await;
        let resp = api
            .post_json(
                &format!("/v1/fields/{id}/fit"),
                &json!({"fix_nugget": -1.0}),
            )
            .await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/fix_nugget")).await;
        for rank in [0, 17] {
            let resp = api
                .post_json(&format!("/v1/fields/{id}/fit"), &json!({"rank": rank}))
                .await;
            assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/rank")).await;
        }
        app.stop().await;
    })
    .await;
}

async fn plan_limits_and_errors(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&test_field(true)).await;
        let path = format!("/v1/fields/{id}/plan");
        let with = |extra: Value| {
            let mut body = json!({"pose": {"cell": [0, 0], "heading": "S"}});
            for (k, v) in extra.as_object().unwrap() {
                body[k] = v.clone();
            }
            body
        };
        // 22 plots are eligible (24 minus 2 holdout).
        let resp = api.post_json(&path, &with(json!({"p": 23}))).await;
        let p = assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/p")).await;
        assert!(p["detail"].as_str().unwrap().contains("22"), "{p}");
        for (body, pointer) in [
            (json!({"p": 0}), "/p"),
            (json!({"slack": -1}), "/slack"),
            (json!({"slack": 31}), "/slack"),
            (json!({"max_candidates": 0}), "/max_candidates"),
            (json!({"time_limit_ms": 999_999_999u64}), "/time_limit_ms"),
            (json!({"strategy": "random"}), "/strategy"),
            (
                json!({"pose": {"cell": [2, 1], "heading": "S"}}),
                "/pose/cell",
            ),
            (
                json!({"pose": {"cell": [0, 0], "heading": "Up"}}),
                "/pose/heading",
            ),
        ] {
            let resp = api.post_json(&path, &with(body)).await;
            assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
        }
        let resp = api.post_json(&path, &json!({"p": 2})).await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("")).await;
        // The default limits admit slack 15, a million candidates and 10 s.
        let big = plan(
            &api,
            &id,
            with(
                json!({"p": 2, "slack": 15, "max_candidates": 1_000_000, "time_limit_ms": 10_000}),
            ),
        )
        .await;
        assert!(big["length"].as_u64() <= big["budget"].as_u64());
        for strategy in ["shortest", "equi_sample", "naive_static", "naive_mobile"] {
            let planned = plan(
                &api,
                &id,
                with(json!({"strategy": strategy, "p": 2, "seed": 5, "distance": 12})),
            )
            .await;
            assert!(
                planned["path"].as_array().unwrap().len() >= 2,
                "{strategy}: {planned}"
            );
        }
        // If-Match: only against the version the client has seen.
        let resp = api
            .post_json_if_match(&path, &with(json!({})), "\"7\"")
            .await;
        assert_problem(resp, StatusCode::PRECONDITION_FAILED, None).await;
        let resp = api.post_json_if_match(&path, &with(json!({})), "0").await;
        assert_eq!(resp.status(), StatusCode::OK);
        let resp = api
            .post_json("/v1/fields/nope/plan", &with(json!({})))
            .await;
        assert_problem(resp, StatusCode::NOT_FOUND, None).await;
        let resp = api
            .post_json(
                &format!("/v1/fields/{id}/predict"),
                &json!({"plot_ids": ["c0r1", "zz"]}),
            )
            .await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/plot_ids/1")).await;
        let resp = api
            .post_json(
                &format!("/v1/fields/{id}/predict"),
                &json!({"truth": {"zz": 1.0}}),
            )
            .await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/truth/zz")).await;
        app.stop().await;
    })
    .await;
}

async fn predictions_survive_a_restart(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&test_field(false)).await;
        let survey: Vec<Value> = (0..COLUMNS)
            .flat_map(|c| (1..=3).map(move |r| reading(&format!("s{c}{r}"), c, r, "static")))
            .collect();
        api.ingest(&id, Value::Array(survey)).await;
        api.json_ok(
            api.post_json(&format!("/v1/fields/{id}/fit"), &json!({"seed": 2}))
                .await,
        )
        .await;
        api.ingest(
            &id,
            json!([reading("m1", 0, 4, "mobile"), reading("m2", 0, 4, "mobile")]),
        )
        .await;
        let before = api
            .json_ok(
                api.post_json(&format!("/v1/fields/{id}/predict"), &json!({}))
                    .await,
            )
            .await;
        app.stop().await;
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let after = api
            .json_ok(
                api.post_json(&format!("/v1/fields/{id}/predict"), &json!({}))
                    .await,
            )
            .await;
        assert_eq!(after["version"], before["version"]);
        for (a, b) in after["predictions"]
            .as_array()
            .unwrap()
            .iter()
            .zip(before["predictions"].as_array().unwrap())
        {
            assert_eq!(a["plot_id"], b["plot_id"]);
            assert!((a["mean"].as_f64().unwrap() - b["mean"].as_f64().unwrap()).abs() < 1e-9);
            assert!(
                (a["variance"].as_f64().unwrap() - b["variance"].as_f64().unwrap()).abs() < 1e-9
            );
        }
        app.stop().await;
    })
    .await;
}
