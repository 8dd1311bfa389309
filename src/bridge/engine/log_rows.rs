//! The engine's log rows: what goes to `setpoints.csv`, `events.csv` and `state.csv`, and the
//! counters for the live view. The engine only makes them; the log thread (`log_writer`) writes
//! them, so that no disk or socket ever waits inside the control loop.

use super::super::announce::Announcement;
use super::report::BridgeReport;
use crate::record::{Row, RowParts};
use crate::wire::dialect::MavSeverity;
use serde::Serialize;
use slungload_core::model::LoadState;
use slungload_core::setpoint::AttitudeSetpoint;
use slungload_core::{Measurement, StepOutput, Vec3};

/// One row of `events.csv`: what the bridge told the operator.
#[derive(Debug, Clone, Serialize)]
pub struct EventRow {
    /// Wall time since the bridge started, s.
    pub wall_time_s: f64,
    /// The autopilot's time of the step that made the change, s.
    pub autopilot_time_s: f64,
    /// MAVLink severity, as its name without the prefix (`WARNING`).
    pub severity: &'static str,
    /// The STATUSTEXT sent.
    pub text: String,
}

impl EventRow {
    /// The row of `said`, told at wall time `wall_s` and autopilot time `now`.
    pub(super) fn of(wall_s: f64, now: f64, said: Announcement) -> Self {
        EventRow {
            wall_time_s: wall_s,
            autopilot_time_s: now,
            severity: severity_name(said.severity),
            text: said.text,
        }
    }
}

/// A MAVLink severity's name without the `MAV_SEVERITY_` prefix.
fn severity_name(severity: MavSeverity) -> &'static str {
    match severity {
        MavSeverity::MAV_SEVERITY_EMERGENCY => "EMERGENCY",
        MavSeverity::MAV_SEVERITY_ALERT => "ALERT",
        MavSeverity::MAV_SEVERITY_CRITICAL => "CRITICAL",
        MavSeverity::MAV_SEVERITY_ERROR => "ERROR",
        MavSeverity::MAV_SEVERITY_WARNING => "WARNING",
        MavSeverity::MAV_SEVERITY_NOTICE => "NOTICE",
        MavSeverity::MAV_SEVERITY_INFO => "INFO",
        MavSeverity::MAV_SEVERITY_DEBUG => "DEBUG",
    }
}

/// One row of `setpoints.csv`.
#[derive(Debug, Clone, Serialize)]
pub struct SetpointRow {
    /// Wall time since the bridge started, s.
    pub wall_time_s: f64,
    /// The autopilot's time, s.
    pub autopilot_time_s: f64,
    /// Attitude, body FRD to NED (MAVLink: NED to FRD), scalar first.
    pub q_w: f64,
    pub q_x: f64,
    pub q_y: f64,
    pub q_z: f64,
    /// Thrust as sent, 0..1.
    pub thrust_normalized: f64,
    /// The same thrust in newtons.
    pub thrust_n: f64,
    /// `engaged` (the autopilot flies these), `passive` (streamed, not used), `hold: <reason>`.
    pub mode: String,
}

impl SetpointRow {
    /// The row of setpoint `sp`, sent at wall time `wall_s` for autopilot time `now` with its
    /// thrust normalized to `thrust_normalized`, flown as `mode`.
    pub(super) fn of(
        wall_s: f64,
        now: f64,
        sp: &AttitudeSetpoint,
        thrust_normalized: f64,
        mode: &str,
    ) -> Self {
        let q = sp.attitude.quaternion();
        SetpointRow {
            wall_time_s: wall_s,
            autopilot_time_s: now,
            q_w: q.w,
            q_x: q.i,
            q_y: q.j,
            q_z: q.k,
            thrust_normalized,
            thrust_n: sp.thrust_n,
            mode: mode.to_string(),
        }
    }
}

/// The bridge's counters at one instant, for the live view's `/bridge/health`.
#[derive(Debug, Clone, Serialize)]
pub struct HealthRow {
    /// Wall time since the bridge started, s.
    pub wall_time_s: f64,
    /// The counters since the start.
    #[serde(flatten)]
    pub report: BridgeReport,
    /// The downlink's one-way latency by TIMESYNC, ms (none until measured).
    pub downlink_latency_ms: Option<f64>,
    /// Log lines the live view dropped on a full queue.
    pub log_lines_dropped: u64,
}

/// A row for one of the logs: the CSVs, and the live view and MCAP record.
#[derive(Debug, Clone)]
pub enum LogLine {
    /// A row of `setpoints.csv`.
    Setpoint(SetpointRow),
    /// A row of `events.csv`.
    Event(EventRow),
    /// A row of `state.csv`.
    State(Box<Row>),
    /// The counters (the view only).
    Health(Box<HealthRow>),
}

/// The `state.csv` row of one control step: the state `m` the core acted on at autopilot time
/// `now`, its output `out`, the reference position, the cable's tension and the mode flown.
pub(super) fn state_row(
    now: f64,
    m: &Measurement,
    out: &StepOutput,
    reference: &Vec3,
    tension_n: f64,
    mode: &str,
) -> Row {
    let load: &LoadState = &out.load;
    let mut row = Row::from(RowParts {
        t: now,
        load_position: &m.load_position_ned_m,
        load_velocity: &m.load_velocity_ned_mps,
        vehicle_position: &m.vehicle_position_ned_m,
        vehicle_velocity: &m.vehicle_velocity_ned_mps,
        cable_dir: &load.cable_dir_ned,
        cable_rate: &load.cable_rate_ned_radps,
        attitude: &m.vehicle_attitude,
        reference: Some(reference),
        desired: Some(&out.desired.position_ned_m),
        force_true: None,
        force_estimate: out.force_estimate_ned_n.as_ref(),
        thrust_n: out.thrust_believed_n,
        setpoint_attitude: &out.setpoint.attitude,
        setpoint_thrust_n: out.setpoint.thrust_n,
        tension_n,
        mode,
        cable_dir_desired: Some(&out.cable_dir_desired_ned),
        saturated: out.setpoint.saturated,
    });
    row.set_load_identification(out.load_identification.as_ref());
    row
}
