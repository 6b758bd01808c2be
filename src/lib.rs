//! phenoplan: adaptive, robot-driven crop phenotyping.
//!
//! One Gaussian-process session per field; robots post static and mobile measurements, the
//! service answers with the next most informative plots and the max-entropy path through the
//! field's corridors. Data flows one way:
//! `http` -> `store` (durable append) -> `session` (`fusion` -> `gp` -> `plan`) -> response.
//! `session`, `gp`, `plan`, `field` and `fusion` do no I/O, so the simulator (`sim`) drives
//! exactly the code the server runs.
#![forbid(unsafe_code)]

pub mod field;
pub mod fusion;
pub mod gp;
pub mod http;
pub mod plan;
pub mod session;
pub mod sim;
pub mod store;
pub mod work;
