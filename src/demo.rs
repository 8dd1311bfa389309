//! `slungload demo`: the main job on the bundled SITL. The SITL and the bridge run as real MAVLink
//! peers over loopback UDP; a pilot on the GCS link arms, takes off in the stock mode, switches to
//! OFFBOARD, lets the bridge fly the paper scenario (the SITL applies its pushes), hands back and
//! lands. The figures are measured on the SITL's ground truth.

use crate::bridge::config::AutopilotClock;
use crate::bridge::{self, BridgeConfig, BridgeReport};
use crate::flight_figures::{EstimateErrors, SetpointSteps};
use crate::output;
use crate::record::Row;
use crate::scenario::Scenario;
use crate::sitl_server::{self, config::ForceStart, Counters, SitlConfig, SitlReport};
use crate::summary::HoldFigures;
use crate::wire::modes::{copter, px4};
use crate::wire::{self, dialect::*, MavMessage};
use mavlink::AsyncMavConnection;
use serde::Serialize;
use slungload_core::Vec3;
use slungload_sitl::stock::Flavor;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use thiserror::Error;
use tokio::net::UdpSocket;

/// How to run the demo.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// SITL speedup.
    pub speedup: f64,
    /// Output directory.
    pub out: PathBuf,
    /// Seconds of sim time the bridge flies the scenario.
    pub fly_s: f64,
    /// Which autopilot the SITL imitates.
    pub flavor: Flavor,
    /// Serve the flight live to Foxglove: the bridge's view and the SITL's ground truth.
    pub live: Option<crate::view::LiveConfig>,
}

/// Why the demo failed.
#[derive(Debug, Error)]
pub enum DemoError {
    /// The SITL failed.
    #[error("sitl: {0}")]
    Sitl(#[from] sitl_server::SitlError),
    /// The bridge failed.
    #[error("bridge: {0}")]
    Bridge(#[from] bridge::BridgeError),
    /// A config did not load.
    #[error("{0}")]
    Config(String),
    /// The firmware or its physics failed.
    #[error("firmware: {0}")]
    Firmware(#[from] crate::ardupilot_json::JsonError),
    /// The PX4 firmware or its physics failed.
    #[error("PX4: {0}")]
    Px4(#[from] crate::px4_hil::Px4Error),
    /// The physics of a firmware backend failed.
    #[error("physics: {0}")]
    Physics(#[from] crate::lockstep::PhysicsError),
    /// The flight did not go as planned.
    #[error("flight: {0}")]
    Flight(String),
    /// A log could not be read or written.
    #[error("{0}")]
    Output(#[from] output::OutputError),
    /// IO.
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// The demo's figures.
#[derive(Debug, Clone, Serialize)]
pub struct DemoSummary {
    /// Autopilot time at which OFFBOARD engaged, s.
    pub engaged_at_s: f64,
    /// RMS of |p_L (truth) - p_des (bridge)| over [engaged + 5, engaged + fly] s, m.
    pub tracking_rms_m: f64,
    /// The same with the bridge's own `p_L`, in the vehicle estimator's frame, m.
    pub estimate_tracking_rms_m: f64,
    /// RMS of |p_L (truth) - p_ref| over the same window, m.
    pub reference_offset_rms_m: f64,
    /// Per push: estimation and compliance at the end of its hold.
    pub holds: Vec<HoldFigures>,
    /// How much the engaged setpoints moved from one to the next.
    pub setpoint_steps: SetpointSteps,
    /// The vehicle's state the bridge flew on, against the truth.
    pub vehicle_estimate: EstimateErrors,
    /// The bridge's report.
    pub bridge: BridgeReport,
    /// The SITL's report.
    pub sitl: SitlReport,
}

/// How the pilot reaches the autopilot.
pub(crate) enum PilotLink {
    /// Datagrams to the SITL's GCS link.
    Udp(UdpSocket, SocketAddr),
    /// A `mavlink` crate connection (the firmware's TCP port), read by a task of its own.
    Connection(
        Arc<mavlink::AsyncConnection<MavMessage>>,
        tokio::sync::mpsc::Receiver<(mavlink::MavHeader, MavMessage)>,
    ),
}

impl PilotLink {
    /// A connection to `url` (`tcpout:...`), with a task that forwards what arrives.
    pub(crate) async fn connect(url: &str) -> Result<Self, DemoError> {
        let connection = Arc::new(mavlink::connect_async::<MavMessage>(url).await?);
        let (tx, rx) = tokio::sync::mpsc::channel(4096);
        let reader = connection.clone();
        tokio::spawn(async move {
            while let Ok(frame) = reader.recv().await {
                if tx.send(frame).await.is_err() {
                    break;
                }
            }
        });
        Ok(Self::Connection(connection, rx))
    }
}

/// A pilot on the GCS link.
pub(crate) struct Pilot {
    pub(crate) link: PilotLink,
    pub(crate) sequence: u8,
    pub(crate) time_ms: u32,
    pub(crate) custom_mode: u32,
    pub(crate) armed: bool,
    pub(crate) altitude_m: f32,
    pub(crate) landed: bool,
    pub(crate) in_air: bool,
    pub(crate) acks: Vec<(MavCmd, MavResult)>,
    pub(crate) heartbeats: u64,
    /// TIMESYNC answers: (our stamp, the autopilot's), ns.
    pub(crate) timesync: Vec<(i64, i64)>,
    /// ATTITUDE_TARGET's thrust: what the autopilot's attitude controller asks of the motors, 0..1.
    pub(crate) thrust_samples: Vec<f32>,
    pub(crate) params: std::collections::HashMap<String, f32>,
    /// The autopilot's system id (1 + its instance).
    pub(crate) target_system: u8,
    /// The STATUSTEXTs on the link, the autopilot's and those of a companion it forwards: (the
    /// autopilot's time, ms; the text).
    pub(crate) statustexts: Vec<(u32, String)>,
    /// Every change of the autopilot's custom mode: (its time, ms; the new mode).
    pub(crate) mode_changes: Vec<(u32, u32)>,
    /// ATTITUDE_TARGETs seen, and those with a non-finite or non-unit quaternion or a thrust outside
    /// 0..1: what the autopilot took as its setpoint.
    pub(crate) attitude_targets: u64,
    pub(crate) bad_attitude_targets: u64,
    /// A MAVLink 2 signing key: when set, what the pilot sends on a UDP link is signed.
    pub(crate) signing: Option<mavlink::SigningData>,
}

impl Pilot {
    pub(crate) fn new(link: PilotLink) -> Self {
        Self {
            link,
            sequence: 0,
            time_ms: 0,
            custom_mode: 0,
            armed: false,
            altitude_m: 0.0,
            landed: true,
            in_air: false,
            acks: Vec::new(),
            heartbeats: 0,
            timesync: Vec::new(),
            thrust_samples: Vec::new(),
            params: Default::default(),
            target_system: 1,
            statustexts: Vec::new(),
            mode_changes: Vec::new(),
            attitude_targets: 0,
            bad_attitude_targets: 0,
            signing: None,
        }
    }

    pub(crate) async fn send(&mut self, m: &MavMessage) -> Result<(), DemoError> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = wire::header(255, 190, self.sequence);
        match &self.link {
            PilotLink::Udp(socket, to) => {
                let bytes = match &self.signing {
                    Some(key) => wire::encode_signed(&header, m, key),
                    None => wire::encode(&header, m),
                };
                socket.send_to(&bytes, to).await?;
            }
            PilotLink::Connection(c, _) => {
                c.send(&header, m)
                    .await
                    .map_err(|e| DemoError::Flight(e.to_string()))?;
            }
        }
        Ok(())
    }

    /// A GCS heartbeat, so that the autopilot knows the pilot is there.
    pub(crate) async fn hello(&mut self) -> Result<(), DemoError> {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            mavlink_version: 3,
            ..Default::default()
        }))
        .await
    }

    /// Switches ArduCopter to mode `number` (MAV_CMD_DO_SET_MODE), which must be accepted.
    pub(crate) async fn set_mode(&mut self, number: u32, what: &str) -> Result<(), DemoError> {
        let p = copter::set_mode_params(number);
        self.require(MavCmd::MAV_CMD_DO_SET_MODE, p, what).await
    }

    async fn pump(&mut self) {
        let wait = Duration::from_millis(20);
        let mut frames = Vec::new();
        match &mut self.link {
            PilotLink::Udp(socket, _) => {
                let mut buf = [0u8; 4096];
                if let Ok(Ok((n, _))) = tokio::time::timeout(wait, socket.recv_from(&mut buf)).await
                {
                    frames.extend(
                        wire::decode(&buf[..n])
                            .frames
                            .into_iter()
                            .map(|f| (f.header, f.message)),
                    );
                }
            }
            PilotLink::Connection(_, rx) => {
                if let Ok(Some(frame)) = tokio::time::timeout(wait, rx.recv()).await {
                    frames.push(frame);
                    while let Ok(frame) = rx.try_recv() {
                        frames.push(frame);
                    }
                }
            }
        }
        for (header, message) in frames {
            self.handle(&header, message);
        }
    }

    fn handle(&mut self, header: &mavlink::MavHeader, message: MavMessage) {
        tracing::trace!(
            ?header,
            id = mavlink::Message::message_id(&message),
            "pilot received"
        );
        if let MavMessage::PARAM_VALUE(p) = &message {
            // The autopilot's and, forwarded by it, the companion's.
            self.params.insert(wire::text(&p.param_id), p.param_value);
        }
        if let MavMessage::STATUSTEXT(t) = &message {
            // The autopilot's and, forwarded by it, the companion's ("SL: ...").
            let text = wire::text(&t.text);
            tracing::info!(text, component = header.component_id, "pilot told");
            self.statustexts.push((self.time_ms, text));
        }
        if header.component_id != 1 {
            return;
        }
        match message {
            MavMessage::HEARTBEAT(h) => {
                self.heartbeats += 1;
                if h.custom_mode != self.custom_mode || self.mode_changes.is_empty() {
                    self.mode_changes.push((self.time_ms, h.custom_mode));
                }
                self.custom_mode = h.custom_mode;
                self.armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            }
            MavMessage::ATTITUDE(a) => self.time_ms = a.time_boot_ms,
            MavMessage::LOCAL_POSITION_NED(p) => {
                self.altitude_m = -p.z;
                self.time_ms = self.time_ms.max(p.time_boot_ms);
            }
            MavMessage::EXTENDED_SYS_STATE(s) => {
                self.landed = s.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND;
                self.in_air = s.landed_state == MavLandedState::MAV_LANDED_STATE_IN_AIR;
            }
            MavMessage::COMMAND_ACK(a) => self.acks.push((a.command, a.result)),
            MavMessage::ATTITUDE_TARGET(a) => {
                self.attitude_targets += 1;
                let norm = a.q.iter().map(|x| x * x).sum::<f32>().sqrt();
                let sane = a.q.iter().all(|x| x.is_finite())
                    && (norm - 1.0).abs() < 1e-3
                    && (0.0..=1.0).contains(&a.thrust);
                if !sane {
                    self.bad_attitude_targets += 1;
                }
                self.thrust_samples.push(a.thrust)
            }
            MavMessage::TIMESYNC(t) if t.tc1 != 0 => self.timesync.push((t.ts1, t.tc1)),
            _ => {}
        }
    }

    pub(crate) async fn until(
        &mut self,
        what: &str,
        wall_limit: Duration,
        done: impl Fn(&Pilot) -> bool,
    ) -> Result<(), DemoError> {
        let deadline = tokio::time::Instant::now() + wall_limit;
        while !done(self) {
            if tokio::time::Instant::now() > deadline {
                return Err(DemoError::Flight(format!("timed out waiting for {what}")));
            }
            self.pump().await;
        }
        Ok(())
    }

    pub(crate) async fn command(
        &mut self,
        command: MavCmd,
        p: [f32; 7],
    ) -> Result<MavResult, DemoError> {
        for _ in 0..5 {
            let before = self.acks.len();
            let target = self.target_system;
            self.send(&wire::command_long(target, 1, command, p))
                .await?;
            // No ack within the wait is not an error yet: the command protocol resends.
            let _ = self
                .until("ack", Duration::from_millis(500), |s| {
                    s.acks[before..].iter().any(|(c, _)| *c == command)
                })
                .await;
            if let Some((_, r)) = self.acks[before..].iter().find(|(c, _)| *c == command) {
                return Ok(*r);
            }
        }
        Err(DemoError::Flight(format!("no ack for {command:?}")))
    }

    /// Sends a command that must be accepted.
    pub(crate) async fn require(
        &mut self,
        command: MavCmd,
        p: [f32; 7],
        what: &str,
    ) -> Result<(), DemoError> {
        match self.command(command, p).await? {
            MavResult::MAV_RESULT_ACCEPTED => Ok(()),
            result => Err(DemoError::Flight(format!("{what} refused: {result:?}"))),
        }
    }

    /// Arms, asking again every second of sim time while the autopilot refuses (its EKF is not
    /// ready yet), for at most `wall_limit`.
    pub(crate) async fn arm_when_ready(&mut self, wall_limit: Duration) -> Result<(), DemoError> {
        let deadline = tokio::time::Instant::now() + wall_limit;
        loop {
            // A GCS says it is there at 1 Hz; an autopilot that hears none may not arm.
            self.hello().await?;
            let arm = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
            if self
                .command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm)
                .await?
                == MavResult::MAV_RESULT_ACCEPTED
            {
                return Ok(());
            }
            if tokio::time::Instant::now() > deadline {
                return Err(DemoError::Flight(
                    "the autopilot never accepted arming".into(),
                ));
            }
            self.wait_sim(1.0, Duration::from_secs(20)).await?;
        }
    }

    pub(crate) async fn set_param(&mut self, name: &str, value: f32) -> Result<(), DemoError> {
        self.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: self.target_system,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }))
        .await
    }

    pub(crate) async fn wait_sim(
        &mut self,
        seconds: f64,
        wall_limit: Duration,
    ) -> Result<(), DemoError> {
        let until = self.time_ms + (seconds * 1e3) as u32;
        self.until("sim time", wall_limit, |s| s.time_ms >= until)
            .await
    }
}

/// The firmware's clock minus the physics time, s: TIMESYNC stamped with the physics time, answered
/// with the firmware's; of five exchanges, the one with the shortest round trip (in sim time), halved.
pub(crate) async fn measure_clock_offset(
    pilot: &mut Pilot,
    physics: &crate::lockstep::Physics,
    wall: Duration,
) -> Result<f64, DemoError> {
    let mut best: Option<(f64, f64)> = None;
    for _ in 0..5 {
        pilot.timesync.clear();
        let sent_ns = (physics.sim_time_s() * 1e9) as i64;
        pilot
            .send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: sent_ns,
                ..Default::default()
            }))
            .await?;
        pilot
            .until("TIMESYNC", wall, |p| {
                p.timesync.iter().any(|(ts, _)| *ts == sent_ns)
            })
            .await?;
        let received_s = physics.sim_time_s();
        let (_, firmware_ns) = pilot
            .timesync
            .iter()
            .find(|(ts, _)| *ts == sent_ns)
            .copied()
            .unwrap_or_default();
        let sent_s = sent_ns as f64 * 1e-9;
        let round_trip = received_s - sent_s;
        let offset = firmware_ns as f64 * 1e-9 - (sent_s + 0.5 * round_trip);
        if best.is_none_or(|(rt, _)| round_trip < rt) {
            best = Some((round_trip, offset));
        }
    }
    let (round_trip, offset) = best.expect("five exchanges");
    tracing::debug!(round_trip, offset, "TIMESYNC");
    Ok(offset)
}

/// The hover thrust, measured from the firmware's own command: the mean of ATTITUDE_TARGET's
/// `thrust` (its attitude controller's collective thrust, 0..1) over 10 s of sim time, after 15 s
/// for the load's swing from the takeoff to die down. Also returns the firmware's own hover
/// parameter `hover_param` (ArduPilot's MOT_THST_HOVER, PX4's MPC_THR_HOVER), for the record.
pub(crate) async fn measure_hover(
    pilot: &mut Pilot,
    hover_param: &str,
    wall: Duration,
) -> Result<(f64, f64), DemoError> {
    pilot.wait_sim(15.0, wall).await?;
    pilot.thrust_samples.clear();
    pilot.wait_sim(10.0, wall).await?;
    let samples = std::mem::take(&mut pilot.thrust_samples);
    if samples.len() < 20 {
        return Err(DemoError::Flight(format!(
            "only {} ATTITUDE_TARGET samples in 10 s of hover",
            samples.len()
        )));
    }
    let mean = samples.iter().map(|&x| f64::from(x)).sum::<f64>() / samples.len() as f64;
    pilot.params.remove(hover_param);
    let target_system = pilot.target_system;
    pilot
        .send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system,
            target_component: 1,
            param_id: hover_param.into(),
        }))
        .await?;
    pilot
        .until(hover_param, wall, |p| p.params.contains_key(hover_param))
        .await?;
    Ok((mean, f64::from(pilot.params[hover_param])))
}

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
fn own_tuning_file(out: &Path) -> Result<PathBuf, DemoError> {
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
    airframe_configs(flavor, None, None)
}

/// The configs of a demo of an airframe of one's own: the SITL simulating `scenario` (a name under
/// `config/` or a path; none: the built-in SITL config's), and the bridge flying with `bridge_file`
/// (none: the built-in bridge config of `flavor`, the paper's airframe).
pub fn airframe_configs(
    flavor: Flavor,
    scenario: Option<&str>,
    bridge_file: Option<&Path>,
) -> Result<(SitlConfig, BridgeConfig), DemoError> {
    let mut sitl = SitlConfig::load(None).map_err(|e| DemoError::Config(e.to_string()))?;
    sitl.flavor = flavor;
    if let Some(name) = scenario {
        sitl.scenario = name.to_string();
    }
    let mut bridge = match bridge_file {
        Some(path) => {
            BridgeConfig::load(Some(path)).map_err(|e| DemoError::Config(e.to_string()))?
        }
        None => BridgeConfig::built_in(flavor == Flavor::Ardupilot),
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

/// Runs the demo flight with the default configs.
pub async fn run(options: DemoOptions) -> Result<DemoSummary, DemoError> {
    let (sitl, bridge) = default_configs(options.flavor)?;
    run_with(options, sitl, bridge).await
}

/// Runs the demo flight; writes `out/sitl/state.csv`, `out/bridge/{setpoints,state}.csv`, plots and
/// `out/summary.json`. The links, speedup and log folders of the configs are set here.
pub async fn run_with(
    options: DemoOptions,
    sitl_config: SitlConfig,
    bridge_config: BridgeConfig,
) -> Result<DemoSummary, DemoError> {
    let (flown, summary) = run_and_measure(options, sitl_config, bridge_config).await?;
    flown?;
    summary
}

/// As [`run_with`], but the figures are measured even when the flight went wrong after the bridge
/// flew (a sweep wants the figures of a flight whose landing failed): the flight's own result, and
/// the figures.
pub async fn run_and_measure(
    options: DemoOptions,
    sitl_config: SitlConfig,
    bridge_config: BridgeConfig,
) -> Result<(Result<(), DemoError>, Result<DemoSummary, DemoError>), DemoError> {
    run_and_measure_with(options, sitl_config, bridge_config, None).await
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

/// As [`run_with`], with the bridge in `process` instead of this one.
pub async fn run_with_bridge_process(
    options: DemoOptions,
    sitl_config: SitlConfig,
    bridge_config: BridgeConfig,
    process: BridgeProcess,
) -> Result<DemoSummary, DemoError> {
    let (flown, summary) =
        run_and_measure_with(options, sitl_config, bridge_config, Some(process)).await?;
    flown?;
    summary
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
    fn start(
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

async fn run_and_measure_with(
    options: DemoOptions,
    sitl_config: SitlConfig,
    mut bridge_config: BridgeConfig,
    process: Option<BridgeProcess>,
) -> Result<(Result<(), DemoError>, Result<DemoSummary, DemoError>), DemoError> {
    let yardstick = Yardstick::of(&sitl_config, &bridge_config)?;
    let mut sitl_config = sitl_config.on_loopback();
    sitl_config.speedup = options.speedup;
    sitl_config.external_force_start = ForceStart::External;
    sitl_config.log_dir = Some(options.out.join("sitl"));
    let home_altitude = sitl_config.home.altitude_m;
    let links = sitl_server::bind(&sitl_config).await?;
    let (gcs, offboard) = links.local_addrs();
    // One view of the flight: the SITL's truth and the in-process bridge's channels, recorded in
    // the bridge's flight.mcap, and served live with `live`.
    let view = foxglove::Context::new();
    let mut live_view = crate::view::Sinks::default();
    if let (Some(live), None) = (&options.live, &process) {
        live_view
            .add_live(&view, live)
            .await
            .map_err(|e| DemoError::Config(format!("live view at {}: {e}", live.address)))?;
    }
    let (stop_sitl, sitl_stopped) = tokio::sync::oneshot::channel::<()>();
    let sitl_task = tokio::spawn(sitl_server::run_in(
        sitl_config,
        links,
        Arc::new(Counters::default()),
        Some(view.clone()),
        async {
            let _ = sitl_stopped.await;
        },
    ));

    bridge_config.link = format!("udpout:{offboard}");
    bridge_config.log_dir = Some(options.out.join("bridge"));
    bridge_config.tuning_file = Some(own_tuning_file(&options.out)?);
    let mut pilot = Pilot::new(PilotLink::Udp(UdpSocket::bind("127.0.0.1:0").await?, gcs));
    // Started last: from here on nothing returns early, so the bridge is always stopped below
    // (a bridge process left running would outlive the demo).
    let bridge = RunningBridge::start(bridge_config, process, view, options.live.as_ref())?;
    let wall = |sim_s: f64| Duration::from_secs_f64(10.0 + 3.0 * sim_s / options.speedup);
    let flavor = options.flavor;
    let flight = async {
        pilot.hello().await?;
        pilot
            .until("the autopilot", wall(5.0), |p| p.time_ms > 500)
            .await?;
        match flavor {
            Flavor::Px4 => {
                tracing::info!("pilot: arm and take off to 5 m in the stock mode");
                pilot
                    .require(
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                        "arm",
                    )
                    .await?;
                pilot
                    .require(
                        MavCmd::MAV_CMD_NAV_TAKEOFF,
                        // Yaw, latitude and longitude NaN: here. PX4 takes 0, 0 as a place.
                        [
                            0.0,
                            0.0,
                            0.0,
                            f32::NAN,
                            f32::NAN,
                            f32::NAN,
                            (home_altitude + 5.0) as f32,
                        ],
                        "takeoff",
                    )
                    .await?;
                pilot
                    .until("5 m in AUTO.LOITER", wall(20.0), |p| {
                        p.altitude_m > 4.7 && p.custom_mode == px4::HOLD
                    })
                    .await?;
                pilot.wait_sim(5.0, wall(5.0)).await?; // let the load's swing from takeoff die down
                tracing::info!("pilot: OFFBOARD, the bridge flies the load");
                pilot
                    .require(
                        MavCmd::MAV_CMD_DO_SET_MODE,
                        px4::set_mode_params(px4::OFFBOARD),
                        "OFFBOARD",
                    )
                    .await?;
            }
            Flavor::Ardupilot => {
                tracing::info!(
                    "pilot: GUID_OPTIONS 8, ATC_ANGLE_BOOST 0, GUIDED, arm, take off to 5 m"
                );
                pilot.set_param("GUID_OPTIONS", 8.0).await?;
                pilot.set_param("ATC_ANGLE_BOOST", 0.0).await?;
                pilot
                    .require(
                        MavCmd::MAV_CMD_DO_SET_MODE,
                        copter::set_mode_params(copter::GUIDED),
                        "GUIDED",
                    )
                    .await?;
                pilot
                    .require(
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                        "arm",
                    )
                    .await?;
                pilot
                    .require(
                        MavCmd::MAV_CMD_NAV_TAKEOFF,
                        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0],
                        "takeoff",
                    )
                    .await?;
                // In the air in GUIDED, the bridge's setpoints fly the vehicle.
                pilot
                    .until("5 m in GUIDED", wall(20.0), |p| p.altitude_m > 4.7)
                    .await?;
            }
        }
        pilot.wait_sim(options.fly_s, wall(options.fly_s)).await?;
        tracing::info!("pilot: hand back (AUTO.LOITER or LOITER) and land");
        let hold = match flavor {
            Flavor::Px4 => px4::set_mode_params(px4::HOLD),
            Flavor::Ardupilot => copter::set_mode_params(copter::LOITER),
        };
        pilot
            .require(MavCmd::MAV_CMD_DO_SET_MODE, hold, "hand back")
            .await?;
        pilot.wait_sim(3.0, wall(3.0)).await?;
        pilot
            .require(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7], "land")
            .await?;
        pilot
            .until("landed and disarmed", wall(40.0), |p| p.landed && !p.armed)
            .await?;
        Ok::<(), DemoError>(())
    };
    let flown = flight.await;
    let bridge_report = bridge.stop().await?;
    let _ = stop_sitl.send(());
    let sitl_report = sitl_task
        .await
        .map_err(|e| DemoError::Flight(e.to_string()))??;
    if let Err(e) = live_view.close() {
        tracing::warn!("live view: {e}");
    }
    Ok((
        flown,
        measure(&options, &yardstick, bridge_report, sitl_report),
    ))
}

/// The truth row nearest in time to `t`.
fn truth_at(truth: &[Row], t: f64) -> Option<&Row> {
    let i = truth.partition_point(|r| r.t < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|i| truth.get(i))
        .min_by(|a, b| (a.t - t).abs().total_cmp(&(b.t - t).abs()))
}

fn measure(
    options: &DemoOptions,
    yardstick: &Yardstick,
    bridge: BridgeReport,
    sitl: SitlReport,
) -> Result<DemoSummary, DemoError> {
    let flight = measure_flight(&options.out, options.fly_s, None, yardstick)?;
    let summary = DemoSummary {
        engaged_at_s: flight.engaged_at_s,
        tracking_rms_m: flight.tracking_rms_m,
        estimate_tracking_rms_m: flight.estimate_tracking_rms_m,
        reference_offset_rms_m: flight.reference_offset_rms_m,
        holds: flight.holds,
        setpoint_steps: flight.setpoint_steps,
        vehicle_estimate: flight.vehicle_estimate,
        bridge,
        sitl,
    };
    std::fs::write(
        options.out.join("summary.json"),
        serde_json::to_string_pretty(&summary).unwrap_or_default(),
    )?;
    Ok(summary)
}

/// The figures of a flight, from `out/sitl/state.csv` (truth) and `out/bridge/state.csv`.
pub(crate) struct FlightFigures {
    /// When the bridge first flew engaged, s (autopilot clock).
    pub engaged_at_s: f64,
    /// RMS of |p_L (truth) - p_des (bridge)| over [origin + 5, origin + fly] s, m.
    pub tracking_rms_m: f64,
    /// The same with the bridge's own `p_L`: tracking in the vehicle estimator's frame, m.
    pub estimate_tracking_rms_m: f64,
    /// RMS of |p_L (truth) - p_ref| over the same window: how far the load strays from its
    /// reference, pushes, compliance and wind together, m.
    pub reference_offset_rms_m: f64,
    /// Per push: estimation and compliance at the end of its hold.
    pub holds: Vec<HoldFigures>,
    /// How much the engaged setpoints moved from one to the next over the same window.
    pub setpoint_steps: SetpointSteps,
    /// The vehicle's state the bridge flew on, against the truth, over the same window.
    pub vehicle_estimate: EstimateErrors,
}

/// Measures a firmware flight, whose physics started the scenario's pushes at `pushes_started_s`
/// (none: they never started, and the flight is not measured): that instant, and the figures.
pub(crate) fn measure_pushed_flight(
    out: &Path,
    fly_s: f64,
    pushes_started_s: Option<f64>,
    yardstick: &Yardstick,
) -> Result<(f64, FlightFigures), DemoError> {
    let origin_s =
        pushes_started_s.ok_or_else(|| DemoError::Flight("the pushes never started".into()))?;
    Ok((
        origin_s,
        measure_flight(out, fly_s, Some(origin_s), yardstick)?,
    ))
}

/// Measures the flight and writes the plots. The scenario's times count from `origin_s`, the start of
/// its pushes (`None`: the bridge's engagement, where the SITL starts them).
pub(crate) fn measure_flight(
    out: &Path,
    fly_s: f64,
    origin_s: Option<f64>,
    yardstick: &Yardstick,
) -> Result<FlightFigures, DemoError> {
    let truth = output::read_state_csv(&out.join("sitl/state.csv"))?;
    let mut rows = output::read_state_csv(&out.join("bridge/state.csv"))?;
    let bridge_engaged_s = rows
        .iter()
        .find(|r| r.mode == "engaged")
        .map(|r| r.t)
        .ok_or_else(|| DemoError::Flight("the bridge never flew engaged".into()))?;
    let scenario = &yardstick.scenario;
    // The figures run on the SITL's push clock, which starts when it first flies OFFBOARD or GUIDED.
    // On a lossy or slow link the bridge logs its first engaged step later (up to 1 s at 20 % loss),
    // so the clock is read off the truth: the first push begins `start_s` after it.
    let pushes_clock_s = scenario
        .external_force
        .pushes
        .first()
        .and_then(|push| {
            let pushed = truth
                .iter()
                .find(|r| r.force_true().is_some_and(|f| f.norm() > 0.0))?;
            Some(pushed.t - push.start_s)
        })
        .unwrap_or(bridge_engaged_s);
    let origin = origin_s.unwrap_or(pushes_clock_s);
    // The bridge does not know the true force: take it, and the true load position, from the SITL.
    for r in &mut rows {
        if let Some(t) = truth_at(&truth, r.t) {
            (r.f_ext_x, r.f_ext_y, r.f_ext_z) = (t.f_ext_x, t.f_ext_y, t.f_ext_z);
        }
    }
    let window = (origin + 5.0, origin + fly_s);
    // RMS of `error` over the engaged rows in the window.
    let rms_engaged = |error: &dyn Fn(&Row) -> Option<f64>| {
        let errors: Vec<f64> = rows
            .iter()
            .filter(|r| r.mode == "engaged" && r.t >= window.0 && r.t <= window.1)
            .filter_map(error)
            .collect();
        crate::summary::rms(&errors)
    };
    let tracking_rms_m =
        rms_engaged(&|r| Some((truth_at(&truth, r.t)?.load_position() - r.desired()?).norm()));
    // In the frame the vehicle's estimator keeps: the load where the bridge had it. Apart from the
    // truth by that estimator's own error (a GPS/EKF's drift), which no controller can see.
    let estimate_tracking_rms_m = rms_engaged(&|r| Some((r.load_position() - r.desired()?).norm()));
    let reference_offset_rms_m =
        rms_engaged(&|r| Some((truth_at(&truth, r.t)?.load_position() - r.reference()?).norm()));
    let stiffness = Vec3::from(yardstick.stiffness_npm);
    let holds = scenario
        .external_force
        .pushes
        .iter()
        .filter(|p| p.release_s < fly_s)
        .filter_map(|push| {
            let engaged = rows.iter().filter(|r| r.mode == "engaged");
            let with_truth =
                engaged.filter_map(|r| Some((r, truth_at(&truth, r.t)?.load_position())));
            HoldFigures::over(with_truth, origin + push.release_s, &stiffness)
        })
        .collect();
    let engaged: Vec<Row> = rows
        .into_iter()
        .filter(|r| r.t >= bridge_engaged_s - 2.0 && r.t <= origin + fly_s + 2.0)
        .collect();
    let setpoint_steps = SetpointSteps::read(&out.join("bridge/setpoints.csv"), window)
        .map_err(|e| DemoError::Flight(format!("bridge/setpoints.csv: {e}")))?;
    let engaged_states = engaged.iter().filter(|r| r.mode == "engaged");
    let vehicle_estimate = EstimateErrors::of(engaged_states, &truth, window);
    crate::plots::write_all(out, &engaged).map_err(|e| DemoError::Flight(e.to_string()))?;
    Ok(FlightFigures {
        engaged_at_s: bridge_engaged_s,
        tracking_rms_m,
        estimate_tracking_rms_m,
        reference_offset_rms_m,
        holds,
        setpoint_steps,
        vehicle_estimate,
    })
}

/// Where the demo's files are, for printing.
pub fn describe(out: &Path) -> String {
    format!("{0}/sitl/state.csv, {0}/bridge/setpoints.csv, {0}/bridge/state.csv, {0}/summary.json and plots in {0}", out.display())
}
