//! Large fields through the real server on loopback (`cargo bench --bench large_server`; prints
//! its figures, asserts nothing): a 10,000-plot field (100 plot columns x 100 ranges, 2,000
//! readings) and a 100,000-plot field (250 x 400, alleys every 10, 20,000 readings), the 4
//! features of `benches/gp.rs`, `gp.approximation` left to `auto` (the Vecchia GP on both).
//!
//! For each: create (the whole plot list in one body), ingest (batches of 10,000, durable on
//! SQLite), fit (default options), predict every plot (one page of up to 100,000) with its MAE
//! against the generating truth, and plans (p = 4, slack 5) from three poses; then the process's
//! peak RSS (server and client share it: an upper bound of the server's).
//! Targets (issue 17): 10k: fit < 1 s, predict all < 200 ms, plan < 300 ms; 100k: create +
//! ingest < 10 s, fit < 30 s, predict all < 2 s, plan < 1 s, RSS < 4 GB.

#[path = "common/plots.rs"]
mod plots;
#[path = "common/server.rs"]
mod server;

use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand::seq::index::sample;
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};
use server::BenchServer;

/// Plot `i`'s id, position and features, and its true value.
fn plots_of(columns: usize, ranges: usize) -> (Vec<Value>, Vec<f64>) {
    let mut uniform = plots::uniform_stream();
    let (mut bodies, mut truth) = (Vec::new(), Vec::new());
    for i in 0..columns * ranges {
        let f = plots::plot_features(i, columns, &mut uniform);
        bodies.push(json!({"id": format!("p{i}"),
            "position": {"column": i % columns, "range": i / columns + 1}, "features": f}));
        truth.push(120.0 + plots::smooth_signal(f));
    }
    (bodies, truth)
}

async fn post(client: &reqwest::Client, url: &str, body: &Value) -> (Value, Duration) {
    let t = Instant::now();
    let resp = client.post(url).json(body).send().await.expect("request");
    let status = resp.status();
    let json: Value = resp.json().await.expect("JSON body");
    assert!(status.is_success(), "{url}: {status}: {json}");
    (json, t.elapsed())
}

fn ms(d: Duration) -> String {
    format!("{:.0} ms", d.as_secs_f64() * 1e3)
}

/// Peak resident set of this process (VmHWM), in MB.
fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

async fn field_run(
    base: &str,
    client: &reqwest::Client,
    columns: usize,
    ranges: usize,
    readings: usize,
) {
    let n = columns * ranges;
    let name = format!("{n} plots ({columns} x {ranges}), {readings} readings");
    let (plots, truth) = plots_of(columns, ranges);
    let body = json!({
        "name": name,
        "layout": {"rows_ranges": {"plot_columns": columns, "ranges": ranges, "alley_every": 10}},
        "features": ["column", "range", "leaf", "veg"],
        "plots": plots,
        "noise": {"static_std": 0.5, "mobile_std": 2.5},
        "gp": {"outputscale": 100.0, "lengthscales": [8.0, 8.0, 0.3, 0.3], "nugget": 0.01, "mean": "data"},
    });
    let started = Instant::now();
    let (created, create_time) = post(client, &format!("{base}/v1/fields"), &body).await;
    let id = created["id"].as_str().unwrap().to_string();
    // A seeded random subset of the plots (as benches/large.rs), a quarter static.
    let mut read = sample(&mut ChaCha8Rng::seed_from_u64(1), n, readings).into_vec();
    read.sort_unstable();
    let all: Vec<Value> = (read.iter().enumerate())
        .map(|(k, &i)| {
            let (kind, noise) = if k % 4 == 0 {
                ("static", 0.5)
            } else {
                ("mobile", 2.5)
            };
            let wobble = noise * (((i * 7919) % 1000) as f64 / 500.0 - 1.0);
            json!({"measurement_id": format!("m{k}"), "plot_id": format!("p{i}"), "kind": kind,
                "value": truth[i] + wobble})
        })
        .collect();
    let measurements = format!("{base}/v1/fields/{id}/measurements");
    let t = Instant::now();
    for batch in all.chunks(10_000) {
        post(client, &measurements, &json!({"measurements": batch})).await;
    }
    let ingest_time = t.elapsed();
    let total = started.elapsed();
    let field: Value = (client.get(format!("{base}/v1/fields/{id}")).send().await)
        .expect("GET field")
        .json()
        .await
        .expect("JSON body");
    println!(
        "{name}: create {} + ingest {} = {} (approximation at creation {}, after ingest {})",
        ms(create_time),
        ms(ingest_time),
        ms(total),
        created["approximation"],
        field["approximation"]
    );
    let (fit, fit_time) = post(client, &format!("{base}/v1/fields/{id}/fit"), &json!({})).await;
    println!(
        "{name}: fit {} (of which the fit under the field's lock {:.0} ms; LML {:.1}, {} iterations, lengthscales {})",
        ms(fit_time),
        fit["elapsed_ms"].as_f64().unwrap_or(f64::NAN),
        fit["log_marginal_likelihood"].as_f64().unwrap_or(f64::NAN),
        fit["iterations"],
        fit["hyperparameters"]["lengthscales"]
    );
    let predict = format!("{base}/v1/fields/{id}/predict");
    let mut times = Vec::new();
    let mut mae = f64::NAN;
    for _ in 0..3 {
        let (answer, time) = post(client, &predict, &json!({"limit": 100_000})).await;
        times.push(time);
        let rows = answer["predictions"].as_array().unwrap();
        mae = rows
            .iter()
            .map(|r| {
                let i: usize = r["plot_id"].as_str().unwrap()[1..].parse().unwrap();
                (r["mean"].as_f64().unwrap() - truth[i]).abs()
            })
            .sum::<f64>()
            / rows.len() as f64;
    }
    times.sort();
    let (_, page_time) = post(client, &predict, &json!({})).await;
    println!(
        "{name}: predict the first page (default 20,000): {}",
        ms(page_time)
    );
    println!(
        "{name}: predict all {} plots, median of 3: {} (MAE vs truth {mae:.4})",
        n,
        ms(times[1])
    );
    let plan = format!("{base}/v1/fields/{id}/plan");
    for (cell, heading) in [
        ([0, 0], "E"),
        ([0, 2 * columns - 2], "W"),
        ([0, columns], "E"),
    ] {
        let body = json!({"pose": {"cell": cell, "heading": heading}, "p": 4, "slack": 5});
        let (answer, time) = post(client, &plan, &body).await;
        println!(
            "{name}: plan p=4 slack=5 from {cell:?} {heading}: {} (planner {:.0} ms, length {}, complete {})",
            ms(time),
            answer["elapsed_ms"].as_f64().unwrap_or(f64::NAN),
            answer["length"],
            answer["complete"]
        );
    }
    println!("{name}: peak RSS so far {:.0} MB", peak_rss_mb());
}

async fn run() {
    let server = BenchServer::start("large.db").await;
    let base = server.base.clone();
    let client = reqwest::Client::builder()
        .no_proxy()
        .timeout(Duration::from_secs(600))
        .build()
        .unwrap();
    println!("phenoplan large-field benchmark on {base} (SQLite file)");
    field_run(&base, &client, 100, 100, 2_000).await;
    field_run(&base, &client, 250, 400, 20_000).await;
    drop(client);
    server.stop().await;
}

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(run());
}
