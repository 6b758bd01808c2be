//! The PostgreSQL backend's connection, for deployments with several service instances: parse
//! the URL, open the pool, apply the migrations (under sqlx's advisory lock, so concurrent starts
//! are safe) and check that the server takes writes. The operations are the shared ones in
//! [`engine`](super::engine); there every write to a field first takes the field's row lock
//! (`SELECT ... FOR UPDATE`), so versions are strictly increasing with no gaps or repeats
//! whichever instance writes.

use std::str::FromStr;

use sqlx::Postgres;
use sqlx::postgres::{PgConnectOptions, PgPoolOptions};

use super::engine::Engine;
use super::sql::Dialect;
use super::{StoreError, StoreOptions};

/// Connect to `url` (`postgres://...`) with the given pool limits and apply the migrations.
/// Errors name the server and database (never the password) and the cause.
pub(super) async fn connect(
    url: &str,
    options: &StoreOptions,
) -> Result<Engine<Postgres>, StoreError> {
    let connect = PgConnectOptions::from_str(url)
        .map_err(|e| StoreError::Config(format!("the PostgreSQL URL does not parse: {e}")))?;
    let target = format!(
        "{}@{}:{}/{}",
        connect.get_username(),
        connect.get_host(),
        connect.get_port(),
        connect.get_database().unwrap_or("postgres")
    );
    let engine = open(connect, options)
        .await
        .map_err(|e| e.at_open("PostgreSQL", &target))?;
    engine
        .probe_write()
        .await
        .map_err(|e| e.at_open("PostgreSQL", &target))?;
    Ok(engine)
}

async fn open(
    connect: PgConnectOptions,
    options: &StoreOptions,
) -> Result<Engine<Postgres>, StoreError> {
    let pool = PgPoolOptions::new()
        .max_connections(options.max_connections)
        .acquire_timeout(options.acquire_timeout)
        .connect_with(connect)
        .await?;
    super::migrate::postgres().run(&pool).await?;
    Ok(Engine::new(pool, Dialect::Postgres))
}
