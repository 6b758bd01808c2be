//! Server benchmark on loopback: ingest throughput (batches of 100, durable on SQLite) and
//! predict / plan latency percentiles under concurrent clients.
//!
//! Targets (DESIGN.md 8): 10,000 readings/s in batches of 100 on SQLite; predict p99 < 10 ms at
//! 200 requests/s from 50 concurrent clients. Every request goes to 127.0.0.1 only; the run is
//! bounded in count and time (about 30 s). Prints its figures; asserts nothing.
//!
//!   cargo bench --bench server

#[path = "../tests/common/fields.rs"]
mod fields;
#[path = "common/server.rs"]
mod server;

use std::sync::Arc;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use server::BenchServer;

const PLOT_COLUMNS: usize = 15;
const RANGES: usize = 25;

fn field_body() -> Value {
    let mut body = fields::rows_ranges_body(
        "bench (paper-sized: 15 x 25, alley every 5)",
        (PLOT_COLUMNS, RANGES, 5),
        |c, r| format!("{c}-{r}"),
        |c, r| (c * RANGES + r).is_multiple_of(9),
    );
    body["gp"] =
        json!({"outputscale": 9.0, "lengthscales": [3.0, 4.0], "nugget": 0.01, "mean": "data"});
    body
}

fn truth(c: usize, r: usize) -> f64 {
    50.0 + 8.0 * (c as f64 / 3.0).sin() + 5.0 * (r as f64 / 5.0).cos()
}

fn batch(tag: &str, b: usize) -> Value {
    let readings: Vec<Value> = (0..100)
        .map(|i| {
            let k = b * 100 + i;
            let (c, r) = (k % PLOT_COLUMNS, 1 + (k / PLOT_COLUMNS) % RANGES);
            let kind = if k.is_multiple_of(10) { "static" } else { "mobile" };
            json!({"measurement_id": format!("{tag}-{b}-{i}"), "plot_id": format!("{c}-{r}"), "kind": kind,
                "value": truth(c, r) + ((k * 7919) % 13) as f64 * 0.1 - 0.6})
        })
        .collect();
    json!({ "measurements": readings })
}

fn percentile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() as f64 - 1.0) * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn report(what: &str, mut ms: Vec<f64>, wall: Duration) {
    ms.sort_by(f64::total_cmp);
    println!(
        "{what:<44} n={:<5} rate={:>7.1}/s  p50={:>7.2} ms  p90={:>7.2} ms  p99={:>7.2} ms  max={:>7.2} ms",
        ms.len(),
        ms.len() as f64 / wall.as_secs_f64(),
        percentile(&ms, 0.5),
        percentile(&ms, 0.9),
        percentile(&ms, 0.99),
        ms.last().copied().unwrap_or(f64::NAN),
    );
}

async fn post(client: &reqwest::Client, url: &str, body: &Value) -> Value {
    let resp = client.post(url).json(body).send().await.expect("request");
    let status = resp.status();
    let json: Value = resp.json().await.expect("JSON");
    assert!(status.is_success(), "{url}: {status} {json}");
    json
}

async fn ingest(base: &str, field: &str, clients: usize, batches: usize) {
    let url = format!("{base}/v1/fields/{field}/measurements");
    let started = Instant::now();
    let mut tasks = Vec::new();
    for k in 0..clients {
        let url = url.clone();
        tasks.push(tokio::spawn(async move {
            let client = reqwest::Client::builder().no_proxy().build().unwrap();
            let mut ms = Vec::new();
            for b in (k..batches).step_by(clients) {
                let t = Instant::now();
                let r = post(&client, &url, &batch(&format!("c{clients}"), b)).await;
                assert_eq!(r["accepted"], 100);
                ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            ms
        }));
    }
    let mut ms = Vec::new();
    for t in tasks {
        ms.extend(t.await.unwrap());
    }
    let wall = started.elapsed();
    println!(
        "ingest, {clients} client(s), {batches} batches of 100: {:>8.0} readings/s (committed before each response)",
        (batches * 100) as f64 / wall.as_secs_f64()
    );
    report(&format!("  batch latency ({clients} client(s))"), ms, wall);
}

/// `clients` clients together sending `rate` requests/s for `duration`, each on a fixed schedule.
async fn paced(
    base: &str,
    path: &str,
    body: Value,
    clients: usize,
    rate: f64,
    duration: Duration,
) -> (Vec<f64>, Duration) {
    let url = Arc::new(format!("{base}{path}"));
    let body = Arc::new(body);
    let per_client = Duration::from_secs_f64(clients as f64 / rate);
    let started = Instant::now();
    let mut tasks = Vec::new();
    for k in 0..clients {
        let (url, body) = (url.clone(), body.clone());
        tasks.push(tokio::spawn(async move {
            let client = reqwest::Client::builder().no_proxy().build().unwrap();
            // Stagger the clients evenly over one period.
            let mut next = started + per_client.mul_f64(k as f64 / clients as f64);
            let mut ms = Vec::new();
            while next < started + duration {
                tokio::time::sleep_until(next.into()).await;
                let t = Instant::now();
                post(&client, &url, &body).await;
                ms.push(t.elapsed().as_secs_f64() * 1e3);
                next += per_client;
            }
            ms
        }));
    }
    let mut ms = Vec::new();
    for t in tasks {
        ms.extend(t.await.unwrap());
    }
    (ms, started.elapsed())
}

async fn run() {
    // The library's own serving loop (connection limits and timeouts, graceful shutdown).
    let server = BenchServer::start("bench.db").await;
    let base = server.base.clone();
    let client = reqwest::Client::builder().no_proxy().build().unwrap();
    println!("phenoplan server benchmark on {base} (SQLite file, WAL, synchronous=FULL)");

    let created = post(&client, &format!("{base}/v1/fields"), &field_body()).await;
    let field = created["id"].as_str().unwrap().to_string();
    ingest(&base, &field, 1, 100).await;
    ingest(&base, &field, 4, 200).await;

    // Warm up the session (replay of the 30,000 readings), then measure.
    let ids: Vec<String> = (0..20)
        .map(|k| format!("{}-{}", k % PLOT_COLUMNS, 1 + (k * 7) % RANGES))
        .collect();
    let predict_path = format!("/v1/fields/{field}/predict");
    let t = Instant::now();
    post(
        &client,
        &format!("{base}{predict_path}"),
        &json!({"plot_ids": ids}),
    )
    .await;
    println!(
        "first predict after ingest (replays 30,000 readings into the session): {:.1} ms",
        t.elapsed().as_secs_f64() * 1e3
    );

    let (ms, wall) = paced(
        &base,
        &predict_path,
        json!({"plot_ids": ids}),
        50,
        200.0,
        Duration::from_secs(10),
    )
    .await;
    report("predict 20 plots, 50 clients at 200 req/s", ms, wall);
    let (ms, wall) = paced(
        &base,
        &predict_path,
        json!({}),
        50,
        200.0,
        Duration::from_secs(5),
    )
    .await;
    report("predict all 375 plots, 50 clients at 200 req/s", ms, wall);

    let plan_path = format!("{base}/v1/fields/{field}/plan");
    for (slack, n) in [(0, 30), (15, 10)] {
        let mut ms = Vec::new();
        let mut planner_ms = Vec::new();
        let started = Instant::now();
        for seed in 0..n {
            let body = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 4, "slack": slack, "seed": seed});
            let t = Instant::now();
            let plan = post(&client, &plan_path, &body).await;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            assert!(plan["score"].as_f64().unwrap().is_finite());
            planner_ms.push(plan["elapsed_ms"].as_f64().unwrap());
        }
        let wall = started.elapsed();
        report(
            &format!("plan p=4 slack={slack} (one client, end to end)"),
            ms,
            wall,
        );
        report("  of which in the planner (elapsed_ms)", planner_ms, wall);
    }
    team_plans(&client, &plan_path).await;
    drop(client);
    server.stop().await;
}

/// A plan for one robot with three other robots' plans active (conditioned on their pending
/// observations, their corridors reserved) against the same robot planning alone; paper-sized
/// field, p = 4, slack 5, from the four corners of the headland.
async fn team_plans(client: &reqwest::Client, plan_path: &str) {
    let corners = [[0, 0], [0, 28], [30, 0], [30, 28]];
    let body = |robot: &str, cell: [usize; 2], seed: u64| {
        json!({"pose": {"cell": cell, "heading": if cell[0] == 0 { "S" } else { "N" }}, "p": 4,
            "slack": 5, "seed": seed, "robot_id": robot, "ttl_s": 3600})
    };
    let time = |robot: &'static str, n: u64| async move {
        let mut ms = Vec::new();
        let mut planner_ms = Vec::new();
        let mut conditioned = 0;
        let started = Instant::now();
        for seed in 0..n {
            let t = Instant::now();
            let plan = post(client, plan_path, &body(robot, corners[0], seed)).await;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
            planner_ms.push(plan["elapsed_ms"].as_f64().unwrap());
            conditioned = plan["conditioned_on"].as_array().map_or(0, Vec::len);
        }
        (ms, planner_ms, conditioned, started.elapsed())
    };
    let (ms, planner_ms, _, wall) = time("solo", 20).await;
    report("team: plan for one robot alone (end to end)", ms, wall);
    report("  of which in the planner (elapsed_ms)", planner_ms, wall);
    for (k, cell) in corners.iter().enumerate().skip(1) {
        post(client, plan_path, &body(&format!("mate-{k}"), *cell, 0)).await;
    }
    let (ms, planner_ms, conditioned, wall) = time("solo", 20).await;
    report(
        &format!("team: the same with {conditioned} other active plans"),
        ms,
        wall,
    );
    report("  of which in the planner (elapsed_ms)", planner_ms, wall);
}

fn main() {
    // RUST_LOG=phenoplan=debug shows the planner's per-search figures.
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(run());
}
