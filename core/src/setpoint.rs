//! From a desired thrust vector to what an autopilot takes: an attitude and a thrust, within limits.

use crate::error::CoreError;
use crate::{Mat3, Quat, Vec3, E3};
use num_traits::Float;
use serde::{Deserialize, Serialize};

/// Output limits of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Limits {
    /// Largest tilt of the body z axis from vertical, rad.
    pub max_tilt_rad: f64,
    /// Smallest thrust commanded, N (keeps the rotors spinning and the cable loaded).
    pub min_thrust_n: f64,
    /// Largest thrust the vehicle can make, N.
    pub max_thrust_n: f64,
}

impl Limits {
    /// Checks the limits' ranges.
    pub fn validate(&self) -> Result<(), CoreError> {
        if !(self.max_tilt_rad > 0.0 && self.max_tilt_rad < core::f64::consts::FRAC_PI_2) {
            return Err(CoreError::InvalidParameter {
                name: "max_tilt_rad",
                reason: "must be in (0, pi/2)",
            });
        }
        if !(self.min_thrust_n >= 0.0
            && self.max_thrust_n > self.min_thrust_n
            && self.max_thrust_n.is_finite())
        {
            return Err(CoreError::InvalidParameter {
                name: "thrust limits",
                reason: "need 0 <= min < max < inf",
            });
        }
        Ok(())
    }
}

/// What goes to the autopilot: body attitude and collective thrust.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSetpoint {
    /// Desired attitude, body FRD to NED.
    pub attitude: Quat,
    /// Desired collective thrust, N.
    pub thrust_n: f64,
    /// `thrust_n` times the desired body z axis: the thrust vector `T r3` actually commanded, NED, N.
    pub thrust_vector_ned_n: Vec3,
    /// True when the tilt or thrust limit changed the request.
    pub saturated: bool,
}

impl AttitudeSetpoint {
    /// Level attitude at `yaw_rad` with `thrust_n`.
    pub fn level(yaw_rad: f64, thrust_n: f64) -> Self {
        Self {
            attitude: attitude_from_axis(&E3, yaw_rad),
            thrust_n,
            thrust_vector_ned_n: E3 * thrust_n,
            saturated: false,
        }
    }
}

/// The attitude whose body z axis is `axis` (unit, NED) and whose heading is `yaw_rad`:
/// the body x axis is the projection of the yaw direction onto the plane orthogonal to `axis`.
pub fn attitude_from_axis(axis: &Vec3, yaw_rad: f64) -> Quat {
    let (s, c) = Float::sin_cos(yaw_rad);
    let y_heading = Vec3::new(-s, c, 0.0);
    // For tilt below 90 deg, y_heading is never parallel to the axis.
    let x_body = y_heading.cross(axis).normalize();
    let y_body = axis.cross(&x_body);
    let m = Mat3::from_columns(&[x_body, y_body, *axis]);
    Quat::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(m))
}

/// Applies the tilt and thrust limits to a desired thrust vector `T r3` (NED, N) and builds the setpoint.
///
/// A tilt beyond the limit is brought back to it keeping the horizontal direction and the thrust's
/// vertical part, which is what holds the vehicle and load up (PX4 gives altitude the same priority).
/// Never returns a non-finite setpoint.
pub fn limit(
    thrust_vector_ned_n: &Vec3,
    yaw_rad: f64,
    limits: &Limits,
) -> Result<AttitudeSetpoint, CoreError> {
    if !crate::math::is_finite(thrust_vector_ned_n) || !yaw_rad.is_finite() {
        return Err(CoreError::NonFiniteOutput);
    }
    let mut saturated = false;
    let mut u = *thrust_vector_ned_n;
    // A thrust vector pointing up (r3 with a negative z part) would need the vehicle upside down.
    let vertical =
        u.z.max(limits.min_thrust_n.max(1e-3) * Float::cos(limits.max_tilt_rad));
    if vertical != u.z {
        saturated = true;
    }
    let horizontal = Vec3::new(u.x, u.y, 0.0);
    let max_horizontal = vertical * Float::tan(limits.max_tilt_rad);
    let h_norm = horizontal.norm();
    let horizontal = if h_norm > max_horizontal {
        saturated = true;
        horizontal * (max_horizontal / h_norm)
    } else {
        horizontal
    };
    u = Vec3::new(horizontal.x, horizontal.y, vertical);
    let norm = u.norm();
    let thrust_n = norm.clamp(limits.min_thrust_n, limits.max_thrust_n);
    if thrust_n != norm {
        saturated = true;
    }
    let axis = u / norm;
    let attitude = attitude_from_axis(&axis, yaw_rad);
    let setpoint = AttitudeSetpoint {
        attitude,
        thrust_n,
        thrust_vector_ned_n: axis * thrust_n,
        saturated,
    };
    if setpoint.attitude.coords.iter().all(|x| x.is_finite()) && thrust_n.is_finite() {
        Ok(setpoint)
    } else {
        Err(CoreError::NonFiniteOutput)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const LIMITS: Limits = Limits {
        max_tilt_rad: 35.0 * core::f64::consts::PI / 180.0,
        min_thrust_n: 2.0,
        max_thrust_n: 60.0,
    };

    proptest! {
        /// Whatever is asked, the setpoint is finite, within the tilt and thrust limits, with the yaw kept.
        #[test]
        fn setpoint_always_within_limits(x in -200.0f64..200.0, y in -200.0f64..200.0, z in -200.0f64..200.0, yaw in -3.1f64..3.1) {
            let sp = limit(&Vec3::new(x, y, z), yaw, &LIMITS).unwrap();
            let axis = sp.attitude * E3;
            let tilt = axis.z.acos();
            prop_assert!(tilt <= LIMITS.max_tilt_rad + 1e-9, "tilt {tilt}");
            prop_assert!(sp.thrust_n >= LIMITS.min_thrust_n - 1e-9 && sp.thrust_n <= LIMITS.max_thrust_n + 1e-9);
            prop_assert!((sp.thrust_vector_ned_n - axis * sp.thrust_n).norm() < 1e-9);
            // The body x axis points along the heading, seen from above.
            let x_body = sp.attitude * Vec3::x();
            let heading = x_body.y.atan2(x_body.x);
            prop_assert!((heading - yaw).sin().abs() < 1e-9 && (heading - yaw).cos() > 0.0);
        }

        /// Inside the limits, the setpoint is exactly the request.
        #[test]
        fn unsaturated_request_passes_through(x in -5.0f64..5.0, y in -5.0f64..5.0, z in 20.0f64..50.0) {
            let u = Vec3::new(x, y, z);
            let sp = limit(&u, 0.0, &LIMITS).unwrap();
            prop_assert!(!sp.saturated);
            prop_assert!((sp.thrust_vector_ned_n - u).norm() < 1e-9);
        }
    }

    #[test]
    fn non_finite_request_is_rejected() {
        assert_eq!(
            limit(&Vec3::new(f64::NAN, 0.0, 1.0), 0.0, &LIMITS),
            Err(CoreError::NonFiniteOutput)
        );
    }

    #[test]
    fn level_attitude_at_zero_yaw_is_identity() {
        let q = attitude_from_axis(&E3, 0.0);
        assert!(q.angle() < 1e-12);
    }
}
