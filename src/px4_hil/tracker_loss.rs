//! The load tracker lost (or offset) in OFFBOARD on the real PX4: the fault, the bridge's hold
//! and stream stop, PX4's own failsafe, the operator's re-arm, and what each side did, measured.

use super::setpoints::{read_setpoints, SetpointRow};
use crate::bridge;
use crate::demo::{DemoError, Pilot};
use crate::wire;
use crate::wire::modes::px4 as modes;
use serde::Serialize;
use std::time::Duration;

/// How the load's state goes bad.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LoadFault {
    /// The load tracker falls silent: the load's state goes stale.
    Lost,
    /// The load tracker reports the load this far (NED, m) from where it is: no longer a cable
    /// length from the vehicle.
    Offset([f64; 3]),
}

/// What PX4 and the bridge did when the load's state went bad in OFFBOARD.
#[derive(Debug, Clone, Serialize)]
pub struct TrackerLost {
    /// When the state went bad, PX4's clock, s.
    pub lost_at_s: f64,
    /// Setpoints the bridge sent as a hold after the last good one, and for how long, s.
    pub hold_setpoints: usize,
    pub hold_s: f64,
    /// When the bridge's stream stopped, after the tracker was lost, s.
    pub stream_stopped_after_s: f64,
    /// When PX4 left OFFBOARD, after the last setpoint, s; and the mode it went to.
    pub px4_left_offboard_after_s: Option<f64>,
    pub px4_mode_after: String,
    /// The STATUSTEXTs on PX4's GCS link from the loss on: PX4's, and the bridge's it forwards.
    pub px4_said: Vec<String>,
    /// Setpoints the bridge sent between the tracker's return and the operator's re-arm (none: it
    /// keeps its promise), over how long, s.
    pub setpoints_before_rearm: usize,
    pub waited_before_rearm_s: f64,
    /// Whether PX4 was back in OFFBOARD before the re-arm.
    pub offboard_before_rearm: bool,
    /// Whether PX4 went back to OFFBOARD by itself once the re-armed bridge streamed again, and
    /// after how long, s.
    pub offboard_after_rearm_s: Option<f64>,
}

/// The moments of the tracker's loss, on PX4's clock, s.
pub(super) struct LossEvents {
    lost_at_s: f64,
    left_offboard_at_s: Option<f64>,
    mode_after: u32,
    said: Vec<String>,
    back_at_s: f64,
    offboard_before_rearm: bool,
    rearmed_at_s: f64,
    offboard_after_rearm_at_s: Option<f64>,
}

/// Spoils the load's state in OFFBOARD with `fault` for 4.5 s (the bridge's hold and PX4's failsafe
/// both come within it), brings it back, waits 2 s, then re-arms the bridge as an operator would
/// (MAV_CMD_USER_2 to it, through PX4's forwarding) and watches for 2 s. Short, so that PX4's
/// failsafe (RTL, which lands when it is this near home) has not landed the vehicle by then.
pub(super) async fn spoil_the_load_state(
    pilot: &mut Pilot,
    physics: &crate::lockstep::Physics,
    fault: LoadFault,
    bridge_component: u8,
    wall: impl Fn(f64) -> Duration,
) -> Result<LossEvents, DemoError> {
    let t = |p: &Pilot| f64::from(p.time_ms) * 1e-3;
    let set = |on: bool| match fault {
        LoadFault::Lost => physics.silence_load_tracker(on),
        LoadFault::Offset(d) => {
            physics.offset_load_tracker(on.then(|| slungload_sitl::Vec3::new(d[0], d[1], d[2])))
        }
    };
    tracing::info!(?fault, "the load's state goes bad");
    set(true);
    let lost_at_s = t(pilot);
    let texts_before = pilot.statustexts.len();
    let mut left_offboard_at_s = None;
    while t(pilot) < lost_at_s + 4.5 {
        pilot.wait_sim(0.05, wall(0.05)).await?;
        if left_offboard_at_s.is_none() && pilot.custom_mode != modes::OFFBOARD {
            left_offboard_at_s = Some(t(pilot));
        }
    }
    let mode_after = pilot.custom_mode;
    tracing::info!(
        mode = modes::name(mode_after),
        "the load's state is good again"
    );
    set(false);
    let back_at_s = t(pilot);
    let mut offboard_before_rearm = false;
    while t(pilot) < back_at_s + 2.0 {
        pilot.wait_sim(0.05, wall(0.05)).await?;
        offboard_before_rearm |= pilot.custom_mode == modes::OFFBOARD;
    }
    tracing::info!("the operator re-arms the bridge (MAV_CMD_USER_2)");
    let rearmed_at_s = t(pilot);
    let system = pilot.target_system;
    pilot
        .send(&wire::command_long(
            system,
            bridge_component,
            bridge::engine::REARM_AUTO_ENGAGE,
            [0.0; 7],
        ))
        .await?;
    let mut offboard_after_rearm_at_s = None;
    while t(pilot) < rearmed_at_s + 2.0 {
        pilot.wait_sim(0.05, wall(0.05)).await?;
        if offboard_after_rearm_at_s.is_none() && pilot.custom_mode == modes::OFFBOARD {
            offboard_after_rearm_at_s = Some(t(pilot));
        }
    }
    let said = pilot.statustexts[texts_before..]
        .iter()
        .map(|(ms, text)| format!("{:.2} s: {text}", f64::from(*ms) * 1e-3 - lost_at_s))
        .collect();
    Ok(LossEvents {
        lost_at_s,
        left_offboard_at_s,
        mode_after,
        said,
        back_at_s,
        offboard_before_rearm,
        rearmed_at_s,
        offboard_after_rearm_at_s,
    })
}

impl LossEvents {
    /// The bridge's side, from its setpoints.csv.
    pub(super) fn measure(self, out: &std::path::Path) -> Result<TrackerLost, DemoError> {
        let rows = read_setpoints(out)?;
        let during = |from: f64, to: f64| {
            rows.iter()
                .filter(move |r| r.autopilot_time_s >= from && r.autopilot_time_s < to)
        };
        let holds: Vec<&SetpointRow> = during(self.lost_at_s, self.back_at_s)
            .filter(|r| r.mode.starts_with("hold"))
            .collect();
        let last = during(self.lost_at_s - 1.0, self.back_at_s)
            .next_back()
            .map_or(self.lost_at_s, |r| r.autopilot_time_s);
        let hold_s = match (holds.first(), holds.last()) {
            (Some(a), Some(b)) => b.autopilot_time_s - a.autopilot_time_s,
            _ => 0.0,
        };
        Ok(TrackerLost {
            lost_at_s: self.lost_at_s,
            hold_setpoints: holds.len(),
            hold_s,
            stream_stopped_after_s: last - self.lost_at_s,
            px4_left_offboard_after_s: self.left_offboard_at_s.map(|t| t - last),
            px4_mode_after: modes::name(self.mode_after),
            px4_said: self.said,
            setpoints_before_rearm: during(self.back_at_s, self.rearmed_at_s).count(),
            waited_before_rearm_s: self.rearmed_at_s - self.back_at_s,
            offboard_before_rearm: self.offboard_before_rearm,
            offboard_after_rearm_s: self
                .offboard_after_rearm_at_s
                .map(|t| t - self.rearmed_at_s),
        })
    }
}
