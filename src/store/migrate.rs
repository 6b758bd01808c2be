//! The embedded SQL migrations, one set per backend (`migrations/sqlite/`, `migrations/postgres/`),
//! turned into `sqlx::migrate::Migrator`s by hand (no `sqlx::migrate!`, the `macros` feature is off).
//! Adding a migration: add the numbered file and one line to the backend's list below.

use std::borrow::Cow;

use sqlx::SqlSafeStr;
use sqlx::migrate::{Migration, MigrationType, Migrator};

/// (version, description, SQL) of each SQLite migration, in order.
const SQLITE: &[(i64, &str, &str)] = &[
    (
        1,
        "init",
        include_str!("../../migrations/sqlite/0001_init.sql"),
    ),
    (
        2,
        "store probe",
        include_str!("../../migrations/sqlite/0002_store_probe.sql"),
    ),
    (
        3,
        "config format",
        include_str!("../../migrations/sqlite/0003_config_format.sql"),
    ),
    (
        4,
        "robot plans",
        include_str!("../../migrations/sqlite/0004_robot_plans.sql"),
    ),
    (
        5,
        "plans robot index",
        include_str!("../../migrations/sqlite/0005_plans_robot_index.sql"),
    ),
    (
        6,
        "reading traits",
        include_str!("../../migrations/sqlite/0006_reading_traits.sql"),
    ),
];

/// (version, description, SQL) of each PostgreSQL migration, in order.
const POSTGRES: &[(i64, &str, &str)] = &[
    (
        1,
        "init",
        include_str!("../../migrations/postgres/0001_init.sql"),
    ),
    (
        2,
        "store probe",
        include_str!("../../migrations/postgres/0002_store_probe.sql"),
    ),
    (
        3,
        "config format",
        include_str!("../../migrations/postgres/0003_config_format.sql"),
    ),
    (
        4,
        "robot plans",
        include_str!("../../migrations/postgres/0004_robot_plans.sql"),
    ),
    (
        5,
        "plans robot index",
        include_str!("../../migrations/postgres/0005_plans_robot_index.sql"),
    ),
    (
        6,
        "reading traits",
        include_str!("../../migrations/postgres/0006_reading_traits.sql"),
    ),
];

fn migrator(set: &'static [(i64, &'static str, &'static str)]) -> Migrator {
    Migrator::with_migrations(
        set.iter()
            .map(|&(version, description, sql)| {
                Migration::new(
                    version,
                    Cow::Borrowed(description),
                    MigrationType::Simple,
                    sql.into_sql_str(),
                    false,
                )
            })
            .collect(),
    )
}

/// The SQLite migrator.
pub(super) fn sqlite() -> Migrator {
    migrator(SQLITE)
}

/// The PostgreSQL migrator (takes an advisory lock while it runs, so several instances starting
/// at once apply each migration exactly once).
pub(super) fn postgres() -> Migrator {
    migrator(POSTGRES)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn migrations_are_numbered_from_one_and_documented() {
        for set in [SQLITE, POSTGRES] {
            for (i, (version, _, sql)) in set.iter().enumerate() {
                assert_eq!(*version, i as i64 + 1);
                assert!(
                    sql.starts_with("-- "),
                    "migration {version} must start with a comment"
                );
            }
        }
        assert_eq!(sqlite().iter().count(), SQLITE.len());
        assert_eq!(postgres().iter().count(), POSTGRES.len());
    }
}
