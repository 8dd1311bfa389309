//! What the two firmware backends share: our plant as the physics of a real autopilot, stepped in
//! lockstep with its motor outputs ([`crate::ardupilot_json`] for ArduCopter, [`crate::px4_hil`] for
//! PX4).
//!
//! - [`Physics`]: the physics thread's handle: sim time, the start of the pushes, the clock offset,
//!   stop and report.
//! - [`Tracker`]: the load tracker, a device of its own on a UDP link to the companion: ODOMETRY of
//!   the load, HEARTBEAT, pushes by MAV_CMD_USER_1, and the [companion gate](Tracker::wait_for_companion).
//! - [`TruthLog`]: the ground truth to `state.csv`, written off the physics thread.
//! - [`FirmwareProcess`] (`process`): a firmware as a child process, in a temporary folder of its
//!   own.
//!
//! **Why the gate.** A lockstep firmware runs as fast as its physics, and the physics as fast as the
//! CPU allows; the companion runs on wall time. On a loaded machine the companion is starved while
//! the firmware flies on, so its setpoints reach the vehicle late in sim time, later than any real
//! loop would deliver them, and the flight's verdict depends on the machine. The load tracker
//! therefore follows each sample with a TIMESYNC request stamped with the sample's time. The
//! companion answers it after it has taken the sample in (one socket, in order), and the physics
//! does not run more than [`PhysicsOptions::max_companion_lead_s`] past the last sample answered. A
//! companion that has never answered, or has been silent for [`COMPANION_GONE`] of wall time, holds
//! nothing back: the firmware flies alone, as it does after losing its companion.

use crate::scenario::{Scenario, ScenarioError};
use crate::sitl_server::config::SitlConfig;
use crate::sitl_server::truth_log::spawn_truth_writer;
use crate::sitl_server::vehicle::SimVehicle;
use crate::sitl_server::SitlError;
use serde::Serialize;
use slungload_sitl::Vec3;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicI64, AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};
use thiserror::Error;

mod process;
mod tracker;

pub use process::{FirmwareProcess, Spawned};
pub(crate) use tracker::Tracker;

/// Where the load tracker sends by default (+10 per instance): the bridge's `load_link`
/// (`udpin:127.0.0.1:14560`).
pub const LOAD_TRACKER_PORT: u16 = 14560;

/// A companion silent for this long (wall time) no longer holds the physics back.
pub const COMPANION_GONE: Duration = Duration::from_secs(1);

/// Why the physics stopped with an error.
#[derive(Debug, Error)]
pub enum PhysicsError {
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
    Scenario(#[from] ScenarioError),
    /// The truth log.
    #[error(transparent)]
    Sitl(#[from] SitlError),
    /// The rotors' parameters.
    #[error("quad parameter {0} out of range")]
    Quad(&'static str),
}

impl PhysicsError {
    /// A socket error's constructor, for `map_err`.
    pub fn socket(what: &str) -> impl FnOnce(std::io::Error) -> Self {
        let what = what.to_string();
        move |source| Self::Socket { what, source }
    }
}

/// What the physics did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PhysicsReport {
    /// Steps run (motor outputs answered).
    pub steps: u64,
    /// Sim time reached, s.
    pub sim_time_s: f64,
    /// Wall time from the first step, s.
    pub wall_time_s: f64,
    /// Sim time over wall time from the first step.
    pub real_time_factor: f64,
    /// Messages from the firmware that were not what the interface expects.
    pub bad_packets: u64,
    /// Packets sent again by the firmware (same frame): answered, not stepped.
    pub repeated_packets: u64,
    /// Gaps in the firmware's frame count (ArduPilot's JSON interface).
    pub missed_frames: u64,
    /// Sensor frames the firmware left unanswered, after which the physics stepped on with the last
    /// controls (PX4's lockstep, which can lose a wake-up: `px4_hil`'s `STALL_TIMEOUT`).
    pub unanswered_frames: u64,
    /// The longest wall time the firmware took to answer a sensor frame it did answer, s.
    pub slowest_answer_s: f64,
    /// When the scheduled pushes started, s of sim time.
    pub force_profile_origin_s: Option<f64>,
    /// Load-tracker ODOMETRY sent.
    pub tracker_samples: u64,
    /// Times the physics waited for the companion to answer a load sample.
    pub companion_waits: u64,
    /// Wall time spent in those waits, s.
    pub companion_wait_s: f64,
}

/// How the physics runs, whichever firmware drives it.
#[derive(Debug, Clone)]
pub struct PhysicsOptions {
    /// Scenario, seed, noise, load tracker, truth log, instance: as `slungload sitl`.
    pub sitl: SitlConfig,
    /// The four rotors.
    pub quad: slungload_sitl::QuadParams,
    /// Where the load tracker sends its MAVLink.
    pub tracker_to: SocketAddr,
    /// Where the load tracker listens for pushes (`slungload push --to`).
    pub tracker_bind: SocketAddr,
    /// How far the physics may run past the last load sample the companion answered, s of sim time
    /// (`None`: it never waits for the companion).
    pub max_companion_lead_s: Option<f64>,
    /// Where the ground truth is published as `/truth/...` besides `state.csv` (the live view).
    pub view: Option<Arc<foxglove::Context>>,
}

/// The companion's default lead: none. The physics steps past a load sample only once the
/// companion has answered it, so the setpoint that answers a sample is with the firmware before the
/// firmware's next step, whatever the machine's load. (A lead of 20 ms, two samples, let a starved
/// bridge's setpoints act up to 20 ms later on a loaded machine than on an idle one, and the force
/// estimate of the ArduCopter flight went from 0.16-0.25 N to 0.56-0.58 N off in two flights of three.)
pub const DEFAULT_COMPANION_LEAD_S: f64 = 0.0;

impl PhysicsOptions {
    /// `sitl` flying `scenario`'s airframe on its rotors ([`QuadParams::for_airframe`]), the tracker
    /// sending to 127.0.0.1:`tracker_port` and listening on the port after it, the default
    /// companion lead, and no view.
    ///
    /// [`QuadParams::for_airframe`]: slungload_sitl::QuadParams::for_airframe
    pub fn new(sitl: SitlConfig, scenario: &Scenario, tracker_port: u16) -> Self {
        let plant = &scenario.plant;
        Self {
            sitl,
            quad: slungload_sitl::QuadParams::for_airframe(
                plant.max_thrust_n,
                plant.rotor_time_constant_s,
            ),
            tracker_to: SocketAddr::from(([127, 0, 0, 1], tracker_port)),
            tracker_bind: SocketAddr::from(([127, 0, 0, 1], tracker_port + 1)),
            max_companion_lead_s: Some(DEFAULT_COMPANION_LEAD_S),
            view: None,
        }
    }
}

/// The airframe a firmware flies, for its parameters: the plant's rotors, mass and inertia.
#[derive(Debug, Clone, Copy)]
pub struct Airframe {
    /// The rotors.
    pub quad: slungload_sitl::QuadParams,
    /// Vehicle plus load, kg: what the rotors carry in hover once the load hangs.
    pub hover_mass_kg: f64,
    /// Vehicle inertia, body FRD, kg m^2.
    pub inertia_kgm2: [f64; 3],
    /// Gravity, m/s^2.
    pub gravity_mps2: f64,
}

impl Airframe {
    /// The airframe of `options`' rotors and `scenario`'s plant.
    pub fn of(options: &PhysicsOptions, scenario: &Scenario) -> Self {
        let plant = &scenario.plant;
        Self {
            quad: options.quad,
            hover_mass_kg: plant.vehicle_mass_kg + plant.load_mass_kg,
            inertia_kgm2: plant.vehicle_inertia_kgm2,
            gravity_mps2: plant.gravity_mps2,
        }
    }

    /// The fraction of full thrust that holds vehicle and load in hover.
    pub fn hover_thrust(&self) -> f64 {
        self.hover_mass_kg * self.gravity_mps2 / (4.0 * self.quad.rotor_max_thrust_n)
    }

    /// What each axis' rate gains are multiplied by, roll, pitch, yaw: a firmware's rate gains are
    /// per unit of its normalized torque, and its default ones fly the paper's airframe on roll
    /// (measured: docs/px4.md, docs/ardupilot.md). The same bandwidth on another axis or airframe
    /// takes gains in proportion to its inertia over its torque at full output (one rotor's thrust
    /// times its arm, and for yaw its drag torque, which scales with the thrust too).
    pub fn rate_gain_scale(&self) -> [f64; 3] {
        let authority =
            PAPER_ROTOR_TORQUE_NM / (self.quad.rotor_max_thrust_n * self.quad.arm_length_m);
        self.inertia_kgm2
            .map(|inertia| inertia / PAPER_ROLL_INERTIA_KGM2 * authority)
    }
}

/// The paper's airframe (config/paper.toml), whose roll the firmwares' default rate gains fly:
/// its roll inertia, kg m^2...
const PAPER_ROLL_INERTIA_KGM2: f64 = 0.025;
/// ...and one rotor's thrust at full output times its arm, N m (15 N on 0.25 m).
const PAPER_ROTOR_TORQUE_NM: f64 = 15.0 * 0.25;

/// What the physics thread and its owner share.
#[derive(Debug, Default)]
pub(crate) struct Shared {
    pub(crate) stop: AtomicBool,
    start_forces: AtomicBool,
    sim_time_us: AtomicU64,
    /// The firmware's clock minus the physics time, µs: the load tracker stamps on the firmware's clock.
    clock_offset_us: AtomicI64,
    /// The load tracker sends nothing (a lost tracker, for the failsafe tests).
    tracker_silent: AtomicBool,
    /// The load tracker's next sample is NaN (a faulty tracker).
    tracker_nan_once: AtomicBool,
    /// The load tracker reports the load this far from where it is, m, in its samples' frame (a
    /// tracker gone wrong).
    tracker_offset_ned_m: std::sync::Mutex<Option<Vec3>>,
    /// A push on the load to apply at the next step: force NED, N, and for how long, s.
    push: std::sync::Mutex<Option<(Vec3, f64)>>,
    /// The firmware is being stopped: an answer it no longer sends is not a missed frame.
    pub(crate) firmware_stopping: AtomicBool,
}

impl Shared {
    /// Does to `vehicle` what the owner asked for since the last step: start the scenario's pushes,
    /// push the load.
    pub(crate) fn apply_requests(&self, vehicle: &mut SimVehicle) {
        if self.start_forces.swap(false, Ordering::Relaxed) {
            vehicle.start_force_profile();
            tracing::info!(t = vehicle.time_s(), "the scenario's pushes start");
        }
        if let Some((force, duration)) = self.push.lock().ok().and_then(|mut p| p.take()) {
            vehicle.push_load(force, duration);
            tracing::info!(t = vehicle.time_s(), ?force, duration, "a push on the load");
        }
    }

    /// Publishes the sim time.
    pub(crate) fn set_sim_time_s(&self, t: f64) {
        self.sim_time_us.store((t * 1e6) as u64, Ordering::Relaxed);
    }

    /// The firmware's clock minus the physics time, s.
    pub(crate) fn clock_offset_s(&self) -> f64 {
        self.clock_offset_us.load(Ordering::Relaxed) as f64 * 1e-6
    }
}

/// The physics in a thread of its own.
pub struct Physics {
    shared: Arc<Shared>,
    thread: Option<JoinHandle<Result<PhysicsReport, PhysicsError>>>,
    addr: SocketAddr,
}

impl Physics {
    /// Runs `body` on a thread named `name`; `addr` is where the firmware reaches it.
    pub(crate) fn spawn(
        name: &str,
        addr: SocketAddr,
        body: impl FnOnce(&Shared) -> Result<PhysicsReport, PhysicsError> + Send + 'static,
    ) -> Result<Self, PhysicsError> {
        let shared = Arc::new(Shared::default());
        let thread_shared = shared.clone();
        let thread = std::thread::Builder::new()
            .name(name.into())
            .spawn(move || body(&thread_shared))
            .map_err(PhysicsError::socket("physics thread"))?;
        Ok(Self {
            shared,
            thread: Some(thread),
            addr,
        })
    }

    /// Where the firmware reaches the physics.
    pub fn addr(&self) -> SocketAddr {
        self.addr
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

    /// Pushes the load with `force_ned_n` (N) for `duration_s` (s of sim time), from the next step,
    /// as a hand or an obstacle would.
    pub fn push_load(&self, force_ned_n: Vec3, duration_s: f64) {
        if let Ok(mut p) = self.shared.push.lock() {
            *p = Some((force_ned_n, duration_s));
        }
    }

    /// Silences the load tracker (`true`) or lets it send again: a tracker lost and found.
    pub fn silence_load_tracker(&self, silent: bool) {
        self.shared.tracker_silent.store(silent, Ordering::Relaxed);
    }

    /// Makes the load tracker report the load `offset` (m, in its samples' frame: NED for motion
    /// capture's absolute form, body FRD for the relative forms) from where it is (`None`: right
    /// again), as a tracker that has lost its marker or its calibration would.
    pub fn offset_load_tracker(&self, offset_ned_m: Option<Vec3>) {
        if let Ok(mut o) = self.shared.tracker_offset_ned_m.lock() {
            *o = offset_ned_m;
        }
    }

    /// Makes the load tracker's next sample NaN, as a faulty tracker would send.
    pub fn send_nan_load_sample(&self) {
        self.shared.tracker_nan_once.store(true, Ordering::Relaxed);
    }

    /// Says that the firmware is being stopped: the physics keeps answering it, and no longer counts
    /// the steps it leaves unanswered as missed.
    pub fn firmware_stopping(&self) {
        self.shared.firmware_stopping.store(true, Ordering::Relaxed);
    }

    /// Whether the physics thread has ended (an error, or the firmware went away).
    pub fn finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }

    /// Stops the physics and returns its report.
    pub fn stop(mut self) -> Result<PhysicsReport, PhysicsError> {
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

/// The ground truth at `truth_rate_hz` to `state.csv`, by a thread of its own.
pub(crate) struct TruthLog {
    log: Option<crate::sitl_server::truth_log::TruthLog>,
    next_s: f64,
    period_s: f64,
}

impl TruthLog {
    /// A log into `options`' `log_dir`, if set, and to its view, if any.
    pub(crate) fn start(options: &PhysicsOptions) -> Result<Self, PhysicsError> {
        let config = &options.sitl;
        let log = match (&config.log_dir, &options.view) {
            (None, None) => None,
            (dir, view) => Some(spawn_truth_writer(dir.clone(), view.clone())?),
        };
        Ok(Self {
            log,
            next_s: 0.0,
            period_s: 1.0 / config.truth_rate_hz,
        })
    }

    /// Records the vehicle's truth if a row is due.
    pub(crate) fn record(&mut self, vehicle: &SimVehicle) {
        if vehicle.time_s() + 1e-9 >= self.next_s {
            self.next_s += self.period_s;
            if let Some((tx, _)) = &self.log {
                let _ = tx.try_send(vehicle.truth_row("firmware"));
            }
        }
    }

    /// Closes the file.
    pub(crate) fn finish(self) -> Result<(), PhysicsError> {
        let Some((tx, handle)) = self.log else {
            return Ok(());
        };
        drop(tx);
        let message = match handle.join() {
            Ok(Ok(())) => return Ok(()),
            Ok(Err(message)) => message,
            Err(_) => "writer thread panicked".into(),
        };
        Err(PhysicsError::Sitl(SitlError::Log {
            path: "state.csv".into(),
            message,
        }))
    }
}

/// The accelerometer: what the body feels, all forces but gravity (the ground's and the cable's
/// included), from the step's change of velocity, body FRD, m/s^2.
pub(crate) fn specific_force_frd(
    vehicle: &SimVehicle,
    velocity_before_ned_mps: Vec3,
    dt_s: f64,
    gravity_mps2: f64,
) -> Vec3 {
    let s = vehicle.plant.state();
    let accel_ned = (s.vehicle_velocity_ned_mps - velocity_before_ned_mps) / dt_s;
    s.vehicle_attitude.inverse() * (accel_ned - Vec3::new(0.0, 0.0, gravity_mps2))
}

/// Ends a report: sim and wall time, and their ratio.
pub(crate) fn finish_report(report: &mut PhysicsReport, sim_time_s: f64, started: Option<Instant>) {
    report.sim_time_s = sim_time_s;
    report.wall_time_s = started.map_or(0.0, |s| s.elapsed().as_secs_f64());
    report.real_time_factor = if report.wall_time_s > 0.0 {
        report.sim_time_s / report.wall_time_s
    } else {
        0.0
    };
}
