//! Tests of the session: incremental updates against a rebuilt GP, all-or-nothing batches,
//! holdout handling, fitting and planning through the session, error locations, the stored
//! configuration format.

use super::*;
use crate::field::{FieldLayout, Heading, Pose, RowsRangesSpec};
use crate::fusion::MeasurementKind;
use crate::plan::{Criterion, PathObservation, PlanRequest, Planner, Strategy};
use crate::work::WorkBudget;
use std::time::Duration;

pub(super) fn config(with_gp: bool) -> FieldConfig {
    let spec = RowsRangesSpec {
        plot_columns: 3,
        ranges: 6,
        alley_every: Some(3),
        alleys_after: None,
    };
    let layout_spec = LayoutSpec::RowsRanges(spec);
    let layout = FieldLayout::from_spec(&layout_spec).unwrap();
    let mut plots = Vec::new();
    for column in 0..3 {
        for range in 1..=6 {
            plots.push(PlotSpec {
                id: format!("c{column}r{range}"),
                cell: layout.plot_position_cell(column, range).unwrap(),
                features: vec![column as f64, range as f64],
                holdout: column == 2 && range == 6,
            });
        }
    }
    FieldConfig {
        name: "test".into(),
        layout: layout_spec,
        features: vec!["column".into(), "range".into()],
        plots,
        noise: NoiseModel {
            static_std: 0.5,
            mobile_std: 2.5,
        },
        gp: with_gp.then(|| GpConfig {
            outputscale: 25.0,
            lengthscales: vec![1.5, 2.0],
            nugget: 0.01,
            mean: MeanSpec::Data,
            ..Default::default()
        }),
        fusion: FusionMode::Precision,
        unit: None,
        traits: Vec::new(),
    }
}

fn truth(plot: usize) -> f64 {
    50.0 + 5.0 * ((plot % 6) as f64).sin() + (plot / 6) as f64
}

#[test]
fn incremental_updates_match_a_rebuilt_gp() {
    let mut s = FieldSession::new(config(true)).unwrap();
    s.apply_readings(&[
        Reading::new(0, MeasurementKind::Static, truth(0)),
        Reading::new(7, MeasurementKind::Mobile, truth(7) + 1.0),
    ])
    .unwrap();
    // plot 7 read again (update), plot 3 new (append)
    s.apply_readings(&[
        Reading::new(7, MeasurementKind::Static, truth(7)),
        Reading::new(3, MeasurementKind::Mobile, truth(3) - 0.5),
    ])
    .unwrap();
    let all: Vec<usize> = (0..s.plot_count()).collect();
    let incremental = s.predict(&all, &WorkBudget::unlimited()).unwrap();
    let mut rebuilt = s.clone();
    rebuilt.set_gp(s.config().gp.clone().unwrap()).unwrap();
    for (a, b) in incremental
        .iter()
        .zip(rebuilt.predict(&all, &WorkBudget::unlimited()).unwrap())
    {
        assert!((a.mean - b.mean).abs() < 1e-8, "{a:?} vs {b:?}");
        assert!((a.variance - b.variance).abs() < 1e-8, "{a:?} vs {b:?}");
    }
    let f7 = s.fused(7).unwrap();
    assert!(f7.variance < 0.25, "static + mobile fuse below sigma_s^2");
}

#[test]
fn a_bad_batch_changes_nothing() {
    let mut s = FieldSession::new(config(true)).unwrap();
    s.apply_readings(&[Reading::new(1, MeasurementKind::Static, 40.0)])
        .unwrap();
    let before = s.predict(&[1, 2], &WorkBudget::unlimited()).unwrap();
    let bad = [
        Reading::new(2, MeasurementKind::Static, 41.0),
        Reading::new(3, MeasurementKind::Mobile, f64::NAN),
    ];
    let err = s.apply_readings(&bad).unwrap_err();
    assert!(
        matches!(
            err,
            SessionError::InvalidReading {
                index: 1,
                member: ReadingMember::Value,
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(s.readings().len(), 1);
    assert!(s.fused(2).is_none());
    assert_eq!(
        s.predict(&[1, 2], &WorkBudget::unlimited()).unwrap(),
        before
    );
    let unknown = [Reading::new(99, MeasurementKind::Static, 1.0)];
    let err = s.apply_readings(&unknown).unwrap_err();
    assert!(
        matches!(
            err,
            SessionError::InvalidReading {
                index: 0,
                member: ReadingMember::PlotId,
                ..
            }
        ),
        "{err:?}"
    );
}

#[test]
fn holdout_readings_are_kept_but_not_modelled() {
    let mut s = FieldSession::new(config(true)).unwrap();
    let holdout = s.plot_index("c2r6").unwrap();
    assert_eq!(s.holdout_plots(), vec![holdout]);
    s.apply_readings(&[Reading::new(holdout, MeasurementKind::Static, 99.0)])
        .unwrap();
    assert_eq!(s.readings().len(), 1);
    assert!(s.fused(holdout).is_none());
}

#[test]
fn an_unfitted_field_says_so() {
    let mut s = FieldSession::new(config(false)).unwrap();
    assert!(!s.is_fitted());
    assert!(matches!(
        s.predict(&[0], &WorkBudget::unlimited()),
        Err(SessionError::NotFitted)
    ));
    let readings: Vec<Reading> = (0..12)
        .map(|p| Reading::new(p, MeasurementKind::Static, truth(p)))
        .collect();
    s.apply_readings(&readings).unwrap();
    let fit = s
        .fit(&FitOptions::default(), &WorkBudget::unlimited())
        .unwrap();
    assert!(fit.log_marginal_likelihood.is_finite());
    let cfg = s.gp_config_from_fit(&fit);
    s.set_gp(cfg).unwrap();
    let p = s.predict(&[13], &WorkBudget::unlimited()).unwrap();
    assert!(p[0].mean.is_finite() && p[0].variance > 0.0);
}

#[test]
fn plans_from_the_top_left_alley() {
    let mut s = FieldSession::new(config(true)).unwrap();
    s.apply_readings(&[Reading::new(0, MeasurementKind::Static, truth(0))])
        .unwrap();
    let plan = s
        .plan(
            &PlanRequest {
                pose: Pose {
                    cell: (0, 0),
                    heading: Heading::S,
                },
                p: 2,
                slack: 2,
                strategy: Strategy::MaxEntropy,
                criterion: Criterion::Entropy,
                selection: crate::plan::Selection::MaxVariance,
                planner: Planner::Auto,
                max_candidates: 100_000,
                time_limit: Duration::from_secs(5),
                seed: 1,
                distance: None,
                measures: Vec::new(),
                weights: Vec::new(),
                window: None,
            },
            &WorkBudget::unlimited(),
        )
        .unwrap();
    assert_eq!(plan.static_plots.len(), 2);
    assert_eq!(plan.path.first(), Some(&(0, 0)));
    assert!(plan.length <= plan.budget);
    assert!(plan.score.is_finite());
}

/// Where a configuration error lies.
fn location(e: &SessionError) -> Option<ConfigLocation> {
    match e {
        SessionError::InvalidConfig { at, .. } | SessionError::Field { at, .. } => Some(*at),
        _ => None,
    }
}

#[test]
fn invalid_configs_point_at_the_field() {
    let plot = |index, member| Some(ConfigLocation::Plot { index, member });
    let mut c = config(true);
    c.plots[4].features.pop();
    let e = FieldSession::new(c).unwrap_err();
    assert_eq!(location(&e), plot(4, PlotMember::Features));
    let mut c = config(true);
    c.plots[5].cell = c.plots[4].cell;
    let e = FieldSession::new(c).unwrap_err();
    assert_eq!(location(&e), plot(5, PlotMember::Cell));
    let mut c = config(true);
    c.gp.as_mut().unwrap().lengthscales = vec![1.0];
    let e = FieldSession::new(c).unwrap_err();
    assert_eq!(
        location(&e),
        Some(ConfigLocation::Gp(GpMember::Lengthscales))
    );
    let mut c = config(true);
    c.noise.mobile_std = 0.0;
    let e = FieldSession::new(c).unwrap_err();
    assert_eq!(
        location(&e),
        Some(ConfigLocation::Noise(NoiseMember::MobileStd))
    );
    let mut c = config(true);
    c.plots[2].id = c.plots[1].id.clone();
    let e = FieldSession::new(c).unwrap_err();
    assert_eq!(location(&e), plot(2, PlotMember::Id));
    let mut c = config(true);
    c.name = " ".into();
    let e = FieldSession::new(c).unwrap_err();
    assert_eq!(location(&e), Some(ConfigLocation::Name));
}

#[test]
fn positions_resolve_to_cells_and_bad_ones_point_at_the_plot() {
    let stored = config(false);
    let mut draft = FieldDraft::from(stored.clone());
    for (p, d) in draft.plots.iter_mut().enumerate() {
        d.cell = None;
        d.position = Some(PlotPosition {
            column: p / 6,
            range: p % 6 + 1,
        });
    }
    let (resolved, _) = FieldConfig::validate(draft.clone(), &ConfigLimits::default()).unwrap();
    assert_eq!(resolved, stored);
    draft.plots[3].position = Some(PlotPosition {
        column: 9,
        range: 1,
    });
    let e = FieldConfig::validate(draft.clone(), &ConfigLimits::default()).unwrap_err();
    assert_eq!(
        location(&e),
        Some(ConfigLocation::Plot {
            index: 3,
            member: PlotMember::Position
        })
    );
    draft.plots[3].cell = Some((1, 0));
    let e = FieldConfig::validate(draft, &ConfigLimits::default()).unwrap_err();
    assert_eq!(
        location(&e),
        Some(ConfigLocation::Plot {
            index: 3,
            member: PlotMember::Whole
        })
    );
}

#[test]
fn the_stored_configuration_reads_back_in_both_formats() {
    let c = config(true);
    let json = c.to_stored_json().unwrap();
    assert_eq!(
        FieldConfig::from_stored_json(FieldConfig::FORMAT, &json).unwrap(),
        c
    );
    // Format 1 carried the grid size beside the same members.
    let mut legacy: serde_json::Value = serde_json::from_str(&json).unwrap();
    legacy["grid"] = serde_json::json!({"height": 8, "width": 5});
    let legacy = legacy.to_string();
    assert_eq!(FieldConfig::from_stored_json(1, &legacy).unwrap(), c);
    assert!(matches!(
        FieldConfig::from_stored_json(3, &json),
        Err(StoredConfigError::UnknownFormat(3))
    ));
}

#[test]
fn a_spent_budget_stops_fit_plan_and_predict() {
    let mut s = FieldSession::new(config(true)).unwrap();
    let readings: Vec<Reading> = (0..12)
        .map(|p| Reading::new(p, MeasurementKind::Static, truth(p)))
        .collect();
    s.apply_readings(&readings).unwrap();
    assert_eq!(s.observation_count(), 12);
    let cancelled = WorkBudget::unlimited();
    cancelled.cancel();
    let expired = WorkBudget::until(std::time::Instant::now());
    for budget in [&cancelled, &expired] {
        assert!(matches!(
            s.fit(&FitOptions::default(), budget),
            Err(SessionError::Interrupted { .. })
        ));
        assert!(matches!(
            s.predict(&[0, 1], budget),
            Err(SessionError::Interrupted { .. })
        ));
        let request = PlanRequest::new(Pose::new((0, 0), Heading::S), 2, 2);
        assert!(matches!(
            s.plan(&request, budget),
            Err(SessionError::Plan(
                PlanError::Cancelled { .. } | PlanError::TimeLimit { .. }
            ))
        ));
    }
    // The same calls with time to spare answer.
    let ample = WorkBudget::within(Duration::from_secs(60));
    assert!(s.fit(&FitOptions::default(), &ample).is_ok());
    assert_eq!(s.predict(&[0, 1], &ample).unwrap().len(), 2);
    let request = PlanRequest::new(Pose::new((0, 0), Heading::S), 2, 2);
    assert!(s.plan(&request, &ample).unwrap().complete);
}

#[test]
fn estimates_grow_with_the_work() {
    let mut s = FieldSession::new(config(true)).unwrap();
    let request = |p| PlanRequest::new(Pose::new((0, 0), Heading::S), p, 2);
    let empty_fit = s.fit_bytes();
    let small = s.plan_bytes(&request(1));
    assert!(s.plan_bytes(&request(4)) > small);
    let readings: Vec<Reading> = (0..12)
        .map(|p| Reading::new(p, MeasurementKind::Static, truth(p)))
        .collect();
    s.apply_readings(&readings).unwrap();
    assert_eq!(s.fit_bytes(), 12 * 12 * 32);
    assert!(s.fit_bytes() > empty_fit);
    assert!(s.predict_bytes(100) > s.predict_bytes(1));
    let naive = |distance| PlanRequest {
        strategy: Strategy::NaiveMobile,
        distance: Some(distance),
        ..request(1)
    };
    // Beyond the field's own bound the estimate stops growing (the planner refuses it).
    assert!(s.plan_bytes(&naive(50)) > s.plan_bytes(&naive(10)));
    assert_eq!(s.plan_bytes(&naive(1 << 40)), s.plan_bytes(&naive(1 << 30)));
}

#[test]
fn the_edges_of_the_accepted_ranges_stay_computable() {
    for (outputscale, lengthscales, nugget, std) in [
        (1e-12, vec![1e-12, 1e12], 0.0, 1e-300),
        (1e24, vec![1e12, 1e12], 0.0, 1e-300),
        (1e24, vec![1e-12, 1e-12], 1e24, 1e12),
    ] {
        let mut cfg = config(true);
        cfg.gp = Some(GpConfig {
            outputscale,
            lengthscales,
            nugget,
            mean: MeanSpec::Data,
            ..Default::default()
        });
        cfg.noise = NoiseModel {
            static_std: std,
            mobile_std: std,
        };
        // Two plots with identical features make an exactly singular kernel matrix.
        cfg.plots[1].features = cfg.plots[0].features.clone();
        let mut s = FieldSession::new(cfg).unwrap();
        let readings: Vec<Reading> = (0..6)
            .map(|p| Reading::new(p, MeasurementKind::Static, truth(p)))
            .chain([Reading::new(1, MeasurementKind::Mobile, truth(1) + 1.0)])
            .collect();
        s.apply_readings(&readings).unwrap();
        let all: Vec<usize> = (0..s.plot_count()).collect();
        for p in s.predict(&all, &WorkBudget::unlimited()).unwrap() {
            assert!(p.mean.is_finite() && p.variance.is_finite(), "{p:?}");
        }
        let request = PlanRequest::new(Pose::new((0, 0), Heading::S), 2, 2);
        match s.plan(&request, &WorkBudget::unlimited()) {
            Ok(plan) => assert!(plan.score.is_finite()),
            // Zero mobile noise and nugget: refused with a reason (a 422), never a failure.
            Err(SessionError::Plan(PlanError::InvalidRequest { .. })) => assert_eq!(nugget, 0.0),
            Err(e) => panic!("{e}"),
        }
    }
}

#[test]
fn conditioning_on_pending_observations_excludes_their_static_plots() {
    let mut s = FieldSession::new(config(true)).unwrap();
    s.apply_readings(&[Reading::new(0, MeasurementKind::Static, truth(0))])
        .unwrap();
    let mut request = PlanRequest::new(Pose::new((0, 0), Heading::S), 2, 2);
    request.planner = Planner::Exact;
    let budget = WorkBudget::unlimited();
    let alone = s.plan(&request, &budget).unwrap();
    let given = s
        .plan_conditioned(&request, &alone.observations, &budget)
        .unwrap();
    assert!(
        given
            .static_plots
            .iter()
            .all(|p| !alone.static_plots.contains(p)),
        "{alone:?} / {given:?}"
    );
    // Pending observations of holdout plots (c2r6 is plot 17) or of no plot change nothing.
    let ignored = [
        PathObservation {
            plot: 17,
            kind: MeasurementKind::Static,
        },
        PathObservation {
            plot: 99,
            kind: MeasurementKind::Mobile,
        },
    ];
    let same = s.plan_conditioned(&request, &ignored, &budget).unwrap();
    assert_eq!(same.static_plots, alone.static_plots);
    assert_eq!(same.path, alone.path);
    assert_eq!(same.score, alone.score);
    // The conditioned copy of the GP counts in the memory estimate.
    let pending = alone.observations.len();
    assert!(s.plan_bytes_conditioned(&request, pending) > s.plan_bytes(&request));
    assert_eq!(
        s.plan_bytes_conditioned(&request, 0),
        s.plan_bytes(&request)
    );
}

#[test]
fn corridor_segments_are_the_plot_columns_between_alleys() {
    use super::corridors::{Corridors, without_cells};
    let s = FieldSession::new(config(true)).unwrap();
    let corridors = Corridors::of(s.field());
    // 3 plot columns, alleys before range 1, after range 3 and after range 6: 2 runs each.
    assert_eq!(corridors.len(), 6);
    for segment in 0..corridors.len() {
        let cells = corridors.cells(segment);
        assert_eq!(cells.len(), 3, "{cells:?}");
        assert!(cells.iter().all(|&c| s.field().plot_at(c).is_some()));
    }
    assert_eq!(corridors.segment_at((0, 0)), None, "alleys are shared");
    let first = corridors.segment_at(s.field().plot_cell(0)).unwrap();
    assert_eq!(corridors.segment_at(s.field().plot_cell(2)), Some(first));
    assert_ne!(corridors.segment_at(s.field().plot_cell(3)), Some(first));
    // Blocking a segment leaves a field without its plots, indices mapped back.
    let blocked = corridors.cells(first).iter().copied().collect();
    let (sub, kept) = without_cells(s.field(), &blocked).unwrap();
    assert_eq!(sub.plot_count(), s.plot_count() - 3);
    assert!(
        kept.iter()
            .all(|&p| !blocked.contains(&s.field().plot_cell(p)))
    );
    // A plan for a team avoids the reserved segment and measures none of its plots.
    let mut request = PlanRequest::new(Pose::new((0, 2), Heading::S), 2, 4);
    request.planner = Planner::Exact;
    let team = TeamConstraints {
        pending: Vec::new(),
        pending_traits: Vec::new(),
        reserved: vec![s.field().plot_cell(1)],
        anchors: Vec::new(),
    };
    let plan = s
        .plan_for_team(&request, &team, &WorkBudget::unlimited())
        .unwrap();
    assert!(plan.path.iter().all(|c| !blocked.contains(c)), "{plan:?}");
    assert!(plan.observations.iter().all(|o| o.plot > 2), "{plan:?}");
    let inside = Pose::new(s.field().plot_cell(1), Heading::S);
    let refused = s.plan_for_team(
        &PlanRequest::new(inside, 1, 0),
        &team,
        &WorkBudget::unlimited(),
    );
    assert!(
        matches!(refused, Err(SessionError::CorridorsReserved(_))),
        "{refused:?}"
    );
}

#[test]
fn the_remaining_path_starts_at_the_last_measured_observation() {
    let s = FieldSession::new(config(true)).unwrap();
    // Down plot column 0 from the top alley: c0r1, c0r2, c0r3 are the observations.
    let path = vec![(0, 0), (1, 0), (2, 0), (3, 0), (4, 0)];
    assert_eq!(s.remaining_path(&path, &[false, false, false]), &path[..]);
    assert_eq!(s.remaining_path(&path, &[true, false, false]), &path[1..]);
    assert_eq!(s.remaining_path(&path, &[true, true, false]), &path[2..]);
    // Out of order: the first pending one decides (the safe side).
    assert_eq!(s.remaining_path(&path, &[true, false, true]), &path[1..]);
    assert_eq!(s.remaining_path(&path, &[true, true, true]), &path[4..]);
}

#[test]
fn a_team_plan_takes_its_static_plots_from_its_territory() {
    use crate::field::distances_from;
    let mut s = FieldSession::new(config(true)).unwrap();
    // Plot column 0 is measured: alone, the most informative plots lie in column 2.
    let readings: Vec<Reading> = (0..6)
        .map(|p| Reading::new(p, MeasurementKind::Static, truth(p)))
        .collect();
    s.apply_readings(&readings).unwrap();
    let pose = Pose::new((0, 0), Heading::S);
    let other = Pose::new((0, 4), Heading::S);
    let layout = s.field().layout();
    let (mine, theirs) = (distances_from(layout, pose), distances_from(layout, other));
    let nearer = |p: usize| {
        let cell = s.field().plot_cell(p);
        mine.min_over_headings(cell) <= theirs.min_over_headings(cell)
    };
    let mut request = PlanRequest::new(pose, 3, 4);
    request.planner = Planner::Exact;
    let budget = WorkBudget::unlimited();
    let alone = s.plan(&request, &budget).unwrap();
    assert!(alone.static_plots.iter().any(|&p| !nearer(p)), "{alone:?}");
    let team = TeamConstraints {
        anchors: vec![other],
        ..TeamConstraints::default()
    };
    let plan = s.plan_for_team(&request, &team, &budget).unwrap();
    assert!(plan.static_plots.iter().all(|&p| nearer(p)), "{plan:?}");
    // Equal to planning alone with the plots outside the territory taken.
    let outside: Vec<usize> = (6..s.plot_count()).filter(|&p| !nearer(p)).collect();
    assert!(!outside.is_empty());
    let mut has_static = s.has_static.clone();
    for &p in &outside {
        has_static[p] = true;
    }
    let gp = &s.gps[0];
    let (static_var, mobile_var) = (0.25, 6.25);
    let model = crate::plan::PlanModel {
        gp,
        plot_features: s.features.as_ref(),
        holdout: &s.holdout,
        has_static: &has_static,
        static_var,
        mobile_var,
        traits: None,
    };
    let direct = crate::plan::plan_next_within(s.field(), &model, &request, &budget).unwrap();
    assert_eq!(plan.static_plots, direct.static_plots);
    assert_eq!(plan.path, direct.path);
    // A territory with fewer eligible plots than p leaves the whole field.
    let inside = (6..s.plot_count())
        .filter(|&p| nearer(p) && !s.holdout[p])
        .count();
    let mut wide = request.clone();
    wide.p = inside + 1;
    let plan = s.plan_for_team(&wide, &team, &budget).unwrap();
    assert_eq!(plan.static_plots.len(), inside + 1);
    assert!(plan.static_plots.iter().any(|&p| !nearer(p)), "{plan:?}");
}

fn three_traits() -> Vec<TraitSpec> {
    let spec = |name: &str, noise: Option<NoiseModel>| TraitSpec {
        name: name.into(),
        unit: None,
        noise,
    };
    vec![
        spec("height", None),
        spec(
            "width",
            Some(NoiseModel {
                static_std: 0.1,
                mobile_std: 0.2,
            }),
        ),
        spec("count", None),
    ]
}

#[test]
fn readings_fuse_per_plot_and_trait_into_one_gp_per_trait() {
    let mut c = config(true);
    c.traits = three_traits();
    let mut s = FieldSession::new(c).unwrap();
    assert_eq!(s.trait_count(), 3);
    let of = |plot, trait_index, value| Reading {
        trait_index,
        ..Reading::new(plot, MeasurementKind::Static, value)
    };
    s.apply_readings(&[of(0, 0, 10.0), of(0, 1, 2.0), of(1, 1, 3.0), of(0, 1, 4.0)])
        .unwrap();
    // Each (plot, trait) fuses alone, with the trait's own noise when it has one.
    assert_eq!(s.fused_trait(0, 0).map(|f| f.value), Some(10.0));
    assert_eq!(s.fused_trait(0, 0).map(|f| f.variance), Some(0.25));
    let width = s.fused_trait(0, 1).unwrap();
    assert!((width.value - 3.0).abs() < 1e-12);
    assert!((width.variance - 0.01 / 2.0).abs() < 1e-15);
    assert!(s.fused_trait(0, 2).is_none() && s.fused_trait(1, 0).is_none());
    assert!(s.fused_trait(0, 3).is_none(), "no such trait");
    assert_eq!(s.fused(0), s.fused_trait(0, 0));
    // One GP per trait: height at plot 0, width at plots 0 and 1, no count yet.
    assert_eq!((s.gp_observations(), s.observation_count()), (3, 2));
    assert_eq!(s.reading_counts().observed_plots, 2);
    let err = s
        .apply_readings(&[of(2, 0, 1.0), of(2, 3, 1.0)])
        .unwrap_err();
    assert!(
        matches!(
            err,
            SessionError::InvalidReading {
                index: 1,
                member: ReadingMember::Trait,
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(s.readings().len(), 4, "the bad batch changed nothing");
}

#[test]
fn a_reading_names_a_trait_of_the_field() {
    let one = config(false);
    assert_eq!(one.trait_index(None), Ok(0));
    assert_eq!(one.trait_index(Some(DEFAULT_TRAIT)), Ok(0));
    assert_eq!(
        one.trait_index(Some("height")).unwrap_err().member,
        ReadingMember::Trait
    );
    let mut many = config(false);
    many.traits = three_traits();
    assert_eq!(many.trait_index(Some("count")), Ok(2));
    let missing = many.trait_index(None).unwrap_err();
    assert!(missing.reason.contains("required"), "{missing}");
    assert!(many.trait_index(Some("value")).is_err());
}

#[test]
fn invalid_traits_point_at_the_trait() {
    let cases: [(Vec<TraitSpec>, ConfigLocation); 4] = [
        (Vec::new(), ConfigLocation::Traits),
        (
            vec![TraitSpec::default_trait(); MAX_TRAITS + 1],
            ConfigLocation::Traits,
        ),
        (
            {
                let mut t = three_traits();
                t[2].name = "height".into();
                t
            },
            ConfigLocation::Trait {
                index: 2,
                member: TraitMember::Name,
            },
        ),
        (
            {
                let mut t = three_traits();
                t[1].noise = Some(NoiseModel {
                    static_std: 1.0,
                    mobile_std: f64::NAN,
                });
                t
            },
            ConfigLocation::Trait {
                index: 1,
                member: TraitMember::Noise(NoiseMember::MobileStd),
            },
        ),
    ];
    for (traits, at) in cases {
        let mut draft = FieldDraft::from(config(false));
        draft.traits = Some(traits);
        let err = FieldConfig::validate(draft, &ConfigLimits::default()).unwrap_err();
        assert!(
            matches!(&err, SessionError::InvalidConfig { at: got, .. } if *got == at),
            "{err:?} is not at {at:?}"
        );
    }
}

#[test]
fn a_field_without_traits_stores_no_traits_member_and_reads_back() {
    let c = config(true);
    let json = c.to_stored_json().unwrap();
    assert!(!json.contains("traits"), "{json}");
    let mut many = c.clone();
    many.traits = three_traits();
    let back = FieldConfig::from_stored_json(FieldConfig::FORMAT, &many.to_stored_json().unwrap());
    assert_eq!(back.unwrap(), many);
    assert_eq!(c.trait_specs().as_ref(), [TraitSpec::default_trait()]);
}

/// A multi-task field with B = I predicts each trait as the independent model with the same
/// hyperparameters; with B correlated, a trait's posterior moves with the other traits' data.
#[test]
fn the_multitask_model_with_identity_b_is_the_independent_model() {
    let mut c = config(true);
    c.traits = three_traits();
    let readings: Vec<Reading> = (0..15)
        .flat_map(|p| {
            (0..3)
                .filter(move |t| (p + t) % 2 == 0)
                .map(move |t| Reading {
                    trait_index: t,
                    ..Reading::new(p, MeasurementKind::Static, truth(p) * (t + 1) as f64)
                })
        })
        .collect();
    let mut independent = FieldSession::new(c.clone()).unwrap();
    independent.apply_readings(&readings).unwrap();
    let gp = c.gp.as_mut().unwrap();
    gp.model = GpModelKind::Multitask;
    let mut multitask = FieldSession::new(c.clone()).unwrap();
    multitask.apply_readings(&readings[..7]).unwrap();
    multitask.apply_readings(&readings[7..]).unwrap();
    let all: Vec<usize> = (0..multitask.plot_count()).collect();
    let budget = WorkBudget::unlimited();
    for t in 0..3 {
        let a = independent.predict_trait(&all, t, &budget).unwrap();
        let b = multitask.predict_trait(&all, t, &budget).unwrap();
        for (a, b) in a.iter().zip(&b) {
            assert!((a.mean - b.mean).abs() < 1e-8, "trait {t}: {a:?} vs {b:?}");
            assert!(
                (a.variance - b.variance).abs() < 1e-8,
                "trait {t}: {a:?} vs {b:?}"
            );
        }
    }
    // Correlated traits: plot 16's width is unread, its height is; the height pulls it.
    let mut correlated = c;
    correlated.gp.as_mut().unwrap().coregionalization = Some(vec![
        vec![1.0, 0.9, 0.0],
        vec![0.9, 1.0, 0.0],
        vec![0.0, 0.0, 1.0],
    ]);
    let mut s = FieldSession::new(correlated).unwrap();
    s.apply_readings(&readings).unwrap();
    let before = s.predict_trait(&[16], 1, &budget).unwrap()[0];
    s.apply_readings(&[Reading::new(16, MeasurementKind::Static, 500.0)])
        .unwrap();
    let after = s.predict_trait(&[16], 1, &budget).unwrap()[0];
    assert!(after.mean > before.mean + 1.0, "{before:?} -> {after:?}");
    assert!(after.variance < before.variance, "{before:?} -> {after:?}");
}

#[test]
fn multitask_members_are_checked_where_they_lie() {
    let at = |member| ConfigLocation::Gp(member);
    type Case = (Option<Vec<Vec<f64>>>, Option<usize>, ConfigLocation);
    let cases: [Case; 4] = [
        (
            Some(vec![vec![1.0; 3]; 2]),
            None,
            at(GpMember::Coregionalization),
        ),
        (
            Some(vec![
                vec![1.0, 0.0, 0.0],
                vec![0.0, 1.0],
                vec![0.0, 0.0, 1.0],
            ]),
            None,
            at(GpMember::CoregionalizationRow(1)),
        ),
        (
            Some(vec![
                vec![1.0, 2.0, 0.0],
                vec![2.0, 1.0, 0.0],
                vec![0.0, 0.0, 1.0],
            ]),
            None,
            at(GpMember::Coregionalization),
        ),
        (None, Some(4), at(GpMember::Rank)),
    ];
    for (b, rank, location) in cases {
        let mut draft = FieldDraft::from(config(true));
        draft.traits = Some(three_traits());
        let gp = draft.gp.as_mut().unwrap();
        gp.model = GpModelKind::Multitask;
        gp.coregionalization = b;
        gp.rank = rank;
        let err = FieldConfig::validate(draft, &ConfigLimits::default()).unwrap_err();
        assert!(
            matches!(&err, SessionError::InvalidConfig { at, .. } if *at == location),
            "{err:?} is not at {location:?}"
        );
    }
    let mut draft = FieldDraft::from(config(true));
    draft.gp.as_mut().unwrap().rank = Some(1);
    let err = FieldConfig::validate(draft, &ConfigLimits::default()).unwrap_err();
    assert!(
        matches!(&err, SessionError::InvalidConfig { at, .. } if *at == ConfigLocation::Gp(GpMember::Rank)),
        "only the multitask model takes a rank: {err:?}"
    );
}

/// On a field of one trait the multi-task model (B = [[b]]) is today's GP with outputscale s b.
#[test]
fn a_one_trait_multitask_field_is_the_single_trait_gp() {
    let readings: Vec<Reading> = (0..17)
        .map(|p| Reading::new(p, MeasurementKind::Mobile, truth(p)))
        .chain([Reading::new(3, MeasurementKind::Static, truth(3) + 0.5)])
        .collect();
    let mut single = config(true);
    single.gp.as_mut().unwrap().outputscale = 25.0 * 2.5;
    let mut one = FieldSession::new(single).unwrap();
    one.apply_readings(&readings).unwrap();
    let mut c = config(true);
    let gp = c.gp.as_mut().unwrap();
    gp.model = GpModelKind::Multitask;
    gp.coregionalization = Some(vec![vec![2.5]]);
    let mut mt = FieldSession::new(c).unwrap();
    mt.apply_readings(&readings[..5]).unwrap();
    mt.apply_readings(&readings[5..]).unwrap();
    let all: Vec<usize> = (0..mt.plot_count()).collect();
    let budget = WorkBudget::unlimited();
    let (a, b) = (
        one.predict(&all, &budget).unwrap(),
        mt.predict(&all, &budget).unwrap(),
    );
    for (a, b) in a.iter().zip(&b) {
        let close = |x: f64, y: f64| (x - y).abs() <= 1e-9 * (1.0 + x.abs());
        assert!(
            close(a.mean, b.mean) && close(a.variance, b.variance),
            "{a:?} vs {b:?}"
        );
    }
}

#[test]
fn a_plot_is_a_static_candidate_until_every_measured_trait_has_a_static_reading() {
    let mut c = config(true);
    c.traits = three_traits();
    let mut s = FieldSession::new(c).unwrap();
    let n = s.plot_count();
    // Every plot has a static height; plot 0 a static width too.
    let mut readings: Vec<Reading> = (0..n)
        .map(|p| Reading::new(p, MeasurementKind::Static, truth(p)))
        .collect();
    readings.push(Reading {
        trait_index: 1,
        ..Reading::new(0, MeasurementKind::Static, 1.0)
    });
    s.apply_readings(&readings).unwrap();
    let req = |measures: Vec<usize>, p: usize| PlanRequest {
        measures,
        ..PlanRequest::new(Pose::new((0, 0), Heading::S), p, 2)
    };
    let budget = WorkBudget::unlimited();
    let err = s.plan(&req(vec![0], 1), &budget).unwrap_err();
    assert!(
        matches!(
            err,
            SessionError::Plan(PlanError::NotEnoughPlots { eligible: 0, .. })
        ),
        "{err:?}"
    );
    // Widths and counts are still to be read statically almost everywhere.
    for measures in [vec![1], vec![0, 1], vec![]] {
        let plan = s.plan(&req(measures.clone(), 2), &budget).unwrap();
        assert_eq!(plan.static_plots.len(), 2, "{measures:?}");
        assert!(!plan.static_plots.contains(&0), "plot 0 has its width");
        assert!(plan.score.is_finite());
    }
    let err = s.plan(&req(vec![0, 3], 1), &budget).unwrap_err();
    assert!(
        matches!(err, SessionError::Plan(PlanError::InvalidRequest { .. })),
        "{err:?}"
    );
    let weighted = PlanRequest {
        weights: vec![1.0],
        ..req(vec![0, 1], 1)
    };
    let err = s.plan(&weighted, &budget).unwrap_err();
    assert!(
        matches!(err, SessionError::Plan(PlanError::InvalidRequest { .. })),
        "{err:?}"
    );
}

#[test]
fn other_robots_pending_readings_condition_only_the_traits_their_plans_read() {
    let mut c = config(true);
    c.traits = three_traits();
    let mut s = FieldSession::new(c).unwrap();
    let readings: Vec<Reading> = [0, 7, 14]
        .iter()
        .flat_map(|&p| {
            (0..3).map(move |t| Reading {
                trait_index: t,
                ..Reading::new(p, MeasurementKind::Static, truth(p))
            })
        })
        .collect();
    s.apply_readings(&readings).unwrap();
    let obs = |plot, kind| PathObservation { plot, kind };
    let few = vec![obs(5, MeasurementKind::Static)];
    let more = vec![
        obs(5, MeasurementKind::Static),
        obs(4, MeasurementKind::Mobile),
        obs(3, MeasurementKind::Mobile),
    ];
    let req = PlanRequest {
        measures: vec![0],
        ..PlanRequest::new(Pose::new((0, 0), Heading::S), 2, 2)
    };
    let plan = |pending: &Vec<PathObservation>, reads: Vec<usize>| {
        let team = TeamConstraints {
            pending_traits: vec![reads; pending.len()],
            pending: pending.clone(),
            ..TeamConstraints::default()
        };
        s.plan_for_team(&req, &team, &WorkBudget::unlimited())
            .unwrap()
    };
    // Readings of the width say nothing about the height (independent model): the mobile
    // ones change nothing; the static one only takes its plot out of the batch.
    let (a, b) = (plan(&few, vec![1]), plan(&more, vec![1]));
    assert_eq!((&a.static_plots, &a.path), (&b.static_plots, &b.path));
    assert_eq!(a.score, b.score);
    assert!(!a.static_plots.contains(&5));
    // Readings of the height do.
    let (c, d) = (plan(&few, vec![0]), plan(&more, vec![0]));
    assert!(c.score != d.score, "{} {}", c.score, d.score);
    // No list: every trait.
    let e = plan(&more, Vec::new());
    assert_eq!(e.score, d.score);
}
