//! Whether the load tracker's frame is the EKF's: a check on the absolute form of the load state
//! (motion capture), before the bridge flies. Pure.
//!
//! A motion-capture frame whose origin is shifted from the EKF's, or yawed about an origin away
//! from the vehicle, puts every load sample off by the same vector. A shift of up to
//! `failsafe.cable_length_tolerance_m` even keeps the vehicle-load distance plausible: 0.5 m
//! sideways under a 1.2 m cable reads as 1.3 m. But a load that hangs at rest under a vehicle at
//! rest hangs straight down, so its offset from there is the frames' offset. The check takes its mean
//! over such moments, before engagement, when no one is meant to push the load.
//!
//! Once engaged it is not run: a steady push (the product's purpose) tilts the cable the same way.

use slungload_core::Vec3;

/// Still: the vehicle slower than this, and the load no faster relative to it, m/s.
pub const STILL_MPS: f64 = 0.2;
/// A verdict needs this long of still samples, s; it is on their mean.
pub const SETTLE_S: f64 = 2.0;
/// Frames disagree when the load's average offset from hanging straight down is larger than this,
/// m. Under a 1.2 m cable it is a cable 7 deg from vertical at rest: 1.2 N of steady side force on
/// a 1 kg load, which no room with motion capture has.
pub const MAX_OFFSET_M: f64 = 0.15;

/// The check.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameCheck {
    cable_length_m: f64,
    taut_tolerance_m: f64,
    /// The still samples' offsets, each weighted by its time, NED, m s.
    offset_sum_ned_ms: Vec3,
    still_s: f64,
    last_t_s: Option<f64>,
    verdict: Option<Vec3>,
}

impl FrameCheck {
    /// A check for a cable of `cable_length_m`, judged only while the load is within
    /// `taut_tolerance_m` of a cable length away (not lying on the ground beside the vehicle).
    pub fn new(cable_length_m: f64, taut_tolerance_m: f64) -> Self {
        Self {
            cable_length_m,
            taut_tolerance_m,
            offset_sum_ned_ms: Vec3::zeros(),
            still_s: 0.0,
            last_t_s: None,
            verdict: None,
        }
    }

    /// One absolute load sample at `t_s` (autopilot time), with the vehicle at the same instant.
    pub fn sample(
        &mut self,
        t_s: f64,
        vehicle_position_ned_m: &Vec3,
        vehicle_velocity_ned_mps: &Vec3,
        load_position_ned_m: &Vec3,
        load_velocity_ned_mps: &Vec3,
    ) {
        let dt = self
            .last_t_s
            .replace(t_s)
            .map_or(0.0, |last| (t_s - last).clamp(0.0, 0.1));
        let still = vehicle_velocity_ned_mps.norm() < STILL_MPS
            && (load_velocity_ned_mps - vehicle_velocity_ned_mps).norm() < STILL_MPS;
        let distance = (load_position_ned_m - vehicle_position_ned_m).norm();
        let taut = (distance - self.cable_length_m).abs() <= self.taut_tolerance_m;
        if !still || !taut || dt == 0.0 {
            return;
        }
        let hanging = vehicle_position_ned_m + Vec3::new(0.0, 0.0, self.cable_length_m);
        let offset = load_position_ned_m - hanging;
        self.still_s += dt;
        self.offset_sum_ned_ms += offset * dt;
        if self.still_s < SETTLE_S {
            return;
        }
        let mean = self.offset_sum_ned_ms / self.still_s;
        let horizontal = Vec3::new(mean.x, mean.y, 0.0);
        // Clears only well inside the bound: the verdict does not flicker on its edge.
        if horizontal.norm() > MAX_OFFSET_M {
            self.verdict = Some(mean);
        } else if horizontal.norm() < 0.5 * MAX_OFFSET_M {
            self.verdict = None;
        }
    }

    /// The frames' offset measured (tracker minus EKF, NED, m), when they disagree.
    pub fn disagreement(&self) -> Option<Vec3> {
        self.verdict
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hover(check: &mut FrameCheck, seconds: f64, load_offset: Vec3, vehicle_speed: f64) {
        let vehicle = Vec3::new(1.0, 2.0, -3.0);
        let v = Vec3::new(vehicle_speed, 0.0, 0.0);
        for i in 0..(seconds * 100.0) as usize {
            let load = vehicle + Vec3::new(0.0, 0.0, 1.2) + load_offset;
            check.sample(i as f64 * 0.01, &vehicle, &v, &load, &v);
        }
    }

    #[test]
    fn a_shifted_origin_is_named_once_the_load_has_hung_still() {
        let mut check = FrameCheck::new(1.2, 0.3);
        let shift = Vec3::new(0.5, -0.1, 0.0);
        hover(&mut check, 1.5, shift, 0.0);
        assert_eq!(check.disagreement(), None, "not yet settled");
        hover(&mut check, 3.0, shift, 0.0);
        let measured = check.disagreement().unwrap();
        assert!((measured - shift).norm() < 0.02, "{measured}");
    }

    #[test]
    fn a_yaw_between_the_frames_shows_away_from_their_common_origin() {
        // Motion capture yawed 10 deg from the EKF's north about their common origin; the vehicle
        // hovers 3.6 m from it. Everything the tracker reports is rotated by -10 deg.
        let yaw = slungload_core::Quat::from_axis_angle(&Vec3::z_axis(), 10f64.to_radians());
        let vehicle = Vec3::new(3.0, 2.0, -3.0);
        let load = vehicle + Vec3::new(0.0, 0.0, 1.2);
        let reported = yaw.inverse() * load;
        let mut check = FrameCheck::new(1.2, 0.3);
        for i in 0..300 {
            check.sample(
                i as f64 * 0.01,
                &vehicle,
                &Vec3::zeros(),
                &reported,
                &Vec3::zeros(),
            );
        }
        let measured = check.disagreement().unwrap();
        assert!((measured - (reported - load)).norm() < 1e-9, "{measured}");
        assert!(measured.norm() > 0.6, "10 deg at 3.6 m: {measured}");
    }

    #[test]
    fn frames_that_agree_pass_and_a_moving_vehicle_is_not_judged() {
        let mut check = FrameCheck::new(1.2, 0.3);
        hover(&mut check, 5.0, Vec3::new(0.05, 0.0, 0.02), 0.0);
        assert_eq!(check.disagreement(), None);
        let mut moving = FrameCheck::new(1.2, 0.3);
        hover(&mut moving, 5.0, Vec3::new(0.5, 0.0, 0.0), 1.0);
        assert_eq!(
            moving.disagreement(),
            None,
            "a swinging load is not a frame"
        );
        // On the ground, the load lying beside the vehicle: the cable is slack, nothing is judged.
        let mut landed = FrameCheck::new(1.2, 0.3);
        hover(&mut landed, 5.0, Vec3::new(0.3, 0.0, -1.2), 0.0);
        assert_eq!(landed.disagreement(), None);
    }
}
