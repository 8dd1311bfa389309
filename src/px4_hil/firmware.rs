//! The PX4 SITL firmware as a child process: found, started in a fresh temporary folder as the
//! generic quadrotor of airframe 10016 (`none_iris`, whose simulator is `simulator_mavlink`, the
//! MAVLink HIL interface), with the parameters of our plant, and stopped.

use crate::lockstep::{Airframe, FirmwareProcess, Spawned};
use slungload_sitl::quad::QUAD_X;
use std::path::{Path, PathBuf};
use std::process::Command;
use thiserror::Error;

/// Where the firmware is looked for when no folder is given, relative to the working directory and
/// to this repository: `../shared/px4`, holding `bin/px4` and `etc/` (see docs/px4.md, "The real PX4
/// firmware on our plant (MAVLink HIL)").
pub const DEFAULT_FIRMWARE: &str = "../shared/px4";

/// Why the firmware could not run.
#[derive(Debug, Error)]
pub enum FirmwareError {
    /// No firmware in the folder.
    #[error("no PX4 SITL firmware at {0} (a folder with bin/px4 and etc/; docs/px4.md, \"The real PX4 firmware on our plant\", says where it comes from, or give --firmware DIR)")]
    NotFound(String),
    /// It did not start.
    #[error("cannot start {path}: {source}")]
    Spawn {
        /// The executable.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The temporary folder or the log.
    #[error("firmware folder {path}: {source}")]
    Folder {
        /// The folder.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// The firmware folder: `given`, else [`DEFAULT_FIRMWARE`] if it exists relative to the working
/// directory or to this repository. A folder holds `bin/px4` and `etc/`.
pub fn resolve(given: Option<&Path>) -> Result<PathBuf, FirmwareError> {
    let holds_px4 = |p: &Path| p.join("bin/px4").is_file() && p.join("etc").is_dir();
    if let Some(p) = given {
        return if holds_px4(p) {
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
        .find(|p| holds_px4(p))
        .cloned()
        .ok_or_else(|| FirmwareError::NotFound(DEFAULT_FIRMWARE.into()))
}

/// The airframe the firmware starts as: 10016 `none_iris`, the generic quadrotor on
/// `simulator_mavlink`. Its geometry is replaced by ours in [`parameters`].
pub const AIRFRAME: &str = "none_iris";

/// PX4's default rate gains (MC_*RATE_P, _I, _D) for roll, pitch and yaw.
const DEFAULT_RATE_GAINS: [[f64; 3]; 3] = [[0.15, 0.2, 0.003], [0.15, 0.2, 0.003], [0.2, 0.1, 0.0]];

/// MC_ROLL_P and MC_PITCH_P: the attitude loop's gain, 1/s (PX4's default is 6.5).
pub const ATTITUDE_P: f64 = 12.0;

/// The parameters the firmware needs to fly our plant, as (name, value), set through PX4's
/// `PX4_PARAM_<NAME>` environment after the airframe has loaded.
///
/// - **Geometry** (CA_ROTOR0..3): our quad-X in PX4's motor order, which is ArduPilot's too (1 front
///   right and 2 rear left counter-clockwise, 3 front left and 4 rear right clockwise; PWM_MAIN_FUNC
///   1-4 of the airframe map them to outputs 0-3). PX and PY are the arm's end, FRD. KM is our drag
///   torque per newton of thrust, positive for counter-clockwise rotors, as PX4's convention is.
/// - **Thrust curve**: THR_MDL_FAC 0. Our rotors make `T_max u` for an output `u` in 0..1, so the
///   thrust PX4 asks for is linear, and SET_ATTITUDE_TARGET's normalized thrust is `T / (4 T_max)`.
/// - **Hover**: MPC_THR_HOVER is what vehicle and load need, `(m_V + m_L) g / (4 T_max)`; PX4's hover
///   thrust estimator adapts it in flight.
/// - **Rate loop**: PX4's default gains fly the paper's airframe on roll, its light axis; every
///   axis of every airframe gets them scaled by its inertia over its torque at full output
///   ([`Airframe::rate_gain_scale`]): the paper's pitch by J_y / J_x (it pitches 2.5 times heavier
///   than it rolls, with the same arms), as the ArduPilot set does, and a lighter airframe on
///   weaker rotors by its inertia and thrust. Measured with a 5 deg attitude step in OFFBOARD
///   (docs/px4.md, "The airframe's attitude loop, measured"): with rate gains scaled down for roll's
///   lighter inertia the step overshot by 21 %, with these by 5-10 %.
/// - **Attitude loop**: MC_ROLL_P = MC_PITCH_P = 12. With PX4's 6.5 a 5 deg step reached 63 % in
///   0.26-0.28 s on this airframe, and the bridge's cable loop (6 rad/s, config/paper.toml's gains) went unstable
///   within seconds of OFFBOARD; 12 reaches it in 0.12 s, the lag ArduCopter's attitude loop shows on
///   the same airframe (120 ms).
/// - **Logging**: SDLOG_BACKEND 0 (no ULog) unless `log` (then PX4's default: a ULog in the
///   firmware's folder from boot until disarm).
pub fn parameters(airframe: &Airframe, log: bool) -> Vec<(String, f64)> {
    let q = &airframe.quad;
    let mut out: Vec<(String, f64)> = Vec::new();
    let mut set = |name: &str, value: f64| out.push((name.to_string(), value));
    set("CA_ROTOR_COUNT", 4.0);
    for (i, &(angle_deg, ccw)) in QUAD_X.iter().enumerate() {
        let (sin, cos) = angle_deg.to_radians().sin_cos();
        set(&format!("CA_ROTOR{i}_PX"), round6(q.arm_length_m * cos));
        set(&format!("CA_ROTOR{i}_PY"), round6(q.arm_length_m * sin));
        let km = if ccw { 1.0 } else { -1.0 } * q.drag_torque_per_thrust_m;
        set(&format!("CA_ROTOR{i}_KM"), round6(km));
    }
    set("THR_MDL_FAC", 0.0);
    let hover = airframe.hover_mass_kg * airframe.gravity_mps2 / (4.0 * q.rotor_max_thrust_n);
    set("MPC_THR_HOVER", round6(hover));
    let scales = airframe.rate_gain_scale();
    for (axis, name) in ["ROLL", "PITCH", "YAW"].iter().enumerate() {
        let scale = scales[axis];
        let [p, i, d] = DEFAULT_RATE_GAINS[axis];
        set(&format!("MC_{name}RATE_P"), round6(p * scale));
        set(&format!("MC_{name}RATE_I"), round6(i * scale));
        set(&format!("MC_{name}RATE_D"), round6(d * scale));
    }
    set("MC_ROLL_P", ATTITUDE_P);
    set("MC_PITCH_P", ATTITUDE_P);
    if !log {
        set("SDLOG_BACKEND", 0.0);
    }
    out
}

fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// How to start the firmware.
#[derive(Debug, Clone)]
pub struct FirmwareOptions {
    /// The firmware folder (`bin/px4`, `etc/`).
    pub folder: PathBuf,
    /// Instance (`-i`): `simulator_mavlink` connects to TCP 4560 + i, MAV_SYS_ID is 1 + i, and its
    /// UDP ports move by i.
    pub instance: u16,
    /// The parameters, after the airframe's.
    pub parameters: Vec<(String, f64)>,
    /// Where its console output goes (none: a file in its temporary folder).
    pub console_log: Option<PathBuf>,
    /// Run in `DIR/px4` and leave it there (its ULog is in `DIR/px4/log`), instead of a temporary
    /// folder that goes when it stops.
    pub keep_folder: Option<PathBuf>,
}

/// Starts PX4 as [`AIRFRAME`] in a fresh temporary folder, headless (`-d`), with `options`'
/// parameters. It connects to the physics on TCP 4560 + instance, which must listen by then or
/// soon after (PX4 retries).
pub fn start(options: &FirmwareOptions) -> Result<FirmwareProcess, FirmwareError> {
    let folder = match &options.keep_folder {
        Some(dir) => {
            let folder = dir.join("px4");
            // PX4 keeps its parameters in its folder: a fresh one, so that none carries over.
            let _ = std::fs::remove_dir_all(&folder);
            std::fs::create_dir_all(&folder).map_err(|source| FirmwareError::Folder {
                path: folder.display().to_string(),
                source,
            })?;
            folder.canonicalize().unwrap_or(folder)
        }
        None => FirmwareProcess::fresh_folder("px4")
            .map_err(|(path, source)| FirmwareError::Folder { path, source })?,
    };
    let root = options
        .folder
        .canonicalize()
        .unwrap_or_else(|_| options.folder.clone());
    let binary = module_links(&root.join("bin"), &folder.join("bin")).map_err(|source| {
        FirmwareError::Folder {
            path: folder.join("bin").display().to_string(),
            source,
        }
    })?;
    let mut command = Command::new(&binary);
    command
        .arg("-d")
        .arg(root.join("etc"))
        .arg("-w")
        .arg(&folder)
        .args(["-s", "etc/init.d-posix/rcS"])
        .arg("-i")
        .arg(options.instance.to_string())
        .env("PX4_SIM_MODEL", AIRFRAME)
        // No speed factor: in lockstep PX4's clock is the physics', and its timeouts are in it.
        .env_remove("PX4_SIM_SPEED_FACTOR");
    for (name, value) in &options.parameters {
        // A PX4_PARAM_<NAME> in our own environment is the user's, and wins (PX4 inherits it).
        let key = format!("PX4_PARAM_{name}");
        if std::env::var_os(&key).is_none() {
            command.env(key, format!("{value}"));
        }
    }
    let process = FirmwareProcess::spawn("PX4 SITL", command, folder, options.console_log.clone())
        .map_err(|(what, source)| match what {
            Spawned::Folder(path) => FirmwareError::Folder { path, source },
            Spawned::Executable => FirmwareError::Spawn {
                path: binary.display().to_string(),
                source,
            },
        })?;
    Ok(if options.keep_folder.is_some() {
        process.keep_folder()
    } else {
        process
    })
}

/// PX4's startup script runs each module as `px4-<module>`, a link to `px4` beside it. A copied
/// firmware folder may hold those links as plain files (a copy that does not keep symlinks writes
/// each as its target's name), so the firmware runs from `into`: `px4` linked to the real binary
/// of `from`, a `px4-<module>` link to it for each entry of `from`, and `px4-alias.sh`. Returns the
/// `px4` to run.
fn module_links(from: &Path, into: &Path) -> std::io::Result<PathBuf> {
    std::fs::create_dir_all(into)?;
    let real = from.join("px4").canonicalize()?;
    let px4 = into.join("px4");
    std::os::unix::fs::symlink(&real, &px4)?;
    for entry in std::fs::read_dir(from)? {
        let name = entry?.file_name();
        let name = name.to_string_lossy();
        if name == "px4-alias.sh" {
            std::fs::copy(from.join("px4-alias.sh"), into.join("px4-alias.sh"))?;
        } else if name.starts_with("px4-") {
            std::os::unix::fs::symlink("px4", into.join(name.as_ref()))?;
        }
    }
    Ok(px4)
}

#[cfg(test)]
mod tests {
    use super::*;
    use slungload_sitl::QuadParams;

    fn paper() -> Airframe {
        Airframe {
            quad: QuadParams::default(),
            hover_mass_kg: 3.0,
            inertia_kgm2: [0.025, 0.0636, 0.0809],
            gravity_mps2: 9.80665,
        }
    }

    fn value(params: &[(String, f64)], name: &str) -> f64 {
        params
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| *v)
            .unwrap_or_else(|| panic!("{name} missing"))
    }

    /// PX4's rotor model (moment = r x thrust - KM thrust axis, KM > 0 counter-clockwise) with our
    /// geometry gives the torques of our rotors: a front rotor pitches up, a right one rolls left,
    /// and the counter-clockwise ones yaw right.
    #[test]
    fn the_geometry_is_our_rotors_in_px4s_convention() {
        let p = parameters(&paper(), false);
        let rotors = slungload_sitl::QuadRotors::new(QuadParams {
            motor_time_constant_s: 0.0,
            ..QuadParams::default()
        });
        for i in 0..4 {
            let (x, y, km) = (
                value(&p, &format!("CA_ROTOR{i}_PX")),
                value(&p, &format!("CA_ROTOR{i}_PY")),
                value(&p, &format!("CA_ROTOR{i}_KM")),
            );
            // PX4: thrust along -z; moment = r x (0, 0, -T) - KM T (0, 0, -1).
            let px4 = slungload_sitl::Vec3::new(-y, x, km);
            let mut one = [0.0; 4];
            one[i] = 1.0;
            let mut r = rotors;
            r.step_controls(&one, 0.0, 1e-3);
            let ours = r.torque_frd_nm() / r.collective_n();
            assert!(
                (ours - px4).norm() < 1e-5,
                "rotor {i}: ours {ours}, PX4 {px4}"
            );
        }
    }

    #[test]
    fn hover_and_rate_gains_follow_the_airframe() {
        let p = parameters(&paper(), false);
        assert!((value(&p, "MPC_THR_HOVER") - 3.0 * 9.80665 / 60.0).abs() < 1e-6);
        assert_eq!(value(&p, "THR_MDL_FAC"), 0.0);
        assert_eq!(value(&p, "SDLOG_BACKEND"), 0.0);
        // Roll at PX4's default, the heavier pitch axis higher by its inertia.
        let roll = value(&p, "MC_ROLLRATE_P");
        let pitch = value(&p, "MC_PITCHRATE_P");
        assert_eq!(roll, 0.15);
        assert!(
            (pitch / roll - 0.0636 / 0.025).abs() < 1e-3,
            "{roll} {pitch}"
        );
        assert_eq!(value(&p, "MC_ROLL_P"), ATTITUDE_P);
    }

    #[test]
    fn a_missing_firmware_says_how_to_get_one() {
        let e = resolve(Some(Path::new("/nonexistent/px4"))).unwrap_err();
        assert!(e.to_string().contains("docs/px4.md"), "{e}");
    }
}
