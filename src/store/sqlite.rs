//! The SQLite backend's connection: one file in WAL mode with `synchronous = FULL` (an
//! acknowledged write survives a crash of the process or the machine), foreign keys on, a busy
//! timeout, and a small pool of reader connections; opening errors say what the operating system
//! knows about the file. The operations are the shared ones in [`engine`](super::engine); there
//! writes are serialised in-process by a mutex and across processes by `BEGIN IMMEDIATE`, so a
//! field's versions never interleave.

use std::str::FromStr;

use sqlx::Sqlite;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};

use super::engine::Engine;
use super::sql::Dialect;
use super::{StoreError, StoreOptions};

/// Open (creating if missing) the database named by `database` — a bare path, `sqlite://path`,
/// `sqlite::memory:` or `:memory:` — apply the migrations and check that it takes writes. Errors
/// name the database and the cause.
pub(super) async fn connect(
    database: &str,
    options: &StoreOptions,
) -> Result<Engine<Sqlite>, StoreError> {
    let engine = open(database, options)
        .await
        .map_err(|e| diagnosed(e, database).at_open("SQLite", database))?;
    engine
        .probe_write()
        .await
        .map_err(|e| e.at_open("SQLite", database))?;
    Ok(engine)
}

async fn open(database: &str, options: &StoreOptions) -> Result<Engine<Sqlite>, StoreError> {
    let in_memory = database == ":memory:" || database.starts_with("sqlite::memory:");
    let connect = if in_memory {
        SqliteConnectOptions::from_str("sqlite::memory:")?
    } else if database.starts_with("sqlite:") {
        SqliteConnectOptions::from_str(database)?
    } else {
        SqliteConnectOptions::new().filename(database)
    };
    let connect = connect
        .create_if_missing(true)
        .journal_mode(if in_memory {
            SqliteJournalMode::Memory
        } else {
            SqliteJournalMode::Wal
        })
        .synchronous(SqliteSynchronous::Full)
        .foreign_keys(true)
        .busy_timeout(options.busy_timeout);
    let mut pool = SqlitePoolOptions::new().acquire_timeout(options.acquire_timeout);
    pool = if in_memory {
        // Every connection to :memory: is a new empty database: keep exactly one, forever.
        pool.max_connections(1)
            .min_connections(1)
            .idle_timeout(None)
            .max_lifetime(None)
    } else {
        pool.max_connections(options.max_connections)
    };
    let pool = pool.connect_with(connect).await?;
    super::migrate::sqlite().run(&pool).await?;
    Ok(Engine::new(pool, Dialect::Sqlite))
}

/// Adds what the operating system says about `database`'s file to an opening error (SQLite
/// itself only says "unable to open database file").
fn diagnosed(err: StoreError, database: &str) -> StoreError {
    let StoreError::Unavailable(reason) = err else {
        return err;
    };
    let path = database.strip_prefix("sqlite://").unwrap_or(database);
    let path = std::path::Path::new(path.split('?').next().unwrap_or(path));
    let os = if path.exists() {
        std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .err()
            .map(|e| format!("the file cannot be opened for writing: {e}"))
    } else {
        match path.parent() {
            Some(dir) if !dir.as_os_str().is_empty() && !dir.is_dir() => {
                Some(format!("the directory {} does not exist", dir.display()))
            }
            _ => None,
        }
    };
    StoreError::Unavailable(match os {
        Some(os) => format!("{reason}; {os}"),
        None => reason,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn file_connections_are_durable_wal_with_foreign_keys() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("pragmas.db");
        let engine = connect(path.to_str().unwrap(), &StoreOptions::default())
            .await
            .unwrap();
        let mut conn = engine.pool.acquire().await.unwrap();
        let journal: String = sqlx::query_scalar("PRAGMA journal_mode")
            .fetch_one(&mut *conn)
            .await
            .unwrap();
        let synchronous: i64 = sqlx::query_scalar("PRAGMA synchronous")
            .fetch_one(&mut *conn)
            .await
            .unwrap();
        let foreign_keys: i64 = sqlx::query_scalar("PRAGMA foreign_keys")
            .fetch_one(&mut *conn)
            .await
            .unwrap();
        let busy: i64 = sqlx::query_scalar("PRAGMA busy_timeout")
            .fetch_one(&mut *conn)
            .await
            .unwrap();
        assert_eq!(journal, "wal");
        assert_eq!(synchronous, 2, "synchronous = FULL");
        assert_eq!(foreign_keys, 1);
        assert_eq!(busy, 5000);
    }
}
