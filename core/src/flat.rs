//! The reduced, flat-output model shared by a multirotor (eq. 5-6) and the load (eq. 7-8).
//!
//! Both are a point mass `m` pushed by a thrust `T` along the *negative* of a unit axis `r`,
//! whose direction is a double integrator on the sphere:
//!
//! ```text
//! dp/dt = v,   dv/dt = g e3 - (T/m) r + F/m,   dr/dt = W x r,   dW/dt = tau   (W . r = 0)
//! ```
//!
//! For the vehicle `r = R e3`; for the load `r = q` and `T = T_L`. A [`FlightController`]
//! written for this model therefore flies either.
//!
//! [`FlightController`]: crate::flight_controller::FlightController

use crate::math::reject;
use crate::{Vec3, E3};

/// State of the reduced model, NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ReducedState {
    /// Position, m.
    pub position_ned_m: Vec3,
    /// Velocity, m/s.
    pub velocity_ned_mps: Vec3,
    /// Unit thrust axis `r` (the thrust force is `-T r`).
    pub axis_ned: Vec3,
    /// Angular velocity of the axis `W`, rad/s, orthogonal to `axis_ned`.
    pub axis_rate_ned_radps: Vec3,
}

/// A flat-output reference: position and its derivatives up to snap (NED), and a yaw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FlatReference {
    /// Position, m.
    pub position_ned_m: Vec3,
    /// Velocity, m/s.
    pub velocity_ned_mps: Vec3,
    /// Acceleration, m/s^2.
    pub acceleration_ned_mps2: Vec3,
    /// Jerk, m/s^3.
    pub jerk_ned_mps3: Vec3,
    /// Snap, m/s^4.
    pub snap_ned_mps4: Vec3,
    /// Heading of the vehicle, rad from north towards east.
    pub yaw_rad: f64,
}

impl FlatReference {
    /// Holding still at `position_ned_m`.
    pub fn hold(position_ned_m: Vec3, yaw_rad: f64) -> Self {
        Self {
            position_ned_m,
            velocity_ned_mps: Vec3::zeros(),
            acceleration_ned_mps2: Vec3::zeros(),
            jerk_ned_mps3: Vec3::zeros(),
            snap_ned_mps4: Vec3::zeros(),
            yaw_rad,
        }
    }

    /// This reference shifted by `offset` and its derivatives `[p, v, a, j, s]` (the admittance filter's).
    pub fn shifted(&self, offset: &[Vec3; 5]) -> Self {
        Self {
            position_ned_m: self.position_ned_m + offset[0],
            velocity_ned_mps: self.velocity_ned_mps + offset[1],
            acceleration_ned_mps2: self.acceleration_ned_mps2 + offset[2],
            jerk_ned_mps3: self.jerk_ned_mps3 + offset[3],
            snap_ned_mps4: self.snap_ned_mps4 + offset[4],
            yaw_rad: self.yaw_rad,
        }
    }

    /// Checks that every field is finite.
    pub fn is_finite(&self) -> bool {
        [
            &self.position_ned_m,
            &self.velocity_ned_mps,
            &self.acceleration_ned_mps2,
            &self.jerk_ned_mps3,
            &self.snap_ned_mps4,
        ]
        .iter()
        .all(|v| crate::math::is_finite(v))
            && self.yaw_rad.is_finite()
    }
}

/// The desired thrust axis of the reference, and its angular velocity and acceleration, from flatness.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisFeedForward {
    /// Unit desired axis.
    pub axis_ned: Vec3,
    /// `W_d = r_d x dr_d/dt`, rad/s.
    pub rate_ned_radps: Vec3,
    /// `dW_d/dt = r_d x d2r_d/dt2`, rad/s^2.
    pub accel_ned_radps2: Vec3,
}

/// Axis feed-forward from the reference alone, for a body of mass `m` under a constant known force `F`.
///
/// The desired thrust vector is `f = m (g e3 - a_d) + F`, so `df/dt = -m j_d` and
/// `d2f/dt2 = -m s_d` (the known force is taken as constant over the step; its own rate is not
/// measurable). With `n = f/|f|`, `s = |f|`: `dn = (df - n ds)/s` with `ds = n.df`, and
/// `d2n = (d2f - 2 dn ds - n d2s)/s` with `d2s = dn.df + n.d2f`. The feedback part of the desired
/// axis is left to the attitude loop's gains, as in Mellinger & Kumar's and PX4's controllers.
pub fn axis_feed_forward(
    reference: &FlatReference,
    mass_kg: f64,
    gravity_mps2: f64,
    known_force_ned_n: &Vec3,
) -> AxisFeedForward {
    let f = (E3 * gravity_mps2 - reference.acceleration_ned_mps2) * mass_kg + known_force_ned_n;
    let df = -reference.jerk_ned_mps3 * mass_kg;
    let d2f = -reference.snap_ned_mps4 * mass_kg;
    let s = f.norm().max(1e-6);
    let n = f / s;
    let ds = n.dot(&df);
    let dn = (df - n * ds) / s;
    let d2s = dn.dot(&df) + n.dot(&d2f);
    let d2n = (d2f - dn * (2.0 * ds) - n * d2s) / s;
    AxisFeedForward {
        axis_ned: n,
        rate_ned_radps: n.cross(&dn),
        accel_ned_radps2: reject(&n.cross(&d2n), &n),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The feed-forward rate is the true rate of the reference's axis: compare with finite differences
    /// along a circle.
    #[test]
    fn feed_forward_matches_finite_differences_on_a_circle() {
        let w = 1.3;
        let reference_at = |t: f64| {
            let (s, c) = (w * t).sin_cos();
            let r = 2.0;
            FlatReference {
                position_ned_m: Vec3::new(r * c, r * s, 0.0),
                velocity_ned_mps: Vec3::new(-r * w * s, r * w * c, 0.0),
                acceleration_ned_mps2: Vec3::new(-r * w * w * c, -r * w * w * s, 0.0),
                jerk_ned_mps3: Vec3::new(r * w.powi(3) * s, -r * w.powi(3) * c, 0.0),
                snap_ned_mps4: Vec3::new(r * w.powi(4) * c, r * w.powi(4) * s, 0.0),
                yaw_rad: 0.0,
            }
        };
        let ff =
            |t: f64| axis_feed_forward(&reference_at(t), 1.0, 9.81, &Vec3::new(0.3, -0.2, 0.1));
        let (t, h) = (0.7, 1e-5);
        let axis_dot = (ff(t + h).axis_ned - ff(t - h).axis_ned) / (2.0 * h);
        let rate_dot = (ff(t + h).rate_ned_radps - ff(t - h).rate_ned_radps) / (2.0 * h);
        let now = ff(t);
        assert!((now.rate_ned_radps.cross(&now.axis_ned) - axis_dot).norm() < 1e-6);
        assert!(
            (now.accel_ned_radps2 - rate_dot).norm() < 1e-5,
            "{} vs {}",
            now.accel_ned_radps2,
            rate_dot
        );
        assert!(
            now.rate_ned_radps.norm() > 0.1,
            "the test must exercise a moving axis"
        );
    }
}
