//! `slungload sweep`: many in-process flights, in parallel, reduced to tables, distributions and
//! plots.
//!
//! - [`seeds`]: Monte Carlo over the disturbance seed, one row per run, shardable across machines;
//! - [`merge`]: joins the shards into what one unsharded run writes;
//! - [`mismatch`]: the model-mismatch table, before and after load identification;
//! - [`faults`]: the paper flight through the SITL and the bridge on a grid of link faults, and the
//!   latency margin with and without forward prediction.
//!
//! Each kind of sweep is one variant of [`SweepCommand`] and one file here.

pub mod faults;
pub mod merge;
pub mod mismatch;
pub mod seeds;

use crate::output::OutputError;
use crate::plots::PlotError;
use crate::scenario::{Scenario, ScenarioError};
use crate::sim::{self, RunOptions};
use crate::summary::Summary;
use serde::{Deserialize, Serialize};
use slungload_core::CoreError;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;
use thiserror::Error;

/// `slungload sweep`.
#[derive(Debug, clap::Args)]
pub struct SweepArgs {
    /// Which sweep.
    #[command(subcommand)]
    pub command: SweepCommand,
}

/// The kinds of sweep.
#[derive(Debug, clap::Subcommand)]
pub enum SweepCommand {
    /// Monte Carlo over disturbance seeds: one in-process flight per seed, in parallel. Writes
    /// runs.csv (one row per seed), summary.json and summary.csv (p50/p95/max of each figure) and
    /// histogram.png. With --shard i/n it flies only its share, for a batch scheduler; `merge`
    /// joins the shards.
    Seeds(seeds::SeedsArgs),
    /// Join the output directories of `sweep seeds --shard` runs into the outputs of one run.
    Merge(merge::MergeArgs),
    /// The model-mismatch table: load mass, cable length, thrust model and attitude delay wrong in
    /// the controller's config, each flown with load identification off (before) and on (after).
    Mismatch(mismatch::MismatchArgs),
    /// The fault matrix (loss, latency with jitter, load-tracker dropouts) through the SITL and the
    /// bridge, and the latency margin with and without prediction; writes faults.csv, margin.csv,
    /// faults.json and the PNGs.
    Faults(faults::FaultsArgs),
}

/// Runs a sweep.
pub fn run(args: SweepArgs) -> Result<(), SweepError> {
    match args.command {
        SweepCommand::Seeds(a) => seeds::run(a),
        SweepCommand::Merge(a) => merge::run(a),
        SweepCommand::Mismatch(a) => mismatch::run(a),
        SweepCommand::Faults(a) => faults::run_command(a),
    }
}

/// Why a sweep failed.
#[derive(Debug, Error)]
pub enum SweepError {
    /// The scenario could not be loaded.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// A run's scenario, after the sweep changed it, is out of range.
    #[error("scenario: {0}")]
    InvalidScenario(String),
    /// The control core rejected a step.
    #[error("seed {seed}: the control core rejected a step: {source}")]
    Core {
        /// The run's seed.
        seed: u64,
        /// Why.
        source: CoreError,
    },
    /// A file could not be read or written.
    #[error("{path}: {message}")]
    File {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        message: String,
    },
    /// A CSV or JSON file could not be written.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// A plot could not be drawn.
    #[error(transparent)]
    Plot(#[from] PlotError),
    /// The shards to merge do not fit together.
    #[error("merge: {0}")]
    Merge(String),
    /// The thread pool could not be built.
    #[error("thread pool: {0}")]
    ThreadPool(String),
    /// The fault sweep failed.
    #[error("faults: {0}")]
    Faults(#[from] faults::SweepError),
}

impl SweepError {
    fn file(path: &Path, message: impl std::fmt::Display) -> Self {
        SweepError::File {
            path: path.to_path_buf(),
            message: message.to_string(),
        }
    }
}

/// The figures of one flight that a sweep keeps (the control core's figures of issue #2, and the
/// load identification's result).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Figures {
    /// RMS `|p_L - p_des|` over the tracking window, m.
    pub tracking_rms_m: f64,
    /// Largest `|p_L - p_des|` over the window, m.
    pub tracking_max_m: f64,
    /// Largest `|f_hat - f_ext|` at the end of a hold, N (`None` without an estimator).
    pub estimation_error_max_n: Option<f64>,
    /// Largest `|(p_des - p_ref) - K^-1 f| / |K^-1 f|` at the end of a hold.
    pub compliance_error_max: f64,
    /// Largest vehicle tilt, deg.
    pub max_tilt_deg: f64,
    /// Largest cable angle from vertical, deg.
    pub max_cable_angle_deg: f64,
    /// Smallest cable tension, N.
    pub min_tension_n: f64,
    /// Share of control steps whose setpoint hit a limit.
    pub saturated_fraction: f64,
    /// The load mass the controller ended with, kg (`None` without an estimator).
    pub load_mass_hat_kg: Option<f64>,
    /// The cable length measured at the end, m (`None` without an estimator).
    pub cable_length_meas_m: Option<f64>,
    /// The thrust scale identified at the end (`None` without an estimator).
    pub thrust_scale_hat: Option<f64>,
}

/// A named column of [`Figures`].
pub type FigureColumn = (&'static str, fn(&Figures) -> Option<f64>);

/// The columns of [`Figures`], in the order of the CSV files.
pub const FIGURE_COLUMNS: [FigureColumn; 11] = [
    ("tracking_rms_m", |f| Some(f.tracking_rms_m)),
    ("tracking_max_m", |f| Some(f.tracking_max_m)),
    ("estimation_error_max_n", |f| f.estimation_error_max_n),
    ("compliance_error_max", |f| Some(f.compliance_error_max)),
    ("max_tilt_deg", |f| Some(f.max_tilt_deg)),
    ("max_cable_angle_deg", |f| Some(f.max_cable_angle_deg)),
    ("min_tension_n", |f| Some(f.min_tension_n)),
    ("saturated_fraction", |f| Some(f.saturated_fraction)),
    ("load_mass_hat_kg", |f| f.load_mass_hat_kg),
    ("cable_length_meas_m", |f| f.cable_length_meas_m),
    ("thrust_scale_hat", |f| f.thrust_scale_hat),
];

impl Figures {
    /// The figures of `rows`, a flight whose summary is `summary`.
    pub fn of(summary: &Summary) -> Self {
        let identified = summary.identified.as_ref();
        Figures {
            tracking_rms_m: summary.tracking_rms_m,
            tracking_max_m: summary.tracking_max_m,
            estimation_error_max_n: summary
                .holds
                .iter()
                .filter_map(|h| h.estimation_error_n)
                .reduce(f64::max),
            compliance_error_max: summary
                .holds
                .iter()
                .map(|h| h.compliance_error_ratio)
                .fold(0.0, f64::max),
            max_tilt_deg: summary.max_tilt_deg,
            max_cable_angle_deg: summary.max_cable_angle_deg,
            min_tension_n: summary.tension_range_n[0],
            saturated_fraction: summary.saturated_fraction,
            load_mass_hat_kg: identified.map(|i| i.load_mass_kg),
            cable_length_meas_m: identified.map(|i| i.cable_length_m),
            thrust_scale_hat: identified.map(|i| i.thrust_scale),
        }
    }

    /// The values in [`FIGURE_COLUMNS`] order.
    pub fn values(&self) -> Vec<Option<f64>> {
        FIGURE_COLUMNS.iter().map(|(_, f)| f(self)).collect()
    }
}

/// Flies `scenario` once, in-process, and returns its figures.
pub fn fly(scenario: &Scenario, options: RunOptions) -> Result<Figures, SweepError> {
    let rows = sim::run(scenario, options).map_err(|source| SweepError::Core {
        seed: options.seed,
        source,
    })?;
    let summary = Summary::of(scenario, &rows, options.seed, options.disturbances);
    Ok(Figures::of(&summary))
}

/// Counts finished runs and logs a progress line at every 5 % (and at the end).
pub struct Progress {
    what: String,
    total: usize,
    done: AtomicUsize,
    started: Instant,
}

impl Progress {
    /// Progress over `total` runs of `what`.
    pub fn new(what: impl Into<String>, total: usize) -> Self {
        Self {
            what: what.into(),
            total,
            done: AtomicUsize::new(0),
            started: Instant::now(),
        }
    }

    /// One more run finished.
    pub fn tick(&self) {
        let done = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        let step = |n: usize| n * 20 / self.total.max(1);
        if step(done) != step(done - 1) || done == self.total {
            let elapsed = self.started.elapsed().as_secs_f64();
            let eta = elapsed / done as f64 * (self.total - done) as f64;
            tracing::info!(
                "{}: {done}/{} runs ({:.0} %), {elapsed:.1} s elapsed, about {eta:.0} s to go",
                self.what,
                self.total,
                100.0 * done as f64 / self.total.max(1) as f64
            );
        }
    }

    /// Seconds since the start.
    pub fn elapsed_s(&self) -> f64 {
        self.started.elapsed().as_secs_f64()
    }
}

/// A rayon pool of `jobs` threads (`None`: one per core, or `RAYON_NUM_THREADS`).
pub fn thread_pool(jobs: Option<usize>) -> Result<rayon::ThreadPool, SweepError> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(n) = jobs {
        builder = builder.num_threads(n);
    }
    builder
        .build()
        .map_err(|e| SweepError::ThreadPool(e.to_string()))
}

/// Creates `dir` (and its parents).
pub fn create_dir(dir: &Path) -> Result<(), SweepError> {
    std::fs::create_dir_all(dir).map_err(|e| SweepError::file(dir, e))
}

/// Writes `text` to `path`.
pub fn write_text(path: &Path, text: &str) -> Result<(), SweepError> {
    std::fs::write(path, text).map_err(|e| SweepError::file(path, e))
}

/// A value as a CSV cell: shortest text that reads back to the same `f64`; empty for none.
pub fn cell(value: Option<f64>) -> String {
    value.map_or(String::new(), |v| v.to_string())
}
