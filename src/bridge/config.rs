//! `config/px4.toml`, `config/ardupilot.toml`: the bridge's links, identity, failsafes and thrust
//! model, and the airframe it flies (`[vehicle]`, `[load]`, `[controller]`, as in [`crate::airframe`]).
//!
//! Its length past 600 lines is its unit tests': each bad value named by its field and line.

use crate::airframe::{self, LoadModel, VehicleModel};
use crate::config_file::{ConfigError, ConfigFile};
use serde::{Deserialize, Serialize};
use slungload_core::cable_filter::CableFilterConfig;
use slungload_core::prediction::PredictionConfig;
use slungload_core::thrust::ThrustCurve;
use slungload_core::trajectory::HoverThenCircle;
use slungload_core::ControllerConfig;
use std::path::{Path, PathBuf};

/// When the bridge requests OFFBOARD/GUIDED itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Engage {
    /// The operator switches the autopilot to OFFBOARD or GUIDED (default).
    Manual,
    /// The bridge requests it once, when the vehicle is armed, airborne and the state is healthy.
    Auto,
}

/// What the load follows once engaged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ReferenceKind {
    /// Hold the load where it was at engagement, and go to the targets of
    /// SET_POSITION_TARGET_LOCAL_NED addressed to the bridge.
    Hold,
    /// The reference of the sim scenario `scenario` (the paper's hover-then-circle), about the
    /// load's position at engagement. Position targets are refused: they would fight it.
    Scenario,
    /// The waypoints of `trajectory_file`, then targets as in `hold` (a target ends the file's
    /// waypoints).
    File,
}

/// How the load's reference moves to a target (a SET_POSITION_TARGET_LOCAL_NED, a waypoint).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Targets {
    /// Largest speed of the reference, m/s.
    pub max_speed_mps: f64,
    /// Largest acceleration of the reference, m/s^2.
    pub max_acceleration_mps2: f64,
    /// A target farther than this from the load is refused, m.
    pub max_distance_m: f64,
}

impl Default for Targets {
    fn default() -> Self {
        Self {
            max_speed_mps: 1.0,
            max_acceleration_mps2: 1.0,
            max_distance_m: 10.0,
        }
    }
}

/// A hover-thrust calibration: the normalized thrust that held a known mass in hover (PX4's
/// MPC_THR_HOVER, ArduPilot's MOT_THST_HOVER, after hover learning). It sets the thrust curve's
/// `max_thrust_n`, which is then not needed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoverCalibration {
    /// Normalized thrust in hover, 0..1.
    pub hover_thrust: f64,
    /// What hovered: vehicle and load, kg.
    pub mass_kg: f64,
}

/// One row of a trajectory file: `t,x,y,z`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
pub struct Waypoint {
    /// When the load sets off for it, s since engagement.
    pub t: f64,
    /// North of the load's position at engagement, m.
    pub x: f64,
    /// East of it, m.
    pub y: f64,
    /// Down from it, m.
    pub z: f64,
}

/// Reads a trajectory file: CSV with the header `t,x,y,z`, times increasing, every value finite.
pub fn read_trajectory(path: &Path) -> Result<Vec<Waypoint>, String> {
    let mut reader =
        csv::Reader::from_path(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let mut waypoints: Vec<Waypoint> = Vec::new();
    for (i, row) in reader.deserialize::<Waypoint>().enumerate() {
        let w = row.map_err(|e| format!("{}: row {}: {e}", path.display(), i + 1))?;
        if ![w.t, w.x, w.y, w.z].iter().all(|v| v.is_finite()) {
            return Err(format!("{}: row {}: not finite", path.display(), i + 1));
        }
        if waypoints.last().is_some_and(|last| w.t <= last.t) || w.t < 0.0 {
            return Err(format!(
                "{}: row {}: times must be non-negative and increasing",
                path.display(),
                i + 1
            ));
        }
        waypoints.push(w);
    }
    if waypoints.is_empty() {
        return Err(format!("{}: no waypoints", path.display()));
    }
    Ok(waypoints)
}

/// Whose clock stamps the load tracker's ODOMETRY.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LoadClock {
    /// The autopilot's (the tracker runs on the vehicle, or relays through it) (default).
    #[default]
    Autopilot,
    /// Its own (a motion-capture computer): the bridge synchronizes with it by TIMESYNC, and maps
    /// its stamps onto the autopilot's clock; samples are refused until both clocks are measured.
    Own,
}

/// How the autopilot's clock moves against the bridge's wall clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AutopilotClock {
    /// With the wall clock, at the rate its stamps show (1 on a vehicle, the speedup of a paced
    /// SITL): between samples, autopilot time is extrapolated by the wall clock (default).
    #[default]
    Wall,
    /// Only when a lockstep simulation steps it, and the simulation waits for the bridge's answers
    /// (PX4 HIL or ArduPilot JSON on our plant): autopilot time is the newest stamp heard. Wall time
    /// the bridge spends preempted is no autopilot time, as ROS's `use_sim_time` has it.
    Lockstep,
}

/// The failsafe thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Failsafe {
    /// Vehicle state older than this is stale, s.
    pub vehicle_stale_s: f64,
    /// Load state older than this is stale, s.
    pub load_stale_s: f64,
    /// How long the vehicle hold lasts before the bridge stops streaming, s.
    pub hold_s: f64,
    /// Below this estimated tension the cable counts as slack, N.
    pub slack_tension_n: f64,
    /// ... for this long, s.
    pub slack_s: f64,
    /// A force estimate larger than this freezes the admittance filter, N.
    pub max_force_estimate_n: f64,
    /// `| |p_L - p_V| - l |` beyond this is an implausible load state, m.
    pub cable_length_tolerance_m: f64,
    /// The cable further than this from straight down holds the vehicle, deg. The transferred
    /// controller flies the cable as a multirotor flies its thrust axis, and no multirotor is
    /// flown with its thrust axis near the horizontal: a load shoved up beside or over the vehicle
    /// would have it pull the vehicle down after the load (measured on PX4: 4 m of height lost).
    #[serde(default = "default_max_cable_angle_deg")]
    pub max_cable_angle_deg: f64,
}

/// `config/px4.toml`'s failsafe thresholds, as a constant: what the engagement table in
/// docs/safety.md is walked with, and what the bridge's unit tests hold to (a test checks that it is
/// the shipped file's).
pub(crate) const PX4_FAILSAFE: Failsafe = Failsafe {
    vehicle_stale_s: 0.1,
    load_stale_s: 0.2,
    hold_s: 2.0,
    slack_tension_n: 2.0,
    slack_s: 0.3,
    max_force_estimate_n: 10.0,
    cable_length_tolerance_m: 0.3,
    max_cable_angle_deg: 60.0,
};

fn default_max_cable_angle_deg() -> f64 {
    60.0
}

/// MAVLink 2 signing (https://mavlink.io/en/guide/message_signing.html): the bridge signs what it
/// sends, checks the signatures of what it receives, and refuses unsigned PARAM_SET and COMMAND_LONG /
/// COMMAND_INT addressed to it. Telemetry may come unsigned (an autopilot without a key still flies).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Signing {
    /// The 32-byte secret key as 64 hex digits; or else:
    #[serde(default)]
    pub key_hex: Option<String>,
    /// A passphrase whose SHA-256 is the key, as MAVProxy's `signing setup` and QGroundControl make it.
    #[serde(default)]
    pub passphrase: Option<String>,
    /// The link id this bridge signs with (0..255).
    #[serde(default)]
    pub link_id: u8,
}

impl Signing {
    /// The secret key.
    pub fn key(&self) -> Result<[u8; 32], String> {
        match (&self.key_hex, &self.passphrase) {
            (Some(hex), None) => {
                let hex = hex.trim();
                if hex.len() != 64 || !hex.is_ascii() {
                    return Err("signing.key_hex must be 64 hex digits (32 bytes)".into());
                }
                let mut key = [0u8; 32];
                for (i, byte) in key.iter_mut().enumerate() {
                    *byte = u8::from_str_radix(&hex[2 * i..2 * i + 2], 16)
                        .map_err(|_| "signing.key_hex must be 64 hex digits (32 bytes)")?;
                }
                Ok(key)
            }
            (None, Some(phrase)) if !phrase.is_empty() => {
                use sha2::Digest;
                Ok(sha2::Sha256::digest(phrase.as_bytes()).into())
            }
            _ => Err("signing needs exactly one of key_hex and passphrase".into()),
        }
    }

    /// The crate's signing setup for one link: sign outgoing, accept unsigned frames (the engine
    /// decides which of those it refuses), drop frames whose signature fails.
    pub fn link_config(&self) -> Result<mavlink::SigningConfig, String> {
        Ok(mavlink::SigningConfig::new(
            self.key()?,
            self.link_id,
            true,
            true,
        ))
    }
}

/// The bridge's config.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BridgeConfig {
    /// The autopilot link, in the `mavlink` crate's URL forms (`udpin:`, `udpout:`, `tcpout:`, `serial:`).
    pub link: String,
    /// A second link for the load tracker, if it does not share the autopilot's.
    pub load_link: Option<String>,
    /// The autopilot's system id.
    pub autopilot_system: u8,
    /// The autopilot's component id.
    pub autopilot_component: u8,
    /// The load tracker's component id (same system).
    pub load_tracker_component: u8,
    /// Whose clock stamps the load tracker's samples.
    #[serde(default)]
    pub load_clock: LoadClock,
    /// How the autopilot's clock moves against the wall clock.
    #[serde(default)]
    pub autopilot_clock: AutopilotClock,
    /// This bridge's component id (MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// The vehicle, as the controller models it.
    pub vehicle: VehicleModel,
    /// The load and its cable.
    pub load: LoadModel,
    /// The control core: gains, estimator, admittance, limits, load identification (its masses and
    /// length those of `vehicle` and `load`).
    pub controller: ControllerConfig,
    /// What the load follows once engaged.
    pub reference: ReferenceKind,
    /// The sim scenario whose reference `reference = "scenario"` flies (a name under `config/` or
    /// a path); nothing else is taken from it.
    #[serde(default)]
    pub scenario: Option<String>,
    /// That scenario's reference, read when the config was parsed.
    #[serde(skip)]
    pub scenario_reference: Option<HoverThenCircle>,
    /// The waypoints for `reference = "file"` (CSV `t,x,y,z`: s since engagement; m NED from the
    /// load's position then).
    #[serde(default)]
    pub trajectory_file: Option<PathBuf>,
    /// How the reference moves to targets and waypoints.
    #[serde(default)]
    pub targets: Targets,
    /// The waypoints read from `trajectory_file` when the config was parsed.
    #[serde(skip)]
    pub waypoints: Vec<Waypoint>,
    /// Manual or automatic engagement.
    pub engage: Engage,
    /// The airframe's thrust curve, to send thrust normalized.
    pub thrust_curve: ThrustCurve,
    /// A hover calibration that sets `thrust_curve.max_thrust_n` (none: the curve as given).
    #[serde(default)]
    pub hover_calibration: Option<HoverCalibration>,
    /// The control loop's rate, Hz, 50..250 (none: a step on every fresh load sample).
    #[serde(default)]
    pub control_rate_hz: Option<f64>,
    /// Keep the bridge's thread awake, polling its sockets, instead of sleeping until a datagram
    /// comes. It spends a whole core, and saves the wake-up of a sleeping thread on every state:
    /// for a companion computer with a core to spare (docs/install.md, "A core for the control loop"). Off by default.
    #[serde(default)]
    pub busy_poll: bool,
    /// The CPU (numbered from 0, as `taskset` and systemd's `CPUAffinity` number them) that the
    /// control loop's thread is pinned to; the log writer is kept off it. With `busy_poll`, that
    /// core is the bridge's alone (docs/install.md, "A core for the control loop"). None: the scheduler chooses.
    #[serde(default)]
    pub control_cpu: Option<usize>,
    /// Rate requested of the autopilot's ODOMETRY, Hz.
    pub vehicle_odometry_hz: f64,
    /// Rate requested of the autopilot's HEARTBEAT, Hz (fast, to see a pilot's mode switch within a
    /// control period; 1 Hz if the autopilot refuses).
    pub heartbeat_hz: f64,
    /// Failsafe thresholds.
    pub failsafe: Failsafe,
    /// Where setpoints.csv, state.csv, events.csv and flight.mcap go (none: no logs).
    pub log_dir: Option<PathBuf>,
    /// Whether `log_dir` also gets `flight.mcap` (default true; a sweep of many flights keeps
    /// only their CSVs).
    #[serde(default = "record_flight_mcap")]
    pub flight_mcap: bool,
    /// The live view: a Foxglove WebSocket server (absent: none).
    #[serde(default)]
    pub live: Option<crate::view::LiveConfig>,
    /// Where values tuned over MAVLink are written back, and read from at start (none: not kept).
    /// The file belongs to this config: a relative path is taken from `state_dir` if set, else
    /// from the config file's directory, never from the working directory. A config read from no
    /// file (the built-in ones) keeps none unless the path is absolute.
    #[serde(default)]
    pub tuning_file: Option<PathBuf>,
    /// The directory of what the bridge keeps between runs (the tuning file): for example
    /// `/var/lib/slungload` under a service whose config directory is read-only. Relative: from
    /// the config file's directory.
    #[serde(default)]
    pub state_dir: Option<PathBuf>,
    /// MAVLink 2 signing (none: no key, nothing signed, unsigned commands taken).
    #[serde(default)]
    pub signing: Option<Signing>,
    /// Forward prediction over the loop's delay, and the gain schedule on it (absent: the defaults
    /// of [`PredictionConfig`], prediction on).
    #[serde(default)]
    pub prediction: PredictionConfig,
    /// The load's samples filtered on the two-body model (absent: the defaults of
    /// [`CableFilterConfig`], on).
    #[serde(default)]
    pub cable_filter: CableFilterConfig,
}

fn record_flight_mcap() -> bool {
    true
}

/// A config that cannot be used: the file, the line and the field, and what is allowed.
pub type BridgeConfigError = ConfigError;

/// A bridge config shipped under `config/` and built into the binary.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shipped {
    /// `config/px4.toml`: PX4, the paper's airframe.
    Px4,
    /// `config/px4_outdoor.toml`: the same outdoors, the vehicle's state from EKF2 on GPS (the
    /// force estimator at the gain EKF2's state needs).
    Px4Outdoor,
    /// `config/ardupilot.toml`: ArduPilot Copter, the paper's airframe.
    Ardupilot,
}

impl Shipped {
    /// Its file's name under `config/`.
    pub fn file_name(self) -> &'static str {
        match self {
            Shipped::Px4 => "px4.toml",
            Shipped::Px4Outdoor => "px4_outdoor.toml",
            Shipped::Ardupilot => "ardupilot.toml",
        }
    }
}

const PX4: &str = include_str!("../../config/px4.toml");
const PX4_OUTDOOR: &str = include_str!("../../config/px4_outdoor.toml");
const ARDUPILOT: &str = include_str!("../../config/ardupilot.toml");

impl BridgeConfig {
    /// Reads and validates `path` (`None`: `config/px4.toml`, else the built-in copy of it).
    pub fn load(path: Option<&Path>) -> Result<Self, BridgeConfigError> {
        Self::load_with_state_dir(path, None)
    }

    /// As [`Self::load`], with `state_dir` instead of the config's own (a service's
    /// `/var/lib/slungload`, its config directory being read-only).
    pub fn load_with_state_dir(
        path: Option<&Path>,
        state_dir: Option<&Path>,
    ) -> Result<Self, BridgeConfigError> {
        let default = Path::new("config/px4.toml");
        let (text, origin) = match path {
            Some(p) => (
                std::fs::read_to_string(p).map_err(|e| ConfigError {
                    file: p.display().to_string(),
                    line: None,
                    field: None,
                    problem: e.to_string(),
                })?,
                p.display().to_string(),
            ),
            None => match std::fs::read_to_string(default) {
                Ok(text) => {
                    return Self::parse_in(
                        &text,
                        &default.display().to_string(),
                        Some(default),
                        state_dir,
                    )
                }
                Err(_) => return Ok(Self::built_in(false)),
            },
        };
        Self::parse_in(&text, &origin, path, state_dir)
    }

    /// Where a state file named `name` in the config read from `config_path` lives: absolute as
    /// named, else in `state_dir`, else beside the config (`None` with no config file to be beside).
    fn state_file(&self, name: Option<&Path>, config_path: Option<&Path>) -> Option<PathBuf> {
        let name = name?;
        let config_dir = config_path.map(|p| {
            let p = std::fs::canonicalize(p).unwrap_or_else(|_| p.to_path_buf());
            p.parent().map(Path::to_path_buf).unwrap_or_default()
        });
        let dir = match (&self.state_dir, config_dir) {
            (Some(state), Some(config)) => Some(config.join(state)),
            (Some(state), None) if state.is_absolute() => Some(state.clone()),
            (None, config) => config,
            (Some(_), None) => None,
        };
        if name.is_absolute() {
            Some(name.to_path_buf())
        } else {
            dir.map(|d| d.join(name))
        }
    }

    /// The config built into the binary for `config/px4.toml` or `config/ardupilot.toml`.
    pub fn built_in(ardupilot: bool) -> Self {
        Self::shipped(if ardupilot {
            Shipped::Ardupilot
        } else {
            Shipped::Px4
        })
    }

    /// The shipped config `which`, as built into the binary.
    pub fn shipped(which: Shipped) -> Self {
        let text = match which {
            Shipped::Px4 => PX4,
            Shipped::Px4Outdoor => PX4_OUTDOOR,
            Shipped::Ardupilot => ARDUPILOT,
        };
        Self::parse(text, &format!("built-in {}", which.file_name()))
            .expect("the built-in configs are valid")
    }

    /// Parses and validates a config read from no file: a relative `tuning_file` is dropped,
    /// there being no config directory to keep it in.
    pub fn parse(text: &str, origin: &str) -> Result<Self, BridgeConfigError> {
        Self::parse_in(text, origin, None, None)
    }

    /// Parses and validates the config read from `path`, whose directory holds its state unless
    /// `state_dir` or the config's own says otherwise.
    fn parse_in(
        text: &str,
        origin: &str,
        path: Option<&Path>,
        state_dir: Option<&Path>,
    ) -> Result<Self, BridgeConfigError> {
        let file = ConfigFile::new(text, origin);
        let mut c: BridgeConfig = file.parse()?;
        if let Some(dir) = state_dir {
            c.state_dir = Some(dir.to_path_buf());
        }
        c.tuning_file = c.state_file(c.tuning_file.as_deref(), path);
        c.controller = airframe::controller_config(&file, &c.vehicle, &c.load, c.controller)?;
        if let Some(h) = c.hover_calibration {
            c.thrust_curve = ThrustCurve::from_hover(
                h.hover_thrust,
                h.mass_kg * slungload_core::model::STANDARD_GRAVITY,
                c.thrust_curve.model_factor,
            )
            .map_err(|e| file.invalid("hover_calibration", e.to_string()))?;
        }
        c.thrust_curve
            .validate()
            .map_err(|e| file.invalid("thrust_curve", e.to_string()))?;
        let positive = |field: &str, x: f64, what: &str| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(file.invalid(field, format!("must be a positive {what}, got {x}")))
            }
        };
        let f = &c.failsafe;
        for (field, x, what) in [
            (
                "failsafe.vehicle_stale_s",
                f.vehicle_stale_s,
                "number of seconds",
            ),
            ("failsafe.load_stale_s", f.load_stale_s, "number of seconds"),
            ("failsafe.hold_s", f.hold_s, "number of seconds"),
            ("failsafe.slack_s", f.slack_s, "number of seconds"),
            (
                "failsafe.max_force_estimate_n",
                f.max_force_estimate_n,
                "force in N",
            ),
            (
                "failsafe.cable_length_tolerance_m",
                f.cable_length_tolerance_m,
                "length in m",
            ),
            (
                "failsafe.max_cable_angle_deg",
                f.max_cable_angle_deg,
                "angle in degrees",
            ),
            (
                "targets.max_speed_mps",
                c.targets.max_speed_mps,
                "speed in m/s",
            ),
            (
                "targets.max_acceleration_mps2",
                c.targets.max_acceleration_mps2,
                "acceleration in m/s^2",
            ),
            (
                "targets.max_distance_m",
                c.targets.max_distance_m,
                "distance in m",
            ),
        ] {
            positive(field, x, what)?;
        }
        if f.max_cable_angle_deg >= 180.0 {
            return Err(file.invalid(
                "failsafe.max_cable_angle_deg",
                format!("must be below 180 degrees, got {}", f.max_cable_angle_deg),
            ));
        }
        if !(f.slack_tension_n >= 0.0 && f.slack_tension_n.is_finite()) {
            return Err(file.invalid(
                "failsafe.slack_tension_n",
                format!("must be a force of 0 N or more, got {}", f.slack_tension_n),
            ));
        }
        match (&c.reference, &c.trajectory_file) {
            (ReferenceKind::File, None) => {
                return Err(file.invalid(
                    "reference",
                    "reference = \"file\" needs trajectory_file, a CSV of t,x,y,z",
                ))
            }
            (ReferenceKind::File, Some(path)) => {
                c.waypoints =
                    read_trajectory(path).map_err(|e| file.invalid("trajectory_file", e))?
            }
            _ => {}
        }
        if c.reference == ReferenceKind::Scenario {
            let name = c.scenario.as_deref().ok_or_else(|| {
                file.invalid(
                    "reference",
                    "reference = \"scenario\" needs scenario, the sim scenario whose reference it flies",
                )
            })?;
            let scenario = crate::scenario::Scenario::load(name)
                .map_err(|e| file.invalid("scenario", e.to_string()))?;
            c.scenario_reference = Some(scenario.reference);
        }
        if let Some(rate) = c.control_rate_hz {
            if !(50.0..=250.0).contains(&rate) {
                return Err(file.invalid(
                    "control_rate_hz",
                    format!("must be within 50..250 Hz, got {rate}"),
                ));
            }
        }
        if let Some(cpu) = c.control_cpu {
            if !crate::bridge::host::may_run_on(cpu) {
                return Err(file.invalid(
                    "control_cpu",
                    format!("{cpu} is not one of the CPUs this process may run on"),
                ));
            }
        }
        if let Some(signing) = &c.signing {
            signing.key().map_err(|e| file.invalid("signing", e))?;
        }
        if let Some(field) = c.cable_filter.invalid_field() {
            return Err(file.invalid(
                &format!("cable_filter.{field}"),
                "must be a positive number",
            ));
        }
        if !c.prediction.is_valid() {
            return Err(file.invalid("prediction", "horizons and delays must be non-negative, the attitude time constant positive, delay_smoothing in (0, 1], the schedule's scale positive and min_ratio in (0, 1]"));
        }
        // The autopilot gets each rate as an interval in microseconds, a float: 1e-320 Hz would be
        // an infinite one (found by `slungload fuzz`).
        for (field, hz) in [
            ("vehicle_odometry_hz", c.vehicle_odometry_hz),
            ("heartbeat_hz", c.heartbeat_hz),
        ] {
            if !STREAM_HZ.contains(&hz) {
                return Err(file.invalid(
                    field,
                    format!(
                        "stream rates must be within {}..{} Hz, got {hz}",
                        STREAM_HZ.start(),
                        STREAM_HZ.end()
                    ),
                ));
            }
        }
        Ok(c)
    }

    /// Flies the reference of `scenario` (the demo's paper flight), about the load's position at
    /// engagement.
    pub fn fly_scenario_reference(&mut self, scenario: &crate::scenario::Scenario) {
        self.reference = ReferenceKind::Scenario;
        self.scenario = Some(scenario.name.clone());
        self.scenario_reference = Some(scenario.reference);
    }
}

/// The stream rates the bridge may request, Hz.
const STREAM_HZ: std::ops::RangeInclusive<f64> = 0.1..=1000.0;

#[cfg(test)]
mod tests {
    use super::*;

    /// The outdoor config is config/px4.toml but for the estimator's gain (and its own tuning
    /// file): what px4.toml says of every other field holds for it, and stays so.
    #[test]
    fn the_outdoor_config_is_px4_toml_but_for_the_estimator_gain() {
        let indoors = BridgeConfig::built_in(false);
        let mut outdoors = BridgeConfig::shipped(Shipped::Px4Outdoor);
        assert_eq!(outdoors.controller.estimator.gain_per_s, [5.0; 3]);
        assert_eq!(indoors.controller.estimator.gain_per_s, [10.0; 3]);
        outdoors.controller.estimator.gain_per_s = indoors.controller.estimator.gain_per_s;
        let as_toml = |c: &BridgeConfig| toml::Value::try_from(c).unwrap();
        assert_eq!(as_toml(&outdoors), as_toml(&indoors));
        BridgeConfig::load(Some(Path::new("config/px4_outdoor.toml"))).unwrap();
    }

    #[test]
    fn px4_failsafe_is_the_shipped_configs() {
        assert_eq!(BridgeConfig::built_in(false).failsafe, PX4_FAILSAFE);
    }

    /// The tuning file belongs to its config: beside it, or in the state directory it names, or
    /// where an absolute path says; never in the working directory.
    #[test]
    fn the_tuning_file_lives_with_its_config_not_in_the_working_directory() {
        let dir = tempfile::tempdir().unwrap();
        let shipped = std::fs::read_to_string("config/px4.toml").unwrap();
        let at = |text: &str| {
            let path = dir.path().join("px4.toml");
            std::fs::write(&path, text).unwrap();
            BridgeConfig::load(Some(&path)).unwrap().tuning_file
        };
        let home = std::fs::canonicalize(dir.path()).unwrap();
        assert_eq!(at(&shipped), Some(home.join("px4.tuning.toml")));
        let with_state =
            shipped.replacen("tuning_file =", "state_dir = \"state\"\ntuning_file =", 1);
        assert_eq!(at(&with_state), Some(home.join("state/px4.tuning.toml")));
        let absolute = shipped.replacen(
            "tuning_file = \"px4.tuning.toml\"",
            "tuning_file = \"/var/lib/slungload/px4.tuning.toml\"",
            1,
        );
        assert_eq!(
            at(&absolute),
            Some(PathBuf::from("/var/lib/slungload/px4.tuning.toml"))
        );
        // Read from no file, a relative path has nowhere to be.
        assert_eq!(BridgeConfig::built_in(false).tuning_file, None);
    }

    #[test]
    fn the_shipped_configs_and_trajectory_parse_and_bad_values_are_refused() {
        for path in ["config/px4.toml", "config/ardupilot.toml"] {
            BridgeConfig::load(Some(Path::new(path))).unwrap();
        }
        let square = read_trajectory(Path::new("config/trajectory_square.csv")).unwrap();
        assert_eq!(square.len(), 4);
        let text = std::fs::read_to_string("config/px4.toml").unwrap();
        let with = |line: &str| format!("{line}\n{text}");
        assert!(BridgeConfig::parse(&with("control_rate_hz = 100.0"), "test").is_ok());
        let error = |edited: String| {
            BridgeConfig::parse(&edited, "test")
                .unwrap_err()
                .to_string()
        };
        assert!(error(with("control_rate_hz = 400.0")).contains("control_rate_hz"));
        assert!(BridgeConfig::parse(&with("control_cpu = 0"), "test").is_ok());
        assert!(error(with("control_cpu = 4096")).contains("control_cpu"));
        let file = |line: &str| with(line).replace("reference = \"hold\"", "reference = \"file\"");
        assert!(error(file("")).contains("trajectory_file"));
        assert!(error(file("trajectory_file = \"config/nowhere.csv\"")).contains("nowhere"));
        assert!(BridgeConfig::parse(
            &file("trajectory_file = \"config/trajectory_square.csv\""),
            "test"
        )
        .is_ok());
        let dir = tempfile::tempdir().unwrap();
        let backwards = dir.path().join("back.csv");
        std::fs::write(&backwards, "t,x,y,z\n2,0,0,0\n1,1,0,0\n").unwrap();
        assert!(read_trajectory(&backwards)
            .unwrap_err()
            .contains("increasing"));
        let hover = format!("{text}\n[hover_calibration]\nhover_thrust = 0.5\nmass_kg = 3.0\n");
        let calibrated = BridgeConfig::parse(&hover, "test").unwrap().thrust_curve;
        assert!((calibrated.normalized(3.0 * 9.80665) - 0.5).abs() < 1e-9);
        let signed = |table: &str| format!("{text}\n[signing]\n{table}\n");
        assert!(error(signed("passphrase = \"\"")).contains("signing"));
        assert!(error(signed("key_hex = \"abc\"")).contains("64 hex"));
        assert!(BridgeConfig::parse(&signed("passphrase = \"x\""), "test").is_ok());
        // The live view: off unless set; its address checked.
        assert_eq!(BridgeConfig::parse(&text, "test").unwrap().live, None);
        let live = |table: &str| format!("{text}\n[live]\n{table}\n");
        let on = BridgeConfig::parse(&live(""), "test")
            .unwrap()
            .live
            .unwrap();
        assert_eq!(on.address.to_string(), "127.0.0.1:8765");
        let any = BridgeConfig::parse(&live("address = \"0.0.0.0:9000\""), "test").unwrap();
        assert_eq!(any.live.unwrap().address.port(), 9000);
        let e = error(live("address = \"localhost\""));
        assert!(e.contains("live") && e.contains("address"), "{e}");
    }

    #[test]
    fn prediction_is_on_by_default_and_its_bad_values_are_refused() {
        let px4 = BridgeConfig::built_in(false);
        assert_eq!(px4.prediction, PredictionConfig::default());
        assert!(px4.prediction.enabled);
        // An older config without the section (and those after it) gets the defaults.
        let without = &PX4[..PX4.find("\n[prediction]").unwrap()];
        let old = BridgeConfig::parse(without, "old").unwrap();
        assert_eq!(old.prediction, PredictionConfig::default());
        let bad = PX4.replace("actuation_delay_s = 0.005", "actuation_delay_s = -0.1");
        let e = BridgeConfig::parse(&bad, "bad").unwrap_err().to_string();
        assert!(e.contains("prediction"), "{e}");
    }

    #[test]
    fn the_cable_filter_is_on_by_default_and_a_bad_noise_is_named() {
        let px4 = BridgeConfig::built_in(false);
        assert_eq!(px4.cable_filter, CableFilterConfig::default());
        assert!(px4.cable_filter.enabled);
        let without = &PX4[..PX4.find("\n[cable_filter]").unwrap()];
        let old = BridgeConfig::parse(without, "old").unwrap();
        assert_eq!(old.cable_filter, CableFilterConfig::default());
        for field in ["position_noise_m = 0.0005", "velocity_noise_mps = 0.02"] {
            let (name, _) = field.split_once(" = ").unwrap();
            let bad = PX4.replace(field, &format!("{name} = 0.0"));
            let e = BridgeConfig::parse(&bad, "bad").unwrap_err().to_string();
            assert!(
                e.contains(&format!("cable_filter.{name}")) && e.contains("positive"),
                "{e}"
            );
        }
    }

    #[test]
    fn refuses_stream_rates_that_make_no_interval() {
        for (key, bad) in [("heartbeat_hz", "1e-320"), ("vehicle_odometry_hz", "1e9")] {
            let text = PX4.replace(&format!("{key} = 100.0"), &format!("{key} = {bad}"));
            assert_ne!(text, PX4);
            let e = BridgeConfig::parse(&text, "t").unwrap_err();
            assert!(e.to_string().contains("stream rates"), "{e}");
        }
        assert!(BridgeConfig::parse(PX4, "t").is_ok());
    }
}
