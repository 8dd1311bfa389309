//! Live tuning: the control core's gains, admittance, estimator gain and limits as MAVLink
//! parameters of the bridge (component 191), so that QGroundControl can tune them in flight.
//! Pure: name tables and TOML text; the service does the messages and the file.

use slungload_core::ControllerConfig;
use std::collections::BTreeMap;
use std::path::Path;

type Get = fn(&ControllerConfig) -> f64;
type Set = fn(&mut ControllerConfig, f64);

/// Every tunable parameter: its name (at most 16 characters, MAVLink's limit), getter and setter.
/// Per-axis values are set on all three axes; the getter reports north.
pub const PARAMS: [(&str, Get, Set); 11] = [
    (
        "SL_POS_P",
        |c| c.gains.position[0],
        |c, v| c.gains.position = [v; 3],
    ),
    (
        "SL_VEL_P",
        |c| c.gains.velocity[0],
        |c, v| c.gains.velocity = [v; 3],
    ),
    (
        "SL_AXIS_P",
        |c| c.gains.axis_angle,
        |c, v| c.gains.axis_angle = v,
    ),
    (
        "SL_AXIS_D",
        |c| c.gains.axis_rate,
        |c, v| c.gains.axis_rate = v,
    ),
    (
        "SL_ADM_M",
        |c| c.admittance.mass_kg[0],
        |c, v| c.admittance.mass_kg = [v; 3],
    ),
    (
        "SL_ADM_D",
        |c| c.admittance.damping_nspm[0],
        |c, v| c.admittance.damping_nspm = [v; 3],
    ),
    (
        "SL_ADM_K",
        |c| c.admittance.stiffness_npm[0],
        |c, v| c.admittance.stiffness_npm = [v; 3],
    ),
    (
        "SL_EST_KI",
        |c| c.estimator.gain_per_s[0],
        |c, v| c.estimator.gain_per_s = [v; 3],
    ),
    (
        "SL_TILT_MAX",
        |c| c.limits.max_tilt_rad.to_degrees(),
        |c, v| c.limits.max_tilt_rad = v.to_radians(),
    ),
    (
        "SL_THR_MIN",
        |c| c.limits.min_thrust_n,
        |c, v| c.limits.min_thrust_n = v,
    ),
    (
        "SL_THR_MAX",
        |c| c.limits.max_thrust_n,
        |c, v| c.limits.max_thrust_n = v,
    ),
];

/// The index of a parameter by name.
pub fn index_of(name: &str) -> Option<usize> {
    PARAMS.iter().position(|(n, _, _)| *n == name)
}

/// `config` with parameter `index` set to `value` (not yet validated).
pub fn with(config: &ControllerConfig, index: usize, value: f64) -> ControllerConfig {
    let mut c = *config;
    (PARAMS[index].2)(&mut c, value);
    c
}

/// The tuning file: one `NAME = value` line per parameter.
pub fn to_toml(config: &ControllerConfig) -> String {
    let table: BTreeMap<&str, f64> = PARAMS.iter().map(|(n, get, _)| (*n, get(config))).collect();
    let mut text = String::from("# Written by slungload bridge when a parameter is tuned over MAVLink; read back at start.\n");
    text.push_str(&toml::to_string(&table).unwrap_or_default());
    text
}

/// Checks that every parameter can be published: PARAM_VALUE carries a 32-bit float, and a value
/// beyond its range would reach the ground station as infinity (found by `slungload fuzz`).
pub fn publishable(config: &ControllerConfig) -> Result<(), String> {
    match PARAMS
        .iter()
        .find(|(_, get, _)| !(get(config) as f32).is_finite())
    {
        Some((name, get, _)) => Err(format!(
            "{name} = {} does not fit a MAVLink parameter (32-bit float)",
            get(config)
        )),
        None => Ok(()),
    }
}

/// A value that a tuning file holds over its config's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TunedValue {
    /// The parameter's name.
    pub name: &'static str,
    /// The config's value.
    pub configured: f64,
    /// The value tuned in flight and saved.
    pub tuned: f64,
}

/// Every parameter whose value in `tuned` differs from `configured`'s, in [`PARAMS`]' order.
pub fn differences(configured: &ControllerConfig, tuned: &ControllerConfig) -> Vec<TunedValue> {
    PARAMS
        .iter()
        .filter(|(_, get, _)| get(configured) != get(tuned))
        .map(|(name, get, _)| TunedValue {
            name,
            configured: get(configured),
            tuned: get(tuned),
        })
        .collect()
}

/// What the tuning file at `path` makes of `configured`: `None` when there is no such file.
pub fn read(
    path: &Path,
    configured: &ControllerConfig,
) -> Result<Option<ControllerConfig>, String> {
    match std::fs::read_to_string(path) {
        Ok(text) => apply_toml(configured, &text).map(Some),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
        Err(e) => Err(e.to_string()),
    }
}

/// The STATUSTEXT that says, at start, that saved values fly instead of the config's.
pub fn applied_text(count: usize) -> String {
    format!(
        "SL: {count} tuned value{} applied",
        if count == 1 { "" } else { "s" }
    )
}

/// `config` with the values of a tuning file applied; unknown names are an error.
pub fn apply_toml(config: &ControllerConfig, text: &str) -> Result<ControllerConfig, String> {
    let table: BTreeMap<String, f64> = toml::from_str(text).map_err(|e| e.to_string())?;
    let mut c = *config;
    for (name, value) in table {
        let i = index_of(&name).ok_or_else(|| format!("unknown parameter {name}"))?;
        c = with(&c, i, value);
    }
    c.validate().map_err(|e| e.to_string())?;
    publishable(&c)?;
    Ok(c)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::Scenario;

    #[test]
    fn names_fit_mavlink_and_round_trip_through_the_file() {
        let base = Scenario::load("paper").unwrap().controller;
        assert!(PARAMS.iter().all(|(n, _, _)| n.len() <= 16));
        let tuned = with(&base, index_of("SL_ADM_K").unwrap(), 8.0);
        let again = apply_toml(&base, &to_toml(&tuned)).unwrap();
        assert_eq!(again.admittance.stiffness_npm, [8.0; 3]);
        assert!((again.limits.max_tilt_rad - base.limits.max_tilt_rad).abs() < 1e-12);
    }

    #[test]
    fn differences_name_each_tuned_value_beside_the_config_s() {
        let base = Scenario::load("paper").unwrap().controller;
        assert!(differences(&base, &base).is_empty());
        let tuned = with(&base, index_of("SL_ADM_K").unwrap(), 5.0);
        let d = differences(&base, &tuned);
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].name, "SL_ADM_K");
        assert_eq!(d[0].tuned, 5.0);
        assert_eq!(d[0].configured, base.admittance.stiffness_npm[0]);
        assert_eq!(applied_text(1), "SL: 1 tuned value applied");
        assert_eq!(applied_text(3), "SL: 3 tuned values applied");
    }

    #[test]
    fn a_missing_file_is_no_tuning_and_a_bad_one_an_error() {
        let base = Scenario::load("paper").unwrap().controller;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("px4.tuning.toml");
        assert_eq!(read(&path, &base), Ok(None));
        std::fs::write(&path, "SL_NOPE = 1.0\n").unwrap();
        assert!(read(&path, &base).unwrap_err().contains("SL_NOPE"));
        std::fs::write(&path, "SL_ADM_K = 5.0\n").unwrap();
        let tuned = read(&path, &base).unwrap().unwrap();
        assert_eq!(tuned.admittance.stiffness_npm, [5.0; 3]);
    }

    #[test]
    fn out_of_range_values_are_refused() {
        let base = Scenario::load("paper").unwrap().controller;
        assert!(with(&base, index_of("SL_ADM_K").unwrap(), -1.0)
            .validate()
            .is_err());
        assert!(with(&base, index_of("SL_TILT_MAX").unwrap(), 95.0)
            .validate()
            .is_err());
        assert!(apply_toml(&base, "SL_NOPE = 1.0").is_err());
        assert!(publishable(&base).is_ok());
        let huge = with(&base, index_of("SL_AXIS_P").unwrap(), 1e308);
        assert!(huge.validate().is_ok() && publishable(&huge).is_err());
        assert!(apply_toml(&base, "SL_AXIS_P = 1e308").is_err());
    }
}
