//! Reference trajectories for the load, with exact derivatives up to snap.

use crate::flat::FlatReference;
use crate::jet::{smooth_step, Jet};
use crate::Vec3;
use serde::{Deserialize, Serialize};

/// Hover at a point, then a horizontal circle about it whose radius grows from zero by a smooth step.
///
/// Blending the *radius* keeps the reference at rest at the start of the blend and makes every
/// derivative up to snap continuous (the smooth step is flat to 4th order at both ends).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoverThenCircle {
    /// Hover point and circle centre, NED, m.
    pub center_ned_m: [f64; 3],
    /// Circle radius, m.
    pub radius_m: f64,
    /// Circle period, s (positive: clockwise seen from above, north towards east).
    pub period_s: f64,
    /// Time at which the circle starts to blend in, s.
    pub hover_s: f64,
    /// Duration of the radius blend, s.
    pub blend_s: f64,
    /// Vehicle heading, rad.
    #[serde(default)]
    pub yaw_rad: f64,
}

impl HoverThenCircle {
    /// The reference at time `t_s` (s since the start of the scenario).
    pub fn sample(&self, t_s: f64) -> FlatReference {
        let c = Vec3::from(self.center_ned_m);
        if t_s <= self.hover_s || self.radius_m == 0.0 {
            return FlatReference::hold(c, self.yaw_rad);
        }
        let omega = 2.0 * core::f64::consts::PI / self.period_s;
        let radius = smooth_step(t_s, self.hover_s, self.blend_s) * self.radius_m;
        let (sin, cos) = Jet::linear(-omega * self.hover_s, omega, t_s).sin_cos_of_linear();
        let (x, y) = (radius * cos, radius * sin);
        let d = |k: usize| Vec3::new(x.0[k], y.0[k], 0.0);
        FlatReference {
            position_ned_m: c + d(0),
            velocity_ned_mps: d(1),
            acceleration_ned_mps2: d(2),
            jerk_ned_mps3: d(3),
            snap_ned_mps4: d(4),
            yaw_rad: self.yaw_rad,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> HoverThenCircle {
        HoverThenCircle {
            center_ned_m: [0.0, 0.0, -3.0],
            radius_m: 1.0,
            period_s: 15.0,
            hover_s: 3.0,
            blend_s: 4.0,
            yaw_rad: 0.0,
        }
    }

    #[test]
    fn hovers_then_circles_at_the_radius() {
        let r = paper();
        assert_eq!(r.sample(1.0).position_ned_m, Vec3::new(0.0, 0.0, -3.0));
        let p = r.sample(20.0).position_ned_m - Vec3::new(0.0, 0.0, -3.0);
        assert!((p.norm() - 1.0).abs() < 1e-12);
        let v = r.sample(20.0).velocity_ned_mps.norm();
        assert!((v - 2.0 * core::f64::consts::PI / 15.0).abs() < 1e-12);
    }

    #[test]
    fn derivatives_are_continuous_across_the_blend() {
        let r = paper();
        let h = 1e-6;
        for t in [3.0, 7.0] {
            let (a, b) = (r.sample(t - h), r.sample(t + h));
            assert!(
                (a.snap_ned_mps4 - b.snap_ned_mps4).norm() < 1e-3,
                "snap jumps at {t}"
            );
            assert!((a.jerk_ned_mps3 - b.jerk_ned_mps3).norm() < 1e-4);
        }
    }

    #[test]
    fn velocity_is_the_derivative_of_position() {
        let r = paper();
        let h = 1e-5;
        for t in [4.0, 5.5, 12.0] {
            let fd = (r.sample(t + h).position_ned_m - r.sample(t - h).position_ned_m) / (2.0 * h);
            assert!((fd - r.sample(t).velocity_ned_mps).norm() < 1e-8);
            let fd_snap =
                (r.sample(t + h).jerk_ned_mps3 - r.sample(t - h).jerk_ned_mps3) / (2.0 * h);
            assert!((fd_snap - r.sample(t).snap_ned_mps4).norm() < 1e-6);
        }
    }
}
