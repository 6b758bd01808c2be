//! The live page: in a real browser (headless Chromium driven through chromedriver with
//! fantoccini) and, without one, its payload, caching, compression and auth over HTTP.
//!
//! The `browser_*` tests need Debian's `chromium` and `chromium-driver` (`scripts/chromium.sh`
//! installs them; `.ci/run` calls it). nextest's default profile counts them as skipped; the
//! `ci` profile runs them and they fail, saying what is missing, when the browser is absent.
//! Every request goes to 127.0.0.1: the server under test and chromedriver both listen there.

use std::time::{Duration, Instant};

use phenoplan::http::Limits;
use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::{TestApp, plot_id, rows_ranges_field};

#[path = "../common/chromium.rs"]
mod chromium;
use chromium::{Chromedriver, browser};

/// The app served in this process on 127.0.0.1:0 ([`TestApp`]), on a fresh SQLite file, with a
/// client of its own (long timeout, optional bearer token).
struct App {
    base: String,
    client: reqwest::Client,
    token: Option<String>,
    server: TestApp,
    _dir: tempfile::TempDir,
}

impl App {
    async fn spawn(token: Option<&str>) -> App {
        let dir = tempfile::tempdir().expect("temp dir");
        let database = format!("sqlite://{}", dir.path().join("live.db").display());
        let server = TestApp::spawn_with(&database, Limits::default(), token).await;
        App {
            base: server.api().base,
            client: reqwest::Client::builder()
                .timeout(Duration::from_secs(120))
                .no_proxy()
                .build()
                .expect("client"),
            token: token.map(str::to_string),
            server,
            _dir: dir,
        }
    }

    async fn stop(self) {
        self.server.stop().await;
    }

    fn get(&self, path: &str) -> reqwest::RequestBuilder {
        let rb = self.client.get(format!("{}{path}", self.base));
        match &self.token {
            Some(t) => rb.bearer_auth(t),
            None => rb,
        }
    }

    async fn post(&self, path: &str, body: &Value) -> Value {
        let rb = self.client.post(format!("{}{path}", self.base)).json(body);
        let rb = match &self.token {
            Some(t) => rb.bearer_auth(t),
            None => rb,
        };
        let resp = rb.send().await.expect("POST");
        let status = resp.status();
        let text = resp.text().await.expect("body");
        assert!(status.is_success(), "POST {path}: {status} {text}");
        serde_json::from_str(&text).expect("JSON body")
    }
}

fn demo_field() -> Value {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/data/demo_field.json");
    let mut field: Value =
        serde_json::from_str(&std::fs::read_to_string(path).expect("demo field")).expect("JSON");
    field["unit"] = json!("cm");
    field
}

/// The readings a plan asks for, with plausible values.
fn readings_for(plan: &Value, tag: &str) -> Value {
    let readings: Vec<Value> = plan["observations"]
        .as_array()
        .expect("observations")
        .iter()
        .enumerate()
        .map(|(i, o)| {
            json!({"measurement_id": format!("{tag}-{i}"), "plot_id": o["plot_id"], "kind": o["kind"],
                "value": 40.0 + (i as f64 * 0.7).sin() * 6.0, "robot_id": "r1"})
        })
        .collect();
    json!({ "measurements": readings })
}

/// A demo session: the field, two readings, a plan; returns the field id and the plan.
async fn demo_session(app: &App) -> (String, Value) {
    let field = app.post("/v1/fields", &demo_field()).await;
    let id = field["id"].as_str().expect("id").to_string();
    app.post(
        &format!("/v1/fields/{id}/measurements"),
        &json!({"measurements": [
            {"measurement_id": "r1-0001", "plot_id": "2-1", "kind": "static", "value": 47.2},
            {"measurement_id": "r1-0002", "plot_id": "6-3", "kind": "mobile", "value": 46.0}]}),
    )
    .await;
    let plan = app
        .post(
            &format!("/v1/fields/{id}/plan"),
            &json!({"pose": {"cell": [0, 0], "heading": "S"}, "p": 4, "slack": 2}),
        )
        .await;
    (id, plan)
}

// ------------------------------------------------------------------------------- the browser

/// chromedriver's log of `kind` ("browser": the console; "performance": DevTools events).
async fn browser_log(driver: &Chromedriver, client: &fantoccini::Client, kind: &str) -> Vec<Value> {
    let session = client
        .session_id()
        .await
        .expect("session id")
        .expect("a session");
    let response: Value = reqwest::Client::builder()
        .no_proxy()
        .build()
        .expect("client")
        .post(format!("{}/session/{session}/se/log", driver.url))
        .json(&json!({ "type": kind }))
        .send()
        .await
        .expect("log request")
        .json()
        .await
        .expect("log JSON");
    response["value"].as_array().cloned().unwrap_or_default()
}

/// What the page shows now: version, mobile readings, and the version of each map.
async fn page_state(client: &fantoccini::Client) -> Value {
    client
        .execute(
            "const t = (id) => document.getElementById(id).textContent;
             const v = (id) => document.getElementById(id).dataset.version;
             return {version: t('c-version'), mobile: t('c-mobile'), name: t('field-name'),
                     map0: v('map-0'), map1: v('map-1'), status: t('live-status'),
                     svgs: document.querySelectorAll('.map svg').length,
                     numbered: document.querySelectorAll('#map-0 svg text').length,
                     visits: document.querySelectorAll('#plan ol.visits li').length,
                     errorChart: document.getElementById('chart-std').textContent};",
            vec![],
        )
        .await
        .expect("run a script in the page")
}

/// Polls the page until `done` holds (or `limit` passes); returns the last state and when.
async fn wait_for(
    client: &fantoccini::Client,
    limit: Duration,
    done: impl Fn(&Value) -> bool,
) -> (Value, Duration) {
    let start = Instant::now();
    loop {
        let state = page_state(client).await;
        if done(&state) || start.elapsed() > limit {
            return (state, start.elapsed());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn browser_live_page_shows_the_field_offline_and_follows_new_readings() {
    let app = App::spawn(None).await;
    let (id, plan) = demo_session(&app).await;
    let driver = Chromedriver::start();
    driver.wait_ready().await;
    let client = browser(&driver).await;
    client
        .goto(&format!("{}/fields/{id}", app.base))
        .await
        .expect("open the page");
    let at = |v: &Value, version: &str| {
        v["version"] == version && v["map0"] == version && v["map1"] == version
    };
    let (shown, _) = wait_for(&client, Duration::from_secs(30), |v| at(v, "1")).await;
    assert!(
        at(&shown, "1"),
        "the page shows version 1 and its maps: {shown}"
    );
    assert_eq!(shown["svgs"], 2, "two maps: {shown}");
    assert!(
        shown["name"].as_str().unwrap().contains("demo-field (cm)"),
        "{shown}"
    );
    assert_eq!(
        shown["visits"],
        plan["static_plots"].as_array().unwrap().len(),
        "the plan's static plots are listed: {shown}"
    );

    // A batch of readings through the API: the page follows without a reload.
    let mobile_before: usize = shown["mobile"].as_str().unwrap().parse().unwrap();
    let batch = readings_for(&plan, "drive-1");
    let mobile_sent = batch["measurements"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m["kind"] == "mobile")
        .count();
    let answer = app
        .post(&format!("/v1/fields/{id}/measurements"), &batch)
        .await;
    assert_eq!(answer["version"], 2);
    let (after, took) = wait_for(&client, Duration::from_secs(10), |v| at(v, "2")).await;
    assert!(at(&after, "2"), "the page followed to version 2: {after}");
    assert!(
        took < Duration::from_secs(2),
        "the page took {took:?} to show the new readings"
    );
    assert_eq!(
        after["mobile"].as_str().unwrap(),
        (mobile_before + mobile_sent).to_string()
    );

    // A prediction sent with ground truth: its error joins the progress chart without a reload.
    let predicted = app
        .post(
            &format!("/v1/fields/{id}/predict"),
            &json!({"plot_ids": ["2-1"], "truth": {"4-2": 50.0, "6-3": 47.0}}),
        )
        .await;
    assert!(predicted["mae"].as_f64().is_some(), "{predicted}");
    let has_error = |v: &Value| {
        v["errorChart"]
            .as_str()
            .unwrap_or("")
            .contains("MAE, 2 plots")
    };
    let (charted, _) = wait_for(&client, Duration::from_secs(10), has_error).await;
    assert!(has_error(&charted), "the MAE is charted: {charted}");

    // Nothing went wrong in the console, and every request stayed on this server.
    let console = browser_log(&driver, &client, "browser").await;
    let errors: Vec<&Value> = console.iter().filter(|e| e["level"] == "SEVERE").collect();
    assert!(errors.is_empty(), "console errors: {errors:?}");
    let events = browser_log(&driver, &client, "performance").await;
    let urls: Vec<String> = events
        .iter()
        .filter_map(|e| serde_json::from_str::<Value>(e["message"].as_str()?).ok())
        .filter(|m| m["message"]["method"] == "Network.requestWillBeSent")
        .filter_map(|m| {
            m["message"]["params"]["request"]["url"]
                .as_str()
                .map(String::from)
        })
        .collect();
    assert!(
        urls.len() >= 6,
        "the page, its assets, the feed and the maps: {urls:?}"
    );
    let outside: Vec<&String> = urls
        .iter()
        .filter(|u| !u.starts_with(&format!("{}/", app.base)) && !u.starts_with("data:"))
        .collect();
    assert!(
        outside.is_empty(),
        "requests that left 127.0.0.1: {outside:?}"
    );
    client.close().await.expect("close the browser");
    app.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn browser_fields_list_links_each_field_page() {
    let app = App::spawn(None).await;
    let (id, _) = demo_session(&app).await;
    let driver = Chromedriver::start();
    driver.wait_ready().await;
    let client = browser(&driver).await;
    client
        .goto(&format!("{}/", app.base))
        .await
        .expect("open the list");
    let start = Instant::now();
    let href = loop {
        let href: Value = client
            .execute(
                "const a = document.querySelector('#fields a'); return a ? a.getAttribute('href') : null;",
                vec![],
            )
            .await
            .expect("script");
        if href.is_string() || start.elapsed() > Duration::from_secs(20) {
            break href;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    };
    assert_eq!(href, format!("/fields/{id}"));
    let console = browser_log(&driver, &client, "browser").await;
    assert!(
        console.iter().all(|e| e["level"] != "SEVERE"),
        "console errors: {console:?}"
    );
    client.close().await.expect("close the browser");
    app.stop().await;
}

// ------------------------------------------------------------------------- HTTP, no browser

/// A rows_ranges field of `columns x ranges` plots (alley every 10, every 50th plot held out)
/// with a unit and hyperparameters.
fn big_field(columns: usize, ranges: usize) -> Value {
    let mut field = rows_ranges_field("large", columns, ranges, 10, |c, r| {
        (c * ranges + r).is_multiple_of(50)
    });
    field["unit"] = json!("cm");
    field["gp"] =
        json!({"outputscale": 25.0, "lengthscales": [8.0, 12.0], "nugget": 0.01, "mean": "data"});
    field
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn live_page_of_a_20000_plot_field_stays_under_a_megabyte() {
    let app = App::spawn(None).await;
    let field = app.post("/v1/fields", &big_field(100, 200)).await;
    let id = field["id"].as_str().unwrap().to_string();
    // A robot's first passes: mobile readings along three plot columns, a few static ones.
    let mut readings = Vec::new();
    for c in [3usize, 40, 77] {
        for r in 1..=200usize {
            let kind = if r.is_multiple_of(40) {
                "static"
            } else {
                "mobile"
            };
            readings.push(json!({"measurement_id": format!("m-{c}-{r}"), "plot_id": plot_id(c, r),
                "kind": kind, "value": 50.0 + (c as f64 / 9.0).sin() * 4.0 + (r as f64 / 17.0).cos() * 3.0}));
        }
    }
    app.post(
        &format!("/v1/fields/{id}/measurements"),
        &json!({ "measurements": readings }),
    )
    .await;
    app.post(
        &format!("/v1/fields/{id}/plan"),
        &json!({"pose": {"cell": [0, 0], "heading": "E"}, "p": 2, "time_limit_ms": 20000}),
    )
    .await;

    let mut total = 0usize;
    let page = app.get(&format!("/fields/{id}")).send().await.unwrap();
    assert_eq!(page.status(), StatusCode::OK);
    let html = page.text().await.unwrap();
    total += html.len();
    for asset in ["live.js", "live.css", "favicon.svg"] {
        let body = app
            .get(&format!("/assets/{asset}"))
            .send()
            .await
            .unwrap()
            .bytes()
            .await
            .unwrap();
        total += body.len();
    }
    let live = app
        .get(&format!("/fields/{id}/live.json"))
        .send()
        .await
        .unwrap();
    assert_eq!(live.status(), StatusCode::OK);
    let live = live.bytes().await.unwrap();
    total += live.len();
    let summary: Value = serde_json::from_slice(&live).unwrap();
    assert_eq!(summary["plot_count"], 20_000);
    assert_eq!(summary["static_readings"], 15);
    assert!(summary["mean_std"].as_f64().unwrap() > 0.0);
    // The page shows two maps at a time (mean and std by default).
    for layer in ["mean", "std"] {
        let svg = app
            .get(&format!(
                "/v1/fields/{id}/map.svg?layer={layer}&scale=fixed"
            ))
            .send()
            .await
            .unwrap()
            .text()
            .await
            .unwrap();
        assert!(svg.len() < 500_000, "{layer}: {} bytes", svg.len());
        assert!(
            svg.contains("<image") && svg.contains("<polyline"),
            "{layer}"
        );
        assert!(
            svg.matches("<rect").count() < 200,
            "{layer}: no element per plot"
        );
        total += svg.len();
    }
    assert!(total < 1_000_000, "the page's first load is {total} bytes");
    // The same picture as a PNG: the raster and its vector overlays rasterised, capped in size.
    let png = app
        .get(&format!("/v1/fields/{id}/map.png?layer=std&scale=fixed"))
        .send()
        .await
        .unwrap();
    assert_eq!(png.status(), StatusCode::OK);
    let bytes = png.bytes().await.unwrap();
    let image = resvg::tiny_skia::Pixmap::decode_png(&bytes).expect("a PNG");
    assert!(image.width().max(image.height()) <= 4096);
    assert!(bytes.len() < 1_000_000, "PNG of {} bytes", bytes.len());
    app.stop().await;
}

#[tokio::test]
async fn live_feed_records_the_error_of_each_prediction_with_truth() {
    let app = App::spawn(None).await;
    let (id, _) = demo_session(&app).await;
    let feed = format!("/fields/{id}/live.json");
    let first = app.get(&feed).send().await.unwrap();
    let tag = first.headers()["etag"].to_str().unwrap().to_string();
    let before: Value = first.json().await.unwrap();
    let history = before["history"].as_array().unwrap();
    assert!(history.iter().all(|p| p["mae"].is_null()), "{before}");

    // A prediction without truth records nothing; one with truth records its error.
    app.post(
        &format!("/v1/fields/{id}/predict"),
        &json!({"plot_ids": ["2-1"]}),
    )
    .await;
    let unchanged = app
        .get(&feed)
        .header("if-none-match", &tag)
        .send()
        .await
        .unwrap();
    assert_eq!(unchanged.status(), StatusCode::NOT_MODIFIED);
    let truth = json!({"4-2": 50.0, "6-3": 47.0, "8-4": 44.0});
    let predicted = app
        .post(
            &format!("/v1/fields/{id}/predict"),
            &json!({"truth": truth, "plot_ids": ["2-1"]}),
        )
        .await;
    let mae = predicted["mae"].as_f64().expect("an MAE");
    let changed = app
        .get(&feed)
        .header("if-none-match", &tag)
        .send()
        .await
        .unwrap();
    assert_eq!(changed.status(), StatusCode::OK, "a new error is news");
    let after: Value = changed.json().await.unwrap();
    let last = after["history"]
        .as_array()
        .unwrap()
        .last()
        .cloned()
        .unwrap();
    assert_eq!(last["version"], predicted["version"]);
    assert_eq!(last["truth_plots"], 3);
    assert!(
        (last["mae"].as_f64().unwrap() - mae).abs() < 1e-12,
        "{last} vs {mae}"
    );
    assert!(
        last["mean_std"].as_f64().is_some(),
        "the same point carries the std: {last}"
    );

    // At a later version the error is a new point; the earlier one stays.
    app.post(
        &format!("/v1/fields/{id}/measurements"),
        &json!({"measurements": [{"measurement_id": "t-1", "plot_id": "4-2", "kind": "static", "value": 50.0}]}),
    )
    .await;
    let closer = app
        .post(
            &format!("/v1/fields/{id}/predict"),
            &json!({"truth": truth, "plot_ids": ["2-1"]}),
        )
        .await;
    let history: Value = app.get(&feed).send().await.unwrap().json().await.unwrap();
    let maes: Vec<f64> = history["history"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|p| p["mae"].as_f64())
        .collect();
    assert_eq!(maes.len(), 2, "{history}");
    assert!((maes[1] - closer["mae"].as_f64().unwrap()).abs() < 1e-12);
    app.stop().await;
}

#[tokio::test]
async fn map_png_is_the_map_rasterised_with_its_own_tag() {
    let app = App::spawn(None).await;
    let (id, _) = demo_session(&app).await;
    let svg = app
        .get(&format!("/v1/fields/{id}/map.svg?layer=std"))
        .send()
        .await
        .unwrap();
    let svg_tag = svg.headers()["etag"].to_str().unwrap().to_string();
    let svg = svg.text().await.unwrap();
    let svg_width: f32 = svg
        .split("width=\"")
        .nth(1)
        .unwrap()
        .split('"')
        .next()
        .unwrap()
        .parse()
        .unwrap();

    let url = format!("/v1/fields/{id}/map.png?layer=std");
    let png = app.get(&url).send().await.unwrap();
    assert_eq!(png.status(), StatusCode::OK);
    assert_eq!(png.headers()["content-type"], "image/png");
    let tag = png.headers()["etag"].to_str().unwrap().to_string();
    assert_ne!(tag, svg_tag, "a PNG and an SVG are different entities");
    let bytes = png.bytes().await.unwrap();
    let image = resvg::tiny_skia::Pixmap::decode_png(&bytes).expect("a PNG");
    assert_eq!(
        image.width(),
        (svg_width * 2.0).ceil() as u32,
        "twice the SVG's size"
    );
    // Not blank: the heat map has many colours.
    let colours: std::collections::HashSet<[u8; 3]> = image
        .pixels()
        .iter()
        .map(|p| [p.red(), p.green(), p.blue()])
        .collect();
    assert!(colours.len() > 50, "{} colours", colours.len());
    let again = app
        .get(&url)
        .header("if-none-match", &tag)
        .send()
        .await
        .unwrap();
    assert_eq!(again.status(), StatusCode::NOT_MODIFIED);
    let bad = app
        .get(&format!("/v1/fields/{id}/map.png?layer=nope"))
        .send()
        .await
        .unwrap();
    assert_eq!(bad.status(), StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(bad.headers()["content-type"], "application/problem+json");
    let missing = app.get("/v1/fields/nope/map.png").send().await.unwrap();
    assert_eq!(missing.status(), StatusCode::NOT_FOUND);
    app.stop().await;
}

#[tokio::test]
async fn live_page_maps_and_assets_revalidate_and_compress() {
    let app = App::spawn(None).await;
    let (id, _) = demo_session(&app).await;
    let map = format!("/v1/fields/{id}/map.svg?layer=std&scale=fixed");
    let first = app.get(&map).send().await.unwrap();
    assert_eq!(first.status(), StatusCode::OK);
    assert_eq!(first.headers()["cache-control"], "no-cache");
    let etag = first.headers()["etag"].to_str().unwrap().to_string();
    let svg = first.text().await.unwrap();
    assert!(svg.contains("posterior std (cm)") && svg.contains("scale: fixed"));
    let again = app
        .get(&map)
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(again.status(), StatusCode::NOT_MODIFIED);
    let zipped = app
        .get(&map)
        .header("accept-encoding", "gzip")
        .send()
        .await
        .unwrap();
    assert_eq!(zipped.headers()["content-encoding"], "gzip");
    let zipped_len = zipped.bytes().await.unwrap().len();
    assert!(
        zipped_len * 4 < svg.len(),
        "gzip: {zipped_len} of {} bytes",
        svg.len()
    );
    let brotli = app
        .get("/assets/live.js")
        .header("accept-encoding", "br")
        .send()
        .await
        .unwrap();
    assert_eq!(brotli.headers()["content-encoding"], "br");

    // A new reading changes the map's tag.
    app.post(
        &format!("/v1/fields/{id}/measurements"),
        &json!({"measurements": [{"measurement_id": "x-1", "plot_id": "4-2", "kind": "mobile", "value": 45.0}]}),
    )
    .await;
    let changed = app
        .get(&map)
        .header("if-none-match", &etag)
        .send()
        .await
        .unwrap();
    assert_eq!(changed.status(), StatusCode::OK);
    assert_ne!(changed.headers()["etag"].to_str().unwrap(), etag);

    // The feed revalidates the same way.
    let feed = format!("/fields/{id}/live.json");
    let live = app.get(&feed).send().await.unwrap();
    let tag = live.headers()["etag"].to_str().unwrap().to_string();
    let summary: Value = live.json().await.unwrap();
    assert_eq!(summary["version"], 2);
    assert_eq!(summary["unit"], "cm");
    assert_eq!(summary["last_plan"]["plan_id"], 1);
    let same = app
        .get(&feed)
        .header("if-none-match", &tag)
        .send()
        .await
        .unwrap();
    assert_eq!(same.status(), StatusCode::NOT_MODIFIED);

    // Pages: HTML with a CSP; the assets cached for long under their versioned URL.
    let page = app.get(&format!("/fields/{id}")).send().await.unwrap();
    assert!(
        page.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/html")
    );
    assert!(
        page.headers()["content-security-policy"]
            .to_str()
            .unwrap()
            .contains("connect-src 'self'")
    );
    let html = page.text().await.unwrap();
    let script = html
        .split("src=\"")
        .nth(1)
        .and_then(|s| s.split('"').next())
        .unwrap()
        .to_string();
    assert!(script.starts_with("/assets/live.js?v="), "{script}");
    let js = app.get(&script).send().await.unwrap();
    assert!(
        js.headers()["cache-control"]
            .to_str()
            .unwrap()
            .contains("immutable")
    );
    let js_tag = js.headers()["etag"].to_str().unwrap().to_string();
    let js_again = app
        .get(&script)
        .header("if-none-match", &js_tag)
        .send()
        .await
        .unwrap();
    assert_eq!(js_again.status(), StatusCode::NOT_MODIFIED);

    // The Swagger UI's assets revalidate too.
    let docs = app.get("/docs/swagger-ui-bundle.js").send().await.unwrap();
    assert_eq!(docs.status(), StatusCode::OK);
    let docs_tag = docs.headers()["etag"].to_str().unwrap().to_string();
    let docs_again = app
        .get("/docs/swagger-ui-bundle.js")
        .header("if-none-match", &docs_tag)
        .send()
        .await
        .unwrap();
    assert_eq!(docs_again.status(), StatusCode::NOT_MODIFIED);

    // Unknown field and asset: problem+json 404s.
    for path in [
        "/fields/0123456789abcdef0123456789abcdef",
        "/assets/nothing.js",
    ] {
        let resp = app.get(path).send().await.unwrap();
        assert_eq!(resp.status(), StatusCode::NOT_FOUND, "{path}");
        assert_eq!(resp.headers()["content-type"], "application/problem+json");
    }
    app.stop().await;
}

#[tokio::test]
async fn live_page_with_a_token_serves_the_shell_and_guards_the_data() {
    let app = App::spawn(Some("s3cret")).await;
    let (id, _) = demo_session(&app).await;
    let anonymous = reqwest::Client::builder().no_proxy().build().unwrap();
    let shell = anonymous
        .get(format!("{}/fields/{id}", app.base))
        .send()
        .await
        .unwrap();
    assert_eq!(shell.status(), StatusCode::OK, "the shell holds no data");
    let html = shell.text().await.unwrap();
    assert!(
        html.contains("id=\"login\""),
        "the page can ask for the token"
    );
    for path in [
        format!("/fields/{id}/live.json"),
        format!("/v1/fields/{id}/map.svg"),
    ] {
        let resp = anonymous
            .get(format!("{}{path}", app.base))
            .send()
            .await
            .unwrap();
        assert_eq!(resp.status(), StatusCode::UNAUTHORIZED, "{path}");
        assert_eq!(resp.headers()["content-type"], "application/problem+json");
    }
    let live = app
        .get(&format!("/fields/{id}/live.json"))
        .send()
        .await
        .unwrap();
    assert_eq!(live.status(), StatusCode::OK, "with the token as a header");
    app.stop().await;
}

#[tokio::test]
async fn a_unit_is_checked_stored_and_returned() {
    let app = App::spawn(None).await;
    let (id, _) = demo_session(&app).await;
    let field: Value = app
        .get(&format!("/v1/fields/{id}"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(field["unit"], "cm");
    let mut bad = demo_field();
    bad["unit"] = json!(" ");
    let resp = app
        .client
        .post(format!("{}/v1/fields", app.base))
        .json(&bad)
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::UNPROCESSABLE_ENTITY);
    let problem: Value = resp.json().await.unwrap();
    assert_eq!(problem["pointer"], "/unit");
    app.stop().await;
}
