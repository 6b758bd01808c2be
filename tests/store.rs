//! Store-level tests against a real SQLite file in a tempdir and a real PostgreSQL database
//! (one throwaway database per test, from `PHENOPLAN_TEST_POSTGRES`; the `postgres::*` tests are nextest-skipped by default).
//! Every scenario runs on both backends through `Arc<dyn Store>`.

#[path = "common/store_fixtures.rs"]
mod fixtures;
#[path = "common/pg.rs"]
mod pg;

use std::collections::HashSet;
use std::sync::Arc;

use fixtures::{connect, new_field, plan, reading};
use phenoplan::session::FieldConfig;
use phenoplan::store::{NewMeasurement, Store, StoreError};

async fn create_list_get_delete(url: String) {
    let store = connect(&url).await;
    let a = store
        .create_field(new_field(Some("alpha"), "Alpha"))
        .await
        .unwrap();
    assert_eq!(a.id, "alpha");
    assert_eq!(a.version, 0);
    assert_eq!(a.config_format, 2, "the caller's format tag is kept");
    assert_eq!(a.plot_count, 3);
    assert_eq!((a.measurement_count, a.fit_count, a.plan_count), (0, 0, 0));
    assert!(
        a.created_at.ends_with('Z') && a.created_at.contains('T'),
        "{}",
        a.created_at
    );

    let mut with_hyper = new_field(None, "Generated");
    with_hyper.hyperparameters_json = Some(r#"{"outputscale":1.0}"#.into());
    let b = store.create_field(with_hyper.clone()).await.unwrap();
    assert_eq!(b.id.len(), 32, "generated id: {}", b.id);
    assert_eq!(b.hyperparameters_json, with_hyper.hyperparameters_json);

    let dup = store.create_field(new_field(Some("alpha"), "Again")).await;
    assert!(matches!(dup, Err(StoreError::Conflict(_))), "{dup:?}");
    let empty = store.create_field(new_field(Some(""), "Empty")).await;
    assert!(matches!(empty, Err(StoreError::Invalid(_))), "{empty:?}");

    let list = store.list_fields().await.unwrap();
    let ids: HashSet<_> = list.iter().map(|f| f.id.clone()).collect();
    assert_eq!(ids, HashSet::from(["alpha".to_owned(), b.id.clone()]));
    let alpha = list.iter().find(|f| f.id == "alpha").unwrap();
    assert!(!alpha.has_hyperparameters);
    assert_eq!(alpha.name, "Alpha");
    assert!(
        list.iter()
            .find(|f| f.id == b.id)
            .unwrap()
            .has_hyperparameters
    );

    let got = store
        .get_field("alpha")
        .await
        .unwrap()
        .expect("alpha exists");
    assert_eq!(got, a, "get returns what create returned");
    assert_eq!(
        got.config_json,
        new_field(None, "Alpha").config_json,
        "config verbatim"
    );
    assert_eq!(store.get_field("nope").await.unwrap(), None);
    assert_eq!(store.field_version("alpha").await.unwrap(), Some(0));
    assert_eq!(store.field_version("nope").await.unwrap(), None);

    // Delete cascades to readings, fits and plans.
    store
        .append_measurements("alpha", vec![reading("m1", "p1", "static", 1.0)])
        .await
        .unwrap();
    store.save_fit("alpha", "{}".into(), -1.0).await.unwrap();
    store.save_plan("alpha", plan(2, "{}", "{}")).await.unwrap();
    assert!(store.delete_field("alpha").await.unwrap());
    assert!(!store.delete_field("alpha").await.unwrap());
    assert_eq!(store.get_field("alpha").await.unwrap(), None);
    assert!(matches!(
        store.measurements("alpha", 0, 10).await,
        Err(StoreError::NotFound { .. })
    ));
    let again = store
        .create_field(new_field(Some("alpha"), "Alpha"))
        .await
        .unwrap();
    assert_eq!((again.version, again.measurement_count), (0, 0));
    assert_eq!((again.fit_count, again.plan_count), (0, 0));
    assert!(store.measurements("alpha", 0, 10).await.unwrap().is_empty());
    assert_eq!(store.last_fit("alpha").await.unwrap(), None);
    assert_eq!(store.last_plan("alpha").await.unwrap(), None);
    store.ping().await.unwrap();
}

async fn append_is_idempotent(url: String) {
    let store = connect(&url).await;
    store.create_field(new_field(Some("f"), "F")).await.unwrap();

    let mut full = reading("a", "p1", "static", 1.25);
    full.std = Some(0.5);
    full.robot_id = Some("robot-7".into());
    full.measured_at = Some("2026-05-01T10:00:00Z".into());
    let first = store
        .append_measurements(
            "f",
            vec![
                full.clone(),
                reading("b", "p2", "mobile", -3.5),
                full.clone(),
            ],
        )
        .await
        .unwrap();
    assert_eq!(first.version, 1);
    assert_eq!(first.duplicates, 1, "in-batch repeat of 'a' is a duplicate");
    let ids: Vec<_> = first
        .accepted
        .iter()
        .map(|m| m.reading.measurement_id.as_str())
        .collect();
    assert_eq!(ids, ["a", "b"]);
    assert!(first.accepted.iter().all(|m| m.version == 1));
    assert!(first.accepted[0].seq < first.accepted[1].seq);

    let second = store
        .append_measurements(
            "f",
            vec![
                reading("b", "p2", "mobile", 9.0),
                reading("c", "p3", "static", 0.0),
            ],
        )
        .await
        .unwrap();
    assert_eq!((second.version, second.duplicates), (2, 1));
    assert_eq!(second.accepted.len(), 1);
    assert_eq!(second.accepted[0].reading.measurement_id, "c");

    let replay = store
        .append_measurements("f", vec![full.clone()])
        .await
        .unwrap();
    assert_eq!(
        (replay.version, replay.duplicates),
        (2, 1),
        "nothing new: no bump"
    );
    assert!(replay.accepted.is_empty());
    let empty = store.append_measurements("f", vec![]).await.unwrap();
    assert_eq!(
        (empty.version, empty.duplicates, empty.accepted.len()),
        (2, 0, 0)
    );

    let stored = store.measurements("f", 0, 100).await.unwrap();
    assert_eq!(stored.len(), 3);
    let a = &stored[0];
    assert_eq!(
        a, &first.accepted[0],
        "page returns exactly what append returned"
    );
    assert_eq!(
        (
            a.reading.std,
            a.reading.robot_id.as_deref(),
            a.reading.measured_at.as_deref()
        ),
        (Some(0.5), Some("robot-7"), Some("2026-05-01T10:00:00Z"))
    );
    assert_eq!(
        stored[1].reading.value, -3.5,
        "the first 'b' wins, the repeat is ignored"
    );
    assert_eq!(stored[1].reading.std, None);
    let field = store.get_field("f").await.unwrap().unwrap();
    assert_eq!((field.version, field.measurement_count), (2, 3));

    // Separate fields have separate id spaces and versions.
    store.create_field(new_field(Some("g"), "G")).await.unwrap();
    let other = store.append_measurements("g", vec![full]).await.unwrap();
    assert_eq!((other.version, other.accepted.len()), (1, 1));
}

/// A batch larger than one multi-row INSERT, with repeats inside and across its chunks.
async fn large_batches_are_chunked(url: String) {
    let store = connect(&url).await;
    store.create_field(new_field(Some("f"), "F")).await.unwrap();
    let mut batch: Vec<_> = (0..2500)
        .map(|i| reading(&format!("m{i}"), "p1", "mobile", f64::from(i)))
        .collect();
    batch.push(reading("m3", "p1", "mobile", -1.0)); // repeat of a first-chunk reading
    batch.insert(1500, reading("m2499", "p1", "mobile", -2.0)); // earlier than the original
    let out = store.append_measurements("f", batch).await.unwrap();
    assert_eq!(
        (out.accepted.len(), out.duplicates, out.version),
        (2500, 2, 1)
    );
    let stored = store.measurements("f", 0, 5000).await.unwrap();
    assert_eq!(stored, out.accepted);
    assert!(stored.windows(2).all(|w| w[0].seq < w[1].seq));
    let value = |id: &str| {
        stored
            .iter()
            .find(|m| m.reading.measurement_id == id)
            .unwrap()
            .reading
            .value
    };
    assert_eq!(value("m3"), 3.0, "the first occurrence wins");
    assert_eq!(
        value("m2499"),
        -2.0,
        "the first occurrence wins, whatever its chunk"
    );
}

async fn bad_batches_store_nothing(url: String) {
    let store = connect(&url).await;
    store.create_field(new_field(Some("f"), "F")).await.unwrap();
    store
        .append_measurements("f", vec![reading("ok", "p1", "static", 1.0)])
        .await
        .unwrap();
    for bad in [
        reading("x", "p1", "static", f64::NAN),
        reading("x", "p1", "static", f64::INFINITY),
        reading("", "p1", "static", 1.0),
        reading("x", "", "static", 1.0),
        NewMeasurement {
            std: Some(-1.0),
            ..reading("x", "p1", "mobile", 1.0)
        },
    ] {
        let batch = vec![reading("fine", "p2", "mobile", 2.0), bad.clone()];
        let err = store.append_measurements("f", batch).await;
        assert!(
            matches!(err, Err(StoreError::Invalid(_))),
            "{bad:?}: {err:?}"
        );
    }
    let stored = store.measurements("f", 0, 100).await.unwrap();
    assert_eq!(stored.len(), 1, "no reading of a refused batch is stored");
    assert_eq!(store.field_version("f").await.unwrap(), Some(1));

    let missing = store
        .append_measurements("ghost", vec![reading("a", "p1", "static", 1.0)])
        .await;
    assert!(
        matches!(&missing, Err(StoreError::NotFound { entity: "field", id }) if id == "ghost"),
        "{missing:?}"
    );
}

async fn paging_follows_storage_order(url: String) {
    let store = connect(&url).await;
    store.create_field(new_field(Some("f"), "F")).await.unwrap();
    let mut expected = Vec::new();
    for batch in 0..3 {
        let readings = (0..5)
            .map(|i| {
                reading(
                    &format!("m{batch}-{i}"),
                    "p1",
                    "mobile",
                    f64::from(batch * 5 + i),
                )
            })
            .collect();
        let out = store.append_measurements("f", readings).await.unwrap();
        expected.extend(out.accepted);
    }
    let mut pages = Vec::new();
    let mut after = 0;
    loop {
        let page = store.measurements("f", after, 4).await.unwrap();
        assert!(page.len() <= 4);
        let Some(last) = page.last() else { break };
        after = last.seq;
        pages.extend(page);
    }
    assert_eq!(
        pages, expected,
        "pages concatenate to the readings in append order"
    );
    assert!(pages.windows(2).all(|w| w[0].seq < w[1].seq));
    assert!(pages.windows(2).all(|w| w[0].version <= w[1].version));
    assert_eq!(
        pages.iter().map(|m| m.version).collect::<HashSet<_>>(),
        HashSet::from([1, 2, 3])
    );
    assert!(store.measurements("f", 0, 0).await.unwrap().is_empty());
    let tail = store
        .measurements("f", expected[12].seq, 100)
        .await
        .unwrap();
    assert_eq!(tail, expected[13..]);
    assert!(matches!(
        store.measurements("f", 0, -1).await,
        Err(StoreError::Invalid(_))
    ));
    assert!(matches!(
        store.measurements("ghost", 0, 10).await,
        Err(StoreError::NotFound { .. })
    ));
}

async fn fits_and_plans(url: String) {
    let store = connect(&url).await;
    store.create_field(new_field(Some("f"), "F")).await.unwrap();
    store
        .append_measurements("f", vec![reading("a", "p1", "static", 1.0)])
        .await
        .unwrap();
    let hyper = r#"{"outputscale":2.5,"lengthscales":[1.0,3.0],"nugget":0.01}"#;
    let v = store.save_fit("f", hyper.into(), -42.5).await.unwrap();
    assert_eq!(v, 2, "a fit bumps the version");
    let fit = store.last_fit("f").await.unwrap().expect("a fit");
    assert_eq!(
        (
            fit.version,
            fit.hyperparameters_json.as_str(),
            fit.log_marginal_likelihood
        ),
        (2, hyper, -42.5)
    );
    let v = store.save_fit("f", "{}".into(), -40.0).await.unwrap();
    assert_eq!(v, 3);
    let field = store.get_field("f").await.unwrap().unwrap();
    assert_eq!(field.hyperparameters_json.as_deref(), Some("{}"));
    assert_eq!((field.version, field.fit_count), (3, 2));
    assert_eq!(store.last_fit("f").await.unwrap().unwrap().version, 3);
    assert!(matches!(
        store.save_fit("f", "{}".into(), f64::NAN).await,
        Err(StoreError::Invalid(_))
    ));
    assert!(matches!(
        store.save_fit("ghost", "{}".into(), 0.0).await,
        Err(StoreError::NotFound { .. })
    ));

    assert_eq!(store.last_plan("f").await.unwrap(), None);
    let p1 = store
        .save_plan("f", plan(3, r#"{"p":4}"#, r#"{"path":[]}"#))
        .await
        .unwrap();
    let p2 = store
        .save_plan("f", plan(3, r#"{"p":2}"#, r#"{"path":[[0,0]]}"#))
        .await
        .unwrap();
    assert!(p2 > p1);
    let last = store.last_plan("f").await.unwrap().expect("a plan");
    assert_eq!(
        (last.id, last.field_id.as_str(), last.version),
        (p2, "f", 3)
    );
    assert_eq!(
        (last.request_json.as_str(), last.response_json.as_str()),
        (r#"{"p":2}"#, r#"{"path":[[0,0]]}"#)
    );
    assert_eq!(
        store.field_version("f").await.unwrap(),
        Some(3),
        "plans do not bump"
    );
    assert_eq!(store.get_field("f").await.unwrap().unwrap().plan_count, 2);
    assert!(matches!(
        store.save_plan("ghost", plan(0, "{}", "{}")).await,
        Err(StoreError::NotFound { .. })
    ));
}

/// Two writers, each with its own store (as two service instances would be), 20 batches each to
/// one field: versions 1..=40 without gaps or repeats, every reading stored exactly once.
async fn concurrent_appends_are_gapless(url: String) {
    let first = connect(&url).await;
    let second = connect(&url).await;
    first.create_field(new_field(Some("f"), "F")).await.unwrap();
    let writer = |store: Arc<dyn Store>, robot: &'static str| {
        tokio::spawn(async move {
            let mut versions = Vec::new();
            for batch in 0..20 {
                let readings = (0..5)
                    .map(|i| reading(&format!("{robot}-{batch}-{i}"), "p1", "mobile", 1.0))
                    .collect();
                let out = store.append_measurements("f", readings).await.unwrap();
                assert_eq!((out.accepted.len(), out.duplicates), (5, 0));
                assert!(out.accepted.iter().all(|m| m.version == out.version));
                versions.push(out.version);
            }
            versions
        })
    };
    let a = writer(first.clone(), "r1");
    let b = writer(second, "r2");
    let (a, b) = (a.await.unwrap(), b.await.unwrap());
    assert!(
        a.windows(2).all(|w| w[0] < w[1]),
        "one writer sees increasing versions"
    );
    assert!(b.windows(2).all(|w| w[0] < w[1]));
    let mut all: Vec<i64> = a.into_iter().chain(b).collect();
    all.sort_unstable();
    assert_eq!(all, (1..=40).collect::<Vec<_>>());

    let stored = first.measurements("f", 0, 1000).await.unwrap();
    assert_eq!(stored.len(), 200);
    let ids: HashSet<_> = stored
        .iter()
        .map(|m| m.reading.measurement_id.clone())
        .collect();
    assert_eq!(ids.len(), 200, "no reading duplicated");
    assert!(
        stored.windows(2).all(|w| w[0].version <= w[1].version),
        "seq order is commit order"
    );
    let field = first.get_field("f").await.unwrap().unwrap();
    assert_eq!((field.version, field.measurement_count), (40, 200));
}

/// A field's configuration as the server stored it before migration 0003 (format 1: the field
/// model's members plus the derived grid size), and its hyperparameters.
const LEGACY_CONFIG: &str = r#"{"name":"legacy","layout":{"rows_ranges":{"plot_columns":2,"ranges":3,"alley_every":3}},"features":["row","range"],"plots":[{"id":"A1","cell":[1,0],"features":[0.0,1.0],"holdout":false},{"id":"B1","cell":[1,2],"features":[1.0,1e-12],"holdout":true}],"noise":{"static_std":0.5,"mobile_std":2.5},"gp":{"outputscale":1e24,"lengthscales":[1.0,2.0],"nugget":0.01,"mean":-3.5},"fusion":"paper","grid":{"height":5,"width":3}}"#;
const LEGACY_GP: &str =
    r#"{"outputscale":4.0,"lengthscales":[3.0,0.3],"nugget":0.0,"mean":"data"}"#;
const INSERT_LEGACY: &str = "INSERT INTO fields (id, name, config, hyperparameters, plot_count) \
                             VALUES ('legacy', 'legacy', $1, $2, 2)";

/// The migrations up to 0002 (as released before the configuration got a format tag).
fn migrator_to_0002(init: &'static str, probe: &'static str) -> sqlx::migrate::Migrator {
    use sqlx::SqlSafeStr;
    use sqlx::migrate::{Migration, MigrationType, Migrator};
    let migration = |version, description: &'static str, sql: &'static str| {
        Migration::new(
            version,
            description.into(),
            MigrationType::Simple,
            sql.into_sql_str(),
            false,
        )
    };
    Migrator::with_migrations(vec![
        migration(1, "init", init),
        migration(2, "store probe", probe),
    ])
}

/// The field model `LEGACY_CONFIG` describes.
fn legacy_model() -> FieldConfig {
    use phenoplan::field::{LayoutSpec, RowsRangesSpec};
    use phenoplan::fusion::{FusionMode, NoiseModel};
    use phenoplan::gp::MeanSpec;
    use phenoplan::session::{GpConfig, PlotSpec};
    let plot = |id: &str, cell, features, holdout| PlotSpec {
        id: id.into(),
        cell,
        features,
        holdout,
    };
    FieldConfig {
        name: "legacy".into(),
        layout: LayoutSpec::RowsRanges(RowsRangesSpec {
            plot_columns: 2,
            ranges: 3,
            alley_every: Some(3),
            alleys_after: None,
        }),
        features: vec!["row".into(), "range".into()],
        plots: vec![
            plot("A1", (1, 0), vec![0.0, 1.0], false),
            plot("B1", (1, 2), vec![1.0, 1e-12], true),
        ],
        noise: NoiseModel {
            static_std: 0.5,
            mobile_std: 2.5,
        },
        gp: Some(GpConfig {
            outputscale: 1e24,
            lengthscales: vec![1.0, 2.0],
            nugget: 0.01,
            mean: MeanSpec::Fixed(-3.5),
            ..Default::default()
        }),
        fusion: FusionMode::Paper,
        unit: None,
        traits: Vec::new(),
    }
}

/// Opens (so migrates) a database holding the legacy field and reads the field back.
async fn legacy_field_reads_back_after_migrating(url: &str) {
    let store = connect(url).await;
    let got = store.get_field("legacy").await.unwrap().expect("kept");
    assert_eq!(got.config_format, FieldConfig::FORMAT);
    let config: serde_json::Value = serde_json::from_str(&got.config_json).unwrap();
    assert!(config.get("grid").is_none(), "{config}");
    let model = FieldConfig::from_stored_json(got.config_format, &got.config_json).unwrap();
    assert_eq!(model, legacy_model());
    assert_eq!(got.hyperparameters_json.as_deref(), Some(LEGACY_GP));
    assert_eq!((got.version, got.plot_count), (0, 2));
    // What a new field stores is read back by the same rule.
    let fresh = store
        .create_field(new_field(Some("fresh"), "Fresh"))
        .await
        .unwrap();
    assert_eq!(fresh.config_format, 2);
    // Opening again applies nothing more.
    drop(store);
    let again = connect(url).await;
    let still = again.get_field("legacy").await.unwrap().expect("kept");
    assert_eq!(still.config_json, got.config_json);
}

/// Builds a database at release 0002 (from its `init` and `probe` migrations, connecting with
/// `options`) holding the legacy field and one reading, then opens it as a store at `url` and
/// reads both back.
async fn migration_converts_stored_configurations<DB>(
    options: <DB::Connection as sqlx::Connection>::Options,
    url: &str,
    init: &'static str,
    probe: &'static str,
) where
    DB: sqlx::Database,
    DB::Connection: sqlx::migrate::Migrate,
    for<'c> &'c mut DB::Connection: sqlx::Executor<'c, Database = DB>,
    DB::Arguments: sqlx::IntoArguments<DB>,
    &'static str: sqlx::Encode<'static, DB> + sqlx::Type<DB>,
{
    let pool = sqlx::Pool::<DB>::connect_with(options).await.unwrap();
    migrator_to_0002(init, probe).run(&pool).await.unwrap();
    sqlx::query(INSERT_LEGACY)
        .bind(LEGACY_CONFIG)
        .bind(LEGACY_GP)
        .execute(&pool)
        .await
        .unwrap();
    sqlx::query(INSERT_LEGACY_READING)
        .execute(&pool)
        .await
        .unwrap();
    pool.close().await;
    legacy_field_reads_back_after_migrating(url).await;
    legacy_reading_is_the_default_traits(url).await;
}

#[tokio::test]
async fn sqlite_migration_converts_stored_configurations() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("legacy.db");
    let options = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(&path)
        .create_if_missing(true);
    migration_converts_stored_configurations::<sqlx::Sqlite>(
        options,
        path.to_str().unwrap(),
        include_str!("../migrations/sqlite/0001_init.sql"),
        include_str!("../migrations/sqlite/0002_store_probe.sql"),
    )
    .await;
}

#[tokio::test]
async fn postgres_migration_converts_stored_configurations() {
    let Some(db) = pg::TestDb::create().await else {
        return;
    };
    db.run(|url| async move {
        migration_converts_stored_configurations::<sqlx::Postgres>(
            url.parse().unwrap(),
            &url,
            include_str!("../migrations/postgres/0001_init.sql"),
            include_str!("../migrations/postgres/0002_store_probe.sql"),
        )
        .await;
    })
    .await;
}

/// A reading as the server stored it before readings named their trait (migration 0006).
const INSERT_LEGACY_READING: &str = "INSERT INTO measurements (field_id, measurement_id, \
                                     plot_id, kind, value, version) \
                                     VALUES ('legacy', 'old-1', 'A1', 'static', 4.5, 1)";

/// The legacy reading is the default trait's after migrating; a new reading keeps the trait
/// it names.
async fn legacy_reading_is_the_default_traits(url: &str) {
    let store = connect(url).await;
    let new = NewMeasurement {
        trait_name: "plant_height".into(),
        ..reading("new-1", "A1", "mobile", 7.0)
    };
    store
        .append_measurements("legacy", vec![new])
        .await
        .unwrap();
    let stored = store.measurements("legacy", 0, 10).await.unwrap();
    let got: Vec<(&str, &str, f64)> = stored
        .iter()
        .map(|m| {
            let r = &m.reading;
            (r.measurement_id.as_str(), r.trait_name.as_str(), r.value)
        })
        .collect();
    assert_eq!(
        got,
        [("old-1", "value", 4.5), ("new-1", "plant_height", 7.0)]
    );
}

macro_rules! on_both_backends {
    ($($name:ident),* $(,)?) => {
        mod sqlite {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    let dir = tempfile::tempdir().unwrap();
                    let path = dir.path().join("phenoplan.db");
                    super::$name(path.to_str().unwrap().to_owned()).await;
                }
            )*
        }
        mod postgres {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    let Some(db) = crate::pg::TestDb::create().await else { return };
                    db.run(super::$name).await;
                }
            )*
        }
    };
}

on_both_backends!(
    create_list_get_delete,
    append_is_idempotent,
    large_batches_are_chunked,
    bad_batches_store_nothing,
    paging_follows_storage_order,
    fits_and_plans,
    concurrent_appends_are_gapless,
);

#[tokio::test]
async fn sqlite_in_memory_keeps_its_data() {
    let store = connect(":memory:").await;
    store.create_field(new_field(Some("m"), "M")).await.unwrap();
    tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    assert!(store.get_field("m").await.unwrap().is_some());
}

#[tokio::test]
async fn postgres_reports_its_backend() {
    let Some(db) = pg::TestDb::create().await else {
        return;
    };
    db.run(|url| async move {
        let store = connect(&url).await;
        assert_eq!(store.backend(), "postgres");
        store.ping().await.unwrap();
        // A second open of a migrated database applies nothing and still works.
        let again = connect(&url).await;
        assert!(again.list_fields().await.unwrap().is_empty());
    })
    .await;
}

#[test]
fn test_database_urls_keep_host_and_query() {
    assert_eq!(
        pg::with_database("postgres://postgres@127.0.0.1:5432/postgres", "x"),
        "postgres://postgres@127.0.0.1:5432/x"
    );
    assert_eq!(
        pg::with_database("postgres://u@h/db?sslmode=disable", "x"),
        "postgres://u@h/x?sslmode=disable"
    );
    assert_eq!(
        pg::with_database("postgres://u@h:1", "x"),
        "postgres://u@h:1/x"
    );
}
