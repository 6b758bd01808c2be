//! Large fields: a 100,000-plot field through the real server (create, ingest, fit, plan,
//! predict in pages, the map) on the Vecchia approximation `auto` chooses, the multitask model
//! on the approximation (and exact), the approximation setting and its errors, and predictions
//! in pages.

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::{
    Api, Backend, TestApp, assert_problem, plot_id, rows_ranges_field, test_field, test_gp, truth,
    with_database,
};

/// `count` static readings of the truth, every `every`-th plot of a `columns x ranges` field
/// (plot order: columns outer, ranges inner), ids `{tag}-{i}`.
fn spread_readings(columns: usize, ranges: usize, every: usize, tag: &str) -> Vec<Value> {
    (0..columns * ranges)
        .step_by(every)
        .map(|i| {
            let (c, r) = (i / ranges, i % ranges + 1);
            json!({"measurement_id": format!("{tag}-{i}"), "plot_id": plot_id(c, r),
                "kind": "static", "value": truth(c, r) + 0.1 * ((i % 7) as f64 - 3.0)})
        })
        .collect()
}

async fn predict(api: &Api, id: &str, body: Value) -> Value {
    api.json_ok(
        api.post_json(&format!("/v1/fields/{id}/predict"), &body)
            .await,
    )
    .await
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_100000_plot_field_end_to_end() {
    with_database(Backend::Sqlite, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (columns, ranges) = (250, 400);
        let mut body = rows_ranges_field("100k", columns, ranges, 10, |_, _| false);
        body["gp"] = json!({"outputscale": 4.0, "lengthscales": [8.0, 12.0], "nugget": 0.01});
        let (id, created) = api.create_field(&body).await;
        assert_eq!(created["plot_count"], 100_000);
        assert_eq!(created["approximation"], "vecchia");
        assert!(
            created["gp"].get("approximation").is_none(),
            "auto is not echoed"
        );
        // 10,000 readings, every 10th plot, in two batches of the largest size.
        let readings = spread_readings(columns, ranges, 10, "r");
        for batch in readings.chunks(5_000) {
            api.ingest(&id, Value::Array(batch.to_vec())).await;
        }
        let field = api
            .json_ok(api.get(&format!("/v1/fields/{id}")).await)
            .await;
        assert_eq!(field["approximation"], "vecchia");
        assert_eq!(field["measurement_count"], 10_000);
        // A short fit: more observations than an exact fit may take (5,000).
        let fit = api
            .json_ok(
                api.post_json(
                    &format!("/v1/fields/{id}/fit"),
                    &json!({"restarts": 1, "max_iterations": 8}),
                )
                .await,
            )
            .await;
        assert!(fit["log_marginal_likelihood"].as_f64().unwrap().is_finite());
        // A plan from the top-left alley: its static plots lie in the window near the robot.
        let plan = api
            .json_ok(
                api.post_json(
                    &format!("/v1/fields/{id}/plan"),
                    &json!({"pose": {"cell": [0, 0], "heading": "E"}, "p": 4, "slack": 5}),
                )
                .await,
            )
            .await;
        let statics = plan["static_plots"].as_array().unwrap();
        assert_eq!(statics.len(), 4);
        for s in statics {
            let pid = s.as_str().unwrap();
            let column: usize = pid[1..pid.find('r').unwrap()].parse().unwrap();
            let range: usize = pid[pid.find('r').unwrap() + 1..].parse().unwrap();
            // 1,000 plots nearest (0, 0): within a few dozen columns and ranges of the corner.
            assert!(column + range < 120, "{pid} is far from the robot");
        }
        assert!(plan["score"].as_f64().unwrap().is_finite());
        // Predict in pages: the default page is 20,000 of the 100,000 plots.
        let first = predict(&api, &id, json!({})).await;
        assert_eq!(first["predictions"].as_array().unwrap().len(), 20_000);
        assert_eq!(first["next"], "20000");
        let page = predict(&api, &id, json!({"limit": 500, "cursor": "99700"})).await;
        let rows = page["predictions"].as_array().unwrap();
        assert_eq!(rows.len(), 300);
        assert!(page["next"].is_null());
        assert_eq!(rows[299]["plot_id"], plot_id(columns - 1, ranges));
        for row in rows {
            let (m, v) = (
                row["mean"].as_f64().unwrap(),
                row["variance"].as_f64().unwrap(),
            );
            assert!(m.is_finite() && v.is_finite() && v >= 0.0, "{row}");
        }
        // The map of every plot stays a small picture.
        let map = api.get(&format!("/v1/fields/{id}/map.svg")).await;
        assert_eq!(map.status(), StatusCode::OK);
        let svg = map.text().await.unwrap();
        assert!(svg.len() < 4 << 20, "map.svg is {} bytes", svg.len());
        app.stop().await;
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn predictions_come_in_pages_with_a_cursor() {
    with_database(Backend::Sqlite, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&test_field(true)).await;
        api.ingest(
            &id,
            json!([{"measurement_id": "a", "plot_id": plot_id(1, 2), "kind": "static", "value": truth(1, 2)}]),
        )
        .await;
        let all = predict(&api, &id, json!({})).await;
        let every = all["predictions"].as_array().unwrap().clone();
        assert!(all["next"].is_null());
        // Pages of 5 put the same predictions back together, in order.
        let (mut joined, mut cursor) = (Vec::new(), None::<String>);
        let truth_body = json!({plot_id(1, 2): truth(1, 2)});
        loop {
            let mut body = json!({"limit": 5, "truth": truth_body});
            if let Some(c) = &cursor {
                body["cursor"] = json!(c);
            }
            let page = predict(&api, &id, body).await;
            // Truth is scored on the first page only.
            assert_eq!(page.get("mae").is_some(), cursor.is_none(), "{page}");
            joined.extend(page["predictions"].as_array().unwrap().iter().cloned());
            match page["next"].as_str() {
                Some(n) => cursor = Some(n.to_string()),
                None => break,
            }
        }
        assert_eq!(joined, every);
        // A cursor past the end is an empty last page; bad ones are 422s where they lie.
        let past = predict(&api, &id, json!({"cursor": "1000"})).await;
        assert!(past["predictions"].as_array().unwrap().is_empty() && past["next"].is_null());
        let path = format!("/v1/fields/{id}/predict");
        for (body, pointer) in [
            (json!({"limit": 0}), "/limit"),
            (json!({"limit": 100_001}), "/limit"),
            (json!({"cursor": "x1"}), "/cursor"),
        ] {
            let resp = api.post_json(&path, &body).await;
            assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
        }
        app.stop().await;
    })
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_approximation_is_set_per_field_and_reported() {
    with_database(Backend::Sqlite, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        // Small and auto: exact.
        let (small, created) = api.create_field(&test_field(true)).await;
        assert_eq!(created["approximation"], "exact");
        let got = api.json_ok(api.get(&format!("/v1/fields/{small}")).await).await;
        assert_eq!(got["approximation"], "exact");
        // Small but asked for: the Vecchia GP answers, and the setting is echoed.
        let mut body = test_field(false);
        let mut gp = test_gp(true);
        gp["approximation"] = json!("vecchia");
        body["gp"] = gp;
        let (id, created) = api.create_field(&body).await;
        assert_eq!(created["approximation"], "vecchia");
        assert_eq!(created["gp"]["approximation"], "vecchia");
        api.ingest(
            &id,
            json!([{"measurement_id": "a", "plot_id": plot_id(1, 2), "kind": "static", "value": truth(1, 2)},
                   {"measurement_id": "b", "plot_id": plot_id(2, 4), "kind": "static", "value": truth(2, 4)},
                   {"measurement_id": "c", "plot_id": plot_id(0, 3), "kind": "mobile", "value": truth(0, 3)}]),
        )
        .await;
        let fit = api
            .json_ok(api.post_json(&format!("/v1/fields/{id}/fit"), &json!({"restarts": 1})).await)
            .await;
        assert_eq!(fit["hyperparameters"]["approximation"], "vecchia");
        let pred = predict(&api, &id, json!({})).await;
        assert_eq!(pred["predictions"].as_array().unwrap().len(), 24);
        let plan = api
            .json_ok(
                api.post_json(
                    &format!("/v1/fields/{id}/plan"),
                    &json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 2, "slack": 2}),
                )
                .await,
            )
            .await;
        assert_eq!(plan["static_plots"].as_array().unwrap().len(), 2);
        // A window of its own: on an approximated field at most the default window.
        let windowed = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 2, "window": 5000});
        let plan = api
            .json_ok(api.post_json(&format!("/v1/fields/{id}/plan"), &windowed).await)
            .await;
        assert_eq!(plan["static_plots"].as_array().unwrap().len(), 2);
        for bad in [json!(0), json!(100_001), json!(-1), json!("near")] {
            let body = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 2, "window": bad});
            let resp = api.post_json(&format!("/v1/fields/{id}/plan"), &body).await;
            assert_eq!(resp.status(), StatusCode::UNPROCESSABLE_ENTITY, "window {bad}");
        }
        let body = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 2, "window": 0});
        let resp = api.post_json(&format!("/v1/fields/{id}/plan"), &body).await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/window")).await;
        // The multitask model takes the approximation too; the setting is the field's, not a
        // trait's.
        let mut body = test_field(false);
        body["traits"] = json!([{"name": "a"}, {"name": "b"}]);
        let mut gp = test_gp(true);
        gp["model"] = json!("multitask");
        gp["approximation"] = json!("vecchia");
        body["gp"] = gp;
        let (_, created) = api.create_field(&body).await;
        assert_eq!(created["approximation"], "vecchia");
        let mut gp = test_gp(true);
        let mut own = test_gp(true);
        own["approximation"] = json!("exact");
        gp["traits"] = json!({"b": own});
        body["gp"] = gp;
        let resp = api.post_json("/v1/fields", &body).await;
        assert_problem(
            resp,
            StatusCode::UNPROCESSABLE_ENTITY,
            Some("/gp/traits/b/approximation"),
        )
        .await;
        let mut body = test_field(false);
        let mut gp = test_gp(true);
        gp["approximation"] = json!("nearest");
        body["gp"] = gp;
        let resp = api.post_json("/v1/fields", &body).await;
        assert_eq!(resp.status(), StatusCode::UNPROCESSABLE_ENTITY);
        app.stop().await;
    })
    .await;
}

/// A two-trait multitask field of `columns x ranges` plots under `approximation`, its readings:
/// trait a at every plot, trait b (a scaled copy plus a little of its own) at every third.
async fn multitask_field(api: &Api, columns: usize, ranges: usize, approximation: &str) -> String {
    let mut body = rows_ranges_field("multitask", columns, ranges, 10, |_, _| false);
    body["traits"] = json!([{"name": "a"}, {"name": "b"}]);
    body["gp"] = json!({"outputscale": 4.0, "lengthscales": [3.0, 4.0], "nugget": 0.01,
        "model": "multitask", "coregionalization": [[1.0, 0.7], [0.7, 1.0]],
        "approximation": approximation});
    let (id, created) = api.create_field(&body).await;
    assert_eq!(created["approximation"], approximation);
    let mut readings = Vec::new();
    for i in 0..columns * ranges {
        let (c, r) = (i / ranges, i % ranges + 1);
        let noise = 0.1 * ((i % 7) as f64 - 3.0);
        readings.push(
            json!({"measurement_id": format!("a-{i}"), "plot_id": plot_id(c, r),
            "kind": "static", "value": truth(c, r) + noise, "trait": "a"}),
        );
        if i % 3 == 0 {
            readings.push(json!({"measurement_id": format!("b-{i}"), "plot_id": plot_id(c, r),
                "kind": "static", "value": 0.5 * truth(c, r) + 0.2 * (r as f64).sin(), "trait": "b"}));
        }
    }
    for batch in readings.chunks(5_000) {
        api.ingest(&id, Value::Array(batch.to_vec())).await;
    }
    id
}

/// Fit (multitask, rank 1, short), plan and a predicted page of trait b on field `id` of `plots`
/// plots; returns the page's predictions.
async fn fit_plan_predict(api: &Api, id: &str, plots: usize) -> Vec<Value> {
    let fit = api
        .json_ok(
            api.post_json(
                &format!("/v1/fields/{id}/fit"),
                &json!({"model": "multitask", "rank": 1, "restarts": 1, "max_iterations": 3}),
            )
            .await,
        )
        .await;
    assert!(fit["log_marginal_likelihood"].as_f64().unwrap().is_finite());
    let b = fit["hyperparameters"]["coregionalization"]
        .as_array()
        .unwrap();
    assert_eq!(b[0][1], b[1][0], "B is symmetric");
    let plan = api
        .json_ok(
            api.post_json(
                &format!("/v1/fields/{id}/plan"),
                &json!({"pose": {"cell": [0, 0], "heading": "E"}, "p": 2, "slack": 3}),
            )
            .await,
        )
        .await;
    assert_eq!(plan["static_plots"].as_array().unwrap().len(), 2);
    assert!(plan["score"].as_f64().unwrap().is_finite());
    let page = predict(api, id, json!({"limit": 400, "traits": ["b"]})).await;
    let rows = page["predictions"].as_array().unwrap().clone();
    assert_eq!(rows.len(), plots.min(400));
    for row in &rows {
        let (m, v) = (
            row["mean"].as_f64().unwrap(),
            row["variance"].as_f64().unwrap(),
        );
        assert!(m.is_finite() && v.is_finite() && v >= 0.0, "{row}");
        assert_eq!(row["trait"], "b");
    }
    rows
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_multitask_field_on_the_approximation_fits_plans_and_predicts() {
    with_database(Backend::Sqlite, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        // 720 plots: 960 observations of the two traits (a debug build's budget).
        let id = multitask_field(&api, 24, 30, "vecchia").await;
        let field = api
            .json_ok(api.get(&format!("/v1/fields/{id}")).await)
            .await;
        assert_eq!(field["approximation"], "vecchia");
        let rows = fit_plan_predict(&api, &id, 720).await;
        let fitted = api
            .json_ok(api.get(&format!("/v1/fields/{id}")).await)
            .await;
        assert_eq!(fitted["gp"]["approximation"], "vecchia");
        assert_eq!(fitted["gp"]["model"], "multitask");
        assert_eq!(fitted["approximation"], "vecchia");
        // trait b where only a was read follows a (the fit's B correlates them): its means
        // spread with the truth's
        let spread = |rows: &[Value]| {
            let m: Vec<f64> = rows.iter().map(|r| r["mean"].as_f64().unwrap()).collect();
            m.iter().cloned().fold(f64::MIN, f64::max) - m.iter().cloned().fold(f64::MAX, f64::min)
        };
        assert!(spread(&rows) > 1.0, "trait b's means are flat");
        // The same model exact on a small field still works as before.
        let small = multitask_field(&api, 6, 8, "exact").await;
        fit_plan_predict(&api, &small, 48).await;
        let field = api
            .json_ok(api.get(&format!("/v1/fields/{small}")).await)
            .await;
        assert_eq!(field["approximation"], "exact");
        app.stop().await;
    })
    .await;
}
