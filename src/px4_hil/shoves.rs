//! Two shoves on the load in OFFBOARD, harder than the pushes the bridge complies with, for the rows
//! of the safety table that the load's own physics trips:
//! - the load lifted by more than its weight: its cable goes slack, and it swings up beside and over
//!   the vehicle. The bridge holds the vehicle (for a slack cable, a cable far from vertical, a load
//!   nearer than a cable length: whichever comes first), then flies again;
//! - a shove beyond the force estimate's bound ([`FREEZE_BOUND_N`] in this flight): the admittance
//!   filter freezes, so the compliant target cannot run away.
//!
//! PX4 must stay in OFFBOARD through both: neither stops the stream.

use super::setpoints::read_setpoints;
use crate::demo::{DemoError, Pilot};
use crate::lockstep::Physics;
use crate::output;
use crate::record::Row;
use crate::wire::modes::px4 as modes;
use serde::Serialize;
use slungload_sitl::{Quat, Vec3};
use std::path::Path;
use std::time::Duration;

/// The lift: up, NED, N. More than the 1 kg load's weight less the 2 N slack threshold.
const LIFT_NED_N: [f64; 3] = [0.0, 0.0, -9.0];
/// How long the lift lasts, s: short of the 2 s a hold may run before the stream stops.
const LIFT_S: f64 = 1.0;
/// The bound on the force estimate in this flight, N: lower than the configs' 10 N, so that a shove
/// beyond it leaves the cable within the bridge's 60° of vertical. (11 N on the 1 kg load swings the
/// cable out to 90°: the bridge holds for the cable's angle, and the freeze is not what is seen.)
pub const FREEZE_BOUND_N: f64 = 6.0;
/// The shove: north, N, beyond [`FREEZE_BOUND_N`] (a static cable angle of 37°).
const SHOVE_NED_N: [f64; 3] = [7.5, 0.0, 0.0];
/// How long the shove lasts, s.
const SHOVE_S: f64 = 2.0;
/// How long each is watched from its start, s.
const WATCH_S: f64 = 4.0;

/// When the shoves came, on PX4's clock, s, and whether PX4 stayed in OFFBOARD through them.
pub(super) struct ShoveEvents {
    lift_at_s: f64,
    shove_at_s: f64,
    end_s: f64,
    px4_modes_seen: Vec<u32>,
}

/// What the bridge and PX4 did when the load was lifted and shoved.
#[derive(Debug, Clone, Serialize)]
pub struct Shoved {
    /// The lift: force NED, N, and for how long, s.
    pub lift_ned_n: [f64; 3],
    pub lift_s: f64,
    /// The holds while the lift was watched, in the order they began: reason, its first setpoint
    /// after the lift began, s, and its setpoints.
    pub lift_holds: Vec<(String, f64, usize)>,
    /// The first engaged setpoint after the last hold, after the lift ended, s.
    pub flew_again_after_lift_s: Option<f64>,
    /// The vehicle's largest loss of height while the lift was watched, m (truth).
    pub height_lost_m: f64,
    /// The longest gap between two setpoints while the shoves were watched, s (a stopped stream
    /// would show as one as long as the rest of the watch).
    pub longest_setpoint_gap_s: f64,
    /// The shove: force NED, N, and for how long, s.
    pub shove_ned_n: [f64; 3],
    pub shove_s: f64,
    /// The bridge's steps with `|f_hat|` above its bound during the shove, and from the first to
    /// the last, s.
    pub frozen_steps: usize,
    pub frozen_s: f64,
    /// The largest move of the compliant offset `p_des - p_ref` from one frozen step to the next,
    /// m (the reference itself moves on), and how far the offset was from zero when the freeze
    /// began, m.
    pub offset_moved_while_frozen_m: f64,
    pub compliant_offset_at_freeze_m: f64,
    /// The largest tilt of the bridge's setpoints, and of the vehicle, during the shove, deg (the
    /// core's limit is 35°).
    pub max_setpoint_tilt_deg: f64,
    pub max_tilt_deg: f64,
    /// PX4's modes seen through both, by name.
    pub px4_modes: Vec<String>,
}

/// Lifts the load, watches, then shoves it, watches: all in OFFBOARD.
pub(super) async fn shove_the_load(
    pilot: &mut Pilot,
    physics: &Physics,
    wall: impl Fn(f64) -> Duration,
) -> Result<ShoveEvents, DemoError> {
    let mut px4_modes_seen = vec![pilot.custom_mode];
    let lift_at_s = push_and_watch(
        pilot,
        physics,
        LIFT_NED_N,
        LIFT_S,
        &wall,
        &mut px4_modes_seen,
    )
    .await?;
    let shove_at_s = push_and_watch(
        pilot,
        physics,
        SHOVE_NED_N,
        SHOVE_S,
        &wall,
        &mut px4_modes_seen,
    )
    .await?;
    Ok(ShoveEvents {
        lift_at_s,
        shove_at_s,
        end_s: pilot_time_s(pilot),
        px4_modes_seen,
    })
}

fn pilot_time_s(pilot: &Pilot) -> f64 {
    f64::from(pilot.time_ms) * 1e-3
}

/// Pushes the load with `force` for `duration_s` and watches PX4's mode for [`WATCH_S`]; returns
/// when the push began, PX4's clock, s.
async fn push_and_watch(
    pilot: &mut Pilot,
    physics: &Physics,
    force: [f64; 3],
    duration_s: f64,
    wall: &impl Fn(f64) -> Duration,
    modes_seen: &mut Vec<u32>,
) -> Result<f64, DemoError> {
    tracing::info!(?force, duration_s, "a shove on the load");
    physics.push_load(Vec3::new(force[0], force[1], force[2]), duration_s);
    let at = pilot_time_s(pilot);
    while pilot_time_s(pilot) < at + WATCH_S {
        pilot.wait_sim(0.05, wall(0.05)).await?;
        if modes_seen.last() != Some(&pilot.custom_mode) {
            modes_seen.push(pilot.custom_mode);
        }
    }
    Ok(at)
}

impl ShoveEvents {
    /// The bridge's side, from its setpoints.csv and state.csv in `out/bridge`, and the vehicle's
    /// height from the truth in `out/sitl`, with the bridge's freeze bound `max_force_estimate_n`;
    /// PX4's clock is the physics' plus `clock_offset_s`.
    pub(super) fn measure(
        self,
        out: &Path,
        max_force_estimate_n: f64,
        clock_offset_s: f64,
    ) -> Result<Shoved, DemoError> {
        let setpoints = read_setpoints(out)?;
        let during = |from: f64, to: f64| {
            setpoints
                .iter()
                .filter(move |r| r.autopilot_time_s >= from && r.autopilot_time_s < to)
        };
        let lifted = (self.lift_at_s, self.shove_at_s);
        let mut lift_holds: Vec<(String, f64, usize)> = Vec::new();
        for r in during(lifted.0, lifted.1).filter(|r| r.mode.starts_with("hold")) {
            let reason = r.mode.trim_start_matches("hold: ");
            match lift_holds.iter_mut().find(|(name, ..)| name == reason) {
                Some((_, _, n)) => *n += 1,
                None => lift_holds.push((reason.into(), r.autopilot_time_s - self.lift_at_s, 1)),
            }
        }
        let lift_end_s = self.lift_at_s + LIFT_S;
        let last_hold = during(lifted.0, lifted.1)
            .rfind(|r| r.mode.starts_with("hold"))
            .map(|r| r.autopilot_time_s);
        let flew_again_after_lift_s = last_hold.and_then(|last| {
            during(last, lifted.1)
                .find(|r| r.mode == "engaged")
                .map(|r| r.autopilot_time_s - lift_end_s)
        });
        let times: Vec<f64> = during(self.lift_at_s, self.end_s)
            .map(|r| r.autopilot_time_s)
            .collect();
        let longest_setpoint_gap_s = times.windows(2).map(|w| w[1] - w[0]).fold(0.0, f64::max);

        // Truth is on the physics' clock; the bridge's rows on PX4's.
        let truth = output::read_state_csv(&out.join("sitl/state.csv"))?;
        let in_lift =
            |r: &&Row| r.t + clock_offset_s >= lifted.0 && r.t + clock_offset_s < lifted.1;
        let heights: Vec<f64> = truth.iter().filter(in_lift).map(|r| r.p_v_z).collect();
        let height_lost_m = heights
            .first()
            .map_or(0.0, |z0| heights.iter().map(|z| z - z0).fold(0.0, f64::max));

        let rows = output::read_state_csv(&out.join("bridge/state.csv"))?;
        let shoved: Vec<&Row> = rows
            .iter()
            .filter(|r| r.t >= self.shove_at_s && r.t < self.end_s)
            .collect();
        let frozen_at = |r: &Row| {
            r.force_estimate()
                .is_some_and(|f| f.norm() > max_force_estimate_n)
        };
        let offset = |r: &Row| Some(r.desired()? - r.reference()?);
        let frozen: Vec<&Row> = shoved.iter().copied().filter(|r| frozen_at(r)).collect();
        let (mut offset_at_freeze, mut frozen_s) = (0.0, 0.0);
        if let (Some(first), Some(last)) = (frozen.first(), frozen.last()) {
            frozen_s = last.t - first.t;
            offset_at_freeze = offset(first).map_or(0.0, |o| o.norm());
        }
        // The step that sees the bound first still runs unfrozen (the freeze acts from the next),
        // so the offset must stand between two steps that both saw it beyond the bound.
        let moved = shoved
            .windows(2)
            .filter(|w| frozen_at(w[0]) && frozen_at(w[1]))
            .filter_map(|w| Some((offset(w[1])? - offset(w[0])?).norm()))
            .fold(0.0, f64::max);
        let tilt_deg = |q: Quat| (q * Vec3::z()).z.clamp(-1.0, 1.0).acos().to_degrees();
        let max_of = |f: &dyn Fn(&Row) -> f64| shoved.iter().map(|r| f(r)).fold(0.0, f64::max);
        Ok(Shoved {
            lift_ned_n: LIFT_NED_N,
            lift_s: LIFT_S,
            lift_holds,
            flew_again_after_lift_s,
            height_lost_m,
            longest_setpoint_gap_s,
            shove_ned_n: SHOVE_NED_N,
            shove_s: SHOVE_S,
            frozen_steps: frozen.len(),
            frozen_s,
            offset_moved_while_frozen_m: moved,
            compliant_offset_at_freeze_m: offset_at_freeze,
            max_setpoint_tilt_deg: max_of(&|r| tilt_deg(r.setpoint_attitude())),
            max_tilt_deg: max_of(&|r| tilt_deg(r.attitude())),
            px4_modes: self.px4_modes_seen.into_iter().map(modes::name).collect(),
        })
    }
}
