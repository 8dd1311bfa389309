//! `slungload sweep mismatch`: what a wrong config costs, before and after load identification.
//!
//! The plant is the truth; each case makes one thing about it differ from what the controller's
//! config says, and flies the scenario with load identification off (before) and on (after),
//! without and with disturbances. The figures are the control core's (issue #2): tracking RMS
//! <= 0.05 m without disturbance and <= 0.10 m with; `|f_hat - f_ext|` <= 0.2 N at the end of each
//! hold without disturbance; compliance within 10 % at the end of each hold, with and without.

use super::{cell, create_dir, fly, thread_pool, write_text, Figures, Progress, SweepError};
use crate::scenario::Scenario;
use crate::sim::RunOptions;
use rayon::prelude::*;
use std::fmt::Write as _;
use std::path::PathBuf;

/// `slungload sweep mismatch`.
#[derive(Debug, clap::Args)]
pub struct MismatchArgs {
    /// Scenario: a name under config/ (paper) or a path to a TOML file.
    #[arg(long, default_value = "paper")]
    pub scenario: String,
    /// Disturbance seed of the runs with disturbances.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Output directory: mismatch.csv and mismatch.md.
    #[arg(long)]
    pub out: PathBuf,
}

/// One way the truth differs from the config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mismatch {
    /// Nothing: the config is right.
    None,
    /// The load's true mass is this multiple of the configured one.
    LoadMass(f64),
    /// The cable's true length is this multiple of the configured one.
    CableLength(f64),
    /// The rotors make this multiple of the commanded thrust.
    ThrustScale(f64),
    /// The autopilot's attitude loop sees each target this many seconds late.
    AttitudeDelay(f64),
}

/// The cases of the table: load mass +-30 %, cable length +-20 %, thrust +-15 %, attitude delay.
pub const CASES: [Mismatch; 12] = [
    Mismatch::None,
    Mismatch::LoadMass(0.7),
    Mismatch::LoadMass(1.3),
    Mismatch::CableLength(0.8),
    Mismatch::CableLength(1.2),
    Mismatch::ThrustScale(0.85),
    Mismatch::ThrustScale(1.15),
    Mismatch::AttitudeDelay(0.01),
    Mismatch::AttitudeDelay(0.015),
    Mismatch::AttitudeDelay(0.02),
    Mismatch::AttitudeDelay(0.03),
    Mismatch::AttitudeDelay(0.04),
];

impl Mismatch {
    /// A short description of the truth, relative to the config.
    pub fn describe(&self) -> String {
        let percent = |x: f64| format!("{:+.0} %", 100.0 * (x - 1.0));
        match *self {
            Mismatch::None => "none".into(),
            Mismatch::LoadMass(x) => format!("load mass {}", percent(x)),
            Mismatch::CableLength(x) => format!("cable length {}", percent(x)),
            Mismatch::ThrustScale(x) => format!("thrust {}", percent(x)),
            Mismatch::AttitudeDelay(s) => format!("attitude delay {} ms", 1e3 * s),
        }
    }

    /// Makes the plant of `scenario` differ from its controller's config.
    pub fn apply(&self, scenario: &mut Scenario) {
        let configured = scenario.controller.system;
        match *self {
            Mismatch::None => {}
            Mismatch::LoadMass(x) => scenario.plant.load_mass_kg = configured.load_mass_kg * x,
            Mismatch::CableLength(x) => {
                scenario.plant.cable_length_m = configured.cable_length_m * x
            }
            Mismatch::ThrustScale(x) => scenario.actuation.thrust_scale = x,
            Mismatch::AttitudeDelay(s) => scenario.actuation.attitude_delay_s = s,
        }
    }
}

/// The figures of one case with identification off or on.
#[derive(Debug, Clone, PartialEq)]
pub struct CaseResult {
    /// The case.
    pub mismatch: Mismatch,
    /// Whether load identification ran.
    pub identification: bool,
    /// Without disturbance.
    pub calm: Figures,
    /// With disturbances.
    pub disturbed: Figures,
}

impl CaseResult {
    /// The largest compliance error with and without disturbance.
    pub fn compliance_error_max(&self) -> f64 {
        self.calm
            .compliance_error_max
            .max(self.disturbed.compliance_error_max)
    }

    /// Whether every figure of the control core's issue holds.
    pub fn meets_bounds(&self) -> bool {
        self.calm.tracking_rms_m <= 0.05
            && self.disturbed.tracking_rms_m <= 0.10
            && self.calm.estimation_error_max_n.is_some_and(|e| e <= 0.2)
            && self.compliance_error_max() <= 0.10
    }
}

/// Flies one case: `scenario` with `mismatch`, identification on or off, calm and disturbed.
pub fn fly_case(
    scenario: &Scenario,
    mismatch: Mismatch,
    identification: bool,
    seed: u64,
) -> Result<CaseResult, SweepError> {
    let mut s = scenario.clone();
    mismatch.apply(&mut s);
    s.controller.load_identification.enabled = identification;
    s.validate().map_err(SweepError::InvalidScenario)?;
    let run = |disturbances| fly(&s, RunOptions { seed, disturbances });
    Ok(CaseResult {
        mismatch,
        identification,
        calm: run(false)?,
        disturbed: run(true)?,
    })
}

/// Flies every case, writes mismatch.csv and mismatch.md.
pub fn run(args: MismatchArgs) -> Result<(), SweepError> {
    let scenario = Scenario::load(&args.scenario)?;
    let pool = thread_pool(args.jobs)?;
    let jobs: Vec<(Mismatch, bool)> = CASES
        .iter()
        .flat_map(|&m| [(m, false), (m, true)])
        .collect();
    let progress = Progress::new("sweep mismatch", jobs.len());
    let results = pool.install(|| {
        jobs.par_iter()
            .map(|&(m, id)| {
                let r = fly_case(&scenario, m, id, args.seed);
                progress.tick();
                r
            })
            .collect::<Result<Vec<_>, _>>()
    })?;
    create_dir(&args.out)?;
    write_text(&args.out.join("mismatch.csv"), &csv(&results))?;
    let table = markdown(&results);
    write_text(&args.out.join("mismatch.md"), &table)?;
    print!("{table}");
    println!("wrote {}", args.out.display());
    Ok(())
}

/// One row per case and identification setting.
fn csv(results: &[CaseResult]) -> String {
    let mut out = String::from(
        "mismatch,identification,tracking_rms_calm_m,tracking_rms_disturbed_m,\
         estimation_error_max_calm_n,compliance_error_max,load_mass_hat_kg,thrust_scale_hat,\
         cable_length_meas_m,meets_bounds\n",
    );
    for r in results {
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{}",
            r.mismatch.describe(),
            if r.identification { "on" } else { "off" },
            r.calm.tracking_rms_m,
            r.disturbed.tracking_rms_m,
            cell(r.calm.estimation_error_max_n),
            r.compliance_error_max(),
            cell(r.calm.load_mass_hat_kg),
            cell(r.calm.thrust_scale_hat),
            cell(r.calm.cable_length_meas_m),
            r.meets_bounds()
        );
    }
    out
}

/// The before/after table, one line per case.
fn markdown(results: &[CaseResult]) -> String {
    let mut out = String::from(
        "| truth vs config | identification | tracking RMS calm / dist (m) | max \\|f̂−f\\| calm (N) \
         | max compliance error | m̂_L (kg) | ŝ thrust | measured l (m) | meets #2 |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        let est = r
            .calm
            .estimation_error_max_n
            .map_or("-".into(), |e| format!("{e:.3}"));
        let _ = writeln!(
            out,
            "| {} | {} | {:.4} / {:.4} | {est} | {:.1} % | {} | {} | {} | {} |",
            r.mismatch.describe(),
            if r.identification { "on" } else { "off" },
            r.calm.tracking_rms_m,
            r.disturbed.tracking_rms_m,
            100.0 * r.compliance_error_max(),
            r.calm
                .load_mass_hat_kg
                .map_or("-".into(), |m| format!("{m:.3}")),
            r.calm
                .thrust_scale_hat
                .map_or("-".into(), |s| format!("{s:.3}")),
            r.calm
                .cable_length_meas_m
                .map_or("-".into(), |l| format!("{l:.3}")),
            if r.meets_bounds() { "yes" } else { "no" }
        );
    }
    out
}
