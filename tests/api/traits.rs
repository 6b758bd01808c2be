//! Several traits per field (DESIGN.md section 11) through the real server, on both backends:
//! a field's traits on create and in its detail, readings naming their trait, stored and listed
//! with it; the independent model end to end (fit every trait, predict and map per trait, truth
//! and errors per trait); plans over the joint observations of the measured traits (both
//! models); bad traits, per-trait hyperparameters and trait sets of a plan refused with a
//! pointer, storing nothing.

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::backend_tests;
use crate::helpers::{
    Api, Backend, COLUMNS, RANGES, TestApp, assert_problem, plot_id, test_field, test_gp,
    test_holdout, truth, with_database,
};

backend_tests!(
    a_three_trait_field_stores_and_lists_readings_per_trait,
    a_three_trait_field_fits_predicts_and_maps_each_trait,
    a_multitask_field_shares_what_it_learns_across_traits,
    bad_traits_are_refused_with_a_pointer_and_store_nothing
);

/// The traits of the test fields here: height in cm, width with its own noise, a count.
fn three_traits() -> Value {
    json!([
        {"name": "plant_height", "unit": "cm"},
        {"name": "plant_width", "noise": {"static_std": 0.1, "mobile_std": 0.3}},
        {"name": "plant_count"}
    ])
}

/// The test field (with hyperparameters when `gp`) measuring [`three_traits`].
fn trait_field(gp: bool) -> Value {
    let mut field = test_field(gp);
    field["traits"] = three_traits();
    field
}

/// A reading of trait `name` (truth scaled per trait) at plot column `c`, range `r`.
fn trait_reading(id: &str, c: usize, r: usize, kind: &str, name: &str) -> Value {
    let scale = match name {
        "plant_width" => 0.2,
        "plant_count" => 3.0,
        _ => 1.0,
    };
    json!({"measurement_id": id, "plot_id": plot_id(c, r), "kind": kind,
        "value": scale * truth(c, r), "trait": name})
}

/// Heterotopic readings: every non-holdout plot has its height, every other one its width, every
/// third its count.
fn mixed_readings() -> Vec<Value> {
    let mut out = Vec::new();
    for c in 0..COLUMNS {
        for r in 1..=RANGES {
            if test_holdout(c, r) {
                continue;
            }
            let k = c * RANGES + r;
            out.push(trait_reading(
                &format!("h{k}"),
                c,
                r,
                "static",
                "plant_height",
            ));
            if k.is_multiple_of(2) {
                out.push(trait_reading(
                    &format!("w{k}"),
                    c,
                    r,
                    "mobile",
                    "plant_width",
                ));
            }
            if k.is_multiple_of(3) {
                out.push(trait_reading(
                    &format!("n{k}"),
                    c,
                    r,
                    "static",
                    "plant_count",
                ));
            }
        }
    }
    out
}

async fn measurement_count(api: &Api, id: &str) -> i64 {
    api.field(id).await["measurement_count"].as_i64().unwrap()
}

async fn a_three_trait_field_stores_and_lists_readings_per_trait(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, created) = api.create_field(&trait_field(true)).await;
        assert_eq!(created["traits"], three_traits());
        assert_eq!(api.field(&id).await["traits"], three_traits());
        let batch = mixed_readings();
        let n = batch.len() as u64;
        assert_eq!(api.ingest(&id, Value::Array(batch.clone())).await, (n, 0, 1));
        let stored = api.all_measurements(&id, 7).await;
        let traits: Vec<(&str, &str)> = stored
            .iter()
            .map(|m| (m["measurement_id"].as_str().unwrap(), m["trait"].as_str().unwrap()))
            .collect();
        let sent: Vec<(&str, &str)> = batch
            .iter()
            .map(|m| (m["measurement_id"].as_str().unwrap(), m["trait"].as_str().unwrap()))
            .collect();
        assert_eq!(traits, sent);
        // The model answers on the catch-up of every trait's readings.
        let resp = api.post_json(&format!("/v1/fields/{id}/predict"), &json!({})).await;
        let predicted = api.expect_status(resp, StatusCode::OK, "predict").await;
        assert!(!predicted["predictions"].as_array().unwrap().is_empty());

        // A field created without traits has the one trait `value`; its readings may name it.
        let (plain, detail) = api.create_field(&test_field(true)).await;
        assert_eq!(detail["traits"], json!([{"name": "value"}]));
        let named = json!([{"plot_id": plot_id(0, 1), "kind": "static", "value": 1.0, "trait": "value"},
            {"plot_id": plot_id(0, 2), "kind": "static", "value": 2.0}]);
        assert_eq!(api.ingest(&plain, named).await.0, 2);
        let stored = api.all_measurements(&plain, 10).await;
        assert!(stored.iter().all(|m| m["trait"] == "value"), "{stored:?}");
        app.stop().await;
    })
    .await;
}

async fn predict(api: &Api, id: &str, body: Value) -> Value {
    let resp = api
        .post_json(&format!("/v1/fields/{id}/predict"), &body)
        .await;
    api.expect_status(resp, StatusCode::OK, "predict").await
}

/// (trait, plot id) -> posterior mean of a prediction response.
fn means(answer: &Value) -> std::collections::BTreeMap<(String, String), f64> {
    answer["predictions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            let key = (
                p["trait"].as_str().unwrap().to_string(),
                p["plot_id"].as_str().unwrap().to_string(),
            );
            (key, p["mean"].as_f64().unwrap())
        })
        .collect()
}

async fn a_three_trait_field_fits_predicts_and_maps_each_trait(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&trait_field(false)).await;
        api.ingest(&id, Value::Array(mixed_readings())).await;
        // Fitting learns every trait's hyperparameters, each on its own readings.
        let resp = api.post_json(&format!("/v1/fields/{id}/fit"), &json!({"restarts": 2})).await;
        let fit = api.expect_status(resp, StatusCode::OK, "fit").await;
        let own = &fit["hyperparameters"]["traits"];
        for name in ["plant_height", "plant_width", "plant_count"] {
            assert!(own[name]["outputscale"].as_f64().unwrap() > 0.0, "{fit}");
        }
        assert_eq!(fit["hyperparameters"]["outputscale"], own["plant_height"]["outputscale"]);
        assert_ne!(own["plant_count"]["outputscale"], own["plant_width"]["outputscale"]);
        assert_eq!(api.field(&id).await["gp"], fit["hyperparameters"]);

        // Every trait of every plot, each prediction naming its trait; each trait on its own scale.
        let all = means(&predict(&api, &id, json!({})).await);
        assert_eq!(all.len(), 3 * COLUMNS * RANGES);
        let at = |name: &str| all[&(name.to_string(), plot_id(1, 2))];
        let height = truth(1, 2);
        assert!((at("plant_height") - height).abs() < 0.5, "{all:?}");
        assert!((at("plant_width") - 0.2 * height).abs() < 0.5, "{all:?}");
        assert!((at("plant_count") - 3.0 * height).abs() < 3.0, "{all:?}");
        // `traits` filters; the answers are the same.
        let some = predict(&api, &id, json!({"traits": ["plant_count", "plant_width"], "plot_ids": [plot_id(1, 2)]})).await;
        let some = means(&some);
        assert_eq!(some.keys().map(|k| k.0.as_str()).collect::<Vec<_>>(), ["plant_count", "plant_width"]);
        for (key, mean) in &some {
            assert!((mean - all[key]).abs() < 1e-9, "{key:?}");
        }
        // Truth by trait, then plot: an error per trait, `mae` their mean.
        let truth_body = json!({"plant_height": {plot_id(0, 6): truth(0, 6), plot_id(3, 1): truth(3, 1)},
            "plant_width": {plot_id(0, 6): 0.2 * truth(0, 6)}});
        let scored = predict(&api, &id, json!({"plot_ids": [], "truth": truth_body})).await;
        let by_trait = scored["mae_by_trait"].as_object().unwrap();
        assert_eq!(by_trait.keys().collect::<Vec<_>>(), ["plant_height", "plant_width"]);
        let h = (all[&("plant_height".into(), plot_id(0, 6))] - truth(0, 6)).abs()
            + (all[&("plant_height".into(), plot_id(3, 1))] - truth(3, 1)).abs();
        assert!((by_trait["plant_height"].as_f64().unwrap() - h / 2.0).abs() < 1e-9);
        let mean = (by_trait["plant_height"].as_f64().unwrap() + by_trait["plant_width"].as_f64().unwrap()) / 2.0;
        assert!((scored["mae"].as_f64().unwrap() - mean).abs() < 1e-12, "{scored}");
        for (body, pointer) in [
            (json!({"traits": ["leaf_area"]}), "/traits/0"),
            (json!({"truth": {plot_id(0, 6): 1.0}}), "/truth/c0r6"),
            (json!({"truth": {"plant_width": {"zz": 1.0}}}), "/truth/plant_width/zz"),
        ] {
            let resp = api.post_json(&format!("/v1/fields/{id}/predict"), &body).await;
            assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
        }

        // The map draws one trait at a time (the first by default), each its own picture.
        let mut tags = Vec::new();
        for query in ["", "?trait=plant_height", "?trait=plant_count&layer=samples", "?trait=plant_width&scale=fixed"] {
            let resp = api.get(&format!("/v1/fields/{id}/map.svg{query}")).await;
            assert_eq!(resp.status(), StatusCode::OK, "{query}");
            tags.push(resp.headers()["etag"].to_str().unwrap().to_string());
            let svg = resp.text().await.unwrap();
            assert!(svg.starts_with("<svg") && !svg.contains("NaN"), "{query}");
        }
        tags.sort();
        tags.dedup();
        assert_eq!(tags.len(), 4, "each query its own tag");
        let resp = api.get(&format!("/v1/fields/{id}/map.svg?trait=leaf_area")).await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/trait")).await;
        plans_measure_the_joint_traits(&api, &api.field(&id).await["gp"]).await;
        app.stop().await;
    })
    .await;
}

/// The multi-task model of [`trait_field`]: B correlating height and width, a nugget and a mean
/// per trait.
fn multitask_gp() -> Value {
    let mut gp = test_gp(true);
    gp["model"] = json!("multitask");
    gp["nugget"] = json!([0.01, 0.001, 0.1]);
    gp["mean"] = json!(["data", "data", 30.0]);
    gp["coregionalization"] = json!([[1.0, 0.8, 0.0], [0.8, 1.0, 0.0], [0.0, 0.0, 1.0]]);
    gp
}

async fn a_multitask_field_shares_what_it_learns_across_traits(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let mut body = trait_field(false);
        body["gp"] = multitask_gp();
        let (id, created) = api.create_field(&body).await;
        assert_eq!(created["gp"]["model"], "multitask");
        for member in ["coregionalization", "nugget", "mean"] {
            assert_eq!(created["gp"][member], multitask_gp()[member], "{member}");
        }
        // Heights everywhere but c2r3; no width there either.
        let far = (2, 3);
        let heights: Vec<Value> = (0..COLUMNS)
            .flat_map(|c| (1..=RANGES).map(move |r| (c, r)))
            .filter(|&(c, r)| (c, r) != far && !test_holdout(c, r))
            .map(|(c, r)| trait_reading(&format!("h{c}-{r}"), c, r, "static", "plant_height"))
            .collect();
        api.ingest(&id, Value::Array(heights)).await;
        let width_at = |answer: &Value| means(answer)[&("plant_width".to_string(), plot_id(far.0, far.1))];
        let one = json!({"plot_ids": [plot_id(far.0, far.1)], "traits": ["plant_width"]});
        let before = width_at(&predict(&api, &id, one.clone()).await);
        // A high height at c2r3 raises the (correlated) width there, not the count.
        let tall = json!({"plot_id": plot_id(far.0, far.1), "kind": "static", "value": 100.0, "trait": "plant_height"});
        api.ingest(&id, json!([tall])).await;
        let after = width_at(&predict(&api, &id, one).await);
        assert!(after > before + 1.0, "width {before} -> {after}");

        // Fitting learns B (rank 1 here) with the kernel; it is stored and answered.
        let readings = mixed_readings();
        api.ingest(&id, Value::Array(readings)).await;
        let resp = api
            .post_json(&format!("/v1/fields/{id}/fit"), &json!({"restarts": 1, "max_iterations": 50, "rank": 2}))
            .await;
        let fit = api.expect_status(resp, StatusCode::OK, "fit").await;
        let gp = &fit["hyperparameters"];
        assert_eq!((gp["model"].as_str(), gp["rank"].as_u64()), (Some("multitask"), Some(2)));
        let b = gp["coregionalization"].as_array().unwrap();
        assert_eq!(b.len(), 3);
        assert_eq!(b[0][1], b[1][0], "B is symmetric");
        assert_eq!(gp["nugget"].as_array().map(Vec::len), Some(3), "a nugget per trait");
        assert_eq!(gp["mean"], multitask_gp()["mean"]);
        assert!(fit["log_marginal_likelihood"].as_f64().unwrap().is_finite());
        assert_eq!(api.field(&id).await["gp"], *gp);
        let all = predict(&api, &id, json!({})).await;
        assert_eq!(all["predictions"].as_array().unwrap().len(), 3 * COLUMNS * RANGES);
        let resp = api.get(&format!("/v1/fields/{id}/map.svg?trait=plant_count")).await;
        assert_eq!(resp.status(), StatusCode::OK);
        plans_measure_the_joint_traits(&api, &api.field(&id).await["gp"]).await;
        app.stop().await;
    })
    .await;
}

/// Plans on a 3-trait field with hyperparameters `gp` and every fourth of the mixed readings:
/// every trait by default, a subset with `measures`, weights per trait; bad trait sets are 422s
/// with a pointer and store no plan.
async fn plans_measure_the_joint_traits(api: &Api, gp: &Value) {
    let mut body = trait_field(false);
    body["gp"] = gp.clone();
    let (id, _) = api.create_field(&body).await;
    let id = id.as_str();
    let some: Vec<Value> = mixed_readings().into_iter().step_by(4).collect();
    api.ingest(id, Value::Array(some)).await;
    let plan = |extra: Value| {
        let mut body = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 3, "slack": 2, "corridors": "shared",
            "territory": "field"});
        for (k, v) in extra.as_object().unwrap() {
            body[k] = v.clone();
        }
        body
    };
    let url = format!("/v1/fields/{id}/plan");
    let resp = api.post_json(&url, &plan(json!({}))).await;
    let all = api.expect_status(resp, StatusCode::OK, "joint plan").await;
    assert_eq!(
        all["measures"],
        json!(["plant_height", "plant_width", "plant_count"])
    );
    assert_eq!(all["static_plots"].as_array().unwrap().len(), 3);
    assert!(all["score"].as_f64().unwrap().is_finite());
    let resp = api
        .post_json(&url, &plan(json!({"measures": ["plant_count", "plant_width"], "weights": {"plant_count": 2.5}})))
        .await;
    let two = api.expect_status(resp, StatusCode::OK, "two traits").await;
    assert_eq!(two["measures"], json!(["plant_width", "plant_count"]));
    let resp = api
        .post_json(&url, &plan(json!({"measures": ["plant_width"]})))
        .await;
    let one = api.expect_status(resp, StatusCode::OK, "one trait").await;
    assert_eq!(one["measures"], json!(["plant_width"]));
    let before = stored_plans(api, id).await;
    assert_eq!(before, 3);
    for (extra, at) in [
        (json!({"measures": ["plant_mass"]}), "/measures/0"),
        (
            json!({"measures": ["plant_width", "plant_width"]}),
            "/measures/1",
        ),
        (json!({"measures": []}), "/measures"),
        (
            json!({"weights": {"plant/mass": 1.0}}),
            "/weights/plant~1mass",
        ),
        (
            json!({"measures": ["plant_width"], "weights": {"plant_count": 1.0}}),
            "/weights/plant_count",
        ),
        (
            json!({"weights": {"plant_width": 0.0}}),
            "/weights/plant_width",
        ),
        (
            json!({"weights": {"plant_width": -1.0}}),
            "/weights/plant_width",
        ),
    ] {
        let resp = api.post_json(&url, &plan(extra.clone())).await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(at)).await;
    }
    assert_eq!(
        stored_plans(api, id).await,
        before,
        "a refused plan stores nothing"
    );
}

async fn stored_plans(api: &Api, id: &str) -> usize {
    let resp = api
        .get(&format!("/v1/fields/{id}/plans?status=all&limit=100"))
        .await;
    api.expect_status(resp, StatusCode::OK, "plans").await["plans"]
        .as_array()
        .unwrap()
        .len()
}

async fn bad_traits_are_refused_with_a_pointer_and_store_nothing(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let many: Vec<Value> = (0..17).map(|i| json!({"name": format!("t{i}")})).collect();
        let bad_fields = [
            (json!([]), "/traits"),
            (Value::Array(many), "/traits"),
            (json!([{"name": "a"}, {"name": "a"}]), "/traits/1/name"),
            (json!([{"name": " "}]), "/traits/0/name"),
            (json!([{"name": "a", "unit": ""}]), "/traits/0/unit"),
            (
                json!([{"name": "a"}, {"name": "b", "noise": {"static_std": 0.0, "mobile_std": 1.0}}]),
                "/traits/1/noise/static_std",
            ),
        ];
        for (traits, pointer) in bad_fields {
            let mut body = test_field(true);
            body["traits"] = traits;
            let resp = api.post_json("/v1/fields", &body).await;
            assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
        }
        let own_gp = |name: &str, own: Value| {
            let mut body = trait_field(true);
            body["gp"]["traits"] = json!({ name: own });
            body
        };
        let bad_gps = [
            (own_gp("leaf_area", test_gp(true)), "/gp/traits"),
            (
                own_gp("plant_width", json!({"outputscale": 1.0, "lengthscales": [0.0, 1.0], "nugget": 0.0})),
                "/gp/traits/plant_width/lengthscales/0",
            ),
            (
                own_gp("plant_count", json!({"outputscale": 1.0, "lengthscales": [1.0], "nugget": 0.0})),
                "/gp/traits/plant_count/lengthscales",
            ),
            (
                own_gp("plant_count", json!({"outputscale": 1.0, "lengthscales": [1.0, 1.0], "nugget": 0.0,
                    "traits": {"plant_count": test_gp(true)}})),
                "/gp/traits/plant_count/traits",
            ),
        ];
        let multitask = |member: &str, value: Value| {
            let mut body = trait_field(true);
            body["gp"] = multitask_gp();
            body["gp"][member] = value;
            body
        };
        let bad_gps = bad_gps.into_iter().chain([
            (multitask("coregionalization", json!([[1.0, 0.9], [0.9, 1.0]])), "/gp/coregionalization"),
            (
                multitask("coregionalization", json!([[1.0, 0.0, 0.0], [0.0, 1.0], [0.0, 0.0, 1.0]])),
                "/gp/coregionalization/1",
            ),
            (
                multitask("coregionalization", json!([[1.0, 2.0, 0.0], [2.0, 1.0, 0.0], [0.0, 0.0, 1.0]])),
                "/gp/coregionalization",
            ),
            (
                multitask("coregionalization", json!([[1.0, 0.5, 0.0], [0.4, 1.0, 0.0], [0.0, 0.0, 1.0]])),
                "/gp/coregionalization",
            ),
            (multitask("rank", json!(4)), "/gp/rank"),
            (multitask("nugget", json!([0.1, 0.1])), "/gp/nugget"),
            (multitask("nugget", json!([0.1, -1.0, 0.1])), "/gp/nugget"),
            (multitask("mean", json!([1.0, "data"])), "/gp/mean"),
            (
                {
                    let mut body = trait_field(true);
                    body["gp"]["nugget"] = json!([0.1, 0.1, 0.1]);
                    body
                },
                "/gp/nugget",
            ),
        ]);
        for (body, pointer) in bad_gps {
            let resp = api.post_json("/v1/fields", &body).await;
            assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
        }
        let listed = api.json_ok(api.get("/v1/fields").await).await;
        assert_eq!(listed["fields"], json!([]), "no field was stored");

        let (id, _) = api.create_field(&trait_field(true)).await;
        let ok = trait_reading("ok", 0, 1, "static", "plant_height");
        let mut unnamed = trait_reading("unnamed", 0, 2, "static", "plant_height");
        unnamed.as_object_mut().unwrap().remove("trait");
        let bad_batches = [
            (
                json!([ok, trait_reading("x", 0, 2, "static", "leaf_area")]),
                "/measurements/1/trait",
            ),
            (json!([unnamed, ok]), "/measurements/0/trait"),
            (json!([ok, trait_reading("v", 0, 2, "static", "value")]), "/measurements/1/trait"),
        ];
        for (batch, pointer) in bad_batches {
            let resp = api.post_measurements(&id, batch).await;
            let problem = assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some(pointer)).await;
            assert!(problem["detail"].as_str().unwrap().contains("trait"), "{problem}");
        }
        assert_eq!(measurement_count(&api, &id).await, 0, "no batch stored anything");

        let (plain, _) = api.create_field(&test_field(true)).await;
        let other = trait_reading("h", 0, 1, "static", "plant_height");
        let resp = api.post_measurements(&plain, json!([other])).await;
        assert_problem(resp, StatusCode::UNPROCESSABLE_ENTITY, Some("/measurements/0/trait")).await;
        assert_eq!(measurement_count(&api, &plain).await, 0);
        app.stop().await;
    })
    .await;
}

/// The README's traits block runs as written: the readings are stored, B3's width follows its
/// height, the fit learns B of rank 2 and the map of one trait is drawn.
#[test]
fn readme_traits_block_runs() {
    let block = crate::walkthrough::readme_sh_block("## Several traits per field");
    let run = crate::walkthrough::run_readme_block(&block, "traits.db");
    let [ingest, predicted, fit, joint, width_only] = &run.printed[..] else {
        panic!("five answers expected: {}", run.stdout);
    };
    assert_eq!(
        joint["measures"],
        json!(["plant_height", "plant_width", "plant_count"])
    );
    assert_eq!(joint["static_plots"].as_array().map(Vec::len), Some(2));
    assert_eq!(width_only["measures"], json!(["plant_width"]));
    assert_eq!(width_only["plan_id"], json!(2));
    assert_eq!(
        ingest,
        &json!({"accepted": 6, "duplicates": 0, "version": 1})
    );
    let width = &predicted["predictions"][0];
    assert_eq!(
        (&width["plot_id"], &width["trait"]),
        (&json!("B3"), &json!("plant_width"))
    );
    // B3's height (131) is above the heights' mean, and width follows it (B[0][1] > 0).
    let mean = width["mean"].as_f64().unwrap();
    assert!(mean > (9.1 + 8.7) / 2.0, "width at B3 {mean}");
    let gp = &fit["hyperparameters"];
    assert_eq!(
        (&gp["model"], &gp["rank"]),
        (&json!("multitask"), &json!(2))
    );
    let svg = std::fs::read_to_string(run.work.join("width.svg")).unwrap();
    assert!(
        svg.starts_with("<svg") && svg.contains("plant_width"),
        "the map of the width"
    );
}
