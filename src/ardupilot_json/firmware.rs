//! The ArduCopter SITL firmware as a child process: found, started in a temporary folder with a
//! parameter file written for our plant, and stopped.
//!
//! The firmware exits when its parent dies, so the process that calls [`Firmware::start`] must live
//! for the whole run; it does not stop on SIGTERM while its physics is silent, so
//! [`FirmwareProcess::stop`] asks first (SIGTERM, with the physics still answering) and kills only
//! after a grace period.

use crate::lockstep::{FirmwareProcess, Spawned};
use crate::sitl_server::config::Home;
use slungload_sitl::QuadParams;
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

/// J_y / J_x of the paper's airframe (config/paper.toml).
const PITCH_OVER_ROLL_INERTIA: f64 = 0.0636 / 0.025;

/// The parameters the firmware needs to fly our plant with the bridge, as a parameter file.
///
/// - FRAME_CLASS 1, FRAME_TYPE 1: the quad-X of [`slungload_sitl::quad`].
/// - GUID_OPTIONS 8 (SET_ATTITUDE_TARGET thrust is thrust) and ATC_ANGLE_BOOST 0 (the bridge's thrust
///   is not divided by cos(tilt)).
/// - MOT_THST_EXPO, MOT_SPIN_MIN, MOT_SPIN_MAX, MOT_PWM_MIN, MOT_PWM_MAX from the rotor model, so that
///   the firmware's thrust linearization inverts the rotors' curve exactly.
/// - MOT_BAT_VOLT_MAX 0: no battery-voltage compensation (the simulated battery sags, the rotors here
///   do not).
/// - SERIAL1 and SERIAL2 speak MAVLink 2 (TCP 5762 and 5763), a GCS or a companion's link.
pub fn parameters(quad: &QuadParams) -> String {
    let lines = [
        ("FRAME_CLASS", 1.0),
        ("FRAME_TYPE", 1.0),
        ("GUID_OPTIONS", 8.0),
        ("ATC_ANGLE_BOOST", 0.0),
        ("MOT_THST_EXPO", quad.thrust_expo),
        ("MOT_SPIN_MIN", quad.spin_min),
        ("MOT_SPIN_MAX", quad.spin_max),
        ("MOT_PWM_MIN", quad.pwm_min_us),
        ("MOT_PWM_MAX", quad.pwm_max_us),
        ("MOT_BAT_VOLT_MAX", 0.0),
        // The paper's airframe pitches 2.5 times harder than it rolls (J_y / J_x = 0.0636 / 0.025):
        // ArduCopter's default rate gains (P = I = 0.135, D = 0.0036, per unit of motor output)
        // scaled by that ratio give pitch the bandwidth roll has, as a tune of this airframe would.
        ("ATC_RAT_PIT_P", 0.135 * PITCH_OVER_ROLL_INERTIA),
        ("ATC_RAT_PIT_I", 0.135 * PITCH_OVER_ROLL_INERTIA),
        ("ATC_RAT_PIT_D", 0.0036 * PITCH_OVER_ROLL_INERTIA),
        ("SERIAL1_PROTOCOL", 2.0),
        ("SERIAL2_PROTOCOL", 2.0),
    ];
    let mut text = String::from("# written by slungload for its plant (JSON physics)\n");
    for (name, value) in lines {
        text.push_str(&format!("{name} {value}\n"));
    }
    text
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

    #[test]
    fn parameter_file_sets_what_the_bridge_and_the_rotors_need() {
        let text = parameters(&QuadParams::default());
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
    }

    #[test]
    fn a_missing_firmware_says_how_to_get_one() {
        let e = resolve(Some(Path::new("/nonexistent/arducopter"))).unwrap_err();
        assert!(e.to_string().contains("docs/ardupilot.md"), "{e}");
    }
}
