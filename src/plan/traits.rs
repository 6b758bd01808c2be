//! Plans that measure several traits at every plot entry (DESIGN.md section 11): the model such
//! a plan reads ([`TraitModel`]) and the conditional covariance of a plot set's (plot, measured
//! trait) observations ([`UnitCovariance`]), which the path scores and the joint greedy
//! selection share.
//!
//! A plot entry yields one observation per measured trait, a *unit*: with K measured traits,
//! unit `i * K + k` is local plot `i`'s observation of the k-th measured trait. Under the
//! independent model the traits' GPs are separate (no covariance across traits); under the
//! multi-task model one conditional covariance holds every unit. A single-trait plan
//! ([`PlanModel::traits`] `None`) is a unit covariance with K = 1 over the plan's one GP, with
//! exactly the single-trait arithmetic.
//!
//! The criterion over several traits is the chain rule over the units in path order (plot by
//! plot, the traits in the field's order), each unit's term weighted by its trait's weight:
//! with every weight 1 it is the joint entropy (or mutual information) of all the observations,
//! whatever their order. Other robots' pending observations are conditioned on first, as
//! hypothetical observations of the traits their plans measure.
//!
//! Owns the unit layout and the conditioning on statics and pending observations; no search,
//! no selection order, no criterion beyond the per-unit noise and weight.

use std::sync::OnceLock;

use faer::{Mat, MatRef};

use super::{PlanError, PlanModel};
use crate::gp::{
    ConditionalCovariance, ExactGp, GpError, IncrementalCholesky, MultitaskConditional,
    MultitaskGp, WhitenedUnits,
};
use crate::work::WorkBudget;

/// ln(2 pi e).
pub(crate) const LN_2PI_E: f64 = 2.837_877_066_409_345_3;

/// The GPs of a plan over several traits.
#[derive(Clone, Copy, Debug)]
pub enum TraitGp<'a> {
    /// One GP per trait of the field (index = trait), independent of one another.
    Independent(&'a [ExactGp]),
    /// One multi-task GP over every (plot, trait).
    Multitask(&'a MultitaskGp),
}

impl TraitGp<'_> {
    /// Number of traits the model knows.
    pub fn traits(&self) -> usize {
        match self {
            TraitGp::Independent(gps) => gps.len(),
            TraitGp::Multitask(gp) => gp.traits(),
        }
    }

    /// Number of input features.
    pub fn dim(&self) -> Option<usize> {
        match self {
            TraitGp::Independent(gps) => gps.first().map(ExactGp::dim),
            TraitGp::Multitask(gp) => Some(gp.dim()),
        }
    }
}

/// One hypothetical observation a plan is conditioned on (another robot's pending one).
#[derive(Clone, Debug, PartialEq)]
pub struct Hypothetical {
    /// The observed plot's features (it need not be a plot of the planned field: a team's
    /// plan runs on the field without the corridors others reserve).
    pub features: Vec<f64>,
    /// The trait observed (index into the field's traits).
    pub trait_index: usize,
    /// Its reading noise variance (the GP adds the trait's nugget).
    pub noise_var: f64,
}

/// What a plan that measures several traits at every plot entry reads, beside
/// [`PlanModel`]'s plot features, holdout and static flags.
#[derive(Clone, Debug)]
pub struct TraitModel<'a> {
    /// The traits' GPs, conditioned on the fused data.
    pub gp: TraitGp<'a>,
    /// Trait indices every plot entry measures, increasing (at least one).
    pub measures: Vec<usize>,
    /// Weight of each measured trait's observations (one per `measures` entry, > 0).
    pub weights: Vec<f64>,
    /// sigma_s^2 of each measured trait (one per `measures` entry).
    pub static_var: Vec<f64>,
    /// sigma_m^2 of each measured trait (one per `measures` entry).
    pub mobile_var: Vec<f64>,
    /// Observations other robots' plans will take, conditioned on before anything else.
    pub pending: Vec<Hypothetical>,
    /// Work shared by the phases of one plan (`Default`: empty).
    pub cache: TraitCache,
}

/// What the phases of one plan share: under the multi-task model, the units of every plot of
/// the planned field given D, whitened once (the costly O(n^2 m) solve) for the static selection
/// and every path scorer, each of which takes its subset. Kept with the plot features it was
/// made for; other features are whitened afresh.
#[derive(Clone, Debug, Default)]
pub struct TraitCache {
    units: OnceLock<(Mat<f64>, WhitenedUnits)>,
}

impl TraitCache {
    /// The multi-task conditional of the units (plot-major, `measures` within a plot) of
    /// `plots` (rows of `features`) given D.
    fn units_of<'a>(
        &self,
        gp: &'a MultitaskGp,
        features: MatRef<'_, f64>,
        measures: &[usize],
        plots: &[usize],
        budget: &WorkBudget,
    ) -> Result<MultitaskConditional<'a>, GpError> {
        let k = measures.len();
        let ids: Vec<usize> = plots
            .iter()
            .flat_map(|&p| (0..k).map(move |a| p * k + a))
            .collect();
        if let Some((made_for, units)) = self.units.get()
            && made_for.as_ref() == features
        {
            return MultitaskConditional::from_units(gp, units, &ids);
        }
        let n = features.nrows();
        let ux = Mat::from_fn(n * k, features.ncols(), |u, d| features[(u / k, d)]);
        let traits: Vec<usize> = (0..n * k).map(|u| measures[u % k]).collect();
        let units = MultitaskConditional::new_within(gp, ux.as_ref(), &traits, budget)?.units();
        let subset = MultitaskConditional::from_units(gp, &units, &ids)?;
        let _ = self.units.set((features.to_owned(), units));
        Ok(subset)
    }
}

impl TraitModel<'_> {
    /// Checks the model against a field of `plots` plots with `dim` features.
    pub(crate) fn validate(&self, dim: usize) -> Result<(), PlanError> {
        let invalid = |reason: String| Err(PlanError::InvalidRequest { reason });
        let k = self.measures.len();
        if k == 0 {
            return invalid("a plan measures at least one trait".into());
        }
        if !self.measures.windows(2).all(|w| w[0] < w[1]) {
            return invalid("the measured traits must be distinct and in the field's order".into());
        }
        let traits = self.gp.traits();
        if let Some(&t) = self.measures.iter().find(|&&t| t >= traits) {
            return invalid(format!("trait {t} measured, the model has {traits} traits"));
        }
        if self.gp.dim() != Some(dim) {
            return Err(PlanError::ModelMismatch {
                reason: format!(
                    "{dim} feature columns, the traits' GPs have {:?} features",
                    self.gp.dim()
                ),
            });
        }
        for (name, v) in [
            ("weights", &self.weights),
            ("static_var", &self.static_var),
            ("mobile_var", &self.mobile_var),
        ] {
            if v.len() != k {
                return invalid(format!("{} {name} for {k} measured traits", v.len()));
            }
            if let Some(x) = v.iter().find(|x| !x.is_finite() || **x < 0.0) {
                return invalid(format!("{name} must be finite and >= 0, got {x}"));
            }
        }
        if self.weights.iter().any(|&w| w <= 0.0) {
            return invalid("trait weights must be positive".into());
        }
        for h in &self.pending {
            if h.features.len() != dim || h.trait_index >= traits {
                return invalid(format!(
                    "a pending observation of trait {} with {} features does not fit the model",
                    h.trait_index,
                    h.features.len()
                ));
            }
        }
        Ok(())
    }
}

/// Where the unit covariances come from.
#[derive(Clone)]
enum Source<'g> {
    /// The plan's one GP (K = 1).
    Single(ConditionalCovariance<'g>),
    /// One per measured trait, independent.
    Independent(Vec<ConditionalCovariance<'g>>),
    /// Every unit of the multi-task GP, plot-major.
    Multitask(MultitaskConditional<'g>),
}

/// The conditional covariance of the units of a plot set (see the module doc), given the data,
/// the pending observations and whatever static observations are conditioned on.
#[derive(Clone)]
pub(crate) struct UnitCovariance<'g> {
    source: Source<'g>,
    /// K: units per plot.
    per_plot: usize,
    /// Per measured trait: sigma^2 of one mobile observation (sigma_m^2 + nugget + jitter).
    mobile_noise: Vec<f64>,
    /// Per measured trait: sigma^2 of one static observation (sigma_s^2 + nugget + jitter).
    static_noise: Vec<f64>,
    /// Per measured trait: sigma_s^2 (the GP adds the nugget when conditioning).
    static_var: Vec<f64>,
    /// Per measured trait: its weight.
    weights: Vec<f64>,
    /// The measured traits' indices (multi-task conditioning needs them).
    measures: Vec<usize>,
    features: MatRef<'g, f64>,
}

fn point_of(h: &Hypothetical) -> Mat<f64> {
    Mat::from_fn(1, h.features.len(), |_, k| h.features[k])
}

fn rows(feats: MatRef<'_, f64>, ids: &[usize]) -> Mat<f64> {
    Mat::from_fn(ids.len(), feats.ncols(), |i, k| feats[(ids[i], k)])
}

impl<'g> UnitCovariance<'g> {
    /// The units of `plots` given D (and the pending observations), room reserved for
    /// `reserve` more plots' static observations.
    pub fn new_within(
        model: &PlanModel<'g>,
        plots: &[usize],
        reserve: usize,
        phase: &str,
        budget: &WorkBudget,
    ) -> Result<Self, PlanError> {
        let gp_err = |e| PlanError::from_gp(e, phase);
        let feats = model.plot_features;
        let x = rows(feats, plots);
        let Some(tm) = model.traits else {
            let cov = ConditionalCovariance::new_within(model.gp, x.as_ref(), reserve, budget)
                .map_err(gp_err)?;
            return Ok(UnitCovariance {
                mobile_noise: vec![cov.observation_noise(model.mobile_var)],
                static_noise: vec![cov.observation_noise(model.static_var)],
                static_var: vec![model.static_var],
                weights: vec![1.0],
                measures: vec![0],
                per_plot: 1,
                source: Source::Single(cov),
                features: feats,
            });
        };
        let pending_of = |t: usize| tm.pending.iter().filter(move |h| h.trait_index == t);
        let (source, mobile_noise, static_noise) = match tm.gp {
            TraitGp::Independent(gps) => {
                let mut covs = Vec::with_capacity(tm.measures.len());
                for &t in &tm.measures {
                    let extra = pending_of(t).count();
                    let mut cov = ConditionalCovariance::new_within(
                        &gps[t],
                        x.as_ref(),
                        reserve + extra,
                        budget,
                    )
                    .map_err(gp_err)?;
                    for h in pending_of(t) {
                        let point = point_of(h);
                        cov.condition_on_points_within(point.as_ref(), h.noise_var, budget)
                            .map_err(gp_err)?;
                    }
                    covs.push(cov);
                }
                let noise = |vars: &[f64]| -> Vec<f64> {
                    covs.iter()
                        .zip(vars)
                        .map(|(c, &v)| c.observation_noise(v))
                        .collect()
                };
                let (m, s) = (noise(&tm.mobile_var), noise(&tm.static_var));
                (Source::Independent(covs), m, s)
            }
            TraitGp::Multitask(gp) => {
                let mut cov = tm
                    .cache
                    .units_of(gp, feats, &tm.measures, plots, budget)
                    .map_err(gp_err)?;
                for h in &tm.pending {
                    super::checkpoint(budget, phase)?;
                    cov.condition_on_points(point_of(h).as_ref(), &[h.trait_index], h.noise_var)
                        .map_err(gp_err)?;
                }
                let noise = |vars: &[f64]| -> Vec<f64> {
                    tm.measures
                        .iter()
                        .zip(vars)
                        .map(|(&t, &v)| cov.observation_noise(t, v))
                        .collect()
                };
                let (m, s) = (noise(&tm.mobile_var), noise(&tm.static_var));
                (Source::Multitask(cov), m, s)
            }
        };
        Ok(UnitCovariance {
            source,
            per_plot: tm.measures.len(),
            mobile_noise,
            static_noise,
            static_var: tm.static_var.clone(),
            weights: tm.weights.clone(),
            measures: tm.measures.clone(),
            features: feats,
        })
    }

    /// K: units per plot.
    #[inline]
    pub fn per_plot(&self) -> usize {
        self.per_plot
    }

    /// sigma^2 of one mobile observation of the k-th measured trait.
    #[inline]
    pub fn mobile_noise(&self, k: usize) -> f64 {
        self.mobile_noise[k]
    }

    /// Weight of the k-th measured trait.
    #[inline]
    pub fn weight(&self, k: usize) -> f64 {
        self.weights[k]
    }

    /// True when every weight is 1 (the chain rule sums to the joint criterion).
    pub fn unit_weights(&self) -> bool {
        self.weights.iter().all(|&w| w == 1.0)
    }

    /// Sigma(u, u).
    #[inline]
    pub fn variance(&self, u: usize) -> f64 {
        match &self.source {
            Source::Single(c) => c.variance(u),
            Source::Independent(cs) => cs[u % self.per_plot].variance(u / self.per_plot),
            Source::Multitask(c) => c.variances()[u],
        }
    }

    /// Sigma(u, v), u != v.
    #[inline]
    pub fn entry(&self, u: usize, v: usize) -> f64 {
        match &self.source {
            Source::Single(c) => c.entry(u, v),
            Source::Independent(cs) => {
                let k = self.per_plot;
                if u % k != v % k {
                    0.0
                } else {
                    cs[u % k].entry(u / k, v / k)
                }
            }
            Source::Multitask(c) => c.entry(u, v),
        }
    }

    /// Conditions on a static observation of every measured trait at each of `plots` (field
    /// plot indices, not necessarily among the units').
    pub fn condition_on_plots_within(
        &mut self,
        plots: &[usize],
        budget: &WorkBudget,
    ) -> Result<(), GpError> {
        if plots.is_empty() {
            return Ok(());
        }
        let x = rows(self.features, plots);
        match &mut self.source {
            Source::Single(c) => {
                c.condition_on_points_within(x.as_ref(), self.static_var[0], budget)
            }
            Source::Independent(cs) => {
                for (c, &v) in cs.iter_mut().zip(&self.static_var) {
                    c.condition_on_points_within(x.as_ref(), v, budget)?;
                }
                Ok(())
            }
            Source::Multitask(c) => {
                for (&t, &v) in self.measures.iter().zip(&self.static_var) {
                    budget.check()?;
                    c.condition_on_points(x.as_ref(), &vec![t; plots.len()], v)?;
                }
                Ok(())
            }
        }
    }

    /// Conditions on a static observation of every measured trait at local plot `i`.
    pub fn condition_on_local_plot(&mut self, i: usize) -> Result<(), GpError> {
        let k = self.per_plot;
        match &mut self.source {
            Source::Single(c) => c.condition_on_candidate(i, self.static_var[0]),
            Source::Independent(cs) => {
                for (c, &v) in cs.iter_mut().zip(&self.static_var) {
                    c.condition_on_candidate(i, v)?;
                }
                Ok(())
            }
            Source::Multitask(c) => {
                for (j, &v) in self.static_var.iter().enumerate() {
                    c.condition_on_candidate(i * k + j, v)?;
                }
                Ok(())
            }
        }
    }

    /// The weighted chain-rule entropy of static observations of every measured trait at local
    /// plot `i` (with unit weights: their joint entropy), given what is conditioned on.
    pub fn static_entropy(&self, i: usize) -> Result<f64, PlanError> {
        let k = self.per_plot;
        let mut chol = IncrementalCholesky::with_capacity(k);
        let mut cross = Vec::with_capacity(k);
        let mut total = 0.0;
        for a in 0..k {
            cross.clear();
            cross.extend((0..a).map(|b| self.entry(i * k + a, i * k + b)));
            let ln_pivot2 = chol.push(&cross, self.variance(i * k + a) + self.static_noise[a])?;
            total += self.weights[a] * 0.5 * (LN_2PI_E + ln_pivot2);
        }
        Ok(total)
    }
}
