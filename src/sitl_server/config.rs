//! `config/sitl.toml`: the SITL vehicle's identity, links, faults and world.

use crate::faults::LinkFaults;
use serde::{Deserialize, Serialize};
use slungload_sitl::stock::{Flavor, StockParams, ThrustCurve};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// When the scenario's scheduled pushes start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ForceStart {
    /// At boot (t = 0).
    Boot,
    /// When the vehicle first flies, armed and in the air, in OFFBOARD or GUIDED: the profile's t = 0
    /// is that moment.
    External,
    /// Never: only manual pushes.
    Never,
}

/// One MAVLink link: a local UDP port, a partner it sends to, and its faults.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// Local address to listen on (port 0: any free port).
    pub bind: SocketAddr,
    /// Where to send before anyone has talked to us (PX4: 14540 offboard, 14550 GCS). Whoever sends to
    /// the link is answered too.
    pub remote: Option<SocketAddr>,
    /// Whether `--instance` offsets the remote port as well (PX4 does for the offboard link).
    #[serde(default)]
    pub offset_remote: bool,
    /// Faults on what arrives.
    #[serde(default)]
    pub inbound: LinkFaults,
    /// Faults on what leaves.
    #[serde(default)]
    pub outbound: LinkFaults,
}

/// Gaussian noise of the state estimates (standard deviations).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorNoise {
    /// Vehicle position, m.
    pub vehicle_position_m: f64,
    /// Vehicle velocity, m/s.
    pub vehicle_velocity_mps: f64,
    /// Vehicle attitude, rad per axis.
    pub attitude_rad: f64,
    /// Load position, m.
    pub load_position_m: f64,
    /// Load velocity, m/s.
    pub load_velocity_mps: f64,
    /// The vehicle position's slow drift, as an EKF on GPS wanders: a first-order Gauss-Markov
    /// process per axis with this standard deviation, m, starting from 0 at boot (0: none).
    pub vehicle_position_drift_m: f64,
    /// Its correlation time, s.
    pub vehicle_position_drift_time_s: f64,
    /// How slowly the position estimate follows that drift, s (0: at once): an EKF follows its
    /// GPS's error through its own lag, so its position error is smooth from one sample to the next.
    pub vehicle_position_drift_lag_s: f64,
    /// The vehicle velocity's slow error, as an EKF's output carries it (smooth from one sample to
    /// the next): a first-order Gauss-Markov process per axis with this standard deviation, m/s
    /// (0: none).
    pub vehicle_velocity_drift_mps: f64,
    /// Its correlation time, s.
    pub vehicle_velocity_drift_time_s: f64,
}

impl SensorNoise {
    /// A vehicle outdoors on GPS, as PX4's EKF2 on config/sitl.toml's `[gps]` receiver and `[imu]`
    /// gave it (docs/own-airframe.md, "Outdoors": the table it was matched to, within 1.5x on each
    /// figure). The position follows the receiver's slow error (1 m per axis over 100 s: EKF2 takes
    /// its height from the GPS too, and its error starts from zero at boot, where the EKF's origin
    /// is set) through a 1-s lag, so it is smooth from one sample to the next, with 0.5 mm of white
    /// noise; the velocity's error is slow too (0.035 m/s per axis, over 3 s). The attitude's is not
    /// measured (the logs keep no attitude truth of the estimate) and is left exact: 0.001 rad of
    /// white noise made the setpoints move three times as much as on the real PX4. The load's terms
    /// are zero: they belong to the load's sensor.
    pub const OUTDOOR_GPS: Self = Self {
        vehicle_position_m: 0.0005,
        vehicle_velocity_mps: 0.0,
        attitude_rad: 0.0,
        load_position_m: 0.0,
        load_velocity_mps: 0.0,
        vehicle_position_drift_m: 1.0,
        vehicle_position_drift_time_s: 100.0,
        vehicle_position_drift_lag_s: 1.0,
        vehicle_velocity_drift_mps: 0.035,
        vehicle_velocity_drift_time_s: 3.0,
    };
}

/// Where the vehicle's state estimate comes from (`--vehicle-state`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum VehicleState {
    /// Indoors: the bundled SITL's estimate is `[noise]`'s (none in config/sitl.toml), and a
    /// firmware gets a fix that jitters by millimetres, as motion capture of the vehicle gives.
    #[default]
    Exact,
    /// Outdoors on GPS: a firmware's EKF fuses `[gps]`'s receiver and `[imu]`'s noisy, vibrating
    /// IMU; the bundled SITL, which has no EKF, gives [`SensorNoise::OUTDOOR_GPS`] instead.
    OutdoorGps,
}

/// A GPS receiver as a firmware gets it outdoors (`[gps]`, with `--vehicle-state outdoor-gps`):
/// by default a u-blox M8/M9-class receiver without RTK. Its error is mostly slow: the satellites'
/// geometry, the atmosphere and multipath change over minutes, so each axis is a first-order
/// Gauss-Markov process, with a few centimetres of white noise on top. Velocity comes from the
/// Doppler shift, white, and is good to a few cm/s.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GpsReceiver {
    /// Fixes per second, Hz.
    pub rate_hz: f64,
    /// From the antenna's instant to the fix reaching the autopilot, s (PX4's EKF2_GPS_DELAY is
    /// 110 ms by default).
    pub latency_s: f64,
    /// The slow error: standard deviation per horizontal axis, m.
    pub drift_horizontal_m: f64,
    /// The slow error: standard deviation of the altitude, m.
    pub drift_vertical_m: f64,
    /// The slow error's correlation time, s.
    pub drift_time_s: f64,
    /// White position noise per horizontal axis, m.
    pub white_horizontal_m: f64,
    /// White altitude noise, m.
    pub white_vertical_m: f64,
    /// Doppler velocity noise per axis, white, m/s.
    pub velocity_mps: f64,
    /// The horizontal accuracy it reports (HIL_GPS `eph`, ArduPilot SIM_GPS1_ACC), m.
    pub reported_horizontal_m: f64,
    /// The vertical accuracy it reports (HIL_GPS `epv`), m.
    pub reported_vertical_m: f64,
}

impl Default for GpsReceiver {
    /// A u-blox M8N/M9N without RTK, at 5 Hz: 0.5 m per axis wandering over 100 s (0.8 m in
    /// altitude), 3 cm and 5 cm of white noise, 0.07 m/s of Doppler velocity noise, 110 ms of
    /// latency; it reports 0.8 m and 1.2 m, as such a receiver's hAcc and vAcc read with a clear sky.
    fn default() -> Self {
        Self {
            rate_hz: 5.0,
            latency_s: 0.11,
            drift_horizontal_m: 0.5,
            drift_vertical_m: 0.8,
            drift_time_s: 100.0,
            white_horizontal_m: 0.03,
            white_vertical_m: 0.05,
            velocity_mps: 0.07,
            reported_horizontal_m: 0.8,
            reported_vertical_m: 1.2,
        }
    }
}

impl GpsReceiver {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), String> {
        let finite_non_negative = [
            self.latency_s,
            self.drift_horizontal_m,
            self.drift_vertical_m,
            self.white_horizontal_m,
            self.white_vertical_m,
            self.velocity_mps,
        ];
        let positive = [
            self.rate_hz,
            self.drift_time_s,
            self.reported_horizontal_m,
            self.reported_vertical_m,
        ];
        if !(finite_non_negative
            .iter()
            .all(|x| x.is_finite() && *x >= 0.0)
            && positive.iter().all(|x| x.is_finite() && *x > 0.0))
        {
            return Err("gps: rate_hz, drift_time_s and the reported accuracies must be positive, the rest finite and >= 0".into());
        }
        if !(1.0..=50.0).contains(&self.rate_hz) || self.latency_s > 1.0 {
            return Err("gps: rate_hz must be in 1..50 and latency_s at most 1 s".into());
        }
        Ok(())
    }
}

/// The IMU as a firmware gets it outdoors (`[imu]`, with `--vehicle-state outdoor-gps`): a MEMS
/// IMU's white noise, and the rotors' vibration. Each rotor shakes the frame at its own speed, with
/// an amplitude that grows with its thrust; the IMU's sample is the mean over its period, as an
/// IMU that integrates at kHz gives its autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImuModel {
    /// White accelerometer noise per axis, per sample, m/s^2.
    pub accel_noise_mps2: f64,
    /// White gyroscope noise per axis, per sample, rad/s.
    pub gyro_noise_radps: f64,
    /// One rotor's speed at full thrust, revolutions per second (Hz).
    pub rotor_max_hz: f64,
    /// One rotor's vibration amplitude at hover thrust, as acceleration, m/s^2 (it grows with the
    /// rotor's thrust).
    pub vibration_accel_mps2: f64,
    /// The same as a body rate, rad/s.
    pub vibration_gyro_radps: f64,
}

impl Default for ImuModel {
    /// An ICM-42688-class IMU on a soft-mounted flight controller of a 2 kg quad: 0.03 m/s^2 and
    /// 0.003 rad/s of noise, 10-inch props at up to 140 rev/s, and 0.5 m/s^2 (0.02 rad/s) of
    /// vibration from each rotor at hover: PX4's vibration metric reads well under its 1.5 m/s^2
    /// warning with such a frame.
    fn default() -> Self {
        Self {
            accel_noise_mps2: 0.03,
            gyro_noise_radps: 0.003,
            rotor_max_hz: 140.0,
            vibration_accel_mps2: 0.5,
            vibration_gyro_radps: 0.02,
        }
    }
}

impl ImuModel {
    /// Checks ranges.
    pub fn validate(&self) -> Result<(), String> {
        let all = [
            self.accel_noise_mps2,
            self.gyro_noise_radps,
            self.vibration_accel_mps2,
            self.vibration_gyro_radps,
        ];
        if !(all.iter().all(|x| x.is_finite() && *x >= 0.0)
            && self.rotor_max_hz.is_finite()
            && self.rotor_max_hz > 0.0)
        {
            return Err("imu: rotor_max_hz must be positive, the noises finite and >= 0".into());
        }
        Ok(())
    }
}

/// A period with no load-tracker output.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Dropout {
    /// Start, s of sim time.
    pub start_s: f64,
    /// End, s.
    pub end_s: f64,
}

/// The home position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Home {
    /// Latitude, deg.
    pub latitude_deg: f64,
    /// Longitude, deg.
    pub longitude_deg: f64,
    /// Altitude AMSL, m.
    pub altitude_m: f64,
}

/// The whole SITL config.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SitlConfig {
    /// Which autopilot to imitate.
    pub flavor: Flavor,
    /// Sim seconds per wall second.
    pub speedup: f64,
    /// The scenario whose plant, disturbances and pushes are used.
    pub scenario: String,
    /// Seed of disturbances, noise and link faults.
    pub seed: u64,
    /// Instance number: offsets ports and the system id, as PX4's `-i`.
    #[serde(default)]
    pub instance: u16,
    /// MAVLink system id of instance 0.
    pub system_id: u8,
    /// Component id of the load tracker.
    pub load_tracker_component: u8,
    /// Load tracker ODOMETRY rate, Hz.
    pub load_tracker_rate_hz: f64,
    /// The load tracker stamps its samples with a clock this far ahead of the autopilot's, s (0: it
    /// shares the autopilot's; else it answers TIMESYNC for its own, as a motion-capture PC would).
    #[serde(default)]
    pub load_tracker_clock_offset_s: f64,
    /// The frame of the load tracker's ODOMETRY: absolute in the EKF's local frame, as motion
    /// capture gives it, or relative to the vehicle in its body frame, as a sensor on the vehicle
    /// (an encoder at the hook, a camera looking down) gives it.
    #[serde(default)]
    pub load_tracker_frame: LoadTrackerFrame,
    /// What senses the load: motion capture, or an encoder at the hook.
    #[serde(default)]
    pub load_tracker: LoadTrackerConfig,
    /// Where the load lies at boot, relative to the vehicle (north, east; down is the ground), m.
    pub load_start_offset_ned_m: [f64; 3],
    /// When the scenario's pushes start.
    pub external_force_start: ForceStart,
    /// Where to write `state.csv` (none: no log).
    pub log_dir: Option<PathBuf>,
    /// Rate of the truth log, Hz.
    pub truth_rate_hz: f64,
    /// Home position.
    pub home: Home,
    /// The airframe's thrust curve.
    pub thrust_curve: ThrustCurve,
    /// The stock autopilot's parameters.
    #[serde(default)]
    pub stock: StockParams,
    /// The GCS link.
    pub gcs: LinkConfig,
    /// The offboard/companion link.
    pub offboard: LinkConfig,
    /// Sensor noise.
    #[serde(default)]
    pub noise: SensorNoise,
    /// Load-tracker dropouts.
    #[serde(default)]
    pub load_tracker_dropouts: Vec<Dropout>,
    /// Where the vehicle's state estimate comes from.
    #[serde(default)]
    pub vehicle_state: VehicleState,
    /// The GPS receiver a firmware gets outdoors.
    #[serde(default)]
    pub gps: GpsReceiver,
    /// The IMU a firmware gets outdoors.
    #[serde(default)]
    pub imu: ImuModel,
}

/// What senses the load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum LoadTrackerKind {
    /// Motion capture: the load's true state with `[noise]`'s load noise, in `load_tracker_frame`
    /// (default).
    #[default]
    Mocap,
    /// A two-axis encoder at the hook (`[load_tracker.cable_angle]`): the relative form, body FRD.
    CableAngle,
}

/// `[load_tracker]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoadTrackerConfig {
    /// What senses the load.
    pub kind: LoadTrackerKind,
    /// The encoder, for `kind = "cable-angle"`.
    pub cable_angle: super::cable_angle::CableAngleConfig,
    /// Motion capture's frame against the EKF's: its origin in the EKF's frame, NED, m (a room
    /// whose origin was not put where the EKF's is)...
    pub mocap_origin_ned_m: [f64; 3],
    /// ... and its heading from the EKF's north, deg (positive clockwise seen from above). The
    /// absolute form is reported in it, as a tracker that does not know would.
    pub mocap_yaw_deg: f64,
}

/// The frame of the load tracker's ODOMETRY.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum LoadTrackerFrame {
    /// MAV_FRAME_LOCAL_NED: the load's position and velocity in the EKF's frame (default).
    #[default]
    LocalNed,
    /// MAV_FRAME_BODY_FRD: the load's position from the vehicle's body origin and its velocity
    /// relative to the vehicle, in body FRD.
    BodyFrd,
}

/// A bad SITL config.
#[derive(Debug, Error)]
pub enum ConfigError {
    /// Unreadable file.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not a valid config.
    #[error("{path}: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
}

const BUILT_IN: &str = include_str!("../../config/sitl.toml");

impl SitlConfig {
    /// Reads `path`, or the built-in default when `None` and `config/sitl.toml` is absent.
    pub fn load(path: Option<&Path>) -> Result<Self, ConfigError> {
        let default = Path::new("config/sitl.toml");
        let (text, origin) = match path {
            Some(p) => (
                std::fs::read_to_string(p).map_err(|source| ConfigError::Io {
                    path: p.display().to_string(),
                    source,
                })?,
                p.display().to_string(),
            ),
            None => match std::fs::read_to_string(default) {
                Ok(t) => (t, default.display().to_string()),
                Err(_) => (BUILT_IN.to_string(), "built-in sitl.toml".to_string()),
            },
        };
        Self::parse(&text, &origin)
    }

    /// Parses and validates.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let invalid = |message: String| ConfigError::Invalid {
            path: origin.to_string(),
            message,
        };
        let config: SitlConfig = toml::from_str(text).map_err(|e| invalid(e.to_string()))?;
        config.validate().map_err(invalid)?;
        Ok(config)
    }

    /// Checks ranges.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.speedup.is_finite() && self.speedup > 0.0) {
            return Err(format!("speedup must be positive, got {}", self.speedup));
        }
        if !(self.load_tracker_rate_hz > 0.0 && self.truth_rate_hz > 0.0) {
            return Err("load_tracker_rate_hz and truth_rate_hz must be positive".into());
        }
        if !(self.load_tracker_clock_offset_s.is_finite()
            && self.load_tracker_clock_offset_s >= 0.0)
        {
            return Err("load_tracker_clock_offset_s must be finite and not negative".into());
        }
        self.load_tracker.cable_angle.validate()?;
        let t = &self.load_tracker;
        if !(t.mocap_origin_ned_m.iter().all(|x| x.is_finite()) && t.mocap_yaw_deg.is_finite()) {
            return Err("load_tracker: mocap_origin_ned_m and mocap_yaw_deg must be finite".into());
        }
        if !(self.thrust_curve.max_thrust_n > 0.0
            && (0.0..=1.0).contains(&self.thrust_curve.model_factor))
        {
            return Err("thrust_curve: max_thrust_n > 0 and model_factor in 0..1".into());
        }
        let n = &self.noise;
        let sigmas = [
            n.vehicle_position_m,
            n.vehicle_velocity_mps,
            n.attitude_rad,
            n.load_position_m,
            n.load_velocity_mps,
            n.vehicle_position_drift_m,
            n.vehicle_velocity_drift_mps,
        ];
        // A NaN deviation panicked the vehicle's noise source (found by `slungload fuzz`).
        if !sigmas.iter().all(|s| s.is_finite() && *s >= 0.0) {
            return Err("noise: standard deviations must be finite and >= 0".into());
        }
        if n.vehicle_position_drift_m > 0.0
            && !(n.vehicle_position_drift_time_s.is_finite()
                && n.vehicle_position_drift_time_s > 0.0)
        {
            return Err("noise: a drift needs a positive vehicle_position_drift_time_s".into());
        }
        if !(n.vehicle_position_drift_lag_s.is_finite() && n.vehicle_position_drift_lag_s >= 0.0) {
            return Err("noise: vehicle_position_drift_lag_s must be finite and >= 0".into());
        }
        if n.vehicle_velocity_drift_mps > 0.0
            && !(n.vehicle_velocity_drift_time_s.is_finite()
                && n.vehicle_velocity_drift_time_s > 0.0)
        {
            return Err("noise: a drift needs a positive vehicle_velocity_drift_time_s".into());
        }
        self.gps.validate()?;
        self.imu.validate()?;
        for (name, link) in [("gcs", &self.gcs), ("offboard", &self.offboard)] {
            link.inbound
                .validate()
                .map_err(|e| format!("{name}.inbound: {e}"))?;
            link.outbound
                .validate()
                .map_err(|e| format!("{name}.outbound: {e}"))?;
        }
        if u16::from(self.system_id) + self.instance > 255 || self.system_id == 0 {
            return Err("system_id + instance must be in 1..255".into());
        }
        Ok(())
    }

    /// This config on loopback only, on free ports, sending to no one until someone talks to it, with
    /// no log: for tests, benchmarks and the demo, which run their peers in the same process.
    pub fn on_loopback(mut self) -> Self {
        let any = "127.0.0.1:0".parse().expect("address");
        self.gcs.bind = any;
        self.gcs.remote = None;
        self.offboard.bind = any;
        self.offboard.remote = None;
        self.log_dir = None;
        self
    }

    /// The vehicle's state from `source`: outdoors, the bundled SITL's estimate gets
    /// [`SensorNoise::OUTDOOR_GPS`] (the load's noise terms stay as they are: they belong to the
    /// load's sensor), and a firmware backend gives its EKF `gps` and `imu`.
    pub fn set_vehicle_state(&mut self, source: VehicleState) {
        self.vehicle_state = source;
        if source == VehicleState::OutdoorGps {
            self.noise = SensorNoise {
                load_position_m: self.noise.load_position_m,
                load_velocity_mps: self.noise.load_velocity_mps,
                ..SensorNoise::OUTDOOR_GPS
            };
        }
    }

    /// The system id of this instance.
    pub fn system_id(&self) -> u8 {
        (u16::from(self.system_id) + self.instance) as u8
    }

    /// A link's bind and remote addresses with the instance offset applied.
    pub fn addresses(&self, link: &LinkConfig) -> (SocketAddr, Option<SocketAddr>) {
        let offset = |mut a: SocketAddr| {
            if a.port() != 0 {
                a.set_port(a.port() + self.instance);
            }
            a
        };
        (
            offset(link.bind),
            link.remote
                .map(|r| if link.offset_remote { offset(r) } else { r }),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_config_parses() {
        let c = SitlConfig::parse(BUILT_IN, "built-in").unwrap();
        assert_eq!(c.system_id(), 1);
        assert_eq!(c.offboard.remote.unwrap().port(), 14540);
    }

    #[test]
    fn instance_offsets_ports_and_system_id_as_px4() {
        let mut c = SitlConfig::parse(BUILT_IN, "built-in").unwrap();
        c.instance = 2;
        assert_eq!(c.system_id(), 3);
        let (bind, remote) = c.addresses(&c.offboard);
        assert_eq!((bind.port(), remote.unwrap().port()), (14582, 14542));
        let (bind, remote) = c.addresses(&c.gcs);
        assert_eq!((bind.port(), remote.unwrap().port()), (18572, 14550));
    }

    #[test]
    fn bad_values_are_named() {
        let text = BUILT_IN.replace("speedup = 1.0", "speedup = -2.0");
        assert!(SitlConfig::parse(&text, "x")
            .unwrap_err()
            .to_string()
            .contains("speedup"));
        let text = BUILT_IN.replace("load_velocity_mps = 0.0", "load_velocity_mps = nan");
        assert!(SitlConfig::parse(&text, "x")
            .unwrap_err()
            .to_string()
            .contains("noise"));
        let text = BUILT_IN.replace("loss = 0.0", "loss = 1.5");
        assert!(SitlConfig::parse(&text, "x")
            .unwrap_err()
            .to_string()
            .contains("loss"));
    }
}
