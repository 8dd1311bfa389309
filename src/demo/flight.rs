//! What a flight flies: the configs of an airframe (the SITL's plant and sensors, the bridge's
//! config), the bridge in this process or as a process of its own, the flight's live view, and the
//! yardstick its figures are measured against.

use super::DemoError;
use crate::bridge::config::{AutopilotClock, Shipped};
use crate::bridge::{self, BridgeConfig, BridgeReport};
use crate::scenario::Scenario;
use crate::sitl_server::config::VehicleState;
use crate::sitl_server::SitlConfig;
use slungload_sitl::stock::Flavor;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The bridge of a firmware flight: `link` to the autopilot, its own link for the load tracker on
/// loopback `tracker_port`, its logs in `out/bridge`, its own emptied tuning file there (a flight
/// flies only its own config), and a linear thrust curve with `max_thrust_n` at full thrust (from the hover measured).
pub(crate) fn firmware_bridge(
    mut config: BridgeConfig,
    link: String,
    tracker_port: u16,
    out: &Path,
    max_thrust_n: f64,
) -> BridgeConfig {
    config.link = link;
    config.load_link = Some(format!("udpin:127.0.0.1:{tracker_port}"));
    config.log_dir = Some(out.join("bridge"));
    // The CSVs only: the lockstep shares this machine's two cores with the firmware, whose every
    // sensor frame must be answered in time, and the figures are read from the CSVs.
    config.flight_mcap = false;
    config.tuning_file = own_tuning_file(out).ok();
    // The firmware steps only when our lockstep physics does, and that waits for the bridge.
    config.autopilot_clock = AutopilotClock::Lockstep;
    config.thrust_curve = slungload_core::thrust::ThrustCurve {
        max_thrust_n,
        model_factor: 0.0,
    };
    config
}

/// The tuning file of a demo in `out`, emptied: a demo flies its own config, and a value tuned
/// over MAVLink while it flies is kept in its own output, gone at the next demo. Nothing tuned
/// beside a config, or in the folder the demo runs in, reaches it.
pub(super) fn own_tuning_file(out: &Path) -> Result<PathBuf, DemoError> {
    let path = out.join("bridge").join("tuning.toml");
    match std::fs::remove_file(&path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(e.into()),
        _ => Ok(path),
    }
}

/// A UDP port free on loopback now (for a link that must be named before it is bound).
pub(crate) fn free_udp_port() -> Result<u16, DemoError> {
    Ok(std::net::UdpSocket::bind("127.0.0.1:0")?
        .local_addr()?
        .port())
}

/// The configs the demo uses: the built-in SITL config in `flavor`, and the matching bridge config.
pub fn default_configs(flavor: Flavor) -> Result<(SitlConfig, BridgeConfig), DemoError> {
    airframe_configs(flavor, None, None, VehicleState::Exact)
}

/// The shipped bridge config a demo of `flavor` flies without one of its own: the paper's
/// airframe, and on PX4 outdoors the force estimator that EKF2's state needs.
pub fn shipped_bridge_config(flavor: Flavor, vehicle_state: VehicleState) -> Shipped {
    match (flavor, vehicle_state) {
        (Flavor::Ardupilot, _) => Shipped::Ardupilot,
        (Flavor::Px4, VehicleState::OutdoorGps) => Shipped::Px4Outdoor,
        (Flavor::Px4, VehicleState::Exact) => Shipped::Px4,
    }
}

/// The configs of a demo of an airframe of one's own: the SITL simulating `scenario` (a name under
/// `config/` or a path; none: the built-in SITL config's) with the vehicle's state from
/// `vehicle_state`, and the bridge flying with `bridge_file` (none: the built-in bridge config of
/// `flavor`, the paper's airframe; on PX4 outdoors, config/px4_outdoor.toml).
pub fn airframe_configs(
    flavor: Flavor,
    scenario: Option<&str>,
    bridge_file: Option<&Path>,
    vehicle_state: VehicleState,
) -> Result<(SitlConfig, BridgeConfig), DemoError> {
    let mut sitl = SitlConfig::load(None).map_err(|e| DemoError::Config(e.to_string()))?;
    sitl.flavor = flavor;
    sitl.set_vehicle_state(vehicle_state);
    if let Some(name) = scenario {
        sitl.scenario = name.to_string();
    }
    let mut bridge = match bridge_file {
        Some(path) => {
            BridgeConfig::load(Some(path)).map_err(|e| DemoError::Config(e.to_string()))?
        }
        None => BridgeConfig::shipped(shipped_bridge_config(flavor, vehicle_state)),
    };
    // The demo flies the scenario's reference; a deployed bridge holds the load where it was
    // engaged.
    let flown = Scenario::load(&sitl.scenario).map_err(|e| DemoError::Config(e.to_string()))?;
    bridge.fly_scenario_reference(&flown);
    // The simulated autopilot maps normalized thrust onto the simulated airframe's full thrust.
    sitl.thrust_curve.max_thrust_n = flown.plant.max_thrust_n;
    Ok((sitl, bridge))
}

/// What a firmware flight flies: the plant and its sensors (the SITL config: scenario, seed, the
/// load's sensor and frame, where the vehicle's state comes from), the bridge's config, where the
/// bridge runs, and the live view. [`airframe_configs`] gives the first two, as the bundled SITL's
/// demo takes them.
#[derive(Debug, Clone)]
pub struct Flight {
    /// The plant, its pushes and its sensors.
    pub sitl: SitlConfig,
    /// The bridge's config.
    pub bridge: BridgeConfig,
    /// The bridge as a process of its own, this command line before `bridge` (another build, an
    /// aarch64 one under qemu-user); none: the bridge runs in this process.
    pub bridge_command: Option<Vec<String>>,
    /// Serve the flight live to Foxglove: the ground truth and the in-process bridge's channels (a
    /// bridge process serves its own channels there instead).
    pub live: Option<crate::view::LiveConfig>,
}

impl Flight {
    /// The paper's airframe with motion capture, on `flavor`'s bridge config.
    pub fn paper(flavor: Flavor) -> Result<Self, DemoError> {
        let (sitl, bridge) = default_configs(flavor)?;
        Ok(Self {
            sitl,
            bridge,
            bridge_command: None,
            live: None,
        })
    }

    /// Starts the bridge with `config` (this flight's, made ready for its links): in this process,
    /// its view in `view`, or as the process of [`Self::bridge_command`], which loads `config` as
    /// written to `out/bridge/bridge.toml`.
    pub(crate) fn start_bridge(
        &self,
        config: BridgeConfig,
        view: Arc<foxglove::Context>,
        out: &Path,
    ) -> Result<RunningBridge, DemoError> {
        let process = match &self.bridge_command {
            None => None,
            Some(command) => {
                let path = out.join("bridge").join("bridge.toml");
                std::fs::create_dir_all(out.join("bridge"))?;
                let text = toml::to_string(&config)
                    .map_err(|e| DemoError::Config(format!("the bridge's config: {e}")))?;
                std::fs::write(&path, text)?;
                Some(BridgeProcess {
                    command: command.clone(),
                    config: path,
                    scenario: self.sitl.scenario.clone(),
                })
            }
        };
        RunningBridge::start(config, process, view, self.live.as_ref())
    }
}

/// A firmware flight's view: a context for the truth and the in-process bridge's channels, served
/// live with `flight.live` (the sinks, to close when the flight is over).
pub(crate) async fn flight_view(
    flight: &Flight,
) -> Result<(Arc<foxglove::Context>, Option<crate::view::Sinks>), DemoError> {
    let view = foxglove::Context::new();
    let Some(live) = &flight.live else {
        return Ok((view, None));
    };
    let mut sinks = crate::view::Sinks::default();
    if flight.bridge_command.is_none() {
        sinks
            .add_live(&view, live)
            .await
            .map_err(|e| DemoError::Config(format!("live view at {}: {e}", live.address)))?;
    }
    Ok((view, Some(sinks)))
}

/// What the figures of a flight are measured against: the pushes of the SITL's scenario, and the
/// bridge's admittance.
pub(crate) struct Yardstick {
    /// The scenario the SITL flew.
    pub scenario: Scenario,
    /// The bridge's admittance stiffness `K`, N/m per axis.
    pub stiffness_npm: [f64; 3],
}

impl Yardstick {
    /// For a flight of `sitl` with `bridge`.
    pub fn of(sitl: &SitlConfig, bridge: &BridgeConfig) -> Result<Self, DemoError> {
        Ok(Self {
            scenario: Scenario::load(&sitl.scenario)
                .map_err(|e| DemoError::Config(e.to_string()))?,
            stiffness_npm: bridge.controller.admittance.stiffness_npm,
        })
    }
}

/// A bridge that flies the demo as a process of its own: another build of `slungload` (an
/// aarch64 one under qemu-user), started as `command bridge --config CONFIG --fly-scenario
/// SCENARIO ...` on loopback, stopped with SIGINT, its report read from its output.
#[derive(Debug, Clone)]
pub struct BridgeProcess {
    /// The command line before `bridge`: the executable, after its runner if any.
    pub command: Vec<String>,
    /// The bridge config the process loads (the same as the one the demo measures with).
    pub config: PathBuf,
    /// The scenario whose reference it flies.
    pub scenario: String,
}

/// The bridge a flight flies with, running.
pub(crate) enum RunningBridge {
    /// The bridge's view goes to the demo's context, beside the SITL's truth.
    InProcess(
        tokio::sync::oneshot::Sender<()>,
        tokio::task::JoinHandle<Result<BridgeReport, bridge::BridgeError>>,
    ),
    Process(std::process::Child),
}

impl RunningBridge {
    pub(super) fn start(
        config: BridgeConfig,
        process: Option<BridgeProcess>,
        view: Arc<foxglove::Context>,
        live: Option<&crate::view::LiveConfig>,
    ) -> Result<Self, DemoError> {
        let Some(p) = process else {
            let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
            let task = tokio::spawn(bridge::run_in(config, Some(view), async {
                let _ = stopped.await;
            }));
            return Ok(Self::InProcess(stop, task));
        };
        let (program, runner_args) = p
            .command
            .split_first()
            .ok_or_else(|| DemoError::Config("an empty bridge command".into()))?;
        let mut command = std::process::Command::new(program);
        command
            .args(runner_args)
            .arg("bridge")
            .arg("--config")
            .arg(&p.config);
        command.args(["--fly-scenario", &p.scenario, "--link", &config.link]);
        if let Some(log) = &config.log_dir {
            command.arg("--log").arg(log);
        }
        if let Some(tuning) = &config.tuning_file {
            command.arg("--tuning-file").arg(tuning);
        }
        // A process has a view of its own: live, the bridge's channels without the SITL's truth.
        if let Some(live) = live {
            command.arg("--live").arg(live.address.to_string());
        }
        let child = command
            .stdout(std::process::Stdio::piped())
            .spawn()
            .map_err(|e| DemoError::Config(format!("{program}: {e}")))?;
        Ok(Self::Process(child))
    }

    /// Stops it and returns its report.
    pub(crate) async fn stop(self) -> Result<BridgeReport, DemoError> {
        match self {
            Self::InProcess(stop, task) => {
                let _ = stop.send(());
                Ok(task.await.map_err(|e| DemoError::Flight(e.to_string()))??)
            }
            Self::Process(child) => tokio::task::spawn_blocking(move || stop_process(child))
                .await
                .map_err(|e| DemoError::Flight(e.to_string()))?,
        }
    }
}

/// Stops a bridge process as Ctrl-C does, and reads the report it prints on its way out.
fn stop_process(child: std::process::Child) -> Result<BridgeReport, DemoError> {
    let pid = nix::unistd::Pid::from_raw(child.id() as i32);
    let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGINT);
    let output = child.wait_with_output()?;
    if !output.status.success() {
        return Err(DemoError::Flight(format!(
            "the bridge process ended with {}",
            output.status
        )));
    }
    serde_json::from_slice(&output.stdout)
        .map_err(|e| DemoError::Flight(format!("the bridge process's report: {e}")))
}
