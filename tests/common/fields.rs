//! The rows_ranges create-field bodies the integration tests and the server benchmarks build
//! (included by `tests/api/helpers.rs`, `benches/server.rs` and `benches/map.rs`).

use serde_json::{Value, json};

/// The create-field body of a `columns x ranges` rows_ranges field with an alley every
/// `alley_every` ranges, features [column, range], plot (c, r) named `id(c, r)` and held out when
/// `holdout(c, r)`; no hyperparameters (set `body["gp"]` to give them).
pub fn rows_ranges_body(
    name: &str,
    (columns, ranges, alley_every): (usize, usize, usize),
    id: impl Fn(usize, usize) -> String,
    holdout: impl Fn(usize, usize) -> bool,
) -> Value {
    let mut plots = Vec::with_capacity(columns * ranges);
    for c in 0..columns {
        for r in 1..=ranges {
            plots.push(
                json!({"id": id(c, r), "position": {"column": c, "range": r},
                "features": [c as f64, r as f64], "holdout": holdout(c, r)}),
            );
        }
    }
    json!({
        "name": name,
        "layout": {"rows_ranges": {"plot_columns": columns, "ranges": ranges, "alley_every": alley_every}},
        "features": ["column", "range"],
        "plots": plots,
        "noise": {"static_std": 0.5, "mobile_std": 2.5},
    })
}
