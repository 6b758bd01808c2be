//! The simulator end to end: small runs on the sorghum table (embedded, the default `--data`)
//! and on the demo field, the files they write, MaxEnt against the naive strategies,
//! determinism, layout errors, and the committed demo files.

use std::path::{Path, PathBuf};
use std::process::Command;

use clap::Parser;
use phenoplan::sim::{DemoFieldArgs, SimulateArgs, SimulateReport, run_demo_field, run_simulate};

fn demo_csv() -> PathBuf {
    let p = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/data/demo_field.csv"));
    assert!(
        p.is_file(),
        "{} is missing: run `phenoplan demo-field --out data/`",
        p.display()
    );
    p
}

/// `simulate` arguments: `--data` when given (else the embedded sorghum table), the output
/// directory, no progress bar, then `extra`.
fn args(data: Option<&Path>, out: &Path, extra: &[&str]) -> SimulateArgs {
    let mut argv: Vec<String> = vec!["simulate".into()];
    if let Some(data) = data {
        argv.extend(["--data".into(), data.display().to_string()]);
    }
    argv.extend([
        "--out".into(),
        out.display().to_string(),
        "--no-progress".into(),
    ]);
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

/// Runs `simulate` with `extra` (and `--data` when given, else the embedded sorghum table) into
/// a fresh temp dir; returns the dir and the report.
fn simulate(data: Option<&Path>, extra: &[&str]) -> (tempfile::TempDir, SimulateReport) {
    let out = tempfile::tempdir().expect("temp dir");
    let report = run_simulate(&args(data, out.path(), extra)).expect("simulation runs");
    (out, report)
}

/// [`simulate_demo`] of `experiment`: 2 simulations of 20 units on `threads` threads from `seed`.
fn simulate_short(
    experiment: &str,
    threads: &str,
    seed: &str,
) -> (tempfile::TempDir, SimulateReport) {
    simulate_demo(&[
        "--experiment",
        experiment,
        "--sims",
        "2",
        "--distance",
        "20",
        "--threads",
        threads,
        "--seed",
        seed,
    ])
}

/// [`simulate`] on the demo field (alley every 5 ranges, 20 test plots, one fit restart).
fn simulate_demo(extra: &[&str]) -> (tempfile::TempDir, SimulateReport) {
    simulate_demo_data(&demo_csv(), extra)
}

/// [`simulate_demo`] of another CSV of the demo field's shape.
fn simulate_demo_data(data: &Path, extra: &[&str]) -> (tempfile::TempDir, SimulateReport) {
    let demo: Vec<&str> = [
        "--alley-every",
        "5",
        "--test-plots",
        "20",
        "--fit-restarts",
        "1",
    ]
    .into_iter()
    .chain(extra.iter().copied())
    .collect();
    simulate(Some(data), &demo)
}

#[test]
fn sorghum_strategies_maxent_beats_naive() {
    let (out, report) = simulate(
        None,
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
    let (out, report) = simulate_demo(&["--experiment", "all", "--sims", "2", "--distance", "45"]);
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
        let (out, _) = simulate_short("strategies", threads, seed);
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

/// The acquisition experiment: nine selection x criterion settings with MaxEnt first, its
/// paired outputs written, and one seed giving identical files whatever the threads.
#[test]
fn acquisition_is_paired_and_reproducible_whatever_the_threads() {
    let run = |threads: &str| {
        let (out, report) = simulate_short("acquisition", threads, "3");
        let means = check_files(out.path(), 9, 2, 20);
        assert_eq!(means[0].0, "max_variance/entropy");
        assert!(report.table.contains("best at 20"), "{}", report.table);
        let acq = read(&out.path().join("acquisition.csv"));
        let lines: Vec<&str> = acq.lines().collect();
        assert_eq!(
            lines[0],
            "setting,distance,sims,mae_mean,mae_se,diff_mean,diff_se"
        );
        assert_eq!(lines.len(), 1 + 9 * 3, "nine settings x 3 distances");
        // MaxEnt's difference to itself is 0 at every distance.
        for l in lines
            .iter()
            .filter(|l| l.starts_with("max_variance/entropy,"))
        {
            assert!(l.ends_with(",0.000000,0.000000"), "{l}");
        }
        let svg = read(&out.path().join("acquisition.svg"));
        assert!(svg.starts_with("<svg") && !svg.contains("NaN"));
        [
            "curves.csv",
            "summary.csv",
            "acquisition.csv",
            "acquisition.svg",
        ]
        .map(|f| read(&out.path().join(f)))
    };
    assert_eq!(run("1"), run("2"), "same seed, different threads");
}

/// The real binary, run from an empty directory: the default `--data` (the embedded sorghum
/// table) works anywhere, and the demo CSV without `--alley-every 5` fails before simulating
/// with a message that names the assumed layout and the flags to set.
#[test]
fn the_binary_simulates_from_any_directory_and_names_a_wrong_layout() {
    let cwd = tempfile::tempdir().expect("temp dir");
    let run = |extra: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_phenoplan"))
            .arg("simulate")
            .args(["--no-progress", "--out", "out"])
            .args(extra)
            .current_dir(cwd.path())
            .output()
            .expect("run phenoplan simulate");
        let text = |b: &[u8]| String::from_utf8_lossy(b).into_owned();
        (out.status.success(), text(&out.stdout), text(&out.stderr))
    };
    let (ok, stdout, stderr) = run(&[
        "--experiment",
        "strategies",
        "--sims",
        "1",
        "--distance",
        "10",
        "--fit-restarts",
        "1",
    ]);
    assert!(ok, "default data from {}: {stderr}", cwd.path().display());
    assert!(stdout.contains("347 plots"), "{stdout}");
    assert!(cwd.path().join("out/summary.csv").is_file());

    let demo = demo_csv();
    let (ok, stdout, stderr) = run(&["--data", &demo.display().to_string()]);
    assert!(!ok, "20 ranges with an alley every 7 must fail: {stdout}");
    for part in [
        "ranges 15-20 have no alley after them",
        "10 plot columns",
        "x 20 ranges",
        "alley rows after ranges 0,7,14 (--alley-every 7)",
        "--alley-every must divide 20 (1, 2, 4, 5, 10, 20)",
        "data/demo_field.csv needs --alley-every 5",
    ] {
        assert!(stderr.contains(part), "`{part}` missing from: {stderr}");
    }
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
    assert_eq!(
        read(&out.path().join("demo_field.csv")),
        read(&root.join("demo_field.csv")),
        "data/demo_field.csv differs from what `phenoplan demo-field --out data/` writes"
    );
    let parse = |p: &Path| -> serde_json::Value {
        serde_json::from_str(&read(p)).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
    };
    let mut committed = parse(&root.join("demo_field.json"));
    let mut fresh = parse(&out.path().join("demo_field.json"));
    assert_eq!(committed["plots"].as_array().map(Vec::len), Some(200));
    // The fitted hyperparameters may move in the last digits with the optimiser or the CPU's
    // SIMD path; everything else must be identical.
    let (gc, gf) = (committed["gp"].take(), fresh["gp"].take());
    assert_eq!(
        committed, fresh,
        "data/demo_field.json (apart from gp) differs"
    );
    let values = |g: &serde_json::Value| -> Vec<f64> {
        let mut v = vec![
            g["outputscale"].as_f64().expect("outputscale"),
            g["nugget"].as_f64().expect("nugget"),
        ];
        let ls = g["lengthscales"].as_array().expect("lengthscales");
        assert_eq!(ls.len(), 4);
        v.extend(ls.iter().map(|l| l.as_f64().expect("lengthscale")));
        v
    };
    for (c, f) in values(&gc).into_iter().zip(values(&gf)) {
        assert!(c > 0.0 && f > 0.0, "positive hyperparameters: {c} {f}");
        assert!(
            (c - f).abs() <= 0.05 * c,
            "committed gp {gc} vs fitted {gf}: regenerate with `phenoplan demo-field --out data/`"
        );
    }
    assert_eq!(gc["mean"], "data");
}

/// A demo field of three traits (correlation 0.8) written as CSV, without the demo body's fit.
fn three_trait_csv(dir: &Path) -> PathBuf {
    let opts = phenoplan::sim::demo::DemoOptions {
        traits: 3,
        correlation: 0.8,
        ..phenoplan::sim::demo::DemoOptions::default()
    };
    let path = dir.join("three_traits.csv");
    std::fs::write(
        &path,
        phenoplan::sim::demo::csv(&phenoplan::sim::demo::generate(&opts)),
    )
    .expect("write the CSV");
    path
}

/// A tiny `--experiment traits` on the three-trait demo field: traits.csv has one row per
/// (model, planning, trait) and distance with finite values, every multi-task row is paired
/// with the independent one, every `only_` row with its joint run; one seed, one file.
#[test]
fn traits_experiment_writes_one_row_per_model_planning_and_trait() {
    let dir = tempfile::tempdir().expect("temp dir");
    let data = three_trait_csv(dir.path());
    let run = |threads: &str| {
        let (out, report) = simulate_demo_data(
            &data,
            &[
                "--experiment",
                "traits",
                "--targets",
                "trait_1,trait_2,trait_3",
                "--sims",
                "2",
                "--distance",
                "20",
                "--fit-fraction",
                "0.3",
                "--threads",
                threads,
            ],
        );
        assert_eq!(report.plots, 200);
        assert!(report.table.contains("multitask"), "{}", report.table);
        read(&out.path().join("traits.csv"))
    };
    let text = run("1");
    assert_eq!(text, run("2"), "same seed, different threads");
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("field,model,planning,trait,distance,sims,mae_mean,mae_se,baseline,diff_mean,diff_se")
    );
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    // (2 models x joint + 1 model x 3 only_) x 3 traits ... only_t reads trait t alone.
    let at_end: Vec<&Vec<&str>> = rows.iter().filter(|r| r[4] == "20").collect();
    assert_eq!(at_end.len(), 2 * 3 + 3, "{text}");
    assert_eq!(rows.len(), at_end.len() * 3, "distances 0, 10, 20");
    let mut keys: Vec<(&str, &str, &str)> = at_end.iter().map(|r| (r[1], r[2], r[3])).collect();
    keys.sort_unstable();
    keys.dedup();
    assert_eq!(
        keys.len(),
        at_end.len(),
        "one row per (model, planning, trait)"
    );
    for r in &rows {
        assert_eq!(r.len(), 11, "{r:?}");
        assert_eq!(r[0], "three_traits");
        assert_eq!(r[5], "2");
        for v in &r[6..8] {
            let v: f64 = v.parse().expect("a number");
            assert!(v.is_finite() && v >= 0.0, "{r:?}");
        }
        match (r[1], r[2]) {
            ("independent", "joint") => assert_eq!(&r[8..], ["", "", ""], "{r:?}"),
            ("multitask", "joint") => assert_eq!(r[8], "independent/joint"),
            (model, planning) => {
                assert!(planning.starts_with("only_trait_"), "{r:?}");
                assert_eq!(r[8], format!("{model}/joint"));
                assert_eq!(planning, format!("only_{}", r[3]), "{r:?}");
            }
        }
        if !r[9].is_empty() {
            let d: f64 = r[9].parse().expect("diff");
            let se: f64 = r[10].parse().expect("se");
            assert!(d.is_finite() && se.is_finite() && se >= 0.0, "{r:?}");
        }
    }
    // At distance 0 the only_ runs are the joint run's start: a paired difference of 0.
    for r in rows.iter().filter(|r| r[4] == "0" && r[2] != "joint") {
        assert_eq!(r[9], "0.000000", "{r:?}");
    }
}

/// `--targets` on the sorghum table with the multi-task model: MAE per trait against distance.
#[test]
fn sorghum_targets_with_the_multitask_model() {
    let (out, report) = simulate(
        None,
        &[
            "--targets",
            "plant_height,plant_width,plant_count",
            "--model",
            "multitask",
            "--sims",
            "1",
            "--distance",
            "20",
            "--fit-fraction",
            "0.2",
            "--fit-restarts",
            "1",
        ],
    );
    assert_eq!(report.plots, 347);
    let text = read(&out.path().join("traits.csv"));
    let rows: Vec<&str> = text.lines().skip(1).collect();
    assert_eq!(rows.len(), 3 * 3, "three traits x distances 0, 10, 20");
    for r in &rows {
        assert!(r.starts_with("sorghum_2018,multitask,joint,"), "{r}");
    }
    assert!(rows[2].starts_with("sorghum_2018,multitask,joint,plant_height,20,1,"));
    assert!(
        rows.iter().any(|r| r.contains(",plant_width,"))
            && rows.iter().any(|r| r.contains(",plant_count,"))
    );
    let e = run_simulate(&args(
        None,
        out.path(),
        &["--targets", "plant_height", "--experiment", "robots"],
    ))
    .expect_err("--targets with robots");
    assert!(e.to_string().contains("--experiment traits"), "{e}");
}

/// `demo-field --traits 3`: one CSV column per trait and the body's `traits`.
#[test]
fn demo_field_of_three_traits_lists_them() {
    let out = tempfile::tempdir().expect("temp dir");
    let dir = out.path().display().to_string();
    let a = DemoFieldArgs::try_parse_from([
        "demo-field",
        "--out",
        &dir,
        "--traits",
        "3",
        "--correlation",
        "0.8",
    ])
    .expect("arguments parse");
    run_demo_field(&a).expect("demo field");
    let csv = read(&out.path().join("demo_field.csv"));
    assert!(csv.starts_with("row,range,vegetation_index,leaf_fill,trait_1,trait_2,trait_3\n"));
    assert_eq!(csv.lines().count(), 201);
    let body: serde_json::Value =
        serde_json::from_str(&read(&out.path().join("demo_field.json"))).expect("json");
    let names: Vec<&str> = body["traits"]
        .as_array()
        .expect("traits")
        .iter()
        .filter_map(|t| t["name"].as_str())
        .collect();
    assert_eq!(names, ["trait_1", "trait_2", "trait_3"]);
    assert_eq!(body["gp"]["model"], "multitask");
    assert_eq!(body["gp"]["rank"], 1);
    assert_eq!(
        body["gp"]["coregionalization"].as_array().map(Vec::len),
        Some(3)
    );
}

/// The Vecchia GP on the sorghum-sized demo field: its prediction sets cover every reading
/// there, so every session answers as the exact one (the same plans; MAE equal up to the
/// rounding of another factorisation: the summary's six digits are identical).
#[test]
fn the_vecchia_sessions_reproduce_the_exact_ones_where_their_sets_cover_every_reading() {
    let run = |approximation: &str| {
        let (out, _) = simulate_demo(&[
            "--experiment",
            "strategies",
            "--sims",
            "2",
            "--distance",
            "30",
            "--approximation",
            approximation,
        ]);
        ["curves.csv", "summary.csv"].map(|f| read(&out.path().join(f)))
    };
    let ([curves, summary], [exact_curves, exact_summary]) = (run("vecchia"), run("exact"));
    assert_eq!(summary, exact_summary);
    assert_eq!(curves.lines().count(), exact_curves.lines().count());
    for (a, e) in curves.lines().zip(exact_curves.lines()) {
        let (a, e): (Vec<&str>, Vec<&str>) = (a.split(',').collect(), e.split(',').collect());
        // experiment, setting, sim, distance, mae, samples: all equal but the MAE's last digits.
        assert_eq!((&a[..4], a[5]), (&e[..4], e[5]));
        if let (Ok(x), Ok(y)) = (a[4].parse::<f64>(), e[4].parse::<f64>()) {
            assert!((x - y).abs() < 1e-9, "{x} vs {y}");
        }
    }
}
