//! `slungload sitl --backend ardupilot-json`: our plant as the physics of the real ArduCopter SITL
//! firmware, through its JSON interface.
//!
//! - [`protocol`]: the servo packet and the sensor line.
//! - [`firmware`]: finding, starting and stopping the firmware.
//! - this module: the lockstep loop. Each servo packet drives the four rotors of
//!   [`slungload_sitl::quad`] for one step of the firmware's frame rate; the plant (vehicle, cable,
//!   load, pushes, disturbances) advances, and the answer goes back at once. The load tracker
//!   (component 25 of the vehicle's system) sends ODOMETRY of the load over MAVLink on a UDP link of
//!   its own, and the truth goes to `state.csv`, as in `slungload sitl`.
//!
//! The firmware's clock is the physics time: it advances its own by each step's `timestamp`
//! difference, so the load tracker stamps its samples with the physics time and the bridge sees one
//! clock.

pub mod attitude;
pub mod demo;
pub mod firmware;
pub mod protocol;

use crate::scenario::Scenario;
use crate::sitl_server::config::SitlConfig;
use crate::sitl_server::server::{load_odometry, spawn_truth_log};
use crate::sitl_server::vehicle::SimVehicle;
use crate::wire::{self, dialect::*, MavMessage};
use protocol::{SensorFrame, ServoPacket};
use serde::Serialize;
use slungload_sitl::{QuadParams, QuadRotors, Vec3};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;

/// The firmware's JSON physics port for instance 0 (+10 per instance).
pub const JSON_PORT: u16 = 9002;
/// The firmware's SERIAL0 MAVLink TCP port for instance 0 (+10 per instance); SERIAL1 is +2,
/// SERIAL2 +3.
pub const MAVLINK_TCP_PORT: u16 = 5760;
/// Where the load tracker sends by default (+10 per instance): the bridge's `load_link`
/// (`udpin:0.0.0.0:14560`).
pub const LOAD_TRACKER_PORT: u16 = 14560;

/// Why the physics stopped with an error.
#[derive(Debug, Error)]
pub enum JsonError {
    /// A socket.
    #[error("{what}: {source}")]
    Socket {
        /// Which.
        what: String,
        /// Why.
        source: std::io::Error,
    },
    /// The scenario.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    /// The truth log.
    #[error(transparent)]
    Sitl(#[from] crate::sitl_server::SitlError),
    /// The rotors' parameters.
    #[error("quad parameter {0} out of range")]
    Quad(&'static str),
    /// The firmware.
    #[error(transparent)]
    Firmware(#[from] firmware::FirmwareError),
}

/// What the physics did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PhysicsReport {
    /// Steps run (servo packets answered).
    pub steps: u64,
    /// Sim time reached, s.
    pub sim_time_s: f64,
    /// Wall time from the first packet, s.
    pub wall_time_s: f64,
    /// Sim time over wall time from the first packet.
    pub real_time_factor: f64,
    /// Datagrams that were no servo packet.
    pub bad_packets: u64,
    /// Packets sent again by the firmware (same frame count): answered, not stepped.
    pub repeated_packets: u64,
    /// Gaps in the frame count.
    pub missed_frames: u64,
    /// When the scheduled pushes started, s of sim time.
    pub force_profile_origin_s: Option<f64>,
    /// Load-tracker ODOMETRY sent.
    pub tracker_samples: u64,
}

/// What the physics thread and its owner share.
#[derive(Debug, Default)]
struct Shared {
    stop: AtomicBool,
    start_forces: AtomicBool,
    sim_time_us: AtomicU64,
    /// The firmware's clock minus the physics time, µs: the load tracker stamps on the firmware's clock.
    clock_offset_us: AtomicI64,
}

/// The physics in a thread of its own.
pub struct Physics {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<Result<PhysicsReport, JsonError>>>,
    json_addr: SocketAddr,
}

/// How the physics runs.
#[derive(Debug, Clone)]
pub struct PhysicsOptions {
    /// Scenario, seed, noise, load tracker, truth log, instance: as `slungload sitl`.
    pub sitl: SitlConfig,
    /// The four rotors.
    pub quad: QuadParams,
    /// Where the load tracker sends its MAVLink.
    pub tracker_to: SocketAddr,
    /// Where the load tracker listens for pushes (`slungload push --to`).
    pub tracker_bind: SocketAddr,
}

impl PhysicsOptions {
    /// `sitl` with the default rotors, the tracker sending to 127.0.0.1:14560 and listening on
    /// 127.0.0.1:14561 (+10 per instance).
    pub fn new(sitl: SitlConfig) -> Self {
        let port = LOAD_TRACKER_PORT + 10 * sitl.instance;
        Self {
            sitl,
            quad: QuadParams::default(),
            tracker_to: SocketAddr::from(([127, 0, 0, 1], port)),
            tracker_bind: SocketAddr::from(([127, 0, 0, 1], port + 1)),
        }
    }

    /// The UDP address the firmware sends its servo packets to.
    pub fn json_addr(&self) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], JSON_PORT + 10 * self.sitl.instance))
    }
}

impl Physics {
    /// Binds the JSON port and starts answering the firmware.
    pub fn start(options: PhysicsOptions) -> Result<Self, JsonError> {
        options.quad.validate().map_err(JsonError::Quad)?;
        let scenario = Scenario::load(&options.sitl.scenario)?;
        let json_addr = options.json_addr();
        let socket = UdpSocket::bind(json_addr).map_err(|source| JsonError::Socket {
            what: format!("JSON physics port {json_addr}"),
            source,
        })?;
        let shared = Arc::new(Shared::default());
        let thread_shared = shared.clone();
        let thread = std::thread::Builder::new()
            .name("json-physics".into())
            .spawn(move || lockstep(options, scenario, socket, &thread_shared))
            .map_err(|source| JsonError::Socket {
                what: "physics thread".into(),
                source,
            })?;
        Ok(Self {
            shared,
            thread: Some(thread),
            json_addr,
        })
    }

    /// The JSON port.
    pub fn json_addr(&self) -> SocketAddr {
        self.json_addr
    }

    /// Sim time now, s.
    pub fn sim_time_s(&self) -> f64 {
        self.shared.sim_time_us.load(Ordering::Relaxed) as f64 * 1e-6
    }

    /// Starts the scenario's scheduled pushes at the next step.
    pub fn start_force_profile(&self) {
        self.shared.start_forces.store(true, Ordering::Relaxed);
    }

    /// The firmware's clock minus the physics time, s, as measured over MAVLink (TIMESYNC): from now
    /// on the load tracker stamps its samples on the firmware's clock, as a motion-capture system
    /// synchronised to the autopilot does.
    pub fn set_clock_offset_s(&self, offset_s: f64) {
        self.shared
            .clock_offset_us
            .store((offset_s * 1e6).round() as i64, Ordering::Relaxed);
    }

    /// Stops the physics and returns its report.
    pub fn stop(mut self) -> Result<PhysicsReport, JsonError> {
        self.shared.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            _ => Ok(PhysicsReport::default()),
        }
    }
}

impl Drop for Physics {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
    }
}

/// Runs our plant as the physics of the firmware at `firmware` (started here) until `shutdown`:
/// `slungload sitl --backend ardupilot-json`. Returns the physics' report.
pub async fn run_standalone(
    options: PhysicsOptions,
    firmware: &std::path::Path,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<PhysicsReport, JsonError> {
    let instance = options.sitl.instance;
    let parameters = firmware::parameters(&options.quad);
    let fw_options = firmware::FirmwareOptions {
        path: firmware.to_path_buf(),
        instance,
        speedup: options.sitl.speedup,
        home: options.sitl.home,
        parameters,
        log: options
            .sitl
            .log_dir
            .as_ref()
            .map(|d| d.join("firmware.log")),
    };
    let physics = Physics::start(options)?;
    let mut fw = firmware::Firmware::start(&fw_options)?;
    let port = MAVLINK_TCP_PORT + 10 * instance;
    tracing::info!(
        "ArduCopter SITL on our plant: MAVLink on TCP {port} (connect a GCS or the bridge there: it waits for it), {} and {}; the load tracker sends to {}",
        port + 2,
        port + 3,
        LOAD_TRACKER_PORT + 10 * instance
    );
    tokio::pin!(shutdown);
    let mut poll = tokio::time::interval(Duration::from_millis(200));
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = poll.tick() => if let Some(status) = fw.exited() {
                tracing::warn!(%status, "the firmware exited");
                break;
            }
        }
    }
    fw.stop(Duration::from_secs(3));
    physics.stop()
}

/// The load tracker: ODOMETRY of the load at its rate, HEARTBEAT at 1 Hz, and pushes by
/// MAV_CMD_USER_1 (as `slungload push` sends) on its own UDP socket.
struct Tracker {
    socket: UdpSocket,
    to: SocketAddr,
    system: u8,
    component: u8,
    sequence: u8,
    next_s: f64,
    heartbeat_next_s: f64,
    period_s: f64,
    sent: u64,
}

impl Tracker {
    fn send(&mut self, to: SocketAddr, message: &MavMessage) {
        self.sequence = self.sequence.wrapping_add(1);
        let bytes = wire::encode(
            &wire::header(self.system, self.component, self.sequence),
            message,
        );
        // A full socket buffer drops one sample; the next one follows within a period.
        let _ = self.socket.send_to(&bytes, to);
    }

    /// `clock_offset_s`: the firmware's clock minus the physics time, added to the stamps.
    fn step(&mut self, vehicle: &mut SimVehicle, config: &SitlConfig, clock_offset_s: f64) {
        let now = vehicle.time_s();
        if now + 1e-9 >= self.heartbeat_next_s {
            self.heartbeat_next_s += 1.0;
            let hb = HEARTBEAT_DATA {
                mavtype: MavType::MAV_TYPE_GENERIC,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
                ..Default::default()
            };
            self.send(self.to, &MavMessage::HEARTBEAT(hb));
        }
        if now + 1e-9 >= self.next_s {
            self.next_s += self.period_s;
            let dropped = config
                .load_tracker_dropouts
                .iter()
                .any(|d| now >= d.start_s && now < d.end_s);
            if !dropped {
                let load = vehicle.measured_load();
                let odometry = load_odometry(now + clock_offset_s, &load, &config.noise);
                self.send(self.to, &MavMessage::ODOMETRY(odometry));
                self.sent += 1;
            }
        }
        let mut buf = [0u8; 2048];
        while let Ok((n, from)) = self.socket.recv_from(&mut buf) {
            for frame in wire::decode(&buf[..n]).frames {
                let MavMessage::COMMAND_LONG(c) = frame.message else {
                    continue;
                };
                if c.target_system != self.system
                    || c.target_component != self.component
                    || c.command != crate::sitl_server::server::PUSH_COMMAND
                {
                    continue;
                }
                let force = Vec3::new(c.param1.into(), c.param2.into(), c.param3.into());
                let ok = force.iter().all(|x| x.is_finite()) && c.param4.is_finite();
                if ok {
                    vehicle.push_load(force, c.param4.into());
                    tracing::info!(?force, duration_s = c.param4, "push on the load");
                }
                let ack = COMMAND_ACK_DATA {
                    command: c.command,
                    result: if ok {
                        MavResult::MAV_RESULT_ACCEPTED
                    } else {
                        MavResult::MAV_RESULT_DENIED
                    },
                    ..Default::default()
                };
                self.send(from, &MavMessage::COMMAND_ACK(ack));
            }
        }
    }
}

fn lockstep(
    options: PhysicsOptions,
    scenario: Scenario,
    socket: UdpSocket,
    shared: &Shared,
) -> Result<PhysicsReport, JsonError> {
    let config = options.sitl;
    let socket_error = |what: &str| {
        let what = what.to_string();
        move |source| JsonError::Socket { what, source }
    };
    socket
        .set_read_timeout(Some(Duration::from_millis(50)))
        .map_err(socket_error("JSON socket"))?;
    let tracker_socket =
        UdpSocket::bind(options.tracker_bind).map_err(socket_error("load tracker socket"))?;
    tracker_socket
        .set_nonblocking(true)
        .map_err(socket_error("tracker socket"))?;
    let mut tracker = Tracker {
        socket: tracker_socket,
        to: options.tracker_to,
        system: config.system_id(),
        component: config.load_tracker_component,
        sequence: 0,
        next_s: 0.0,
        heartbeat_next_s: 0.0,
        period_s: 1.0 / config.load_tracker_rate_hz,
        sent: 0,
    };
    let (log, writer) = match &config.log_dir {
        Some(dir) => {
            let (tx, handle) = spawn_truth_log(dir.clone())?;
            (Some(tx), Some(handle))
        }
        None => (None, None),
    };
    let mut vehicle = SimVehicle::new(&config, &scenario);
    let mut rotors = QuadRotors::new(options.quad);
    let gravity = scenario.plant.gravity_mps2;
    let mut report = PhysicsReport::default();
    let mut last_count: Option<u32> = None;
    let mut last_reply = String::new();
    let mut started: Option<Instant> = None;
    let mut truth_next_s = 0.0;
    let mut buf = [0u8; 512];
    tracing::info!(json = %socket.local_addr().map(|a| a.to_string()).unwrap_or_default(), tracker_to = %options.tracker_to, tracker_bind = %options.tracker_bind, "JSON physics waiting for the firmware's servo packets");
    while !shared.stop.load(Ordering::Relaxed) {
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue
            }
            Err(e) => return Err(socket_error("JSON socket")(e)),
        };
        let packet = match ServoPacket::parse(&buf[..n]) {
            Ok(p) => p,
            Err(e) => {
                report.bad_packets += 1;
                tracing::warn!("dropped a datagram from {from}: {e}");
                continue;
            }
        };
        if last_count == Some(packet.frame_count) {
            // The firmware waited too long for an answer and sent again: answer, do not step.
            report.repeated_packets += 1;
            let _ = socket.send_to(last_reply.as_bytes(), from);
            continue;
        }
        if let Some(last) = last_count {
            if packet.frame_count < last {
                tracing::warn!("the firmware's frame count went back: it restarted");
            } else {
                report.missed_frames += u64::from(packet.frame_count - last - 1);
            }
        }
        last_count = Some(packet.frame_count);
        started.get_or_insert_with(Instant::now);
        if shared.start_forces.swap(false, Ordering::Relaxed) {
            vehicle.start_force_profile();
            tracing::info!(t = vehicle.time_s(), "the scenario's pushes start");
        }
        let dt = (1.0 / f64::from(packet.frame_rate_hz)).clamp(1e-4, 0.01);
        let pwm = [
            packet.pwm_us[0],
            packet.pwm_us[1],
            packet.pwm_us[2],
            packet.pwm_us[3],
        ];
        rotors.step(&pwm, dt);
        let before = vehicle.plant.state().vehicle_velocity_ned_mps;
        vehicle.step_driven(rotors.collective_n(), rotors.torque_frd_nm(), dt);
        let s = *vehicle.plant.state();
        // The accelerometer: what the body feels, all forces but gravity (the ground's and the
        // cable's included), from the step's change of velocity.
        let accel_ned = (s.vehicle_velocity_ned_mps - before) / dt;
        let specific_force =
            s.vehicle_attitude.inverse() * (accel_ned - Vec3::new(0.0, 0.0, gravity));
        let frame = SensorFrame {
            timestamp_s: vehicle.time_s(),
            gyro_frd_radps: s.vehicle_rate_frd_radps,
            accel_frd_mps2: specific_force,
            position_ned_m: s.vehicle_position_ned_m,
            velocity_ned_mps: s.vehicle_velocity_ned_mps,
            attitude: s.vehicle_attitude,
        };
        last_reply = frame.to_json_line();
        if let Err(e) = socket.send_to(last_reply.as_bytes(), from) {
            tracing::warn!("cannot answer the firmware at {from}: {e}");
        }
        report.steps += 1;
        shared
            .sim_time_us
            .store((vehicle.time_s() * 1e6) as u64, Ordering::Relaxed);
        let clock_offset_s = shared.clock_offset_us.load(Ordering::Relaxed) as f64 * 1e-6;
        tracker.step(&mut vehicle, &config, clock_offset_s);
        if vehicle.time_s() + 1e-9 >= truth_next_s {
            truth_next_s += 1.0 / config.truth_rate_hz;
            if let Some(tx) = &log {
                let _ = tx.try_send(vehicle.truth_row("firmware"));
            }
        }
    }
    drop(log);
    if let Some(handle) = writer {
        match handle.join() {
            Ok(Ok(())) => {}
            Ok(Err(message)) => {
                return Err(JsonError::Sitl(crate::sitl_server::SitlError::Log {
                    path: "state.csv".into(),
                    message,
                }))
            }
            Err(_) => {
                return Err(JsonError::Sitl(crate::sitl_server::SitlError::Log {
                    path: "state.csv".into(),
                    message: "writer thread panicked".into(),
                }))
            }
        }
    }
    report.sim_time_s = vehicle.time_s();
    report.wall_time_s = started.map_or(0.0, |s| s.elapsed().as_secs_f64());
    report.real_time_factor = if report.wall_time_s > 0.0 {
        report.sim_time_s / report.wall_time_s
    } else {
        0.0
    };
    report.force_profile_origin_s = vehicle.force_profile_origin_s();
    report.tracker_samples = tracker.sent;
    Ok(report)
}
