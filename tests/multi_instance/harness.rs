//! The harness: `phenoplan serve` child processes on free loopback ports, a small client per
//! instance, predict responses compared up to rounding, and the in-process reference model.

use std::collections::BTreeMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use phenoplan::fusion::{MeasurementKind, Reading};
use phenoplan::session::{FieldConfig, FieldSession};
use reqwest::StatusCode;
use serde_json::{Value, json};

/// One `phenoplan serve` process on 127.0.0.1:<free port>; killed when dropped.
pub struct Instance {
    pub name: &'static str,
    pub base: String,
    pub client: reqwest::Client,
    pub child: Child,
    pub log: PathBuf,
}

impl Instance {
    /// Starts the real binary on a free loopback port and waits until `/readyz` answers 200.
    /// A port taken between probing and binding is retried on another one.
    pub async fn start(name: &'static str, database: &str, log_dir: &Path) -> Instance {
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

    pub async fn wait_ready(&mut self) -> Result<(), String> {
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

    pub fn log_text(&self) -> String {
        let mut text = String::new();
        if let Ok(mut f) = std::fs::File::open(&self.log) {
            let _ = f.read_to_string(&mut text);
        }
        text
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    pub async fn get(&self, path: &str) -> reqwest::Response {
        self.client
            .get(self.url(path))
            .send()
            .await
            .unwrap_or_else(|e| panic!("{}: GET {path}: {e}", self.name))
    }

    /// POST `body`, with `If-Match: <version>` when given.
    pub async fn post(&self, path: &str, body: &Value, if_match: Option<i64>) -> reqwest::Response {
        let mut rb = self.client.post(self.url(path)).json(body);
        if let Some(v) = if_match {
            rb = rb.header("if-match", v.to_string());
        }
        rb.send()
            .await
            .unwrap_or_else(|e| panic!("{}: POST {path}: {e}", self.name))
    }

    /// The JSON body of a response that must have `status`.
    pub async fn expect(&self, resp: reqwest::Response, status: StatusCode, what: &str) -> Value {
        let got = resp.status();
        let text = resp.text().await.expect("response body");
        assert_eq!(got, status, "{}: {what}: {text}", self.name);
        serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("{}: {what}: not JSON ({e}): {text}", self.name))
    }

    pub async fn create_field(&self, body: &Value) -> String {
        let resp = self.post("/v1/fields", body, None).await;
        let json = self.expect(resp, StatusCode::CREATED, "create field").await;
        json["id"].as_str().expect("field id").to_string()
    }

    /// Posts a batch that must succeed; returns (accepted, duplicates, version).
    pub async fn ingest(&self, field: &str, readings: Vec<Value>) -> (u64, u64, i64) {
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

    pub async fn field(&self, field: &str) -> Value {
        let resp = self.get(&format!("/v1/fields/{field}")).await;
        self.expect(resp, StatusCode::OK, "get field").await
    }

    /// Every stored reading, following the cursors with pages of `page`.
    pub async fn all_measurements(&self, field: &str, page: usize) -> Vec<Value> {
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
    pub async fn predict(&self, field: &str, if_match: Option<i64>) -> Prediction {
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
