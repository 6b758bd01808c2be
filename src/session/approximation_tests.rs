//! Tests of the field's choice of GP (`gp.approximation`) and of plans on an approximated field:
//! `auto` switches at its bound and says so, the Vecchia field predicts close to the exact one,
//! fits with the Vecchia likelihood, and plans from a window around the robot with a local
//! exact GP (alone and conditioned on other robots' pending observations).

use super::*;
use crate::field::{FieldLayout, Heading, Pose, RowsRangesSpec, distances_from};
use crate::fusion::MeasurementKind;
use crate::gp::vecchia::VecchiaOptions;
use crate::plan::{PathObservation, PlanRequest};
use crate::work::WorkBudget;

/// A `columns` x `ranges` rows_ranges field, features (column, range), with hyperparameters
/// under `approximation`.
fn grid_config(columns: usize, ranges: usize, approximation: Approximation) -> FieldConfig {
    let spec = RowsRangesSpec {
        plot_columns: columns,
        ranges,
        alley_every: Some(10),
        alleys_after: None,
    };
    let layout_spec = LayoutSpec::RowsRanges(spec);
    let layout = FieldLayout::from_spec(&layout_spec).unwrap();
    let mut plots = Vec::new();
    for column in 0..columns {
        for range in 1..=ranges {
            plots.push(PlotSpec {
                id: format!("c{column}r{range}"),
                cell: layout.plot_position_cell(column, range).unwrap(),
                features: vec![column as f64, range as f64],
                holdout: false,
            });
        }
    }
    FieldConfig {
        name: "large".into(),
        layout: layout_spec,
        plots,
        gp: Some(GpConfig {
            outputscale: 25.0,
            lengthscales: vec![4.0, 6.0],
            nugget: 0.01,
            mean: MeanSpec::Data,
            approximation,
            ..Default::default()
        }),
        ..super::tests::config(false)
    }
}

fn smooth_truth(features: &[f64]) -> f64 {
    100.0 + 4.0 * (features[0] / 5.0).sin() + 3.0 * (features[1] / 7.0).cos()
}

/// A static reading of every `every`-th plot, from plot `offset`.
fn readings(s: &FieldSession, every: usize, offset: usize) -> Vec<Reading> {
    (offset..s.plot_count())
        .step_by(every)
        .map(|p| {
            let f = &s.config().plots[p].features;
            Reading::new(p, MeasurementKind::Static, smooth_truth(f))
        })
        .collect()
}

#[test]
fn auto_switches_to_vecchia_past_its_bound_and_predicts_close_to_exact() {
    let mut s = FieldSession::new(grid_config(30, 40, Approximation::Auto)).unwrap();
    assert_eq!(s.approximation_in_use(), Approximation::Exact);
    // 1,200 plots, every second one read: 600 observations, the bound, stays exact.
    s.apply_readings(&readings(&s, 2, 0)).unwrap();
    assert_eq!(s.observation_count(), AUTO_EXACT_MAX_OBSERVATIONS);
    assert_eq!(s.approximation_in_use(), Approximation::Exact);
    let all: Vec<usize> = (0..s.plot_count()).collect();
    let budget = WorkBudget::unlimited();
    let exact = s.predict(&all, &budget).unwrap();
    // One more observation: Vecchia, rebuilt on the same data plus the one.
    s.apply_readings(&[Reading::new(1, MeasurementKind::Static, 100.0)])
        .unwrap();
    assert_eq!(s.approximation_in_use(), Approximation::Vecchia);
    assert!(s.is_fitted());
    assert_eq!(s.gp_observations(), AUTO_EXACT_MAX_OBSERVATIONS + 1);
    let approx = s.predict(&all, &budget).unwrap();
    let mut forced = s.clone();
    let mut gp = s.config().gp.clone().unwrap();
    gp.approximation = Approximation::Exact;
    forced.set_gp(gp).unwrap();
    assert_eq!(forced.approximation_in_use(), Approximation::Exact);
    let exact_now = forced.predict(&all, &budget).unwrap();
    let mean_gap = |a: &[Prediction], b: &[Prediction]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (x.mean - y.mean).abs())
            .sum::<f64>()
            / a.len() as f64
    };
    // The one extra reading moves the exact means a little; the approximation stays as close.
    let gap = mean_gap(&approx, &exact_now);
    assert!(gap < 0.05, "mean gap {gap}");
    assert!(mean_gap(&exact, &exact_now) < 0.5);
    for (a, e) in approx.iter().zip(&exact_now) {
        assert!(a.variance.is_finite() && a.variance >= 0.0);
        // Fewer conditioning observations never lower a variance (up to rounding).
        assert!(a.variance >= e.variance - 1e-6, "{a:?} vs {e:?}");
    }
}

/// Two traits, a and b.
fn two_traits() -> Vec<TraitSpec> {
    ["a", "b"]
        .map(|name| TraitSpec {
            name: name.into(),
            ..TraitSpec::default_trait()
        })
        .to_vec()
}

#[test]
fn the_vecchia_setting_is_refused_on_a_trait() {
    let mut cfg = grid_config(3, 4, Approximation::Auto);
    cfg.traits = two_traits();
    let gp = cfg.gp.as_mut().unwrap();
    let own = GpConfig {
        approximation: Approximation::Exact,
        ..gp.clone()
    };
    gp.traits.insert("b".into(), own);
    let err = FieldSession::new(cfg).unwrap_err();
    assert!(
        matches!(
            err,
            SessionError::InvalidConfig {
                at: ConfigLocation::TraitGp {
                    index: 1,
                    member: GpMember::Approximation
                },
                ..
            }
        ),
        "{err:?}"
    );
    assert_eq!(
        Approximation::Auto.resolve(AUTO_EXACT_MAX_PLOTS + 1, 0),
        Approximation::Vecchia
    );
}

#[test]
fn a_multitask_field_on_the_approximation_fits_predicts_and_plans() {
    // 30 x 30 plots; trait a at every second plot, b at every fourth: 450 + 225 observations.
    let mut cfg = grid_config(30, 30, Approximation::Vecchia);
    cfg.traits = two_traits();
    let gp = cfg.gp.as_mut().unwrap();
    gp.model = GpModelKind::Multitask;
    gp.coregionalization = Some(vec![vec![1.0, 0.8], vec![0.8, 1.0]]);
    let mut s = FieldSession::new(cfg).unwrap();
    let mut batch = readings(&s, 2, 0);
    batch.extend(readings(&s, 4, 1).into_iter().map(|r| Reading {
        trait_index: 1,
        value: 0.5 * r.value,
        ..r
    }));
    s.apply_readings(&batch).unwrap();
    assert_eq!(s.observation_count(), 450);
    assert_eq!(s.approximation_in_use(), Approximation::Vecchia);
    assert!(s.mt.is_none() && s.gps.is_empty());
    assert_eq!(s.mt_vecchia.as_ref().map(|gp| gp.len()), Some(675));
    let all: Vec<usize> = (0..s.plot_count()).collect();
    let budget = WorkBudget::unlimited();
    let mut forced = s.clone();
    let mut gp = s.config().gp.clone().unwrap();
    gp.approximation = Approximation::Exact;
    forced.set_gp(gp).unwrap();
    assert!(forced.mt.is_some() && forced.mt_vecchia.is_none());
    // auto counts the largest trait (450): exact, as before the multitask approximation
    let mut auto = forced.clone();
    let mut gp = s.config().gp.clone().unwrap();
    gp.approximation = Approximation::Auto;
    auto.set_gp(gp).unwrap();
    assert_eq!(auto.approximation_in_use(), Approximation::Exact);
    for t in 0..2 {
        let approx = s.predict_trait(&all, t, &budget).unwrap();
        let exact = forced.predict_trait(&all, t, &budget).unwrap();
        let gap = (approx.iter().zip(&exact))
            .map(|(a, e)| (a.mean - e.mean).abs())
            .sum::<f64>()
            / all.len() as f64;
        assert!(gap < 0.05, "trait {t}: mean gap {gap}");
        for (a, e) in approx.iter().zip(&exact) {
            // A tile conditions on some of the observations: never a lower variance.
            assert!(a.variance >= e.variance - 1e-6, "{a:?} vs {e:?}");
        }
    }
    // The fit runs on the Vecchia likelihood and keeps the field's setting.
    let opts = FitOptions {
        restarts: 1,
        max_iterations: 5,
        ..FitOptions::default()
    };
    let (gp, lml, _) = s
        .fit_model(GpModelKind::Multitask, Some(1), &opts, &budget)
        .unwrap();
    assert!(lml.is_finite());
    assert_eq!(gp.approximation, Approximation::Vecchia);
    s.set_gp(gp).unwrap();
    assert!(s.mt_vecchia.is_some());
    // A plan reads the window's local exact multitask GP (at most the cap in all).
    let request = PlanRequest::new(Pose::new((0, 0), Heading::E), 2, 2);
    let plan = s.plan(&request, &budget).unwrap();
    assert_eq!(plan.static_plots.len(), 2);
    assert!(plan.score.is_finite());
    let window = s
        .restrict_to_window(&mut s.has_static.clone(), &request)
        .unwrap();
    let local = s.local_model(&window, &budget).unwrap();
    let mt = local.mt.expect("a local multitask GP");
    assert!(mt.len() <= PLAN_WINDOW_OBSERVATIONS && !mt.is_empty());
    assert_eq!(
        local.gps.len(),
        2,
        "the marginals, for the planner's one-trait checks"
    );
}

#[test]
fn a_vecchia_field_fits_with_the_vecchia_likelihood_and_keeps_its_setting() {
    let mut s = FieldSession::new(grid_config(10, 20, Approximation::Vecchia)).unwrap();
    s.apply_readings(&readings(&s, 3, 1)).unwrap();
    let opts = FitOptions {
        restarts: 0,
        max_iterations: 30,
        ..FitOptions::default()
    };
    let fit = s.fit(&opts, &WorkBudget::unlimited()).unwrap();
    assert!(fit.log_marginal_likelihood.is_finite());
    let gp = s.gp_config_from_fit(&fit);
    assert_eq!(gp.approximation, Approximation::Vecchia);
    let before = s.approx[0].log_marginal_likelihood();
    s.set_gp(gp).unwrap();
    assert_eq!(s.approximation_in_use(), Approximation::Vecchia);
    // The fitted hyperparameters are likelier than the configured ones under the field's own
    // Vecchia likelihood (its conditioning sets chosen under them, not the fit's last stage's).
    let after = s.approx[0].log_marginal_likelihood();
    assert!(after > before, "{after} <= {before}");
}

#[test]
fn a_plan_on_an_approximated_field_picks_its_plots_near_the_robot() {
    // 60 x 40 plots: 2,400, more than the window.
    let mut s = FieldSession::new(grid_config(60, 40, Approximation::Vecchia)).unwrap();
    s.apply_readings(&readings(&s, 7, 3)).unwrap();
    let pose = Pose::new((0, 0), Heading::E);
    let request = PlanRequest::new(pose, 3, 3);
    let budget = WorkBudget::unlimited();
    let plan = s.plan(&request, &budget).unwrap();
    assert_eq!(plan.static_plots.len(), 3);
    assert!(plan.score.is_finite() && plan.length <= plan.budget);
    // The window: the PLAN_WINDOW_PLOTS eligible plots nearest by corridor distance.
    let d = distances_from(s.field().layout(), pose);
    let dist = |p: usize| d.min_over_headings(s.field().plot_cells()[p]).unwrap();
    let mut eligible: Vec<usize> = (0..s.plot_count())
        .filter(|&p| !s.has_static[p])
        .map(dist)
        .collect();
    eligible.sort_unstable();
    let edge = eligible[PLAN_WINDOW_PLOTS - 1];
    for &p in &plan.static_plots {
        assert!(!s.has_static[p]);
        assert!(
            dist(p) <= edge,
            "plot {p} at {} beyond the window's {edge}",
            dist(p)
        );
    }
    // Conditioned on another robot's pending static plot (the plan's first), that plot is no
    // candidate any more and the plan still answers.
    let pending = [PathObservation {
        plot: plan.static_plots[0],
        kind: MeasurementKind::Static,
    }];
    let other = s.plan_conditioned(&request, &pending, &budget).unwrap();
    assert!(!other.static_plots.contains(&plan.static_plots[0]));
    // Estimates use the window's sizes, not the field's.
    assert!(s.plan_bytes(&request) < 1 << 30);
}

#[test]
fn an_approximated_field_without_readings_predicts_the_prior_and_plans() {
    let s = FieldSession::new(grid_config(40, 30, Approximation::Vecchia)).unwrap();
    assert!(s.is_fitted());
    assert_eq!(s.gp_observations(), 0);
    let budget = WorkBudget::unlimited();
    let prior = s.predict(&[0, 17, 1199], &budget).unwrap();
    for p in &prior {
        // The data mean of no data is 0; the prior variance is the outputscale.
        assert_eq!((p.mean, p.variance), (0.0, 25.0), "{p:?}");
    }
    let plan = s
        .plan(
            &PlanRequest::new(Pose::new((0, 0), Heading::E), 2, 2),
            &budget,
        )
        .unwrap();
    assert_eq!(plan.static_plots.len(), 2);
    assert!(plan.score.is_finite());
}

#[test]
fn a_route_scores_as_its_plan_exactly_and_close_to_exact_on_an_approximated_field() {
    let mut s = FieldSession::new(grid_config(60, 40, Approximation::Vecchia)).unwrap();
    s.apply_readings(&readings(&s, 7, 3)).unwrap();
    let mut exact = s.clone();
    let mut gp = s.config().gp.clone().unwrap();
    gp.approximation = Approximation::Exact;
    exact.set_gp(gp).unwrap();
    let request = PlanRequest::new(Pose::new((0, 0), Heading::E), 3, 3);
    let budget = WorkBudget::unlimited();
    // On the exact field the route of a plan scores what the planner gave it.
    let plan = exact.plan(&request, &budget).unwrap();
    let route = exact
        .score_route(&request, &plan.observations, &budget)
        .unwrap();
    assert!(plan.mobile_count() > 0);
    assert!((route - plan.score).abs() <= 1e-9 * plan.score.abs().max(1.0));
    // On the approximated field a route is scored on the local GP around it: close to the
    // exact score of the same route, and to the approximated plan's own.
    let approx_plan = s.plan(&request, &budget).unwrap();
    let local = s
        .score_route(&request, &approx_plan.observations, &budget)
        .unwrap();
    let exact_score = exact
        .score_route(&request, &approx_plan.observations, &budget)
        .unwrap();
    let gap = |a: f64, b: f64| (a - b).abs() / b.abs();
    assert!(gap(local, exact_score) < 0.01, "{local} vs {exact_score}");
    assert!(gap(approx_plan.score, exact_score) < 0.01);
    // A plot beyond the field is refused.
    let beyond = [PathObservation {
        plot: s.plot_count(),
        kind: MeasurementKind::Mobile,
    }];
    assert!(matches!(
        s.score_route(&request, &beyond, &budget),
        Err(SessionError::Plan(
            crate::plan::PlanError::InvalidRequest { .. }
        ))
    ));
}

#[test]
fn a_plan_window_keeps_an_exact_fields_batch_near_the_robot() {
    let mut s = FieldSession::new(grid_config(30, 20, Approximation::Exact)).unwrap();
    s.apply_readings(&readings(&s, 5, 2)).unwrap();
    let pose = Pose::new((0, 0), Heading::E);
    let budget = WorkBudget::unlimited();
    let d = distances_from(s.field().layout(), pose);
    let dist = |p: usize| d.min_over_headings(s.field().plot_cells()[p]).unwrap();
    let mut eligible: Vec<(usize, usize)> = (0..s.plot_count())
        .filter(|&p| !s.has_static[p])
        .map(|p| (dist(p), p))
        .collect();
    eligible.sort_unstable();
    let whole = s.plan(&PlanRequest::new(pose, 3, 2), &budget).unwrap();
    let window = PlanRequest {
        window: Some(40),
        ..PlanRequest::new(pose, 3, 2)
    };
    let near = s.plan(&window, &budget).unwrap();
    let inside: Vec<usize> = eligible[..40].iter().map(|&(_, p)| p).collect();
    assert!(near.static_plots.iter().all(|p| inside.contains(p)));
    // Without the window the greedy batch goes farther than the window reaches.
    assert!(whole.static_plots.iter().any(|p| !inside.contains(p)));
    assert!(near.length < whole.length);
    // A window of exactly p plots is those plots.
    let tight = PlanRequest {
        window: Some(3),
        ..PlanRequest::new(pose, 3, 2)
    };
    let mut got = s.plan(&tight, &budget).unwrap().static_plots;
    got.sort_unstable();
    let mut want: Vec<usize> = eligible[..3].iter().map(|&(_, p)| p).collect();
    want.sort_unstable();
    assert_eq!(got, want);
}

#[test]
fn a_predicts_cost_stops_growing_with_the_observations_once_the_field_is_approximated() {
    let s = FieldSession::new(grid_config(30, 40, Approximation::Auto)).unwrap();
    // exact up to the bound: n^2 + 10 n a query
    let at_bound = AUTO_EXACT_MAX_OBSERVATIONS;
    let n = at_bound as f64;
    assert_eq!(s.predict_flops(20, at_bound), 20.0 * (n * n + 10.0 * n));
    // beyond it the Vecchia tiles: one shared set of `tile_neighbours` per tile, whatever n
    let tiles = VecchiaOptions::default();
    let set = tiles.tile_neighbours as f64;
    let one_tile = set * set * set / 3.0 + 20.0 * 3.0 * set * set;
    assert_eq!(s.predict_flops(20, at_bound + 1), one_tile);
    assert_eq!(s.predict_flops(20, 1_000_000), one_tile);
    // a query past a tile's capacity opens another tile
    let full = tiles.tile_queries;
    assert!(
        s.predict_flops(full + 1, 5_000) > s.predict_flops(full, 5_000) + set * set * set / 4.0
    );
    // the multitask model's tiles share a larger set
    let mut config = grid_config(30, 40, Approximation::Vecchia);
    config.traits = two_traits();
    let gp = config.gp.as_mut().unwrap();
    gp.model = GpModelKind::Multitask;
    gp.coregionalization = Some(vec![vec![1.0, 0.8], vec![0.8, 1.0]]);
    let mt = FieldSession::new(config).unwrap();
    let set = VecchiaOptions::multitask().tile_neighbours as f64;
    assert_eq!(
        mt.predict_flops(20, 5_000),
        set * set * set / 3.0 + 20.0 * 3.0 * set * set
    );
}
