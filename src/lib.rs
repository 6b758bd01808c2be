//! phenoplan: adaptive, robot-driven crop phenotyping.
//!
//! One Gaussian-process session per field; robots post static and mobile measurements, the
//! service answers with the next most informative plots and the max-entropy path through the
//! field's corridors. Data flows one way:
//! `http` -> `store` (durable append) -> `session` (`fusion` -> `gp` -> `plan`) -> response.
//! `session`, `gp`, `plan`, `field` and `fusion` do no I/O, so the simulator (`sim`) drives
//! exactly the code the server runs.
//!
//! # Embedding the engine
//!
//! The HTTP service is one way in; the engine runs without it. Build a field, ingest readings,
//! plan the next batch and predict, all in memory (this is what the simulator does):
//!
//! ```
//! use phenoplan::field::{FieldLayout, Heading, LayoutSpec, Pose, RowsRangesSpec};
//! use phenoplan::fusion::{FusionMode, MeasurementKind, NoiseModel, Reading};
//! use phenoplan::gp::MeanSpec;
//! use phenoplan::plan::PlanRequest;
//! use phenoplan::session::{FieldConfig, FieldSession, GpConfig, PlotSpec};
//! use phenoplan::work::WorkBudget;
//!
//! // 3 plot columns x 6 ranges with an alley before range 1 and after every 3 ranges.
//! let layout = LayoutSpec::RowsRanges(RowsRangesSpec {
//!     plot_columns: 3,
//!     ranges: 6,
//!     alley_every: Some(3),
//!     alleys_after: None,
//! });
//! let grid = FieldLayout::from_spec(&layout)?;
//! let mut plots = Vec::new();
//! for column in 0..3 {
//!     for range in 1..=6 {
//!         plots.push(PlotSpec {
//!             id: format!("c{column}r{range}"),
//!             cell: grid.plot_position_cell(column, range)?,
//!             features: vec![column as f64, range as f64],
//!             holdout: false,
//!         });
//!     }
//! }
//! let config = FieldConfig {
//!     name: "trial 7".into(),
//!     layout,
//!     features: vec!["column".into(), "range".into()],
//!     plots,
//!     noise: NoiseModel { static_std: 0.5, mobile_std: 2.5 },
//!     gp: Some(GpConfig {
//!         outputscale: 25.0,
//!         lengthscales: vec![1.5, 2.0],
//!         nugget: 0.01,
//!         mean: MeanSpec::Data,
//!         ..Default::default()
//!     }),
//!     fusion: FusionMode::Precision,
//!     unit: Some("cm".into()),
//!     traits: Vec::new(),
//! };
//! // Validates the configuration (the same rules as `POST /v1/fields`).
//! let mut session = FieldSession::new(config)?;
//!
//! // Two readings of plot 0 (repeats are averaged, static and mobile fused) and one of plot 7.
//! let reading = |plot, kind, value| Reading { plot, kind, value, std: None, trait_index: 0 };
//! session.apply_readings(&[
//!     reading(0, MeasurementKind::Static, 101.0),
//!     reading(0, MeasurementKind::Mobile, 97.5),
//!     reading(7, MeasurementKind::Mobile, 88.0),
//! ])?;
//!
//! // The next 2 static plots and the max-entropy path through them, from the top-left alley
//! // facing south, at most 2 cells longer than the shortest path that visits them.
//! let request = PlanRequest::new(Pose::new((0, 0), Heading::S), 2, 2);
//! let plan = session.plan(&request, &WorkBudget::unlimited())?;
//! assert_eq!(plan.static_plots.len(), 2);
//! assert!(plan.length <= plan.budget);
//! assert_eq!(plan.path[0], (0, 0));
//!
//! // The posterior at every plot.
//! let every_plot: Vec<usize> = (0..session.plot_count()).collect();
//! let posterior = session.predict(&every_plot, &WorkBudget::unlimited())?;
//! assert!(posterior.iter().all(|p| p.mean.is_finite() && p.variance >= 0.0));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod field;
pub mod fusion;
pub mod gp;
pub mod http;
pub mod plan;
pub mod session;
pub mod sim;
pub mod store;
pub mod work;
