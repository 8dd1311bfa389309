//! `[vehicle]`, `[load]` and `[controller]`: the airframe as the controller models it, described
//! the same way in every config file that has one (a bridge config, a sim scenario).
//!
//! The masses and the cable length are stated once, in `[vehicle]` and `[load]`, and the control
//! core's config ([`ControllerConfig`], the `[controller]` table) is completed from them. A
//! scenario's `[plant]` is something else: the truth the SITL simulates, which the controller's
//! model may get wrong.

use crate::config_file::{ConfigError, ConfigFile};
use serde::{Deserialize, Serialize};
use slungload_core::model::{SystemParams, STANDARD_GRAVITY};
use slungload_core::{ControllerConfig, CoreError};

/// `[vehicle]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleModel {
    /// The vehicle ready to fly, with its battery and the hook, without the load, kg.
    pub mass_kg: f64,
}

/// `[load]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoadModel {
    /// The load, kg (the cable's own mass counts here if it is not small against it).
    pub mass_kg: f64,
    /// From the vehicle's body origin (its centre of mass) to the load's centre of mass, m.
    pub cable_length_m: f64,
}

/// The control core's config for this airframe, checked: `controller` with the masses and length
/// of `vehicle` and `load`, on standard gravity; a refusal names the field of `file` it is about.
pub fn controller_config(
    file: &ConfigFile,
    vehicle: &VehicleModel,
    load: &LoadModel,
    controller: ControllerConfig,
) -> Result<ControllerConfig, ConfigError> {
    let completed = ControllerConfig {
        system: SystemParams {
            vehicle_mass_kg: vehicle.mass_kg,
            load_mass_kg: load.mass_kg,
            cable_length_m: load.cable_length_m,
            gravity_mps2: STANDARD_GRAVITY,
        },
        ..controller
    };
    completed.validate().map_err(|e| match e {
        CoreError::InvalidParameter { name, reason } => file.invalid(&field_of(name), reason),
        other => file.whole(other.to_string()),
    })?;
    Ok(completed)
}

/// The config file's dotted path for a parameter the core names.
fn field_of(core_name: &str) -> String {
    match core_name {
        "vehicle_mass_kg" => "vehicle.mass_kg".into(),
        "load_mass_kg" => "load.mass_kg".into(),
        "cable_length_m" => "load.cable_length_m".into(),
        "max_tilt_rad" => "controller.limits.max_tilt_rad".into(),
        "thrust limits" => "controller.limits".into(),
        // "gains.axis_angle / axis_rate": the first is where the line is looked up.
        other => format!("controller.{}", other.split(' ').next().unwrap_or(other)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_core_s_names_map_to_the_file_s_fields() {
        assert_eq!(field_of("load_mass_kg"), "load.mass_kg");
        assert_eq!(
            field_of("gains.axis_angle / axis_rate"),
            "controller.gains.axis_angle"
        );
        assert_eq!(
            field_of("admittance.mass_kg"),
            "controller.admittance.mass_kg"
        );
    }
}
