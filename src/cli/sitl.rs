//! `slungload sitl`: the bundled SITL vehicle. Loads the SITL config, lays the command line's
//! overrides over it, and runs until Ctrl-C or SIGTERM: our plant and our model of a PX4 or
//! ArduPilot autopilot on MAVLink over UDP, or our plant as the physics of the real firmware
//! (`--backend`). Prints its report as JSON.

use super::{shutdown_signal, FlavorArg};
use anyhow::Result;
use clap::ValueEnum;
use slungload::scenario::Scenario;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct SitlArgs {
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

pub fn run(args: SitlArgs) -> Result<()> {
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
