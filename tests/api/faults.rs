//! Store faults through the real binary: an unopenable or read-only database stops start-up
//! with the path and the reason; a full disk is a 507 `storage-full` that stores nothing of the
//! batch, `/readyz` reports it, and both recover once space is freed.
//!
//! The full and read-only filesystems are real: a small tmpfs mounted for the test. Those two
//! tests (`tmpfs_*`) need root to mount it: nextest's default profile counts them as skipped, the
//! `ci` profile runs them and they fail loudly where no tmpfs can be mounted.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use reqwest::StatusCode;
use serde_json::{Value, json};

use crate::helpers::{
    ChildServer, assert_problem, healthz_median, reading, serve_until_exit, test_field,
};

/// A tmpfs of `size` mounted on a fresh temp dir, unmounted on drop.
struct Tmpfs {
    dir: tempfile::TempDir,
    mounted: bool,
}

impl Tmpfs {
    fn mount(size: &str) -> Tmpfs {
        let dir = tempfile::tempdir().expect("a temp dir for the tmpfs");
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size}"), "tmpfs"])
            .arg(dir.path())
            .status()
            .is_ok_and(|s| s.success());
        assert!(
            ok,
            "cannot mount a tmpfs on {} (the tmpfs_* tests need root; run them as root or leave \
             them out, as nextest's default profile does)",
            dir.path().display()
        );
        Tmpfs { dir, mounted: true }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Remounts read-only (retrying while the database's connections are still closing).
    async fn remount_read_only(&self) {
        for _ in 0..50 {
            let ok = Command::new("mount")
                .args(["-o", "remount,ro"])
                .arg(self.dir.path())
                .stderr(std::process::Stdio::null())
                .status()
                .is_ok_and(|s| s.success());
            if ok {
                return;
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        panic!("cannot remount the tmpfs read-only");
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        if self.mounted {
            let _ = Command::new("umount")
                .arg("-l")
                .arg(self.dir.path())
                .status();
        }
    }
}

/// Creates the database at `path` with its schema (a real server start and stop).
async fn create_database(path: &Path) {
    let store = phenoplan::store::open(path.to_str().unwrap())
        .await
        .expect("create the database");
    drop(store);
}

#[test]
fn an_unopenable_database_stops_start_up_naming_the_path() {
    let path = "/nonexistent-phenoplan-dir/sub/field.db";
    let (status, stderr) = serve_until_exit(path, &[], Duration::from_secs(30));
    assert!(!status.success(), "started on {path}");
    assert!(stderr.contains(path), "the path is not named: {stderr}");
    assert!(
        stderr.contains("unable to open"),
        "the cause is not named: {stderr}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_database_opened_read_only_stops_start_up() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ro.db");
    create_database(&path).await;
    let url = format!("sqlite://{}?mode=ro", path.display());
    let (status, stderr) = serve_until_exit(&url, &[], Duration::from_secs(30));
    assert!(!status.success(), "started on {url}");
    assert!(stderr.contains(&url), "the database is not named: {stderr}");
    assert!(
        stderr.contains("read-only"),
        "the cause is not named: {stderr}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tmpfs_a_database_on_a_read_only_filesystem_stops_start_up() {
    let fs = Tmpfs::mount("8m");
    let path = fs.path("field.db");
    create_database(&path).await;
    fs.remount_read_only().await;
    let target = path.to_str().unwrap();
    let (status, stderr) = serve_until_exit(target, &[], Duration::from_secs(30));
    assert!(!status.success(), "started on a read-only filesystem");
    assert!(stderr.contains(target), "the path is not named: {stderr}");
    let lower = stderr.to_lowercase();
    assert!(
        lower.contains("read-only") || lower.contains("readonly"),
        "the cause is not named: {stderr}"
    );
}

/// `n` readings with ids `{tag}-{i}` over the test field's plots.
fn batch(tag: &str, n: usize) -> Value {
    Value::Array(
        (0..n)
            .map(|i| reading(&format!("{tag}-{i}"), i % 4, 1 + i % 6, "mobile"))
            .collect(),
    )
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tmpfs_a_full_disk_is_507_storage_full_and_readyz_reports_it_until_space_is_freed() {
    let fs = Tmpfs::mount("4m");
    let path = fs.path("field.db");
    let server = ChildServer::spawn(path.to_str().unwrap(), &[]);
    let api = server.api();
    let (id, _) = api.create_field(&test_field(true)).await;
    let mut acknowledged = api.ingest(&id, batch("warm", 100)).await.0;

    // Fill the filesystem.
    let filler = fs.path("filler");
    {
        use std::io::Write;
        let mut f = std::fs::File::create(&filler).unwrap();
        let chunk = vec![0u8; 64 * 1024];
        while f.write_all(&chunk).is_ok() {}
        let _ = f.sync_all();
    }
    let mut refused = None;
    for round in 0..40 {
        let tag = format!("full{round}");
        let resp = api.post_measurements(&id, batch(&tag, 2000)).await;
        if resp.status() == StatusCode::INSUFFICIENT_STORAGE {
            assert!(resp.headers().contains_key("retry-after"));
            let body = assert_problem(resp, StatusCode::INSUFFICIENT_STORAGE, None).await;
            assert_eq!(body["type"], "urn:phenoplan:problem:storage-full");
            refused = Some(tag);
            break;
        }
        let json: Value = api.json_ok(resp).await;
        acknowledged += json["accepted"].as_u64().unwrap();
    }
    let refused = refused.expect("no 507 on a full disk");
    let ready = api.get("/readyz").await;
    let body = assert_problem(ready, StatusCode::SERVICE_UNAVAILABLE, None).await;
    assert_eq!(body["type"], "urn:phenoplan:problem:storage-full");
    let median = healthz_median(&api, 5).await;
    assert!(
        median < Duration::from_millis(100),
        "healthz median {median:?} on a full disk"
    );

    std::fs::remove_file(&filler).unwrap();
    let start = Instant::now();
    while api.get("/readyz").await.status() != StatusCode::OK {
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "not ready after freeing space"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Nothing of the refused batch was stored: all of it is new now.
    let (accepted, duplicates, _) = api.ingest(&id, batch(&refused, 2000)).await;
    assert_eq!((accepted, duplicates), (2000, 0));
    let stored = api.all_measurements(&id, 10_000).await;
    assert_eq!(stored.len() as u64, acknowledged + 2000);
    let predict = api
        .post_json(
            &format!("/v1/fields/{id}/predict"),
            &json!({"plot_ids": ["c0r1"]}),
        )
        .await;
    assert_eq!(predict.status(), StatusCode::OK);
    drop(server);
}
