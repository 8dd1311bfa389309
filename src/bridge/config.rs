//! `config/px4.toml`, `config/ardupilot.toml`: the bridge's links, identity, failsafes and thrust model.

use serde::{Deserialize, Serialize};
use slungload_core::thrust::ThrustCurve;
use std::path::{Path, PathBuf};
use thiserror::Error;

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
    /// Hold the load where it was at engagement.
    Hold,
    /// The scenario's reference (the paper's hover-then-circle), about the load's position at engagement.
    Scenario,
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
    /// This bridge's component id (MAV_COMP_ID_ONBOARD_COMPUTER).
    pub component_id: u8,
    /// Scenario with the control core's config and the reference.
    pub scenario: String,
    /// What the load follows once engaged.
    pub reference: ReferenceKind,
    /// Manual or automatic engagement.
    pub engage: Engage,
    /// The airframe's thrust curve, to send thrust normalized.
    pub thrust_curve: ThrustCurve,
    /// Rate requested of the autopilot's ODOMETRY, Hz.
    pub vehicle_odometry_hz: f64,
    /// Rate requested of the autopilot's HEARTBEAT, Hz (fast, to see a pilot's mode switch within a
    /// control period; 1 Hz if the autopilot refuses).
    pub heartbeat_hz: f64,
    /// Failsafe thresholds.
    pub failsafe: Failsafe,
    /// Where setpoints.csv and state.csv go (none: no logs).
    pub log_dir: Option<PathBuf>,
    /// Where values tuned over MAVLink are written back, and read from at start (none: not kept).
    #[serde(default)]
    pub tuning_file: Option<PathBuf>,
}

/// A config that cannot be used.
#[derive(Debug, Error)]
#[error("{origin}: {message}")]
pub struct BridgeConfigError {
    origin: String,
    message: String,
}

const PX4: &str = include_str!("../../config/px4.toml");
const ARDUPILOT: &str = include_str!("../../config/ardupilot.toml");

impl BridgeConfig {
    /// Reads and validates `path` (`None`: `config/px4.toml`, else the built-in copy of it).
    pub fn load(path: Option<&Path>) -> Result<Self, BridgeConfigError> {
        let default = Path::new("config/px4.toml");
        let (text, origin) = match path {
            Some(p) => (
                std::fs::read_to_string(p).map_err(|e| BridgeConfigError {
                    origin: p.display().to_string(),
                    message: e.to_string(),
                })?,
                p.display().to_string(),
            ),
            None => std::fs::read_to_string(default)
                .map(|t| (t, default.display().to_string()))
                .unwrap_or_else(|_| (PX4.to_string(), "built-in px4.toml".into())),
        };
        Self::parse(&text, &origin)
    }

    /// The config built into the binary for `config/px4.toml` or `config/ardupilot.toml`.
    pub fn built_in(ardupilot: bool) -> Self {
        let (text, name) = if ardupilot {
            (ARDUPILOT, "built-in ardupilot.toml")
        } else {
            (PX4, "built-in px4.toml")
        };
        Self::parse(text, name).expect("the built-in configs are valid")
    }

    /// Parses and validates.
    pub fn parse(text: &str, origin: &str) -> Result<Self, BridgeConfigError> {
        let err = |message: String| BridgeConfigError {
            origin: origin.to_string(),
            message,
        };
        let c: BridgeConfig = toml::from_str(text).map_err(|e| err(e.to_string()))?;
        c.thrust_curve.validate().map_err(|e| err(e.to_string()))?;
        let f = &c.failsafe;
        let positive = [
            f.vehicle_stale_s,
            f.load_stale_s,
            f.hold_s,
            f.slack_s,
            f.max_force_estimate_n,
            f.cable_length_tolerance_m,
            c.vehicle_odometry_hz,
            c.heartbeat_hz,
        ];
        if !positive.iter().all(|x| x.is_finite() && *x > 0.0)
            || f.slack_tension_n.is_nan()
            || f.slack_tension_n < 0.0
        {
            return Err(err(
                "failsafe thresholds and stream rates must be positive".into()
            ));
        }
        // The autopilot gets each rate as an interval in microseconds, a float: 1e-320 Hz would be
        // an infinite one (found by `slungload fuzz`).
        if ![c.vehicle_odometry_hz, c.heartbeat_hz]
            .iter()
            .all(|hz| STREAM_HZ.contains(hz))
        {
            return Err(err(format!(
                "stream rates must be within {}..{} Hz",
                STREAM_HZ.start(),
                STREAM_HZ.end()
            )));
        }
        Ok(c)
    }
}

/// The stream rates the bridge may request, Hz.
const STREAM_HZ: std::ops::RangeInclusive<f64> = 0.1..=1000.0;

#[cfg(test)]
mod tests {
    use super::*;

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
