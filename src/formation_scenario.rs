//! Formation scenarios: one load carried by 2 to 4 vehicles, read from TOML under `config/`
//! (`config/duo.toml`, `config/trio.toml`). A scenario file is one when it lists `[[vehicles]]`.
//!
//! Each body is described once and is both the plant's truth and the controller's model: the
//! `[airframe]` every vehicle is unless its `[[vehicles]]` entry says otherwise (its mass,
//! inertia, largest thrust, cable length), the `[load]`, and the `[formation]`'s shape.

use crate::config_file::{ConfigError, ConfigFile};
use crate::scenario::{self, Metrics, ScenarioError};
use serde::{Deserialize, Serialize};
use slungload_core::formation::FormationConfig;
use slungload_core::formation_controller::{
    FormationBodies, FormationController, FormationControllerConfig,
};
use slungload_core::model::STANDARD_GRAVITY;
use slungload_core::trajectory::HoverThenCircle;
use slungload_core::CoreError;
use slungload_sitl::{DisturbanceConfig, ForceProfile, FormationParams, VehicleParams};

/// The formation scenarios built into the binary, so that `--scenario duo` works from any directory.
const BUILT_IN: [(&str, &str); 2] = [
    ("duo", include_str!("../config/duo.toml")),
    ("trio", include_str!("../config/trio.toml")),
];

/// A whole simulated flight of a formation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationScenario {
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
    /// The random disturbances `d1` (on the load), `d2` (on every cable's swing); absent: none.
    pub disturbance: Option<DisturbanceConfig>,
    /// The airframe every vehicle is, with its cable, unless its entry says otherwise.
    pub airframe: VehicleParams,
    /// The vehicles, 2 to 4, in the formation's order.
    pub vehicles: Vec<VehicleEntry>,
    /// The formation's shape and limits.
    pub formation: FormationShape,
    /// The load.
    pub load: FormationLoad,
    /// The control core.
    pub controller: FormationControllerConfig,
    /// Windows over which the figures are computed.
    pub metrics: Metrics,
}

/// One vehicle: what differs from `[airframe]`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleEntry {
    /// Mass, kg.
    pub vehicle_mass_kg: Option<f64>,
    /// Principal inertia about body FRD axes, kg m^2.
    pub vehicle_inertia_kgm2: Option<[f64; 3]>,
    /// Largest collective thrust, N.
    pub max_thrust_n: Option<f64>,
    /// Its cable's length, m.
    pub cable_length_m: Option<f64>,
}

/// `[formation]`: the shape the allocation rotates ([`FormationConfig`], whose count and cable
/// lengths are the vehicles').
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationShape {
    /// Every cable's angle from the formation's axis, rad.
    pub cone_angle_rad: f64,
    /// Vehicle 1's azimuth from the load, rad from north towards east.
    pub heading_rad: f64,
    /// The most the formation's axis leans from the vertical, rad.
    pub max_tilt_rad: f64,
    /// The least tension a cable is given, N.
    pub min_tension_n: f64,
    /// The least distance between two vehicles, m.
    pub min_separation_m: f64,
}

/// `[load]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationLoad {
    /// The load, kg.
    pub mass_kg: f64,
}

/// Whether `name_or_path` names a formation scenario (one with `[[vehicles]]`). A scenario that
/// cannot be read or parsed is not one: loading it as a single-vehicle scenario says what is wrong.
pub fn is_formation(name_or_path: &str) -> bool {
    let built_in: Vec<(&str, &str)> = BUILT_IN.to_vec();
    scenario::read(name_or_path, &built_in)
        .ok()
        .and_then(|(text, _)| text.parse::<toml::Table>().ok())
        .is_some_and(|table| table.contains_key("vehicles"))
}

impl FormationScenario {
    /// Loads `name_or_path`: a file under `config/` (`duo` -> `config/duo.toml`), a path to a
    /// TOML file, or else a formation scenario built into the binary.
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioError> {
        let (text, origin) = scenario::read(name_or_path, &BUILT_IN)?;
        Self::parse(&text, &origin)
    }

    /// Parses and validates a scenario's TOML text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, ScenarioError> {
        let file = ConfigFile::new(text, origin);
        let scenario: Self = file.parse()?;
        scenario.validate().map_err(|reason| {
            ScenarioError::Parse(ConfigError {
                file: origin.to_string(),
                line: None,
                field: None,
                problem: reason,
            })
        })?;
        Ok(scenario)
    }

    /// Checks ranges and consistency.
    pub fn validate(&self) -> Result<(), String> {
        scenario::check_flight(
            [self.duration_s, self.control_rate_hz, self.physics_rate_hz],
            &self.reference,
            &self.external_force,
            &self.metrics,
        )?;
        if !(2..=slungload_core::formation::MAX_VEHICLES).contains(&self.vehicles.len()) {
            return Err(format!(
                "a formation has 2 to 4 [[vehicles]], this one {}",
                self.vehicles.len()
            ));
        }
        self.plant_params()
            .validate()
            .map_err(|name| format!("vehicles: {name} is out of range"))?;
        self.controller_core()
            .map(|_| ())
            .map_err(|e| format!("controller: {e}"))
    }

    /// Control steps per physics step.
    pub fn physics_steps_per_control(&self) -> usize {
        (self.physics_rate_hz / self.control_rate_hz).round() as usize
    }

    /// Each vehicle's parameters: the airframe, with the entry's own values.
    pub fn vehicle_params(&self) -> Vec<VehicleParams> {
        let a = &self.airframe;
        self.vehicles
            .iter()
            .map(|v| VehicleParams {
                vehicle_mass_kg: v.vehicle_mass_kg.unwrap_or(a.vehicle_mass_kg),
                vehicle_inertia_kgm2: v.vehicle_inertia_kgm2.unwrap_or(a.vehicle_inertia_kgm2),
                max_thrust_n: v.max_thrust_n.unwrap_or(a.max_thrust_n),
                cable_length_m: v.cable_length_m.unwrap_or(a.cable_length_m),
                ..*a
            })
            .collect()
    }

    /// The plant: the vehicles and the load, in still air, no ground.
    pub fn plant_params(&self) -> FormationParams {
        FormationParams {
            vehicles: self.vehicle_params(),
            load_mass_kg: self.load.mass_kg,
            gravity_mps2: STANDARD_GRAVITY,
            ground_down_m: None,
            load_drag_area_m2: 0.0,
            air_density_kgpm3: slungload_sitl::plant::SEA_LEVEL_AIR_DENSITY_KGPM3,
        }
    }

    /// The allocation's config: the shape, with the vehicles' count and cables.
    pub fn formation_config(&self) -> FormationConfig {
        let vehicles = self.vehicle_params();
        let mut cable_lengths_m = [0.0; slungload_core::formation::MAX_VEHICLES];
        for (l, v) in cable_lengths_m.iter_mut().zip(&vehicles) {
            *l = v.cable_length_m;
        }
        let f = &self.formation;
        FormationConfig {
            count: vehicles.len(),
            cable_lengths_m,
            cone_angle_rad: f.cone_angle_rad,
            heading_rad: f.heading_rad,
            max_tilt_rad: f.max_tilt_rad,
            min_tension_n: f.min_tension_n,
            min_separation_m: f.min_separation_m,
        }
    }

    /// The control core for this formation.
    pub fn controller_core(&self) -> Result<FormationController, CoreError> {
        let mut vehicle_masses_kg = [0.0; slungload_core::formation::MAX_VEHICLES];
        for (m, v) in vehicle_masses_kg.iter_mut().zip(self.vehicle_params()) {
            *m = v.vehicle_mass_kg;
        }
        FormationController::new(
            self.controller,
            FormationBodies {
                load_mass_kg: self.load.mass_kg,
                vehicle_masses_kg,
                gravity_mps2: STANDARD_GRAVITY,
            },
            self.formation_config(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_formations_parse_and_are_found_by_name() {
        for (name, vehicles) in [("duo", 2), ("trio", 3)] {
            let s = FormationScenario::load(name).unwrap();
            assert_eq!(s.vehicles.len(), vehicles);
            assert_eq!(s.name, name);
            assert!(is_formation(name));
            assert!(s.formation_config().separation_m() >= s.formation.min_separation_m);
        }
        assert!(!is_formation("paper"));
        assert!(!is_formation("no-such-scenario"));
    }

    #[test]
    fn a_vehicle_entry_overrides_the_airframe_and_bad_values_are_refused() {
        let text = include_str!("../config/duo.toml");
        let s = FormationScenario::parse(text, "duo").unwrap();
        let a = s.airframe;
        let mut v = s.clone();
        v.vehicles[1].vehicle_mass_kg = Some(2.5);
        let p = v.vehicle_params();
        assert_eq!(p[0].vehicle_mass_kg, a.vehicle_mass_kg);
        assert_eq!(p[1].vehicle_mass_kg, 2.5);
        let one = text.replacen("\n[[vehicles]]\n", "\n", 1);
        let err = FormationScenario::parse(&one, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("2 to 4"), "{err}");
        let close = text.replace("min_separation_m = 0.8", "min_separation_m = 5.0");
        let err = FormationScenario::parse(&close, "x.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains("min_separation_m"), "{err}");
    }
}
