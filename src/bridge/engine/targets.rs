//! The load's reference: where the load should be at each instant. From engagement on it starts
//! where the load hung then (the origin), and follows the sim scenario's hover-then-circle, the
//! trajectory file's waypoints each at its own time, or the position targets
//! (SET_POSITION_TARGET_LOCAL_NED) sent to the bridge, moved to smoothly within the configured
//! speed and acceleration ([`TargetFollower`]).
//!
//! It owns the origin, the follower and the next waypoint; passive, they start again.

use super::super::config::{BridgeConfig, ReferenceKind};
use crate::wire::dialect::*;
use slungload_core::flat::FlatReference;
use slungload_core::smooth_move::{MotionLimits, TargetFollower};
use slungload_core::Vec3;

/// The reference's state since engagement.
#[derive(Debug, Default)]
pub(super) struct Reference {
    /// Load position and autopilot time at engagement.
    origin: Option<(Vec3, f64)>,
    /// The reference while it is made of targets and waypoints (`hold`, `file`).
    follower: Option<TargetFollower>,
    /// The next waypoint of the trajectory file (its length once a target has ended the file).
    next_waypoint: usize,
}

impl Reference {
    /// Passive: the reference starts from scratch, to hold the load where it is at engagement.
    pub fn restart(&mut self) {
        self.origin = None;
        self.follower = None;
        self.next_waypoint = 0;
    }

    /// The load's reference at `now`, heading `yaw_rad`; the first call after engagement fixes
    /// its origin at `load_position`.
    pub fn at(
        &mut self,
        now: f64,
        load_position: Vec3,
        yaw_rad: f64,
        config: &BridgeConfig,
    ) -> FlatReference {
        let (origin, t0) = *self.origin.get_or_insert((load_position, now));
        let limits = MotionLimits {
            max_speed_mps: config.targets.max_speed_mps,
            max_acceleration_mps2: config.targets.max_acceleration_mps2,
        };
        if let (ReferenceKind::Scenario, Some(r)) = (config.reference, config.scenario_reference) {
            let mut sample = r.sample(now - t0);
            sample.position_ned_m += origin - Vec3::from(r.center_ned_m);
            return sample;
        }
        let follower = self
            .follower
            .get_or_insert_with(|| TargetFollower::at_rest(origin, yaw_rad, limits));
        // Each waypoint sets off at its own time, whatever the control loop's phase.
        while let Some(w) = config.waypoints.get(self.next_waypoint) {
            if t0 + w.t > now {
                break;
            }
            let target = origin + Vec3::new(w.x, w.y, w.z);
            if follower.go_to(t0 + w.t, target).is_err() {
                tracing::warn!(
                    waypoint = self.next_waypoint,
                    "waypoint refused: too many moves"
                );
            }
            self.next_waypoint += 1;
        }
        follower.sample(now)
    }

    /// SET_POSITION_TARGET_LOCAL_NED to the bridge: a new target for the load, in the local NED
    /// frame (`MAV_FRAME_LOCAL_NED`) or as an offset from the current target
    /// (`MAV_FRAME_LOCAL_OFFSET_NED`). Only the position is used: the smooth move makes velocity,
    /// acceleration and their derivatives. Taken only `engaged`, with the last step at autopilot
    /// time `last_step_s` and the load at `load` (none if unknown); `Err` says why not.
    pub fn position_target(
        &mut self,
        t: &SET_POSITION_TARGET_LOCAL_NED_DATA,
        engaged: bool,
        last_step_s: Option<f64>,
        load: Option<Vec3>,
        config: &BridgeConfig,
    ) -> Result<(), &'static str> {
        let ignored = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE;
        if t.type_mask.intersects(ignored) {
            return Err("position must be set");
        }
        let position = Vec3::new(t.x.into(), t.y.into(), t.z.into());
        if !position.iter().all(|x| x.is_finite()) {
            return Err("not finite");
        }
        if config.reference == ReferenceKind::Scenario {
            return Err("reference is the scenario");
        }
        if !engaged {
            return Err("not engaged");
        }
        let (Some(follower), Some(now)) = (self.follower.as_mut(), last_step_s) else {
            return Err("not engaged");
        };
        let target = match t.coordinate_frame {
            MavFrame::MAV_FRAME_LOCAL_NED => position,
            MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => follower.target_ned_m() + position,
            _ => return Err("frame must be LOCAL_NED or LOCAL_OFFSET_NED"),
        };
        if load.is_none_or(|p| (target - p).norm() > config.targets.max_distance_m) {
            return Err("too far from the load");
        }
        let arrival_s = follower
            .go_to(now, target)
            .map_err(|_| "too many moves under way")?;
        // A target ends the trajectory file's waypoints.
        self.next_waypoint = config.waypoints.len();
        tracing::info!(
            target = ?target.as_slice(),
            arrive_in_s = arrival_s - now,
            "new load target"
        );
        Ok(())
    }
}
