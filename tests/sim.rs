//! The simulator end to end: small runs on the sorghum table and on the demo field, the files they
//! write, MaxEnt against the naive strategies, determinism, and the committed demo files.

use std::path::{Path, PathBuf};

use clap::Parser;
use phenoplan::sim::{DemoFieldArgs, SimulateArgs, run_demo_field, run_simulate};

fn sorghum() -> PathBuf {
    let p = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../shared/data/sorghum_2018.csv"
    ));
    assert!(
        p.is_file(),
        "the sorghum CSV must be at {} (../shared beside the crate)",
        p.display()
    );
    p
}

fn demo_csv() -> PathBuf {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/data/demo_field.csv"));
    assert!(
        p.is_file(),
        "{} is missing: run `phenoplan demo-field --out data/`",
        p.display()
    );
    p
}

fn args(data: &Path, out: &Path, extra: &[&str]) -> SimulateArgs {
    let mut argv: Vec<String> = vec![
        "simulate".into(),
        "--data".into(),
        data.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--no-progress".into(),
    ];
    argv.extend(extra.iter().map(|s| s.to_string()));
    SimulateArgs::try_parse_from(argv).expect("arguments parse")
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// Checks curves.csv and summary.csv: headers, line counts, finite numbers. Returns the
/// summary's (setting, mae_mean) pairs.
fn check_files(out: &Path, settings: usize, sims: usize, distance: usize) -> Vec<(String, f64)> {
    let curves = read(&out.join("curves.csv"));
    let mut lines = curves.lines();
    assert_eq!(
        lines.next(),
        Some("experiment,setting,sim,distance,mae,samples")
    );
    let points = distance.div_ceil(10) + 1;
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), settings * sims * points, "curves.csv rows");
    for row in &rows {
        let f: Vec<&str> = row.split(',').collect();
        assert_eq!(f.len(), 6, "{row}");
        let mae: f64 = f[4].parse().expect("mae is a number");
        assert!(mae.is_finite() && mae >= 0.0, "{row}");
        let d: usize = f[3].parse().expect("distance is an integer");
        assert!(d <= distance, "{row}");
        let samples: usize = f[5].parse().expect("samples is an integer");
        assert!(samples >= 5, "the pilots are counted: {row}");
    }
    let summary = read(&out.join("summary.csv"));
    let mut lines = summary.lines();
    assert_eq!(
        lines.next(),
        Some("experiment,setting,sims,distance,mae_mean,mae_std,paper_mae")
    );
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), settings, "summary.csv rows");
    let svg = read(&out.join("curves.svg"));
    assert!(svg.starts_with("<svg") && svg.contains("<polyline"));
    assert!(!svg.contains("NaN"));
    rows.iter()
        .map(|row| {
            let f: Vec<&str> = row.split(',').collect();
            assert_eq!(f[2], sims.to_string(), "{row}");
            assert_eq!(f[3], distance.to_string(), "{row}");
            let mean: f64 = f[4].parse().expect("mae_mean");
            let std: f64 = f[5].parse().expect("mae_std");
            assert!(mean.is_finite() && std.is_finite() && std >= 0.0, "{row}");
            (f[1].to_string(), mean)
        })
        .collect()
}

#[test]
fn sorghum_strategies_maxent_beats_naive() {
    let out = tempfile::tempdir().expect("temp dir");
    let a = args(
        &sorghum(),
        out.path(),
        &[
            "--experiment",
            "strategies",
            "--sims",
            "2",
            "--distance",
            "60",
            "--threads",
            "2",
        ],
    );
    let report = run_simulate(&a).expect("simulation runs");
    assert_eq!(report.plots, 347);
    let means = check_files(out.path(), 5, 2, 60);
    let mae = |name: &str| {
        means
            .iter()
            .find(|(s, _)| s == name)
            .map(|(_, m)| *m)
            .unwrap_or_else(|| panic!("no {name} in the summary"))
    };
    assert!(
        mae("max_entropy") < mae("naive_static"),
        "MaxEnt {} vs naive static {}",
        mae("max_entropy"),
        mae("naive_static")
    );
    assert!(
        mae("max_entropy") < mae("naive_mobile"),
        "MaxEnt {} vs naive mobile {}",
        mae("max_entropy"),
        mae("naive_mobile")
    );
    assert!(report.table.contains("max_entropy"));
}

#[test]
fn demo_field_noise_ratio_and_slack() {
    let out = tempfile::tempdir().expect("temp dir");
    let a = args(
        &demo_csv(),
        out.path(),
        &[
            "--experiment",
            "all",
            "--sims",
            "2",
            "--distance",
            "45",
            "--alley-every",
            "5",
            "--test-plots",
            "20",
        ],
    );
    let report = run_simulate(&a).expect("simulation runs");
    assert_eq!(report.plots, 200);
    let means = check_files(out.path(), 5 + 4 + 4, 2, 45);
    // max_entropy, k=5 and slack=0 are one setting simulated once.
    let get = |n: &str| means.iter().find(|(s, _)| s == n).map(|(_, m)| *m);
    assert_eq!(get("max_entropy"), get("k=5"));
    assert_eq!(get("max_entropy"), get("slack=0"));
    // Paper numbers only under the paper's conditions (250 units).
    assert!(
        read(&out.path().join("summary.csv"))
            .lines()
            .all(|l| l.ends_with(',') || l.starts_with("experiment"))
    );
}

#[test]
fn one_seed_gives_identical_files_whatever_the_threads() {
    let run = |threads: &str, seed: &str| {
        let out = tempfile::tempdir().expect("temp dir");
        let a = args(
            &demo_csv(),
            out.path(),
            &[
                "--experiment",
                "strategies",
                "--sims",
                "3",
                "--distance",
                "30",
                "--alley-every",
                "5",
                "--test-plots",
                "20",
                "--threads",
                threads,
                "--seed",
                seed,
            ],
        );
        run_simulate(&a).expect("simulation runs");
        ["curves.csv", "summary.csv", "curves.svg"].map(|f| read(&out.path().join(f)))
    };
    let first = run("1", "7");
    assert_eq!(first, run("2", "7"), "same seed, different threads");
    assert_ne!(
        first[0],
        run("1", "8")[0],
        "another seed gives other curves"
    );
}

#[test]
fn committed_demo_field_is_what_demo_field_writes() {
    let out = tempfile::tempdir().expect("temp dir");
    let a =
        DemoFieldArgs::try_parse_from(["demo-field", "--out", &out.path().display().to_string()])
            .expect("arguments parse");
    let written = run_demo_field(&a).expect("demo field");
    assert_eq!(written.len(), 2);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("data");
    for name in ["demo_field.csv", "demo_field.json"] {
        assert_eq!(
            read(&out.path().join(name)),
            read(&root.join(name)),
            "data/{name} differs from what `phenoplan demo-field --out data/` writes"
        );
    }
    let body: serde_json::Value =
        serde_json::from_str(&read(&root.join("demo_field.json"))).expect("valid JSON");
    assert_eq!(body["plots"].as_array().map(Vec::len), Some(200));
    let ls = body["gp"]["lengthscales"]
        .as_array()
        .expect("fitted lengthscales");
    assert_eq!(ls.len(), 4);
    assert!(ls.iter().all(|l| l.as_f64().is_some_and(|v| v > 0.0)));
}
