//! `slungload demo`: the main job. The bridge flies the paper scenario with its pushes on the
//! bundled SITL (`--autopilot own`, SITL and bridge as MAVLink peers over loopback), or on the real
//! ArduCopter or PX4 SITL firmware with our plant as its physics; then hands back and lands, and
//! prints the figures.

use super::{shutdown_signal, FlavorArg};
use anyhow::Result;
use clap::ValueEnum;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DemoArgs {
    /// SITL speedup (the bundled SITL: 5; the firmware: the cap of its lockstep, 20).
    #[arg(long)]
    speedup: Option<f64>,
    /// Output directory.
    #[arg(long, default_value = "out/demo")]
    out: PathBuf,
    /// Seconds of sim time the bridge flies the paper scenario.
    #[arg(long, default_value_t = 30.0)]
    fly: f64,
    /// Which autopilot the SITL imitates.
    #[arg(long, value_enum, default_value = "px4")]
    flavor: FlavorArg,
    /// Which autopilot flies: the bundled SITL's model (`own`, in `--flavor`), or the real firmware on
    /// our plant: ArduCopter (`ardupilot-sitl`) or PX4 (`px4-sitl`).
    #[arg(long, value_enum, default_value = "own")]
    autopilot: AutopilotArg,
    /// The firmware: the ArduCopter SITL executable (default: ../shared/ardupilot/arducopter), or the
    /// PX4 folder with bin/px4 and etc/ (default: ../shared/px4).
    #[arg(long)]
    firmware: Option<PathBuf>,
    /// The frame of the load tracker's samples: absolute in the EKF's frame (motion capture), or
    /// relative to the vehicle in its body frame (a sensor on the vehicle).
    #[arg(long, value_enum, default_value = "local-ned")]
    load_frame: slungload::sitl_server::config::LoadTrackerFrame,
    /// What senses the load: motion capture, or an encoder at the hook that publishes the relative
    /// form (`[load_tracker.cable_angle]` in config/sitl.toml).
    #[arg(long, value_enum, default_value = "mocap")]
    load_sensor: slungload::sitl_server::config::LoadTrackerKind,
    /// Where the vehicle's state comes from: indoors (`exact`), or outdoors on GPS
    /// (`outdoor-gps`): a firmware's EKF fuses config/sitl.toml's `[gps]` receiver and `[imu]`, and
    /// the bundled SITL gives an outdoor EKF's errors (`SensorNoise::OUTDOOR_GPS`).
    #[arg(long, value_enum, default_value = "exact")]
    vehicle_state: slungload::sitl_server::config::VehicleState,
    /// The airframe the plant simulates, with its pushes: a scenario under config/ or a path
    /// (default: the SITL config's, the paper's). With `--config`, fly your own airframe first here;
    /// the firmware's parameters follow its mass, inertia and thrust.
    #[arg(long)]
    scenario: Option<String>,
    /// The bridge config the bridge flies with (default: the built-in config/px4.toml or
    /// config/ardupilot.toml, the paper's airframe; on PX4 with `--vehicle-state outdoor-gps`,
    /// config/px4_outdoor.toml).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Fly with a bridge of its own process, this command line (`bridge` and its flags are
    /// appended): another build, e.g. "qemu-aarch64 -L /usr/aarch64-linux-gnu
    /// target/aarch64-unknown-linux-gnu/release/slungload". It loads the same bridge config.
    #[arg(long)]
    bridge_exe: Option<String>,
    /// Serve the flight live to Foxglove (WebSocket) at this address (default 127.0.0.1:8765;
    /// port 0: a free port, which the log says).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = slungload::view::sinks::DEFAULT_ADDRESS)]
    live: Option<std::net::SocketAddr>,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum AutopilotArg {
    /// The bundled SITL (our plant and our model of the autopilot).
    Own,
    /// The ArduCopter SITL firmware, with our plant as its JSON physics.
    ArdupilotSitl,
    /// The PX4 SITL firmware, with our plant as its MAVLink HIL simulator.
    Px4Sitl,
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// A flight's figures, as every demo prints them: tracking, per push estimation, compliance and
/// displacement; tracking in the estimator's frame, the offset from the reference, the setpoints'
/// steps and the vehicle estimate's errors.
struct FlightFigures<'a> {
    tracking_rms_m: f64,
    holds: &'a [slungload::summary::HoldFigures],
    estimate_tracking_rms_m: f64,
    reference_offset_rms_m: f64,
    setpoint_steps: &'a slungload::flight_figures::SetpointSteps,
    vehicle_estimate: &'a slungload::flight_figures::EstimateErrors,
}

/// The [`FlightFigures`] of a demo's summary. Each autopilot's demo has a summary of its own
/// (`DemoSummary`, `FirmwareDemoSummary`, `Px4DemoSummary`), with these fields named alike.
macro_rules! flight_figures {
    ($summary:expr) => {
        FlightFigures {
            tracking_rms_m: $summary.tracking_rms_m,
            holds: &$summary.holds,
            estimate_tracking_rms_m: $summary.estimate_tracking_rms_m,
            reference_offset_rms_m: $summary.reference_offset_rms_m,
            setpoint_steps: &$summary.setpoint_steps,
            vehicle_estimate: &$summary.vehicle_estimate,
        }
    };
}

/// A demo's [`FlightFigures`], over the `fly_s` seconds it flew.
fn print_flight_figures(fly_s: f64, figures: &FlightFigures) {
    let tracking_rms_m = figures.tracking_rms_m;
    println!("  tracking RMS |p_L (truth) - p_des| over [+5, +{fly_s}] s: {tracking_rms_m:.4} m");
    println!(
        "  tracking RMS in the vehicle estimator's frame (the bridge's p_L - p_des): {:.4} m; the load's RMS offset from p_ref: {:.4} m",
        figures.estimate_tracking_rms_m, figures.reference_offset_rms_m
    );
    for (i, h) in figures.holds.iter().enumerate() {
        println!(
            "  push {}: |f_hat - f_ext| = {}, p_des - p_ref off K^-1 f by {:.1} %, load displaced {:.3} m",
            i + 1,
            h.estimation_error_n.map_or("-".into(), |e| format!("{e:.3} N")),
            100.0 * h.compliance_error_ratio,
            h.load_displacement_m
        );
        if let (Some(f), Some(e), Some(c)) = (
            h.estimate_attitude_force_n,
            h.estimation_error_beyond_attitude_n(),
            h.compliance_error_beyond_attitude,
        ) {
            println!(
                "    the vehicle estimate's tilt error puts {:.3} N into f_hat; less that, |f_hat - f_ext| = {e:.3} N and p_des - p_ref is off by {:.1} %",
                slungload_core::Vec3::from(f).norm(),
                100.0 * c
            );
        }
    }
    let (s, e) = (figures.setpoint_steps, figures.vehicle_estimate);
    println!(
        "  setpoints from one to the next: attitude {:.2} deg RMS (p99 {:.2} deg), thrust {:.3} N RMS; {} hold setpoints while engaged",
        s.attitude_rms_deg, s.attitude_p99_deg, s.thrust_rms_n, s.holds_while_engaged
    );
    println!(
        "  the vehicle state flown on, against the truth: position {:.3} m RMS ({:.3} m horizontal), velocity {:.4} m/s RMS, step to step {:.4} m / {:.4} m/s, correlation {:.2} s / {:.2} s",
        e.position_rms_m,
        e.horizontal_position_rms_m,
        e.velocity_rms_mps,
        e.position_step_rms_m,
        e.velocity_step_rms_mps,
        e.position_correlation_s,
        e.velocity_correlation_s
    );
}

/// A firmware flight's attitude comparison, lockstep and bridge figures.
fn print_lockstep_flight(
    firmware: &str,
    attitude: Option<&slungload::ardupilot_json::attitude::AttitudeComparison>,
    physics: &slungload::lockstep::PhysicsReport,
    wall_time_s: f64,
    bridge: &slungload::bridge::BridgeReport,
) {
    if let Some(a) = attitude {
        println!(
            "  attitude tracking, same setpoints: {firmware} tilt error {:.2} deg RMS, lag {:.0} ms; our model {:.2} deg, {:.0} ms",
            a.firmware.tilt_error_rms_rad.to_degrees(),
            a.firmware.lag_s * 1e3,
            a.model.tilt_error_rms_rad.to_degrees(),
            a.model.lag_s * 1e3
        );
    }
    println!(
        "  lockstep: {} steps, {:.1} s of sim time, real-time factor {:.1}, {} waits for the bridge ({:.2} s); run {:.1} s wall",
        physics.steps,
        physics.sim_time_s,
        physics.real_time_factor,
        physics.companion_waits,
        physics.companion_wait_s,
        wall_time_s
    );
    println!(
        "  setpoints sent {} (logged {}), holds {}, rejected states {}, disengagements {}",
        bridge.setpoints_sent,
        bridge.setpoint_rows,
        bridge.hold_setpoints,
        bridge.rejected_states,
        bridge.disengagements
    );
}

pub fn run(args: DemoArgs) -> Result<()> {
    let default_speedup = match args.autopilot {
        AutopilotArg::Own => 5.0,
        AutopilotArg::ArdupilotSitl => 20.0,
        AutopilotArg::Px4Sitl => 10.0,
    };
    let speedup = args.speedup.unwrap_or(default_speedup);
    if !(speedup.is_finite() && speedup > 0.0 && args.fly.is_finite() && args.fly > 0.0) {
        anyhow::bail!("--speedup and --fly must be positive");
    }
    let flavor = match (args.autopilot, args.flavor) {
        (AutopilotArg::ArdupilotSitl, _) | (AutopilotArg::Own, FlavorArg::Ardupilot) => {
            slungload_sitl::stock::Flavor::Ardupilot
        }
        (AutopilotArg::Px4Sitl, _) | (AutopilotArg::Own, FlavorArg::Px4) => {
            slungload_sitl::stock::Flavor::Px4
        }
    };
    let (mut sitl, bridge) = slungload::demo::airframe_configs(
        flavor,
        args.scenario.as_deref(),
        args.config.as_deref(),
        args.vehicle_state,
    )?;
    sitl.load_tracker_frame = args.load_frame;
    sitl.load_tracker.kind = args.load_sensor;
    let live = args
        .live
        .map(|address| slungload::view::LiveConfig { address });
    if args.autopilot != AutopilotArg::Own {
        let flight = slungload::demo::Flight {
            sitl,
            bridge,
            bridge_command: args
                .bridge_exe
                .as_deref()
                .map(|c| c.split_whitespace().map(str::to_string).collect()),
            live,
        };
        return match args.autopilot {
            AutopilotArg::ArdupilotSitl => firmware_demo_command(&args, speedup, flight),
            _ => px4_demo_command(&args, speedup, flight),
        };
    }
    let options = slungload::demo::DemoOptions {
        speedup,
        out: args.out.clone(),
        fly_s: args.fly,
        flavor,
        live,
    };
    let scenario_name = sitl.scenario.clone();
    let summary = match args.bridge_exe {
        None => runtime()?.block_on(slungload::demo::run_with(options, sitl, bridge))?,
        Some(command) => {
            let config = args.config.clone().unwrap_or_else(|| {
                let shipped = slungload::demo::shipped_bridge_config(flavor, args.vehicle_state);
                PathBuf::from("config").join(shipped.file_name())
            });
            let process = slungload::demo::BridgeProcess {
                command: command.split_whitespace().map(str::to_string).collect(),
                config,
                scenario: scenario_name.clone(),
            };
            runtime()?.block_on(slungload::demo::run_with_bridge_process(
                options, sitl, bridge, process,
            ))?
        }
    };
    println!(
        "demo: the bridge flew scenario '{}' on the SITL ({flavor:?} flavour) from t = {:.2} s",
        scenario_name, summary.engaged_at_s
    );
    print_flight_figures(args.fly, &flight_figures!(summary));
    println!(
        "  setpoints sent {} (logged {}), holds {}, rejected states {}",
        summary.bridge.setpoints_sent,
        summary.bridge.setpoint_rows,
        summary.bridge.hold_setpoints,
        summary.bridge.rejected_states
    );
    println!("  wrote {}", slungload::demo::describe(&args.out));
    Ok(())
}

fn firmware_demo_command(
    args: &DemoArgs,
    speedup: f64,
    flight: slungload::demo::Flight,
) -> Result<()> {
    use slungload::ardupilot_json::{demo, firmware};
    let scenario_name = flight.sitl.scenario.clone();
    let options = demo::FirmwareDemoOptions {
        firmware: firmware::resolve(args.firmware.as_deref())?,
        speedup,
        out: args.out.clone(),
        fly_s: args.fly,
        ending: demo::Ending::Land,
        flight,
    };
    // Ctrl-C or SIGTERM: the demo's future is dropped, which stops the firmware and its physics.
    let s = runtime()?.block_on(async {
        tokio::select! {
            r = demo::run(options) => Ok(r?),
            _ = shutdown_signal() => Err(anyhow::anyhow!("interrupted; the firmware was stopped")),
        }
    })?;
    println!(
        "demo: the bridge flew scenario '{}' on the ArduCopter SITL firmware from t = {:.2} s (pushes from {:.2} s)",
        scenario_name, s.engaged_at_s, s.force_origin_s
    );
    println!(
        "  hover thrust commanded by the firmware {:.4} (its MOT_THST_HOVER {:.3}) -> bridge thrust curve {:.2} N at full thrust",
        s.hover_thrust, s.mot_thst_hover, s.calibrated_max_thrust_n
    );
    print_flight_figures(args.fly, &flight_figures!(s));
    print_lockstep_flight(
        "ArduCopter",
        s.attitude.as_ref(),
        &s.physics,
        s.wall_time_s,
        &s.bridge,
    );
    println!(
        "  wrote {} and {}/firmware.log",
        slungload::demo::describe(&args.out),
        args.out.display()
    );
    Ok(())
}

fn px4_demo_command(args: &DemoArgs, speedup: f64, flight: slungload::demo::Flight) -> Result<()> {
    use slungload::px4_hil::{demo, firmware};
    let scenario_name = flight.sitl.scenario.clone();
    let options = demo::Px4DemoOptions {
        firmware: firmware::resolve(args.firmware.as_deref())?,
        speedup,
        out: args.out.clone(),
        fly_s: args.fly,
        ending: demo::Ending::HandBack,
        signing: None,
        tracker_own_clock_s: None,
        flight,
    };
    // Ctrl-C or SIGTERM: the demo's future is dropped, which stops PX4 and its physics.
    let s = runtime()?.block_on(async {
        tokio::select! {
            r = demo::run(options) => Ok(r?),
            _ = shutdown_signal() => Err(anyhow::anyhow!("interrupted; PX4 was stopped")),
        }
    })?;
    println!(
        "demo: the bridge flew scenario '{}' on the PX4 SITL firmware from t = {:.2} s (pushes from {:.2} s)",
        scenario_name, s.engaged_at_s, s.force_origin_s
    );
    println!(
        "  hover thrust commanded by PX4 {:.4} (its MPC_THR_HOVER {:.3}) -> bridge thrust curve {:.2} N at full thrust",
        s.hover_thrust, s.mpc_thr_hover, s.calibrated_max_thrust_n
    );
    print_flight_figures(args.fly, &flight_figures!(s));
    print_lockstep_flight(
        "PX4",
        s.attitude.as_ref(),
        &s.physics,
        s.wall_time_s,
        &s.bridge,
    );
    println!(
        "  PX4 reported {} ATTITUDE_TARGETs, {} of them bad; SL_ADM_K through PX4's forwarding: {:?}",
        s.attitude_targets, s.bad_attitude_targets, s.tuned_over_px4
    );
    println!(
        "  wrote {} and {}/px4.log",
        slungload::demo::describe(&args.out),
        args.out.display()
    );
    Ok(())
}
