//! One simulation of the paper's protocol (docs/DESIGN.md 7.2), driving `session::FieldSession`
//! exactly as a robot client would drive the server.
//!
//! Per simulation: a random test set (holdout); hyperparameters fitted on a share of the other
//! plots (one static reading each), then fixed, and those readings forgotten; a few random static
//! pilot readings with no travel; then, for every setting from that same state, batches planned
//! from the robot's current pose, walked cell by cell, the plan's readings taken as the robot
//! enters each plot, until the distance budget is used (the last path is cut at the budget). The
//! test-set MAE of the posterior mean is recorded every `record_every` cells of true travel.
//! Owns no modelling: fusion, GP and planning are the engine's.

use crate::work::WorkBudget;
use std::time::Duration;

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::SimError;
use super::data::GroundTruth;
use super::output::CurvePoint;
use super::runner::labelled_seed;
use crate::field::{Cell, FieldLayout, Heading, LayoutSpec, Pose, RowsRangesSpec};
use crate::fusion::{FusionMode, MeasurementKind, NoiseModel, Reading};
use crate::gp::FitOptions;
use crate::plan::{Criterion, PathObservation, Plan, PlanRequest, Planner, Selection, Strategy};
use crate::session::{Approximation, FieldConfig, FieldSession, GpConfig, PlotSpec, SessionError};

/// What one setting simulates (one curve per simulation).
#[derive(Clone, Debug, PartialEq)]
pub struct Setting {
    /// Strategy planned in every batch.
    pub strategy: Strategy,
    /// sigma_m of the mobile readings (drawn and modelled).
    pub mobile_std: f64,
    /// Slack xi of every plan.
    pub slack: usize,
    /// Static selection and path criterion of every plan, instead of the protocol's (the
    /// acquisition experiment's combinations).
    pub acquisition: Option<(Selection, Criterion)>,
}

impl Setting {
    /// A stable text identity: equal keys simulate the same thing with the same random streams.
    pub fn key(&self) -> String {
        let base = format!(
            "{:?}/sm={}/xi={}",
            self.strategy, self.mobile_std, self.slack
        );
        match self.acquisition {
            None => base,
            Some((selection, criterion)) => format!("{base}/sel={selection:?}/crit={criterion:?}"),
        }
    }

    /// The (selection, criterion) the setting plans with under `opts`.
    pub fn acquisition(&self, opts: &ProtocolOptions) -> (Selection, Criterion) {
        self.acquisition.unwrap_or((opts.selection, opts.criterion))
    }
}

/// Protocol parameters shared by all settings of a run.
#[derive(Clone, Debug, PartialEq)]
pub struct ProtocolOptions {
    /// sigma_s of static readings (drawn and modelled), > 0, in target units.
    pub static_std: f64,
    /// Plots held out as the test set the MAE is measured on.
    pub test_plots: usize,
    /// Share of the non-test plots, in (0, 1], read once to fit the hyperparameters (at
    /// least 2 plots).
    pub fit_fraction: f64,
    /// Random restarts of the hyperparameter fit.
    pub fit_restarts: usize,
    /// Static pilot readings of random non-test plots before the first batch (no travel).
    pub pilots: usize,
    /// Static plots per planned batch (fewer when fewer are left).
    pub p: usize,
    /// Distance budget in cells; the last path is cut at it.
    pub distance: usize,
    /// Record the test-set MAE every this many cells of travel (and at the budget).
    pub record_every: usize,
    /// How repeated readings of a plot are fused.
    pub fusion: FusionMode,
    /// Path score of every plan.
    pub criterion: Criterion,
    /// Static selection of every plan.
    pub selection: Selection,
    /// Path planner of every plan.
    pub planner: Planner,
    /// Candidate paths per plan before the planner answers with the best so far.
    pub max_candidates: u64,
    /// Time limit per plan (a plan cut by time is not reproducible).
    pub time_limit: Duration,
    /// The robot's pose at the start of every setting.
    pub start: Pose,
    /// The GP of every setting's session (`gp.approximation`; the hyperparameters are always
    /// the exact fit's).
    pub approximation: Approximation,
}

impl Default for ProtocolOptions {
    /// The paper's protocol: 40 test plots, fit on 75 %, 5 pilots, p = 4, 250 units.
    fn default() -> Self {
        Self {
            static_std: 0.5,
            test_plots: 40,
            fit_fraction: 0.75,
            fit_restarts: 3,
            pilots: 5,
            p: 4,
            distance: 250,
            record_every: 10,
            fusion: FusionMode::Precision,
            criterion: Criterion::Entropy,
            selection: Selection::MaxVariance,
            planner: Planner::Auto,
            max_candidates: 1_000_000,
            time_limit: Duration::from_secs(10),
            start: Pose {
                cell: (0, 0),
                heading: Heading::S,
            },
            approximation: Approximation::Auto,
        }
    }
}

/// The ground truth resolved onto a layout, ready to build sessions from.
#[derive(Clone, Debug)]
pub struct SimField {
    /// The plots with their true values, features and (column, range) positions.
    pub truth: GroundTruth,
    /// The rows_ranges layout of `truth.geometry`.
    pub layout: LayoutSpec,
    /// Plot cells, plot index order.
    pub cells: Vec<Cell>,
}

impl SimField {
    /// Resolves every plot's (column, range) to its cell on the `rows_ranges` layout.
    pub fn new(truth: GroundTruth) -> Result<Self, SimError> {
        let g = &truth.geometry;
        let layout = LayoutSpec::RowsRanges(RowsRangesSpec {
            plot_columns: g.plot_columns,
            ranges: g.ranges,
            alley_every: g.alley_every,
            alleys_after: g.alleys_after.clone(),
        });
        let grid = FieldLayout::from_spec(&layout)?;
        let cells = truth
            .plots
            .iter()
            .map(|p| grid.plot_position_cell(p.column, p.range))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            truth,
            layout,
            cells,
        })
    }

    /// A session configuration: every plot, the given holdout set, noise and GP.
    pub fn config(
        &self,
        holdout: &[bool],
        noise: NoiseModel,
        gp: Option<GpConfig>,
        fusion: FusionMode,
    ) -> FieldConfig {
        let plots = self
            .truth
            .plots
            .iter()
            .zip(&self.cells)
            .zip(holdout)
            .map(|((p, &cell), &h)| PlotSpec {
                id: p.id.clone(),
                cell,
                features: p.features.clone(),
                holdout: h,
            })
            .collect();
        FieldConfig {
            name: self.truth.source.clone(),
            layout: self.layout.clone(),
            features: self.truth.feature_names.clone(),
            plots,
            noise,
            gp,
            fusion,
            unit: None,
            traits: Vec::new(),
        }
    }

    /// Number of plots of the ground truth (plot indices are `0..plot_count()`).
    pub fn plot_count(&self) -> usize {
        self.truth.plots.len()
    }
}

/// A reading of `plot`: truth + N(0, std^2), clipped at 0 (the original code's sensor model).
pub(crate) fn draw(
    truth: f64,
    std: f64,
    rng: &mut ChaCha8Rng,
    plot: usize,
    kind: MeasurementKind,
) -> Reading {
    let noise = Normal::new(0.0, std).map_or(0.0, |n| n.sample(rng));
    Reading {
        plot,
        kind,
        value: (truth + noise).max(0.0),
        std: None,
        trait_index: 0,
    }
}

/// The state every setting of one simulation starts from (and every robot team of the robots
/// experiment, [`super::robots`]): the test set, the fitted hyperparameters and the pilots.
pub(crate) struct SharedStart {
    /// Per plot: in the test set.
    pub(crate) holdout: Vec<bool>,
    /// The test plots, ascending.
    pub(crate) test: Vec<usize>,
    gp: GpConfig,
    pilots: Vec<Reading>,
}

impl SharedStart {
    /// A session on this start: every plot, the test set held out, the fitted GP fixed, the
    /// pilots applied, readings modelled with sigma_s and `mobile_std`.
    pub(crate) fn session(
        &self,
        field: &SimField,
        opts: &ProtocolOptions,
        mobile_std: f64,
    ) -> Result<FieldSession, SimError> {
        let noise = NoiseModel {
            static_std: opts.static_std,
            mobile_std,
        };
        let gp = GpConfig {
            approximation: opts.approximation,
            ..self.gp.clone()
        };
        let config = field.config(&self.holdout, noise, Some(gp), opts.fusion);
        let mut session = FieldSession::new(config)?;
        session.apply_readings(&self.pilots)?;
        Ok(session)
    }
}

/// A simulation's random test set and the plots left for fitting and pilots.
pub(crate) struct Split {
    /// Per plot: in the test set.
    pub(crate) holdout: Vec<bool>,
    /// The test plots, ascending.
    pub(crate) test: Vec<usize>,
    /// The other plots in random order: the first [`Split::fit_count`] are read to fit, the
    /// pilots are drawn from all of them.
    pub(crate) rest: Vec<usize>,
}

impl Split {
    /// The random test set of simulation `seed` (errors when the field is too small).
    pub(crate) fn new(n: usize, opts: &ProtocolOptions, seed: u64) -> Result<Self, SimError> {
        if opts.test_plots + opts.pilots.max(2) > n {
            return Err(SimError::Invalid(format!(
                "{n} plots are too few for {} test plots and {} pilots",
                opts.test_plots, opts.pilots
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(labelled_seed(seed, "split", &[]));
        let mut order: Vec<usize> = (0..n).collect();
        order.shuffle(&mut rng);
        let mut test = order[..opts.test_plots].to_vec();
        test.sort_unstable();
        let mut holdout = vec![false; n];
        for &t in &test {
            holdout[t] = true;
        }
        Ok(Self {
            holdout,
            test,
            rest: order[opts.test_plots..].to_vec(),
        })
    }

    /// The plots read once to fit: a share `fit_fraction` of the non-test plots (at least 2).
    pub(crate) fn fit_plots(&self, opts: &ProtocolOptions) -> &[usize] {
        let rest = &self.rest;
        let count = ((rest.len() as f64 * opts.fit_fraction).round() as usize).clamp(2, rest.len());
        &rest[..count]
    }

    /// The pilot plots (random non-test plots) and the generator their readings continue from.
    pub(crate) fn pilot_plots(
        &self,
        opts: &ProtocolOptions,
        seed: u64,
    ) -> (Vec<usize>, ChaCha8Rng) {
        let mut plots = self.rest.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(labelled_seed(seed, "pilots", &[]));
        plots.shuffle(&mut rng);
        plots.truncate(opts.pilots);
        (plots, rng)
    }
}

/// The shared start of simulation `seed`: a random test set, hyperparameters fitted on a share
/// of the other plots (then fixed, those readings forgotten), random static pilots.
pub(crate) fn shared_start(
    field: &SimField,
    opts: &ProtocolOptions,
    seed: u64,
) -> Result<SharedStart, SimError> {
    let truth = &field.truth.plots;
    let split = Split::new(field.plot_count(), opts, seed)?;
    // Fit on a share of the non-test plots, one static reading each; the readings are then
    // forgotten (only the hyperparameters are kept).
    let mut noise_rng = ChaCha8Rng::seed_from_u64(labelled_seed(seed, "fit-readings", &[]));
    let fit_readings: Vec<Reading> = split
        .fit_plots(opts)
        .iter()
        .map(|&i| {
            draw(
                truth[i].truth,
                opts.static_std,
                &mut noise_rng,
                i,
                MeasurementKind::Static,
            )
        })
        .collect();
    let noise = NoiseModel {
        static_std: opts.static_std,
        mobile_std: opts.static_std,
    };
    let mut fit_session =
        FieldSession::new(field.config(&split.holdout, noise, None, opts.fusion))?;
    fit_session.apply_readings(&fit_readings)?;
    let fit = fit_session.fit(&fit_options(opts, seed), &WorkBudget::unlimited())?;
    // The field's default mean setting: the mean of the fused targets.
    let gp = fit_session.gp_config_from_fit(&fit);
    // Pilots: random non-test plots, static, no travel.
    let (pilot_plots, mut pilot_rng) = split.pilot_plots(opts, seed);
    let pilots = pilot_plots
        .iter()
        .map(|&i| {
            draw(
                truth[i].truth,
                opts.static_std,
                &mut pilot_rng,
                i,
                MeasurementKind::Static,
            )
        })
        .collect();
    Ok(SharedStart {
        holdout: split.holdout,
        test: split.test,
        gp,
        pilots,
    })
}

/// The hyperparameter fit of simulation `seed`.
pub(crate) fn fit_options(opts: &ProtocolOptions, seed: u64) -> FitOptions {
    FitOptions {
        restarts: opts.fit_restarts,
        seed: labelled_seed(seed, "fit", &[]),
        ..FitOptions::default()
    }
}

/// Mean absolute error of the posterior mean on the test plots.
pub(crate) fn test_mae(
    session: &FieldSession,
    test: &[usize],
    truth: &[f64],
) -> Result<f64, SimError> {
    test_mae_of(session, test, truth, 0)
}

/// [`test_mae`] of trait `t` (`truth`: that trait's values in plot order).
pub(crate) fn test_mae_of(
    session: &FieldSession,
    test: &[usize],
    truth: &[f64],
    t: usize,
) -> Result<f64, SimError> {
    let predictions = session.predict_trait(test, t, &WorkBudget::unlimited())?;
    let total: f64 = predictions
        .iter()
        .map(|p| (p.mean - truth[p.plot]).abs())
        .sum();
    let mae = total / predictions.len().max(1) as f64;
    if !mae.is_finite() {
        return Err(SimError::Invalid("the test-set MAE is not finite".into()));
    }
    Ok(mae)
}

/// Runs one simulation: the shared start, then every setting from it. Returns one curve per
/// setting (points at 0, record_every, ..., distance). `on_setting` is called after each setting.
pub fn simulate(
    field: &SimField,
    settings: &[Setting],
    opts: &ProtocolOptions,
    seed: u64,
    on_setting: &(dyn Fn() + Sync),
) -> Result<Vec<Vec<CurvePoint>>, SimError> {
    let start = shared_start(field, opts, seed)?;
    let mut curves = Vec::with_capacity(settings.len());
    for setting in settings {
        curves.push(run_setting(field, &start, setting, opts, seed)?);
        on_setting();
    }
    Ok(curves)
}

/// Step index (into `plan.path`) at which each of the plan's observations is taken: the next
/// entry into the observed plot's cell after the previous observation.
pub(crate) fn observation_steps(field: &SimField, plan: &Plan) -> Result<Vec<usize>, SimError> {
    let mut steps = Vec::with_capacity(plan.observations.len());
    let mut at = 1usize;
    for obs in &plan.observations {
        let cell = field.cells[obs.plot];
        let found = (at..plan.path.len()).find(|&k| plan.path[k] == cell);
        let Some(k) = found else {
            return Err(SimError::Invalid(format!(
                "plan observation of plot {} is not on its path after step {at}",
                obs.plot
            )));
        };
        steps.push(k);
        at = k;
    }
    Ok(steps)
}

/// What [`walk`] drives: the model(s) a robot's plans come from and its readings go to.
pub(crate) trait Mission {
    /// Plots a static batch may still choose (0 ends a non-naive mission).
    fn eligible(&self) -> usize;
    /// The plan of the next batch.
    fn plan(&mut self, request: &PlanRequest) -> Result<Plan, SessionError>;
    /// Appends the readings the robot takes at `obs` (entering its plot).
    fn observe(&mut self, obs: &PathObservation, pending: &mut Vec<Reading>);
    /// Applies the readings taken since the last call.
    fn apply(&mut self, readings: &[Reading]) -> Result<(), SimError>;
    /// Records the test-set error after `distance` cells of travel.
    fn record(&mut self, distance: usize) -> Result<(), SimError>;
}

/// Walks a mission: batches planned from the robot's pose (`template` with the pose, p, seed
/// and, for the naive strategies, the distance left filled in), walked cell by cell, each
/// observation's readings taken as the robot enters its plot and applied at every record mark,
/// until `opts.distance` cells (the last path cut at it). Records at 0, every `record_every`
/// cells and at the budget; a robot that stops early (nothing left to plan) records its final
/// model at the remaining marks, so every curve has the same distance grid. Plan seeds are
/// `labelled_seed(seed, key, [batch])`.
pub(crate) fn walk(
    field: &SimField,
    opts: &ProtocolOptions,
    template: &PlanRequest,
    seed: u64,
    key: &str,
    mission: &mut dyn Mission,
) -> Result<(), SimError> {
    let every = opts.record_every.max(1);
    mission.record(0)?;
    let mut recorded = 0usize;
    let mut pose = opts.start;
    let mut travelled = 0usize;
    let mut batch = 0u64;
    let naive = matches!(
        template.strategy,
        Strategy::NaiveStatic | Strategy::NaiveMobile
    );
    'batches: while travelled < opts.distance {
        // Near the end of a small field fewer plots are left for a static batch.
        let eligible = mission.eligible();
        if eligible == 0 && !naive {
            break;
        }
        let request = PlanRequest {
            pose,
            p: opts.p.min(eligible).max(1),
            seed: labelled_seed(seed, key, &[batch]),
            distance: naive.then(|| opts.distance - travelled),
            ..template.clone()
        };
        let plan = match mission.plan(&request) {
            Ok(plan) => plan,
            // Nothing left to plan for (every eligible plot measured): the robot stops.
            Err(SessionError::Plan(crate::plan::PlanError::NotEnoughPlots { .. })) => break,
            Err(e) => return Err(e.into()),
        };
        if plan.path.len() < 2 {
            break;
        }
        let steps = observation_steps(field, &plan)?;
        let mut pending = Vec::new();
        let mut next_obs = 0usize;
        for k in 1..plan.path.len() {
            travelled += 1;
            while next_obs < steps.len() && steps[next_obs] == k {
                mission.observe(&plan.observations[next_obs], &mut pending);
                next_obs += 1;
            }
            if travelled.is_multiple_of(every) || travelled == opts.distance {
                mission.apply(&pending)?;
                pending.clear();
                mission.record(travelled)?;
                recorded = travelled;
            }
            if travelled >= opts.distance {
                break 'batches;
            }
        }
        mission.apply(&pending)?;
        let end = plan.path.last().copied().unwrap_or(pose.cell);
        pose = Pose {
            cell: end,
            heading: plan.end_heading,
        };
        batch += 1;
    }
    while recorded < opts.distance {
        recorded = ((recorded / every + 1) * every).min(opts.distance);
        mission.record(recorded)?;
    }
    Ok(())
}

/// One setting's robot: one session, readings drawn from one stream, one curve.
struct SettingMission<'a> {
    session: FieldSession,
    truth: &'a [f64],
    test: &'a [usize],
    static_std: f64,
    mobile_std: f64,
    rng: ChaCha8Rng,
    curve: Vec<CurvePoint>,
}

impl Mission for SettingMission<'_> {
    fn eligible(&self) -> usize {
        self.session.eligible_static_plots()
    }

    fn plan(&mut self, request: &PlanRequest) -> Result<Plan, SessionError> {
        self.session.plan(request, &WorkBudget::unlimited())
    }

    fn observe(&mut self, obs: &PathObservation, pending: &mut Vec<Reading>) {
        let std = match obs.kind {
            MeasurementKind::Static => self.static_std,
            MeasurementKind::Mobile => self.mobile_std,
        };
        pending.push(draw(
            self.truth[obs.plot],
            std,
            &mut self.rng,
            obs.plot,
            obs.kind,
        ));
    }

    fn apply(&mut self, readings: &[Reading]) -> Result<(), SimError> {
        Ok(self.session.apply_readings(readings)?)
    }

    fn record(&mut self, distance: usize) -> Result<(), SimError> {
        self.curve.push(CurvePoint {
            distance,
            mae: test_mae(&self.session, self.test, self.truth)?,
            samples: self.session.readings().len(),
        });
        Ok(())
    }
}

/// The plan request of `setting` under `opts` (pose, p, seed and distance are [`walk`]'s).
pub(crate) fn request_template(setting: &Setting, opts: &ProtocolOptions) -> PlanRequest {
    let (selection, criterion) = setting.acquisition(opts);
    PlanRequest {
        strategy: setting.strategy,
        criterion,
        selection,
        planner: opts.planner,
        max_candidates: opts.max_candidates,
        time_limit: opts.time_limit,
        ..PlanRequest::new(opts.start, opts.p, setting.slack)
    }
}

fn run_setting(
    field: &SimField,
    start: &SharedStart,
    setting: &Setting,
    opts: &ProtocolOptions,
    seed: u64,
) -> Result<Vec<CurvePoint>, SimError> {
    let truth = field.truth.truth();
    let key = setting.key();
    let mut mission = SettingMission {
        session: start.session(field, opts, setting.mobile_std)?,
        truth: &truth,
        test: &start.test,
        static_std: opts.static_std,
        mobile_std: setting.mobile_std,
        rng: ChaCha8Rng::seed_from_u64(labelled_seed(seed, &key, &[])),
        curve: Vec::new(),
    };
    walk(
        field,
        opts,
        &request_template(setting, opts),
        seed,
        &key,
        &mut mission,
    )?;
    Ok(mission.curve)
}
