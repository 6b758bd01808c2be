//! Bounded work (issue 12, part A), through the real binary: every input that sizes work or
//! memory is refused with 422 and a pointer before anything is allocated, the process survives
//! (a /healthz afterwards), refusals that would need many GB are shown with a small server
//! limit, and one deadline per request stops the work and releases the field.

use std::time::{Duration, Instant};

use reqwest::{Response, StatusCode};
use serde_json::{Value, json};

use crate::backend_tests;
use crate::helpers::{
    Api, Backend, COLUMNS, ChildServer, RANGES, assert_problem, plot_id, reading,
    rows_ranges_field, test_field, test_holdout, truth, with_database,
};

/// A create body with `layout` and a single plot at cell [0, 0].
fn field_with_layout(layout: Value) -> Value {
    json!({
        "name": "huge",
        "layout": layout,
        "features": ["x"],
        "plots": [{"id": "a", "cell": [0, 0], "features": [0.0]}],
        "noise": {"static_std": 0.5, "mobile_std": 2.5},
    })
}

/// Static readings of every non-holdout plot of the test field.
fn survey() -> Value {
    let mut out = Vec::new();
    for c in 0..COLUMNS {
        for r in 1..=RANGES {
            if !test_holdout(c, r) {
                out.push(reading(&format!("s-{c}-{r}"), c, r, "static"));
            }
        }
    }
    Value::Array(out)
}

/// A plan request for `p` static plots from the top-left alley, facing south.
fn plan_from_origin(p: usize) -> Value {
    json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": p})
}

/// A fit of minutes when unbounded: 20 restarts of up to 5,000 iterations.
fn long_fit() -> Value {
    json!({"restarts": 20, "max_iterations": 5000})
}

/// Asserts `resp` is a 422 pointing at `pointer` whose detail contains `words`, and that the
/// server still answers afterwards; returns the problem.
async fn assert_refused_naming(api: &Api, resp: Response, pointer: &str, words: &str) -> Value {
    let problem = assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
    assert!(
        problem["detail"].as_str().unwrap().contains(words),
        "{problem}"
    );
    api.assert_healthy().await;
    problem
}

/// Asks for a fit of field `id` with the default options.
async fn fit_with_defaults(api: &Api, id: &str) -> Response {
    api.post_raw(&format!("/v1/fields/{id}/fit"), "application/json", "{}")
        .await
}

/// Predicts `plot_ids` of field `id`; returns the 200 body.
async fn predict_plots(api: &Api, id: &str, plot_ids: Value) -> Value {
    let resp = api
        .post_json(
            &format!("/v1/fields/{id}/predict"),
            &json!({"plot_ids": plot_ids}),
        )
        .await;
    api.json_ok(resp).await
}

/// Asserts field `id` answers a predict within `max` (no cut fit still holds it), stored no fit,
/// and the server still answers.
async fn assert_released_without_fit(api: &Api, id: &str, max: Duration) {
    let started = Instant::now();
    predict_plots(api, id, json!(["c1r1"])).await;
    let waited = started.elapsed();
    assert!(waited < max, "predict waited {waited:?}");
    let field = api.field(id).await;
    assert_eq!(field["fit_count"], json!(0));
    api.assert_healthy().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn huge_layouts_are_refused_from_their_numbers() {
    let server = ChildServer::on_fresh_sqlite(&["--max-cells", "100"]);
    let api = server.api();
    let rr = |columns: Value, ranges: Value, extra: Value| {
        let mut spec = json!({"plot_columns": columns, "ranges": ranges});
        for (k, v) in extra.as_object().unwrap() {
            spec[k] = v.clone();
        }
        field_with_layout(json!({ "rows_ranges": spec }))
    };
    let every = json!({"alley_every": 1});
    let hostile = [
        // Aborted the process (the alley list was collected before the cell check).
        rr(json!(1), json!(1_000_000_000_000u64), every.clone()),
        // A 500 "capacity overflow".
        rr(json!(1), json!(1u64 << 63), every.clone()),
        rr(json!(1), json!(u64::MAX), every.clone()),
        rr(json!(u64::MAX), json!(1), every.clone()),
        // 760 MB before its 422.
        rr(json!(1), json!(100_000_000u64), every.clone()),
        // A long alley list is counted, not built.
        rr(
            json!(1),
            json!(60),
            json!({"alleys_after": (0..=60).collect::<Vec<_>>()}),
        ),
        field_with_layout(json!({"grid": vec![".".repeat(11); 10]})),
    ];
    for body in &hostile {
        let resp = api.post_json("/v1/fields", body).await;
        assert_refused_naming(&api, resp, "/layout", "--max-cells").await;
    }
    // At the limit it is accepted.
    let (_, created) = api
        .create_field(&field_with_layout(
            json!({"grid": vec![".".repeat(10); 10]}),
        ))
        .await;
    assert_eq!(created["grid"], json!({"height": 10, "width": 10}));
    // Other layout errors still point into the layout.
    let resp = api
        .post_json(
            "/v1/fields",
            &rr(json!(2), json!(5), json!({"alleys_after": [0, 9]})),
        )
        .await;
    assert_problem(
        resp,
        StatusCode::UNPROCESSABLE_ENTITY,
        Some("/layout/rows_ranges/alleys_after"),
    )
    .await;
    api.assert_healthy().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn naive_distance_is_bounded() {
    let server = ChildServer::on_fresh_sqlite(&["--max-distance", "100000"]);
    let api = server.api();
    let (id, _) = api.create_field(&test_field(true)).await;
    let plan = |distance: Value| json!({"pose": {"cell": [0, 0], "heading": "S"}, "strategy": "naive_mobile", "distance": distance});
    let path = format!("/v1/fields/{id}/plan");
    // Grew the serpentine until SIGABRT; then one above the server option.
    for distance in [json!(u64::MAX), json!(100_001)] {
        let resp = api.post_json(&path, &plan(distance)).await;
        assert_refused_naming(&api, resp, "/distance", "--max-distance").await;
    }
    // Within the option but far beyond the field (an m x m matrix of 6.1 GB at 26,000).
    let resp = api.post_json(&path, &plan(json!(26_000))).await;
    assert_refused_naming(&api, resp, "/distance", "free cell").await;
    // A distance the field can hold is planned.
    let resp = api.post_json(&path, &plan(json!(60))).await;
    let body = api.json_ok(resp).await;
    assert_eq!(body["length"], json!(60));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plan_and_predict_memory_is_estimated_up_front() {
    // 1 MB per request: a p x cells distance table budget of about three tables here.
    let server = ChildServer::on_fresh_sqlite(&["--max-request-bytes", "1000000"]);
    let api = server.api();
    let plots: Vec<Value> = (0..8)
        .map(|k| {
            json!({"id": format!("p{k}"), "position": {"column": 10 * k, "range": 1 + 10 * k},
                "features": [k as f64, (10 * k) as f64]})
        })
        .collect();
    let body = json!({
        "name": "wide",
        "layout": {"rows_ranges": {"plot_columns": 100, "ranges": 100, "alley_every": 10}},
        "features": ["column", "range"],
        "plots": plots,
        "noise": {"static_std": 0.5, "mobile_std": 2.5},
        "gp": {"outputscale": 4.0, "lengthscales": [20.0, 20.0], "nugget": 0.01},
    });
    let (id, created) = api.create_field(&body).await;
    assert_eq!(created["grid"], json!({"height": 111, "width": 199}));
    let path = format!("/v1/fields/{id}/plan");
    // 9 tables of 199 x 111 cells x 4 headings x 4 bytes: about 3.2 MB.
    let resp = api.post_json(&path, &plan_from_origin(8)).await;
    assert_refused_naming(&api, resp, "/p", "--max-request-bytes").await;
    // One waypoint fits.
    let resp = api.post_json(&path, &plan_from_origin(1)).await;
    let plan = api.json_ok(resp).await;
    assert_eq!(plan["static_plots"].as_array().unwrap().len(), 1);
    // Predict: at most one row per plot, duplicates answered once.
    let predict = format!("/v1/fields/{id}/predict");
    let too_many: Vec<String> = (0..9).map(|k| format!("p{}", k % 8)).collect();
    let resp = api
        .post_json(&predict, &json!({"plot_ids": too_many}))
        .await;
    assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/plot_ids")).await;
    let body = predict_plots(&api, &id, json!(["p3", "p1", "p3", "p3", "p1"])).await;
    let ids: Vec<&str> = body["predictions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["plot_id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["p3", "p1"]);
    api.assert_healthy().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fit_observations_and_memory_are_bounded() {
    let server = ChildServer::on_fresh_sqlite(&["--max-fit-observations", "10"]);
    let api = server.api();
    let (id, _) = api.create_field(&test_field(false)).await;
    api.ingest(&id, survey()).await;
    let resp = fit_with_defaults(&api, &id).await;
    let problem = assert_refused_naming(&api, resp, "", "--max-fit-observations").await;
    assert_eq!(
        problem["type"],
        "urn:phenoplan:problem:too-many-observations"
    );
    assert!(
        problem["detail"].as_str().unwrap().contains("22"),
        "{problem}"
    );

    // The same data under a memory limit below its n x n matrices.
    let server = server.respawn(&["--max-request-bytes", "10000"]);
    let api = server.api();
    let resp = fit_with_defaults(&api, &id).await;
    assert_refused_naming(&api, resp, "", "--max-request-bytes").await;

    // With the defaults it fits, and the result lies in the accepted ranges.
    let server = server.respawn(&[]);
    let api = server.api();
    let resp = fit_with_defaults(&api, &id).await;
    let fit = api.json_ok(resp).await;
    let h = &fit["hyperparameters"];
    let s = h["outputscale"].as_f64().unwrap();
    assert!((1e-12..=1e24).contains(&s), "{fit}");
    for l in h["lengthscales"].as_array().unwrap() {
        assert!((1e-12..=1e12).contains(&l.as_f64().unwrap()), "{fit}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn degenerate_hyperparameters_are_refused() {
    let server = ChildServer::on_fresh_sqlite(&[]);
    let api = server.api();
    let cases = [
        ("outputscale", json!(5e-324), "/gp/outputscale"),
        ("outputscale", json!(1e300), "/gp/outputscale"),
        ("lengthscales", json!([5e-324, 1.0]), "/gp/lengthscales/0"),
        ("lengthscales", json!([1.0, 1e300]), "/gp/lengthscales/1"),
        ("nugget", json!(1e300), "/gp/nugget"),
    ];
    for (member, value, pointer) in cases {
        let mut body = test_field(true);
        body["gp"][member] = value;
        let resp = api.post_json("/v1/fields", &body).await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
    }
    api.assert_healthy().await;
    // The edges of the ranges keep every computation finite.
    let mut body = test_field(true);
    body["gp"] = json!({"outputscale": 1e-12, "lengthscales": [1e-12, 1e12], "nugget": 0.0});
    let (id, _) = api.create_field(&body).await;
    let some = json!([
        reading("a", 0, 1, "static"),
        reading("b", 1, 2, "static"),
        reading("c", 2, 5, "mobile"),
        reading("d", 3, 3, "static"),
    ]);
    api.ingest(&id, some).await;
    let resp = api
        .post_json(&format!("/v1/fields/{id}/predict"), &json!({}))
        .await;
    let predicted = api.json_ok(resp).await;
    for p in predicted["predictions"].as_array().unwrap() {
        assert!(p["mean"].as_f64().unwrap().is_finite(), "{p}");
        assert!(p["variance"].as_f64().unwrap() >= 0.0, "{p}");
    }
    let resp = api
        .post_json(&format!("/v1/fields/{id}/plan"), &plan_from_origin(1))
        .await;
    let plan = api.json_ok(resp).await;
    assert!(plan["score"].as_f64().unwrap().is_finite());
    let resp = api.get(&format!("/v1/fields/{id}/map.svg")).await;
    assert_eq!(resp.status(), StatusCode::OK);
}

/// An edit of a create-field body.
type Edit = fn(&mut Value);

async fn control_characters_are_refused(backend: Backend) {
    with_database(backend, |db| async move {
        let server = ChildServer::spawn(&db, &[]);
        let api = server.api();
        let edits: [(&str, Edit); 4] = [
            ("/name", |f| f["name"] = json!("field\u{0}one")),
            ("/features/1", |f| f["features"][1] = json!("ran\nge")),
            ("/plots/2/id", |f| f["plots"][2]["id"] = json!("c0\u{0}r3")),
            ("/plots/0/id", |f| f["plots"][0]["id"] = json!("\u{7f}")),
        ];
        for (pointer, edit) in edits {
            let mut body = test_field(true);
            edit(&mut body);
            let resp = api.post_json("/v1/fields", &body).await;
            assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
        }
        let (id, _) = api.create_field(&test_field(true)).await;
        for member in ["measurement_id", "robot_id", "measured_at"] {
            let mut r = reading("m-1", 1, 2, "static");
            r[member] = json!("x\u{0}y");
            let resp = api.post_measurements(&id, json!([r])).await;
            assert_problem(
                resp,
                StatusCode::UNPROCESSABLE_ENTITY,
                Some(&format!("/measurements/0/{member}")),
            )
            .await;
        }
        // A field id with a control character names no field (on PostgreSQL too).
        for path in ["/v1/fields/a%00b", "/v1/fields/a%00b/measurements"] {
            assert_problem(api.get(path).await, StatusCode::NOT_FOUND, None).await;
        }
        let resp = api.post_json("/v1/fields/a%00b/predict", &json!({})).await;
        assert_problem(resp, StatusCode::NOT_FOUND, None).await;
        // Nothing was stored by the refused batches; the field still works.
        assert!(api.all_measurements(&id, 100).await.is_empty());
        api.ingest(&id, json!([reading("m-1", 1, 2, "static")]))
            .await;
        let mut truths = serde_json::Map::new();
        truths.insert(plot_id(1, 2), json!(truth(1, 2)));
        let resp = api
            .post_json(
                &format!("/v1/fields/{id}/predict"),
                &json!({"plot_ids": [plot_id(1, 2)], "truth": truths}),
            )
            .await;
        api.json_ok(resp).await;
        api.assert_healthy().await;
    })
    .await;
}

backend_tests!(control_characters_are_refused);

/// A field of `columns` x `ranges` plots (features column, range) with given hyperparameters,
/// and static readings of every `every`-th plot.
async fn big_field(api: &Api, columns: usize, ranges: usize, every: usize) -> String {
    let mut body = rows_ranges_field("big", columns, ranges, 10, |_, _| false);
    body["gp"] = json!({"outputscale": 1.0, "lengthscales": [3.0, 5.0], "nugget": 0.01});
    let mut readings = Vec::new();
    for c in 0..columns {
        for r in 1..=ranges {
            if (c * ranges + r).is_multiple_of(every) {
                let value = 10.0 + (c as f64 * 0.3).sin() + 0.05 * r as f64;
                readings.push(json!({"plot_id": plot_id(c, r), "kind": "static", "value": value}));
            }
        }
    }
    let (id, _) = api.create_field(&body).await;
    for chunk in readings.chunks(5000) {
        api.ingest(&id, Value::Array(chunk.to_vec())).await;
    }
    id
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plan_is_bounded_by_its_time_limit_in_every_phase() {
    let server = ChildServer::on_fresh_sqlite(&[]);
    let api = server.api();
    // 4,000 plots, 800 readings: greedy, covariance and tables alone outlast the limit.
    let id = big_field(&api, 40, 100, 5).await;
    let path = format!("/v1/fields/{id}/plan");
    // Catch the session up first, so the timings below are the plan's alone.
    predict_plots(&api, &id, json!(["c0r1"])).await;
    // Few readings: the greedy selection is quick and the segmented legs run out instead.
    let sparse = big_field(&api, 40, 100, 50).await;
    predict_plots(&api, &sparse, json!(["c0r1"])).await;
    let sparse_path = format!("/v1/fields/{sparse}/plan");
    let cases = [
        ("segmented", 32, 400u64, &path),
        ("auto", 32, 400, &path),
        ("segmented", 32, 1000, &sparse_path),
        ("auto", 32, 1000, &sparse_path),
        ("auto", 6, 1000, &sparse_path),
    ];
    for (planner, p, limit_ms, path) in cases {
        let body = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": p, "slack": 30,
            "planner": planner, "time_limit_ms": limit_ms});
        let started = Instant::now();
        let resp = api.post_json(path, &body).await;
        let elapsed = started.elapsed();
        let status = resp.status();
        let text = resp.text().await.unwrap();
        // Generous for a loaded 2-core CI machine (930 ms for a 400 ms limit was seen at load
        // average 7); unbounded, these plans take many seconds. The plan's own grace is
        // max(T / 12, 80 ms).
        assert!(
            elapsed < Duration::from_millis(limit_ms + 1000),
            "{planner}: answered after {elapsed:?} with {status}: {text}"
        );
        let body: Value = serde_json::from_str(&text).unwrap();
        match status {
            // A search cut by the limit answers its best path, saying so. Judged by the
            // planner's own clock (the round trip adds HTTP and scheduling time), with a margin
            // for the last expansions after the deadline check.
            StatusCode::OK if body["elapsed_ms"].as_f64().unwrap() >= (limit_ms + 50) as f64 => {
                assert_eq!(body["complete"], json!(false), "{body}")
            }
            StatusCode::OK => {}
            StatusCode::UNPROCESSABLE_ENTITY => {
                assert_eq!(body["type"], "urn:phenoplan:problem:time-limit", "{body}");
                assert_eq!(body["pointer"], "/time_limit_ms", "{body}");
            }
            other => panic!("{planner}: unexpected {other}: {body}"),
        }
    }
    // The field is free right after.
    let started = Instant::now();
    predict_plots(&api, &id, json!(["c0r1"])).await;
    assert!(started.elapsed() < Duration::from_secs(5));
    api.assert_healthy().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_timed_out_fit_stops_and_releases_the_field() {
    let server = ChildServer::on_fresh_sqlite(&[
        "--request-timeout-ms",
        "1500",
        "--max-plan-time-ms",
        "1000",
    ]);
    let api = server.api();
    // 600 observations, 20 restarts of up to 5,000 iterations: minutes of work unbounded.
    let id = big_field(&api, 30, 100, 5).await;
    let started = Instant::now();
    let resp = api
        .post_json(&format!("/v1/fields/{id}/fit"), &long_fit())
        .await;
    let elapsed = started.elapsed();
    assert_problem(resp, StatusCode::REQUEST_TIMEOUT, None).await;
    assert!(elapsed < Duration::from_secs(5), "408 after {elapsed:?}");
    // The fit was stopped: the field answers a predict at once, not after the fit, and nothing
    // was stored by the cut fit.
    assert_released_without_fit(&api, &id, Duration::from_millis(1000)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_goes_away_cancels_its_work() {
    let server = ChildServer::on_fresh_sqlite(&[]);
    let api = server.api();
    let id = big_field(&api, 30, 100, 5).await;
    // Minutes of fitting, abandoned by the client after 500 ms.
    let impatient = reqwest::Client::builder()
        .timeout(Duration::from_millis(500))
        .no_proxy()
        .build()
        .unwrap();
    let gone = impatient
        .post(api.url(&format!("/v1/fields/{id}/fit")))
        .json(&long_fit())
        .send()
        .await;
    assert!(gone.is_err_and(|e| e.is_timeout()));
    // The server noticed, stopped the fit and released the field.
    assert_released_without_fit(&api, &id, Duration::from_secs(2)).await;
}
