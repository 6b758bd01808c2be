//! The server under overload, through the real binary: connection timeouts and limit, bounded
//! metrics labels, the heavy-work queue, big creates off the async workers, the bounded session
//! cache, and a shutdown that ends within its timeout while heavy work runs.

use std::time::{Duration, Instant};

use reqwest::{Method, StatusCode};
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::helpers::{
    ChildServer, assert_problem, grid_field, grid_readings, healthz_median, metric, reading,
    test_field,
};

const FAST: Duration = Duration::from_millis(100);

/// Reads `stream` until the server closes it (EOF or reset); the time that took, or `None`
/// if it is still open after `max`.
async fn closed_within(stream: &mut TcpStream, max: Duration) -> Option<Duration> {
    let start = Instant::now();
    let mut buf = [0u8; 4096];
    loop {
        let left = max.checked_sub(start.elapsed())?;
        match tokio::time::timeout(left, stream.read(&mut buf)).await {
            Err(_) => return None,
            Ok(Ok(0)) | Ok(Err(_)) => return Some(start.elapsed()),
            Ok(Ok(_)) => {}
        }
    }
}

/// Reads until `needle` has arrived (bounded by 5 s).
async fn read_until(stream: &mut TcpStream, needle: &[u8]) -> Vec<u8> {
    let mut got = Vec::new();
    let mut buf = [0u8; 4096];
    let start = Instant::now();
    while !got.windows(needle.len()).any(|w| w == needle) {
        assert!(
            start.elapsed() < Duration::from_secs(5),
            "no {needle:?} in {got:?}"
        );
        let n = tokio::time::timeout(Duration::from_secs(5), stream.read(&mut buf))
            .await
            .expect("read in time")
            .expect("read");
        assert!(n > 0, "closed before {needle:?}: {got:?}");
        got.extend_from_slice(&buf[..n]);
    }
    got
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn partial_empty_slow_and_idle_connections_are_closed_after_their_timeouts() {
    let server = ChildServer::on_fresh_sqlite(&[
        "--header-read-timeout-ms",
        "600",
        "--idle-timeout-ms",
        "1500",
    ]);
    let api = server.api();
    let addr = server.addr().to_string();
    let mut empty = TcpStream::connect(&addr).await.unwrap();
    let mut partial = TcpStream::connect(&addr).await.unwrap();
    partial
        .write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n")
        .await
        .unwrap();
    // A head trickled one byte every 100 ms never completes within the timeout.
    let slow = TcpStream::connect(&addr).await.unwrap();
    let (mut slow_read, mut slow_write) = slow.into_split();
    let trickle = tokio::spawn(async move {
        for byte in b"GET /healthz HTTP/1.1\r\nX-Slow: ".iter().cycle().take(60) {
            if slow_write.write_all(&[*byte]).await.is_err() {
                return;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    });
    // A kept-alive connection that goes quiet after one answer.
    let mut idle = TcpStream::connect(&addr).await.unwrap();
    idle.write_all(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        .await
        .unwrap();
    read_until(&mut idle, b"\"ok\"").await;
    let answered = Instant::now();
    let median = healthz_median(&api, 9).await;
    assert!(
        median < FAST,
        "healthz median {median:?} while slow clients wait"
    );

    let empty_closed = closed_within(&mut empty, Duration::from_secs(5)).await;
    let partial_closed = closed_within(&mut partial, Duration::from_secs(5)).await;
    assert!(empty_closed.is_some(), "an empty connection stays open");
    assert!(partial_closed.is_some(), "a partial head stays open");
    let mut buf = [0u8; 1024];
    let slow_closed = tokio::time::timeout(Duration::from_secs(5), async {
        loop {
            match slow_read.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(_) => {}
            }
        }
    })
    .await;
    assert!(slow_closed.is_ok(), "a trickled head stays open");
    trickle.abort();
    let idle_closed = closed_within(&mut idle, Duration::from_secs(6))
        .await
        .expect("an idle keep-alive connection stays open");
    let idle_for = answered.elapsed();
    assert!(
        idle_for >= Duration::from_millis(1300),
        "idle connection closed after {idle_for:?} ({idle_closed:?}), before --idle-timeout-ms"
    );
    // A fresh client: the first one's pooled connection has been idle for as long as the one
    // just closed, so the server may be closing it right now (a send on it would fail). The
    // first client is dropped, which closes its pooled connection from this side too.
    drop(api);
    let api = server.api();
    assert!(metric(&api, "phenoplan_connections_open").await >= 1.0);
    assert!(metric(&api, "phenoplan_connections_timed_out_total").await >= 4.0);
    // The new client's kept-alive connection is open (and perhaps the old client's until the
    // server has seen it close); the closed ones are not. A closed connection leaves the gauge
    // when its task ends, which on a loaded machine can lag the close by a moment.
    let mut open = metric(&api, "phenoplan_connections_open").await;
    let settle = Instant::now();
    while open > 2.0 && settle.elapsed() < Duration::from_secs(5) {
        tokio::time::sleep(Duration::from_millis(100)).await;
        open = metric(&api, "phenoplan_connections_open").await;
    }
    assert!(open <= 2.0, "{open} connections open after the timeouts");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_connection_over_the_limit_gets_503_with_retry_after() {
    let server = ChildServer::on_fresh_sqlite(&["--max-connections", "3"]);
    let addr = server.addr().to_string();
    let mut held = Vec::new();
    for _ in 0..3 {
        held.push(TcpStream::connect(&addr).await.unwrap());
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    let mut extra = TcpStream::connect(&addr).await.unwrap();
    let mut answer = Vec::new();
    tokio::time::timeout(Duration::from_secs(5), extra.read_to_end(&mut answer))
        .await
        .expect("the refusal comes at once")
        .expect("read the refusal");
    let text = String::from_utf8_lossy(&answer).to_lowercase();
    assert!(text.starts_with("http/1.1 503"), "{text}");
    assert!(text.contains("retry-after: 1"), "{text}");
    assert!(
        text.contains("content-type: application/problem+json"),
        "{text}"
    );
    assert!(
        text.contains("urn:phenoplan:problem:too-many-connections"),
        "{text}"
    );
    // Free two slots: the client's pool may open a second connection before it reuses the first.
    held.truncate(1);
    tokio::time::sleep(Duration::from_millis(200)).await;
    let api = server.api();
    assert!(healthz_median(&api, 5).await < FAST);
    held.clear();
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert!(metric(&api, "phenoplan_connections_refused_total").await >= 1.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn made_up_methods_and_paths_do_not_grow_the_metrics() {
    let server = ChildServer::on_fresh_sqlite(&[]);
    let api = server.api();
    for i in 0..300 {
        let method = Method::from_bytes(format!("BREW{i}").as_bytes()).unwrap();
        let resp = api
            .client
            .request(method, api.url(&format!("/made/up/{i}")))
            .send()
            .await
            .unwrap();
        assert!(resp.status().is_client_error());
    }
    let text = api.get("/metrics").await.text().await.unwrap();
    let series = text
        .lines()
        .filter(|l| l.starts_with("phenoplan_http_requests_total{"))
        .count();
    assert!(series <= 3, "{series} request series:\n{text}");
    assert!(text.contains("route=\"other\",method=\"other\""), "{text}");
    assert!(
        !text.contains("BREW") && !text.contains("/made/up"),
        "{text}"
    );
}

/// A fitted 20 x 40 field (800 plots, each read once): its fit takes many seconds.
async fn big_fitted_field(api: &crate::helpers::Api) -> String {
    let (id, _) = api.create_field(&grid_field(20, 40, true)).await;
    api.ingest(&id, grid_readings(20, 40, "big")).await;
    id
}

/// Starts a long fit of `field` in the background and waits until it holds a heavy turn.
async fn start_long_fit(api: &crate::helpers::Api, field: &str) -> tokio::task::JoinHandle<()> {
    let (api2, field) = (api.clone(), field.to_string());
    let fit = tokio::spawn(async move {
        let _ = api2
            .post_json(
                &format!("/v1/fields/{field}/fit"),
                &json!({"restarts": 20, "max_iterations": 200}),
            )
            .await;
    });
    let start = Instant::now();
    while metric(api, "phenoplan_heavy_running").await < 1.0 {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the fit never started"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    fit
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn heavy_work_waits_its_turn_then_503_while_cheap_requests_pass() {
    let server = ChildServer::on_fresh_sqlite(&[
        "--max-concurrent-heavy",
        "1",
        "--heavy-queue-timeout-ms",
        "300",
    ]);
    let api = server.api();
    let big = big_fitted_field(&api).await;
    let (small, _) = api.create_field(&test_field(true)).await;
    api.ingest(
        &small,
        json!([reading("s1", 0, 1, "static"), reading("s2", 1, 2, "static")]),
    )
    .await;
    let fit = start_long_fit(&api, &big).await;

    let started = Instant::now();
    let resp = api
        .post_json(&format!("/v1/fields/{small}/fit"), &json!({}))
        .await;
    let waited = started.elapsed();
    let retry_after = resp.headers().get("retry-after").cloned();
    let body = assert_problem(resp, StatusCode::SERVICE_UNAVAILABLE, None).await;
    assert_eq!(body["type"], "urn:phenoplan:problem:overloaded");
    assert!(retry_after.is_some(), "503 without Retry-After");
    assert!(
        waited >= Duration::from_millis(250),
        "refused after {waited:?}"
    );
    assert!(waited < Duration::from_secs(5), "refused after {waited:?}");
    let plan = api
        .post_json(
            &format!("/v1/fields/{small}/plan"),
            &json!({"pose": {"cell": [0, 0], "heading": "S"}}),
        )
        .await;
    assert_eq!(plan.status(), StatusCode::SERVICE_UNAVAILABLE);

    // Cheap requests do not queue behind the fit.
    for i in 0..5 {
        let t = Instant::now();
        api.ingest(&small, json!([reading(&format!("q{i}"), 2, 3, "mobile")]))
            .await;
        let predict = api
            .post_json(
                &format!("/v1/fields/{small}/predict"),
                &json!({"plot_ids": ["c0r1"]}),
            )
            .await;
        assert_eq!(predict.status(), StatusCode::OK);
        assert_eq!(api.get("/v1/fields").await.status(), StatusCode::OK);
        assert!(
            t.elapsed() < Duration::from_secs(1),
            "cheap requests took {:?}",
            t.elapsed()
        );
    }
    let median = healthz_median(&api, 9).await;
    assert!(
        median < FAST,
        "healthz median {median:?} during a heavy fit"
    );
    assert!(metric(&api, "phenoplan_heavy_rejected_total").await >= 2.0);
    fit.abort();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn huge_creates_run_off_the_async_workers() {
    let server = ChildServer::on_fresh_sqlite(&[]);
    let api = server.api();
    // About 4M cells each, two plots: a few hundred bytes of request.
    let huge = json!({
        "name": "huge",
        "layout": {"rows_ranges": {"plot_columns": 1000, "ranges": 2000, "alley_every": 100}},
        "features": ["x"],
        "plots": [
            {"id": "a", "position": {"column": 0, "range": 1}, "features": [0.0]},
            {"id": "b", "position": {"column": 999, "range": 2000}, "features": [1.0]},
        ],
        "noise": {"static_std": 0.5, "mobile_std": 2.5},
    });
    let creates: Vec<_> = (0..4)
        .map(|_| {
            let (api, huge) = (api.clone(), huge.clone());
            tokio::spawn(async move { api.post_json("/v1/fields", &huge).await.status() })
        })
        .collect();
    tokio::time::sleep(Duration::from_millis(100)).await;
    let median = healthz_median(&api, 9).await;
    assert!(
        median < FAST,
        "healthz median {median:?} during four huge creates"
    );
    for create in creates {
        let status = create.await.unwrap();
        // Created, or refused by a cell bound: never a 5xx.
        assert!(
            status == StatusCode::CREATED || status == StatusCode::UNPROCESSABLE_ENTITY,
            "{status}"
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_session_cache_stays_within_its_bound_and_deleting_frees_it() {
    let budget = 150_000.0;
    let server = ChildServer::on_fresh_sqlite(&["--cache-bytes", "150000"]);
    let api = server.api();
    let mut fields = Vec::new();
    let mut first_answer: Option<Value> = None;
    for i in 0..30 {
        let (id, _) = api.create_field(&test_field(true)).await;
        api.ingest(
            &id,
            json!([
                reading(&format!("a{i}"), 0, 1, "static"),
                reading(&format!("b{i}"), 2, 4, "mobile")
            ]),
        )
        .await;
        let answer = api
            .json_ok(
                api.post_json(&format!("/v1/fields/{id}/predict"), &json!({}))
                    .await,
            )
            .await;
        first_answer.get_or_insert(answer["predictions"].clone());
        let bytes = metric(&api, "phenoplan_session_cache_bytes").await;
        assert!(bytes <= budget, "cache at {bytes} bytes, bound {budget}");
        fields.push(id);
    }
    assert!(metric(&api, "phenoplan_session_cache_evictions_total").await >= 1.0);
    assert!(healthz_median(&api, 5).await < FAST);
    assert!(metric(&api, "phenoplan_session_cache_fields").await < 30.0);
    // An evicted field is rebuilt from the store with the same answer.
    let again = api
        .json_ok(
            api.post_json(&format!("/v1/fields/{}/predict", fields[0]), &json!({}))
                .await,
        )
        .await;
    assert_eq!(Some(again["predictions"].clone()), first_answer);
    for id in &fields {
        assert_eq!(
            api.delete(&format!("/v1/fields/{id}")).await.status(),
            StatusCode::NO_CONTENT
        );
    }
    assert_eq!(metric(&api, "phenoplan_session_cache_bytes").await, 0.0);
    assert_eq!(metric(&api, "phenoplan_session_cache_fields").await, 0.0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_during_a_long_fit_exits_within_the_shutdown_timeout() {
    let server = ChildServer::on_fresh_sqlite(&["--shutdown-timeout-ms", "1500"]);
    let api = server.api();
    let big = big_fitted_field(&api).await;
    let fit = start_long_fit(&api, &big).await;
    let (clean, took) =
        tokio::task::spawn_blocking(move || server.terminate_within(Duration::from_secs(15)))
            .await
            .unwrap()
            .expect("the server did not exit within 15 s of SIGTERM");
    assert!(clean, "the server did not exit cleanly");
    assert!(
        took < Duration::from_millis(3000),
        "exit took {took:?} (timeout 1.5 s)"
    );
    fit.abort();
}
