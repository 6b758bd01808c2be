//! A bounded soak through the real binary: for about a minute, heavy clients plan and fit while
//! light clients ingest, predict, list and probe health. Checked: no 5xx but 503 with
//! Retry-After, small requests' p99 under 100 ms, the process's RSS under its bound, and every
//! acknowledged reading stored exactly once.

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::{Api, ChildServer, grid_field, grid_readings, reading, test_field};

const SOAK: Duration = Duration::from_secs(60);
const CACHE_BYTES: u64 = 64 << 20;
/// RSS bound: the cache bound plus the process's own baseline (runtime, pools, allocator arenas,
/// the heavy requests' working memory).
const RSS_BOUND: u64 = CACHE_BYTES + (256 << 20);

#[derive(Default)]
struct Log {
    /// Latencies of small requests.
    small: Vec<Duration>,
    /// Responses that break the rules (a 5xx other than 503 with Retry-After).
    violations: Vec<String>,
    /// Readings acknowledged with 200, by field.
    acknowledged: HashMap<String, Vec<String>>,
    heavy_ok: usize,
    heavy_refused: usize,
}

type Shared = Arc<Mutex<Log>>;

fn log(shared: &Shared) -> std::sync::MutexGuard<'_, Log> {
    shared.lock().unwrap()
}

/// Notes a response's status: 5xx is allowed only as 503 with Retry-After.
fn check(shared: &Shared, what: &str, resp: &reqwest::Response) {
    let status = resp.status();
    if status.is_server_error()
        && !(status == StatusCode::SERVICE_UNAVAILABLE
            && resp.headers().contains_key("retry-after"))
    {
        log(shared).violations.push(format!("{what}: {status}"));
    }
}

async fn heavy_client(api: Api, field: String, deadline: Instant, shared: Shared) {
    let mut round = 0u64;
    while Instant::now() < deadline {
        round += 1;
        let resp = if round.is_multiple_of(3) {
            api.post_json(
                &format!("/v1/fields/{field}/fit"),
                &json!({"restarts": 2, "max_iterations": 30, "seed": round}),
            )
            .await
        } else {
            api.post_json(
                &format!("/v1/fields/{field}/plan"),
                &json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 4, "slack": 4, "time_limit_ms": 400}),
            )
            .await
        };
        check(&shared, "heavy", &resp);
        let status = resp.status();
        let _ = resp.bytes().await;
        {
            let mut l = log(&shared);
            if status.is_success() {
                l.heavy_ok += 1;
            } else if status == StatusCode::SERVICE_UNAVAILABLE {
                l.heavy_refused += 1;
            }
        }
    }
}

async fn ingest_client(
    api: Api,
    tag: String,
    fields: Vec<String>,
    deadline: Instant,
    shared: Shared,
) {
    let mut seq = 0usize;
    while Instant::now() < deadline {
        let field = &fields[seq % fields.len()];
        let ids: Vec<String> = (0..20).map(|k| format!("{tag}-{seq}-{k}")).collect();
        let batch: Vec<Value> = ids
            .iter()
            .enumerate()
            .map(|(k, id)| {
                reading(
                    id,
                    k % 4,
                    1 + k % 6,
                    if k % 2 == 0 { "static" } else { "mobile" },
                )
            })
            .collect();
        let start = Instant::now();
        let resp = api.post_measurements(field, Value::Array(batch)).await;
        check(&shared, "ingest", &resp);
        let ok = resp.status() == StatusCode::OK;
        let _ = resp.bytes().await;
        let took = start.elapsed();
        {
            let mut l = log(&shared);
            l.small.push(took);
            if ok {
                l.acknowledged.entry(field.clone()).or_default().extend(ids);
            }
        }
        seq += 1;
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

async fn reader_client(api: Api, fields: Vec<String>, deadline: Instant, shared: Shared) {
    let mut round = 0usize;
    while Instant::now() < deadline {
        let field = &fields[round % fields.len()];
        let start = Instant::now();
        let resp = match round % 3 {
            0 => {
                api.post_json(
                    &format!("/v1/fields/{field}/predict"),
                    &json!({"plot_ids": ["c0r1", "c2r4"]}),
                )
                .await
            }
            1 => api.get("/v1/fields").await,
            _ => api.get("/healthz").await,
        };
        check(&shared, "small", &resp);
        let _ = resp.bytes().await;
        log(&shared).small.push(start.elapsed());
        round += 1;
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn soak_heavy_and_small_requests_from_several_clients() {
    let server = ChildServer::on_fresh_sqlite(&[
        "--max-concurrent-heavy",
        "1",
        "--heavy-queue-timeout-ms",
        "1000",
        "--cache-bytes",
        &CACHE_BYTES.to_string(),
    ]);
    let api = server.api();
    let mut heavy = Vec::new();
    for i in 0..2 {
        let (id, _) = api.create_field(&grid_field(10, 20, true)).await;
        api.ingest(&id, grid_readings(10, 20, &format!("seed{i}")))
            .await;
        heavy.push(id);
    }
    let mut light = Vec::new();
    for _ in 0..4 {
        light.push(api.create_field(&test_field(true)).await.0);
    }
    let shared: Shared = Arc::default();
    let deadline = Instant::now() + SOAK;
    let mut tasks = Vec::new();
    for field in &heavy {
        for _ in 0..2 {
            tasks.push(tokio::spawn(heavy_client(
                server.api(),
                field.clone(),
                deadline,
                shared.clone(),
            )));
        }
    }
    for c in 0..3 {
        // The heavy fields take readings too, so heavy work includes catch-ups.
        let mut fields = light.clone();
        fields.push(heavy[c % 2].clone());
        tasks.push(tokio::spawn(ingest_client(
            server.api(),
            format!("ing{c}"),
            fields,
            deadline,
            shared.clone(),
        )));
    }
    for _ in 0..2 {
        tasks.push(tokio::spawn(reader_client(
            server.api(),
            light.clone(),
            deadline,
            shared.clone(),
        )));
    }
    let mut max_rss = 0;
    while Instant::now() < deadline {
        max_rss = max_rss.max(server.rss_bytes());
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    for task in tasks {
        tokio::time::timeout(Duration::from_secs(60), task)
            .await
            .expect("a client did not finish")
            .expect("client task");
    }
    max_rss = max_rss.max(server.rss_bytes());

    let mut l = std::mem::take(&mut *log(&shared));
    assert!(l.violations.is_empty(), "forbidden 5xx: {:?}", l.violations);
    assert!(l.heavy_ok > 0, "no heavy request succeeded");
    let mut small = std::mem::take(&mut l.small);
    small.sort();
    let p99 = small[small.len() * 99 / 100];
    eprintln!(
        "soak: {} small requests, p50 {:?}, p99 {p99:?}; heavy {} ok, {} refused; max RSS {} MiB",
        small.len(),
        small[small.len() / 2],
        l.heavy_ok,
        l.heavy_refused,
        max_rss >> 20
    );
    assert!(
        p99 < Duration::from_millis(100),
        "small-request p99 {p99:?}"
    );
    assert!(max_rss < RSS_BOUND, "RSS {max_rss} above {RSS_BOUND}");
    let acknowledged = std::mem::take(&mut l.acknowledged);
    for (field, ids) in acknowledged {
        let stored = api.all_measurements(&field, 10_000).await;
        let stored_ids: Vec<&str> = stored
            .iter()
            .map(|m| m["measurement_id"].as_str().unwrap())
            .collect();
        let unique: HashSet<&str> = stored_ids.iter().copied().collect();
        assert_eq!(
            unique.len(),
            stored_ids.len(),
            "a reading stored twice in {field}"
        );
        for id in &ids {
            assert!(
                unique.contains(id.as_str()),
                "acknowledged reading {id} missing in {field}"
            );
        }
    }
}
