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

use crate::lockstep::{
    finish_report, specific_force_frd, Airframe, Physics, PhysicsError, PhysicsOptions,
    PhysicsReport, Shared, Tracker, TruthLog,
};
use crate::scenario::Scenario;
use crate::sitl_server::config::{SitlConfig, VehicleState};
use crate::sitl_server::outdoor::{GpsErrors, RotorVibration};
use crate::sitl_server::vehicle::SimVehicle;
use protocol::SensorFrame;
use protocol::ServoPacket;
use slungload_sitl::QuadRotors;
use slungload_sitl::Vec3;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use thiserror::Error;

/// The firmware's JSON physics port for instance 0 (+10 per instance).
pub const JSON_PORT: u16 = 9002;
/// The firmware's SERIAL0 MAVLink TCP port for instance 0 (+10 per instance); SERIAL1 is +2,
/// SERIAL2 +3.
pub const MAVLINK_TCP_PORT: u16 = 5760;
pub use crate::lockstep::LOAD_TRACKER_PORT;

/// Why the firmware backend stopped with an error.
#[derive(Debug, Error)]
pub enum JsonError {
    /// The physics.
    #[error(transparent)]
    Physics(#[from] PhysicsError),
    /// The firmware.
    #[error(transparent)]
    Firmware(#[from] firmware::FirmwareError),
}

/// `sitl` with the default rotors, the tracker sending to 127.0.0.1:14560 and listening on
/// 127.0.0.1:14561 (+10 per instance).
pub fn physics_options(sitl: SitlConfig, scenario: &Scenario) -> PhysicsOptions {
    let port = LOAD_TRACKER_PORT + 10 * sitl.instance;
    PhysicsOptions::new(sitl, scenario, port)
}

/// The UDP address the firmware sends its servo packets to.
pub fn json_addr(options: &PhysicsOptions) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], JSON_PORT + 10 * options.sitl.instance))
}

/// Binds the JSON port and starts answering the firmware.
pub fn start_physics(options: PhysicsOptions) -> Result<Physics, PhysicsError> {
    options.quad.validate().map_err(PhysicsError::Quad)?;
    let scenario = Scenario::load(&options.sitl.scenario)?;
    let addr = json_addr(&options);
    let socket = UdpSocket::bind(addr)
        .map_err(PhysicsError::socket(&format!("JSON physics port {addr}")))?;
    Physics::spawn("json-physics", addr, move |shared| {
        lockstep(options, scenario, socket, shared)
    })
}

/// Runs our plant as the physics of the firmware at `firmware` (started here) until `shutdown`:
/// `slungload sitl --backend ardupilot-json`. Returns the physics' report.
pub async fn run_standalone(
    options: PhysicsOptions,
    firmware: &std::path::Path,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<PhysicsReport, JsonError> {
    let instance = options.sitl.instance;
    let scenario = Scenario::load(&options.sitl.scenario).map_err(PhysicsError::from)?;
    let parameters = firmware::parameters(&Airframe::of(&options, &scenario), &options.sitl);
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
    let physics = start_physics(options)?;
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
    Ok(physics.stop()?)
}

fn lockstep(
    options: PhysicsOptions,
    scenario: Scenario,
    socket: UdpSocket,
    shared: &Shared,
) -> Result<PhysicsReport, PhysicsError> {
    let config = &options.sitl;
    socket
        .set_read_timeout(Some(Duration::from_millis(50)))
        .map_err(PhysicsError::socket("JSON socket"))?;
    let mut tracker = Tracker::bind(&options)?;
    let mut truth = TruthLog::start(&options)?;
    let mut vehicle = SimVehicle::new(config, &scenario);
    let mut rotors = QuadRotors::new(options.quad);
    let mut outdoor = (config.vehicle_state == VehicleState::OutdoorGps).then(|| Outdoor {
        gps: GpsErrors::new(config.gps, config.seed),
        vibration: RotorVibration::new(
            config.imu,
            Airframe::of(&options, &scenario).hover_thrust(),
            config.seed,
        ),
        fix: (Vec3::zeros(), Vec3::zeros()),
        next_fix_s: 0.0,
    });
    let gravity = scenario.plant.gravity_mps2;
    let mut report = PhysicsReport::default();
    let mut last_count: Option<u32> = None;
    let mut last_reply = String::new();
    let mut started: Option<Instant> = None;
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
            Err(e) => return Err(PhysicsError::socket("JSON socket")(e)),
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
        shared.apply_requests(&mut vehicle);
        tracker.wait_for_companion(&mut vehicle, shared);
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
        let mut frame = SensorFrame {
            timestamp_s: vehicle.time_s(),
            gyro_frd_radps: s.vehicle_rate_frd_radps,
            accel_frd_mps2: specific_force_frd(&vehicle, before, dt, gravity),
            position_ned_m: s.vehicle_position_ned_m,
            velocity_ned_mps: s.vehicle_velocity_ned_mps,
            attitude: s.vehicle_attitude,
        };
        if let Some(o) = &mut outdoor {
            let max_thrust_n = options.quad.rotor_max_thrust_n;
            let fractions = rotors.rotor_thrust_n().map(|t| t / max_thrust_n);
            o.sense(&mut frame, &fractions, dt);
        }
        last_reply = frame.to_json_line();
        if let Err(e) = socket.send_to(last_reply.as_bytes(), from) {
            tracing::warn!("cannot answer the firmware at {from}: {e}");
        }
        report.steps += 1;
        shared.set_sim_time_s(vehicle.time_s());
        tracker.step(&mut vehicle, config, shared);
        truth.record(&vehicle);
    }
    truth.finish()?;
    finish_report(&mut report, vehicle.time_s(), started);
    report.force_profile_origin_s = vehicle.force_profile_origin_s();
    tracker.report(&mut report);
    Ok(report)
}

/// Outdoors: the receiver's horizontal error, which this firmware's own GPS simulation lacks (its
/// altitude, velocity, rate and latency are its own, set by `firmware::gps_parameters`), and the
/// IMU's noise and the rotors' vibration.
struct Outdoor {
    gps: GpsErrors,
    vibration: RotorVibration,
    /// The error of the receiver's latest fix: horizontal position, NED, m (the altitude's is
    /// the firmware's), and velocity (the firmware's too: unused here).
    fix: (Vec3, Vec3),
    /// When the next fix is taken, s.
    next_fix_s: f64,
}

impl Outdoor {
    /// Puts the sensors' errors into `frame`, a step of `dt_s` with the rotors at `thrust_fraction`
    /// of full thrust. The position's error changes at the receiver's rate, as its fixes do: the
    /// firmware samples the position at that rate for its GPS (and only for it: the barometer reads
    /// the altitude, which is left as it is).
    fn sense(&mut self, frame: &mut SensorFrame, thrust_fraction: &[f64; 4], dt_s: f64) {
        self.gps.advance(dt_s);
        if frame.timestamp_s >= self.next_fix_s {
            self.next_fix_s += 1.0 / self.gps.receiver().rate_hz;
            self.fix = self.gps.fix();
        }
        frame.position_ned_m += Vec3::new(self.fix.0.x, self.fix.0.y, 0.0);
        let shake = self.vibration.shake(thrust_fraction, dt_s);
        let white = self.vibration.white();
        frame.accel_frd_mps2 += shake.accel_frd_mps2 + white.accel_frd_mps2;
        frame.gyro_frd_radps += shake.gyro_frd_radps + white.gyro_frd_radps;
    }
}
