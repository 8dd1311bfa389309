//! `slungload sitl --backend px4-hil`: our plant as the physics of the real PX4 SITL firmware,
//! through its external-simulator interface (`simulator_mavlink`, MAVLink HIL over TCP).
//!
//! - [`sensors`]: HIL_SENSOR, HIL_GPS and HIL_STATE_QUATERNION from the plant's state, with noise.
//! - [`firmware`]: finding, starting and stopping PX4, and the parameters of our airframe.
//! - [`demo`]: `slungload demo --autopilot px4-sitl`; [`shoves`], its shoves beyond what the
//!   bridge complies with; `tracker_loss`, the load tracker lost in OFFBOARD.
//! - `setpoints`: the bridge's setpoints.csv, as the flights
//!   read it.
//! - this module: the lockstep loop. PX4 connects to TCP 4560 (+instance) as a client. Every
//!   IMU period (4 ms, PX4's IMU_INTEG_RATE 250 Hz) the physics sends the sensors; PX4's clock is
//!   their `time_usec`, so PX4's time moves only with ours. PX4 then runs its estimator and
//!   controllers and answers with HIL_ACTUATOR_CONTROLS, whose four outputs drive the rotors of
//!   [`slungload_sitl::quad`] over the next period, while the plant (vehicle, cable, load, pushes,
//!   disturbances) steps at its own rate (1 kHz) in between. The load tracker sends ODOMETRY on a
//!   UDP link of its own, as with ArduPilot ([`crate::lockstep`]).

pub mod demo;
pub mod firmware;
pub mod sensors;
mod setpoints;
pub mod shoves;
mod tracker_loss;

use crate::lockstep::{
    finish_report, specific_force_frd, Airframe, Physics, PhysicsError, PhysicsOptions,
    PhysicsReport, Shared, Tracker, TruthLog,
};
use crate::scenario::Scenario;
use crate::sitl_server::config::{SitlConfig, VehicleState};
use crate::sitl_server::vehicle::SimVehicle;
use crate::wire::{self, MavMessage, StreamDecoder};
use rand::SeedableRng;
use sensors::{SensorNoise, Sensors, Truth};
use slungload_sitl::QuadRotors;
use std::io::{Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};
use thiserror::Error;

/// `simulator_mavlink`'s TCP port for instance 0 (+1 per instance).
pub const SIMULATOR_PORT: u16 = 4560;
/// PX4's GCS link: it listens on UDP 18570 (+instance) and answers whoever sent to it.
pub const GCS_PORT: u16 = 18570;
/// PX4's onboard link: it listens on UDP 14580 (+instance) and sends to 14540 (+instance), where a
/// companion (MAVSDK, MAVROS, the bridge) listens.
pub const ONBOARD_PORT: u16 = 14580;
/// Where PX4's onboard link sends (+instance).
pub const ONBOARD_REMOTE_PORT: u16 = 14540;
/// The IMU period: PX4 SITL integrates its IMU at 250 Hz, and HIL_SENSOR id 0 is its clock.
pub const IMU_PERIOD_US: u64 = 4000;
/// PX4's thrust model factor in our parameter set (THR_MDL_FAC): thrust linear in the output.
pub const THR_MDL_FAC: f64 = 0.0;
/// Once PX4 answers every sensor frame (lockstep), how long the physics waits for an answer before
/// it steps on with the controls it has, wall time.
///
/// PX4's lockstep can lose a wake-up. Its simulator thread sends HIL_ACTUATOR_CONTROLS only once
/// every lockstep component has progressed, and a work queue (which registers as a component when
/// work is queued on it, as MAVLink traffic arriving in wall time does) unregisters when its work is
/// done without always releasing that wait. Then every PX4 thread sleeps until the next HIL_SENSOR:
/// PX4 waits for us while we wait for it, and that frame's controls are never sent: up to 0.13 % of
/// a flight's frames, measured (docs/px4.md). The slowest answers PX4 did give were 1-16 ms; a wait
/// of seconds (Gazebo's plugin polls in 1 s steps) starves the bridge, which runs on wall time, of
/// vehicle states.
const STALL_TIMEOUT: Duration = Duration::from_millis(50);
/// The component the physics speaks as on the simulator link.
const SIMULATOR_COMPONENT: u8 = 51;

/// Why the PX4 backend stopped with an error.
#[derive(Debug, Error)]
pub enum Px4Error {
    /// The physics.
    #[error(transparent)]
    Physics(#[from] PhysicsError),
    /// The firmware.
    #[error(transparent)]
    Firmware(#[from] firmware::FirmwareError),
}

/// `sitl` on `scenario`'s rotors, the tracker sending to 127.0.0.1:14560 and listening on
/// 127.0.0.1:14561 (+10 per instance), as with ArduPilot.
pub fn physics_options(sitl: SitlConfig, scenario: &Scenario) -> PhysicsOptions {
    let port = crate::lockstep::LOAD_TRACKER_PORT + 10 * sitl.instance;
    PhysicsOptions::new(sitl, scenario, port)
}

/// The TCP address PX4's `simulator_mavlink` connects to.
pub fn simulator_addr(instance: u16) -> SocketAddr {
    SocketAddr::from(([127, 0, 0, 1], SIMULATOR_PORT + instance))
}

/// Listens on the simulator port and starts answering PX4 once it connects.
pub fn start_physics(options: PhysicsOptions) -> Result<Physics, PhysicsError> {
    options.quad.validate().map_err(PhysicsError::Quad)?;
    let scenario = Scenario::load(&options.sitl.scenario)?;
    let addr = simulator_addr(options.sitl.instance);
    let listener = TcpListener::bind(addr)
        .map_err(PhysicsError::socket(&format!("simulator port TCP {addr}")))?;
    Physics::spawn("px4-hil-physics", addr, move |shared| {
        lockstep(options, scenario, listener, shared)
    })
}

/// Runs our plant as the physics of the PX4 firmware in `firmware` (started here) until `shutdown`
/// or until PX4 exits: `slungload sitl --backend px4-hil`. With `ulog`, PX4 writes its ULog.
pub async fn run_standalone(
    options: PhysicsOptions,
    firmware_folder: &std::path::Path,
    ulog: bool,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<PhysicsReport, Px4Error> {
    let instance = options.sitl.instance;
    let scenario = Scenario::load(&options.sitl.scenario).map_err(PhysicsError::from)?;
    let fw_options = firmware::FirmwareOptions {
        folder: firmware_folder.to_path_buf(),
        instance,
        parameters: firmware::parameters(&Airframe::of(&options, &scenario), ulog),
        console_log: options.sitl.log_dir.as_ref().map(|d| d.join("px4.log")),
        keep_folder: ulog.then(|| options.sitl.log_dir.clone()).flatten(),
    };
    let tracker_to = options.tracker_to;
    let physics = start_physics(options)?;
    let mut fw = firmware::start(&fw_options)?;
    tracing::info!(
        "PX4 SITL on our plant: its GCS link listens on UDP {} (QGroundControl: 14550), its onboard link sends to UDP {} (the bridge: udpin:0.0.0.0:{}); the load tracker sends to {tracker_to}",
        GCS_PORT + instance,
        ONBOARD_REMOTE_PORT + instance,
        ONBOARD_REMOTE_PORT + instance,
    );
    tokio::pin!(shutdown);
    let mut poll = tokio::time::interval(Duration::from_millis(200));
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            _ = poll.tick() => {
                if let Some(status) = fw.exited() {
                    tracing::warn!(%status, "PX4 exited");
                    break;
                }
                if physics.finished() {
                    break;
                }
            }
        }
    }
    // PX4's modules stop on its lockstep clock: the physics answers until it has gone.
    physics.firmware_stopping();
    fw.stop(Duration::from_secs(5));
    Ok(physics.stop()?)
}

/// Waits for PX4 to connect; `None` if asked to stop first.
fn accept(listener: &TcpListener, shared: &Shared) -> Result<Option<TcpStream>, PhysicsError> {
    listener
        .set_nonblocking(true)
        .map_err(PhysicsError::socket("simulator port"))?;
    loop {
        match listener.accept() {
            Ok((stream, from)) => {
                tracing::info!(%from, "PX4 connected to the simulator port");
                stream
                    .set_nonblocking(false)
                    .and_then(|()| stream.set_nodelay(true))
                    .map_err(PhysicsError::socket("simulator link"))?;
                return Ok(Some(stream));
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if shared.stop.load(Ordering::Relaxed) {
                    return Ok(None);
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            Err(e) => return Err(PhysicsError::socket("simulator port")(e)),
        }
    }
}

/// PX4's side of the link: what it sent since the last look.
struct Firmware {
    stream: TcpStream,
    decoder: StreamDecoder,
    /// Motor outputs 1-4, 0..1 (all 0 while disarmed).
    controls: [f64; 4],
    /// PX4 answers every sensor frame: from its first HIL_ACTUATOR_CONTROLS on.
    in_lockstep: bool,
    closed: bool,
}

impl Firmware {
    /// Reads what PX4 sent. With `until_us`, waits (up to [`STALL_TIMEOUT`]) for the
    /// HIL_ACTUATOR_CONTROLS that answers the sensors stamped `until_us`; returns whether it came.
    fn read(&mut self, until_us: Option<u64>, shared: &Shared, report: &mut PhysicsReport) -> bool {
        let asked = Instant::now();
        let deadline = asked + STALL_TIMEOUT;
        let mut buf = [0u8; 4096];
        loop {
            let waiting = until_us.is_some();
            let _ = self.stream.set_nonblocking(!waiting);
            if waiting {
                let left = deadline.saturating_duration_since(Instant::now());
                let _ = self
                    .stream
                    .set_read_timeout(Some(left.max(Duration::from_millis(1))));
            }
            match self.stream.read(&mut buf) {
                Ok(0) => {
                    self.closed = true;
                    return false;
                }
                Ok(n) => {
                    let mut answered = false;
                    for frame in self.decoder.push(&buf[..n]) {
                        match frame.message {
                            MavMessage::HIL_ACTUATOR_CONTROLS(a) => {
                                for (c, &u) in self.controls.iter_mut().zip(&a.controls) {
                                    *c = f64::from(u);
                                }
                                if !self.in_lockstep {
                                    tracing::info!(
                                        t_us = a.time_usec,
                                        "PX4's first HIL_ACTUATOR_CONTROLS: lockstep from here"
                                    );
                                }
                                self.in_lockstep = true;
                                answered |= until_us.is_some_and(|t| a.time_usec >= t);
                            }
                            // Its hello, and its request for HIL_STATE_QUATERNION at 200 Hz.
                            MavMessage::HEARTBEAT(_) | MavMessage::COMMAND_LONG(_) => {}
                            _ => report.bad_packets += 1,
                        }
                    }
                    if answered || until_us.is_none() {
                        if until_us.is_none() {
                            continue; // drain what else is there
                        }
                        report.slowest_answer_s =
                            report.slowest_answer_s.max(asked.elapsed().as_secs_f64());
                        return true;
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    if !waiting {
                        return false;
                    }
                    if Instant::now() >= deadline {
                        if !shared.firmware_stopping.load(Ordering::Relaxed) {
                            report.unanswered_frames += 1;
                            tracing::warn!(
                                t_us = until_us,
                                "PX4 left a sensor frame unanswered (its lockstep lost a wake-up): \
                                 stepping on with the last controls"
                            );
                        }
                        return false;
                    }
                }
                Err(e) => {
                    tracing::warn!("simulator link: {e}");
                    self.closed = true;
                    return false;
                }
            }
        }
    }

    fn send(&mut self, bytes: &[u8]) {
        let _ = self.stream.set_nonblocking(false);
        if let Err(e) = self.stream.write_all(bytes) {
            tracing::warn!("simulator link: {e}");
            self.closed = true;
        }
    }
}

fn lockstep(
    options: PhysicsOptions,
    scenario: Scenario,
    listener: TcpListener,
    shared: &Shared,
) -> Result<PhysicsReport, PhysicsError> {
    let config = &options.sitl;
    let mut report = PhysicsReport::default();
    tracing::info!(simulator = %simulator_addr(config.instance), tracker_to = %options.tracker_to, tracker_bind = %options.tracker_bind, "PX4 HIL physics waiting for PX4 to connect");
    let Some(stream) = accept(&listener, shared)? else {
        return Ok(report);
    };
    let mut px4 = Firmware {
        stream,
        decoder: StreamDecoder::default(),
        controls: [0.0; 4],
        in_lockstep: false,
        closed: false,
    };
    let mut tracker = Tracker::bind(&options)?;
    let mut truth = TruthLog::start(&options)?;
    let mut vehicle = SimVehicle::new(config, &scenario);
    let mut rotors = QuadRotors::new(options.quad);
    let rng = rand_chacha::ChaCha8Rng::seed_from_u64(config.seed);
    let mut sensors = match config.vehicle_state {
        VehicleState::Exact => Sensors::new(config.home, SensorNoise::default(), rng),
        VehicleState::OutdoorGps => Sensors::outdoors(
            config.home,
            SensorNoise::default(),
            config.gps,
            config.imu,
            Airframe::of(&options, &scenario).hover_thrust(),
            config.seed,
            rng,
        ),
    };
    let gravity = scenario.plant.gravity_mps2;
    let substeps = ((IMU_PERIOD_US as f64 * 1e-6) * scenario.physics_rate_hz)
        .round()
        .max(1.0) as u32;
    let dt = IMU_PERIOD_US as f64 * 1e-6 / f64::from(substeps);
    let system = config.system_id();
    let mut sequence = 0u8;
    let started = Instant::now();
    let mut frame = 0u64;
    while !shared.stop.load(Ordering::Relaxed) && !px4.closed {
        shared.apply_requests(&mut vehicle);
        tracker.wait_for_companion(&mut vehicle, shared);
        let before = vehicle.plant.state().vehicle_velocity_ned_mps;
        for _ in 0..substeps {
            rotors.step_controls(&px4.controls, THR_MDL_FAC, dt);
            vehicle.step_driven(rotors.collective_n(), rotors.torque_frd_nm(), dt);
            tracker.step(&mut vehicle, config, shared);
            truth.record(&vehicle);
        }
        frame += 1;
        let max_thrust_n = options.quad.rotor_max_thrust_n;
        let fractions = rotors.rotor_thrust_n().map(|t| t / max_thrust_n);
        sensors.advance(&fractions, IMU_PERIOD_US as f64 * 1e-6);
        let s = *vehicle.plant.state();
        let now_us = frame * IMU_PERIOD_US;
        let seen = Truth {
            time_us: now_us,
            specific_force_frd_mps2: specific_force_frd(
                &vehicle,
                before,
                IMU_PERIOD_US as f64 * 1e-6,
                gravity,
            ),
            rate_frd_radps: s.vehicle_rate_frd_radps,
            attitude: s.vehicle_attitude,
            position_ned_m: s.vehicle_position_ned_m,
            velocity_ned_mps: s.vehicle_velocity_ned_mps,
        };
        let mut bytes = Vec::with_capacity(512);
        let mut put = |message: MavMessage| {
            sequence = sequence.wrapping_add(1);
            bytes.extend(wire::encode(
                &wire::header(system, SIMULATOR_COMPONENT, sequence),
                &message,
            ));
        };
        // Three IMUs, as PX4 SITL's EKF2_MULTI_IMU 3 expects; id 0 last, since it is PX4's clock
        // and moves its time on: the others are then there for the same instant.
        for id in [1, 2, 0] {
            put(MavMessage::HIL_SENSOR(sensors.hil_sensor(&seen, id)));
        }
        if let Some(fix) = sensors.hil_gps_due(&seen) {
            put(MavMessage::HIL_GPS(fix));
        }
        if frame.is_multiple_of(5) {
            put(MavMessage::HIL_STATE_QUATERNION(sensors.hil_state(&seen))); // 50 Hz
        }
        px4.send(&bytes);
        report.steps += 1;
        shared.set_sim_time_s(vehicle.time_s());
        // Lockstep: PX4's answer to these sensors drives the rotors over the next period.
        px4.read(px4.in_lockstep.then_some(now_us), shared, &mut report);
        // At most `speedup` times real time.
        let ahead = vehicle.time_s() / config.speedup.max(1e-3) - started.elapsed().as_secs_f64();
        if ahead > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(ahead));
        }
    }
    if px4.closed {
        tracing::info!(t = vehicle.time_s(), "PX4 closed the simulator link");
    }
    truth.finish()?;
    finish_report(&mut report, vehicle.time_s(), Some(started));
    report.force_profile_origin_s = vehicle.force_profile_origin_s();
    tracker.report(&mut report);
    Ok(report)
}
