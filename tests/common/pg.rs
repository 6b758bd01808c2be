//! Test helper shared by the integration tests (include it with
//! `#[path = "common/pg.rs"] mod pg;`): a throwaway PostgreSQL database per test.
//!
//! `PHENOPLAN_TEST_POSTGRES` names an admin connection (e.g.
//! `postgres://postgres@127.0.0.1:5432/postgres`). `TestDb::create` makes
//! `phenoplan_test_<random>` and returns its URL; `TestDb::drop_database` removes it.
//!
//! Every test that uses it has `postgres` in its name: nextest's default profile leaves those out
//! (`.config/nextest.toml`), so a run without PostgreSQL reports them as skipped, and the
//! `postgres` profile runs them. A PostgreSQL test that does run without the variable (or with an
//! unusable server) fails with a message saying what to set; it never passes without testing.
#![allow(dead_code)]

use sqlx::{AssertSqlSafe, Connection, Executor, PgConnection};

/// The environment variable naming the admin PostgreSQL connection for tests.
pub const ENV: &str = "PHENOPLAN_TEST_POSTGRES";

/// A database created for one test.
#[derive(Debug)]
pub struct TestDb {
    /// Connection URL of the new database.
    pub url: String,
    admin_url: String,
    name: String,
}

impl TestDb {
    /// Create a fresh database. Panics, saying what to set, when `PHENOPLAN_TEST_POSTGRES` is
    /// not set or the server cannot be used. (Always `Some`: the `Option` keeps the callers'
    /// `let Some(db) = ... else` form.)
    pub async fn create() -> Option<TestDb> {
        let admin_url = match std::env::var(ENV) {
            Ok(url) if !url.trim().is_empty() => url.trim().to_owned(),
            _ => panic!(
                "{ENV} is not set: this PostgreSQL test needs a server, e.g. \
                 {ENV}=postgres://postgres@127.0.0.1:5432/postgres. `cargo nextest run` (the \
                 default profile) leaves the PostgreSQL tests out and counts them as skipped; \
                 `cargo test` runs them, so there use `cargo test -- --skip postgres`"
            ),
        };
        let name = format!("phenoplan_test_{:016x}", rand::random::<u64>());
        let mut admin = PgConnection::connect(&admin_url)
            .await
            .unwrap_or_else(|e| panic!("{ENV}={admin_url}: cannot connect: {e}"));
        admin
            .execute(AssertSqlSafe(format!("CREATE DATABASE {name}")))
            .await
            .unwrap_or_else(|e| panic!("{ENV}: CREATE DATABASE {name} failed: {e}"));
        admin.close().await.ok();
        Some(TestDb {
            url: with_database(&admin_url, &name),
            admin_url,
            name,
        })
    }

    /// The database's name (`phenoplan_test_<16 hex digits>`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Drop the database, disconnecting whatever still uses it.
    pub async fn drop_database(self) {
        let mut admin = PgConnection::connect(&self.admin_url)
            .await
            .unwrap_or_else(|e| panic!("{ENV}: cannot reconnect to drop {}: {e}", self.name));
        admin
            .execute(AssertSqlSafe(format!(
                "DROP DATABASE IF EXISTS {} WITH (FORCE)",
                self.name
            )))
            .await
            .unwrap_or_else(|e| panic!("{ENV}: DROP DATABASE {} failed: {e}", self.name));
        admin.close().await.ok();
    }

    /// Run `body` with this database's URL, then drop the database whether or not `body`
    /// panicked (the panic is re-raised afterwards).
    pub async fn run<F, Fut>(self, body: F)
    where
        F: FnOnce(String) -> Fut,
        Fut: std::future::Future<Output = ()> + Send + 'static,
    {
        let url = self.url.clone();
        run_then_clean_up(body(url), self.drop_database()).await;
    }
}

/// Runs `body` on a task of its own, then `clean_up` whether or not `body` panicked, then
/// re-raises `body`'s panic.
pub async fn run_then_clean_up<B, C>(body: B, clean_up: C)
where
    B: std::future::Future<Output = ()> + Send + 'static,
    C: std::future::Future<Output = ()>,
{
    let outcome = tokio::spawn(body).await;
    clean_up.await;
    if let Err(e) = outcome {
        match e.try_into_panic() {
            Ok(panic) => std::panic::resume_unwind(panic),
            Err(e) => panic!("test task failed: {e}"),
        }
    }
}

/// `url` with its database path replaced by `name` (query string kept).
pub fn with_database(url: &str, name: &str) -> String {
    let (base, query) = match url.split_once('?') {
        Some((b, q)) => (b, Some(q)),
        None => (url, None),
    };
    let scheme_end = base.find("://").map_or(0, |i| i + 3);
    let base = match base[scheme_end..].find('/') {
        Some(slash) => &base[..scheme_end + slash],
        None => base,
    };
    match query {
        Some(q) => format!("{base}/{name}?{q}"),
        None => format!("{base}/{name}"),
    }
}
