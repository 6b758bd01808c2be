//! The test harness, once for every module of the binary: a database per test (temp SQLite
//! file, or a fresh PostgreSQL database when PHENOPLAN_TEST_POSTGRES is set); the app on a real
//! TCP listener on 127.0.0.1:0, either in process ([`TestApp`], through the library's own
//! `phenoplan::http::run(listener, state, shutdown)`) or as the real binary ([`ChildServer`],
//! also on a temp SQLite file it owns); a small reqwest client per server ([`Api`]) that reads
//! like the README; the problem+json check; and the field and reading fixtures.
#![allow(dead_code)]

use std::collections::VecDeque;
use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use phenoplan::http::{AppState, Limits};
use reqwest::{Response, StatusCode};
use serde_json::{Value, json};
use tokio::sync::oneshot;

#[path = "../common/fields.rs"]
mod fields;
#[path = "../common/pg.rs"]
mod pg;

/// Which database backs the server.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Backend {
    Sqlite,
    Postgres,
}

/// Runs `body` with the URL of a fresh database, then removes it (also when `body` panics).
/// PostgreSQL without PHENOPLAN_TEST_POSTGRES fails saying so (nextest's default profile leaves
/// the `postgres::*` tests out).
pub async fn with_database<F, Fut>(backend: Backend, body: F)
where
    F: FnOnce(String) -> Fut,
    Fut: std::future::Future<Output = ()> + Send + 'static,
{
    match backend {
        Backend::Sqlite => {
            let dir = tempfile::tempdir().expect("create a temp dir");
            let url = dir.path().join("api.db").to_string_lossy().into_owned();
            pg::run_then_clean_up(body(url), async move { drop(dir) }).await;
        }
        Backend::Postgres => {
            if let Some(db) = pg::TestDb::create().await {
                db.run(body).await;
            }
        }
    }
}

/// The app served in this process on 127.0.0.1:0.
pub struct TestApp {
    api: Api,
    shutdown: Option<oneshot::Sender<()>>,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl TestApp {
    pub async fn spawn(database: &str) -> TestApp {
        Self::spawn_with(database, Limits::default(), None).await
    }

    pub async fn spawn_with(database: &str, limits: Limits, token: Option<&str>) -> TestApp {
        let store = phenoplan::store::open(database)
            .await
            .expect("open the store");
        let state = AppState::new(store, limits, token.map(str::to_string));
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("bind 127.0.0.1:0");
        let addr = listener.local_addr().expect("local addr");
        let (tx, rx) = oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            phenoplan::http::run(listener, state, async {
                let _ = rx.await;
            })
            .await
            .expect("server runs");
        });
        TestApp {
            api: Api::new(&format!("http://{addr}"), token),
            shutdown: Some(tx),
            task: Some(task),
        }
    }

    /// Graceful stop: in-flight requests finish, then the server task ends.
    pub async fn stop(mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(task) = self.task.take() {
            task.await.expect("server task");
        }
    }

    /// A client of this server (all share one connection pool).
    pub fn api(&self) -> Api {
        self.api.clone()
    }
}

/// How many of a child server's last stderr lines are kept for failure messages.
const LOG_LINES: usize = 200;

/// The real `phenoplan serve` binary as a child process on 127.0.0.1:<a port it picked>, killed
/// when dropped. Its last stderr lines are kept for failure messages.
pub struct ChildServer {
    pub base: String,
    /// The database it serves.
    pub database: String,
    child: Child,
    log: Arc<Mutex<VecDeque<String>>>,
    /// The temp dir of its SQLite file, when the server owns it ([`ChildServer::on_fresh_sqlite`]);
    /// removed after the child is killed.
    database_dir: Option<tempfile::TempDir>,
}

/// A started child that has not reported its address yet.
struct Launch {
    database: String,
    child: Child,
    log: Arc<Mutex<VecDeque<String>>>,
}

/// How long a child server may take to report that it listens.
const LISTEN_WITHIN: Duration = Duration::from_secs(30);

impl Launch {
    /// Starts `phenoplan serve --listen 127.0.0.1:0 --database <database> <extra>`; the
    /// receiver gets the address it listens on.
    fn start(database: &str, extra: &[&str]) -> (Launch, mpsc::Receiver<String>) {
        let mut child = Command::new(env!("CARGO_BIN_EXE_phenoplan"))
            .args([
                "--log-format",
                "json",
                "serve",
                "--listen",
                "127.0.0.1:0",
                "--database",
                database,
            ])
            .args(extra)
            .env_remove("PHENOPLAN_AUTH_TOKEN")
            .env_remove("PHENOPLAN_LISTEN")
            .env_remove("DATABASE_URL")
            .env("RUST_LOG", "info")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("spawn the phenoplan binary");
        let stderr = child.stderr.take().expect("child stderr");
        let log: Arc<Mutex<VecDeque<String>>> = Arc::default();
        let (tx, addr) = mpsc::channel::<String>();
        let lines = log.clone();
        std::thread::spawn(move || {
            // Keep draining stderr so the child never blocks on a full pipe.
            let mut sent = false;
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if !sent
                    && let Ok(v) = serde_json::from_str::<Value>(&line)
                    && v["fields"]["message"] == "phenoplan listening"
                    && let Some(addr) = v["fields"]["addr"].as_str()
                {
                    let _ = tx.send(addr.to_string());
                    sent = true;
                }
                let mut lines = lines.lock().unwrap_or_else(|e| e.into_inner());
                if lines.len() == LOG_LINES {
                    lines.pop_front();
                }
                lines.push_back(line);
            }
        });
        let launch = Launch {
            database: database.to_string(),
            child,
            log,
        };
        (launch, addr)
    }

    /// The server once it reported its address (`addr` is what the wait for it gave).
    fn listening(mut self, addr: Result<String, mpsc::RecvTimeoutError>) -> ChildServer {
        match addr {
            Ok(addr) => ChildServer {
                base: format!("http://{addr}"),
                database: self.database,
                child: self.child,
                log: self.log,
                database_dir: None,
            },
            Err(_) => {
                let _ = self.child.kill();
                let status = self.child.wait().ok();
                let log = self.log.lock().unwrap_or_else(|e| e.into_inner());
                panic!(
                    "phenoplan serve --database {} did not report listening within {LISTEN_WITHIN:?} \
                     (exit: {status:?}); its log:\n{}",
                    self.database,
                    Vec::from(log.clone()).join("\n")
                );
            }
        }
    }
}

impl ChildServer {
    /// Starts `phenoplan serve --listen 127.0.0.1:0 --database <url> <extra>` and waits for it
    /// to listen.
    pub fn spawn(database: &str, extra: &[&str]) -> ChildServer {
        let (launch, addr) = Launch::start(database, extra);
        launch.listening(addr.recv_timeout(LISTEN_WITHIN))
    }

    /// [`ChildServer::spawn`] without blocking the runtime: servers started in one
    /// `tokio::join!` start at the same time.
    pub async fn start(database: &str, extra: &[&str]) -> ChildServer {
        let (launch, addr) = Launch::start(database, extra);
        let addr = tokio::task::spawn_blocking(move || addr.recv_timeout(LISTEN_WITHIN))
            .await
            .expect("wait for the child's address");
        launch.listening(addr)
    }

    /// [`ChildServer::spawn`] on a fresh SQLite file in a temp dir, removed with the server.
    pub fn on_fresh_sqlite(extra: &[&str]) -> ChildServer {
        let dir = tempfile::tempdir().expect("create a temp dir");
        let database = dir.path().join("api.db").to_string_lossy().into_owned();
        let mut server = ChildServer::spawn(&database, extra);
        server.database_dir = Some(dir);
        server
    }

    /// Kills this server (SIGKILL) and starts another on the same database with `extra`.
    pub fn respawn(mut self, extra: &[&str]) -> ChildServer {
        let dir = self.database_dir.take();
        let database = std::mem::take(&mut self.database);
        drop(self);
        let mut server = ChildServer::spawn(&database, extra);
        server.database_dir = dir;
        server
    }

    pub fn api(&self) -> Api {
        Api::new(&self.base, None)
    }

    /// `host:port` the server listens on.
    pub fn addr(&self) -> &str {
        self.base.trim_start_matches("http://")
    }

    /// The last lines the server wrote to stderr.
    pub fn log_text(&self) -> String {
        let log = self.log.lock().unwrap_or_else(|e| e.into_inner());
        Vec::from(log.clone()).join("\n")
    }

    /// The child's resident set size (VmRSS), in bytes.
    pub fn rss_bytes(&self) -> u64 {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))
            .expect("read /proc/<pid>/status");
        status
            .lines()
            .find_map(|l| l.strip_prefix("VmRSS:"))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .map(|kb| kb * 1024)
            .expect("VmRSS in /proc/<pid>/status")
    }

    /// SIGTERM, then waits up to `max` for the exit; returns (exited successfully, time to exit)
    /// or `None` when it had to be killed.
    pub fn terminate_within(mut self, max: Duration) -> Option<(bool, Duration)> {
        let pid = self.child.id().to_string();
        let start = std::time::Instant::now();
        let sent = Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .is_ok_and(|s| s.success());
        assert!(sent, "could not send SIGTERM to {pid}");
        while start.elapsed() < max {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some((status.success(), start.elapsed()));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    /// SIGKILL: no shutdown, no flush, nothing.
    pub fn kill_9(mut self) {
        self.child.kill().expect("kill -9 the server");
        self.child.wait().expect("reap the server");
    }

    /// SIGTERM and wait for a graceful exit; returns whether it exited successfully.
    pub fn terminate(mut self) -> bool {
        let pid = self.child.id().to_string();
        let sent = Command::new("kill")
            .args(["-TERM", &pid])
            .status()
            .is_ok_and(|s| s.success());
        assert!(sent, "could not send SIGTERM to {pid}");
        for _ in 0..200 {
            if let Ok(Some(status)) = self.child.try_wait() {
                return status.success();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
        false
    }
}

impl Drop for ChildServer {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs `phenoplan serve` on `database` with `extra` flags, expecting it to fail at start-up;
/// returns its exit status and stderr (panics if it is still running after `max`).
pub fn serve_until_exit(
    database: &str,
    extra: &[&str],
    max: Duration,
) -> (std::process::ExitStatus, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_phenoplan"))
        .args(["serve", "--listen", "127.0.0.1:0", "--database", database])
        .args(extra)
        .env_remove("PHENOPLAN_AUTH_TOKEN")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn the phenoplan binary");
    let start = std::time::Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait for the child") {
            let mut stderr = String::new();
            std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
            return (status, stderr);
        }
        if start.elapsed() > max {
            let _ = child.kill();
            let _ = child.wait();
            panic!("phenoplan serve --database {database} was still running after {max:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The median time of `probes` sequential GET /healthz (each must be 200).
pub async fn healthz_median(api: &Api, probes: usize) -> Duration {
    let mut times = Vec::with_capacity(probes);
    for _ in 0..probes {
        let start = std::time::Instant::now();
        let resp = api.get("/healthz").await;
        assert_eq!(resp.status(), StatusCode::OK);
        times.push(start.elapsed());
    }
    times.sort();
    times[times.len() / 2]
}

/// The value of an unlabelled sample `name` on `/metrics`.
pub async fn metric(api: &Api, name: &str) -> f64 {
    let text = api
        .get("/metrics")
        .await
        .text()
        .await
        .expect("metrics text");
    text.lines()
        .find_map(|l| l.strip_prefix(name).and_then(|v| v.strip_prefix(' ')))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or_else(|| panic!("no sample {name} in /metrics:\n{text}"))
}

/// A client bound to one server (and its token, if any); `name` says which server in failure
/// messages.
#[derive(Clone)]
pub struct Api {
    pub base: String,
    pub client: reqwest::Client,
    pub token: Option<String>,
    pub name: String,
}

impl Api {
    /// A client of the server at `base` (named by its address).
    pub fn new(base: &str, token: Option<&str>) -> Api {
        Api {
            base: base.to_string(),
            client: reqwest::Client::builder()
                .timeout(Duration::from_secs(60))
                .no_proxy()
                .build()
                .expect("reqwest client"),
            token: token.map(str::to_string),
            name: base.trim_start_matches("http://").to_string(),
        }
    }

    /// The same client, named `name` in failure messages.
    pub fn named(self, name: &str) -> Api {
        Api {
            name: name.to_string(),
            ..self
        }
    }

    pub fn url(&self, path: &str) -> String {
        format!("{}{path}", self.base)
    }

    fn auth(&self, rb: reqwest::RequestBuilder) -> reqwest::RequestBuilder {
        match &self.token {
            Some(t) => rb.bearer_auth(t),
            None => rb,
        }
    }

    async fn send(&self, rb: reqwest::RequestBuilder, what: &str) -> Response {
        self.auth(rb)
            .send()
            .await
            .unwrap_or_else(|e| panic!("{}: {what}: {e}", self.name))
    }

    pub async fn get(&self, path: &str) -> Response {
        self.send(self.client.get(self.url(path)), &format!("GET {path}"))
            .await
    }

    pub async fn delete(&self, path: &str) -> Response {
        self.send(
            self.client.delete(self.url(path)),
            &format!("DELETE {path}"),
        )
        .await
    }

    pub async fn post_json(&self, path: &str, body: &Value) -> Response {
        self.send(
            self.client.post(self.url(path)).json(body),
            &format!("POST {path}"),
        )
        .await
    }

    /// POST `body` with `If-Match: <if_match>`.
    pub async fn post_json_if_match(&self, path: &str, body: &Value, if_match: &str) -> Response {
        self.send(
            self.client
                .post(self.url(path))
                .header("if-match", if_match)
                .json(body),
            &format!("POST {path}"),
        )
        .await
    }

    /// POST with a raw body and content type.
    pub async fn post_raw(
        &self,
        path: &str,
        content_type: &str,
        body: impl Into<reqwest::Body>,
    ) -> Response {
        self.send(
            self.client
                .post(self.url(path))
                .header("content-type", content_type)
                .body(body),
            &format!("POST {path}"),
        )
        .await
    }

    /// Creates a field; returns its id and the response body.
    pub async fn create_field(&self, body: &Value) -> (String, Value) {
        let resp = self.post_json("/v1/fields", body).await;
        let location = resp
            .headers()
            .get("location")
            .map(|v| v.to_str().unwrap().to_string());
        let json = self
            .expect_status(resp, StatusCode::CREATED, "create field")
            .await;
        let id = json["id"].as_str().expect("field id").to_string();
        assert_eq!(
            location.as_deref(),
            Some(format!("/v1/fields/{id}").as_str()),
            "{}: Location of the new field",
            self.name
        );
        (id, json)
    }

    /// `GET /v1/fields/{field}`, which must answer 200.
    pub async fn field(&self, field: &str) -> Value {
        let resp = self.get(&format!("/v1/fields/{field}")).await;
        self.expect_status(resp, StatusCode::OK, "get field").await
    }

    pub async fn post_measurements(&self, field: &str, measurements: Value) -> Response {
        self.post_json(
            &format!("/v1/fields/{field}/measurements"),
            &json!({ "measurements": measurements }),
        )
        .await
    }

    /// Posts a batch that must succeed; returns (accepted, duplicates, version).
    pub async fn ingest(&self, field: &str, measurements: Value) -> (u64, u64, i64) {
        let resp = self.post_measurements(field, measurements).await;
        let json = self.expect_status(resp, StatusCode::OK, "ingest").await;
        (
            json["accepted"].as_u64().expect("accepted"),
            json["duplicates"].as_u64().expect("duplicates"),
            json["version"].as_i64().expect("version"),
        )
    }

    /// Every stored reading of `field`, following the cursors with pages of `page` (each page
    /// at most that long).
    pub async fn all_measurements(&self, field: &str, page: usize) -> Vec<Value> {
        let mut out = Vec::new();
        let mut cursor: Option<String> = None;
        loop {
            let mut path = format!("/v1/fields/{field}/measurements?limit={page}");
            if let Some(c) = &cursor {
                path.push_str(&format!("&cursor={c}"));
            }
            let resp = self.get(&path).await;
            let json = self.expect_status(resp, StatusCode::OK, "page").await;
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

    /// The JSON body of a response that must be a success.
    pub async fn json_ok(&self, resp: Response) -> Value {
        let status = resp.status();
        let json: Value = resp.json().await.expect("JSON body");
        assert!(
            status.is_success(),
            "{}: expected success, got {status}: {json}",
            self.name
        );
        json
    }

    /// The JSON body of a response that must have `status` (`what` names it in failures).
    pub async fn expect_status(&self, resp: Response, status: StatusCode, what: &str) -> Value {
        let got = resp.status();
        let text = resp.text().await.expect("response body");
        assert_eq!(got, status, "{}: {what}: {text}", self.name);
        serde_json::from_str(&text)
            .unwrap_or_else(|e| panic!("{}: {what}: not JSON ({e}): {text}", self.name))
    }

    /// The server still answers `GET /healthz` with 200.
    pub async fn assert_healthy(&self) {
        let resp = self.get("/healthz").await;
        assert_eq!(
            resp.status(),
            StatusCode::OK,
            "{}: the server must survive",
            self.name
        );
    }
}

/// Asserts a problem+json response with `status` (and `pointer` when given); returns the body.
pub async fn assert_problem(resp: Response, status: StatusCode, pointer: Option<&str>) -> Value {
    let got = resp.status();
    let content_type = resp
        .headers()
        .get("content-type")
        .map(|v| v.to_str().unwrap().to_string())
        .unwrap_or_default();
    let text = resp.text().await.expect("body");
    assert_eq!(got, status, "status; body: {text}");
    assert_eq!(
        content_type, "application/problem+json",
        "content type; body: {text}"
    );
    let body: Value = serde_json::from_str(&text).expect("problem body is JSON");
    assert!(body["type"].is_string(), "type in {body}");
    assert!(body["title"].is_string(), "title in {body}");
    assert_eq!(
        body["status"].as_u64(),
        Some(u64::from(status.as_u16())),
        "status in {body}"
    );
    assert!(
        body["detail"].as_str().is_some_and(|d| !d.is_empty()),
        "detail in {body}"
    );
    if let Some(p) = pointer {
        assert_eq!(body["pointer"].as_str(), Some(p), "pointer in {body}");
    }
    body
}

/// Columns and ranges of the test field.
pub const COLUMNS: usize = 4;
pub const RANGES: usize = 6;

/// The plot id at plot column `c`, range `r` (1-based).
pub fn plot_id(c: usize, r: usize) -> String {
    format!("c{c}r{r}")
}

/// A smooth ground truth over the test field.
pub fn truth(c: usize, r: usize) -> f64 {
    10.0 + 2.0 * (c as f64 * 0.9).sin() + 0.5 * r as f64
}

/// A create body for a `columns x ranges` rows_ranges field named `name`, an alley every
/// `alley_every` ranges, features [column, range]: plot `c{c}r{r}` (range from 1) at column `c`,
/// range `r`, held out where `holdout(c, r)`; noise 0.5 static, 2.5 mobile; no hyperparameters.
pub fn rows_ranges_field(
    name: &str,
    columns: usize,
    ranges: usize,
    alley_every: usize,
    holdout: impl Fn(usize, usize) -> bool,
) -> Value {
    fields::rows_ranges_body(name, (columns, ranges, alley_every), plot_id, holdout)
}

/// Hyperparameters for fields over [column, range] (with the data mean when `data_mean`).
pub fn test_gp(data_mean: bool) -> Value {
    let mut gp = json!({"outputscale": 4.0, "lengthscales": [2.0, 3.0], "nugget": 0.01});
    if data_mean {
        gp["mean"] = json!("data");
    }
    gp
}

/// Whether plot column `c`, range `r` of the test field is held out (c0r6 and c3r1).
pub fn test_holdout(c: usize, r: usize) -> bool {
    (c == 0 && r == RANGES) || (c == COLUMNS - 1 && r == 1)
}

/// The test field: 4 x 6 (alley every 3 ranges), the [`test_holdout`] plots held out. With `gp`
/// the hyperparameters are given (data mean), else the field must be fitted.
pub fn test_field(gp: bool) -> Value {
    let mut field = rows_ranges_field("test field", COLUMNS, RANGES, 3, test_holdout);
    if gp {
        field["gp"] = test_gp(true);
    }
    field
}

/// A `columns x ranges` field (alley every 10 ranges, no holdout), with hyperparameters when
/// `gp`.
pub fn grid_field(columns: usize, ranges: usize, gp: bool) -> Value {
    let mut field = rows_ranges_field(
        &format!("{columns}x{ranges}"),
        columns,
        ranges,
        10,
        |_, _| false,
    );
    if gp {
        field["gp"] = test_gp(false);
    }
    field
}

/// One static reading of every plot of a [`grid_field`], ids prefixed by `tag`.
pub fn grid_readings(columns: usize, ranges: usize, tag: &str) -> Value {
    let mut out = Vec::new();
    for c in 0..columns {
        for r in 1..=ranges {
            out.push(reading(&format!("{tag}-{c}-{r}"), c, r, "static"));
        }
    }
    Value::Array(out)
}

/// One reading of the truth (deterministic offset instead of noise), with an id.
pub fn reading(id: &str, c: usize, r: usize, kind: &str) -> Value {
    let offset = if kind == "static" { 0.1 } else { -0.4 };
    json!({"measurement_id": id, "plot_id": plot_id(c, r), "kind": kind, "value": truth(c, r) + offset})
}
