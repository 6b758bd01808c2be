//! Database faults, classified where the database is known: a `sqlx::Error` becomes a
//! [`StoreError`] that says what the caller can do about it (retry later, free disk space, fix the
//! configuration), so the HTTP layer never matches driver errors. Also the "disk full" mark a
//! backend keeps between a failed write and the next successful one, which readiness reports.

use std::sync::atomic::{AtomicBool, Ordering};

use super::StoreError;

/// SQLite primary result codes (the low byte of an extended code).
mod sqlite_code {
    pub const BUSY: i64 = 5;
    pub const LOCKED: i64 = 6;
    pub const READONLY: i64 = 8;
    pub const IOERR: i64 = 10;
    pub const CORRUPT: i64 = 11;
    pub const FULL: i64 = 13;
    pub const CANTOPEN: i64 = 14;
    pub const CONSTRAINT: i64 = 19;
    pub const NOTADB: i64 = 26;
}

/// Turns a driver error into the store's classification.
pub(super) fn classify(err: sqlx::Error) -> StoreError {
    match &err {
        sqlx::Error::PoolTimedOut
        | sqlx::Error::PoolClosed
        | sqlx::Error::Io(_)
        | sqlx::Error::Tls(_)
        | sqlx::Error::WorkerCrashed => StoreError::Unavailable(err.to_string()),
        sqlx::Error::Database(db) => {
            let message = db.message().to_string();
            let code = db.code().map(|c| c.into_owned()).unwrap_or_default();
            match classify_code(&code) {
                Some(Kind::Full) => StoreError::Full(message),
                Some(Kind::ReadOnly) => StoreError::ReadOnly(message),
                Some(Kind::Unavailable) => StoreError::Unavailable(message),
                Some(Kind::Conflict) => StoreError::Conflict(message),
                None => StoreError::Database(err),
            }
        }
        _ => StoreError::Database(err),
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Full,
    ReadOnly,
    Unavailable,
    Conflict,
}

/// A SQLite extended result code (decimal digits) or a PostgreSQL SQLSTATE (five characters).
fn classify_code(code: &str) -> Option<Kind> {
    if let Ok(extended) = code.parse::<i64>()
        && code.len() < 5
    {
        return match extended & 0xff {
            sqlite_code::FULL => Some(Kind::Full),
            sqlite_code::READONLY => Some(Kind::ReadOnly),
            sqlite_code::BUSY
            | sqlite_code::LOCKED
            | sqlite_code::IOERR
            | sqlite_code::CANTOPEN => Some(Kind::Unavailable),
            sqlite_code::CONSTRAINT if extended == 2067 || extended == 1555 => Some(Kind::Conflict),
            sqlite_code::CORRUPT | sqlite_code::NOTADB => None,
            _ => None,
        };
    }
    match code {
        // disk_full, out_of_memory-ish resource limits, configuration_limit_exceeded.
        "53100" => Some(Kind::Full),
        "25006" => Some(Kind::ReadOnly),
        "23505" => Some(Kind::Conflict),
        // serialization_failure, deadlock_detected, too_many_connections, admin/crash shutdown,
        // cannot_connect_now, and every connection_exception.
        "40001" | "40P01" | "53300" | "57P01" | "57P02" | "57P03" => Some(Kind::Unavailable),
        c if c.starts_with("08") => Some(Kind::Unavailable),
        _ => None,
    }
}

/// Whether the last write of a backend failed because the disk was full (cleared by the next
/// write that commits). Readiness probes with a real write while it is set.
#[derive(Debug, Default)]
pub(super) struct FullMark(AtomicBool);

impl FullMark {
    /// Passes `result` through, noting whether it says the disk is full.
    pub(super) fn track<T>(&self, result: Result<T, StoreError>) -> Result<T, StoreError> {
        match &result {
            Ok(_) => self.0.store(false, Ordering::Relaxed),
            Err(StoreError::Full(_)) => self.0.store(true, Ordering::Relaxed),
            Err(_) => {}
        }
        result
    }

    pub(super) fn is_set(&self) -> bool {
        self.0.load(Ordering::Relaxed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sqlite_and_postgres_codes_are_classified() {
        assert_eq!(classify_code("13"), Some(Kind::Full));
        assert_eq!(classify_code("8"), Some(Kind::ReadOnly));
        assert_eq!(
            classify_code("1032"),
            Some(Kind::ReadOnly),
            "READONLY_DBMOVED"
        );
        assert_eq!(classify_code("5"), Some(Kind::Unavailable));
        assert_eq!(
            classify_code("2067"),
            Some(Kind::Conflict),
            "CONSTRAINT_UNIQUE"
        );
        assert_eq!(classify_code("787"), None, "CONSTRAINT_FOREIGNKEY");
        assert_eq!(classify_code("53100"), Some(Kind::Full));
        assert_eq!(classify_code("25006"), Some(Kind::ReadOnly));
        assert_eq!(classify_code("08006"), Some(Kind::Unavailable));
        assert_eq!(classify_code("42P01"), None);
        assert!(matches!(
            classify(sqlx::Error::PoolTimedOut),
            StoreError::Unavailable(_)
        ));
    }

    #[test]
    fn the_full_mark_follows_the_last_write() {
        let mark = FullMark::default();
        assert!(!mark.is_set());
        let _ = mark.track::<()>(Err(StoreError::Full("disk full".into())));
        assert!(mark.is_set());
        let _ = mark.track::<()>(Err(StoreError::Invalid("x".into())));
        assert!(mark.is_set());
        let _ = mark.track(Ok(()));
        assert!(!mark.is_set());
    }
}
