//! Store benchmarks: durable ingest (batches of 100 readings, one transaction each) and replay
//! (paging every reading of a field back, as a session rebuild does). SQLite always; PostgreSQL
//! when `PHENOPLAN_TEST_POSTGRES` is set (a throwaway database, dropped afterwards).
//! Run: `cargo bench --bench store --profile dev` (dependencies are optimised in dev) or
//! `cargo bench --bench store`.

#[path = "../tests/common/pg.rs"]
mod pg;

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use divan::Bencher;
use divan::counter::ItemsCount;
use phenoplan::store::{MeasurementKind, NewField, NewMeasurement, Store, open};

const BATCH: usize = 100;
const REPLAY: usize = 10_000;

static NEXT_BATCH: AtomicU64 = AtomicU64::new(0);

fn main() {
    divan::main();
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("tokio runtime")
}

fn batch() -> Vec<NewMeasurement> {
    let b = NEXT_BATCH.fetch_add(1, Ordering::Relaxed);
    (0..BATCH)
        .map(|i| NewMeasurement {
            measurement_id: format!("b{b}-{i}"),
            plot_id: format!("plot-{}", i % 40),
            kind: if i % 4 == 0 {
                MeasurementKind::Static
            } else {
                MeasurementKind::Mobile
            },
            value: 10.0 + i as f64 * 0.25,
            std: (i % 2 == 0).then_some(0.5),
            robot_id: Some("robot-1".into()),
            measured_at: Some("2026-05-01T10:00:00Z".into()),
            plan_id: None,
            trait_name: "value".into(),
        })
        .collect()
}

async fn field(store: &dyn Store) {
    store
        .create_field(NewField {
            id: Some("bench".into()),
            name: "bench".into(),
            config_json: "{}".into(),
            config_format: 2,
            hyperparameters_json: None,
            plot_count: 40,
        })
        .await
        .expect("create field");
}

fn ingest(bencher: Bencher, rt: &tokio::runtime::Runtime, store: &Arc<dyn Store>) {
    rt.block_on(field(store.as_ref()));
    bencher
        .counter(ItemsCount::new(BATCH))
        .with_inputs(batch)
        .bench_local_values(|b| {
            let out = rt
                .block_on(store.append_measurements("bench", b))
                .expect("append");
            assert_eq!(out.accepted.len(), BATCH);
        });
}

fn replay(bencher: Bencher, rt: &tokio::runtime::Runtime, store: &Arc<dyn Store>) {
    rt.block_on(async {
        field(store.as_ref()).await;
        for _ in 0..REPLAY / BATCH {
            store
                .append_measurements("bench", batch())
                .await
                .expect("append");
        }
    });
    bencher.counter(ItemsCount::new(REPLAY)).bench_local(|| {
        rt.block_on(async {
            let mut after = 0;
            let mut n = 0;
            loop {
                let page = store
                    .measurements("bench", after, 1000)
                    .await
                    .expect("page");
                let Some(last) = page.last() else { break };
                after = last.seq;
                n += page.len();
            }
            assert_eq!(n, REPLAY);
        })
    });
}

fn sqlite_store(rt: &tokio::runtime::Runtime) -> (tempfile::TempDir, Arc<dyn Store>) {
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("bench.db");
    let store = rt
        .block_on(open(path.to_str().expect("utf-8 path")))
        .expect("open sqlite");
    (dir, store)
}

/// Durable (WAL, synchronous = FULL) append of one batch of 100 readings.
#[divan::bench(sample_count = 30, sample_size = 5)]
fn sqlite_ingest_batch_of_100(bencher: Bencher) {
    let rt = runtime();
    let (_dir, store) = sqlite_store(&rt);
    ingest(bencher, &rt, &store);
}

/// Page all 10,000 readings of a field back in pages of 1,000.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn sqlite_replay_10k(bencher: Bencher) {
    let rt = runtime();
    let (_dir, store) = sqlite_store(&rt);
    replay(bencher, &rt, &store);
}

fn with_postgres(bench: impl FnOnce(&tokio::runtime::Runtime, &Arc<dyn Store>)) {
    let rt = runtime();
    let Some(db) = rt.block_on(pg::TestDb::create()) else {
        return;
    };
    let store = rt.block_on(open(&db.url)).expect("open postgres");
    bench(&rt, &store);
    drop(store);
    rt.block_on(db.drop_database());
}

/// Append of one batch of 100 readings to PostgreSQL (row lock + 100 idempotent inserts).
#[divan::bench(sample_count = 30, sample_size = 5)]
fn postgres_ingest_batch_of_100(bencher: Bencher) {
    with_postgres(|rt, store| ingest(bencher, rt, store));
}

/// Page all 10,000 readings back from PostgreSQL in pages of 1,000.
#[divan::bench(sample_count = 10, sample_size = 1)]
fn postgres_replay_10k(bencher: Bencher) {
    with_postgres(|rt, store| replay(bencher, rt, store));
}
