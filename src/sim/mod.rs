//! The simulator: reproduces the paper's experiments by driving the same engine the server runs
//! (`session::FieldSession` -> `fusion`, `gp`, `plan`) against a ground-truth field, and generates
//! the project's demo field.
//!
//! Owns the `simulate` and `demo-field` commands (clap arguments and orchestration); it does no
//! modelling of its own. Every simulation's randomness comes from a seed derived from the run seed
//! and the simulation index, so results do not depend on `--threads`.

pub mod acquisition;
pub mod data;
pub mod demo;
pub mod experiments;
pub mod output;
pub mod protocol;
pub mod robots;
pub mod robots_output;
pub mod runner;
pub mod svg;
pub mod traits;

use crate::work::WorkBudget;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::field::FieldError;
use crate::fusion::{FusionMode, MeasurementKind, NoiseModel, Reading};
use crate::gp::FitOptions;
use crate::plan::{Criterion, Planner, Selection};
use crate::session::{Approximation, FieldSession, GpModelKind, SessionError};
use data::{CsvTable, GroundTruth, LayoutOptions};
use experiments::{ExperimentChoice, RunPlan};
use output::{ExperimentOutput, SummaryRow};
use protocol::{ProtocolOptions, SimField};

/// Everything that can go wrong in a simulation run.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: String,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A CSV line could not be parsed or mapped onto the field.
    #[error("{file}, line {line}: {message}")]
    Csv {
        /// The CSV's name as given (a path, or the embedded table's name).
        file: String,
        /// The 1-based line number (1 is the header; 0 when unknown).
        line: usize,
        /// What is wrong on that line.
        message: String,
    },
    /// A column the options name is not in the CSV header.
    #[error("column `{column}` not in the CSV (it has: {available})")]
    MissingColumn {
        /// The column asked for.
        column: String,
        /// The header's column names, comma-separated.
        available: String,
    },
    /// The ground truth's layout or plots were rejected by `field`.
    #[error("field layout: {0}")]
    Field(#[from] FieldError),
    /// The engine refused the session's configuration or a request of the protocol.
    #[error("session: {0}")]
    Session(#[from] SessionError),
    /// An invalid option or input, or a run that could not finish; the message says which.
    #[error("{0}")]
    Invalid(String),
    /// The layout the CSV was laid out as cannot be driven (or planning failed on it): the
    /// message names the assumed layout and the flags that set it.
    #[error("field layout: {0}")]
    Layout(String),
}

/// The flags that set the simulator's layout, for error messages.
pub const LAYOUT_FLAGS: &str = "set the layout with --alley-every N (an alley before range 1 and \
after every N ranges; default 7, the sorghum field's), --alleys-after 0,A,B,... (explicit alleys), \
--max-range N (keep ranges 1..=N; default 35), --first-row and --row-step (plot column = \
(row - first_row) / row_step; default 2 and 2); data/demo_field.csv needs --alley-every 5";

/// The sorghum table (`data/sorghum_2018.csv`, MIT-licensed by the paper's authors; see
/// `data/README.md`), embedded so the default `--data` works from any working directory.
pub const SORGHUM_CSV: &str = include_str!("../../data/sorghum_2018.csv");

/// The name the embedded sorghum table goes by in messages and outputs.
pub const SORGHUM_NAME: &str = "data/sorghum_2018.csv";

/// Parses a snake_case enum value the way the HTTP API spells it (through serde).
fn serde_enum<T: serde::de::DeserializeOwned>(s: &str) -> Result<T, String> {
    serde_json::from_value(serde_json::Value::String(s.to_string()))
        .map_err(|e| format!("`{s}`: {e}"))
}

/// `phenoplan simulate`: the paper's experiments on a ground-truth CSV.
#[derive(Clone, Debug, clap::Parser)]
#[command(name = "simulate")]
pub struct SimulateArgs {
    /// Ground-truth CSV with row, range, the features and the target
    /// [default: the sorghum table data/sorghum_2018.csv, embedded in the binary]
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Target column (what the GP predicts)
    #[arg(long, default_value = "plant_height")]
    pub target: String,
    /// Target columns of a run of several traits, comma-separated: every plot entry reads each
    /// (with --experiment strategies, the default: MaxEnt with --model; --experiment traits
    /// defaults to plant_height,plant_width,plant_count)
    #[arg(long, value_delimiter = ',')]
    pub targets: Vec<String>,
    /// Model of a run of several traits: independent | multitask (--experiment traits: the
    /// model that plans; both are compared)
    #[arg(long, default_value = "independent", value_parser = serde_enum::<GpModelKind>)]
    pub model: GpModelKind,
    /// Rank of the multi-task model's W (B = W W^T + diag(kappa)), 1 to the number of targets
    #[arg(long, default_value_t = 1)]
    pub rank: usize,
    /// GP input columns, comma-separated
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "row,range,leaf_fill,vegetation_index"
    )]
    pub features: Vec<String>,
    /// Keep ranges 1..=max-range (capped at the largest range in the file)
    #[arg(long, default_value_t = 35)]
    pub max_range: usize,
    /// An alley row after every N ranges
    #[arg(long, default_value_t = 7)]
    pub alley_every: usize,
    /// Alleys after these range counts instead (0 = before range 1), comma-separated
    #[arg(long, value_delimiter = ',')]
    pub alleys_after: Option<Vec<usize>>,
    /// The CSV row number of plot column 0
    #[arg(long, default_value_t = 2, allow_negative_numbers = true)]
    pub first_row: i64,
    /// CSV row numbers per plot column
    #[arg(long, default_value_t = 2)]
    pub row_step: i64,
    /// Which experiment to run
    #[arg(long, value_enum, default_value_t = ExperimentChoice::Strategies)]
    pub experiment: ExperimentChoice,
    /// Simulations per setting [default: 20; acquisition 200; robots 100]
    #[arg(long)]
    pub sims: Option<usize>,
    /// Distance budget per simulation (cells; `robots`: simulated time steps)
    #[arg(long, default_value_t = 250)]
    pub distance: usize,
    /// sigma_s of static readings
    #[arg(long, default_value_t = 0.5)]
    pub static_std: f64,
    /// sigma_m of mobile readings (strategies and slack experiments; noise-ratio uses k*sigma_s)
    #[arg(long, default_value_t = 2.5)]
    pub mobile_std: f64,
    /// Run seed (simulation i uses a seed derived from it and i)
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fusion of repeated readings: precision | paper
    #[arg(long, default_value = "precision", value_parser = serde_enum::<FusionMode>)]
    pub fusion: FusionMode,
    /// Path score: entropy | mutual_information
    #[arg(long, default_value = "entropy", value_parser = serde_enum::<Criterion>)]
    pub criterion: Criterion,
    /// Static selection: max_variance | mutual_information | variance_reduction (the
    /// acquisition experiment runs every one)
    #[arg(long, default_value = "max_variance", value_parser = serde_enum::<Selection>)]
    pub selection: Selection,
    /// Planner: exact | enumerate | segmented | auto
    #[arg(long, default_value = "auto", value_parser = serde_enum::<Planner>)]
    pub planner: Planner,
    /// The GP of the simulated sessions: auto | exact | vecchia (hyperparameters from the exact
    /// fit either way)
    #[arg(long, default_value = "auto", value_parser = serde_enum::<Approximation>)]
    pub approximation: Approximation,
    /// Worker threads [default: available cores]
    #[arg(long)]
    pub threads: Option<usize>,
    /// Output directory (curves.csv, summary.csv, curves.svg; `robots`: robots.csv,
    /// robots_summary.csv, robots.svg)
    #[arg(long, default_value = "sim-out")]
    pub out: PathBuf,
    /// Static plots per batch
    #[arg(long, default_value_t = 4)]
    pub p: usize,
    /// Test (holdout) plots per simulation
    #[arg(long, default_value_t = 40)]
    pub test_plots: usize,
    /// Static pilot readings before the first batch
    #[arg(long, default_value_t = 5)]
    pub pilots: usize,
    /// Share of the non-test plots used to fit the hyperparameters
    #[arg(long, default_value_t = 0.75)]
    pub fit_fraction: f64,
    /// Restarts of the hyperparameter fit
    #[arg(long, default_value_t = 3)]
    pub fit_restarts: usize,
    /// Record the MAE every N cells of travel (`robots`: every N time steps and N cells of
    /// the robots' total distance)
    #[arg(long, default_value_t = 10)]
    pub record_every: usize,
    /// Candidate paths per plan before the planner answers with the best so far
    #[arg(long, default_value_t = 1_000_000)]
    pub max_candidates: u64,
    /// Time limit per plan in ms (a plan cut by time is not reproducible; keep it generous)
    #[arg(long, default_value_t = 60_000)]
    pub time_limit_ms: u64,
    /// Do not draw the progress bar
    #[arg(long)]
    pub no_progress: bool,
    /// Robot counts of `--experiment robots`, comma-separated
    #[arg(long, value_delimiter = ',', default_value = "1,2,3,4")]
    pub robots: Vec<usize>,
    /// Planning of `--experiment robots`: team (coordinated), none (each as if alone) or both
    #[arg(long, value_enum, default_value_t = robots::CoordinationChoice::Both)]
    pub coordination: robots::CoordinationChoice,
    /// Static plots of a coordinated robot in `--experiment robots`: nearest (the plots nearer
    /// to it than to where each other robot stops next, as the server plans by default) or
    /// field (anywhere)
    #[arg(long, value_enum, default_value_t = robots::TerritoryChoice::Nearest)]
    pub territory: robots::TerritoryChoice,
}

impl SimulateArgs {
    fn validate(&self) -> Result<(), SimError> {
        let bad = |m: &str| Err(SimError::Invalid(m.to_string()));
        if self.sims == Some(0) {
            return bad("--sims must be at least 1");
        }
        if self.distance == 0 {
            return bad("--distance must be at least 1");
        }
        if !(self.static_std.is_finite() && self.static_std > 0.0) {
            return bad("--static-std must be a positive number");
        }
        if !(self.mobile_std.is_finite() && self.mobile_std > 0.0) {
            return bad("--mobile-std must be a positive number");
        }
        if !(self.fit_fraction > 0.0 && self.fit_fraction <= 1.0) {
            return bad("--fit-fraction must be in (0, 1]");
        }
        if self.p == 0 || self.record_every == 0 || self.alley_every == 0 {
            return bad("--p, --record-every and --alley-every must be at least 1");
        }
        Ok(())
    }

    /// The ground truth: the `--data` file, else the embedded sorghum table, laid out as the
    /// layout flags say.
    pub fn ground_truth(&self) -> Result<GroundTruth, SimError> {
        Ok(self
            .ground_truths(std::slice::from_ref(&self.target))?
            .remove(0))
    }

    /// [`SimulateArgs::ground_truth`] of each of `targets` (the table read once).
    pub fn ground_truths(&self, targets: &[String]) -> Result<Vec<GroundTruth>, SimError> {
        let layout = self.layout();
        let (table, source) = match &self.data {
            Some(path) => (CsvTable::read(path)?, path.display().to_string()),
            None => (
                CsvTable::parse(SORGHUM_CSV, SORGHUM_NAME)?,
                SORGHUM_NAME.to_string(),
            ),
        };
        targets
            .iter()
            .map(|target| GroundTruth::from_table(&table, &source, target, &self.features, &layout))
            .collect()
    }

    /// The targets of a run of several traits: `--targets`, else (`--experiment traits`) the
    /// sorghum table's three.
    fn trait_targets(&self) -> Vec<String> {
        if self.targets.is_empty() {
            traits::DEFAULT_TARGETS.map(String::from).to_vec()
        } else {
            self.targets.clone()
        }
    }

    fn layout(&self) -> LayoutOptions {
        LayoutOptions {
            max_range: Some(self.max_range),
            alley_every: Some(self.alley_every),
            alleys_after: self.alleys_after.clone(),
            first_row: self.first_row,
            row_step: self.row_step,
        }
    }

    fn protocol(&self) -> ProtocolOptions {
        ProtocolOptions {
            static_std: self.static_std,
            test_plots: self.test_plots,
            fit_fraction: self.fit_fraction,
            fit_restarts: self.fit_restarts,
            pilots: self.pilots,
            p: self.p,
            distance: self.distance,
            record_every: self.record_every,
            fusion: self.fusion,
            criterion: self.criterion,
            selection: self.selection,
            planner: self.planner,
            max_candidates: self.max_candidates,
            time_limit: Duration::from_millis(self.time_limit_ms),
            approximation: self.approximation,
            ..ProtocolOptions::default()
        }
    }
}

/// What a `simulate` run produced.
#[derive(Clone, Debug)]
pub struct SimulateReport {
    /// Every experiment's curves, in run order (also written to curves.csv).
    pub experiments: Vec<ExperimentOutput>,
    /// One row per experiment setting (also written to summary.csv).
    pub summary: Vec<SummaryRow>,
    /// The summary as the aligned text table the command prints.
    pub table: String,
    /// Wall-clock time of the experiments (loading and writing excluded).
    pub elapsed: Duration,
    /// Number of plots of the ground-truth field.
    pub plots: usize,
    /// The files written into `--out`, by name.
    pub files: Vec<String>,
}

fn write_file(path: &Path, contents: &str) -> Result<(), SimError> {
    std::fs::write(path, contents).map_err(|source| SimError::Io {
        path: path.display().to_string(),
        source,
    })
}

fn create_dir(path: &Path) -> Result<(), SimError> {
    std::fs::create_dir_all(path).map_err(|source| SimError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Runs `simulate`: loads the ground truth, runs the experiments, writes curves.csv,
/// summary.csv and curves.svg into `--out`, and returns the printed table with the results.
pub fn run_simulate(args: &SimulateArgs) -> Result<SimulateReport, SimError> {
    args.validate()?;
    let threads = args.threads.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    });
    if args.experiment == ExperimentChoice::Traits || !args.targets.is_empty() {
        return run_traits(args, threads);
    }
    let truth = args.ground_truth()?;
    truth.check_layout()?;
    let layout = truth.layout_description();
    let field = SimField::new(truth)?;
    if args.experiment == ExperimentChoice::Robots {
        return run_robots(args, &field, threads);
    }
    let plan = RunPlan {
        experiments: args.experiment.experiments(),
        sims: args.sims.unwrap_or_else(|| args.experiment.default_sims()),
        seed: args.seed,
        threads,
        mobile_std: args.mobile_std,
        protocol: args.protocol(),
        progress: !args.no_progress,
    };
    let started = Instant::now();
    // A planning failure on a ground-truth field is almost always a layout that is not the
    // field's: say which layout was assumed and which flags change it.
    let experiments = experiments::run(&field, &plan).map_err(|e| match e {
        SimError::Session(_) => {
            SimError::Layout(format!("{e}\n  layout assumed: {layout}\n  {LAYOUT_FLAGS}"))
        }
        other => other,
    })?;
    let elapsed = started.elapsed();
    let summary: Vec<SummaryRow> = experiments.iter().flat_map(output::summarize).collect();
    create_dir(&args.out)?;
    write_file(
        &args.out.join("curves.csv"),
        &output::curves_csv(&experiments),
    )?;
    write_file(
        &args.out.join("summary.csv"),
        &output::summary_csv(&summary),
    )?;
    write_file(
        &args.out.join("curves.svg"),
        &svg::render(&experiments, &args.target),
    )?;
    let mut table = output::format_table(&summary);
    let mut files: Vec<String> = ["curves.csv", "summary.csv", "curves.svg"]
        .map(String::from)
        .to_vec();
    for exp in &experiments {
        if let Some(curves) = acquisition::paired(exp) {
            files.extend(["acquisition.csv", "acquisition.svg"].map(String::from));
            write_file(
                &args.out.join("acquisition.csv"),
                &acquisition::csv(&curves),
            )?;
            let best = acquisition::figure_experiment(exp, &curves);
            write_file(
                &args.out.join("acquisition.svg"),
                &svg::render(std::slice::from_ref(&best), &args.target),
            )?;
            table.push('\n');
            table.push_str(&acquisition::table(&curves, exp.distance));
        }
    }
    Ok(SimulateReport {
        table,
        experiments,
        summary,
        elapsed,
        plots: field.plot_count(),
        files,
    })
}

/// A run of several traits (`--targets`, `--experiment traits`): writes traits.csv.
fn run_traits(args: &SimulateArgs, threads: usize) -> Result<SimulateReport, SimError> {
    if !matches!(
        args.experiment,
        ExperimentChoice::Traits | ExperimentChoice::Strategies
    ) {
        return Err(SimError::Invalid(
            "--targets runs several traits: with --experiment traits, or strategies (the \
             default: MaxEnt with --model)"
                .into(),
        ));
    }
    let targets = args.trait_targets();
    if targets.len() > crate::session::MAX_TRAITS {
        return Err(SimError::Invalid(format!(
            "at most {} targets",
            crate::session::MAX_TRAITS
        )));
    }
    if args.rank == 0 || args.rank > targets.len() {
        return Err(SimError::Invalid(format!(
            "--rank must be 1 to the number of targets ({})",
            targets.len()
        )));
    }
    let truths = args.ground_truths(&targets)?;
    if let Some(first) = truths.first() {
        first.check_layout()?;
    }
    let field = traits::TraitsField::new(truths)?;
    let opts = traits::TraitsOptions {
        protocol: args.protocol(),
        mobile_std: args.mobile_std,
        model: args.model,
        rank: args.rank,
        compare: args.experiment == ExperimentChoice::Traits,
    };
    let started = Instant::now();
    let sims = traits::run(
        &field,
        &opts,
        args.sims.unwrap_or_else(|| args.experiment.default_sims()),
        args.seed,
        threads,
        !args.no_progress,
    )?;
    let elapsed = started.elapsed();
    let rows = traits::rows(&field, &sims);
    let source = args
        .data
        .as_deref()
        .unwrap_or(Path::new(SORGHUM_NAME))
        .file_stem()
        .map_or_else(String::new, |s| s.to_string_lossy().into_owned());
    create_dir(&args.out)?;
    write_file(&args.out.join("traits.csv"), &traits::csv(&source, &rows))?;
    Ok(SimulateReport {
        experiments: Vec::new(),
        summary: Vec::new(),
        table: traits::table(&rows, args.distance),
        elapsed,
        plots: field.field.plot_count(),
        files: vec!["traits.csv".to_string()],
    })
}

/// `--experiment robots`: runs the teams, writes robots.csv, robots_summary.csv and robots.svg.
fn run_robots(
    args: &SimulateArgs,
    field: &SimField,
    threads: usize,
) -> Result<SimulateReport, SimError> {
    let opts = robots::RobotsOptions {
        protocol: args.protocol(),
        mobile_std: args.mobile_std,
        slack: 0,
        robots: args.robots.clone(),
        modes: args.coordination.modes(),
        territory: args.territory,
    };
    let started = Instant::now();
    let runs = robots::run(
        field,
        &opts,
        args.sims.unwrap_or(robots::DEFAULT_SIMS),
        args.seed,
        threads,
        !args.no_progress,
    )?;
    let elapsed = started.elapsed();
    let summary = robots_output::summarize(&runs, args.distance);
    create_dir(&args.out)?;
    write_file(
        &args.out.join("robots.csv"),
        &robots_output::robots_csv(&runs),
    )?;
    write_file(
        &args.out.join("robots_summary.csv"),
        &robots_output::summary_csv(&summary),
    )?;
    write_file(
        &args.out.join("robots.svg"),
        &robots_output::render_svg(&runs, args.distance, &args.target),
    )?;
    Ok(SimulateReport {
        experiments: Vec::new(),
        summary: Vec::new(),
        table: robots_output::format_table(&summary),
        elapsed,
        plots: field.plot_count(),
        files: ["robots.csv", "robots_summary.csv", "robots.svg"]
            .map(String::from)
            .to_vec(),
    })
}

/// `phenoplan demo-field`: writes the demo field CSV and its `POST /v1/fields` body.
#[derive(Clone, Debug, clap::Parser)]
#[command(name = "demo-field")]
pub struct DemoFieldArgs {
    /// Output directory (demo_field.csv, demo_field.json)
    #[arg(long, default_value = "data")]
    pub out: PathBuf,
    /// Generator seed
    #[arg(long, default_value_t = 2019)]
    pub seed: u64,
    /// sigma_s written into the body's noise model (and used for the fit)
    #[arg(long, default_value_t = 0.5)]
    pub static_std: f64,
    /// sigma_m written into the body's noise model
    #[arg(long, default_value_t = 2.5)]
    pub mobile_std: f64,
    /// Number of traits (columns trait_1..trait_N when more than 1; 1: plant_height)
    #[arg(long, default_value_t = 1)]
    pub traits: usize,
    /// Cross-trait correlation of the traits' smooth parts, in [0, 1] (with --traits > 1)
    #[arg(long, default_value_t = 0.8)]
    pub correlation: f64,
}

/// Generates the demo field, fits GP hyperparameters to it (one static reading of every plot and
/// trait at its true value, through the engine's fit: the multi-task model of rank 1, one start,
/// when there are several traits), and writes demo_field.csv and demo_field.json.
pub fn run_demo_field(args: &DemoFieldArgs) -> Result<Vec<PathBuf>, SimError> {
    if !(1..=crate::session::MAX_TRAITS).contains(&args.traits) {
        return Err(SimError::Invalid(format!(
            "--traits must be 1 to {}",
            crate::session::MAX_TRAITS
        )));
    }
    if !(0.0..=1.0).contains(&args.correlation) {
        return Err(SimError::Invalid("--correlation must be in [0, 1]".into()));
    }
    let opts = demo::DemoOptions {
        seed: args.seed,
        traits: args.traits,
        correlation: args.correlation,
        ..demo::DemoOptions::default()
    };
    let plots = demo::generate(&opts);
    let csv = demo::csv(&plots);
    let table = CsvTable::parse(&csv, "demo_field.csv")?;
    let features: Vec<String> = demo::DEMO_FEATURES.iter().map(|s| s.to_string()).collect();
    let names = demo::trait_names(args.traits);
    let truth = GroundTruth::from_table(
        &table,
        "demo_field.csv",
        &names[0],
        &features,
        &LayoutOptions {
            max_range: None,
            alley_every: Some(opts.alley_every),
            ..LayoutOptions::default()
        },
    )?;
    let field = SimField::new(truth)?;
    let noise = NoiseModel {
        static_std: args.static_std,
        mobile_std: args.mobile_std,
    };
    let holdout = vec![false; field.plot_count()];
    let mut config = field.config(&holdout, noise, None, FusionMode::Precision);
    if args.traits > 1 {
        config.traits = traits::trait_specs(&names, &vec![noise; names.len()]);
        config.gp = Some(traits::multitask_start(args.traits, features.len()));
    }
    let mut session = FieldSession::new(config)?;
    let readings: Vec<Reading> = plots
        .iter()
        .enumerate()
        .flat_map(|(i, p)| {
            p.traits.iter().enumerate().map(move |(t, &value)| Reading {
                plot: i,
                kind: MeasurementKind::Static,
                value,
                std: None,
                trait_index: t,
            })
        })
        .collect();
    session.apply_readings(&readings)?;
    let fit_options = FitOptions {
        seed: args.seed,
        ..FitOptions::default()
    };
    let gp = if args.traits > 1 {
        // One start: the multi-task fit over every (plot, trait) is the slow one.
        let one_start = FitOptions {
            restarts: 1,
            ..fit_options
        };
        let (gp, _, _) = session.fit_model(
            GpModelKind::Multitask,
            Some(1),
            &one_start,
            &WorkBudget::unlimited(),
        )?;
        let value =
            serde_json::to_value(&gp).map_err(|e| SimError::Invalid(format!("demo gp: {e}")))?;
        round_numbers(value)
    } else {
        let h = session
            .fit(&fit_options, &WorkBudget::unlimited())?
            .hyperparameters;
        serde_json::json!({
            "outputscale": round_sig(h.outputscale),
            "lengthscales": h.lengthscales.iter().map(|&l| round_sig(l)).collect::<Vec<_>>(),
            "nugget": round_sig(h.nugget),
            "mean": "data",
        })
    };
    let body = demo::field_body(&plots, &opts, args.static_std, args.mobile_std, Some(gp));
    create_dir(&args.out)?;
    let csv_path = args.out.join("demo_field.csv");
    let json_path = args.out.join("demo_field.json");
    write_file(&csv_path, &csv)?;
    let mut text = serde_json::to_string_pretty(&body)
        .map_err(|e| SimError::Invalid(format!("demo body: {e}")))?;
    text.push('\n');
    write_file(&json_path, &text)?;
    Ok(vec![csv_path, json_path])
}

/// Every number of a JSON value to six significant digits ([`round_sig`]).
fn round_numbers(value: serde_json::Value) -> serde_json::Value {
    use serde_json::Value;
    match value {
        // Integers (the rank) stay integers.
        Value::Number(n) if n.is_f64() => n
            .as_f64()
            .and_then(|v| serde_json::Number::from_f64(round_sig(v)))
            .map_or(Value::Number(n), Value::Number),
        Value::Array(items) => Value::Array(items.into_iter().map(round_numbers).collect()),
        Value::Object(map) => Value::Object(
            map.into_iter()
                .map(|(k, v)| (k, round_numbers(v)))
                .collect(),
        ),
        other => other,
    }
}

/// Six significant digits: readable hyperparameters in the committed JSON.
fn round_sig(v: f64) -> f64 {
    if v == 0.0 || !v.is_finite() {
        return v;
    }
    let digits = 6 - 1 - v.abs().log10().floor() as i32;
    let f = 10f64.powi(digits);
    (v * f).round() / f
}
