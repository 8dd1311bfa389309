//! `slungload sim`: a scenario in-process, plant and control core in one loop, with the command
//! line's choices of controller, estimator, seed and loop delay laid over the scenario's. Writes
//! state.csv, summary.json, flight.mcap and the plots, prints the figures, and with `--live`
//! replays the flight to Foxglove. A formation scenario (one with `[[vehicles]]`, as
//! `config/duo.toml`) flies the formation's loop instead ([`run_formation`]).

use anyhow::{Context, Result};
use clap::ValueEnum;
use slungload::scenario::Scenario;
use slungload::sim::{self, RunOptions};
use slungload::summary::Summary;
use slungload::{output, plots};
use slungload_core::estimator::MomentumKind;
use slungload_core::flight_controller::FlightControllerKind;
use slungload_core::transfer::ForceCompensation;
use slungload_core::Mode;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args)]
pub struct SimArgs {
    /// Scenario: a name under config/ (paper) or a path to a TOML file.
    #[arg(long, default_value = "paper")]
    scenario: String,
    /// Controller mode (default: the scenario's).
    #[arg(long, value_enum)]
    controller: Option<ControllerArg>,
    /// Flight controller to transfer (default: the scenario's).
    #[arg(long, value_enum)]
    flight_controller: Option<FlightControllerArg>,
    /// Momentum the force estimator balances (default: the scenario's).
    #[arg(long, value_enum)]
    estimator: Option<EstimatorArg>,
    /// How the force estimate enters the inversion (default: the scenario's).
    #[arg(long, value_enum)]
    compensation: Option<CompensationArg>,
    /// Disturbance seed (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    /// Turn the random disturbances d1, d2 off.
    #[arg(long)]
    no_disturbance: bool,
    /// Flight duration, s (default: the scenario's).
    #[arg(long)]
    duration: Option<f64>,
    /// Skip the PNG plots.
    #[arg(long)]
    no_plots: bool,
    /// A delay in the loop, ms, half on the state and half on the setpoint: to find the latency
    /// margin fast (the reported one is `sweep faults`, through the SITL and the bridge).
    #[arg(long, default_value_t = 0.0)]
    loop_delay_ms: f64,
    /// With --loop-delay-ms: predict over the delay as the bridge does (config/px4.toml's
    /// [prediction]).
    #[arg(long)]
    predict: bool,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// Replay the flight live to Foxglove (WebSocket), at the pace it was flown, at this address
    /// (default 127.0.0.1:8765; port 0: a free port, which the log says).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = slungload::view::sinks::DEFAULT_ADDRESS)]
    live: Option<std::net::SocketAddr>,
}

#[derive(Clone, Copy, ValueEnum)]
enum ControllerArg {
    /// Estimator + admittance filter + transferred controller (the paper's method).
    Transferred,
    /// No estimator, no admittance filter, integral action: the comparison case.
    Baseline,
}

#[derive(Clone, Copy, ValueEnum)]
enum FlightControllerArg {
    /// The paper's eq. 22-24.
    SeedPd,
    /// Lee's geometric tracking controller.
    LeeGeometric,
}

impl ControllerArg {
    /// The core's mode it chooses.
    fn mode(self) -> Mode {
        match self {
            ControllerArg::Transferred => Mode::Transferred,
            ControllerArg::Baseline => Mode::Baseline,
        }
    }
}

impl FlightControllerArg {
    /// The core's flight controller it chooses.
    fn kind(self) -> FlightControllerKind {
        match self {
            FlightControllerArg::SeedPd => FlightControllerKind::SeedPd,
            FlightControllerArg::LeeGeometric => FlightControllerKind::LeeGeometric,
        }
    }
}

#[derive(Clone, Copy, ValueEnum)]
enum EstimatorArg {
    /// Total momentum of vehicle and load (unbiased).
    Total,
    /// Load momentum, the paper's eq. 20-21 (biased along the cable).
    Load,
}

#[derive(Clone, Copy, ValueEnum)]
enum CompensationArg {
    /// Estimate in the translational loop and in B (default).
    Full,
    /// The paper's eq. 16 as written: along the cable only.
    Seed,
}

pub fn run(args: SimArgs) -> Result<()> {
    if slungload::formation_scenario::is_formation(&args.scenario) {
        return run_formation(args);
    }
    let mut scenario = Scenario::load(&args.scenario)?;
    if let Some(c) = args.controller {
        scenario.controller.mode = c.mode();
    }
    if let Some(f) = args.flight_controller {
        scenario.controller.flight_controller = f.kind();
    }
    if let Some(e) = args.estimator {
        scenario.controller.estimator.momentum = match e {
            EstimatorArg::Total => MomentumKind::Total,
            EstimatorArg::Load => MomentumKind::Load,
        };
    }
    if let Some(c) = args.compensation {
        scenario.controller.compensation = match c {
            CompensationArg::Full => ForceCompensation::Full,
            CompensationArg::Seed => ForceCompensation::Seed,
        };
    }
    if let Some(d) = args.duration {
        scenario.duration_s = d;
    }
    scenario
        .validate()
        .map_err(|reason| anyhow::anyhow!("scenario {}: {reason}", args.scenario))?;
    let options = RunOptions {
        seed: args.seed.unwrap_or(scenario.seed),
        disturbances: !args.no_disturbance,
    };

    // Logged under the binary's target, `slungload`, which RUST_LOG filters and each line shows.
    tracing::info!(target: "slungload", scenario = %scenario.name, mode = scenario.controller.mode.name(), seed = options.seed, "simulating {} s", scenario.duration_s);
    let started = Instant::now();
    if !(args.loop_delay_ms.is_finite() && args.loop_delay_ms >= 0.0) {
        anyhow::bail!("--loop-delay-ms must be non-negative");
    }
    let delay = sim::LoopDelay {
        state_s: 0.5e-3 * args.loop_delay_ms,
        actuation_s: 0.5e-3 * args.loop_delay_ms,
        prediction: args
            .predict
            .then(|| slungload::bridge::BridgeConfig::built_in(false).prediction),
    };
    let rows =
        sim::run_delayed(&scenario, options, &delay).context("the control core rejected a step")?;
    let elapsed = started.elapsed().as_secs_f64();
    let realtime_factor = scenario.duration_s / elapsed.max(1e-9);

    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut summary = Summary::of(&scenario, &rows, options.seed, options.disturbances);
    summary.realtime_factor = Some(realtime_factor);
    output::write_state_csv(&args.out.join("state.csv"), &rows)?;
    output::write_summary(&args.out.join("summary.json"), &summary)?;
    let unix_start_ns = slungload::view::tap::unix_ns();
    slungload::view::record_rows(&args.out.join("flight.mcap"), "/sim", &rows, unix_start_ns)?;
    if !args.no_plots {
        let files = plots::write_all(&args.out, &rows)?;
        tracing::info!(target: "slungload", "wrote {} plots", files.len());
    }

    println!(
        "scenario {} ({}, {}), seed {}, disturbances {}",
        summary.scenario,
        summary.mode,
        summary.flight_controller,
        summary.seed,
        if summary.disturbances { "on" } else { "off" }
    );
    print_tracking_and_pushes(
        summary.tracking_window_s,
        summary.tracking_rms_m,
        summary.tracking_max_m,
        &summary.holds,
    );
    if let Some(i) = &summary.identified {
        println!(
            "  identified: load mass {:.3} kg (config {} kg), thrust scale {:.3}, cable {:.3} m (config {} m)",
            i.load_mass_kg,
            i.configured_load_mass_kg,
            i.thrust_scale,
            i.cable_length_m,
            i.configured_cable_length_m
        );
    }
    println!(
        "  max tilt {:.1} deg, max cable angle {:.1} deg, tension {:.2}..{:.2} N",
        summary.max_tilt_deg,
        summary.max_cable_angle_deg,
        summary.tension_range_n[0],
        summary.tension_range_n[1]
    );
    println!(
        "  real-time factor {:.0}x ({:.1} ms for {} s)",
        realtime_factor,
        elapsed * 1e3,
        scenario.duration_s
    );
    println!("  wrote {}", args.out.display());
    if let Some(address) = args.live {
        let context = foxglove::Context::new();
        let mut live = slungload::view::Sinks::default();
        let at = live.add_live_blocking(&context, &slungload::view::LiveConfig { address })?;
        println!(
            "  waiting for a Foxglove client at ws://{at} to replay the flight at its own pace"
        );
        live.wait_for_client();
        slungload::view::replay_rows(&context, "/sim", &rows)?;
        live.close()?;
    }
    Ok(())
}

/// `sim` on a formation scenario: the same outputs (state.csv with every vehicle's columns,
/// summary.json, the plots), from `formation_sim`. The single vehicle's options that a formation
/// has no counterpart for are refused.
fn run_formation(args: SimArgs) -> Result<()> {
    use slungload::formation_scenario::FormationScenario;
    use slungload::formation_sim::{self, FormationSummary};
    let unsupported = [
        (args.estimator.is_some(), "--estimator"),
        (args.compensation.is_some(), "--compensation"),
        (args.loop_delay_ms != 0.0, "--loop-delay-ms"),
        (args.predict, "--predict"),
        (args.live.is_some(), "--live"),
    ];
    if let Some((_, flag)) = unsupported.iter().find(|(given, _)| *given) {
        anyhow::bail!("{flag} is not available for a formation scenario");
    }
    let mut scenario = FormationScenario::load(&args.scenario)?;
    if let Some(c) = args.controller {
        scenario.controller.mode = c.mode();
    }
    if let Some(f) = args.flight_controller {
        scenario.controller.flight_controller = f.kind();
    }
    if let Some(d) = args.duration {
        scenario.duration_s = d;
    }
    scenario
        .validate()
        .map_err(|reason| anyhow::anyhow!("scenario {}: {reason}", args.scenario))?;
    let options = RunOptions {
        seed: args.seed.unwrap_or(scenario.seed),
        disturbances: !args.no_disturbance,
    };
    let mode = scenario.controller.mode.name();
    tracing::info!(target: "slungload", scenario = %scenario.name, mode, vehicles = scenario.vehicles.len(), seed = options.seed, "simulating {} s", scenario.duration_s);
    let started = Instant::now();
    let rows =
        formation_sim::run(&scenario, options).context("the control core rejected a step")?;
    let elapsed = started.elapsed().as_secs_f64();
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let mut summary = FormationSummary::of(&scenario, &rows, options);
    summary.realtime_factor = Some(scenario.duration_s / elapsed.max(1e-9));
    output::write_formation_state_csv(&args.out.join("state.csv"), &rows, mode)?;
    output::write_summary(&args.out.join("summary.json"), &summary)?;
    if !args.no_plots {
        let files = slungload::formation_plots::write_all(&args.out, &rows)?;
        tracing::info!(target: "slungload", "wrote {} plots", files.len());
    }
    println!(
        "scenario {} ({mode}, {} vehicles), seed {}, disturbances {}",
        summary.scenario,
        summary.vehicles,
        summary.seed,
        if summary.disturbances { "on" } else { "off" }
    );
    print_tracking_and_pushes(
        summary.tracking_window_s,
        summary.tracking_rms_m,
        summary.tracking_max_m,
        &summary.holds,
    );
    let tensions: Vec<String> = summary
        .tension_range_n
        .iter()
        .map(|[lo, hi]| format!("{lo:.2}..{hi:.2}"))
        .collect();
    println!(
        "  vehicles at least {:.3} m apart (config {:.3} m), max tilt {:.1} deg, tensions {} N",
        summary.min_separation_m,
        summary.configured_min_separation_m,
        summary.max_tilt_deg,
        tensions.join(", ")
    );
    println!(
        "  shares clamped {:.1} % of steps, demands refused {} steps, a cable slack {} steps",
        100.0 * summary.clamped_fraction,
        summary.refused_steps,
        summary.slack_steps
    );
    println!(
        "  real-time factor {:.0}x ({:.1} ms for {} s)",
        summary.realtime_factor.unwrap_or(0.0),
        elapsed * 1e3,
        scenario.duration_s
    );
    println!("  wrote {}", args.out.display());
    Ok(())
}

/// The load's tracking over `window_s` and each push's estimate and compliance, one line each: the
/// same for one vehicle and for a formation.
fn print_tracking_and_pushes(
    window_s: [f64; 2],
    rms_m: f64,
    max_m: f64,
    holds: &[slungload::summary::HoldFigures],
) {
    println!(
        "  tracking RMS |p_L - p_des| over [{}, {}] s: {rms_m:.4} m (max {max_m:.4} m)",
        window_s[0], window_s[1]
    );
    for (i, h) in holds.iter().enumerate() {
        let est = h
            .estimation_error_n
            .map_or("-".to_string(), |e| format!("{e:.3} N"));
        println!(
            "  push {} at t = {:.2} s: |f_hat - f_ext| = {est}, p_des - p_ref off K^-1 f by {:.1} %, load displaced {:.3} m",
            i + 1,
            h.t_s,
            100.0 * h.compliance_error_ratio,
            h.load_displacement_m
        );
    }
}
