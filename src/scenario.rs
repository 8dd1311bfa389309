//! Scenario files: everything one simulated flight needs, read from TOML under `config/`.

use crate::airframe::{self, LoadModel, VehicleModel};
use crate::config_file::{ConfigError, ConfigFile};
use serde::{Deserialize, Serialize};
use slungload_core::trajectory::HoverThenCircle;
use slungload_core::ControllerConfig;
use slungload_sitl::{DisturbanceConfig, ForceProfile, PlantParams, WindConfig};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// The scenarios built into the binary, so that `--scenario paper` works from any directory.
const BUILT_IN: [(&str, &str); 1] = [("paper", include_str!("../config/paper.toml"))];

/// A whole simulated flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Short name, used in logs and summaries.
    pub name: String,
    /// Length of the flight, s.
    pub duration_s: f64,
    /// Rate of the control core, Hz.
    pub control_rate_hz: f64,
    /// Rate of the plant's integrator, Hz (an integer multiple of the control rate).
    pub physics_rate_hz: f64,
    /// Seed of the disturbances when none is given on the command line.
    pub seed: u64,
    /// The load's reference `p_ref`.
    pub reference: HoverThenCircle,
    /// The scheduled external force on the load.
    #[serde(default)]
    pub external_force: ForceProfile,
    /// The random disturbances `d1`, `d2` (absent: none).
    pub disturbance: Option<DisturbanceConfig>,
    /// The physical plant.
    pub plant: PlantParams,
    /// The air the plant flies in: a mean wind and its turbulence (absent: still air). It blows
    /// whether or not `d1`, `d2` act (`--no-disturbance` leaves it on), and its drag needs the drag
    /// areas of `[plant]`.
    #[serde(default)]
    pub wind: Option<WindConfig>,
    /// How the airframe carries out setpoints beyond the plant's loops (thrust scale, attitude delay).
    #[serde(default)]
    pub actuation: Actuation,
    /// The vehicle, as the controller models it (the truth is `plant`).
    pub vehicle: VehicleModel,
    /// The load and its cable, as the controller models them.
    pub load: LoadModel,
    /// The control core, its masses and length those of `vehicle` and `load`.
    pub controller: ControllerConfig,
    /// Windows over which the figures are computed.
    pub metrics: Metrics,
}

/// How the vehicle carries out a setpoint beyond what the plant's own loops model: truths about the
/// airframe that the controller's config does not know (`[actuation]` in a scenario; default: none).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Actuation {
    /// Thrust the rotors make per newton the controller commands (1: the controller's thrust model
    /// is right; 0.85: the airframe makes 15 % less than it is asked for).
    pub thrust_scale: f64,
    /// Delay before the autopilot's attitude loop sees a new attitude target, s (the thrust goes
    /// through at once). Rounded to whole physics steps.
    pub attitude_delay_s: f64,
}

impl Default for Actuation {
    fn default() -> Self {
        Self {
            thrust_scale: 1.0,
            attitude_delay_s: 0.0,
        }
    }
}

impl Actuation {
    /// Checks the ranges; returns what is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.thrust_scale.is_finite() && self.thrust_scale > 0.0) {
            return Err(format!(
                "actuation.thrust_scale must be positive, got {}",
                self.thrust_scale
            ));
        }
        if !(self.attitude_delay_s.is_finite() && self.attitude_delay_s >= 0.0) {
            return Err(format!(
                "actuation.attitude_delay_s must be non-negative, got {}",
                self.attitude_delay_s
            ));
        }
        Ok(())
    }
}

/// Where the figures are measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Metrics {
    /// Tracking RMS window `[start, end]`, s.
    pub tracking_window_s: [f64; 2],
}

/// Why a scenario could not be loaded.
#[derive(Debug, Error)]
pub enum ScenarioError {
    /// Neither a built-in name nor a readable file.
    #[error(
        "no scenario '{name}': not a built-in ({builtins}) and {path} cannot be read: {source}"
    )]
    NotFound {
        /// What was asked for.
        name: String,
        /// The built-in names.
        builtins: String,
        /// The path tried.
        path: PathBuf,
        /// The IO error.
        source: std::io::Error,
    },
    /// Not valid TOML, fields missing, unknown or of the wrong type, or a controller value out of
    /// range: with file, line and field.
    #[error("scenario {0}")]
    Parse(#[from] ConfigError),
    /// Parsed, but a value is out of range.
    #[error("scenario {origin}: {reason}")]
    Invalid {
        /// File or built-in name.
        origin: String,
        /// What is wrong.
        reason: String,
    },
}

impl Scenario {
    /// Loads `name_or_path`: a file under `config/` (`paper` -> `config/paper.toml`), a path to a TOML
    /// file, or else a scenario built into the binary.
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioError> {
        let (text, origin) = read(name_or_path, &BUILT_IN)?;
        Self::parse(&text, &origin)
    }

    /// Parses and validates a scenario's TOML text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let file = ConfigFile::new(text, origin);
        let mut scenario: Scenario = file.parse()?;
        scenario.controller = airframe::controller_config(
            &file,
            &scenario.vehicle,
            &scenario.load,
            scenario.controller,
        )?;
        scenario
            .validate()
            .map_err(|reason| ScenarioError::Invalid {
                origin: origin.to_string(),
                reason,
            })?;
        Ok(scenario)
    }

    /// Checks ranges and consistency.
    pub fn validate(&self) -> Result<(), String> {
        check_flight(
            [self.duration_s, self.control_rate_hz, self.physics_rate_hz],
            &self.reference,
            &self.external_force,
            &self.metrics,
        )?;
        self.plant
            .validate()
            .map_err(|name| format!("plant.{name} is out of range"))?;
        if let Some(wind) = &self.wind {
            wind.validate().map_err(|e| e.to_string())?;
        }
        self.actuation.validate()?;
        self.controller
            .validate()
            .map_err(|e| format!("controller: {e}"))
    }

    /// Control steps per physics step ratio.
    pub fn physics_steps_per_control(&self) -> usize {
        (self.physics_rate_hz / self.control_rate_hz).round() as usize
    }
}

/// The text of scenario `name_or_path` and where it came from: a file under `config/`
/// (`paper` -> `config/paper.toml`), a path to a TOML file, or else one of `built_in`.
pub(crate) fn read(
    name_or_path: &str,
    built_in: &[(&str, &str)],
) -> Result<(String, String), ScenarioError> {
    let as_path = Path::new(name_or_path);
    let path = if as_path.extension().is_some() || as_path.components().count() > 1 {
        as_path.to_path_buf()
    } else {
        Path::new("config").join(format!("{name_or_path}.toml"))
    };
    match std::fs::read_to_string(&path) {
        Ok(text) => Ok((text, path.display().to_string())),
        Err(source) => match built_in.iter().find(|(n, _)| *n == name_or_path) {
            Some((n, text)) => Ok((text.to_string(), format!("built-in '{n}'"))),
            None => Err(ScenarioError::NotFound {
                name: name_or_path.to_string(),
                builtins: built_in
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
                path,
                source,
            }),
        },
    }
}

/// The checks every flight shares: `[duration_s, control_rate_hz, physics_rate_hz]`, the
/// reference, the pushes' times and the metrics' window.
pub(crate) fn check_flight(
    [duration_s, control_rate_hz, physics_rate_hz]: [f64; 3],
    reference: &HoverThenCircle,
    external_force: &ForceProfile,
    metrics: &Metrics,
) -> Result<(), String> {
    let positive = |name: &str, x: f64| {
        if x.is_finite() && x > 0.0 {
            Ok(())
        } else {
            Err(format!("{name} must be positive, got {x}"))
        }
    };
    positive("duration_s", duration_s)?;
    positive("control_rate_hz", control_rate_hz)?;
    positive("physics_rate_hz", physics_rate_hz)?;
    if physics_rate_hz < 500.0 {
        return Err(format!(
            "physics_rate_hz must be at least 500, got {physics_rate_hz}"
        ));
    }
    let ratio = physics_rate_hz / control_rate_hz;
    if (ratio - ratio.round()).abs() > 1e-9 || ratio < 1.0 {
        return Err(format!(
            "physics_rate_hz ({physics_rate_hz}) must be an integer multiple of control_rate_hz ({control_rate_hz})"
        ));
    }
    positive("reference.period_s", reference.period_s)?;
    if !(reference.blend_s > 0.0 && reference.radius_m >= 0.0) {
        return Err(
            "reference.blend_s must be positive and reference.radius_m non-negative".into(),
        );
    }
    if let Some(bad) = external_force.pushes.iter().position(|p| !p.is_valid()) {
        return Err(format!(
            "external_force.pushes[{bad}]: times must be ordered start <= full <= release <= end"
        ));
    }
    let [a, b] = metrics.tracking_window_s;
    if a.partial_cmp(&b) != Some(std::cmp::Ordering::Less) {
        return Err("metrics.tracking_window_s must be [start, end] with start < end".into());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn built_in_paper_parses_and_validates() {
        let s = Scenario::parse(BUILT_IN[0].1, "built-in").unwrap();
        assert_eq!(s.name, "paper");
        assert_eq!(s.physics_steps_per_control(), 10);
        assert_eq!(s.controller.system.vehicle_mass_kg, 2.0);
        assert_eq!(s.controller.system.cable_length_m, s.load.cable_length_m);
        assert_eq!(s.plant.vehicle_inertia_kgm2, [0.025, 0.0636, 0.0809]);
    }

    #[test]
    fn unknown_field_is_a_clear_error() {
        let text = BUILT_IN[0]
            .1
            .replace("duration_s = 30.0", "duration_s = 30.0\nduraton = 3");
        let err = Scenario::parse(&text, "x.toml").unwrap_err().to_string();
        assert!(
            err.contains("unknown field") && err.contains("duraton"),
            "{err}"
        );
    }

    #[test]
    fn out_of_range_value_is_a_clear_error() {
        let text = BUILT_IN[0]
            .1
            .replace("physics_rate_hz = 1000.0", "physics_rate_hz = 250.0");
        let err = Scenario::parse(&text, "x.toml").unwrap_err().to_string();
        assert!(
            err.contains("physics_rate_hz must be at least 500"),
            "{err}"
        );
        let text = BUILT_IN[0]
            .1
            .replace("load_mass_kg = 1.0", "load_mass_kg = -1.0");
        assert!(Scenario::parse(&text, "x.toml").is_err());
    }

    #[test]
    fn still_air_and_no_drag_unless_a_scenario_says() {
        let s = Scenario::parse(BUILT_IN[0].1, "built-in").unwrap();
        assert_eq!(s.wind, None);
        assert_eq!(s.plant.vehicle_drag_area_m2, 0.0);
        assert_eq!(s.plant.load_drag_area_m2, 0.0);
        assert_eq!(s.plant.air_density_kgpm3, 1.225);
    }

    #[test]
    fn the_windy_scenarios_parse_with_their_wind_and_drag() {
        use slungload_sitl::Turbulence;
        for (file, pushes) in [("config/windy.toml", 2), ("config/windy_hover.toml", 0)] {
            let s = Scenario::load(file).unwrap();
            let wind = s.wind.unwrap();
            assert_eq!(wind.mean_speed_mps, 5.0, "{file}");
            assert_eq!(wind.from_deg, 270.0, "{file}");
            assert_eq!(wind.turbulence, Turbulence::Light, "{file}");
            assert!(
                (wind.mean_ned_mps() - slungload_sitl::Vec3::new(0.0, 5.0, 0.0)).norm() < 1e-12
            );
            assert_eq!(s.plant.vehicle_drag_area_m2, 0.05, "{file}");
            assert_eq!(s.plant.load_drag_area_m2, 0.025, "{file}");
            assert_eq!(s.external_force.pushes.len(), pushes, "{file}");
        }
        // The hover has neither pushes nor d1/d2: the wind alone moves the load.
        assert_eq!(
            Scenario::load("config/windy_hover.toml")
                .unwrap()
                .disturbance,
            None
        );
    }

    #[test]
    fn a_bad_wind_or_drag_is_a_clear_error() {
        let windy = format!("{}\n[wind]\nmean_speed_mps = -5.0\n", BUILT_IN[0].1);
        let err = Scenario::parse(&windy, "x.toml").unwrap_err().to_string();
        assert!(err.contains("wind.mean_speed_mps"), "{err}");
        let windy = format!("{}\n[wind]\nturbulence = \"gale\"\n", BUILT_IN[0].1);
        let err = Scenario::parse(&windy, "x.toml").unwrap_err().to_string();
        assert!(err.contains("gale"), "{err}");
        let text = BUILT_IN[0].1.replace(
            "rotor_time_constant_s = 0.02\n\n# A stock",
            "rotor_time_constant_s = 0.02\nload_drag_area_m2 = -0.1\n\n# A stock",
        );
        let err = Scenario::parse(&text, "x.toml").unwrap_err().to_string();
        assert!(err.contains("plant.load_drag_area_m2"), "{err}");
    }

    #[test]
    fn missing_scenario_names_the_built_ins() {
        let err = Scenario::load("no-such-scenario").unwrap_err().to_string();
        assert!(err.contains("paper"), "{err}");
    }
}
