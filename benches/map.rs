//! Map and live-page benchmark (plain harness, prints figures, asserts nothing): the server's
//! time and payload for `map.svg` (each layer), `map.png` and the page's `live.json` on the demo
//! field (200 plots) and a 20,000-plot field (100 plot columns x 200 ranges, 600 readings, one
//! plan), through the full router in process (no socket), on a SQLite file; then the browser's
//! time: headless Chromium opening each field's live page from a server on 127.0.0.1 until both
//! maps are painted, and following a new batch of readings (skipped, saying so, when chromium
//! and chromedriver are not installed: `scripts/chromium.sh`).
//!
//! Target (issue 18): under 1 s on the server, under 1 MB per map and under 1 s for the browser
//! at 20,000 plots.
//!   cargo bench --bench map

#[path = "../tests/common/chromium.rs"]
mod chromium;
#[path = "../tests/common/fields.rs"]
mod fields;

use std::time::{Duration, Instant};

use axum::body::Body;
use axum::http::{Request, StatusCode};
use phenoplan::http::{AppState, Limits, router};
use serde_json::{Value, json};
use tower::ServiceExt;

async fn call(
    app: &axum::Router,
    method: &str,
    uri: &str,
    body: Option<&Value>,
) -> (StatusCode, Vec<u8>) {
    let mut request = Request::builder().method(method).uri(uri);
    let body = match body {
        Some(b) => {
            request = request.header("content-type", "application/json");
            Body::from(serde_json::to_vec(b).expect("JSON"))
        }
        None => Body::empty(),
    };
    let response = app
        .clone()
        .oneshot(request.body(body).expect("request"))
        .await
        .expect("response");
    let status = response.status();
    let bytes = axum::body::to_bytes(response.into_body(), 64 << 20)
        .await
        .expect("body");
    (status, bytes.to_vec())
}

fn big_field(columns: usize, ranges: usize) -> Value {
    let mut body = fields::rows_ranges_body(
        "large",
        (columns, ranges, 10),
        |c, r| format!("{c}-{r}"),
        |c, r| (c * ranges + r).is_multiple_of(50),
    );
    body["gp"] =
        json!({"outputscale": 25.0, "lengthscales": [8.0, 12.0], "nugget": 0.01, "mean": "data"});
    body["unit"] = json!("cm");
    body
}

fn readings(columns: &[usize], ranges: usize) -> Value {
    let mut out = Vec::new();
    for &c in columns {
        for r in 1..=ranges {
            let kind = if r.is_multiple_of(40) {
                "static"
            } else {
                "mobile"
            };
            out.push(json!({"measurement_id": format!("m-{c}-{r}"), "plot_id": format!("{c}-{r}"),
                "kind": kind, "value": 50.0 + (c as f64 / 9.0).sin() * 4.0 + (r as f64 / 17.0).cos() * 3.0}));
        }
    }
    json!({ "measurements": out })
}

async fn measure(app: &axum::Router, label: &str, uri: &str, runs: usize) {
    let mut times = Vec::with_capacity(runs);
    let mut bytes = 0;
    for _ in 0..runs {
        let start = Instant::now();
        let (status, body) = call(app, "GET", uri, None).await;
        times.push(start.elapsed());
        assert_eq!(status, StatusCode::OK, "{uri}");
        bytes = body.len();
    }
    times.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "{label:<34} median {:>8.1} ms  max {:>8.1} ms  {:>8} bytes",
        ms(times[runs / 2]),
        ms(times[runs - 1]),
        bytes
    );
}

async fn field_figures(app: &axum::Router, name: &str, id: &str, runs: usize) {
    for layer in ["mean", "std", "samples"] {
        measure(
            app,
            &format!("{name}: map.svg?layer={layer}"),
            &format!("/v1/fields/{id}/map.svg?layer={layer}&scale=fixed"),
            runs,
        )
        .await;
    }
    measure(
        app,
        &format!("{name}: map.png?layer=std"),
        &format!("/v1/fields/{id}/map.png?layer=std&scale=fixed"),
        runs,
    )
    .await;
    measure(
        app,
        &format!("{name}: live.json"),
        &format!("/fields/{id}/live.json"),
        runs,
    )
    .await;
}

/// Times from opening `/fields/{id}` until both maps show the field's version and have been
/// painted, over `runs` fresh page loads; then one update: a batch posted through the API until
/// the page shows the new version's maps.
async fn browser_figures(base: &str, app: &axum::Router, name: &str, id: &str, runs: usize) {
    let driver = chromium::Chromedriver::start();
    driver.wait_ready().await;
    let client = chromium::browser(&driver).await;
    let shown = |version: i64| {
        format!(
            "const done = arguments[0];
             const ok = ['map-0', 'map-1'].every((m) => document.getElementById(m).dataset.version === '{version}');
             if (!ok) return done(false);
             requestAnimationFrame(() => requestAnimationFrame(() => done(true)));"
        )
    };
    let wait = |version: i64| {
        let script = shown(version);
        let client = client.clone();
        async move {
            let start = Instant::now();
            loop {
                let painted = client.execute_async(&script, vec![]).await.expect("script");
                if painted == Value::Bool(true) || start.elapsed() > Duration::from_secs(120) {
                    return start.elapsed();
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        }
    };
    let (_, body) = call(app, "GET", &format!("/fields/{id}/live.json"), None).await;
    let version = serde_json::from_slice::<Value>(&body).expect("live")["version"]
        .as_i64()
        .expect("version");
    let mut loads = Vec::with_capacity(runs);
    for _ in 0..runs {
        let start = Instant::now();
        client
            .goto(&format!("{base}/fields/{id}"))
            .await
            .expect("open the page");
        wait(version).await;
        loads.push(start.elapsed());
    }
    loads.sort();
    let batch = json!({"measurements": [{"measurement_id": format!("browser-{version}"),
        "plot_id": "2-1", "kind": "mobile", "value": 45.0}]});
    let start = Instant::now();
    let (status, _) = call(
        app,
        "POST",
        &format!("/v1/fields/{id}/measurements"),
        Some(&batch),
    )
    .await;
    assert_eq!(status, StatusCode::OK);
    let follow = start.elapsed() + wait(version + 1).await;
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "{name}: browser opens the live page, both maps painted: median {:>7.0} ms  max {:>7.0} ms ({runs} loads)",
        ms(loads[runs / 2]),
        ms(loads[runs - 1])
    );
    println!(
        "{name}: browser follows a new batch (post to maps painted):  {:>7.0} ms",
        ms(follow)
    );
    client.close().await.expect("close the browser");
}

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("runtime");
    runtime.block_on(async {
        let dir = tempfile::tempdir().expect("temp dir");
        let database = format!("sqlite://{}", dir.path().join("bench.db").display());
        let store = phenoplan::store::open(&database).await.expect("store");
        let state = AppState::new(store, Limits::default(), None);
        let app = router(state.clone());
        // The same state served on 127.0.0.1 for the browser.
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
            .await
            .expect("a port");
        let base = format!("http://{}", listener.local_addr().expect("address"));
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(phenoplan::http::run(listener, state, async {
            let _ = stopped.await;
        }));
        let browser = chromium::available();
        if !browser {
            println!("(browser figures skipped: chromium and chromedriver are not installed; see scripts/chromium.sh)");
        }

        let demo: Value = serde_json::from_str(
            &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/data/demo_field.json"))
                .expect("demo field"),
        )
        .expect("JSON");
        let (_, body) = call(&app, "POST", "/v1/fields", Some(&demo)).await;
        let id = serde_json::from_slice::<Value>(&body).expect("field")["id"]
            .as_str()
            .expect("id")
            .to_string();
        let batch = json!({"measurements": [
            {"measurement_id": "a", "plot_id": "2-1", "kind": "static", "value": 47.2},
            {"measurement_id": "b", "plot_id": "6-3", "kind": "mobile", "value": 46.0}]});
        call(
            &app,
            "POST",
            &format!("/v1/fields/{id}/measurements"),
            Some(&batch),
        )
        .await;
        let plan = json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 4, "slack": 2});
        call(&app, "POST", &format!("/v1/fields/{id}/plan"), Some(&plan)).await;
        field_figures(&app, "demo (200 plots)", &id, 20).await;
        let demo_id = id.clone();

        let start = Instant::now();
        let (status, body) = call(&app, "POST", "/v1/fields", Some(&big_field(100, 200))).await;
        assert_eq!(status, StatusCode::CREATED);
        let id = serde_json::from_slice::<Value>(&body).expect("field")["id"]
            .as_str()
            .expect("id")
            .to_string();
        let (status, _) = call(
            &app,
            "POST",
            &format!("/v1/fields/{id}/measurements"),
            Some(&readings(&[3, 40, 77], 200)),
        )
        .await;
        assert_eq!(status, StatusCode::OK);
        let plan =
            json!({"pose": {"cell": [0, 0], "heading": "E"}, "p": 2, "time_limit_ms": 20000});
        call(&app, "POST", &format!("/v1/fields/{id}/plan"), Some(&plan)).await;
        println!(
            "20,000-plot field set up in {:.1} s",
            start.elapsed().as_secs_f64()
        );
        field_figures(&app, "20,000 plots", &id, 5).await;
        if browser {
            browser_figures(&base, &app, "demo (200 plots)", &demo_id, 5).await;
            browser_figures(&base, &app, "20,000 plots", &id, 5).await;
        }
        let _ = stop.send(());
        server
            .await
            .expect("server task")
            .expect("the server shuts down");
    });
}
