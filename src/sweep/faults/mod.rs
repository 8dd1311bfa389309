//! `slungload sweep faults`: the paper flight through the SITL and the bridge (real MAVLink peers over
//! loopback, as `slungload demo` flies it) on a grid of link faults, and the latency margin.
//!
//! - **The grid.** Packet loss 0/5/10/20 % on each direction of the offboard link; added one-way
//!   latency 0/10/20/50/100 ms on each direction, with a jitter of a fifth of it; and with and
//!   without load-tracker dropouts. Per cell: tracking RMS, the largest cable swing, the estimator's
//!   error, whether a failsafe fired, and whether the flight stayed inside its bounds.
//! - **The margin.** The loop delay (both directions' added latency) is raised until the flight
//!   leaves its bounds, with forward prediction off and on. The margin is the largest delay up to
//!   which every delay tried stayed inside.
//!
//! "Inside its bounds" is the control-core issue's figures, with tracking allowed 1.5x for the wire,
//! as the bridge's end-to-end test holds it: see [`Bounds`].
//!
//! The bridge cannot yet see the downlink's latency on its own (its clock is the last sample's stamp
//! until TIMESYNC is in), so each flight's config tells it the link's added latency through
//! `prediction.actuation_delay_s`, the part of the loop its timestamps cannot see.

use crate::bridge::BridgeConfig;
use crate::demo::{self, DemoError, DemoOptions, DemoSummary};
use crate::faults::LinkFaults;
use crate::output;
use crate::sitl_server::config::{Dropout, LoadTrackerKind};
use serde::{Deserialize, Serialize};
use slungload_sitl::stock::Flavor;
use std::path::{Path, PathBuf};
use std::time::Instant;
use thiserror::Error;

mod report;

use report::write;

/// The bounds a flight must stay inside: the control-core issue's figures for the paper scenario,
/// as `tests/bridge_e2e.rs` holds the demo through the wire: tracking loosened 1.5x for the link,
/// and the estimate within 0.3 N with the disturbances on (0.2 N is the figure without them).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Bounds {
    /// RMS of `|p_L - p_des|` over the tracking window, m (0.10 m in-process, times 1.5).
    pub tracking_rms_m: f64,
    /// `|f_hat - f_ext|` at the end of each hold, N (disturbances on).
    pub estimation_error_n: f64,
    /// `|(p_des - p_ref) - K^-1 f| / |K^-1 f|` at the end of each hold.
    pub compliance_error: f64,
}

/// The paper scenario's bounds.
pub const BOUNDS: Bounds = Bounds {
    tracking_rms_m: 0.15,
    estimation_error_n: 0.3,
    compliance_error: 0.10,
};

/// The faults of one flight.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Cell {
    /// Probability of losing a datagram, on each direction of the offboard link.
    pub loss: f64,
    /// Added one-way latency on each direction, ms.
    pub latency_ms: f64,
    /// Extra latency drawn from U(0, jitter) on each direction, ms.
    pub jitter_ms: f64,
    /// Whether the load tracker drops out (150 ms every 3 s).
    pub dropouts: bool,
    /// Whether the bridge predicts over the delay.
    pub prediction: bool,
}

impl Cell {
    /// The loop's added delay, both directions, mean, ms.
    pub fn loop_delay_ms(&self) -> f64 {
        2.0 * (self.latency_ms + 0.5 * self.jitter_ms)
    }

    fn name(&self) -> String {
        format!(
            "loss{:02.0}_lat{:03.0}_{}_{}",
            self.loss * 100.0,
            self.latency_ms,
            if self.dropouts { "drop" } else { "nodrop" },
            if self.prediction { "pred" } else { "nopred" }
        )
    }
}

/// What one flight gave. Figures are empty when the flight did not complete.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Outcome {
    /// Packet loss, 0..1.
    pub loss: f64,
    /// Added one-way latency, ms.
    pub latency_ms: f64,
    /// Jitter, ms.
    pub jitter_ms: f64,
    /// The loop's added delay, ms.
    pub loop_delay_ms: f64,
    /// Load-tracker dropouts on.
    pub dropouts: bool,
    /// Prediction on.
    pub prediction: bool,
    /// Whether the flight went through takeoff, the scenario, hand-back and landing (the figures
    /// are of the scenario alone, and measured even when the landing went wrong).
    pub completed: bool,
    /// Tracking RMS (truth against the bridge's p_des), m.
    pub tracking_rms_m: Option<f64>,
    /// Largest cable angle from vertical while the bridge flew, deg (truth).
    pub max_swing_deg: Option<f64>,
    /// Largest `|f_hat - f_ext|` at the ends of the holds, N.
    pub estimation_error_n: Option<f64>,
    /// Largest compliance error at the ends of the holds, 0..1.
    pub compliance_error: Option<f64>,
    /// Vehicle-hold setpoints sent while the bridge flew (a failsafe fired if any).
    pub failsafe_setpoints: u64,
    /// Whether the flight stayed inside [`BOUNDS`].
    pub inside_bounds: bool,
    /// Why the flight failed, if it did.
    pub error: Option<String>,
    /// Wall time of the flight, s.
    pub wall_s: f64,
}

/// How to run the sweep.
#[derive(Debug, Clone)]
pub struct SweepOptions {
    /// Where the tables, the figures and each flight's logs go.
    pub out: PathBuf,
    /// The SITL's speedup.
    pub speedup: f64,
    /// Two cells and no margin scan: for a test, or a quick look.
    pub quick: bool,
    /// What senses the load in the SITL: motion capture (the absolute form) or the encoder at
    /// the hook (the relative form).
    pub load_sensor: LoadTrackerKind,
}

/// The sweep's results.
#[derive(Debug, Clone, Serialize)]
pub struct SweepReport {
    /// The bounds used.
    pub bounds: Bounds,
    /// One per grid cell.
    pub grid: Vec<Outcome>,
    /// The margin scan, with prediction off and on.
    pub margin_scan: Vec<Outcome>,
    /// The largest loop delay up to which every flight stayed inside, without prediction, ms.
    pub margin_without_prediction_ms: Option<f64>,
    /// ... with prediction, ms.
    pub margin_with_prediction_ms: Option<f64>,
}

/// Why the sweep failed (a single flight's failure is a result, not an error).
#[derive(Debug, Error)]
pub enum SweepError {
    /// A config did not load.
    #[error("{0}")]
    Config(String),
    /// A file could not be written.
    #[error("{path}: {message}")]
    Output {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
}

const LOSSES: [f64; 4] = [0.0, 0.05, 0.10, 0.20];
const LATENCIES_MS: [f64; 5] = [0.0, 10.0, 20.0, 50.0, 100.0];
/// Loop delays tried for the margin (split evenly over the two directions), ms.
const MARGIN_DELAYS_MS: [f64; 15] = [
    0.0, 10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 80.0, 100.0, 125.0, 150.0, 175.0, 200.0, 250.0, 300.0,
];
/// The scan of one mode stops after this many flights in a row outside the bounds.
const MARGIN_FAILURES_TO_STOP: usize = 2;

/// The grid's cells, prediction on (the default).
pub fn grid(quick: bool) -> Vec<Cell> {
    let cell = |loss, latency_ms: f64, dropouts| Cell {
        loss,
        latency_ms,
        jitter_ms: 0.2 * latency_ms,
        dropouts,
        prediction: true,
    };
    if quick {
        return vec![cell(0.0, 0.0, false), cell(0.10, 50.0, true)];
    }
    let mut cells = Vec::new();
    for dropouts in [false, true] {
        for &loss in &LOSSES {
            for &latency in &LATENCIES_MS {
                cells.push(cell(loss, latency, dropouts));
            }
        }
    }
    cells
}

/// The configs of one flight: the demo's, with the cell's faults.
fn configs(
    cell: &Cell,
    load_sensor: LoadTrackerKind,
) -> Result<(crate::sitl_server::SitlConfig, BridgeConfig), SweepError> {
    let (mut sitl, mut bridge) =
        demo::default_configs(Flavor::Px4).map_err(|e| SweepError::Config(e.to_string()))?;
    sitl.load_tracker.kind = load_sensor;
    let faults = LinkFaults {
        latency_ms: cell.latency_ms,
        jitter_ms: cell.jitter_ms,
        loss: cell.loss,
        ..Default::default()
    };
    sitl.offboard.inbound = faults;
    sitl.offboard.outbound = faults;
    if cell.dropouts {
        sitl.load_tracker_dropouts = (0..40)
            .map(|k| Dropout {
                start_s: 3.0 * k as f64 + 1.5,
                end_s: 3.0 * k as f64 + 1.65,
            })
            .collect();
    }
    bridge.tuning_file = None;
    // Seventy flights: their CSVs are what the sweep reads; an MCAP each would be 20 MB.
    bridge.flight_mcap = false;
    bridge.prediction.enabled = cell.prediction;
    // What the bridge's clock cannot see yet (no TIMESYNC): the link's added latency, both ways.
    bridge.prediction.actuation_delay_s += 1e-3 * cell.loop_delay_ms();
    Ok((sitl, bridge))
}

#[derive(Deserialize)]
struct SetpointMode {
    autopilot_time_s: f64,
    mode: String,
}

/// Flies one cell; its logs go to `dir`.
pub async fn fly(
    cell: &Cell,
    dir: &Path,
    speedup: f64,
    load_sensor: LoadTrackerKind,
) -> Result<Outcome, SweepError> {
    let (sitl, bridge) = configs(cell, load_sensor)?;
    let options = DemoOptions {
        speedup,
        out: dir.to_path_buf(),
        fly_s: 30.0,
        flavor: Flavor::Px4,
        live: None,
    };
    let started = Instant::now();
    let (flown, measured) = match demo::run_and_measure(options.clone(), sitl, bridge).await {
        Ok(both) => both,
        Err(e) => (Err(e), Err(DemoError::Flight("not flown".into()))),
    };
    let wall_s = started.elapsed().as_secs_f64();
    let mut o = outcome(cell, dir, &options, measured, wall_s);
    o.completed = flown.is_ok();
    if let Err(e) = flown {
        o.error = Some(e.to_string());
    }
    Ok(o)
}

fn outcome(
    cell: &Cell,
    dir: &Path,
    options: &DemoOptions,
    flown: Result<DemoSummary, DemoError>,
    wall_s: f64,
) -> Outcome {
    let mut o = Outcome {
        loss: cell.loss,
        latency_ms: cell.latency_ms,
        jitter_ms: cell.jitter_ms,
        loop_delay_ms: cell.loop_delay_ms(),
        dropouts: cell.dropouts,
        prediction: cell.prediction,
        completed: false,
        tracking_rms_m: None,
        max_swing_deg: None,
        estimation_error_n: None,
        compliance_error: None,
        failsafe_setpoints: 0,
        inside_bounds: false,
        error: None,
        wall_s,
    };
    let summary = match flown {
        Ok(s) => s,
        Err(e) => {
            o.error = Some(e.to_string());
            return o;
        }
    };
    let window = (summary.engaged_at_s, summary.engaged_at_s + options.fly_s);
    o.tracking_rms_m = Some(summary.tracking_rms_m);
    let max = |values: Vec<f64>| values.into_iter().reduce(f64::max);
    o.estimation_error_n = max(summary
        .holds
        .iter()
        .filter_map(|h| h.estimation_error_n)
        .collect());
    o.compliance_error = max(summary
        .holds
        .iter()
        .map(|h| h.compliance_error_ratio)
        .collect());
    o.max_swing_deg = output::read_state_csv(&dir.join("sitl/state.csv"))
        .ok()
        .and_then(|truth| {
            max(truth
                .iter()
                .filter(|r| r.t >= window.0 && r.t <= window.1)
                .map(|r| {
                    let q = (r.load_position() - r.vehicle_position()).normalize();
                    q.z.clamp(-1.0, 1.0).acos().to_degrees()
                })
                .collect())
        });
    o.failsafe_setpoints = csv::Reader::from_path(dir.join("bridge/setpoints.csv"))
        .map(|mut r| {
            r.deserialize::<SetpointMode>()
                .filter_map(Result::ok)
                .filter(|s| {
                    s.mode.starts_with("hold")
                        && s.autopilot_time_s >= window.0
                        && s.autopilot_time_s <= window.1
                })
                .count() as u64
        })
        .unwrap_or(0);
    let holds_complete = summary.holds.len() == 2;
    o.inside_bounds = holds_complete
        && summary.tracking_rms_m <= BOUNDS.tracking_rms_m
        && o.estimation_error_n
            .is_some_and(|e| e <= BOUNDS.estimation_error_n)
        && o.compliance_error
            .is_some_and(|e| e <= BOUNDS.compliance_error);
    o
}

/// The margin from a scan: the largest delay up to which every flight tried stayed inside.
pub fn margin_ms(scan: &[Outcome], prediction: bool) -> Option<f64> {
    let mut tried: Vec<&Outcome> = scan.iter().filter(|o| o.prediction == prediction).collect();
    tried.sort_by(|a, b| a.loop_delay_ms.total_cmp(&b.loop_delay_ms));
    tried
        .iter()
        .take_while(|o| o.inside_bounds)
        .last()
        .map(|o| o.loop_delay_ms)
}

/// Runs the sweep: every cell, then (unless quick) the margin scan; writes `faults.csv`,
/// `margin.csv`, `faults.md` (the tables of docs/robustness.md), `faults.json`, `faults_heatmap.png` and `margin.png` to `options.out`, each flight's
/// logs under `options.out/flights/`. `progress` hears of each flight as it ends.
pub async fn run(
    options: &SweepOptions,
    mut progress: impl FnMut(usize, usize, &Outcome),
) -> Result<SweepReport, SweepError> {
    let flights = options.out.join("flights");
    let cells = grid(options.quick);
    let planned = cells.len()
        + if options.quick {
            0
        } else {
            2 * MARGIN_DELAYS_MS.len()
        };
    let mut done = 0;
    let mut grid_outcomes = Vec::new();
    for cell in &cells {
        let o = fly(
            cell,
            &flights.join(cell.name()),
            options.speedup,
            options.load_sensor,
        )
        .await?;
        done += 1;
        progress(done, planned, &o);
        grid_outcomes.push(o);
    }
    let mut scan = Vec::new();
    if !options.quick {
        for prediction in [false, true] {
            let mut failures = 0;
            for &delay in &MARGIN_DELAYS_MS {
                // The delay split over the two directions, a fifth of each as jitter.
                let latency_ms = delay / 2.0 / 1.1;
                let cell = Cell {
                    loss: 0.0,
                    latency_ms,
                    jitter_ms: 0.2 * latency_ms,
                    dropouts: false,
                    prediction,
                };
                let o = fly(
                    &cell,
                    &flights.join(cell.name()),
                    options.speedup,
                    options.load_sensor,
                )
                .await?;
                done += 1;
                progress(done, planned, &o);
                failures = if o.inside_bounds { 0 } else { failures + 1 };
                scan.push(o);
                if failures >= MARGIN_FAILURES_TO_STOP {
                    break;
                }
            }
        }
    }
    let report = SweepReport {
        bounds: BOUNDS,
        margin_without_prediction_ms: margin_ms(&scan, false),
        margin_with_prediction_ms: margin_ms(&scan, true),
        grid: grid_outcomes,
        margin_scan: scan,
    };
    write(&options.out, &report)?;
    Ok(report)
}

/// `slungload sweep faults`.
#[derive(Debug, clap::Args)]
pub struct FaultsArgs {
    /// Output directory (each flight's logs go under DIR/flights/).
    #[arg(long, default_value = "out/sweep-faults")]
    pub out: PathBuf,
    /// SITL speedup.
    #[arg(long, default_value_t = 10.0)]
    pub speedup: f64,
    /// Two cells and no margin scan.
    #[arg(long)]
    pub quick: bool,
    /// What senses the load: motion capture, or an encoder at the hook (the relative form).
    #[arg(long, value_enum, default_value = "mocap")]
    pub load_sensor: LoadTrackerKind,
}

/// Runs the fault sweep on a runtime of its own, printing a line per flight.
pub fn run_command(args: FaultsArgs) -> Result<(), super::SweepError> {
    if !(args.speedup.is_finite() && args.speedup > 0.0) {
        return Err(SweepError::Config("--speedup must be positive".into()).into());
    }
    let options = SweepOptions {
        out: args.out.clone(),
        speedup: args.speedup,
        quick: args.quick,
        load_sensor: args.load_sensor,
    };
    let started = std::time::Instant::now();
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .map_err(|e| SweepError::Config(format!("tokio runtime: {e}")))?;
    let report = runtime.block_on(run(&options, |done, planned, o| {
        println!(
            "[{done}/{planned}] loss {:.0} % latency {:.0} ms dropouts {} prediction {}: tracking {} swing {} failsafe {} {} ({:.1} s)",
            100.0 * o.loss,
            o.latency_ms,
            if o.dropouts { "on" } else { "off" },
            if o.prediction { "on" } else { "off" },
            o.tracking_rms_m.map_or("-".into(), |r| format!("{r:.3} m")),
            o.max_swing_deg.map_or("-".into(), |s| format!("{s:.0} deg")),
            if o.failsafe_setpoints > 0 { "yes" } else { "no" },
            if o.inside_bounds { "inside" } else { "OUT" },
            o.wall_s
        );
    }))?;
    let margin = |m: Option<f64>| m.map_or("none".into(), |m| format!("{m:.0} ms"));
    println!(
        "latency margin (loop delay added, paper flight inside its bounds): without prediction {}, with prediction {}",
        margin(report.margin_without_prediction_ms),
        margin(report.margin_with_prediction_ms)
    );
    println!(
        "wrote {0}/faults.csv, {0}/margin.csv, {0}/faults.md, {0}/faults.json, {0}/faults_heatmap.png in {1:.0} s",
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::report::markdown;
    use super::*;

    fn outcome(delay: f64, prediction: bool, inside: bool) -> Outcome {
        Outcome {
            loss: 0.0,
            latency_ms: delay / 2.0,
            jitter_ms: 0.0,
            loop_delay_ms: delay,
            dropouts: false,
            prediction,
            completed: true,
            tracking_rms_m: Some(0.05),
            max_swing_deg: Some(15.0),
            estimation_error_n: Some(0.1),
            compliance_error: Some(0.02),
            failsafe_setpoints: 0,
            inside_bounds: inside,
            error: None,
            wall_s: 1.0,
        }
    }

    #[test]
    fn the_margin_is_the_last_delay_before_the_first_flight_outside() {
        let scan = [
            outcome(20.0, false, true),
            outcome(0.0, false, true),
            outcome(40.0, false, false),
            // A lucky flight beyond a failure does not extend the margin.
            outcome(60.0, false, true),
            outcome(0.0, true, false),
        ];
        assert_eq!(margin_ms(&scan, false), Some(20.0));
        assert_eq!(margin_ms(&scan, true), None);
    }

    #[test]
    fn the_tables_have_a_cell_for_every_flight_and_mark_the_ones_outside() {
        let mut grid: Vec<Outcome> = [0.0, 20.0, 40.0]
            .iter()
            .flat_map(|d| {
                [outcome(*d, true, true), {
                    let mut o = outcome(*d, true, *d < 30.0);
                    o.loss = 0.1;
                    o
                }]
            })
            .collect();
        grid[0].tracking_rms_m = None;
        let report = SweepReport {
            bounds: BOUNDS,
            grid,
            margin_scan: vec![outcome(0.0, false, true), outcome(20.0, false, false)],
            margin_without_prediction_ms: Some(0.0),
            margin_with_prediction_ms: None,
        };
        let md = markdown(&report);
        let rows: Vec<&str> = md.lines().filter(|l| l.starts_with("| ")).collect();
        // One header and two loss rows for the grid (no dropouts), a header and two margins, a
        // header and two scan rows.
        assert_eq!(rows.len(), 3 + 3 + 3, "{md}");
        assert!(rows[0].contains("20 ms (40 ms)"), "{}", rows[0]);
        // Every row of a table has as many cells as its header (escaped pipes are not cells).
        let cells = |l: &str| l.replace("\\|", "").matches('|').count();
        assert_eq!(cells(rows[1]), cells(rows[0]));
        assert!(
            rows[1].starts_with("| 0 % | - / 15° / 0.10 N / 2.0 % / 0 / in |"),
            "{}",
            rows[1]
        );
        assert!(rows[2].starts_with("| 10 % |") && rows[2].ends_with("/ **out** |"));
        assert!(md.contains("| prediction off | **0 ms** |"));
        assert!(md.contains("| prediction on (default gains, default `[prediction]`) | none |"));
        assert_eq!(cells(rows[6]), cells(rows[7]));
        assert!(rows[8].starts_with("| 20 ms | off |") && rows[8].ends_with("| **no** |"));
        assert!(!md.contains("Load-tracker dropouts"));
    }

    #[test]
    fn the_full_grid_covers_every_combination_once() {
        let cells = grid(false);
        assert_eq!(cells.len(), LOSSES.len() * LATENCIES_MS.len() * 2);
        let mut names: Vec<String> = cells.iter().map(Cell::name).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), cells.len());
        assert!(cells.iter().all(|c| c.prediction));
    }

    #[test]
    fn the_bridge_is_told_the_added_latency_and_the_sitl_gets_the_faults() {
        let cell = Cell {
            loss: 0.1,
            latency_ms: 50.0,
            jitter_ms: 10.0,
            dropouts: true,
            prediction: true,
        };
        let (sitl, bridge) = configs(&cell, LoadTrackerKind::Mocap).unwrap();
        assert_eq!(sitl.offboard.inbound.latency_ms, 50.0);
        assert_eq!(sitl.offboard.outbound.loss, 0.1);
        assert!(!sitl.load_tracker_dropouts.is_empty());
        let default = BridgeConfig::built_in(false).prediction.actuation_delay_s;
        assert!((bridge.prediction.actuation_delay_s - default - 0.11).abs() < 1e-12);
        assert!(bridge.tuning_file.is_none());
        assert!(!bridge.flight_mcap && BridgeConfig::built_in(false).flight_mcap);
    }
}
