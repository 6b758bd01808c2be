//! Durability of the SQLite store: a file survives reopening, and every acknowledged batch
//! survives `kill -9` of the writing process.

#[path = "common/store_fixtures.rs"]
mod fixtures;

use std::collections::HashSet;

use fixtures::{connect, new_field, plan, reading};

#[tokio::test]
async fn sqlite_file_survives_reopen() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("fresh.db");
    assert!(!path.exists());
    let url = format!("sqlite://{}", path.display());
    let out = {
        let store = connect(&url).await;
        store.create_field(new_field(Some("f"), "F")).await.unwrap();
        let out = store
            .append_measurements("f", vec![reading("a", "p1", "static", 4.5)])
            .await
            .unwrap();
        store.save_fit("f", "{\"s\":1}".into(), -3.0).await.unwrap();
        store
            .save_plan("f", plan(2, "{}", "{\"ok\":true}"))
            .await
            .unwrap();
        out
    };
    assert!(path.exists(), "the file is created on first open");
    // Reopen through the bare path this time.
    let store = connect(path.to_str().unwrap()).await;
    let field = store
        .get_field("f")
        .await
        .unwrap()
        .expect("field persisted");
    assert_eq!((field.version, field.measurement_count), (2, 1));
    assert_eq!(field.hyperparameters_json.as_deref(), Some("{\"s\":1}"));
    assert_eq!(store.measurements("f", 0, 10).await.unwrap(), out.accepted);
    assert_eq!(
        store.last_plan("f").await.unwrap().unwrap().response_json,
        "{\"ok\":true}"
    );
    // Migrations are not re-applied and ids keep their idempotency across restarts.
    let again = store
        .append_measurements("f", vec![reading("a", "p1", "static", 4.5)])
        .await
        .unwrap();
    assert_eq!((again.duplicates, again.version), (1, 2));
    assert_eq!(store.backend(), "sqlite");
}

const CRASH_CHILD: &str = "PHENOPLAN_STORE_CRASH_CHILD";

/// Acknowledged writes survive `kill -9`: a child process (this test binary, re-run with
/// `PHENOPLAN_STORE_CRASH_CHILD=<db path>`) appends batches and prints `ack <n>` after each
/// append returns; the parent SIGKILLs it mid-stream, reopens the file and finds every
/// acknowledged batch, whole.
#[tokio::test]
async fn sqlite_acknowledged_writes_survive_kill_9() {
    use std::io::{BufRead, BufReader, Write};

    if let Ok(path) = std::env::var(CRASH_CHILD) {
        let store = connect(&path).await;
        let mut out = std::io::stdout();
        for n in 0.. {
            let batch = (0..50)
                .map(|i| reading(&format!("b{n}-{i}"), "p1", "mobile", f64::from(i)))
                .collect();
            let ack = store.append_measurements("f", batch).await.unwrap();
            writeln!(out, "ack {n} {}", ack.version).unwrap();
            out.flush().unwrap();
        }
        unreachable!("the parent kills this process");
    }

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("crash.db");
    let path_str = path.to_str().unwrap().to_owned();
    {
        let store = connect(&path_str).await;
        store.create_field(new_field(Some("f"), "F")).await.unwrap();
    }
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "sqlite_acknowledged_writes_survive_kill_9",
            "--nocapture",
        ])
        .env(CRASH_CHILD, &path_str)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut acked = Vec::new();
    for line in BufReader::new(stdout).lines() {
        let line = line.unwrap();
        let Some(rest) = line.strip_prefix("ack ") else {
            continue;
        };
        let (n, version) = rest.split_once(' ').unwrap();
        acked.push((n.parse::<i64>().unwrap(), version.parse::<i64>().unwrap()));
        if acked.len() == 30 {
            child.kill().unwrap(); // SIGKILL
            break;
        }
    }
    child.wait().unwrap();
    assert_eq!(
        acked.len(),
        30,
        "the child stopped before acknowledging 30 batches"
    );

    let store = connect(&path_str).await;
    let stored = store.measurements("f", 0, 1_000_000).await.unwrap();
    let ids: HashSet<_> = stored
        .iter()
        .map(|m| m.reading.measurement_id.as_str())
        .collect();
    for (n, version) in &acked {
        for i in 0..50 {
            assert!(
                ids.contains(format!("b{n}-{i}").as_str()),
                "acked b{n}-{i} lost"
            );
        }
        assert_eq!(*version, n + 1);
    }
    assert_eq!(
        stored.len() % 50,
        0,
        "a batch is stored whole or not at all"
    );
    let version = store.field_version("f").await.unwrap().unwrap();
    assert_eq!(version as usize, stored.len() / 50);
    assert!(version >= 30);
}
