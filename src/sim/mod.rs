//! The simulator: reproduces the paper's experiments by driving the same engine the server runs
//! (`session::FieldSession` -> `fusion`, `gp`, `plan`) against a ground-truth field, and generates
//! the project's demo field.
//!
//! Owns the `simulate` and `demo-field` commands (clap arguments and orchestration); it does no
//! modelling of its own. Every simulation's randomness comes from a seed derived from the run seed
//! and the simulation index, so results do not depend on `--threads`.

pub mod data;
pub mod demo;
pub mod output;
pub mod runner;
pub mod svg;

/// Everything that can go wrong in a simulation run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}, line {line}: {message}")]
    Csv {
        file: String,
        line: usize,
        message: String,
    },
    #[error("column `{column}` not in the CSV (it has: {available})")]
    MissingColumn { column: String, available: String },
    #[error("{0}")]
    Invalid(String),
}
