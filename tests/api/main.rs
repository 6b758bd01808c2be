//! Integration tests of the HTTP service, one binary: real server on 127.0.0.1 (in process
//! through `phenoplan::http::run`, or the real binary as a child process), real HTTP client, real
//! database (a temp SQLite file; PostgreSQL too, in the tests with `postgres` in their names:
//! `--profile postgres`). The harness, the clients and the field fixtures live once, in
//! `helpers`; each other module is one area of the service.

mod helpers;

mod bounds;
mod browser;
mod contract;
mod durability;
mod errors;
mod faults;
mod fields;
mod large;
mod measurements;
mod model;
mod multi_instance;
mod openapi;
mod operations;
mod overload;
mod robots;
mod soak;
mod traits;
mod versions;
mod walkthrough;

/// Defines one `#[tokio::test]` per backend for each listed `async fn name(Backend)`.
#[macro_export]
macro_rules! backend_tests {
    ($($name:ident),* $(,)?) => {
        mod sqlite {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    super::$name($crate::helpers::Backend::Sqlite).await
                }
            )*
        }
        mod postgres {
            $(
                #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
                async fn $name() {
                    super::$name($crate::helpers::Backend::Postgres).await
                }
            )*
        }
    };
}
