//! What the SITL counted: live ([`Counters`], shared with whoever watches) and at the end
//! ([`SitlReport`]).

use crate::faults::FaultCounts;
use serde::Serialize;
use std::sync::atomic::{AtomicU64, Ordering};

/// What the SITL dropped or refused, live (tests and logs read it).
#[derive(Debug, Default)]
pub struct Counters {
    /// Datagrams received.
    pub datagrams: AtomicU64,
    /// Frames parsed.
    pub frames: AtomicU64,
    /// Bytes that were no valid frame (noise, corruption, unknown message ids).
    pub garbage_bytes: AtomicU64,
    /// CRC-valid frames whose payload did not parse.
    pub malformed: AtomicU64,
    /// Frames addressed to another system or component.
    pub wrong_target: AtomicU64,
    /// Attitude setpoints refused (NaN, bad quaternion, THROTTLE_IGNORE, ...).
    pub rejected_setpoints: AtomicU64,
    /// Attitude setpoints accepted.
    pub accepted_setpoints: AtomicU64,
    /// Commands answered.
    pub commands: AtomicU64,
    /// Datagrams that could not be sent (socket buffer full).
    pub send_failures: AtomicU64,
}

/// A snapshot of the counters, and what the fault injection did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SitlReport {
    /// Sim time reached, s.
    pub sim_time_s: f64,
    /// Wall time at the sim clock's last look at it, s.
    pub wall_time_s: f64,
    /// Wall time that the sim clock let slip because the machine could not keep up, s: sim time
    /// is `(wall_time_s - slipped_wall_s) × speedup`, less the lag still to catch up.
    pub slipped_wall_s: f64,
    /// Datagrams received.
    pub datagrams: u64,
    /// Frames parsed.
    pub frames: u64,
    /// Bytes that were no valid frame.
    pub garbage_bytes: u64,
    /// Frames whose payload did not parse.
    pub malformed: u64,
    /// Frames for another system or component.
    pub wrong_target: u64,
    /// Attitude setpoints refused.
    pub rejected_setpoints: u64,
    /// Attitude setpoints accepted.
    pub accepted_setpoints: u64,
    /// Commands answered.
    pub commands: u64,
    /// Datagrams that could not be sent.
    pub send_failures: u64,
    /// Faults injected, per link and direction.
    pub faults: Vec<(String, FaultCounts)>,
}

impl Counters {
    pub(super) fn report(&self) -> SitlReport {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        SitlReport {
            datagrams: g(&self.datagrams),
            frames: g(&self.frames),
            garbage_bytes: g(&self.garbage_bytes),
            malformed: g(&self.malformed),
            wrong_target: g(&self.wrong_target),
            rejected_setpoints: g(&self.rejected_setpoints),
            accepted_setpoints: g(&self.accepted_setpoints),
            commands: g(&self.commands),
            send_failures: g(&self.send_failures),
            ..Default::default()
        }
    }
}

pub(super) fn bump(a: &AtomicU64, n: u64) {
    a.fetch_add(n, Ordering::Relaxed);
}
