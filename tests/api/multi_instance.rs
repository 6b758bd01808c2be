//! Several service instances on one PostgreSQL database (DESIGN.md 7.1, issue 7): real
//! `phenoplan serve` child processes, each with its own port and its own session cache, all on
//! one fresh throwaway database.
//!
//! Checked: concurrent writes to one field through two instances get gap-free, strictly
//! increasing versions and lose or duplicate nothing; both instances (and a fresh third one)
//! then list the same readings and give the same predictions; `If-Match` with a version another
//! instance has moved past is a 412; a delete through one instance is a 404 on the other at once;
//! a fit done through one instance is what the other uses.
//! Every test needs PHENOPLAN_TEST_POSTGRES and has `postgres` in its name, so nextest's default
//! profile counts them as skipped and `--profile postgres` runs them (`.config/nextest.toml`).
//! Here too: predict responses compared up to rounding, and the in-process reference model.

use std::collections::{BTreeMap, HashMap, HashSet};

use phenoplan::fusion::{MeasurementKind, Reading};
use phenoplan::session::{FieldConfig, FieldSession};
use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::{
    Api, Backend, COLUMNS, ChildServer, RANGES, plot_id, rows_ranges_field, test_gp, truth,
    with_database,
};

/// One named `phenoplan serve` process (killed when dropped) and its client.
struct Instance {
    /// Kept for its lifetime: the process ends with the instance.
    _server: ChildServer,
    api: Api,
}

impl std::ops::Deref for Instance {
    type Target = Api;

    fn deref(&self) -> &Api {
        &self.api
    }
}

impl Instance {
    /// Starts the real binary on `database`; instances started in one `tokio::join!` start at
    /// the same time.
    async fn start(name: &str, database: &str) -> Instance {
        let server = ChildServer::start(database, &[]).await;
        let api = server.api().named(name);
        Instance {
            _server: server,
            api,
        }
    }

    /// Instances "A" and "B" on `database`, started at the same time.
    async fn pair(database: &str) -> (Instance, Instance) {
        tokio::join!(
            Instance::start("A", database),
            Instance::start("B", database)
        )
    }

    /// POST `body`, with `If-Match: <version>` when given.
    async fn post(&self, path: &str, body: &Value, if_match: Option<i64>) -> reqwest::Response {
        match if_match {
            Some(v) => self.post_json_if_match(path, body, &v.to_string()).await,
            None => self.post_json(path, body).await,
        }
    }

    /// `POST /predict` for all plots; must succeed.
    async fn predict(&self, field: &str, if_match: Option<i64>) -> Prediction {
        let resp = self
            .post(&format!("/v1/fields/{field}/predict"), &json!({}), if_match)
            .await;
        Prediction::from_json(&self.expect_status(resp, StatusCode::OK, "predict").await)
    }
}

/// The 4 x 6 test layout with only c3r1 held out; with `gp` the hyperparameters are given,
/// else it must be fitted first.
fn shared_field(gp: bool) -> Value {
    let mut field = rows_ranges_field("shared field", COLUMNS, RANGES, 3, |c, r| {
        c == COLUMNS - 1 && r == 1
    });
    if gp {
        field["gp"] = test_gp(true);
    }
    field
}

/// Reading `i` of batch `b` of client `k`: a deterministic plot, kind and offset from the truth.
fn client_reading(k: usize, b: usize, i: usize) -> Value {
    let n = k * 97 + b * 5 + i;
    let (c, r) = (n % COLUMNS, 1 + (n / COLUMNS) % RANGES);
    let kind = if n.is_multiple_of(3) {
        "static"
    } else {
        "mobile"
    };
    let offset = ((n * 37) % 11) as f64 * 0.05 - 0.25;
    json!({"measurement_id": format!("k{k}-b{b}-i{i}"), "plot_id": plot_id(c, r), "kind": kind,
           "value": truth(c, r) + offset, "robot_id": format!("robot-{k}")})
}

const BATCHES: usize = 20;
const PER_BATCH: usize = 5;

fn client_batch(k: usize, b: usize) -> Value {
    (0..PER_BATCH).map(|i| client_reading(k, b, i)).collect()
}

/// Client `k` writes its batches through `inst`, each followed by a predict on the same
/// instance that must already reflect the batch; returns the acknowledged version per batch and
/// the predictions seen.
async fn write_batches(inst: &Instance, field: &str, k: usize) -> (Vec<i64>, Vec<Prediction>) {
    let mut versions = Vec::with_capacity(BATCHES);
    let mut predictions = Vec::with_capacity(BATCHES);
    for b in 0..BATCHES {
        let (accepted, duplicates, version) = inst.ingest(field, client_batch(k, b)).await;
        assert_eq!(
            (accepted, duplicates),
            (PER_BATCH as u64, 0),
            "client {k} batch {b}"
        );
        if let Some(&last) = versions.last() {
            assert!(version > last, "client {k}: version {version} after {last}");
        }
        versions.push(version);
        let seen = inst.predict(field, None).await;
        assert!(
            seen.version >= version,
            "client {k}: predict on {} at version {} after its write acked {version}",
            inst.name,
            seen.version
        );
        predictions.push(seen);
    }
    (versions, predictions)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_concurrent_writers_on_two_instances_agree() {
    with_database(Backend::Postgres, |url| async move {
        // Both start at once on the fresh database: the migrations must apply exactly once.
        let (a, b) = Instance::pair(&url).await;
        let (id, _) = a.create_field(&shared_field(true)).await;
        // B builds its cached session at version 0 before anyone writes.
        assert_eq!(b.predict(&id, None).await.version, 0);

        let ((va, pred_a), (vb, pred_b)) =
            tokio::join!(write_batches(&a, &id, 0), write_batches(&b, &id, 1));
        let total = (2 * BATCHES) as i64;
        let mut all: Vec<i64> = va.iter().chain(&vb).copied().collect();
        all.sort_unstable();
        assert_eq!(
            all,
            (1..=total).collect::<Vec<_>>(),
            "versions must be 1..={total}, each once"
        );

        // Retries through the other instance are recognised as duplicates.
        assert_eq!(
            b.ingest(&id, client_batch(0, 7)).await,
            (0, PER_BATCH as u64, total)
        );
        assert_eq!(
            a.ingest(&id, client_batch(1, 12)).await,
            (0, PER_BATCH as u64, total)
        );

        for inst in [&a, &b] {
            let f = inst.field(&id).await;
            assert_eq!(f["version"], total, "{}: {f}", inst.name);
            assert_eq!(
                f["measurement_count"],
                2 * BATCHES * PER_BATCH,
                "{}",
                inst.name
            );
        }

        let on_a = a.all_measurements(&id, 7).await;
        let on_b = b.all_measurements(&id, 13).await;
        assert_eq!(on_a, on_b, "the instances list different readings");
        assert_eq!(on_a.len(), 2 * BATCHES * PER_BATCH);
        let ack: HashMap<String, i64> = [(0, &va), (1, &vb)]
            .into_iter()
            .flat_map(|(k, vs)| {
                vs.iter()
                    .enumerate()
                    .map(move |(b, &v)| (format!("k{k}-b{b}-"), v))
            })
            .collect();
        let mut seen = HashSet::new();
        let mut last_seq = 0;
        for m in &on_a {
            let mid = m["measurement_id"].as_str().expect("measurement_id");
            assert!(seen.insert(mid.to_string()), "reading {mid} listed twice");
            let seq = m["seq"].as_i64().expect("seq");
            assert!(seq > last_seq, "seq {seq} after {last_seq}");
            last_seq = seq;
            let prefix = &mid[..=mid.rfind('-').expect("id shape")];
            assert_eq!(
                m["version"], ack[prefix],
                "reading {mid} has another version than its batch's ack"
            );
            let (k, rest) = mid[1..].split_once("-b").expect("id shape");
            let (b, i) = rest.split_once("-i").expect("id shape");
            let sent = client_reading(k.parse().unwrap(), b.parse().unwrap(), i.parse().unwrap());
            for key in ["plot_id", "kind", "robot_id"] {
                assert_eq!(m[key], sent[key], "reading {mid}: {key}");
            }
            // (serde_json without `float_roundtrip` may parse a decimal 1 ulp off.)
            let (got, want) = (
                m["value"].as_f64().unwrap(),
                sent["value"].as_f64().unwrap(),
            );
            assert!(
                (got - want).abs() <= 4.0 * f64::EPSILON * want.abs(),
                "reading {mid}: value {got} vs {want}"
            );
        }
        assert_eq!(seen.len(), 2 * BATCHES * PER_BATCH);

        // Every instance's model reflects all readings: A and B (incremental catch-up) agree
        // with C, which replays the whole field from scratch.
        let pa = a.predict(&id, None).await;
        let pb = b.predict(&id, None).await;
        assert_eq!(pa.version, total);
        assert_eq!(pa.by_plot.len(), COLUMNS * RANGES);
        let c = Instance::start("C", &url).await;
        let pc = c.predict(&id, None).await;
        pa.assert_matches(&pb, "A vs B");
        pa.assert_matches(&pc, "A vs fresh C");
        // With 200 readings the posterior at a well-read plot is near the truth, not the prior.
        // (c2r2 got 8 static readings.)
        let (mean, variance) = pc.by_plot[&plot_id(2, 2)];
        assert!(
            (mean - truth(2, 2)).abs() < 0.5 && variance < 0.1,
            "c2r2: ({mean}, {variance})"
        );

        // Every answer given while the other instance was writing reflected exactly the
        // readings up to the version it reported: no missed batch, none from a later version.
        let detail = a.field(&id).await;
        for (inst, seen) in [("A", &pred_a), ("B", &pred_b)] {
            for p in seen {
                let want = reference_prediction(&detail, &on_a, p.version);
                if let Some(diff) = p.difference(&want) {
                    let reflects: Vec<i64> = (0..=total)
                        .filter(|&v| p.difference(&reference_prediction(&detail, &on_a, v)).is_none())
                        .collect();
                    panic!(
                        "{inst} answered for version {} with a posterior that is not that version's \
                         ({diff}); it matches the readings up to version(s) {reflects:?}",
                        p.version
                    );
                }
            }
        }
        pa.assert_matches(
            &reference_prediction(&detail, &on_a, total),
            "A vs in-process replay",
        );

        // A plan on either instance is made against the final version.
        let plan = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 2, "slack": 0});
        for inst in [&a, &b, &c] {
            let resp = inst
                .post(&format!("/v1/fields/{id}/plan"), &plan, Some(total))
                .await;
            let body = inst.expect_status(resp, StatusCode::OK, "plan").await;
            assert_eq!(body["version"], total, "{}: {body}", inst.name);
        }
    })
    .await;
}

/// A 412 problem+json naming the versions.
async fn assert_stale(inst: &Instance, resp: reqwest::Response, what: &str) {
    let content_type = resp
        .headers()
        .get("content-type")
        .and_then(|v| v.to_str().ok())
        .unwrap_or_default()
        .to_string();
    let body = inst
        .expect_status(resp, StatusCode::PRECONDITION_FAILED, what)
        .await;
    assert_eq!(content_type, "application/problem+json", "{what}");
    assert_eq!(body["status"], 412, "{what}: {body}");
    assert!(
        body["detail"].as_str().is_some_and(|d| !d.is_empty()),
        "{what}: {body}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_if_match_with_a_version_another_instance_moved_past_is_412_and_deletes_are_seen()
{
    with_database(Backend::Postgres, |url| async move {
        let (a, b) = Instance::pair(&url).await;
        let (id, _) = a.create_field(&shared_field(true)).await;
        let (_, _, v1) = a.ingest(&id, client_batch(0, 0)).await;
        assert_eq!(v1, 1);
        // B's client sees version 1 and predicts against it.
        assert_eq!(b.predict(&id, None).await.version, v1);
        assert_eq!(b.predict(&id, Some(v1)).await.version, v1);

        // Another robot writes through A: B's client is now stale, on predict and on plan.
        let (_, _, v2) = a.ingest(&id, client_batch(0, 1)).await;
        assert_eq!(v2, 2);
        let predict = format!("/v1/fields/{id}/predict");
        let plan_path = format!("/v1/fields/{id}/plan");
        let plan = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 2});
        assert_stale(
            &b,
            b.post(&predict, &json!({}), Some(v1)).await,
            "stale predict",
        )
        .await;
        assert_stale(&b, b.post(&plan_path, &plan, Some(v1)).await, "stale plan").await;
        // A version from the future is not current either.
        assert_stale(
            &b,
            b.post(&predict, &json!({}), Some(v2 + 1)).await,
            "future predict",
        )
        .await;
        let plans_before = b.field(&id).await["plan_count"].clone();

        // With the current version both instances answer, and plan identically.
        assert_eq!(b.predict(&id, Some(v2)).await.version, v2);
        let resp = b.post(&plan_path, &plan, Some(v2)).await;
        let plan_b = b.expect_status(resp, StatusCode::OK, "plan on B").await;
        let resp = a.post(&plan_path, &plan, Some(v2)).await;
        let plan_a = a.expect_status(resp, StatusCode::OK, "plan on A").await;
        assert_eq!(plan_b["version"], v2);
        for key in ["static_plots", "path", "observations", "length"] {
            assert_eq!(plan_a[key], plan_b[key], "plans differ in {key}");
        }
        // The refused plans were not stored; the two accepted ones were.
        let plans_after = b.field(&id).await["plan_count"]
            .as_i64()
            .expect("plan_count");
        assert_eq!(plans_after, plans_before.as_i64().expect("plan_count") + 2);

        // A fit through A moves the version too.
        let resp = a
            .post(
                &format!("/v1/fields/{id}/fit"),
                &json!({"restarts": 1}),
                None,
            )
            .await;
        let fit = a.expect_status(resp, StatusCode::OK, "fit on A").await;
        let v3 = fit["version"].as_i64().expect("fit version");
        assert_eq!(v3, v2 + 1);
        assert_stale(
            &b,
            b.post(&predict, &json!({}), Some(v2)).await,
            "predict after fit",
        )
        .await;
        assert_eq!(b.predict(&id, Some(v3)).await.version, v3);

        // A delete through A is seen by B at once, although B has the field cached.
        let resp = a.delete(&format!("/v1/fields/{id}")).await;
        assert!(resp.status().is_success(), "delete on A: {}", resp.status());
        let gone = [
            b.get(&format!("/v1/fields/{id}")).await,
            b.post(&predict, &json!({}), None).await,
            b.post(&plan_path, &plan, None).await,
            b.post(
                &format!("/v1/fields/{id}/measurements"),
                &json!({"measurements": client_batch(0, 2)}),
                None,
            )
            .await,
        ];
        for resp in gone {
            assert_eq!(
                resp.status(),
                StatusCode::NOT_FOUND,
                "B after the delete: {}",
                resp.text().await.unwrap_or_default()
            );
        }
    })
    .await;
}

/// Static readings of every plot and a mobile pass over column 1, all sent to `inst`.
async fn survey(inst: &Instance, field: &str) -> i64 {
    let mut readings = Vec::new();
    for c in 0..COLUMNS {
        for r in 1..=RANGES {
            let wobble = ((c * 7 + r * 3) % 5) as f64 * 0.1 - 0.2;
            readings.push(
                json!({"measurement_id": format!("s-{c}-{r}"), "plot_id": plot_id(c, r),
                                 "kind": "static", "value": truth(c, r) + wobble}),
            );
        }
    }
    for r in 1..=RANGES {
        readings.push(
            json!({"measurement_id": format!("m-1-{r}"), "plot_id": plot_id(1, r),
                             "kind": "mobile", "value": truth(1, r) - 0.3}),
        );
    }
    inst.ingest(field, Value::Array(readings)).await.2
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn postgres_a_fit_through_one_instance_is_used_by_the_other() {
    with_database(Backend::Postgres, |url| async move {
        let (a, b) = Instance::pair(&url).await;
        let (id, _) = a.create_field(&shared_field(false)).await;
        let v1 = survey(&a, &id).await;
        // B caches the unfitted session: it cannot predict yet.
        let resp = b
            .post(&format!("/v1/fields/{id}/predict"), &json!({}), None)
            .await;
        let status = resp.status();
        let body = resp.text().await.expect("body");
        assert!(
            status == StatusCode::CONFLICT || status == StatusCode::UNPROCESSABLE_ENTITY,
            "unfitted predict on B: {status} {body}"
        );
        assert_eq!(b.field(&id).await["fitted"], false);

        let resp = a
            .post(
                &format!("/v1/fields/{id}/fit"),
                &json!({"restarts": 1, "seed": 5}),
                None,
            )
            .await;
        let fit = a.expect_status(resp, StatusCode::OK, "fit on A").await;
        let version = fit["version"].as_i64().expect("fit version");
        assert_eq!(version, v1 + 1);
        let hyper = &fit["hyperparameters"];
        assert!(
            fit["log_marginal_likelihood"]
                .as_f64()
                .is_some_and(f64::is_finite),
            "{fit}"
        );

        // B reports and uses exactly those hyperparameters.
        let detail = b.field(&id).await;
        assert_eq!(detail["fitted"], true);
        assert_eq!(detail["version"], version);
        assert_eq!(&detail["gp"], hyper, "B's field detail vs A's fit");
        let pb = b.predict(&id, Some(version)).await;
        let pa = a.predict(&id, Some(version)).await;
        pa.assert_matches(&pb, "after the fit, A vs B");
        let c = Instance::start("C", &url).await;
        pa.assert_matches(&c.predict(&id, None).await, "after the fit, A vs fresh C");
        // The fitted model is not the creation-time prior: it learnt the field's scale.
        let (mean, _) = pb.by_plot[&plot_id(2, 4)];
        assert!(
            (mean - truth(2, 4)).abs() < 0.5,
            "c2r4 mean {mean} vs truth {}",
            truth(2, 4)
        );

        // A second fit through B with other options is picked up by A in turn.
        let resp = b
            .post(
                &format!("/v1/fields/{id}/fit"),
                &json!({"restarts": 1, "fix_nugget": 0.05}),
                None,
            )
            .await;
        let refit = b.expect_status(resp, StatusCode::OK, "fit on B").await;
        assert_eq!(refit["version"], version + 1);
        let nugget = refit["hyperparameters"]["nugget"].as_f64().expect("nugget");
        assert!(
            (nugget - 0.05).abs() < 1e-12,
            "fix_nugget 0.05 gave nugget {nugget}"
        );
        assert_eq!(&a.field(&id).await["gp"], &refit["hyperparameters"]);
        let pa = a.predict(&id, None).await;
        assert_eq!(pa.version, version + 1);
        pa.assert_matches(&b.predict(&id, None).await, "after the refit, A vs B");
        pa.assert_matches(&c.predict(&id, None).await, "after the refit, A vs C");
    })
    .await;
}

/// A predict response: version and (mean, variance) by plot id.
#[derive(Debug)]
pub struct Prediction {
    pub version: i64,
    pub by_plot: BTreeMap<String, (f64, f64)>,
}

impl Prediction {
    pub fn from_json(json: &Value) -> Prediction {
        let by_plot = json["predictions"]
            .as_array()
            .expect("predictions array")
            .iter()
            .map(|p| {
                let mean = p["mean"].as_f64().expect("finite mean");
                let variance = p["variance"].as_f64().expect("finite variance");
                assert!(variance >= 0.0, "negative variance in {p}");
                (
                    p["plot_id"].as_str().expect("plot_id").to_string(),
                    (mean, variance),
                )
            })
            .collect();
        Prediction {
            version: json["version"].as_i64().expect("version"),
            by_plot,
        }
    }

    /// Same version, same plots, and the same posterior up to rounding (instances that caught
    /// up in different chunks extend their Cholesky factors in a different order).
    pub fn assert_matches(&self, other: &Prediction, what: &str) {
        assert_eq!(self.version, other.version, "{what}: versions differ");
        if let Some(diff) = self.difference(other) {
            panic!("{what}: {diff}");
        }
    }

    /// Where the posteriors differ beyond rounding, if anywhere.
    pub fn difference(&self, other: &Prediction) -> Option<String> {
        if self.by_plot.keys().ne(other.by_plot.keys()) {
            return Some("plot sets differ".into());
        }
        let close = |a: f64, b: f64| (a - b).abs() <= 1e-8 * (1.0 + a.abs().max(b.abs()));
        self.by_plot.iter().find_map(|(plot, &(m1, v1))| {
            let (m2, v2) = other.by_plot[plot];
            (!(close(m1, m2) && close(v1, v2)))
                .then(|| format!("plot {plot}: ({m1}, {v1}) vs ({m2}, {v2})"))
        })
    }
}

/// The posterior the service must report at `version`: a session built in this process from the
/// field's stored configuration (`GET /v1/fields/{id}`) and exactly the readings of versions up
/// to `version` (`GET .../measurements`, in storage order).
pub fn reference_prediction(detail: &Value, readings: &[Value], version: i64) -> Prediction {
    let config: FieldConfig = serde_json::from_value(json!({
        "name": detail["name"], "layout": detail["layout"], "features": detail["features"],
        "plots": detail["plots"], "noise": detail["noise"], "gp": detail["gp"], "fusion": detail["fusion"],
    }))
    .expect("the field detail describes a session config");
    let mut session = FieldSession::new(config).expect("reference session");
    let replay: Vec<Reading> = readings
        .iter()
        .filter(|m| m["version"].as_i64().expect("version") <= version)
        .map(|m| Reading {
            plot: session
                .plot_index(m["plot_id"].as_str().expect("plot_id"))
                .expect("known plot"),
            kind: serde_json::from_value::<MeasurementKind>(m["kind"].clone()).expect("kind"),
            value: m["value"].as_f64().expect("value"),
            std: m["std"].as_f64(),
            trait_index: 0,
        })
        .collect();
    session.apply_readings(&replay).expect("replay");
    let plots: Vec<usize> = (0..session.plot_count()).collect();
    let by_plot = session
        .predict(&plots, &phenoplan::work::WorkBudget::unlimited())
        .expect("reference predict")
        .into_iter()
        .map(|p| (session.plot_id(p.plot).to_string(), (p.mean, p.variance)))
        .collect();
    Prediction { version, by_plot }
}
