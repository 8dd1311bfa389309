//! One vehicle state sample on the autopilot's clock, and the vehicle brought from samples to any
//! instant: extrapolated from one, or interpolated between two.

use slungload_core::{Quat, Vec3};

/// The longest a body's state is extrapolated to bring both to one instant, s.
pub(super) const MAX_EXTRAPOLATION_S: f64 = 0.05;

#[derive(Debug, Clone, Copy)]
pub(super) struct VehicleSample {
    pub(super) t_s: f64,
    pub(super) position: Vec3,
    pub(super) velocity: Vec3,
    pub(super) attitude: Quat,
    /// Finite-difference acceleration from the previous sample, NED, m/s^2.
    pub(super) acceleration: Vec3,
    /// Body rates, FRD, rad/s, and their finite-difference derivative, rad/s^2.
    pub(super) rates_frd: Vec3,
    pub(super) angular_acceleration_frd: Vec3,
}

/// How far back the attitude is turned to an instant older than every vehicle sample kept, s.
const ATTITUDE_SPAN_S: f64 = 0.03;

/// The vehicle brought to an instant.
#[derive(Debug, Clone, Copy)]
pub(super) struct VehicleAt {
    pub(super) position: Vec3,
    pub(super) velocity: Vec3,
    pub(super) attitude: Quat,
    pub(super) rates_frd: Vec3,
}

impl VehicleSample {
    /// The attitude turned to `t_s` either way, at the rates with the angular acceleration, over at
    /// most [`MAX_EXTRAPOLATION_S`].
    pub(super) fn turned_to(&self, t_s: f64) -> Quat {
        let dt = (t_s - self.t_s).clamp(-MAX_EXTRAPOLATION_S, MAX_EXTRAPOLATION_S);
        let rates = self.rates_frd + self.angular_acceleration_frd * (0.5 * dt);
        self.attitude * Quat::from_scaled_axis(rates * dt)
    }

    /// The vehicle at `t_s`, brought from this sample over at most [`MAX_EXTRAPOLATION_S`]: the
    /// position and velocity (NED) with the finite-difference acceleration, the attitude and the
    /// body rates with the finite-difference angular acceleration. The attitude matters as much as
    /// the rest: a load sample 10 ms older than the vehicle's, balanced against the thrust along the
    /// newer attitude, put the estimate 0.1-0.2 N off with a cable-angle sensor.
    pub(super) fn at(&self, t_s: f64) -> VehicleAt {
        let dt = (t_s - self.t_s).clamp(-MAX_EXTRAPOLATION_S, MAX_EXTRAPOLATION_S);
        let rates_frd = self.rates_frd + self.angular_acceleration_frd * dt;
        // Instants between two kept samples are interpolated ([`VehicleAt::between`]); this
        // brings the vehicle to one before every kept sample, or after the latest. Back, the
        // attitude is turned at the rates of the time between: the thrust must be balanced along
        // the attitude of the load's instant. It is not turned forward: after a lost vehicle
        // sample the extrapolated turn put a 20 %-loss flight 0.25 m off and swung it 46 deg,
        // where the last attitude held flies 0.045 m.
        let turn_s = dt.clamp(-ATTITUDE_SPAN_S, 0.0);
        VehicleAt {
            position: self.position + self.velocity * dt + self.acceleration * (0.5 * dt * dt),
            velocity: self.velocity + self.acceleration * dt,
            attitude: self.turned_to(self.t_s + turn_s),
            rates_frd,
        }
    }
}

impl VehicleAt {
    /// The vehicle at `t_s` between samples `a` and `b` (`a.t_s <= t_s <= b.t_s`): the position by
    /// the cubic through both positions and velocities, the velocity and the rates linearly, the
    /// attitude by slerp. Measured values on both sides, where bringing one sample to the instant
    /// with finite-difference accelerations would add their noise.
    pub(super) fn between(a: &VehicleSample, b: &VehicleSample, t_s: f64) -> Self {
        let h = b.t_s - a.t_s;
        let w = ((t_s - a.t_s) / h).clamp(0.0, 1.0);
        let (w2, w3) = (w * w, w * w * w);
        let position = a.position * (2.0 * w3 - 3.0 * w2 + 1.0)
            + a.velocity * (h * (w3 - 2.0 * w2 + w))
            + b.position * (-2.0 * w3 + 3.0 * w2)
            + b.velocity * (h * (w3 - w2));
        VehicleAt {
            position,
            velocity: a.velocity.lerp(&b.velocity, w),
            attitude: a.attitude.slerp(&b.attitude, w),
            rates_frd: a.rates_frd.lerp(&b.rates_frd, w),
        }
    }
}
