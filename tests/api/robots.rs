//! Robot teams (DESIGN.md section 10) through the real server, on both backends: the plan
//! lifecycle (supersede, done, abandon, TTL expiry, automatic done), pending observations and
//! readings naming their plan, conditioning on the other robots' pending observations (checked
//! against a direct computation with the library), planning without holding the field's lock,
//! and concurrent plans of several robots, on one instance and on two sharing PostgreSQL.

use std::collections::HashSet;
use std::time::Duration;

use faer::Mat;
use phenoplan::field::{FieldLayout, Heading, LayoutSpec, Pose, RowsRangesSpec, distances_from};
use phenoplan::fusion::{FusionMode, NoiseModel};
use phenoplan::gp::{ExactGp, Hyperparameters, MeanSpec};
use phenoplan::plan::{PlanModel, PlanRequest, Planner, plan_next};
use phenoplan::session::{FieldConfig, FieldSession, GpConfig, PlotSpec};
use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::backend_tests;
use crate::helpers::{
    Api, Backend, COLUMNS, RANGES, TestApp, assert_problem, grid_field, plot_id, reading,
    test_field, test_holdout, truth, with_database,
};

backend_tests!(
    plan_lifecycle_supersede_done_abandon_expire,
    bad_plan_requests_change_nothing,
    pending_observations_end_in_automatic_done,
    conditioning_equals_a_direct_computation,
    concurrent_plans_of_four_robots_are_disjoint,
    each_robot_takes_its_static_plots_from_its_territory,
    reserved_corridors_refuse_a_pose_inside_them,
    a_batch_beyond_the_reserved_corridors_is_cut_to_what_is_reachable,
    a_robot_frees_the_segments_it_has_left,
    predict_answers_while_a_long_plan_runs,
    the_map_draws_each_robot_in_its_colour_and_follows_the_lifecycle
);

/// The pilot readings every test starts from: static readings of three plots.
const PILOTS: [(usize, usize); 3] = [(1, 2), (2, 5), (3, 3)];

/// A field (the 4 x 6 test field with hyperparameters) with the pilot readings.
async fn field_with_pilots(api: &Api) -> String {
    let (id, _) = api.create_field(&test_field(true)).await;
    let pilots: Vec<Value> = PILOTS
        .iter()
        .enumerate()
        .map(|(i, &(c, r))| reading(&format!("pilot-{i}"), c, r, "static"))
        .collect();
    api.ingest(&id, Value::Array(pilots)).await;
    id
}

async fn plan(api: &Api, id: &str, body: Value) -> Value {
    let resp = api.post_json(&format!("/v1/fields/{id}/plan"), &body).await;
    api.expect_status(resp, StatusCode::OK, "plan").await
}

/// An exact plan of `p` static plots from `cell` heading south, for `robot`.
fn plan_body(robot: &str, cell: [usize; 2], p: usize) -> Value {
    json!({"pose": {"cell": cell, "heading": "S"}, "p": p, "slack": 2, "planner": "exact",
        "time_limit_ms": 30000, "robot_id": robot})
}

async fn get_plan(api: &Api, id: &str, plan_id: i64) -> Value {
    let resp = api.get(&format!("/v1/fields/{id}/plans/{plan_id}")).await;
    api.expect_status(resp, StatusCode::OK, "get plan").await
}

async fn list_plans(api: &Api, id: &str, query: &str) -> Vec<Value> {
    let resp = api.get(&format!("/v1/fields/{id}/plans?{query}")).await;
    let page = api.expect_status(resp, StatusCode::OK, "list plans").await;
    page["plans"].as_array().expect("plans").clone()
}

fn ids(plans: &[Value]) -> Vec<i64> {
    plans
        .iter()
        .map(|p| p["plan_id"].as_i64().unwrap())
        .collect()
}

fn statics(plan: &Value) -> Vec<String> {
    plan["static_plots"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_str().unwrap().to_string())
        .collect()
}

/// (column, range) of a plot id "c{c}r{r}".
fn position(plot_id: &str) -> (usize, usize) {
    let (c, r) = plot_id[1..].split_once('r').unwrap();
    (c.parse().unwrap(), r.parse().unwrap())
}

/// A reading of the plan's observation `o` by `robot` (no robot: none named).
fn reading_of(o: &Value, id: &str, robot: Option<&str>, plan_id: Option<i64>) -> Value {
    let (c, r) = position(o["plot_id"].as_str().unwrap());
    let mut m = reading(id, c, r, o["kind"].as_str().unwrap());
    if let Some(robot) = robot {
        m["robot_id"] = json!(robot);
    }
    if let Some(plan_id) = plan_id {
        m["plan_id"] = json!(plan_id);
    }
    m
}

async fn plan_lifecycle_supersede_done_abandon_expire(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let id = field_with_pilots(&api).await;
        // Today's clients: no robot_id is robot "default".
        let first = plan(&api, &id, json!({"pose": {"cell": [0, 0], "heading": "S"}})).await;
        assert_eq!(first["robot_id"], "default");
        assert_eq!(first["status"], "active");
        assert_eq!(first["conditioned_on"], json!([]));
        assert_eq!(first["pending_observations"], first["observations"]);
        assert!(first["finished_at"].is_null());
        let created = first["created_at"].as_str().unwrap();
        let expires = first["expires_at"].as_str().unwrap();
        assert!(expires > created, "{created} .. {expires}");
        let first_id = first["plan_id"].as_i64().unwrap();
        assert_eq!(get_plan(&api, &id, first_id).await, first);

        // The same robot's next plan supersedes it.
        let second = plan(&api, &id, json!({"pose": {"cell": [0, 0], "heading": "S"}})).await;
        let second_id = second["plan_id"].as_i64().unwrap();
        let old = get_plan(&api, &id, first_id).await;
        assert_eq!(old["status"], "superseded");
        assert_eq!(old["pending_observations"], json!([]));
        assert!(old["finished_at"].is_string());
        assert_eq!(ids(&list_plans(&api, &id, "").await), vec![second_id]);
        assert_eq!(
            ids(&list_plans(&api, &id, "status=all").await),
            vec![first_id, second_id]
        );

        // Another robot's plan, with a short life.
        let short = plan(
            &api,
            &id,
            json!({"pose": {"cell": [0, 4], "heading": "S"}, "p": 1, "robot_id": "scout", "ttl_s": 1}),
        )
        .await;
        let short_id = short["plan_id"].as_i64().unwrap();
        assert_eq!(short["conditioned_on"], json!([second_id]));
        let scout = list_plans(&api, &id, "status=all&robot_id=scout").await;
        assert_eq!(ids(&scout), vec![short_id]);
        // Paging: one plan a page, in id order.
        let resp = api.get(&format!("/v1/fields/{id}/plans?status=all&limit=1")).await;
        let page = api.expect_status(resp, StatusCode::OK, "page").await;
        assert_eq!(ids(page["plans"].as_array().unwrap()), vec![first_id]);
        let next = page["next"].as_str().expect("a next cursor");
        let resp = api
            .get(&format!("/v1/fields/{id}/plans?status=all&limit=5&cursor={next}"))
            .await;
        let page = api.expect_status(resp, StatusCode::OK, "page 2").await;
        assert_eq!(ids(page["plans"].as_array().unwrap()), vec![second_id, short_id]);
        assert!(page["next"].is_null());

        // Done, then nothing more: 409 with a clear type.
        let done = api
            .post_json(&format!("/v1/fields/{id}/plans/{second_id}/done"), &json!({}))
            .await;
        let done = api.expect_status(done, StatusCode::OK, "done").await;
        assert_eq!(done["status"], "done");
        assert_eq!(done["pending_observations"], json!([]));
        for action in ["done", "abandon"] {
            let again = api
                .post_json(&format!("/v1/fields/{id}/plans/{second_id}/{action}"), &json!({}))
                .await;
            let body = assert_problem(again, StatusCode::CONFLICT, None).await;
            assert_eq!(body["type"], "urn:phenoplan:problem:plan-not-active");
        }

        // The TTL passes: expired, by the store's clock.
        tokio::time::sleep(Duration::from_millis(2100)).await;
        let expired = get_plan(&api, &id, short_id).await;
        assert_eq!(expired["status"], "expired");
        assert_eq!(expired["finished_at"], expired["expires_at"]);
        assert!(list_plans(&api, &id, "").await.is_empty());
        let resp = api
            .post_json(&format!("/v1/fields/{id}/plans/{short_id}/abandon"), &json!({}))
            .await;
        assert_problem(resp, StatusCode::CONFLICT, None).await;

        // Abandon an active plan.
        let third = plan(&api, &id, plan_body("default", [0, 0], 2)).await;
        let third_id = third["plan_id"].as_i64().unwrap();
        let resp = api
            .post_json(&format!("/v1/fields/{id}/plans/{third_id}/abandon"), &json!({}))
            .await;
        let abandoned = api.expect_status(resp, StatusCode::OK, "abandon").await;
        assert_eq!(abandoned["status"], "abandoned");
        assert_eq!(api.field(&id).await["plan_count"], 4);
        let resp = api.get(&format!("/v1/fields/{id}/robots")).await;
        let robots = api.expect_status(resp, StatusCode::OK, "robots").await;
        let robots: Vec<(&str, i64, &str)> = robots["robots"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r["robot_id"].as_str().unwrap(),
                    r["plan_id"].as_i64().unwrap(),
                    r["status"].as_str().unwrap(),
                )
            })
            .collect();
        assert_eq!(
            robots,
            vec![("default", third_id, "abandoned"), ("scout", short_id, "expired")]
        );
        app.stop().await;
    })
    .await;
}

async fn bad_plan_requests_change_nothing(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let id = field_with_pilots(&api).await;
        let other = field_with_pilots(&api).await;
        let mine = plan(&api, &id, plan_body("r1", [0, 0], 2)).await;
        let mine_id = mine["plan_id"].as_i64().unwrap();
        let foreign = plan(&api, &other, plan_body("r1", [0, 0], 2)).await;
        let foreign_id = foreign["plan_id"].as_i64().unwrap();
        let before = list_plans(&api, &id, "status=all").await;

        // Unknown plans, and another field's plan: 404 problem+json.
        for plan_id in [9999, foreign_id] {
            assert_problem(
                api.get(&format!("/v1/fields/{id}/plans/{plan_id}")).await,
                StatusCode::NOT_FOUND,
                None,
            )
            .await;
            for action in ["done", "abandon"] {
                let resp = api
                    .post_json(
                        &format!("/v1/fields/{id}/plans/{plan_id}/{action}"),
                        &json!({}),
                    )
                    .await;
                assert_problem(resp, StatusCode::NOT_FOUND, None).await;
            }
        }
        assert_problem(
            api.get(&format!("/v1/fields/{id}/plans/not-a-number"))
                .await,
            StatusCode::NOT_FOUND,
            None,
        )
        .await;
        for path in ["/v1/fields/nope/plans", "/v1/fields/nope/robots"] {
            assert_problem(api.get(path).await, StatusCode::NOT_FOUND, None).await;
        }
        assert_eq!(get_plan(&api, &other, foreign_id).await["status"], "active");

        // Bad robot ids and lifetimes: 422 at their member.
        let long = "r".repeat(129);
        for (member, value, pointer) in [
            ("robot_id", json!(""), "/robot_id"),
            ("robot_id", json!(long), "/robot_id"),
            ("robot_id", json!("r\n1"), "/robot_id"),
            ("ttl_s", json!(0), "/ttl_s"),
            ("ttl_s", json!(86_401), "/ttl_s"),
        ] {
            let mut body = plan_body("r2", [0, 0], 2);
            body[member] = value;
            let resp = api.post_json(&format!("/v1/fields/{id}/plan"), &body).await;
            assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
        }
        let resp = api.get(&format!("/v1/fields/{id}/plans?robot_id=")).await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/robot_id")).await;

        // Readings naming a plan that is unknown, another field's, or another robot's: 422 at
        // the reading's plan_id, and the batch is not stored.
        let o = &mine["observations"][0];
        let count = api.field(&id).await["measurement_count"].clone();
        for (robot, plan_id) in [
            (Some("r1"), 9999),
            (Some("r1"), foreign_id),
            (Some("r2"), mine_id),
            (None, mine_id),
        ] {
            let batch = json!([
                reading_of(o, "fine", Some("r1"), None),
                reading_of(o, "bad", robot, Some(plan_id))
            ]);
            let resp = api.post_measurements(&id, batch).await;
            assert_problem(
                resp,
                StatusCode::UNPROCESSABLE_ENTITY,
                Some("/measurements/1/plan_id"),
            )
            .await;
        }
        assert_eq!(api.field(&id).await["measurement_count"], count);
        assert_eq!(list_plans(&api, &id, "status=all").await, before);
        app.stop().await;
    })
    .await;
}

async fn pending_observations_end_in_automatic_done(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let id = field_with_pilots(&api).await;
        let made = plan(&api, &id, plan_body("r1", [0, 0], 2)).await;
        let plan_id = made["plan_id"].as_i64().unwrap();
        let observations = made["observations"].as_array().unwrap().clone();
        assert!(observations.len() >= 3, "{made}");
        let (first, rest) = observations.split_first().unwrap();

        // Another robot's reading, or one of a plot the plan does not ask for, measures nothing.
        let asked: HashSet<&str> = observations
            .iter()
            .map(|o| o["plot_id"].as_str().unwrap())
            .collect();
        let (c, r) = (0..COLUMNS)
            .flat_map(|c| (1..=RANGES).map(move |r| (c, r)))
            .find(|&(c, r)| !asked.contains(plot_id(c, r).as_str()))
            .expect("a plot the plan does not visit");
        let mut elsewhere = reading("r1-elsewhere", c, r, "mobile");
        elsewhere["robot_id"] = json!("r1");
        api.ingest(
            &id,
            json!([reading_of(first, "r2-0", Some("r2"), None), elsewhere]),
        )
        .await;
        let now = get_plan(&api, &id, plan_id).await;
        assert_eq!(now["pending_observations"], made["observations"]);

        // The plan's robot measures the first observation (every occurrence of its plot and
        // kind in the plan).
        api.ingest(&id, json!([reading_of(first, "r1-0", Some("r1"), None)]))
            .await;
        let now = get_plan(&api, &id, plan_id).await;
        let expected: Vec<&Value> = observations.iter().filter(|o| *o != first).collect();
        let pending: Vec<&Value> = now["pending_observations"]
            .as_array()
            .unwrap()
            .iter()
            .collect();
        assert_eq!(pending, expected);
        assert_eq!(now["status"], "active");

        // The rest, naming the plan: then nothing is pending and the plan is done.
        let batch: Vec<Value> = rest
            .iter()
            .enumerate()
            .map(|(i, o)| reading_of(o, &format!("r1-{}", i + 1), Some("r1"), Some(plan_id)))
            .collect();
        api.ingest(&id, Value::Array(batch)).await;
        let now = get_plan(&api, &id, plan_id).await;
        assert_eq!(now["status"], "done", "{now}");
        assert_eq!(now["pending_observations"], json!([]));
        assert!(now["finished_at"].is_string());
        let stored = api.all_measurements(&id, 100).await;
        let named = stored.iter().filter(|m| m["plan_id"] == plan_id).count();
        assert_eq!(named, rest.len());
        assert!(stored.iter().any(|m| m["plan_id"].is_null()));
        app.stop().await;
    })
    .await;
}

/// The test field as the library's configuration (plots in the order the server has them).
fn test_config() -> FieldConfig {
    let spec = LayoutSpec::RowsRanges(RowsRangesSpec {
        plot_columns: COLUMNS,
        ranges: RANGES,
        alley_every: Some(3),
        alleys_after: None,
    });
    let layout = FieldLayout::from_spec(&spec).unwrap();
    let mut plots = Vec::new();
    for c in 0..COLUMNS {
        for r in 1..=RANGES {
            plots.push(PlotSpec {
                id: plot_id(c, r),
                cell: layout.plot_position_cell(c, r).unwrap(),
                features: vec![c as f64, r as f64],
                holdout: test_holdout(c, r),
            });
        }
    }
    FieldConfig {
        name: "test field".into(),
        layout: spec,
        features: vec!["column".into(), "range".into()],
        plots,
        noise: NoiseModel {
            static_std: 0.5,
            mobile_std: 2.5,
        },
        fusion: FusionMode::Precision,
        unit: None,
        traits: Vec::new(),
        // The mean is the data's (the default).
        gp: Some(GpConfig {
            outputscale: 4.0,
            lengthscales: vec![2.0, 3.0],
            nugget: 0.01,
            ..Default::default()
        }),
    }
}

fn plot_index(plot_id: &str) -> usize {
    let (c, r) = position(plot_id);
    c * RANGES + (r - 1)
}

/// B's plan computed directly: the GP built from scratch on the pilots (one static reading
/// each: variance sigma_s^2) and A's pending observations (sigma_s^2 or sigma_m^2; the GP adds
/// the nugget), with A's pending static plots not eligible.
fn direct_plan(pending: &[Value], body: &Value) -> phenoplan::plan::Plan {
    let config = test_config();
    let session = FieldSession::new(config.clone()).unwrap();
    let mut rows: Vec<(usize, f64, f64)> = PILOTS
        .iter()
        .map(|&(c, r)| (c * RANGES + r - 1, truth(c, r) + 0.1, 0.25))
        .collect();
    let mean = rows.iter().map(|r| r.1).sum::<f64>() / rows.len() as f64;
    let mut has_static = vec![false; config.plots.len()];
    for &(plot, _, _) in &rows {
        has_static[plot] = true;
    }
    for o in pending {
        let plot = plot_index(o["plot_id"].as_str().unwrap());
        let variance = if o["kind"] == "static" {
            has_static[plot] = true;
            0.25
        } else {
            6.25
        };
        rows.push((plot, mean, variance));
    }
    let features = |plot: usize| &config.plots[plot].features;
    let x = Mat::from_fn(rows.len(), 2, |i, d| features(rows[i].0)[d]);
    let y: Vec<f64> = rows.iter().map(|r| r.1).collect();
    let v: Vec<f64> = rows.iter().map(|r| r.2).collect();
    let hyper = Hyperparameters {
        outputscale: 4.0,
        lengthscales: vec![2.0, 3.0],
        nugget: 0.01,
    };
    let gp = ExactGp::new(hyper, MeanSpec::Data, x.as_ref(), &y, &v).unwrap();
    let all = Mat::from_fn(config.plots.len(), 2, |i, d| features(i)[d]);
    let holdout: Vec<bool> = config.plots.iter().map(|p| p.holdout).collect();
    let model = PlanModel {
        gp: &gp,
        plot_features: all.as_ref(),
        holdout: &holdout,
        has_static: &has_static,
        static_var: 0.25,
        mobile_var: 6.25,
        traits: None,
    };
    let cell = &body["pose"]["cell"];
    let pose = Pose::new(
        (
            cell[0].as_u64().unwrap() as usize,
            cell[1].as_u64().unwrap() as usize,
        ),
        Heading::S,
    );
    let p = body["p"].as_u64().unwrap() as usize;
    let mut request = PlanRequest::new(pose, p, body["slack"].as_u64().unwrap() as usize);
    request.planner = Planner::Exact;
    request.max_candidates = 1_000_000;
    request.time_limit = Duration::from_secs(30);
    plan_next(session.field(), &model, &request).unwrap()
}

async fn conditioning_equals_a_direct_computation(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let id = field_with_pilots(&api).await;
        let b_body = plan_body("b", [0, 4], 2);
        // B alone, then given up.
        let alone = plan(&api, &id, b_body.clone()).await;
        let alone_id = alone["plan_id"].as_i64().unwrap();
        let resp = api
            .post_json(
                &format!("/v1/fields/{id}/plans/{alone_id}/abandon"),
                &json!({}),
            )
            .await;
        api.expect_status(resp, StatusCode::OK, "abandon").await;
        // A plans, then B plans again on the same data: conditioned on A's pending observations
        // (corridors shared and the whole field its territory, so that conditioning alone makes
        // the difference).
        let a = plan(&api, &id, plan_body("a", [0, 0], 2)).await;
        let mut b_shared = b_body.clone();
        b_shared["corridors"] = json!("shared");
        b_shared["territory"] = json!("field");
        let b = plan(&api, &id, b_shared).await;
        assert_eq!(b["conditioned_on"], json!([a["plan_id"]]));
        assert_eq!(alone["complete"], true);
        assert_eq!(b["complete"], true);
        let a_statics: HashSet<String> = statics(&a).into_iter().collect();
        assert!(
            statics(&b).iter().all(|s| !a_statics.contains(s)),
            "B must not take A's static plots: {a} / {b}"
        );
        assert!(
            statics(&alone) != statics(&b) || alone["score"] != b["score"],
            "conditioning must show: alone {alone} / with A {b}"
        );

        let direct = direct_plan(a["pending_observations"].as_array().unwrap(), &b_body);
        let direct_statics: Vec<String> = direct
            .static_plots
            .iter()
            .map(|&p| test_config().plots[p].id.clone())
            .collect();
        assert_eq!(statics(&b), direct_statics);
        let direct_path: Vec<Value> = direct.path.iter().map(|&(r, c)| json!([r, c])).collect();
        assert_eq!(b["path"], Value::Array(direct_path));
        let score = b["score"].as_f64().unwrap();
        assert!(
            (score - direct.score).abs() <= 1e-9 * direct.score.abs().max(1.0),
            "server {score} vs direct {}",
            direct.score
        );
        app.stop().await;
    })
    .await;
}

/// The corridor segment of a cell `[row, col]` of a [`grid_field`]`(10, 20)` (alleys at rows 0,
/// 11 and 22): (plot column, 0 above the middle alley or 1 below), or `None` in an alley or a
/// crop row.
fn segment(cell: &Value) -> Option<(u64, u64)> {
    let (r, c) = (cell[0].as_u64().unwrap(), cell[1].as_u64().unwrap());
    if c % 2 == 1 || [0, 11, 22].contains(&r) {
        return None;
    }
    Some((c / 2, u64::from(r > 11)))
}

/// A [`grid_field`]`(10, 20)` with hyperparameters and three static readings.
async fn team_field(api: &Api) -> String {
    let (id, _) = api.create_field(&grid_field(10, 20, true)).await;
    let pilots = json!([
        reading("t1", 1, 4, "static"),
        reading("t2", 6, 15, "static"),
        reading("t3", 8, 8, "static")
    ]);
    api.ingest(&id, pilots).await;
    id
}

/// Asserts that the active plans are one per robot, their pending static plots pairwise
/// disjoint and the corridor segments of their paths too.
async fn assert_disjoint_active(api: &Api, id: &str, robots: usize) {
    let active = list_plans(api, id, "").await;
    let owners: HashSet<&str> = active
        .iter()
        .map(|p| p["robot_id"].as_str().unwrap())
        .collect();
    assert_eq!((active.len(), owners.len()), (robots, robots), "{active:?}");
    let mut seen = HashSet::new();
    for p in &active {
        for o in p["pending_observations"].as_array().unwrap() {
            if o["kind"] == "static" {
                let plot = o["plot_id"].as_str().unwrap();
                assert!(
                    seen.insert(plot.to_string()),
                    "{plot} planned twice: {active:?}"
                );
            }
        }
    }
    assert_eq!(seen.len(), 2 * robots);
    let mut taken = HashSet::new();
    for p in &active {
        let segments: HashSet<_> = p["path"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(segment)
            .collect();
        for s in segments {
            assert!(
                taken.insert(s),
                "segment {s:?} on two robots' paths: {active:?}"
            );
        }
    }
    // Each robot's last known pose is the end of its latest (here: active) plan.
    let resp = api.get(&format!("/v1/fields/{id}/robots")).await;
    let listed = api.expect_status(resp, StatusCode::OK, "robots").await;
    let listed = listed["robots"].as_array().unwrap();
    assert_eq!(listed.len(), robots, "{listed:?}");
    for robot in listed {
        let plan = active
            .iter()
            .find(|p| p["robot_id"] == robot["robot_id"])
            .expect("the robot's active plan");
        assert_eq!(robot["plan_id"], plan["plan_id"]);
        assert_eq!(robot["status"], "active");
        assert_eq!(
            robot["pose"]["cell"],
            *plan["path"].as_array().unwrap().last().unwrap()
        );
        assert_eq!(robot["pose"]["heading"], plan["end_heading"]);
        assert_eq!(robot["planned_at"], plan["created_at"]);
    }
}

/// The grid cell of a plot of a [`grid_field`]`(10, 20)`: plot column c at grid column 2c,
/// range r at row r plus the alleys above it (rows 0 and 11).
fn team_cell(plot_id: &str) -> (usize, usize) {
    let (c, r) = position(plot_id);
    (r + (r - 1) / 10, 2 * c)
}

/// The pose a plan ends in.
fn end_pose(plan: &Value) -> Pose {
    let end = plan["path"].as_array().unwrap().last().unwrap();
    let heading = match plan["end_heading"].as_str().unwrap() {
        "N" => Heading::N,
        "E" => Heading::E,
        "S" => Heading::S,
        _ => Heading::W,
    };
    let cell = (end[0].as_u64().unwrap(), end[1].as_u64().unwrap());
    Pose::new((cell.0 as usize, cell.1 as usize), heading)
}

async fn each_robot_takes_its_static_plots_from_its_territory(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let id = team_field(&api).await;
        let layout = FieldLayout::from_spec(&LayoutSpec::RowsRanges(RowsRangesSpec {
            plot_columns: 10,
            ranges: 20,
            alley_every: Some(10),
            alleys_after: None,
        }))
        .unwrap();
        let a = plan(&api, &id, plan_body("a", [0, 0], 3)).await;
        let b = plan(&api, &id, plan_body("b", [0, 18], 3)).await;
        // B's static plots are at least as near to B as to where A stops next; A planned
        // while B had no plan, so the whole field was A's.
        let from_a = distances_from(&layout, end_pose(&a));
        let from_b = distances_from(&layout, Pose::new((0, 18), Heading::S));
        assert_eq!(statics(&b).len(), 3);
        for plot in statics(&b) {
            let cell = team_cell(&plot);
            assert!(
                from_b.min_over_headings(cell) <= from_a.min_over_headings(cell),
                "{plot} is nearer to A's stop: {b}"
            );
        }
        // A's next plan keeps to the plots nearer to A than to where B stops.
        let from_b_end = distances_from(&layout, end_pose(&b));
        let next = plan(&api, &id, plan_body("a", [0, 0], 3)).await;
        let from_a = distances_from(&layout, Pose::new((0, 0), Heading::S));
        for plot in statics(&next) {
            let cell = team_cell(&plot);
            assert!(
                from_a.min_over_headings(cell) <= from_b_end.min_over_headings(cell),
                "{plot} is nearer to B's stop: {next}"
            );
        }
        app.stop().await;
    })
    .await;
}

async fn concurrent_plans_of_four_robots_are_disjoint(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let id = team_field(&api).await;
        let requests = (0..8).map(|i| {
            let api = api.clone();
            let id = id.clone();
            let body = plan_body(&format!("r{}", i % 4), [0, 6 * (i % 4)], 2);
            tokio::spawn(async move { plan(&api, &id, body).await })
        });
        for handle in requests.collect::<Vec<_>>() {
            handle.await.expect("plan task");
        }
        assert_disjoint_active(&api, &id, 4).await;
        app.stop().await;
    })
    .await;
}

async fn predict_answers_while_a_long_plan_runs(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&grid_field(10, 20, true)).await;
        api.ingest(&id, json!([reading("p", 2, 3, "static")])).await;
        // Plain enumeration of a wide slack on a 10 x 20 field: seconds of search.
        let long = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 8, "slack": 30,
            "planner": "enumerate", "max_candidates": 50_000_000, "time_limit_ms": 6000});
        let planning = {
            let (api, id) = (api.clone(), id.clone());
            tokio::spawn(async move { plan(&api, &id, long).await })
        };
        tokio::time::sleep(Duration::from_millis(500)).await;
        let mut answered = 0;
        while answered < 10 {
            let resp = api
                .post_json(
                    &format!("/v1/fields/{id}/predict"),
                    &json!({"plot_ids": ["c1r1"]}),
                )
                .await;
            api.expect_status(resp, StatusCode::OK, "predict").await;
            answered += 1;
        }
        assert!(
            !planning.is_finished(),
            "the {answered} predictions must have answered while the plan searched"
        );
        let made = planning.await.expect("plan task");
        assert_eq!(made["status"], "active");
        app.stop().await;
    })
    .await;
}

/// Two instances on one PostgreSQL database: 8 concurrent plan requests for 4 robots, half on
/// each, leave one active plan per robot with pairwise disjoint pending static plots.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_instances_plan_disjointly_postgres() {
    with_database(Backend::Postgres, |db| async move {
        let (one, two) = (TestApp::spawn(&db).await, TestApp::spawn(&db).await);
        let apis = [one.api(), two.api()];
        let id = team_field(&apis[0]).await;
        let requests = (0..8).map(|i| {
            let api = apis[i % 2].clone();
            let id = id.clone();
            let body = plan_body(&format!("r{}", i % 4), [0, 6 * (i % 4)], 2);
            tokio::spawn(async move { plan(&api, &id, body).await })
        });
        for handle in requests.collect::<Vec<_>>() {
            handle.await.expect("plan task");
        }
        assert_disjoint_active(&apis[1], &id, 4).await;
        one.stop().await;
        two.stop().await;
    })
    .await;
}

/// The README's "Robot teams" block, run as written (only the server address replaced) against a
/// fresh server (the real binary): r2's plan is conditioned on r1's, both are listed active, the
/// reading naming r1's plan is stored and r1's plan ends done.
#[test]
fn readme_robot_teams_block_runs() {
    let block = crate::walkthrough::readme_sh_block("## Robot teams");
    let mut run = crate::walkthrough::run_readme_block(&block, "teams.db");
    let (printed, stdout) = (std::mem::take(&mut run.printed), run.stdout.clone());
    assert_eq!(printed.len(), 4, "{stdout}");
    let (r2, listing, ingest, done) = (&printed[0], &printed[1], &printed[2], &printed[3]);
    assert_eq!(
        (&r2["plan_id"], &r2["robot_id"], &r2["conditioned_on"]),
        (&json!(2), &json!("r2"), &json!([1]))
    );
    assert_eq!(
        r2["static_plots"],
        json!(["20-1", "2-10"]),
        "as the README shows"
    );
    let listed: Vec<(i64, &str)> = listing["plans"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["plan_id"].as_i64().unwrap(),
                p["robot_id"].as_str().unwrap(),
            )
        })
        .collect();
    assert_eq!(listed, vec![(1, "r1"), (2, "r2")]);
    assert_eq!(listing["plans"][0]["static_plots"], json!(["2-1", "20-20"]));
    assert_eq!(
        ingest,
        &json!({"accepted": 1, "duplicates": 0, "version": 1})
    );
    assert_eq!(
        (&done["plan_id"], &done["status"]),
        (&json!(1), &json!("done"))
    );
    assert_eq!(done["pending_observations"], json!([]));
    assert!(run.server.terminate(), "graceful exit on SIGTERM");
}

async fn reserved_corridors_refuse_a_pose_inside_them(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let id = team_field(&api).await;
        let a = plan(&api, &id, plan_body("a", [0, 0], 2)).await;
        let inside = a["path"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| segment(c).is_some())
            .expect("a's path enters a corridor segment")
            .clone();
        let before = list_plans(&api, &id, "status=all").await;
        let body = json!({"pose": {"cell": inside, "heading": "S"}, "p": 1, "robot_id": "b"});
        let resp = api.post_json(&format!("/v1/fields/{id}/plan"), &body).await;
        let problem = assert_problem(resp, StatusCode::CONFLICT, None).await;
        assert_eq!(problem["type"], "urn:phenoplan:problem:conflict");
        let named = format!("[{}]", a["plan_id"]);
        assert!(
            problem["detail"].as_str().unwrap().contains(&named),
            "{problem}"
        );
        assert_eq!(
            list_plans(&api, &id, "status=all").await,
            before,
            "nothing stored"
        );
        // A robot that can pass the others may share the corridors.
        let mut shared = body.clone();
        shared["corridors"] = json!("shared");
        let b = plan(&api, &id, shared).await;
        assert_eq!(b["conditioned_on"], json!([a["plan_id"]]));
        assert_eq!(b["corridor_limited"], false);
        app.stop().await;
    })
    .await;
}

async fn a_batch_beyond_the_reserved_corridors_is_cut_to_what_is_reachable(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        // The 4 x 6 test field: 19 plots eligible, in 8 corridor segments of 3.
        let id = field_with_pilots(&api).await;
        let a = plan(&api, &id, plan_body("a", [0, 0], 2)).await;
        assert_eq!(a["corridor_limited"], false);
        let body = json!({"pose": {"cell": [0, 6], "heading": "S"}, "p": 16, "slack": 2,
            "robot_id": "b"});
        let b = plan(&api, &id, body).await;
        assert_eq!(b["corridor_limited"], true, "{b}");
        let planned = statics(&b);
        assert!(!planned.is_empty() && planned.len() < 16, "{b}");
        // None of them lies in a segment a's path enters (a column between two alleys).
        let a_cells: HashSet<(u64, u64)> = a["path"]
            .as_array()
            .unwrap()
            .iter()
            .map(|c| (c[0].as_u64().unwrap(), c[1].as_u64().unwrap()))
            .collect();
        for cell in b["path"].as_array().unwrap() {
            let (r, c) = (cell[0].as_u64().unwrap(), cell[1].as_u64().unwrap());
            let in_column = c % 2 == 0 && ![0, 4, 8].contains(&r);
            let run = |rr: u64| if rr < 4 { 0 } else { 1 };
            let clash = in_column
                && a_cells
                    .iter()
                    .any(|&(ar, ac)| ac == c && ![0, 4, 8].contains(&ar) && run(ar) == run(r));
            assert!(!clash, "b enters a's segment at {cell}: {a} / {b}");
        }
        app.stop().await;
    })
    .await;
}

async fn a_robot_frees_the_segments_it_has_left(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let id = team_field(&api).await;
        let a = plan(&api, &id, plan_body("a", [0, 0], 2)).await;
        let path = a["path"].as_array().unwrap().clone();
        let observations = a["observations"].as_array().unwrap().clone();
        // On this field every corridor cell is a plot (no holdout): observation k is the k-th
        // cell after the start in a segment.
        let cells: Vec<usize> = (1..path.len())
            .filter(|&i| segment(&path[i]).is_some())
            .collect();
        assert_eq!(cells.len(), observations.len());
        let n = observations.len();
        let tail: HashSet<_> = path[cells[n - 2]..].iter().filter_map(segment).collect();
        let left = path
            .iter()
            .find(|c| segment(c).is_some_and(|s| !tail.contains(&s)))
            .expect("a's path crosses a segment before its last two observations")
            .clone();
        let body = json!({"pose": {"cell": left, "heading": "S"}, "p": 1, "robot_id": "b"});
        let resp = api.post_json(&format!("/v1/fields/{id}/plan"), &body).await;
        assert_problem(resp, StatusCode::CONFLICT, None).await;
        // a measures all but its last observation: it has left that segment.
        let readings: Vec<Value> = observations[..n - 1]
            .iter()
            .enumerate()
            .map(|(i, o)| reading_of(o, &format!("a-{i}"), Some("a"), None))
            .collect();
        api.ingest(&id, Value::Array(readings)).await;
        let b = plan(&api, &id, body).await;
        assert_eq!(b["conditioned_on"], json!([a["plan_id"]]));
        app.stop().await;
    })
    .await;
}

async fn the_map_draws_each_robot_in_its_colour_and_follows_the_lifecycle(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let id = team_field(&api).await;
        let a = plan(&api, &id, plan_body("alpha", [0, 0], 2)).await;
        let b = plan(&api, &id, plan_body("bravo", [0, 9], 2)).await;
        let map = format!("/v1/fields/{id}/map.svg");
        let first = api.get(&map).await;
        let tag = first.headers()["etag"].to_str().unwrap().to_string();
        let svg = first.text().await.unwrap();
        let (a_id, b_id) = (
            a["plan_id"].as_i64().unwrap(),
            b["plan_id"].as_i64().unwrap(),
        );
        assert!(
            svg.contains(&format!("last plan #{b_id} (robot bravo, active")),
            "{svg}"
        );
        assert!(svg.contains("2 robots, 2 with an active plan"));
        assert!(svg.contains(&format!("robot alpha: plan #{a_id} (active)")));
        assert!(svg.contains(&format!("robot bravo: plan #{b_id} (active)")));
        assert_eq!(
            svg.matches("<polyline").count(),
            4,
            "two paths, each with its halo"
        );

        // alpha ends its plan: the map changes (new tag), alpha's path is dashed, unnumbered.
        let done = api
            .post_json(&format!("/v1/fields/{id}/plans/{a_id}/done"), &json!({}))
            .await;
        api.expect_status(done, StatusCode::OK, "done").await;
        let again = api
            .client
            .get(api.url(&map))
            .header("if-none-match", &tag)
            .send()
            .await
            .expect("GET map");
        assert_eq!(
            again.status(),
            StatusCode::OK,
            "a finished plan changes the picture"
        );
        let svg = again.text().await.unwrap();
        assert!(svg.contains(&format!("robot alpha: plan #{a_id} (done)")));
        assert!(svg.contains("2 robots, 1 with an active plan"));
        assert_eq!(
            svg.matches("<polyline").count(),
            3,
            "bravo's path, alpha's dashed"
        );
        assert_eq!(svg.matches(r#"stroke-dasharray="4,3""#).count(), 1);
        app.stop().await;
    })
    .await;
}
