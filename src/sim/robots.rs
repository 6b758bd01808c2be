//! The robot-team experiment (`simulate --experiment robots`): several robots on one field in
//! simulated time, planning through the same `FieldSession` the server uses (DESIGN.md
//! section 10).
//!
//! Owns the event loop of one team run (start positions on the headland, one cell per time
//! step, a new plan when the current one ends, readings applied as they are taken, the
//! server's constraints rebuilt from the other robots' plans at every request, waits when the
//! corridors are reserved), the conflict counts, and the orchestration over simulations, robot
//! counts and coordination modes. Per simulation every team starts from the paper protocol's
//! shared start ([`super::protocol::shared_start`]), so all of simulation i's runs are paired.
//! It owns no modelling (fusion, GP, planning, corridor segments and remaining paths are the
//! session's) and no statistics or files ([`super::robots_output`]).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::SimError;
use super::protocol::{
    ProtocolOptions, SharedStart, SimField, draw, observation_steps, shared_start, test_mae,
};
use super::runner::{derive_seed, labelled_seed, progress_bar, run_indexed};
use crate::field::{Cell, FieldLayout, Heading, Pose};
use crate::fusion::MeasurementKind;
use crate::plan::{Plan, PlanError, PlanRequest, Strategy};
use crate::session::corridors::Corridors;
use crate::session::{FieldSession, SessionError, TeamConstraints};
use crate::work::WorkBudget;

/// Simulations per robot count and mode when `--sims` is not given (the targets ask
/// for 100 or more paired simulations).
pub const DEFAULT_SIMS: usize = 100;

/// How the robots of a team plan.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Coordination {
    /// As the server plans a team: conditioned on the others' pending observations, their
    /// static plots excluded, their corridor segments reserved (`plan_for_team`).
    Team,
    /// Every robot plans as if it were alone (`plan` without constraints); the readings still
    /// go into the one shared model.
    None,
}

impl Coordination {
    /// `team` or `none` (the `coordination` column of the outputs).
    pub fn name(self) -> &'static str {
        match self {
            Self::Team => "team",
            Self::None => "none",
        }
    }
}

/// `--coordination` choices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CoordinationChoice {
    /// Coordinated robots only
    Team,
    /// Uncoordinated robots only (each plans as if alone)
    None,
    /// Both, paired per simulation
    Both,
}

impl CoordinationChoice {
    /// The modes this choice runs, in report order.
    pub fn modes(self) -> Vec<Coordination> {
        match self {
            Self::Team => vec![Coordination::Team],
            Self::None => vec![Coordination::None],
            Self::Both => vec![Coordination::Team, Coordination::None],
        }
    }
}

/// `--territory` choices: where a coordinated robot's static plots may lie (the server's
/// `territory` of a plan request).
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TerritoryChoice {
    /// The plots nearer to it than to where each other robot stops next (the server's default)
    Nearest,
    /// Every eligible plot of the field
    Field,
}

/// What the robots experiment runs.
#[derive(Clone, Debug, PartialEq)]
pub struct RobotsOptions {
    /// The per-simulation protocol (test set, fit, pilots, p, planner); `distance` is the
    /// simulated time T in time steps and `record_every` the recording interval, in time steps
    /// and in cells of total distance.
    pub protocol: ProtocolOptions,
    /// sigma_m of the mobile readings (drawn and modelled).
    pub mobile_std: f64,
    /// Slack xi of every plan.
    pub slack: usize,
    /// Robot counts, each >= 1, in report order.
    pub robots: Vec<usize>,
    /// Coordination modes, in report order.
    pub modes: Vec<Coordination>,
    /// Where a coordinated robot's static plots may lie.
    pub territory: TerritoryChoice,
}

/// One recorded point of a team run: the test-set MAE at `x` (a time step or a total distance).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TeamPoint {
    /// Time steps since the start, or cells driven by all robots together.
    pub x: usize,
    /// Mean absolute error of the posterior mean over the test plots.
    pub mae: f64,
    /// Readings in the model (pilots included).
    pub samples: usize,
}

/// A reading as it arrived in the session.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Arrival {
    /// The time step it was taken (and applied) at.
    pub time: usize,
    /// The robot that took it.
    pub robot: usize,
    /// The plot measured.
    pub plot: usize,
    /// Static or mobile.
    pub kind: MeasurementKind,
}

/// A plan a robot got.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanRecord {
    /// The time step it was asked for.
    pub time: usize,
    /// The robot.
    pub robot: usize,
    /// The pose it was planned from.
    pub pose: Pose,
    /// Its static plots.
    pub static_plots: Vec<usize>,
    /// Its path (start cell included).
    pub path: Vec<Cell>,
    /// The constraints it was planned under (empty for `none`).
    pub constraints: TeamConstraints,
}

/// One team run: simulation `sim`, `robots` robots, one coordination mode.
#[derive(Clone, Debug, PartialEq)]
pub struct TeamRun {
    /// The simulation index (runs with the same index share their start).
    pub sim: usize,
    /// Number of robots.
    pub robots: usize,
    /// How they planned.
    pub coordination: Coordination,
    /// MAE every `record_every` time steps from 0 to T (and at T).
    pub by_time: Vec<TeamPoint>,
    /// MAE every `record_every` cells of total distance, from 0 to the total driven by T: at a
    /// mark m, the model after the last time step at which the total was <= m.
    pub by_distance: Vec<TeamPoint>,
    /// Cells driven by all robots together by T.
    pub total_distance: usize,
    /// Plan requests answered "corridors reserved" (the robot waited one time step).
    pub waits: usize,
    /// Plans made.
    pub plans: Vec<PlanRecord>,
    /// Time steps x pairs of robots standing in one corridor segment.
    pub segment_conflicts: usize,
    /// Static plots of a new plan that are static plots of another robot's active plan.
    pub static_conflicts: usize,
    /// Every reading in the order it reached the session.
    pub arrivals: Vec<Arrival>,
}

/// A robot's walk along its latest plan.
struct Walk {
    plan: Plan,
    /// The time step the plan was made at (the robot is at path[t - start] at time t).
    start: usize,
    /// Path index of each observation.
    steps: Vec<usize>,
    /// Observations taken so far.
    taken: usize,
}

impl Walk {
    /// Every observation taken: the server marks such a plan `done`.
    fn active(&self) -> bool {
        self.taken < self.plan.observations.len()
    }

    /// The robot has reached the end of the path at time `t`.
    fn ended(&self, t: usize) -> bool {
        t - self.start + 1 >= self.plan.path.len()
    }
}

struct Robot {
    pose: Pose,
    walk: Option<Walk>,
    /// Nothing left to plan for: the robot stays where it is.
    stopped: bool,
    batches: u64,
    rng: ChaCha8Rng,
}

impl Robot {
    /// Where it stops next: the end pose of its latest plan, its pose before its first.
    fn next_stop(&self) -> Pose {
        match &self.walk {
            Some(walk) if !walk.plan.path.is_empty() => Pose {
                cell: *walk.plan.path.last().expect("non-empty"),
                heading: walk.plan.end_heading,
            },
            _ => self.pose,
        }
    }
}

/// The start cells of `robots` robots: distinct entries of the headland (the boundary alley,
/// row 0 if it is an alley, else the last row), at plot columns spread evenly from the first to
/// the last (one robot: the paper's start, plot column 0), heading into the field.
pub fn headland_starts(layout: &FieldLayout, robots: usize) -> Result<Vec<Pose>, SimError> {
    let (h, w) = (layout.height(), layout.width());
    let alley = |r: usize| (0..w).all(|c| layout.is_free((r, c)));
    let (row, heading) = if alley(0) {
        (0, Heading::S)
    } else if alley(h - 1) {
        (h - 1, Heading::N)
    } else {
        return Err(SimError::Invalid(
            "the robots experiment needs a headland: an alley as the first or last row".into(),
        ));
    };
    // Entries: the alley cells above (below) a plot column (even grid columns).
    let entries: Vec<usize> = (0..w).step_by(2).collect();
    if robots == 0 || robots > entries.len() {
        return Err(SimError::Invalid(format!(
            "--robots: {robots} robots do not fit the {} entries of the headland",
            entries.len()
        )));
    }
    let last = entries.len() - 1;
    Ok((0..robots)
        .map(|i| {
            let j = if robots == 1 {
                0
            } else {
                (i * last + (robots - 1) / 2) / (robots - 1)
            };
            Pose {
                cell: (row, entries[j]),
                heading,
            }
        })
        .collect())
}

/// The constraints the server would put on robot `me`'s plan: the other robots' pending
/// observations, as reserved cells the remaining path of each other active plan
/// ([`FieldSession::remaining_path`]) and where each other robot stands (the end of its latest
/// plan when it is not driving; on its remaining path when it is), and with
/// [`TerritoryChoice::Nearest`] as anchors where each other robot stops next (the end pose of
/// its latest plan; its pose before its first).
fn constraints_for(
    session: &FieldSession,
    robots: &[Robot],
    me: usize,
    territory: TerritoryChoice,
) -> TeamConstraints {
    let mut team = TeamConstraints::default();
    for (j, other) in robots.iter().enumerate() {
        if j == me {
            continue;
        }
        if let Some(walk) = other.walk.as_ref().filter(|w| w.active()) {
            team.pending
                .extend_from_slice(&walk.plan.observations[walk.taken..]);
            let measured: Vec<bool> = (0..walk.plan.observations.len())
                .map(|k| k < walk.taken)
                .collect();
            team.reserved
                .extend_from_slice(session.remaining_path(&walk.plan.path, &measured));
        }
        if let Some(walk) = &other.walk
            && let Some(&end) = walk.plan.path.last()
        {
            team.reserved.push(end);
        }
        if territory == TerritoryChoice::Nearest {
            team.anchors.push(other.next_stop());
        }
        team.reserved.push(other.pose.cell);
    }
    team
}

/// The run's test-set MAE, recomputed only after new readings.
struct MaeCache {
    value: Option<(f64, usize)>,
}

impl MaeCache {
    fn get(
        &mut self,
        session: &FieldSession,
        start: &SharedStart,
        truth: &[f64],
    ) -> Result<(f64, usize), SimError> {
        if let Some(v) = self.value {
            return Ok(v);
        }
        let v = (
            test_mae(session, &start.test, truth)?,
            session.readings().len(),
        );
        self.value = Some(v);
        Ok(v)
    }
}

/// Runs one team: `robots` robots from the headland for `opts.protocol.distance` time steps,
/// from the shared start of simulation `sim` (seed `seed`).
pub(crate) fn run_team(
    field: &SimField,
    start: &SharedStart,
    opts: &RobotsOptions,
    robots: usize,
    coordination: Coordination,
    sim: usize,
    seed: u64,
) -> Result<TeamRun, SimError> {
    let protocol = &opts.protocol;
    let truth = field.truth.truth();
    let mut session = start.session(field, protocol, opts.mobile_std)?;
    let corridors = Corridors::of(session.field());
    let starts = headland_starts(session.field().layout(), robots)?;
    let mut team: Vec<Robot> = starts
        .into_iter()
        .enumerate()
        .map(|(i, pose)| Robot {
            pose,
            walk: None,
            stopped: false,
            batches: 0,
            rng: ChaCha8Rng::seed_from_u64(labelled_seed(seed, "robot-readings", &[i as u64])),
        })
        .collect();
    let every = protocol.record_every.max(1);
    let horizon = protocol.distance;
    let mut run = TeamRun {
        sim,
        robots,
        coordination,
        by_time: Vec::new(),
        by_distance: Vec::new(),
        total_distance: 0,
        waits: 0,
        plans: Vec::new(),
        segment_conflicts: 0,
        static_conflicts: 0,
        arrivals: Vec::new(),
    };
    let mut mae = MaeCache { value: None };
    let (m0, n0) = mae.get(&session, start, &truth)?;
    run.by_time.push(TeamPoint {
        x: 0,
        mae: m0,
        samples: n0,
    });
    let ctx = RunContext {
        field,
        opts,
        coordination,
        seed,
    };
    let mut next_mark = 0usize;
    for t in 0..=horizon {
        if t > 0 {
            // Every driving robot moves one cell; the readings of the cells entered at t are
            // taken in robot order.
            let mut readings = Vec::new();
            let mut moved = 0;
            for (i, robot) in team.iter_mut().enumerate() {
                let Some(walk) = robot.walk.as_mut() else {
                    continue;
                };
                if walk.ended(t - 1) {
                    continue;
                }
                let k = t - walk.start;
                robot.pose.cell = walk.plan.path[k];
                if k + 1 == walk.plan.path.len() {
                    robot.pose.heading = walk.plan.end_heading;
                }
                moved += 1;
                while walk.taken < walk.steps.len() && walk.steps[walk.taken] == k {
                    let obs = walk.plan.observations[walk.taken];
                    let std = match obs.kind {
                        MeasurementKind::Static => protocol.static_std,
                        MeasurementKind::Mobile => opts.mobile_std,
                    };
                    readings.push(draw(
                        truth[obs.plot],
                        std,
                        &mut robot.rng,
                        obs.plot,
                        obs.kind,
                    ));
                    run.arrivals.push(Arrival {
                        time: t,
                        robot: i,
                        plot: obs.plot,
                        kind: obs.kind,
                    });
                    walk.taken += 1;
                }
            }
            // Distance marks passed during this step hold the model before it.
            let total = run.total_distance + moved;
            while next_mark < total {
                let (m, n) = mae.get(&session, start, &truth)?;
                run.by_distance.push(TeamPoint {
                    x: next_mark,
                    mae: m,
                    samples: n,
                });
                next_mark += every;
            }
            run.total_distance = total;
            if !readings.is_empty() {
                session.apply_readings(&readings)?;
                mae.value = None;
            }
            run.segment_conflicts += segment_conflicts(&corridors, &team);
            if t % every == 0 || t == horizon {
                let (m, n) = mae.get(&session, start, &truth)?;
                run.by_time.push(TeamPoint {
                    x: t,
                    mae: m,
                    samples: n,
                });
            }
        }
        if t == horizon {
            break;
        }
        for i in 0..team.len() {
            let robot = &team[i];
            if robot.stopped || robot.walk.as_ref().is_some_and(|w| !w.ended(t)) {
                continue;
            }
            plan_next(&ctx, &session, &mut team, i, t, &mut run)?;
        }
    }
    while next_mark <= run.total_distance {
        let (m, n) = mae.get(&session, start, &truth)?;
        run.by_distance.push(TeamPoint {
            x: next_mark,
            mae: m,
            samples: n,
        });
        next_mark += every;
    }
    Ok(run)
}

/// What every plan request of one team run shares.
#[derive(Clone, Copy)]
struct RunContext<'a> {
    field: &'a SimField,
    opts: &'a RobotsOptions,
    coordination: Coordination,
    seed: u64,
}

/// Pairs of robots standing in one corridor segment.
fn segment_conflicts(corridors: &Corridors, team: &[Robot]) -> usize {
    let segments: Vec<Option<usize>> = team
        .iter()
        .map(|r| corridors.segment_at(r.pose.cell))
        .collect();
    let mut count = 0;
    for (i, a) in segments.iter().enumerate() {
        for b in &segments[i + 1..] {
            if a.is_some() && a == b {
                count += 1;
            }
        }
    }
    count
}

/// Robot `i` asks for its next plan at time `t`; a refusal because of reserved corridors is a
/// wait (it asks again at t + 1), nothing left to plan stops it.
fn plan_next(
    ctx: &RunContext<'_>,
    session: &FieldSession,
    team: &mut [Robot],
    i: usize,
    t: usize,
    run: &mut TeamRun,
) -> Result<(), SimError> {
    let RunContext {
        field,
        opts,
        coordination,
        seed,
    } = *ctx;
    let protocol = &opts.protocol;
    let constraints = match coordination {
        Coordination::Team => constraints_for(session, team, i, opts.territory),
        Coordination::None => TeamConstraints::default(),
    };
    // Static plots the plan may still choose from: the others' pending static plots are not
    // candidates of a coordinated plan.
    let mut taken_by_others: Vec<usize> = constraints
        .pending
        .iter()
        .filter(|o| o.kind == MeasurementKind::Static)
        .map(|o| o.plot)
        .collect();
    taken_by_others.sort_unstable();
    taken_by_others.dedup();
    let eligible = session
        .eligible_static_plots()
        .saturating_sub(taken_by_others.len());
    let robot = &team[i];
    if eligible == 0 {
        team[i].stopped = true;
        return Ok(());
    }
    let request = PlanRequest {
        pose: robot.pose,
        p: protocol.p.min(eligible).max(1),
        slack: opts.slack,
        strategy: Strategy::MaxEntropy,
        criterion: protocol.criterion,
        selection: protocol.selection,
        planner: protocol.planner,
        max_candidates: protocol.max_candidates,
        time_limit: protocol.time_limit,
        seed: labelled_seed(seed, "robot-plan", &[i as u64, robot.batches]),
        distance: None,
        measures: Vec::new(),
        weights: Vec::new(),
        window: None,
    };
    let budget = WorkBudget::unlimited();
    let answer = match coordination {
        Coordination::Team => session.plan_for_team(&request, &constraints, &budget),
        Coordination::None => session.plan(&request, &budget),
    };
    let plan = match answer {
        Ok(plan) if plan.path.len() >= 2 => plan,
        Ok(_) | Err(SessionError::Plan(PlanError::NotEnoughPlots { .. })) => {
            team[i].stopped = true;
            return Ok(());
        }
        Err(SessionError::CorridorsReserved(_)) => {
            run.waits += 1;
            return Ok(());
        }
        Err(e) => return Err(e.into()),
    };
    for (j, other) in team.iter().enumerate() {
        if let Some(walk) = other.walk.as_ref().filter(|w| j != i && w.active()) {
            run.static_conflicts += plan
                .static_plots
                .iter()
                .filter(|p| walk.plan.static_plots.contains(p))
                .count();
        }
    }
    let steps = observation_steps(field, &plan)?;
    run.plans.push(PlanRecord {
        time: t,
        robot: i,
        pose: request.pose,
        static_plots: plan.static_plots.clone(),
        path: plan.path.clone(),
        constraints,
    });
    let robot = &mut team[i];
    robot.batches += 1;
    robot.walk = Some(Walk {
        plan,
        start: t,
        steps,
        taken: 0,
    });
    Ok(())
}

/// Every run of simulation `sim`: each robot count in each mode, from one shared start.
pub fn simulate_teams(
    field: &SimField,
    opts: &RobotsOptions,
    sim: usize,
    seed: u64,
) -> Result<Vec<TeamRun>, SimError> {
    let start = shared_start(field, &opts.protocol, seed)?;
    let mut runs = Vec::with_capacity(opts.robots.len() * opts.modes.len());
    for &mode in &opts.modes {
        for &k in &opts.robots {
            runs.push(run_team(field, &start, opts, k, mode, sim, seed)?);
        }
    }
    Ok(runs)
}

/// Runs `sims` simulations (simulation i with seed derive(run seed, i), as the paper's
/// experiments) on `threads` threads; the runs in (sim, mode, robots) order, independent of
/// `threads`.
pub fn run(
    field: &SimField,
    opts: &RobotsOptions,
    sims: usize,
    run_seed: u64,
    threads: usize,
    progress: bool,
) -> Result<Vec<TeamRun>, SimError> {
    if opts.robots.is_empty() || opts.robots.contains(&0) {
        return Err(SimError::Invalid(
            "--robots takes robot counts of at least 1".into(),
        ));
    }
    if (1..opts.robots.len()).any(|i| opts.robots[..i].contains(&opts.robots[i])) {
        return Err(SimError::Invalid(
            "--robots names a robot count twice".into(),
        ));
    }
    let bar = if progress {
        progress_bar(sims as u64, "simulating robot teams")
    } else {
        indicatif::ProgressBar::hidden()
    };
    let per_sim = run_indexed(sims, threads, &bar, |i| {
        simulate_teams(field, opts, i, derive_seed(run_seed, &[i as u64]))
    })?;
    bar.finish_and_clear();
    Ok(per_sim.into_iter().flatten().collect())
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::*;
    use crate::sim::{SimulateArgs, run_simulate};

    const DEMO_CSV: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/data/demo_field.csv");

    /// `simulate` arguments on the demo field (alley every 5 ranges, 20 test plots, one fit
    /// restart), then `extra`.
    fn demo_args(extra: &[&str]) -> SimulateArgs {
        let field = ["--data", DEMO_CSV, "--alley-every", "5"];
        let quick = ["--test-plots", "20", "--fit-restarts", "1", "--no-progress"];
        let argv = ["simulate", "--experiment", "robots"]
            .into_iter()
            .chain(field)
            .chain(quick)
            .chain(extra.iter().copied());
        SimulateArgs::try_parse_from(argv).expect("arguments parse")
    }

    fn demo_field() -> SimField {
        let args = demo_args(&[]);
        SimField::new(args.ground_truth().expect("demo data")).expect("demo layout")
    }

    fn options(distance: usize, robots: &[usize], modes: &[Coordination]) -> RobotsOptions {
        RobotsOptions {
            protocol: ProtocolOptions {
                test_plots: 20,
                fit_restarts: 1,
                distance,
                ..ProtocolOptions::default()
            },
            mobile_std: 2.5,
            slack: 0,
            robots: robots.to_vec(),
            modes: modes.to_vec(),
            territory: TerritoryChoice::Nearest,
        }
    }

    #[test]
    fn headland_starts_are_distinct_entries_spread_over_the_first_row() {
        let field = demo_field();
        let layout = FieldLayout::from_spec(&field.layout).expect("layout");
        let four = headland_starts(&layout, 4).expect("four");
        let cells: Vec<Cell> = four.iter().map(|p| p.cell).collect();
        assert_eq!(cells, vec![(0, 0), (0, 6), (0, 12), (0, 18)]);
        assert!(four.iter().all(|p| p.heading == Heading::S));
        assert_eq!(headland_starts(&layout, 1).expect("one")[0].cell, (0, 0));
        assert!(headland_starts(&layout, 11).is_err());
        for bad in [vec![], vec![0], vec![2, 1, 2]] {
            let opts = options(10, &bad, &[Coordination::Team]);
            assert!(run(&field, &opts, 1, 0, 1, false).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn the_robots_files_do_not_depend_on_threads() {
        let files = |threads: &str| {
            let out = tempfile::tempdir().expect("temp dir");
            let dir = out.path().display().to_string();
            let args = demo_args(&[
                "--sims",
                "2",
                "--distance",
                "30",
                "--robots",
                "1,2",
                "--threads",
                threads,
                "--out",
                &dir,
            ]);
            let report = run_simulate(&args).expect("runs");
            assert!(report.table.contains("team"), "{}", report.table);
            ["robots.csv", "robots_summary.csv", "robots.svg"]
                .map(|f| std::fs::read_to_string(out.path().join(f)).expect("written"))
        };
        let one = files("1");
        let two = files("2");
        assert_eq!(one, two);
        // 2 sims x 2 modes x 2 robot counts, each with 4 time points (0, 10, 20, 30) and its
        // distance points.
        assert_eq!(
            one[0].lines().filter(|l| l.contains(",time,")).count(),
            2 * 2 * 2 * 4
        );
        assert!(
            one[0]
                .lines()
                .any(|l| l.starts_with("none,2,1,distance,50,"))
        );
        assert!(!one[2].contains("NaN"));
    }

    #[test]
    fn coordinated_teams_never_conflict_and_uncoordinated_ones_do() {
        let field = demo_field();
        let opts = options(60, &[3], &[Coordination::Team, Coordination::None]);
        let runs = run(&field, &opts, 2, 7, 2, false).expect("runs");
        assert_eq!(runs.len(), 4);
        for r in &runs {
            // Every robot got past its first plan.
            assert!(r.plans.len() > 3, "{} plans", r.plans.len());
            match r.coordination {
                Coordination::Team => {
                    assert_eq!(r.segment_conflicts, 0, "sim {}", r.sim);
                    assert_eq!(r.static_conflicts, 0, "sim {}", r.sim);
                    assert!(r.plans.iter().all(|p| !p.constraints.reserved.is_empty()));
                }
                // All three plan their first batch on one model: the same static plots.
                Coordination::None => assert!(r.static_conflicts > 0, "sim {}", r.sim),
            }
        }
    }

    #[test]
    fn first_plans_are_what_the_session_gives_alone_or_under_the_servers_constraints() {
        let field = demo_field();
        let opts = options(20, &[2], &[Coordination::Team, Coordination::None]);
        let seed = derive_seed(3, &[0]);
        let runs = simulate_teams(&field, &opts, 0, seed).expect("runs");
        let start = shared_start(&field, &opts.protocol, seed).expect("start");
        let session = start
            .session(&field, &opts.protocol, opts.mobile_std)
            .expect("session");
        let request = |pose: Pose, robot: u64| PlanRequest {
            pose,
            p: opts.protocol.p,
            slack: 0,
            strategy: Strategy::MaxEntropy,
            criterion: opts.protocol.criterion,
            selection: opts.protocol.selection,
            planner: opts.protocol.planner,
            max_candidates: opts.protocol.max_candidates,
            time_limit: opts.protocol.time_limit,
            seed: labelled_seed(seed, "robot-plan", &[robot, 0]),
            distance: None,
            measures: Vec::new(),
            weights: Vec::new(),
            window: None,
        };
        let budget = WorkBudget::unlimited();
        let (team, none) = (&runs[0], &runs[1]);
        assert_eq!(
            (team.coordination, none.coordination),
            (Coordination::Team, Coordination::None)
        );
        // none: robot 1 plans at t = 0 as if alone, with no constraints.
        assert!(
            none.plans
                .iter()
                .all(|p| p.constraints == TeamConstraints::default())
        );
        let first = |run: &TeamRun, robot: usize| {
            run.plans
                .iter()
                .find(|p| p.robot == robot)
                .cloned()
                .expect("a first plan")
        };
        let alone = session
            .plan(&request(first(none, 1).pose, 1), &budget)
            .expect("plan");
        assert_eq!(first(none, 1).static_plots, alone.static_plots);
        assert_eq!(first(none, 1).path, alone.path);
        // team: robot 0 at t = 0 keeps out of robot 1's segment and territory (robot 1 stands
        // at its start); robot 1 is conditioned on all of robot 0's first plan, avoids its
        // path's segments (and where it stands) and keeps to its side of where it stops.
        let a = first(team, 0);
        let b = first(team, 1);
        assert_eq!((a.time, b.time), (0, 0));
        let a_constraints = TeamConstraints {
            pending: Vec::new(),
            pending_traits: Vec::new(),
            reserved: vec![b.pose.cell],
            anchors: vec![b.pose],
        };
        assert_eq!(a.constraints, a_constraints);
        let a_plan = session
            .plan_for_team(&request(a.pose, 0), &a_constraints, &budget)
            .expect("plan");
        assert_eq!(a.path, a_plan.path);
        let mut reserved = a_plan.path.clone();
        reserved.push(*a_plan.path.last().expect("end"));
        reserved.push(a.pose.cell);
        let expected = TeamConstraints {
            pending: a_plan.observations.clone(),
            pending_traits: Vec::new(),
            reserved,
            anchors: vec![Pose {
                cell: *a_plan.path.last().expect("end"),
                heading: a_plan.end_heading,
            }],
        };
        assert_eq!(b.constraints, expected);
        let direct = session
            .plan_for_team(&request(b.pose, 1), &expected, &budget)
            .expect("plan");
        assert_eq!(b.static_plots, direct.static_plots);
        assert!(b.static_plots.iter().all(|p| !a.static_plots.contains(p)));
        assert_ne!(b.static_plots, alone.static_plots);
    }

    #[test]
    fn one_robot_is_the_same_with_and_without_coordination() {
        let field = demo_field();
        let opts = options(40, &[1], &[Coordination::Team, Coordination::None]);
        let runs = run(&field, &opts, 2, 11, 1, false).expect("runs");
        for pair in runs.chunks(2) {
            let (team, none) = (&pair[0], &pair[1]);
            assert_eq!(team.by_time, none.by_time);
            assert_eq!(team.by_distance, none.by_distance);
            assert_eq!(team.arrivals, none.arrivals);
            let paths = |r: &TeamRun| r.plans.iter().map(|p| p.path.clone()).collect::<Vec<_>>();
            assert_eq!(paths(team), paths(none));
            assert_eq!(team.waits, 0);
            // One robot driving all the time: total distance is time.
            assert_eq!(team.total_distance, 40);
            assert_eq!(team.by_time, team.by_distance);
        }
    }

    #[test]
    fn readings_arrive_in_time_order_where_the_robot_is() {
        let field = demo_field();
        let opts = options(50, &[3], &[Coordination::Team]);
        let runs = run(&field, &opts, 1, 5, 1, false).expect("runs");
        let r = &runs[0];
        assert!(r.arrivals.len() > 50, "{} readings", r.arrivals.len());
        assert!(
            r.arrivals
                .windows(2)
                .all(|w| (w[0].time, w[0].robot) <= (w[1].time, w[1].robot))
        );
        for a in &r.arrivals {
            // The plan the robot was driving at a.time, and its cell then.
            let plan = r
                .plans
                .iter()
                .rev()
                .find(|p| p.robot == a.robot && p.time < a.time)
                .expect("a plan");
            let cell = plan.path[(a.time - plan.time).min(plan.path.len() - 1)];
            assert_eq!(field.cells[a.plot], cell, "{a:?}");
        }
        let final_samples = r.by_time.last().expect("points").samples;
        assert_eq!(final_samples, opts.protocol.pilots + r.arrivals.len());
    }
}
