//! A stock autopilot's attitude loop, as PX4 runs it: attitude error -> body-rate setpoint (P),
//! body-rate error -> angular acceleration (PID), times the inertia -> torque.

use crate::{Quat, Vec3};
use nalgebra::Matrix3;
use serde::{Deserialize, Serialize};

/// What a companion sends (SET_ATTITUDE_TARGET's content, in SI units).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeTarget {
    /// Desired attitude, body FRD to NED.
    pub attitude: Quat,
    /// Desired collective thrust, N.
    pub thrust_n: f64,
    /// Body-rate feed-forward, FRD, rad/s (`None`: zero).
    pub body_rate_ff_radps: Option<Vec3>,
}

/// Gains and limits of the attitude and rate loops.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeGains {
    /// Attitude P per body axis (roll, pitch, yaw), 1/s (PX4's MC_ROLL_P, MC_PITCH_P, MC_YAW_P).
    pub attitude_p: [f64; 3],
    /// Body-rate limits, rad/s (MC_ROLLRATE_MAX, ...).
    pub max_rate_radps: [f64; 3],
    /// Rate P per axis, 1/s: angular acceleration per rad/s of rate error.
    pub rate_p: [f64; 3],
    /// Rate I per axis, 1/s^2.
    pub rate_i: [f64; 3],
    /// Rate D per axis (on the measured rate, as PX4), dimensionless.
    pub rate_d: [f64; 3],
    /// Rate integrator limit, rad/s (the integral's largest contribution, in acceleration / rate_i).
    pub rate_integral_limit: f64,
}

/// The loop's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeController {
    gains: AttitudeGains,
    integral: Vec3,
    last_rate: Option<Vec3>,
}

impl AttitudeController {
    /// A controller at rest.
    pub fn new(gains: AttitudeGains) -> Self {
        Self {
            gains,
            integral: Vec3::zeros(),
            last_rate: None,
        }
    }

    /// The torque (body FRD, N m) that steers `attitude`/`rate_body` towards `target`, for a body of
    /// inertia `inertia` (body axes, kg m^2), over a loop period of `dt_s`.
    pub fn torque(
        &mut self,
        target: &AttitudeTarget,
        attitude: &Quat,
        rate_body: &Vec3,
        inertia: &Matrix3<f64>,
        dt_s: f64,
    ) -> Vec3 {
        let g = &self.gains;
        // Attitude error in the body frame, the shorter way round (PX4's AttitudeControl::update).
        let error = attitude.inverse() * target.attitude;
        let mut e = error.quaternion().imag() * 2.0;
        if error.quaternion().w < 0.0 {
            e = -e;
        }
        let ff = target.body_rate_ff_radps.unwrap_or_else(Vec3::zeros);
        let rate_sp = (Vec3::from(g.attitude_p).component_mul(&e) + ff)
            .zip_map(&Vec3::from(g.max_rate_radps), |r, max| r.clamp(-max, max));
        let rate_error = rate_sp - rate_body;
        let limit = g.rate_integral_limit;
        self.integral = (self.integral + rate_error * dt_s).map(|x| x.clamp(-limit, limit));
        let rate_derivative = self
            .last_rate
            .map_or(Vec3::zeros(), |last| (rate_body - last) / dt_s);
        self.last_rate = Some(*rate_body);
        let accel = Vec3::from(g.rate_p).component_mul(&rate_error)
            + Vec3::from(g.rate_i).component_mul(&self.integral)
            - Vec3::from(g.rate_d).component_mul(&rate_derivative);
        inertia * accel + rate_body.cross(&(inertia * rate_body))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attitude_error_gives_a_rate_towards_the_target() {
        let gains = AttitudeGains {
            attitude_p: [6.5, 6.5, 2.8],
            max_rate_radps: [3.8, 3.8, 3.5],
            rate_p: [20.0; 3],
            rate_i: [0.0; 3],
            rate_d: [0.0; 3],
            rate_integral_limit: 0.3,
        };
        let mut c = AttitudeController::new(gains);
        let target = AttitudeTarget {
            attitude: Quat::from_euler_angles(0.1, 0.0, 0.0),
            thrust_n: 10.0,
            body_rate_ff_radps: None,
        };
        let torque = c.torque(
            &target,
            &Quat::identity(),
            &Vec3::zeros(),
            &Matrix3::identity(),
            0.001,
        );
        assert!(
            torque.x > 0.0 && torque.y.abs() < 1e-12 && torque.z.abs() < 1e-12,
            "{torque}"
        );
    }
}
