//! Server benchmark on PostgreSQL next to SQLite: the real `phenoplan serve` binary (release
//! build, started by this bench) on loopback, driven by concurrent reqwest clients.
//!
//! Figures per backend: ingest throughput (batches of 100 readings, 4 writers), the first
//! predict after the ingest (a full replay from the store), predict latency p50/p99 at a fixed
//! 200 req/s from 50 clients (10 plots per request) and, for a whole-field predict, from one
//! client. PostgreSQL also gets a two-instance figure: predict on B right after a batch written
//! through A (the catch-up path of issue 7). Every phase is bounded in count and time; only
//! 127.0.0.1 is contacted. PostgreSQL needs PHENOPLAN_TEST_POSTGRES (a throwaway database is
//! created and dropped); without it only SQLite runs.
//!
//! Run: `cargo bench --bench server_postgres`.

#[path = "../tests/common/pg.rs"]
mod pg;

use std::io::Read;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::{Value, json};

const COLUMNS: usize = 15;
const RANGES: usize = 25;
const BATCH: usize = 100;
const WRITERS: usize = 4;
const INGEST_BATCHES: usize = 300;
const INGEST_TIME: Duration = Duration::from_secs(30);
const PREDICT_CLIENTS: usize = 50;
const PREDICT_RATE: f64 = 200.0;
const PREDICT_REQUESTS: usize = 2000;
const PREDICT_PLOTS: usize = 10;
const FULL_PREDICTS: usize = 100;
const CROSS_ROUNDS: usize = 100;

struct Server {
    base: String,
    child: Child,
}

impl Server {
    async fn start(database: &str, log: &Path, client: &reqwest::Client) -> Server {
        for _ in 0..5 {
            let port = std::net::TcpListener::bind("127.0.0.1:0")
                .and_then(|l| l.local_addr())
                .expect("probe a free port")
                .port();
            let log_file = std::fs::File::create(log).expect("create the server log");
            let child = Command::new(env!("CARGO_BIN_EXE_phenoplan"))
                .args(["serve", "--listen", &format!("127.0.0.1:{port}")])
                .args(["--database", database])
                .env_remove("PHENOPLAN_AUTH_TOKEN")
                .env("RUST_LOG", "warn")
                .stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::from(log_file))
                .spawn()
                .expect("spawn phenoplan serve");
            // Owned at once, so every path kills and reaps it.
            let mut server = Server {
                base: format!("http://127.0.0.1:{port}"),
                child,
            };
            let deadline = Instant::now() + Duration::from_secs(30);
            let mut exited = false;
            while Instant::now() < deadline {
                if let Ok(Some(_)) = server.child.try_wait() {
                    exited = true;
                    break;
                }
                if let Ok(r) = client.get(format!("{}/readyz", server.base)).send().await
                    && r.status().is_success()
                {
                    return server;
                }
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            drop(server);
            let mut text = String::new();
            let _ = std::fs::File::open(log).and_then(|mut f| f.read_to_string(&mut text));
            assert!(
                exited && text.contains("in use"),
                "phenoplan serve did not become ready; log:\n{text}"
            );
        }
        panic!("no free port after 5 attempts");
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn plot_id(c: usize, r: usize) -> String {
    format!("c{c:02}r{r:02}")
}

fn field_body() -> Value {
    let plots: Vec<Value> = (0..COLUMNS)
        .flat_map(|c| (1..=RANGES).map(move |r| (c, r)))
        .map(|(c, r)| json!({"id": plot_id(c, r), "position": {"column": c, "range": r}, "features": [c as f64, r as f64]}))
        .collect();
    json!({"name": "bench", "layout": {"rows_ranges": {"plot_columns": COLUMNS, "ranges": RANGES, "alley_every": 5}},
           "features": ["column", "range"], "plots": plots, "noise": {"static_std": 0.5, "mobile_std": 2.5},
           "gp": {"outputscale": 4.0, "lengthscales": [3.0, 4.0], "nugget": 0.01, "mean": "data"}})
}

/// Batch `b` of writer `w`: 100 readings cycling over the plots.
fn batch(w: usize, b: usize) -> Value {
    let readings: Vec<Value> = (0..BATCH)
        .map(|i| {
            let n = (w * 7919 + b * BATCH + i) % (COLUMNS * RANGES);
            let (c, r) = (n / RANGES, 1 + n % RANGES);
            let kind = if i % 4 == 0 { "static" } else { "mobile" };
            json!({"measurement_id": format!("w{w}-b{b}-{i}"), "plot_id": plot_id(c, r), "kind": kind,
                   "value": 10.0 + (c as f64 * 0.4).sin() + 0.1 * r as f64 + (i % 7) as f64 * 0.01})
        })
        .collect();
    json!({ "measurements": readings })
}

async fn post(client: &reqwest::Client, url: &str, body: &Value) -> Value {
    let resp = client.post(url).json(body).send().await.expect("POST");
    let status = resp.status();
    let text = resp.text().await.expect("body");
    assert!(status.is_success(), "POST {url}: {status} {text}");
    serde_json::from_str(&text).expect("JSON")
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn summary(mut ms: Vec<f64>) -> String {
    ms.sort_by(f64::total_cmp);
    format!(
        "n={} p50={:.2} ms p99={:.2} ms max={:.2} ms",
        ms.len(),
        percentile(&ms, 0.5),
        percentile(&ms, 0.99),
        ms.last().copied().unwrap_or(f64::NAN)
    )
}

/// Ingest, catch-up and predict figures for one server; returns the field id.
async fn bench_one(label: &str, server: &Server, client: &reqwest::Client) -> String {
    let created = post(client, &format!("{}/v1/fields", server.base), &field_body()).await;
    let id = created["id"].as_str().expect("id").to_string();
    let url = Arc::new(format!("{}/v1/fields/{id}/measurements", server.base));

    let start = Instant::now();
    let tasks: Vec<_> = (0..WRITERS)
        .map(|w| {
            let (client, url) = (client.clone(), url.clone());
            tokio::spawn(async move {
                let mut lat = Vec::new();
                for b in (w..INGEST_BATCHES).step_by(WRITERS) {
                    if start.elapsed() > INGEST_TIME {
                        break;
                    }
                    let t = Instant::now();
                    let ack = post(&client, &url, &batch(w, b)).await;
                    assert_eq!(ack["accepted"], BATCH, "batch {b}: {ack}");
                    lat.push(t.elapsed().as_secs_f64() * 1e3);
                }
                lat
            })
        })
        .collect();
    let mut lat = Vec::new();
    for t in tasks {
        lat.extend(t.await.expect("writer"));
    }
    let wall = start.elapsed().as_secs_f64();
    let readings = lat.len() * BATCH;
    println!(
        "{label}: ingest {readings} readings in {wall:.2} s = {:.0} readings/s durable ({WRITERS} writers, batches of {BATCH}); batch {}",
        readings as f64 / wall,
        summary(lat)
    );

    let predict = format!("{}/v1/fields/{id}/predict", server.base);
    let t = Instant::now();
    post(client, &predict, &json!({"plot_ids": [plot_id(0, 1)]})).await;
    println!(
        "{label}: first predict after the ingest (replays {readings} readings): {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3
    );

    let per_client = PREDICT_REQUESTS / PREDICT_CLIENTS;
    let period = Duration::from_secs_f64(PREDICT_CLIENTS as f64 / PREDICT_RATE);
    let start = Instant::now();
    let tasks: Vec<_> = (0..PREDICT_CLIENTS)
        .map(|k| {
            let (client, predict) = (client.clone(), predict.clone());
            tokio::spawn(async move {
                tokio::time::sleep(period.mul_f64(k as f64 / PREDICT_CLIENTS as f64)).await;
                let mut tick = tokio::time::interval(period);
                tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
                let mut lat = Vec::with_capacity(per_client);
                for j in 0..per_client {
                    tick.tick().await;
                    let plots: Vec<String> = (0..PREDICT_PLOTS)
                        .map(|i| {
                            let n = (k * 31 + j * 17 + i * 37) % (COLUMNS * RANGES);
                            plot_id(n / RANGES, 1 + n % RANGES)
                        })
                        .collect();
                    let t = Instant::now();
                    post(&client, &predict, &json!({ "plot_ids": plots })).await;
                    lat.push(t.elapsed().as_secs_f64() * 1e3);
                }
                lat
            })
        })
        .collect();
    let mut lat = Vec::new();
    for t in tasks {
        lat.extend(t.await.expect("predict client"));
    }
    let wall = start.elapsed().as_secs_f64();
    println!(
        "{label}: predict {PREDICT_PLOTS} plots, {PREDICT_CLIENTS} clients at {PREDICT_RATE} req/s target ({:.0} req/s achieved): {}",
        lat.len() as f64 / wall,
        summary(lat)
    );

    let mut lat = Vec::with_capacity(FULL_PREDICTS);
    for _ in 0..FULL_PREDICTS {
        let t = Instant::now();
        post(client, &predict, &json!({})).await;
        lat.push(t.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "{label}: predict all {} plots, 1 client: {}",
        COLUMNS * RANGES,
        summary(lat)
    );
    id
}

/// Predict on `b` right after each batch written through `a`: the catch-up cost.
async fn bench_cross(a: &Server, b: &Server, id: &str, client: &reqwest::Client) {
    let ingest = format!("{}/v1/fields/{id}/measurements", a.base);
    let predict = format!("{}/v1/fields/{id}/predict", b.base);
    post(client, &predict, &json!({"plot_ids": [plot_id(0, 1)]})).await;
    let mut lat = Vec::with_capacity(CROSS_ROUNDS);
    for round in 0..CROSS_ROUNDS {
        let ack = post(client, &ingest, &batch(99, round)).await;
        let t = Instant::now();
        let p = post(client, &predict, &json!({"plot_ids": [plot_id(1, 2)]})).await;
        lat.push(t.elapsed().as_secs_f64() * 1e3);
        assert_eq!(
            p["version"], ack["version"],
            "B answered without catching up"
        );
    }
    println!(
        "postgres: predict on B right after a batch of {BATCH} through A (catch-up): {}",
        summary(lat)
    );
}

fn main() {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("tokio runtime");
    rt.block_on(async {
        let client = reqwest::Client::builder()
            .no_proxy()
            .timeout(Duration::from_secs(60))
            .pool_max_idle_per_host(PREDICT_CLIENTS)
            .build()
            .expect("client");
        let dir = tempfile::tempdir().expect("temp dir");
        {
            let db = dir.path().join("bench.db").to_string_lossy().into_owned();
            let server = Server::start(&db, &dir.path().join("sqlite.log"), &client).await;
            bench_one("sqlite", &server, &client).await;
        }
        match pg::TestDb::create().await {
            None => println!("postgres: skipped ({} not set)", pg::ENV),
            Some(db) => {
                let url = db.url.clone();
                {
                    let a = Server::start(&url, &dir.path().join("pg-a.log"), &client).await;
                    let id = bench_one("postgres", &a, &client).await;
                    let b = Server::start(&url, &dir.path().join("pg-b.log"), &client).await;
                    bench_cross(&a, &b, &id, &client).await;
                }
                db.drop_database().await;
            }
        }
    });
}
