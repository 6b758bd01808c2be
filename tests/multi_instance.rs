//! Several service instances on one PostgreSQL database (DESIGN.md 7.1, issue 7): real
//! `phenoplan serve` child processes, each with its own port and its own session cache, all on
//! one fresh throwaway database.
//!
//! Checked: concurrent writes to one field through two instances get gap-free, strictly
//! increasing versions and lose or duplicate nothing; both instances (and a fresh third one)
//! then list the same readings and give the same predictions; `If-Match` with a version another
//! instance has moved past is a 412; a fit done through one instance is what the other uses.
//! Without PHENOPLAN_TEST_POSTGRES every test prints why and returns (CI sets it).

#[path = "common/pg.rs"]
mod pg;

use std::collections::{BTreeMap, HashMap, HashSet};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use phenoplan::fusion::{MeasurementKind, Reading};
use phenoplan::session::{FieldConfig, FieldSession};
use reqwest::StatusCode;
use serde_json::{Value, json};

/// One `phenoplan serve` process on 127.0.0.1:<free port>; killed when dropped.
struct Instance {
    name: &'static str,
    base: String,
    client: reqwest::Client,
    child: Child,
    log: PathBuf,
}

impl Instance {
    /// Starts the real binary on a free loopback port and waits until `/readyz` answers 200.
    /// A port taken between probing and binding is retried on another one.
    async fn start(name: &'static str, database: &str, log_dir: &Path) -> Instance {
        let client = reqwest::Client::builder()
            .timeout(Duration::from_secs(60))
            .no_proxy()
            .build()
            .expect("reqwest client");
        for attempt in 0..5 {
            let port = free_port();
            let log = log_dir.join(format!("{name}-{attempt}.log"));
            let log_file = std::fs::File::create(&log).expect("create the instance log");
            let child = Command::new(env!("CARGO_BIN_EXE_phenoplan"))
                .args(["serve", "--listen", &format!("127.0.0.1:{port}")])
                .args(["--database", database])
                .env_remove("PHENOPLAN_AUTH_TOKEN")
                .env_remove("PHENOPLAN_LISTEN")
                .env_remove("DATABASE_URL")
                .env("RUST_LOG", "info")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::from(log_file))
                .spawn()
                .expect("spawn the phenoplan binary");
            let mut instance = Instance {
                name,
                base: format!("http://127.0.0.1:{port}"),
                client: client.clone(),
                child,
                log,
            };
            match instance.wait_ready().await {
                Ok(()) => return instance,
                Err(exit) if instance.log_text().contains("in use") => {
                    eprintln!("{name}: port {port} was taken ({exit}), retrying");
                }
                Err(exit) => panic!(
                    "instance {name} did not become ready ({exit}); its log:\n{}",
                    instance.log_text()
                ),
            }
        }
        panic!("instance {name}: no free port after 5 attempts");
    }

    async fn wait_ready(&mut self) -> Result<(), String> {
        let deadline = Instant::now() + Duration::from_secs(30);
        while Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Err(format!("exited with {status}"));
            }
            if let Ok(resp) = self.client.get(self.url("/readyz")).send().await
                && resp.status() == StatusCode::OK
            {
                return Ok(());
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        Err("not ready within 30 s".into())
    }

    fn log_text(&self) -> String {
        let mut text = String::new();
        if let Ok(mut f) = std::fs::File::open(&self.log) {
            let _ = f.read_to_string(&mut text);
        }
        text
    }

    fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    async fn get(&self, path: &str) -> reqwest::Response {
        self.client
            .get(self.url(path))
            .send()
            .await
            .unwrap_or_else(|e| panic!("{}: GET {path}: {e}", self.name))
    }

    /// POST `body`, with `If-Match: <version>` when given.
    async fn post(&self, path: &str, body: &Value, if_match: Option<i64>) -> reqwest::Response {
        let mut rb = self.client.post(self.url(path)).json(body);
        if let Some(v) = if_match {
            rb = rb.header("if-match", v.to_string());
        }
        rb.send()
            .await
            .unwrap_or_else(|e| panic!("{}: POST {path}: {e}", self.name))
    }

    /// The JSON body of a response that must have `status`.
    async fn expect(&self, resp: reqwest::Response, status: StatusCode, what: &str) -> Value {
        let got = resp.status();
        let text = resp.text().await.expect("response body");
        assert_eq!(got, status, "{}: {what}: {text}", self.name);
        serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("{}: {what}: not JSON ({e}): {text}", self.name))
    }

    async fn create_field(&self, body: &Value) -> String {
        let resp = self.post("/v1/fields", body, None).await;
        let json = self.expect(resp, StatusCode::CREATED, "create field").await;
        json["id"].as_str().expect("field id").to_string()
    }

    /// Posts a batch that must succeed; returns (accepted, duplicates, version).
    async fn ingest(&self, field: &str, readings: Vec<Value>) -> (u64, u64, i64) {
        let path = format!("/v1/fields/{field}/measurements");
        let resp = self
            .post(&path, &json!({ "measurements": readings }), None)
            .await;
        let json = self.expect(resp, StatusCode::OK, "ingest").await;
        (
            json["accepted"].as_u64().expect("accepted"),
            json["duplicates"].as_u64().expect("duplicates"),
            json["version"].as_i64().expect("version"),
        )
    }

    async fn field(&self, field: &str) -> Value {
        let resp = self.get(&format!("/v1/fields/{field}")).await;
        self.expect(resp, StatusCode::OK, "get field").await
    }

    /// Every stored reading, following the cursors with pages of `page`.
    async fn all_measurements(&self, field: &str, page: usize) -> Vec<Value> {
        let mut out = Vec::new();
        let mut cursor: Option<String> = None;
        loop {
            let mut path = format!("/v1/fields/{field}/measurements?limit={page}");
            if let Some(c) = &cursor {
                path.push_str(&format!("&cursor={c}"));
            }
            let json = self
                .expect(self.get(&path).await, StatusCode::OK, "page")
                .await;
            let rows = json["measurements"].as_array().expect("measurements array");
            assert!(
                rows.len() <= page,
                "{}: page longer than its limit",
                self.name
            );
            out.extend(rows.iter().cloned());
            match json["next"].as_str() {
                Some(next) => cursor = Some(next.to_string()),
                None => return out,
            }
        }
    }

    /// `POST /predict` for all plots; must succeed.
    async fn predict(&self, field: &str, if_match: Option<i64>) -> Prediction {
        let resp = self
            .post(&format!("/v1/fields/{field}/predict"), &json!({}), if_match)
            .await;
        Prediction::from_json(&self.expect(resp, StatusCode::OK, "predict").await)
    }
}

impl Drop for Instance {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("probe a free loopback port")
        .port()
}

/// A predict response: version and (mean, variance) by plot id.
#[derive(Debug)]
struct Prediction {
    version: i64,
    by_plot: BTreeMap<String, (f64, f64)>,
}

impl Prediction {
    fn from_json(json: &Value) -> Prediction {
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
    fn assert_matches(&self, other: &Prediction, what: &str) {
        assert_eq!(self.version, other.version, "{what}: versions differ");
        if let Some(diff) = self.difference(other) {
            panic!("{what}: {diff}");
        }
    }

    /// Where the posteriors differ beyond rounding, if anywhere.
    fn difference(&self, other: &Prediction) -> Option<String> {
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
fn reference_prediction(detail: &Value, readings: &[Value], version: i64) -> Prediction {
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
        })
        .collect();
    session.apply_readings(&replay).expect("replay");
    let plots: Vec<usize> = (0..session.plot_count()).collect();
    let by_plot = session
        .predict(&plots)
        .expect("reference predict")
        .into_iter()
        .map(|p| (session.plot_id(p.plot).to_string(), (p.mean, p.variance)))
        .collect();
    Prediction { version, by_plot }
}

const COLUMNS: usize = 4;
const RANGES: usize = 6;

fn plot_id(c: usize, r: usize) -> String {
    format!("c{c}r{r}")
}

fn truth(c: usize, r: usize) -> f64 {
    10.0 + 2.0 * (c as f64 * 0.9).sin() + 0.5 * r as f64
}

/// A 4 x 6 rows_ranges field, features [column, range], plot c3r1 held out; with `gp` the
/// hyperparameters are given, else it must be fitted first.
fn test_field(gp: bool) -> Value {
    let plots: Vec<Value> = (0..COLUMNS)
        .flat_map(|c| (1..=RANGES).map(move |r| (c, r)))
        .map(|(c, r)| {
            json!({"id": plot_id(c, r), "position": {"column": c, "range": r},
                   "features": [c as f64, r as f64], "holdout": c == COLUMNS - 1 && r == 1})
        })
        .collect();
    let mut field = json!({
        "name": "shared field",
        "layout": {"rows_ranges": {"plot_columns": COLUMNS, "ranges": RANGES, "alley_every": 3}},
        "features": ["column", "range"],
        "plots": plots,
        "noise": {"static_std": 0.5, "mobile_std": 2.5},
    });
    if gp {
        field["gp"] =
            json!({"outputscale": 4.0, "lengthscales": [2.0, 3.0], "nugget": 0.01, "mean": "data"});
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

fn client_batch(k: usize, b: usize) -> Vec<Value> {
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
async fn concurrent_writers_on_two_instances_agree() {
    let Some(db) = pg::TestDb::create().await else {
        return;
    };
    db.run(|url| async move {
        let logs = tempfile::tempdir().expect("log dir");
        // Both start at once on the fresh database: the migrations must apply exactly once.
        let (a, b) = tokio::join!(
            Instance::start("A", &url, logs.path()),
            Instance::start("B", &url, logs.path())
        );
        let id = a.create_field(&test_field(true)).await;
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
        let c = Instance::start("C", &url, logs.path()).await;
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
            let body = inst.expect(resp, StatusCode::OK, "plan").await;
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
        .expect(resp, StatusCode::PRECONDITION_FAILED, what)
        .await;
    assert_eq!(content_type, "application/problem+json", "{what}");
    assert_eq!(body["status"], 412, "{what}: {body}");
    assert!(
        body["detail"].as_str().is_some_and(|d| !d.is_empty()),
        "{what}: {body}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn if_match_with_a_version_another_instance_moved_past_is_412() {
    let Some(db) = pg::TestDb::create().await else {
        return;
    };
    db.run(|url| async move {
        let logs = tempfile::tempdir().expect("log dir");
        let a = Instance::start("A", &url, logs.path()).await;
        let b = Instance::start("B", &url, logs.path()).await;
        let id = a.create_field(&test_field(true)).await;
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
        let plan_b = b.expect(resp, StatusCode::OK, "plan on B").await;
        let resp = a.post(&plan_path, &plan, Some(v2)).await;
        let plan_a = a.expect(resp, StatusCode::OK, "plan on A").await;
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
        let fit = a.expect(resp, StatusCode::OK, "fit on A").await;
        let v3 = fit["version"].as_i64().expect("fit version");
        assert_eq!(v3, v2 + 1);
        assert_stale(
            &b,
            b.post(&predict, &json!({}), Some(v2)).await,
            "predict after fit",
        )
        .await;
        assert_eq!(b.predict(&id, Some(v3)).await.version, v3);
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
    inst.ingest(field, readings).await.2
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fit_through_one_instance_is_used_by_the_other() {
    let Some(db) = pg::TestDb::create().await else {
        return;
    };
    db.run(|url| async move {
        let logs = tempfile::tempdir().expect("log dir");
        let a = Instance::start("A", &url, logs.path()).await;
        let b = Instance::start("B", &url, logs.path()).await;
        let id = a.create_field(&test_field(false)).await;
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
        let fit = a.expect(resp, StatusCode::OK, "fit on A").await;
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
        let c = Instance::start("C", &url, logs.path()).await;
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
        let refit = b.expect(resp, StatusCode::OK, "fit on B").await;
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
