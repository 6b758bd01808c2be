//! Nothing acknowledged is ever lost: a graceful restart and a kill -9 of the real binary in
//! the middle of a stream of batches both keep every acked reading, each exactly once.

use std::collections::{HashMap, HashSet};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use serde_json::{Value, json};

use crate::backend_tests;
use crate::helpers::{
    Backend, COLUMNS, ChildServer, RANGES, TestApp, plot_id, reading, test_field, with_database,
};

backend_tests!(
    restart_keeps_every_reading,
    kill_9_mid_stream_loses_nothing_acknowledged,
    two_instances_share_one_database
);

async fn restart_keeps_every_reading(backend: Backend) {
    with_database(backend, |db| async move {
        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let (id, _) = api.create_field(&test_field(true)).await;
        for b in 0..5 {
            let batch: Vec<Value> = (0..10)
                .map(|i| reading(&format!("b{b}-{i}"), i % COLUMNS, 1 + b, "mobile"))
                .collect();
            api.ingest(&id, Value::Array(batch)).await;
        }
        let before = api.all_measurements(&id, 7).await;
        app.stop().await;

        let app = TestApp::spawn(&db).await;
        let api = app.api();
        let after = api.all_measurements(&id, 7).await;
        assert_eq!(after, before);
        assert_eq!(after.len(), 50);
        let field = api.field(&id).await;
        assert_eq!(field["version"], 5);
        app.stop().await;
    })
    .await;
}

async fn kill_9_mid_stream_loses_nothing_acknowledged(backend: Backend) {
    with_database(backend, |db| async move {
        let server = ChildServer::spawn(&db, &[]);
        let api = server.api();
        let (id, _) = api.create_field(&test_field(true)).await;
        let acked: Arc<Mutex<Vec<usize>>> = Arc::default();
        let writer = {
            let (api, id, acked) = (api.clone(), id.clone(), acked.clone());
            tokio::spawn(async move {
                for b in 0..10_000usize {
                    let batch: Vec<Value> = (0..50)
                        .map(|i| json!({"measurement_id": format!("b{b}-{i}"), "plot_id": plot_id(i % COLUMNS, 1 + i % RANGES),
                            "kind": "mobile", "value": (b * 50 + i) as f64 * 0.01}))
                        .collect();
                    let sent = api.client.post(api.url(&format!("/v1/fields/{id}/measurements")))
                        .json(&json!({"measurements": batch})).send().await;
                    match sent {
                        Ok(resp) if resp.status().is_success() => match resp.json::<Value>().await {
                            Ok(body) if body["accepted"] == 50 => acked.lock().unwrap().push(b),
                            Ok(body) => panic!("unexpected ack {body}"),
                            Err(_) => return b, // killed while the response was in flight: not acked
                        },
                        Ok(resp) => panic!("unexpected status {}", resp.status()),
                        Err(_) => return b,
                    }
                }
                panic!("the server was never killed");
            })
        };
        // Kill once a good number of batches are through, while the writer keeps sending.
        for _ in 0..600 {
            if acked.lock().unwrap().len() >= 20 {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        assert!(acked.lock().unwrap().len() >= 20, "the writer made too little progress");
        server.kill_9();
        let in_flight = writer.await.expect("writer task");
        let acked: Vec<usize> = acked.lock().unwrap().clone();

        let server = ChildServer::spawn(&db, &[]);
        let api = server.api();
        let stored = api.all_measurements(&id, 1000).await;
        let mut per_batch: HashMap<usize, usize> = HashMap::new();
        let mut ids = HashSet::new();
        for m in &stored {
            let mid = m["measurement_id"].as_str().unwrap().to_string();
            let batch: usize = mid[1..mid.find('-').unwrap()].parse().unwrap();
            *per_batch.entry(batch).or_default() += 1;
            assert!(ids.insert(mid.clone()), "reading {mid} stored twice");
        }
        for b in &acked {
            assert_eq!(per_batch.get(b), Some(&50), "acknowledged batch {b} incomplete after kill -9");
        }
        for (b, n) in &per_batch {
            assert_eq!(*n, 50, "batch {b} was stored partly");
            assert!(acked.contains(b) || *b == in_flight, "batch {b} stored but never sent");
        }
        // Retrying the batch that was in flight stores it at most once.
        let retry: Vec<Value> = (0..50)
            .map(|i| json!({"measurement_id": format!("b{in_flight}-{i}"), "plot_id": plot_id(i % COLUMNS, 1 + i % RANGES),
                "kind": "mobile", "value": (in_flight * 50 + i) as f64 * 0.01}))
            .collect();
        let (accepted, duplicates, _) = api.ingest(&id, Value::Array(retry)).await;
        assert_eq!(accepted + duplicates, 50);
        assert_eq!(api.all_measurements(&id, 1000).await.len(), (acked.len() + 1) * 50);
        assert!(server.terminate(), "graceful exit on SIGTERM");
    })
    .await;
}

/// Two servers on one database (issue 7): each catches up with what the other wrote.
async fn two_instances_share_one_database(backend: Backend) {
    with_database(backend, |db| async move {
        let a = TestApp::spawn(&db).await;
        let b = TestApp::spawn(&db).await;
        let (api_a, api_b) = (a.api(), b.api());
        let (id, _) = api_a.create_field(&test_field(false)).await;
        let survey: Vec<Value> = (0..COLUMNS)
            .flat_map(|c| (1..=2).map(move |r| reading(&format!("s{c}{r}"), c, r, "static")))
            .collect();
        api_a.ingest(&id, Value::Array(survey)).await;
        let predict = |api: crate::helpers::Api| {
            let id = id.clone();
            async move {
                api.json_ok(
                    api.post_json(&format!("/v1/fields/{id}/predict"), &json!({}))
                        .await,
                )
                .await
            }
        };
        let resp = api_b
            .post_json(&format!("/v1/fields/{id}/predict"), &json!({}))
            .await;
        assert_eq!(
            resp.status(),
            reqwest::StatusCode::CONFLICT,
            "not fitted yet, as seen from b"
        );
        api_b
            .json_ok(
                api_b
                    .post_json(&format!("/v1/fields/{id}/fit"), &json!({"seed": 4}))
                    .await,
            )
            .await;
        // a sees b's fit; b sees a's new readings.
        let pa = predict(api_a.clone()).await;
        assert_eq!(pa["version"], 2);
        api_a
            .ingest(
                &id,
                json!([
                    reading("late-1", 1, 5, "static"),
                    reading("late-2", 2, 6, "mobile")
                ]),
            )
            .await;
        let pb = predict(api_b.clone()).await;
        let pa = predict(api_a.clone()).await;
        assert_eq!(pb["version"], 3);
        assert_eq!(pa, pb, "both instances answer from the same data");
        // Duplicates are recognised across instances.
        assert_eq!(
            api_b
                .ingest(&id, json!([reading("late-1", 1, 5, "static")]))
                .await,
            (0, 1, 3)
        );
        a.stop().await;
        b.stop().await;
    })
    .await;
}
