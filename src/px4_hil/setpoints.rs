//! The bridge's setpoints.csv as the PX4 flights' measurements read it: when it flew, and in
//! which mode.

use crate::demo::DemoError;

/// The bridge's `out/bridge/setpoints.csv`.
pub(super) fn read_setpoints(out: &std::path::Path) -> Result<Vec<SetpointRow>, DemoError> {
    let failed = |e: csv::Error| DemoError::Flight(e.to_string());
    csv::Reader::from_path(out.join("bridge/setpoints.csv"))
        .map_err(failed)?
        .deserialize()
        .collect::<Result<_, _>>()
        .map_err(failed)
}

/// A row of the bridge's setpoints.csv, as the flights' measurements read it.
#[derive(serde::Deserialize)]
pub(super) struct SetpointRow {
    pub(super) autopilot_time_s: f64,
    pub(super) mode: String,
}
