//! The paper's three experiments as lists of settings, and the run that simulates them.
//!
//! Owns the settings (strategy comparison; noise ratio k; slack xi), the paper's reported numbers,
//! and the orchestration: simulation i of every experiment shares one seed (so one test set, one
//! fit, one set of pilots), identical settings across experiments (e.g. `max_entropy`, `k=5` and
//! `slack=0`) are simulated once and reported under each name, and simulations run in parallel
//! with results independent of the thread count.

use super::SimError;
use super::output::{ExperimentOutput, PaperValue, SettingResults};
use super::protocol::{ProtocolOptions, Setting, SimField, simulate};
use super::runner::{derive_seed, progress_bar, run_indexed};
use crate::plan::Strategy;

/// `--experiment` choices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ExperimentChoice {
    /// The five strategies compared at sigma_s, sigma_m, slack 0
    Strategies,
    /// MaxEnt with sigma_m = k sigma_s, k in {1, 2, 5, 10} (the paper's Table 1)
    NoiseRatio,
    /// MaxEnt with slack xi in {0, 5, 10, 15} (the paper's Table 2)
    Slack,
    /// All three experiments; settings they share are simulated once
    All,
    /// Robot teams in simulated time, coordinated or not (`--robots`, `--coordination`)
    Robots,
    /// Every static selection x path criterion against MaxEnt, paired (200 sims by default)
    Acquisition,
    /// Several traits (`--targets`): independent vs multi-task models on the same readings,
    /// planning per trait vs jointly
    Traits,
}

impl ExperimentChoice {
    /// The paper's experiments this choice runs, in report order (none for `robots`).
    pub fn experiments(self) -> Vec<Experiment> {
        match self {
            Self::Strategies => vec![Experiment::Strategies],
            Self::NoiseRatio => vec![Experiment::NoiseRatio],
            Self::Slack => vec![Experiment::Slack],
            Self::All => vec![
                Experiment::Strategies,
                Experiment::NoiseRatio,
                Experiment::Slack,
            ],
            // Not one of the paper's experiments: `run_simulate` runs it (`sim::robots`).
            Self::Robots => Vec::new(),
            Self::Acquisition => vec![Experiment::Acquisition],
            // Not one of the paper's experiments: `run_simulate` runs it (`sim::traits`).
            Self::Traits => Vec::new(),
        }
    }

    /// Simulations per setting when `--sims` is not given.
    pub fn default_sims(self) -> usize {
        match self {
            Self::Acquisition => super::acquisition::DEFAULT_SIMS,
            Self::Robots => super::robots::DEFAULT_SIMS,
            _ => 20,
        }
    }
}

/// One of the paper's experiments.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Experiment {
    /// All five strategies at sigma_s, sigma_m, xi = 0.
    Strategies,
    /// MaxEnt with sigma_m = k sigma_s, k in {1, 2, 5, 10}, xi = 0.
    NoiseRatio,
    /// MaxEnt at sigma_s, sigma_m with slack xi in {0, 5, 10, 15}.
    Slack,
    /// Every static selection x path criterion at sigma_s, sigma_m, xi = 0 (`acquisition`).
    Acquisition,
}

/// The paper's Table 1 (noise ratio) and Table 2 (slack): MAE at 250 units, 20 simulations,
/// sigma_s = 0.5 (and sigma_m = 2.5 for the slack table). Its strategy comparison is a figure
/// without numbers, so those settings have none.
const PAPER_NOISE_RATIO: [(f64, f64, f64); 4] = [
    (1.0, 4.08, 0.70),
    (2.0, 4.10, 0.77),
    (5.0, 4.09, 0.78),
    (10.0, 4.40, 0.68),
];
const PAPER_SLACK: [(usize, f64, f64); 4] = [
    (0, 4.22, 0.58),
    (5, 4.00, 0.51),
    (10, 4.08, 0.54),
    (15, 4.19, 0.40),
];

/// A setting with the name it is reported under.
#[derive(Clone, Debug, PartialEq)]
struct NamedSetting {
    /// The name the setting is reported under (e.g. `max_entropy`, `k=5`, `slack=0`).
    name: String,
    /// What is simulated.
    setting: Setting,
    /// The paper's MAE for this setting, when the run matches the paper's conditions.
    paper: Option<PaperValue>,
}

impl Experiment {
    /// `strategies`, `noise-ratio`, `slack` (the `experiment` column of the outputs).
    pub fn name(self) -> &'static str {
        match self {
            Self::Strategies => "strategies",
            Self::NoiseRatio => "noise-ratio",
            Self::Slack => "slack",
            Self::Acquisition => super::acquisition::NAME,
        }
    }

    /// The settings, with the paper's numbers attached only when the run matches the paper's
    /// conditions (sigma_s 0.5, 250 units; sigma_m 2.5 for the slack table).
    fn settings(self, opts: &ProtocolOptions, mobile_std: f64) -> Vec<NamedSetting> {
        let paper_conditions = opts.static_std == 0.5 && opts.distance == 250;
        match self {
            Self::Strategies => [
                (Strategy::MaxEntropy, "max_entropy"),
                (Strategy::Shortest, "shortest"),
                (Strategy::EquiSample, "equi_sample"),
                (Strategy::NaiveStatic, "naive_static"),
                (Strategy::NaiveMobile, "naive_mobile"),
            ]
            .into_iter()
            .map(|(strategy, name)| NamedSetting {
                name: name.to_string(),
                setting: Setting {
                    strategy,
                    mobile_std,
                    slack: 0,
                    acquisition: None,
                },
                paper: None,
            })
            .collect(),
            Self::NoiseRatio => PAPER_NOISE_RATIO
                .iter()
                .map(|&(k, mean, std)| NamedSetting {
                    name: format!("k={k}"),
                    setting: Setting {
                        strategy: Strategy::MaxEntropy,
                        mobile_std: k * opts.static_std,
                        slack: 0,
                        acquisition: None,
                    },
                    paper: paper_conditions.then_some(PaperValue { mean, std }),
                })
                .collect(),
            Self::Slack => PAPER_SLACK
                .iter()
                .map(|&(xi, mean, std)| NamedSetting {
                    name: format!("slack={xi}"),
                    setting: Setting {
                        strategy: Strategy::MaxEntropy,
                        mobile_std,
                        slack: xi,
                        acquisition: None,
                    },
                    paper: (paper_conditions && mobile_std == 2.5)
                        .then_some(PaperValue { mean, std }),
                })
                .collect(),
            Self::Acquisition => super::acquisition::settings(mobile_std)
                .into_iter()
                .map(|(name, setting)| NamedSetting {
                    name,
                    setting,
                    paper: None,
                })
                .collect(),
        }
    }
}

/// A whole run: which experiments, how many simulations, the run seed, the threads.
#[derive(Clone, Debug, PartialEq)]
pub struct RunPlan {
    /// The experiments to run, in report order.
    pub experiments: Vec<Experiment>,
    /// Simulations per setting (>= 1).
    pub sims: usize,
    /// Run seed; simulation i's seed is derived from it and i.
    pub seed: u64,
    /// Worker threads (results do not depend on it).
    pub threads: usize,
    /// sigma_m of mobile readings for the strategies and slack experiments (noise-ratio uses
    /// k * sigma_s).
    pub mobile_std: f64,
    /// The per-simulation protocol shared by every setting.
    pub protocol: ProtocolOptions,
    /// Draw a progress bar on stderr (when it is a terminal).
    pub progress: bool,
}

/// Runs every simulation of every experiment; simulation i uses seed derive(run seed, i).
pub fn run(field: &SimField, plan: &RunPlan) -> Result<Vec<ExperimentOutput>, SimError> {
    let named: Vec<(Experiment, Vec<NamedSetting>)> = plan
        .experiments
        .iter()
        .map(|&e| (e, e.settings(&plan.protocol, plan.mobile_std)))
        .collect();
    // Simulate each distinct setting once.
    let mut unique: Vec<Setting> = Vec::new();
    let index: Vec<Vec<usize>> = named
        .iter()
        .map(|(_, settings)| {
            settings
                .iter()
                .map(
                    |ns| match unique.iter().position(|u| u.key() == ns.setting.key()) {
                        Some(i) => i,
                        None => {
                            unique.push(ns.setting.clone());
                            unique.len() - 1
                        }
                    },
                )
                .collect()
        })
        .collect();
    let bar = if plan.progress {
        progress_bar((plan.sims * unique.len()) as u64, "simulating")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let tick = || bar.inc(1);
    // The bar ticks per setting (finer than per simulation).
    let per_sim = run_indexed(
        plan.sims,
        plan.threads,
        &indicatif::ProgressBar::hidden(),
        |i| {
            simulate(
                field,
                &unique,
                &plan.protocol,
                derive_seed(plan.seed, &[i as u64]),
                &tick,
            )
        },
    )?;
    bar.finish_and_clear();
    Ok(named
        .into_iter()
        .zip(index)
        .map(|((experiment, settings), idx)| ExperimentOutput {
            experiment: experiment.name().to_string(),
            distance: plan.protocol.distance,
            settings: settings
                .into_iter()
                .zip(idx)
                .map(|(ns, u)| SettingResults {
                    name: ns.name,
                    paper: ns.paper,
                    curves: per_sim.iter().map(|sim| sim[u].clone()).collect(),
                })
                .collect(),
        })
        .collect())
}
