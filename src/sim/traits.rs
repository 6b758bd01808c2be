//! Several traits per simulated field (`simulate --targets a,b,c`, `--experiment traits`): the
//! paper's protocol where every plot entry of the robot yields one reading of each measured
//! trait, and the test-set MAE is recorded per trait.
//!
//! Per simulation (seed derived from the run seed and the index, as everywhere): protocol's
//! random test set, a fit of every model compared on one static reading of every trait at a
//! share of the other plots (then fixed, those readings forgotten), static pilot readings of
//! every trait at random non-test plots. Reading noise of trait t is the run's sigma_s / sigma_m
//! times `scale_t` = std(trait t) / std(first target) over the field's plots, so every trait is
//! read with the same noise relative to its own spread whatever its unit (the field's trait
//! specs model it so). Each reading's noise comes from its own stream (simulation seed, plot,
//! trait, how many times the robot entered that plot), so two robots that take the same
//! reading draw the same value.
//!
//! Runs (all from the same start, so all paired):
//! - `joint`: batches planned for every trait (`measures` empty) on the planning model
//!   (`--model`); every reading goes to each compared model's session, so the models see the
//!   same path and the same readings; MAE per (model, trait).
//! - `only_<trait>` (`--experiment traits`): batches planned for that trait alone
//!   (`measures = [t]`), the robot reading only it, on the planning model; MAE of that trait.
//!
//! Output `traits.csv`: per (model, planning, trait, recorded distance) the mean MAE and its
//! standard error, and the paired difference to the row's baseline (a multi-task row: the
//! independent model on the same run; an `only_` row: the joint run of its model) with its
//! standard error. Owns no modelling: fusion, GP and planning are the engine's.

use std::fmt::Write as _;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::SimError;
use super::acquisition::mean_se;
use super::data::GroundTruth;
use super::output::{CurvePoint, fixed6, mae_at, push_csv_line};
use super::protocol::{
    Mission, ProtocolOptions, Setting, SimField, Split, draw, fit_options, request_template,
    test_mae_of, walk,
};
use super::runner::{derive_seed, labelled_seed, progress_bar, run_indexed};
use crate::fusion::{MeasurementKind, NoiseModel, Reading};
use crate::plan::{PathObservation, Plan, PlanRequest, Strategy};
use crate::session::{FieldSession, GpConfig, GpModelKind, SessionError, TraitSpec};
use crate::work::WorkBudget;

/// The experiment's name.
pub const NAME: &str = "traits";

/// The sorghum table's traits `--experiment traits` runs when `--targets` is not given.
pub const DEFAULT_TARGETS: [&str; 3] = ["plant_height", "plant_width", "plant_count"];

/// The planning of the run every model is compared on.
pub const JOINT: &str = "joint";

/// The ground truth of several traits on one field.
#[derive(Clone, Debug)]
pub struct TraitsField {
    /// The field (laid out from the first target's table; every target has the same plots).
    pub field: SimField,
    /// The targets (trait names), in order.
    pub names: Vec<String>,
    /// True values, `[trait][plot]`.
    pub truth: Vec<Vec<f64>>,
    /// Noise scale of each trait: its std over the plots / the first target's (1 for the first).
    pub scale: Vec<f64>,
}

/// Population std of a series (0 when empty).
fn spread(values: &[f64]) -> f64 {
    super::output::mean_std(values).1
}

impl TraitsField {
    /// The field of the first truth, each truth's values (every truth must lie on the same plots,
    /// in the same order: one table read once per target).
    pub fn new(truths: Vec<GroundTruth>) -> Result<Self, SimError> {
        let Some(first) = truths.first() else {
            return Err(SimError::Invalid("at least one target is required".into()));
        };
        let ids: Vec<&str> = first.plots.iter().map(|p| p.id.as_str()).collect();
        for t in &truths[1..] {
            if !t
                .plots
                .iter()
                .map(|p| p.id.as_str())
                .eq(ids.iter().copied())
            {
                return Err(SimError::Invalid(format!(
                    "targets {} and {} do not lie on the same plots",
                    first.target, t.target
                )));
            }
        }
        let names: Vec<String> = truths.iter().map(|t| t.target.clone()).collect();
        for (i, name) in names.iter().enumerate() {
            if names[..i].contains(name) {
                return Err(SimError::Invalid(format!("target {name} is given twice")));
            }
        }
        let truth: Vec<Vec<f64>> = truths.iter().map(GroundTruth::truth).collect();
        let base = spread(&truth[0]);
        let scale = truth
            .iter()
            .map(|v| {
                let s = spread(v) / base;
                if s.is_finite() && s > 0.0 { s } else { 1.0 }
            })
            .collect();
        let field = SimField::new(
            truths
                .into_iter()
                .next()
                .ok_or_else(|| SimError::Invalid("at least one target is required".into()))?,
        )?;
        Ok(Self {
            field,
            names,
            truth,
            scale,
        })
    }

    /// Number of traits.
    pub fn trait_count(&self) -> usize {
        self.names.len()
    }

    /// The noise model of trait `t`: sigma_s and sigma_m times its scale.
    fn noise(&self, t: usize, static_std: f64, mobile_std: f64) -> NoiseModel {
        NoiseModel {
            static_std: static_std * self.scale[t],
            mobile_std: mobile_std * self.scale[t],
        }
    }
}

/// A field's trait list: the names, each with its noise model.
pub fn trait_specs(names: &[String], noise: &[NoiseModel]) -> Vec<TraitSpec> {
    names
        .iter()
        .zip(noise)
        .map(|(name, &noise)| TraitSpec {
            name: name.clone(),
            unit: None,
            noise: Some(noise),
        })
        .collect()
}

/// The multi-task configuration a field is created with before its fit: the identity B, one
/// nugget per trait (so the fit learns one per trait: traits of different units need their
/// own), each trait's mean its data's. Only its nuggets' count and the means reach the fit.
pub fn multitask_start(traits: usize, features: usize) -> GpConfig {
    GpConfig {
        outputscale: 1.0,
        lengthscales: vec![1.0; features],
        model: GpModelKind::Multitask,
        nuggets: vec![0.0; traits],
        ..GpConfig::default()
    }
}

/// Options of a run of several traits.
#[derive(Clone, Debug, PartialEq)]
pub struct TraitsOptions {
    /// The per-simulation protocol (MaxEnt batches; sigma_s of static readings before scaling).
    pub protocol: ProtocolOptions,
    /// sigma_m of mobile readings before scaling.
    pub mobile_std: f64,
    /// The model that plans (and, without `compare`, the only one run).
    pub model: GpModelKind,
    /// Rank of the multi-task model's W.
    pub rank: usize,
    /// `--experiment traits`: both models on the joint run, and the runs planned per trait.
    pub compare: bool,
}

impl TraitsOptions {
    /// The models whose sessions the joint run feeds, the planning model first.
    fn models(&self) -> Vec<GpModelKind> {
        let mut models = vec![self.model];
        if self.compare {
            let other = match self.model {
                GpModelKind::Independent => GpModelKind::Multitask,
                GpModelKind::Multitask => GpModelKind::Independent,
            };
            models.push(other);
        }
        models
    }
}

/// One curve of one simulation: the MAE of one trait under one model and planning.
#[derive(Clone, Debug, PartialEq)]
pub struct TraitCurve {
    /// The model predicting.
    pub model: GpModelKind,
    /// [`JOINT`], or `only_<trait>`.
    pub planning: String,
    /// The trait whose MAE it is.
    pub trait_index: usize,
    /// The recorded points (distance 0, record_every, ..., the budget).
    pub points: Vec<CurvePoint>,
}

/// The state every run of one simulation starts from.
struct TraitsStart {
    holdout: Vec<bool>,
    test: Vec<usize>,
    /// The fitted configuration of each of [`TraitsOptions::models`].
    gps: Vec<(GpModelKind, GpConfig)>,
    pilots: Vec<Reading>,
}

/// Model names as the API spells them.
pub fn model_name(model: GpModelKind) -> &'static str {
    match model {
        GpModelKind::Independent => "independent",
        GpModelKind::Multitask => "multitask",
    }
}

/// A named noise stream of one simulation: every reading drawn from it has its own generator,
/// seeded by the simulation's seed, the label, the plot, the trait and the visit.
#[derive(Clone, Copy)]
struct Stream<'a> {
    seed: u64,
    label: &'a str,
}

impl Stream<'_> {
    /// The reading of trait `t` at `plot` on the robot's `visit`-th entry into it.
    fn reading(
        self,
        field: &TraitsField,
        plot: usize,
        t: usize,
        visit: usize,
        kind: MeasurementKind,
        std: f64,
    ) -> Reading {
        let parts = [plot as u64, t as u64, visit as u64];
        let mut rng = ChaCha8Rng::seed_from_u64(labelled_seed(self.seed, self.label, &parts));
        Reading {
            trait_index: t,
            ..draw(field.truth[t][plot], std, &mut rng, plot, kind)
        }
    }
}

/// Static readings of every trait at each of `plots`.
fn static_readings(
    field: &TraitsField,
    opts: &TraitsOptions,
    seed: u64,
    label: &str,
    plots: &[usize],
) -> Vec<Reading> {
    plots
        .iter()
        .flat_map(|&plot| {
            (0..field.trait_count()).map(move |t| {
                let std = opts.protocol.static_std * field.scale[t];
                let stream = Stream { seed, label };
                stream.reading(field, plot, t, 0, MeasurementKind::Static, std)
            })
        })
        .collect()
}

/// A session on `field`: every plot, the holdout set, the traits with their scaled noise.
fn session(
    field: &TraitsField,
    holdout: &[bool],
    opts: &TraitsOptions,
    mobile_std: f64,
    gp: GpConfig,
) -> Result<FieldSession, SimError> {
    let noise: Vec<NoiseModel> = (0..field.trait_count())
        .map(|t| field.noise(t, opts.protocol.static_std, mobile_std))
        .collect();
    let mut config = field
        .field
        .config(holdout, noise[0], Some(gp), opts.protocol.fusion);
    config.traits = trait_specs(&field.names, &noise);
    Ok(FieldSession::new(config)?)
}

impl TraitsStart {
    fn new(field: &TraitsField, opts: &TraitsOptions, seed: u64) -> Result<Self, SimError> {
        let protocol = &opts.protocol;
        let split = Split::new(field.field.plot_count(), protocol, seed)?;
        let fit_readings =
            static_readings(field, opts, seed, "fit-readings", split.fit_plots(protocol));
        let features = field.field.truth.feature_names.len();
        // Fit readings are static: sigma_s for both kinds, as protocol fits.
        let mut fit_session = session(
            field,
            &split.holdout,
            opts,
            protocol.static_std,
            multitask_start(field.trait_count(), features),
        )?;
        fit_session.apply_readings(&fit_readings)?;
        let fit = fit_options(protocol, seed);
        let gps = opts
            .models()
            .into_iter()
            .map(|model| {
                let rank = (model == GpModelKind::Multitask).then_some(opts.rank);
                let (gp, _, _) =
                    fit_session.fit_model(model, rank, &fit, &WorkBudget::unlimited())?;
                Ok((model, gp))
            })
            .collect::<Result<Vec<_>, SimError>>()?;
        let (pilot_plots, _) = split.pilot_plots(protocol, seed);
        Ok(Self {
            pilots: static_readings(field, opts, seed, "pilots", &pilot_plots),
            holdout: split.holdout,
            test: split.test,
            gps,
        })
    }

    fn session(
        &self,
        field: &TraitsField,
        opts: &TraitsOptions,
        model: GpModelKind,
    ) -> Result<FieldSession, SimError> {
        let gp = self
            .gps
            .iter()
            .find(|(m, _)| *m == model)
            .map(|(_, gp)| gp.clone())
            .ok_or_else(|| SimError::Invalid(format!("no fit of {}", model_name(model))))?;
        let mut s = session(field, &self.holdout, opts, opts.mobile_std, gp)?;
        s.apply_readings(&self.pilots)?;
        Ok(s)
    }
}

/// A robot reading `measured` at every plot entry, planned on the first session, its readings
/// going to every session; records the MAE of `measured` in each.
struct TraitsMission<'a> {
    field: &'a TraitsField,
    opts: &'a TraitsOptions,
    seed: u64,
    test: &'a [usize],
    measured: Vec<usize>,
    sessions: Vec<(GpModelKind, FieldSession)>,
    /// Plot entries so far, per plot (the reading streams' visit index).
    visits: Vec<usize>,
    /// `[session][measured trait]`.
    curves: Vec<Vec<Vec<CurvePoint>>>,
}

impl TraitsMission<'_> {
    fn planner(&self) -> &FieldSession {
        &self.sessions[0].1
    }
}

impl Mission for TraitsMission<'_> {
    fn eligible(&self) -> usize {
        self.planner().eligible_static_plots()
    }

    fn plan(&mut self, request: &PlanRequest) -> Result<Plan, SessionError> {
        self.planner().plan(request, &WorkBudget::unlimited())
    }

    fn observe(&mut self, obs: &PathObservation, pending: &mut Vec<Reading>) {
        let visit = self.visits[obs.plot];
        self.visits[obs.plot] += 1;
        for &t in &self.measured {
            let noise = self
                .field
                .noise(t, self.opts.protocol.static_std, self.opts.mobile_std);
            let std = match obs.kind {
                MeasurementKind::Static => noise.static_std,
                MeasurementKind::Mobile => noise.mobile_std,
            };
            let stream = Stream {
                seed: self.seed,
                label: "walk",
            };
            pending.push(stream.reading(self.field, obs.plot, t, visit, obs.kind, std));
        }
    }

    fn apply(&mut self, readings: &[Reading]) -> Result<(), SimError> {
        for (_, s) in &mut self.sessions {
            s.apply_readings(readings)?;
        }
        Ok(())
    }

    fn record(&mut self, distance: usize) -> Result<(), SimError> {
        for ((_, s), curves) in self.sessions.iter().zip(&mut self.curves) {
            for (&t, curve) in self.measured.iter().zip(curves.iter_mut()) {
                curve.push(CurvePoint {
                    distance,
                    mae: test_mae_of(s, self.test, &self.field.truth[t], t)?,
                    samples: s.readings().len(),
                });
            }
        }
        Ok(())
    }
}

/// The MaxEnt request every run plans with, scoring the joint readings of `measures` (empty:
/// every trait).
fn template(opts: &TraitsOptions, measures: Vec<usize>) -> PlanRequest {
    let setting = Setting {
        strategy: Strategy::MaxEntropy,
        mobile_std: opts.mobile_std,
        slack: 0,
        acquisition: None,
    };
    PlanRequest {
        measures,
        ..request_template(&setting, &opts.protocol)
    }
}

/// Walks one run: `models`' sessions (the first plans) reading `measured`.
fn run_one(
    field: &TraitsField,
    opts: &TraitsOptions,
    start: &TraitsStart,
    seed: u64,
    planning: &str,
    measured: Vec<usize>,
    models: &[GpModelKind],
) -> Result<Vec<TraitCurve>, SimError> {
    let sessions = models
        .iter()
        .map(|&m| Ok((m, start.session(field, opts, m)?)))
        .collect::<Result<Vec<_>, SimError>>()?;
    // The joint run plans for every trait (`measures` empty), the others for what they read.
    let measures = if planning == JOINT {
        Vec::new()
    } else {
        measured.clone()
    };
    let mut mission = TraitsMission {
        field,
        opts,
        seed,
        test: &start.test,
        curves: vec![vec![Vec::new(); measured.len()]; sessions.len()],
        measured,
        sessions,
        visits: vec![0; field.field.plot_count()],
    };
    walk(
        &field.field,
        &opts.protocol,
        &template(opts, measures),
        seed,
        &format!("{NAME}/{planning}"),
        &mut mission,
    )?;
    let measured = mission.measured;
    Ok(mission
        .sessions
        .iter()
        .zip(mission.curves)
        .flat_map(|((model, _), curves)| {
            measured
                .iter()
                .zip(curves)
                .map(|(&t, points)| TraitCurve {
                    model: *model,
                    planning: planning.to_string(),
                    trait_index: t,
                    points,
                })
                .collect::<Vec<_>>()
        })
        .collect())
}

/// One simulation: the start, the joint run and (`compare`) the runs planned per trait.
pub fn simulate(
    field: &TraitsField,
    opts: &TraitsOptions,
    seed: u64,
) -> Result<Vec<TraitCurve>, SimError> {
    let start = TraitsStart::new(field, opts, seed)?;
    let all: Vec<usize> = (0..field.trait_count()).collect();
    let mut curves = run_one(field, opts, &start, seed, JOINT, all, &opts.models())?;
    if opts.compare && field.trait_count() > 1 {
        for t in 0..field.trait_count() {
            let planning = format!("only_{}", field.names[t]);
            curves.extend(run_one(
                field,
                opts,
                &start,
                seed,
                &planning,
                vec![t],
                &[opts.model],
            )?);
        }
    }
    Ok(curves)
}

/// Runs `sims` simulations on `threads` threads; simulation i uses seed derive(seed, i).
pub fn run(
    field: &TraitsField,
    opts: &TraitsOptions,
    sims: usize,
    seed: u64,
    threads: usize,
    progress: bool,
) -> Result<Vec<Vec<TraitCurve>>, SimError> {
    let bar = if progress {
        progress_bar(sims as u64, "simulating traits")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let out = run_indexed(sims, threads, &bar, |i| {
        simulate(field, opts, derive_seed(seed, &[i as u64]))
    })?;
    bar.finish_and_clear();
    Ok(out)
}

/// One row of `traits.csv`: a (model, planning, trait) at one distance over the simulations.
#[derive(Clone, Debug, PartialEq)]
pub struct TraitRow {
    /// The model predicting.
    pub model: GpModelKind,
    /// [`JOINT`] or `only_<trait>`.
    pub planning: String,
    /// The trait's name.
    pub trait_name: String,
    /// Cells travelled.
    pub distance: usize,
    /// Simulations with a value at this distance.
    pub sims: usize,
    /// Mean MAE.
    pub mae_mean: f64,
    /// Its standard error.
    pub mae_se: f64,
    /// The baseline (`model/planning`) and the paired mean difference (this - baseline) with
    /// its standard error; None for a row without one.
    pub paired: Option<(String, f64, f64)>,
}

/// The baseline of a (model, planning): the joint run of the model for an `only_` run, the
/// independent model of the joint run for the multi-task one.
fn baseline(model: GpModelKind, planning: &str) -> Option<(GpModelKind, &'static str)> {
    if planning != JOINT {
        Some((model, JOINT))
    } else if model == GpModelKind::Multitask {
        Some((GpModelKind::Independent, JOINT))
    } else {
        None
    }
}

/// The rows of every (model, planning, trait) at every recorded distance, first-simulation order.
pub fn rows(field: &TraitsField, sims: &[Vec<TraitCurve>]) -> Vec<TraitRow> {
    let Some(first) = sims.first() else {
        return Vec::new();
    };
    let find = |sim: &[TraitCurve], model: GpModelKind, planning: &str, t: usize| {
        sim.iter()
            .position(|c| c.model == model && c.planning == planning && c.trait_index == t)
    };
    let mut out = Vec::new();
    for (k, curve) in first.iter().enumerate() {
        let base = baseline(curve.model, &curve.planning)
            .and_then(|(m, p)| Some((m, p, find(first, m, p, curve.trait_index)?)));
        for point in &curve.points {
            let d = point.distance;
            let maes: Vec<f64> = sims
                .iter()
                .filter_map(|s| mae_at(&s.get(k)?.points, d))
                .collect();
            let (mae_mean, mae_se) = mean_se(&maes);
            let paired = base.map(|(m, p, b)| {
                let diffs: Vec<f64> = sims
                    .iter()
                    .filter_map(|s| {
                        Some(mae_at(&s.get(k)?.points, d)? - mae_at(&s.get(b)?.points, d)?)
                    })
                    .collect();
                let (mean, se) = mean_se(&diffs);
                (format!("{}/{p}", model_name(m)), mean, se)
            });
            out.push(TraitRow {
                model: curve.model,
                planning: curve.planning.clone(),
                trait_name: field.names[curve.trait_index].clone(),
                distance: d,
                sims: maes.len(),
                mae_mean,
                mae_se,
                paired,
            });
        }
    }
    out
}

/// `traits.csv`: field,model,planning,trait,distance,sims,mae_mean,mae_se,baseline,diff_mean,
/// diff_se (the last three empty without a baseline).
pub fn csv(source: &str, rows: &[TraitRow]) -> String {
    let mut out = String::from(
        "field,model,planning,trait,distance,sims,mae_mean,mae_se,baseline,diff_mean,diff_se\n",
    );
    for r in rows {
        let (base, diff, se) = match &r.paired {
            Some((b, d, s)) => (b.clone(), fixed6(*d), fixed6(*s)),
            None => Default::default(),
        };
        push_csv_line(
            &mut out,
            &[
                &source,
                &model_name(r.model),
                &r.planning,
                &r.trait_name,
                &r.distance,
                &r.sims,
                &fixed6(r.mae_mean),
                &fixed6(r.mae_se),
                &base,
                &diff,
                &se,
            ],
        );
    }
    out
}

/// The printed table: every row at `distance`, with the paired difference in standard errors.
pub fn table(rows: &[TraitRow], distance: usize) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<12} {:<22} {:<14} {:>5} {:>16} {:>20} {:>24} {:>7}",
        "model", "planning", "trait", "sims", "MAE (se)", "baseline", "paired diff (se)", "diff/se"
    );
    for r in rows.iter().filter(|r| r.distance == distance) {
        let (base, diff, ratio) = match &r.paired {
            Some((b, d, s)) => (
                b.clone(),
                format!("{d:+.4} ({s:.4})"),
                if *s > 0.0 {
                    format!("{:+.1}", d / s)
                } else {
                    "-".into()
                },
            ),
            None => ("-".into(), String::new(), String::new()),
        };
        let _ = writeln!(
            out,
            "{:<12} {:<22} {:<14} {:>5} {:>16} {:>20} {:>24} {:>7}",
            model_name(r.model),
            r.planning,
            r.trait_name,
            r.sims,
            format!("{:.4} ({:.4})", r.mae_mean, r.mae_se),
            base,
            diff,
            ratio
        );
    }
    out
}
