//! The `slungload` command line.

use anyhow::{Context, Result};
use clap::{Parser, Subcommand, ValueEnum};
use slungload::bridge::tuning::{self, TunedValue};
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

#[derive(Parser)]
#[command(
    name = "slungload",
    version,
    about = "Compliant control of a drone's slung load: the transferred flight controller, its plant and its tools"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario in-process (plant and control core in one loop) and write state.csv,
    /// summary.json and the plots.
    Sim(SimArgs),
    /// Run the bundled SITL vehicle: the plant as a PX4 (default) or ArduPilot autopilot on MAVLink 2
    /// over UDP, with a load tracker. Ctrl-C or SIGTERM stops it.
    Sitl(SitlArgs),
    /// Push the load of a running SITL, as a person would: sends MAV_CMD_USER_1 (force N, E, D in
    /// newtons, duration in seconds) to its load tracker component and waits for the ack.
    Push(PushArgs),
    /// The bridge: the companion service that flies a stock PX4 or ArduPilot autopilot with the
    /// transferred controller, over MAVLink.
    Bridge(BridgeArgs),
    /// Read a bridge config and print what follows from it for its airframe: the hover thrust, the
    /// pendulum beside the loops' bandwidths, the tilt of the largest push, the displacement per
    /// newton. Warns where a choice is unsafe, and why. Exits 1 if the config is refused, 2 if
    /// `--deny-warnings` and a warning was given.
    Check(CheckArgs),
    /// The values tuned in flight (PARAM_SET to component 191) that a bridge config's tuning file
    /// keeps, beside the config's; with `--drop`, removes them, so that the config flies as written.
    Tuning(TuningArgs),
    /// The main job on the bundled SITL: SITL and bridge as MAVLink peers over loopback; arm, take
    /// off, OFFBOARD, the paper scenario with its pushes, hand back, land. Prints the figures.
    Demo(DemoArgs),
    /// Many flights, reduced to tables and plots: Monte Carlo over seeds (shardable, with merge), the
    /// model-mismatch table, and the fault matrix with the latency margin.
    Sweep(slungload::sweep::SweepArgs),
    /// Fuzz the bridge's intake (bytes, frames, state, control step) and the config parsers with
    /// mutations of recorded real traffic; every setpoint out is checked. Exits non-zero on a finding.
    Fuzz(FuzzArgs),
}

#[derive(clap::Args)]
struct CheckArgs {
    /// The bridge config (config/px4.toml, config/ardupilot.toml, or one's own).
    file: PathBuf,
    /// Exit 2 when a warning was given (for CI and scripts).
    #[arg(long)]
    deny_warnings: bool,
}

#[derive(clap::Args)]
struct TuningArgs {
    /// The bridge config whose tuning file to read.
    file: PathBuf,
    /// Remove the tuning file.
    #[arg(long)]
    drop: bool,
}

#[derive(clap::Args)]
struct FuzzArgs {
    /// Inputs to run.
    #[arg(long, default_value_t = 100_000)]
    inputs: u64,
    /// Folder of recorded traffic (*.mavdg).
    #[arg(long, default_value = "tests/corpus")]
    corpus: PathBuf,
    /// Seed of the run; input i of a seed is the same on every run.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Index of the first input (with --inputs 1, replays a finding).
    #[arg(long, default_value_t = 0)]
    first: u64,
    /// Where to write the inputs of findings.
    #[arg(long)]
    artifacts: Option<PathBuf>,
    /// Where to write the report (JSON); it is printed too.
    #[arg(long)]
    report: Option<PathBuf>,
}

#[derive(clap::Args)]
struct BridgeArgs {
    /// Bridge config (default: config/px4.toml, else the built-in one).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The autopilot link: udpin:ADDR:PORT, udpout:ADDR:PORT, tcpout:ADDR:PORT, serial:PORT:BAUD.
    #[arg(long)]
    link: Option<String>,
    /// Where setpoints.csv, state.csv, events.csv and flight.mcap go.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Serve the live view to Foxglove (WebSocket) at this address, instead of the config's
    /// `[live]` (default 127.0.0.1:8765; port 0: a free port, which the log says).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = slungload::view::sinks::DEFAULT_ADDRESS)]
    live: Option<std::net::SocketAddr>,
    /// The file of values tuned over MAVLink, instead of the config's `tuning_file`.
    #[arg(long)]
    tuning_file: Option<PathBuf>,
    /// The directory of what the bridge keeps between runs, instead of the config's `state_dir`
    /// (the packaged service: /var/lib/slungload).
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Fly this sim scenario's reference (a name under config/ or a path) instead of the config's
    /// `reference`: against the bundled SITL flying the same scenario.
    #[arg(long)]
    fly_scenario: Option<String>,
}

#[derive(clap::Args)]
struct DemoArgs {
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
    /// config/ardupilot.toml, the paper's airframe).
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

#[derive(clap::Args)]
struct PushArgs {
    /// Force on the load, NED, N: north,east,down (e.g. 2,0,0).
    #[arg(
        long,
        value_delimiter = ',',
        allow_negative_numbers = true,
        required = true
    )]
    force: Vec<f32>,
    /// How long the push lasts, s.
    #[arg(long, default_value_t = 3.0)]
    duration: f32,
    /// The SITL's address (its offboard link).
    #[arg(long, default_value = "127.0.0.1:14580")]
    to: std::net::SocketAddr,
    /// Target system.
    #[arg(long, default_value_t = 1)]
    system: u8,
    /// Target component (the load tracker).
    #[arg(long, default_value_t = 25)]
    component: u8,
}

#[derive(clap::Args)]
struct SitlArgs {
    /// SITL config (default: config/sitl.toml, else the built-in one).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Which autopilot to imitate.
    #[arg(long, value_enum)]
    flavor: Option<FlavorArg>,
    /// Sim seconds per wall second.
    #[arg(long)]
    speedup: Option<f64>,
    /// Scenario for plant, disturbances and pushes.
    #[arg(long)]
    scenario: Option<String>,
    /// Seed of disturbances, noise and link faults.
    #[arg(long)]
    seed: Option<u64>,
    /// Instance: offsets ports and system id, as PX4's -i.
    #[arg(long, short = 'i')]
    instance: Option<u16>,
    /// Where to write the ground truth state.csv.
    #[arg(long)]
    log_dir: Option<PathBuf>,
    /// Which autopilot flies the plant: our model of one (`own`), the real ArduCopter SITL firmware
    /// with our plant as its JSON physics (`ardupilot-json`), or the real PX4 SITL firmware with our
    /// plant as its MAVLink HIL simulator (`px4-hil`).
    #[arg(long, value_enum, default_value = "own")]
    backend: BackendArg,
    /// The firmware: the ArduCopter SITL executable for `ardupilot-json` (default:
    /// ../shared/ardupilot/arducopter), or the PX4 folder (bin/px4, etc/) for `px4-hil` (default:
    /// ../shared/px4). See docs/px4.md and docs/ardupilot.md.
    #[arg(long)]
    firmware: Option<PathBuf>,
    /// With `px4-hil` and `--log-dir`: PX4 writes its ULog, kept in LOG_DIR/px4/log (off otherwise).
    #[arg(long)]
    ulog: bool,
    /// Serve the ground truth live to Foxglove (WebSocket) at this address (default 127.0.0.1:8765;
    /// port 0: a free port, which the log says).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = slungload::view::sinks::DEFAULT_ADDRESS)]
    live: Option<std::net::SocketAddr>,
    /// What senses the load (default: the config's `[load_tracker]`).
    #[arg(long, value_enum)]
    load_sensor: Option<slungload::sitl_server::config::LoadTrackerKind>,
    /// The frame of the load tracker's samples (default: the config's).
    #[arg(long, value_enum)]
    load_frame: Option<slungload::sitl_server::config::LoadTrackerFrame>,
    /// Where the vehicle's state comes from: `outdoor-gps` gives a firmware's EKF the config's
    /// `[gps]` receiver and `[imu]` (default: the config's `vehicle_state`).
    #[arg(long, value_enum)]
    vehicle_state: Option<slungload::sitl_server::config::VehicleState>,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum BackendArg {
    /// The bundled SITL: our plant and our model of a PX4 or ArduPilot autopilot, on MAVLink over UDP.
    Own,
    /// The real ArduCopter SITL firmware, started here, on our plant through its JSON interface.
    ArdupilotJson,
    /// The real PX4 SITL firmware, started here, on our plant through MAVLink HIL (simulator_mavlink
    /// on TCP 4560 + instance), in lockstep.
    Px4Hil,
}

#[derive(Clone, Copy, ValueEnum)]
enum FlavorArg {
    /// PX4: OFFBOARD, COM_OF_LOSS_T.
    Px4,
    /// ArduPilot Copter: GUIDED, GUID_OPTIONS, GUID_TIMEOUT.
    Ardupilot,
}

#[derive(clap::Args)]
struct SimArgs {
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

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // A sweep flies dozens of flights: their info lines would bury its progress.
    let level = match cli.command {
        Command::Sweep(_) => "warn",
        _ => "info",
    };
    {
        use tracing_subscriber::prelude::*;
        tracing_subscriber::registry()
            .with(
                tracing_subscriber::EnvFilter::try_from_default_env()
                    .unwrap_or_else(|_| level.into()),
            )
            .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
            // The live view's and the MCAP's `/log`, when a view takes the lines.
            .with(slungload::view::tap::layer())
            .init();
    }
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Sim(args) => sim_command(args),
        Command::Sitl(args) => sitl_command(args),
        Command::Push(args) => push_command(args),
        Command::Bridge(args) => bridge_command(args),
        Command::Demo(args) => demo_command(args),
        Command::Check(args) => check_command(args),
        Command::Tuning(args) => tuning_command(args),
        Command::Sweep(args) => Ok(slungload::sweep::run(args)?),
        Command::Fuzz(args) => fuzz_command(args),
    }
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

fn bridge_command(args: BridgeArgs) -> Result<()> {
    let mut config = slungload::bridge::BridgeConfig::load_with_state_dir(
        args.config.as_deref(),
        args.state_dir.as_deref(),
    )?;
    if let Some(link) = args.link {
        config.link = link;
    }
    if let Some(log) = args.log {
        config.log_dir = Some(log);
    }
    if let Some(address) = args.live {
        config.live = Some(slungload::view::LiveConfig { address });
    }
    if let Some(tuning_file) = args.tuning_file {
        config.tuning_file = Some(tuning_file);
    }
    if let Some(name) = args.fly_scenario {
        config.fly_scenario_reference(&Scenario::load(&name)?);
    }
    // One thread: the receive-to-send path never crosses threads, which keeps its latency low.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let report = runtime.block_on(slungload::bridge::run(config, shutdown_signal()))?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

fn fuzz_command(args: FuzzArgs) -> Result<()> {
    use slungload::fuzz::{corpus, Fuzzer, Options};
    let fuzzer = Fuzzer::new(corpus::load_dir(&args.corpus)?)?;
    let options = Options {
        inputs: args.inputs,
        seed: args.seed,
        first: args.first,
        artifacts: args.artifacts,
    };
    let every = (args.inputs / 20).clamp(1, 50_000);
    let report = fuzzer.run(&options, every, |r| {
        eprintln!(
            "fuzz: {}/{} inputs, {:.0} s, {} panics, {} bad setpoints ({} checked), {} bad other",
            r.inputs,
            args.inputs,
            r.elapsed_s,
            r.panics,
            r.bad_setpoints,
            r.setpoints_checked,
            r.bad_other_messages
        )
    });
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(path) = &args.report {
        std::fs::write(path, &json).with_context(|| format!("cannot write {}", path.display()))?;
    }
    println!("{json}");
    if !report.clean() {
        anyhow::bail!(
            "{} panics, {} bad setpoints, {} bad other messages; replay one with --seed {} --first INDEX --inputs 1",
            report.panics,
            report.bad_setpoints,
            report.bad_other_messages,
            args.seed
        );
    }
    Ok(())
}

/// The values `config`'s tuning file holds over it, and the controller config they make.
fn saved_tuning(
    config: &slungload::bridge::BridgeConfig,
) -> Result<Option<(Vec<TunedValue>, slungload_core::ControllerConfig)>> {
    let Some(path) = &config.tuning_file else {
        return Ok(None);
    };
    let tuned = tuning::read(path, &config.controller)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(tuned.map(|t| (tuning::differences(&config.controller, &t), t)))
}

fn print_tuned(path: &std::path::Path, values: &[TunedValue]) {
    println!(
        "{} tuned value(s) in {} fly instead of the config's:",
        values.len(),
        path.display()
    );
    for v in values {
        println!("  {} = {} (config: {})", v.name, v.tuned, v.configured);
    }
}

fn tuning_command(args: TuningArgs) -> Result<()> {
    let config = slungload::bridge::BridgeConfig::load(Some(&args.file))?;
    let Some(path) = config.tuning_file.clone() else {
        println!("{} keeps no tuning file", args.file.display());
        return Ok(());
    };
    match saved_tuning(&config) {
        Ok(None) => {
            println!("no tuned values ({} does not exist)", path.display());
            return Ok(());
        }
        Ok(Some((values, _))) => print_tuned(&path, &values),
        // Unreadable or refused, the bridge ignores it; it can still be dropped.
        Err(e) => println!("{e}: the bridge ignores this tuning file"),
    }
    if args.drop {
        std::fs::remove_file(&path)?;
        println!("dropped {}: the config flies as written", path.display());
    }
    Ok(())
}

fn check_command(args: CheckArgs) -> Result<()> {
    use slungload::bridge::check;
    let mut config = slungload::bridge::BridgeConfig::load(Some(&args.file)).unwrap_or_else(|e| {
        eprintln!("error: {e}");
        std::process::exit(1)
    });
    // The figures are of what will fly: the saved tuned values over the config's. A tuning file
    // the bridge would ignore is said, and the config's own values are checked.
    match (saved_tuning(&config), config.tuning_file.clone()) {
        (Ok(Some((values, tuned))), Some(path)) => {
            if !values.is_empty() {
                print_tuned(&path, &values);
                println!(
                    "  (drop them with: slungload tuning {} --drop)",
                    args.file.display()
                );
            }
            config.controller = tuned;
        }
        (Err(e), _) => println!("warning: {e}: the bridge ignores this tuning file"),
        _ => {}
    }
    let found = check::check(&config);
    println!(
        "{}: vehicle {} kg, load {} kg, cable {} m",
        args.file.display(),
        config.vehicle.mass_kg,
        config.load.mass_kg,
        config.load.cable_length_m
    );
    let width = found
        .figures
        .iter()
        .map(|f| f.name.len())
        .max()
        .unwrap_or(0);
    for f in &found.figures {
        println!("  {:width$}  {}", f.name, f.value);
    }
    if found.warnings.is_empty() {
        println!("no warnings");
    }
    for w in &found.warnings {
        println!("warning: {w}");
    }
    if args.deny_warnings && !found.warnings.is_empty() {
        std::process::exit(2);
    }
    Ok(())
}

fn demo_command(args: DemoArgs) -> Result<()> {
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
    )?;
    sitl.load_tracker_frame = args.load_frame;
    sitl.load_tracker.kind = args.load_sensor;
    sitl.set_vehicle_state(args.vehicle_state);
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
                PathBuf::from(match flavor {
                    slungload_sitl::stock::Flavor::Ardupilot => "config/ardupilot.toml",
                    slungload_sitl::stock::Flavor::Px4 => "config/px4.toml",
                })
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
    print_flight_figures(
        args.fly,
        summary.tracking_rms_m,
        &summary.holds,
        &MoreFigures {
            estimate_tracking_rms_m: summary.estimate_tracking_rms_m,
            reference_offset_rms_m: summary.reference_offset_rms_m,
            setpoint_steps: &summary.setpoint_steps,
            vehicle_estimate: &summary.vehicle_estimate,
        },
    );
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

/// A demo's figures beyond the pushes': in the estimator's frame, against the reference, the
/// setpoints' steps and the vehicle estimate's errors.
struct MoreFigures<'a> {
    estimate_tracking_rms_m: f64,
    reference_offset_rms_m: f64,
    setpoint_steps: &'a slungload::flight_figures::SetpointSteps,
    vehicle_estimate: &'a slungload::flight_figures::EstimateErrors,
}

/// The demo's figures: tracking, per push estimation, compliance and displacement, then `more`.
fn print_flight_figures(
    fly_s: f64,
    tracking_rms_m: f64,
    holds: &[slungload::summary::HoldFigures],
    more: &MoreFigures,
) {
    println!("  tracking RMS |p_L (truth) - p_des| over [+5, +{fly_s}] s: {tracking_rms_m:.4} m");
    println!(
        "  tracking RMS in the vehicle estimator's frame (the bridge's p_L - p_des): {:.4} m; the load's RMS offset from p_ref: {:.4} m",
        more.estimate_tracking_rms_m, more.reference_offset_rms_m
    );
    for (i, h) in holds.iter().enumerate() {
        println!(
            "  push {}: |f_hat - f_ext| = {}, p_des - p_ref off K^-1 f by {:.1} %, load displaced {:.3} m",
            i + 1,
            h.estimation_error_n.map_or("-".into(), |e| format!("{e:.3} N")),
            100.0 * h.compliance_error_ratio,
            h.load_displacement_m
        );
    }
    let (s, e) = (more.setpoint_steps, more.vehicle_estimate);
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
    print_flight_figures(
        args.fly,
        s.tracking_rms_m,
        &s.holds,
        &MoreFigures {
            estimate_tracking_rms_m: s.estimate_tracking_rms_m,
            reference_offset_rms_m: s.reference_offset_rms_m,
            setpoint_steps: &s.setpoint_steps,
            vehicle_estimate: &s.vehicle_estimate,
        },
    );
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

fn push_command(args: PushArgs) -> Result<()> {
    use slungload::wire::{self, dialect::*, MavMessage};
    if args.force.len() != 3 || !args.force.iter().all(|f| f.is_finite()) {
        anyhow::bail!(
            "--force takes three numbers, north,east,down in newtons (e.g. --force 2,0,0)"
        );
    }
    let socket = std::net::UdpSocket::bind("0.0.0.0:0")?;
    socket.set_read_timeout(Some(std::time::Duration::from_millis(500)))?;
    let command = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: args.force[0],
        param2: args.force[1],
        param3: args.force[2],
        param4: args.duration,
        command: slungload::sitl_server::server::PUSH_COMMAND,
        target_system: args.system,
        target_component: args.component,
        ..Default::default()
    });
    let mut buf = [0u8; 2048];
    // The command protocol: resend until acknowledged, a few times.
    for attempt in 0..5u8 {
        socket.send_to(
            &wire::encode(&wire::header(255, 190, attempt), &command),
            args.to,
        )?;
        let deadline = Instant::now() + std::time::Duration::from_millis(500);
        while Instant::now() < deadline {
            let Ok((n, _)) = socket.recv_from(&mut buf) else {
                break;
            };
            for frame in wire::decode(&buf[..n]).frames {
                if let MavMessage::COMMAND_ACK(ack) = frame.message {
                    if ack.command == slungload::sitl_server::server::PUSH_COMMAND {
                        println!(
                            "push {:?} N for {} s: {:?}",
                            args.force, args.duration, ack.result
                        );
                        return if ack.result == MavResult::MAV_RESULT_ACCEPTED {
                            Ok(())
                        } else {
                            Err(anyhow::anyhow!("push refused: {:?}", ack.result))
                        };
                    }
                }
            }
        }
    }
    Err(anyhow::anyhow!(
        "no answer from {} (is `slungload sitl` running?)",
        args.to
    ))
}

fn sitl_command(args: SitlArgs) -> Result<()> {
    use slungload::sitl_server::{self, SitlConfig};
    let mut config = SitlConfig::load(args.config.as_deref())?;
    if let Some(f) = args.flavor {
        config.flavor = match f {
            FlavorArg::Px4 => slungload_sitl::stock::Flavor::Px4,
            FlavorArg::Ardupilot => slungload_sitl::stock::Flavor::Ardupilot,
        };
    }
    if let Some(x) = args.speedup {
        config.speedup = x;
    }
    if let Some(s) = &args.scenario {
        config.scenario = s.clone();
    }
    if let Some(s) = args.seed {
        config.seed = s;
    }
    if let Some(i) = args.instance {
        config.instance = i;
    }
    if let Some(d) = &args.log_dir {
        config.log_dir = Some(d.clone());
    }
    if let Some(kind) = args.load_sensor {
        config.load_tracker.kind = kind;
    }
    if let Some(frame) = args.load_frame {
        config.load_tracker_frame = frame;
    }
    if let Some(source) = args.vehicle_state {
        config.set_vehicle_state(source);
    }
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("sitl config: {e}"))?;
    // With --live, the ground truth as /truth/..., served from the SDK's runtime: not the physics'.
    let mut live_view = slungload::view::Sinks::default();
    let view = match args.live {
        Some(address) => {
            let context = foxglove::Context::new();
            live_view.add_live_blocking(&context, &slungload::view::LiveConfig { address })?;
            Some(context)
        }
        None => None,
    };
    if args.backend != BackendArg::Own {
        let report = firmware_backend(&args, config, view)?;
        live_view.close()?;
        println!("{}", serde_json::to_string_pretty(&report)?);
        println!(
            "real-time factor {:.1} ({:.1} s of sim time in {:.1} s)",
            report.real_time_factor, report.sim_time_s, report.wall_time_s
        );
        return Ok(());
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let report = runtime.block_on(async {
        let links = sitl_server::bind(&config).await?;
        let counters = std::sync::Arc::new(sitl_server::Counters::default());
        let report = sitl_server::run_in(config, links, counters, view, shutdown_signal()).await?;
        anyhow::Ok(report)
    })?;
    live_view.close()?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// `sitl --backend px4-hil|ardupilot-json`: our plant as the physics of the real firmware, until
/// Ctrl-C or the firmware exits; the truth also to `view`, if any.
fn firmware_backend(
    args: &SitlArgs,
    config: slungload::sitl_server::SitlConfig,
    view: Option<std::sync::Arc<foxglove::Context>>,
) -> Result<slungload::lockstep::PhysicsReport> {
    let scenario = Scenario::load(&config.scenario)?;
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    if args.backend == BackendArg::Px4Hil {
        let firmware = slungload::px4_hil::firmware::resolve(args.firmware.as_deref())?;
        let mut options = slungload::px4_hil::physics_options(config, &scenario);
        options.view = view;
        return Ok(runtime.block_on(slungload::px4_hil::run_standalone(
            options,
            &firmware,
            args.ulog,
            shutdown_signal(),
        ))?);
    }
    let firmware = slungload::ardupilot_json::firmware::resolve(args.firmware.as_deref())?;
    let mut options = slungload::ardupilot_json::physics_options(config, &scenario);
    options.view = view;
    Ok(runtime.block_on(slungload::ardupilot_json::run_standalone(
        options,
        &firmware,
        shutdown_signal(),
    ))?)
}

/// Resolves on Ctrl-C or SIGTERM.
async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("SIGTERM handler");
        tokio::select! {
            _ = ctrl_c => {},
            _ = term.recv() => {},
        }
    }
    #[cfg(not(unix))]
    let _ = ctrl_c.await;
}

fn sim_command(args: SimArgs) -> Result<()> {
    let mut scenario = Scenario::load(&args.scenario)?;
    if let Some(c) = args.controller {
        scenario.controller.mode = match c {
            ControllerArg::Transferred => Mode::Transferred,
            ControllerArg::Baseline => Mode::Baseline,
        };
    }
    if let Some(f) = args.flight_controller {
        scenario.controller.flight_controller = match f {
            FlightControllerArg::SeedPd => FlightControllerKind::SeedPd,
            FlightControllerArg::LeeGeometric => FlightControllerKind::LeeGeometric,
        };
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

    tracing::info!(scenario = %scenario.name, mode = scenario.controller.mode.name(), seed = options.seed, "simulating {} s", scenario.duration_s);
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
        tracing::info!("wrote {} plots", files.len());
    }

    println!(
        "scenario {} ({}, {}), seed {}, disturbances {}",
        summary.scenario,
        summary.mode,
        summary.flight_controller,
        summary.seed,
        if summary.disturbances { "on" } else { "off" }
    );
    println!(
        "  tracking RMS |p_L - p_des| over [{}, {}] s: {:.4} m (max {:.4} m)",
        summary.tracking_window_s[0],
        summary.tracking_window_s[1],
        summary.tracking_rms_m,
        summary.tracking_max_m
    );
    for (i, h) in summary.holds.iter().enumerate() {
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
    print_flight_figures(
        args.fly,
        s.tracking_rms_m,
        &s.holds,
        &MoreFigures {
            estimate_tracking_rms_m: s.estimate_tracking_rms_m,
            reference_offset_rms_m: s.reference_offset_rms_m,
            setpoint_steps: &s.setpoint_steps,
            vehicle_estimate: &s.vehicle_estimate,
        },
    );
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
