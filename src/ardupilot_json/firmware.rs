//! The ArduCopter SITL firmware as a child process: found, started in a temporary folder with a
//! parameter file written for our plant, and stopped.
//!
//! The firmware exits when its parent dies, so the process that calls [`Firmware::start`] must live
//! for the whole run; it does not stop on SIGTERM while its physics is silent, so
//! [`FirmwareProcess::stop`] asks first (SIGTERM, with the physics still answering) and kills only
//! after a grace period.

use crate::lockstep::Airframe;
use crate::lockstep::{FirmwareProcess, Spawned};
use crate::sitl_server::config::{GpsReceiver, Home, SitlConfig, VehicleState};
use std::path::{Path, PathBuf};
use std::process::Command;
use thiserror::Error;

/// Where the firmware is looked for when no path is given, relative to the working directory and to
/// this repository: `../shared/ardupilot/arducopter` (see docs/ardupilot.md, "Building the firmware").
pub const DEFAULT_FIRMWARE: &str = "../shared/ardupilot/arducopter";

/// Why the firmware could not run.
#[derive(Debug, Error)]
pub enum FirmwareError {
    /// No firmware at the path.
    #[error("no ArduCopter SITL firmware at {0} (build it as docs/ardupilot.md, \"Building the firmware\", says, or give --firmware PATH)")]
    NotFound(String),
    /// It did not start.
    #[error("cannot start {path}: {source}")]
    Spawn {
        /// The executable.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The temporary folder or parameter file.
    #[error("firmware folder {path}: {source}")]
    Folder {
        /// The folder.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// The firmware path: `given`, else [`DEFAULT_FIRMWARE`] if it exists relative to the working
/// directory or to this repository.
pub fn resolve(given: Option<&Path>) -> Result<PathBuf, FirmwareError> {
    if let Some(p) = given {
        return if p.is_file() {
            Ok(p.to_path_buf())
        } else {
            Err(FirmwareError::NotFound(p.display().to_string()))
        };
    }
    let candidates = [
        PathBuf::from(DEFAULT_FIRMWARE),
        Path::new(env!("CARGO_MANIFEST_DIR")).join(DEFAULT_FIRMWARE),
    ];
    candidates
        .iter()
        .find(|p| p.is_file())
        .cloned()
        .ok_or_else(|| FirmwareError::NotFound(DEFAULT_FIRMWARE.into()))
}

/// The parameters the firmware needs to fly `airframe` with the bridge, with the sensors of
/// `sitl`'s vehicle state, as a parameter file.
///
/// - FRAME_CLASS 1, FRAME_TYPE 1: the quad-X of [`slungload_sitl::quad`].
/// - GUID_OPTIONS 8 (SET_ATTITUDE_TARGET thrust is thrust) and ATC_ANGLE_BOOST 0 (the bridge's thrust
///   is not divided by cos(tilt)).
/// - MOT_THST_EXPO, MOT_SPIN_MIN, MOT_SPIN_MAX, MOT_PWM_MIN, MOT_PWM_MAX from the rotor model, so that
///   the firmware's thrust linearization inverts the rotors' curve exactly; MOT_THST_HOVER what
///   vehicle and load need of the airframe's thrust (ArduCopter learns it from there).
/// - MOT_BAT_VOLT_MAX 0: no battery-voltage compensation (the simulated battery sags, the rotors here
///   do not).
/// - The rate loop: ArduCopter's default gains (P = I = 0.135, D = 0.0036, per unit of motor
///   output) fly the paper's airframe on roll; every axis of every airframe gets them scaled by its
///   inertia over its torque at full output ([`Airframe::rate_gain_scale`]), so that each has the
///   bandwidth the paper's roll has, as a tune of the airframe would (the paper's pitch by J_y / J_x:
///   it pitches 2.5 times heavier than it rolls). Yaw keeps its defaults on the paper's airframe.
/// - SERIAL1 and SERIAL2 speak MAVLink 2 (TCP 5762 and 5763), a GCS or a companion's link.
/// - Outdoors ([`VehicleState::OutdoorGps`]): [`gps_parameters`].
pub fn parameters(airframe: &Airframe, sitl: &SitlConfig) -> String {
    let quad = &airframe.quad;
    let [roll, pitch, yaw] = airframe.rate_gain_scale();
    let mut lines = vec![
        ("FRAME_CLASS", 1.0),
        ("FRAME_TYPE", 1.0),
        ("GUID_OPTIONS", 8.0),
        ("ATC_ANGLE_BOOST", 0.0),
        ("MOT_THST_EXPO", quad.thrust_expo),
        ("MOT_SPIN_MIN", quad.spin_min),
        ("MOT_SPIN_MAX", quad.spin_max),
        ("MOT_PWM_MIN", quad.pwm_min_us),
        ("MOT_PWM_MAX", quad.pwm_max_us),
        // ArduCopter's own bounds on the hover throttle.
        (
            "MOT_THST_HOVER",
            airframe.hover_thrust().clamp(0.125, 0.6875),
        ),
        ("MOT_BAT_VOLT_MAX", 0.0),
        ("ATC_RAT_RLL_P", 0.135 * roll),
        ("ATC_RAT_RLL_I", 0.135 * roll),
        ("ATC_RAT_RLL_D", 0.0036 * roll),
        ("ATC_RAT_PIT_P", 0.135 * pitch),
        ("ATC_RAT_PIT_I", 0.135 * pitch),
        ("ATC_RAT_PIT_D", 0.0036 * pitch),
        // Yaw's defaults (P 0.18, I 0.018) fly the paper's airframe; scaled like the others but
        // for its own inertia, over roll's: yaw is not the light axis its defaults were set on.
        ("ATC_RAT_YAW_P", 0.18 * yaw / PAPER_YAW_OVER_ROLL),
        ("ATC_RAT_YAW_I", 0.018 * yaw / PAPER_YAW_OVER_ROLL),
        ("SERIAL1_PROTOCOL", 2.0),
        ("SERIAL2_PROTOCOL", 2.0),
    ];
    if sitl.vehicle_state == VehicleState::OutdoorGps {
        lines.extend(gps_parameters(&sitl.gps));
    }
    let mut text = String::from("# written by slungload for its plant (JSON physics)\n");
    for (name, value) in lines {
        text.push_str(&format!("{name} {}\n", round6(value)));
    }
    text
}

/// ArduCopter's own GPS simulation set to `receiver`, as near as its parameters go. Its errors are
/// not random processes but sines, so each is set to give the receiver's deviation:
/// - SIM_GPS1_HZ and SIM_GPS1_LAG_MS: the rate and the latency;
/// - SIM_GPS1_DRFTALT: the slow altitude error, a sine of 314 s and amplitude `sqrt(2) sigma`;
/// - SIM_GPS1_NOISE: the altitude's faster error, a sine of 12.6 s, for the white noise;
/// - SIM_GPS1_VERR: the velocity's noise, uniform in +-VERR on each axis at each fix, so
///   `sqrt(3) sigma`;
/// - SIM_GPS1_ACC: the accuracy it reports.
///
/// This build has no horizontal error of its own (no SIM_GPS1_HNSE): the physics adds the
/// receiver's horizontal error to the position it reports (`ardupilot_json`'s lockstep).
pub fn gps_parameters(receiver: &GpsReceiver) -> Vec<(&'static str, f64)> {
    vec![
        ("SIM_GPS1_HZ", receiver.rate_hz.round()),
        ("SIM_GPS1_LAG_MS", (receiver.latency_s * 1e3).round()),
        ("SIM_GPS1_DRFTALT", 2f64.sqrt() * receiver.drift_vertical_m),
        ("SIM_GPS1_NOISE", 2f64.sqrt() * receiver.white_vertical_m),
        ("SIM_GPS1_VERR_X", 3f64.sqrt() * receiver.velocity_mps),
        ("SIM_GPS1_VERR_Y", 3f64.sqrt() * receiver.velocity_mps),
        ("SIM_GPS1_VERR_Z", 3f64.sqrt() * receiver.velocity_mps),
        ("SIM_GPS1_ACC", receiver.reported_horizontal_m),
    ]
}

/// The paper's J_z / J_x: its yaw's scale, on which ArduCopter's default yaw gains stay as they are.
const PAPER_YAW_OVER_ROLL: f64 = 0.0809 / 0.025;

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// How to start the firmware.
#[derive(Debug, Clone)]
pub struct FirmwareOptions {
    /// The executable.
    pub path: PathBuf,
    /// Instance (`-I`): MAVLink on TCP 5760 + 10 i, JSON physics on UDP 9002 + 10 i.
    pub instance: u16,
    /// `--speedup`: the most sim seconds per wall second; lockstep makes it as fast as both sides go.
    pub speedup: f64,
    /// Home.
    pub home: Home,
    /// The parameter file's text (after the firmware's own `copter.parm`, if it sits beside it).
    pub parameters: String,
    /// Where its console output goes (none: a file in its temporary folder).
    pub log: Option<PathBuf>,
}

/// The running firmware.
pub type Firmware = FirmwareProcess;

impl FirmwareProcess {
    /// Starts ArduCopter in a fresh temporary folder with `-w` (wipe saved parameters).
    pub fn start(options: &FirmwareOptions) -> Result<Self, FirmwareError> {
        let folder = FirmwareProcess::fresh_folder("arducopter")
            .map_err(|(path, source)| FirmwareError::Folder { path, source })?;
        let folder_error = |source| FirmwareError::Folder {
            path: folder.display().to_string(),
            source,
        };
        let ours = folder.join("slungload.parm");
        std::fs::write(&ours, &options.parameters).map_err(folder_error)?;
        let mut defaults = Vec::new();
        if let Some(own) = options.path.parent().map(|d| d.join("copter.parm")) {
            if own.is_file() {
                defaults.push(own.canonicalize().unwrap_or(own));
            }
        }
        defaults.push(ours);
        let defaults: Vec<String> = defaults.iter().map(|p| p.display().to_string()).collect();
        let h = options.home;
        let path = options
            .path
            .canonicalize()
            .unwrap_or_else(|_| options.path.clone());
        let mut command = Command::new(&path);
        command
            .args(["--model", "JSON:127.0.0.1", "-w"])
            .arg(format!("-I{}", options.instance))
            .arg("--speedup")
            .arg(format!("{}", options.speedup))
            .arg("--home")
            .arg(format!(
                "{},{},{},0",
                h.latitude_deg, h.longitude_deg, h.altitude_m
            ))
            .arg("--defaults")
            .arg(defaults.join(","));
        FirmwareProcess::spawn("ArduCopter SITL", command, folder, options.log.clone()).map_err(
            |(what, source)| match what {
                Spawned::Folder(path) => FirmwareError::Folder { path, source },
                Spawned::Executable => FirmwareError::Spawn {
                    path: path.display().to_string(),
                    source,
                },
            },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> Airframe {
        Airframe {
            quad: slungload_sitl::QuadParams::default(),
            hover_mass_kg: 3.0,
            inertia_kgm2: [0.025, 0.0636, 0.0809],
            gravity_mps2: 9.80665,
        }
    }

    #[test]
    fn parameter_file_sets_what_the_bridge_and_the_rotors_need() {
        let sitl = SitlConfig::load(None).unwrap();
        let text = parameters(&paper(), &sitl);
        for line in [
            "FRAME_CLASS 1\n",
            "FRAME_TYPE 1\n",
            "GUID_OPTIONS 8\n",
            "ATC_ANGLE_BOOST 0\n",
            "MOT_THST_EXPO 0.65\n",
            "MOT_SPIN_MIN 0.15\n",
            "MOT_PWM_MAX 2000\n",
        ] {
            assert!(text.contains(line), "{line:?} missing from\n{text}");
        }
        // Indoors the firmware's GPS is as it comes.
        assert!(!text.contains("SIM_GPS"), "{text}");
    }

    /// The airframe's figures reach the firmware: its hover thrust and its pitch inertia; outdoors,
    /// the receiver's figures in the firmware's GPS simulation.
    #[test]
    fn parameters_follow_the_airframe_and_the_receiver() {
        let mut sitl = SitlConfig::load(None).unwrap();
        let paper = parameters(&paper(), &sitl);
        assert!(paper.contains("MOT_THST_HOVER 0.49033"), "{paper}");
        assert!(paper.contains("ATC_RAT_PIT_P 0.3434"), "{paper}");
        let long_cable = Airframe {
            quad: slungload_sitl::QuadParams::for_airframe(32.0, 0.02),
            hover_mass_kg: 2.0,
            inertia_kgm2: [0.029125, 0.029125, 0.055225],
            gravity_mps2: 9.80665,
        };
        let text = parameters(&long_cable, &sitl);
        assert!(text.contains("MOT_THST_HOVER 0.612916\n"), "{text}");
        // Its lighter rotors (8 N on 0.25 m against 15 N) and Iris-like inertia: roll and pitch
        // gains 0.029125 / 0.025 x 3.75 / 2.0 = 2.18 times the defaults.
        assert!(text.contains("ATC_RAT_PIT_P 0.294891\n"), "{text}");
        assert!(text.contains("ATC_RAT_RLL_P 0.294891\n"), "{text}");
        sitl.set_vehicle_state(VehicleState::OutdoorGps);
        let outdoor = parameters(&long_cable, &sitl);
        for line in [
            "SIM_GPS1_HZ 5\n",
            "SIM_GPS1_LAG_MS 110\n",
            "SIM_GPS1_VERR_X 0.121244\n",
        ] {
            assert!(outdoor.contains(line), "{line:?} missing from\n{outdoor}");
        }
    }

    #[test]
    fn a_missing_firmware_says_how_to_get_one() {
        let e = resolve(Some(Path::new("/nonexistent/arducopter"))).unwrap_err();
        assert!(e.to_string().contains("docs/ardupilot.md"), "{e}");
    }
}
