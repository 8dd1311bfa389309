//! The engine's counters: what the bridge did over the whole run ([`BridgeReport`], for its closing
//! log, the live view and the tests), and what the periodic health line says since the last one
//! ([`LinkHealth`]). Every part of the engine that drops, refuses or sends something counts it here.

use serde::Serialize;

/// What the bridge did, for its closing log and the tests.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize)]
pub struct BridgeReport {
    /// SET_ATTITUDE_TARGET sent.
    pub setpoints_sent: u64,
    /// Of which vehicle holds.
    pub hold_setpoints: u64,
    /// Times the stream stopped while engaged (a hold ran out), to stay stopped until re-armed.
    pub stream_stops: u64,
    /// Rows written to setpoints.csv.
    pub setpoint_rows: u64,
    /// Control steps run.
    pub control_steps: u64,
    /// Messages from a source that is neither the autopilot nor the load tracker.
    pub foreign_messages: u64,
    /// State samples refused (NaN, out of order).
    pub rejected_states: u64,
    /// Control steps the core rejected.
    pub rejected_steps: u64,
    /// Times the bridge went passive because the autopilot left OFFBOARD/GUIDED.
    pub disengagements: u64,
    /// Whether the autopilot ever engaged.
    pub engaged_once: bool,
    /// Datagrams the kernel dropped at the bridge's socket because its receive buffer was full (a
    /// flood), while the bridge ran: the socket's buffer is the bridge's only intake queue. Counted
    /// for a `udpin` link on a fixed port (Linux); none where the kernel cannot say.
    pub kernel_drops: Option<u64>,
    /// Unsigned PARAM_SET and commands to the bridge refused because signing is on.
    pub unsigned_refused: u64,
    /// Frames with a good CRC whose payload did not parse.
    pub malformed_frames: u64,
    /// Fixed-rate control ticks that came more than one period late.
    pub missed_deadlines: u64,
    /// Position targets taken.
    pub targets_taken: u64,
    /// Position targets refused (frame, mask, distance, not engaged, NaN).
    pub targets_refused: u64,
    /// Times the force estimate passed its bound and froze the admittance filter.
    pub admittance_freezes: u64,
    /// Messages the bridge takes (COMMAND_ACK, TIMESYNC) addressed to another system or component,
    /// dropped.
    #[serde(default)]
    pub wrong_target: u64,
}

/// What the health line reports, since the last one.
#[derive(Debug, Default, Clone, Copy)]
pub struct LinkHealth {
    /// Vehicle states taken.
    pub vehicle_samples: u64,
    /// Load states taken.
    pub load_samples: u64,
    /// Frames and samples dropped (foreign, misaddressed, NaN, out of order).
    pub dropped: u64,
}
