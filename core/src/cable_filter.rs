//! The cable's relative state, filtered on the two-body model: a Kalman filter over the load's
//! samples.
//!
//! ## Why
//! The cable loop and the force estimator both take the load's velocity relative to the vehicle,
//! `dc/dt` with `c = p_L - p_V`. A sensor gives its position precisely and its velocity noisily: the
//! two-axis encoder at the hook (`sitl_server::cable_angle`) reads the angles to half a milliradian,
//! but its velocity, a line fitted over 20 ms, carries 0.02 m/s of noise. Through the cable loop's
//! rate gain and the estimator's `k_I m_L`, that noise moves the thrust setpoint by 0.46 N from one
//! setpoint to the next and the attitude setpoint by 7.5 degrees (RMS, the paper flight through the
//! bundled SITL; filtered, 0.064 N and 1.1 degrees, as with motion capture). A lost setpoint or a
//! lost vehicle sample turns each jump into an error of the force estimate.
//!
//! The motion of the cable is known far better than the sensor's velocity: it follows the thrust
//! the vehicle was commanded, which [`crate::prediction::Predictor`] integrates through the two
//! bodies already. So each sample is taken as the measurement of a Kalman filter whose prior is the
//! last posterior brought forward on that model, and whose process noise is what the model misses
//! (the load's random disturbances, the autopilot's attitude response as it really is).
//!
//! ## The filter
//! The state is `(c, dc/dt)` per NED axis, the three axes alike and independent: the sensor's noise
//! is taken as the same along every axis, so one 2x2 covariance serves all three. The process noise
//! is a white acceleration of density `accel_noise_mps2_per_sqrt_hz` (the continuous white-noise
//! acceleration model, `Q = q [[dt^3/3, dt^2/2], [dt^2/2, dt]]`), the measurement noise the sensor's
//! position and velocity noise. Both measured: `H = I`.
//!
//! Only the relative state is filtered. The vehicle's state is the autopilot's estimate, taken as
//! it comes; the load is the vehicle plus the filtered cable. A sample after a gap longer than
//! `max_gap_s`, or a step back in time, starts the filter again from the sample.

use crate::controller::Measurement;
use crate::math::is_finite;
use crate::Vec3;
use nalgebra::{Matrix2, Vector2};
use serde::{Deserialize, Serialize};

/// Settings of the cable filter (the bridge's `[cable_filter]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CableFilterConfig {
    /// Whether the load's samples are filtered (off: taken as they come).
    pub enabled: bool,
    /// What the model misses, as a white acceleration of the cable's end, m/s^2/sqrt(Hz).
    pub accel_noise_mps2_per_sqrt_hz: f64,
    /// The load sensor's noise on the cable vector `p_L - p_V`, m (standard deviation).
    pub position_noise_m: f64,
    /// Its noise on the relative velocity, m/s (standard deviation).
    pub velocity_noise_mps: f64,
    /// A sample further than this from the one before starts the filter again, s.
    pub max_gap_s: f64,
}

impl Default for CableFilterConfig {
    /// On. The model misses 0.05 m/s^2/sqrt(Hz): the paper's random disturbances (0.5 N on 1 kg
    /// and 0.5 rad/s^2 on 1.2 m of cable, each drawn every 10 ms) are about 0.04. The sensor's
    /// noise is about the bundled encoder's: 0.5 mrad a read is 0.6 mm at 1.2 m, and its rate is
    /// 0.02 m/s off. A gap of 0.3 s (past the 0.2-s stale-load failsafe) starts again.
    fn default() -> Self {
        Self {
            enabled: true,
            accel_noise_mps2_per_sqrt_hz: 0.05,
            position_noise_m: 0.0005,
            velocity_noise_mps: 0.02,
            max_gap_s: 0.3,
        }
    }
}

impl CableFilterConfig {
    /// The first field out of range, if any: every noise and the gap must be positive and finite.
    pub fn invalid_field(&self) -> Option<&'static str> {
        [
            (
                "accel_noise_mps2_per_sqrt_hz",
                self.accel_noise_mps2_per_sqrt_hz,
            ),
            ("position_noise_m", self.position_noise_m),
            ("velocity_noise_mps", self.velocity_noise_mps),
            ("max_gap_s", self.max_gap_s),
        ]
        .into_iter()
        .find(|(_, x)| !(x.is_finite() && *x > 0.0))
        .map(|(name, _)| name)
    }

    fn measurement_covariance(&self) -> Matrix2<f64> {
        Matrix2::new(
            self.position_noise_m * self.position_noise_m,
            0.0,
            0.0,
            self.velocity_noise_mps * self.velocity_noise_mps,
        )
    }

    fn process_covariance(&self, dt_s: f64) -> Matrix2<f64> {
        let q = self.accel_noise_mps2_per_sqrt_hz * self.accel_noise_mps2_per_sqrt_hz;
        let (dt2, dt3) = (dt_s * dt_s, dt_s * dt_s * dt_s);
        Matrix2::new(dt3 / 3.0, dt2 / 2.0, dt2 / 2.0, dt_s) * q
    }
}

/// The filter's belief at its last sample.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Posterior {
    t_s: f64,
    state: Measurement,
    /// Of `(c, dc/dt)` along any one axis: m^2, m^2/s, m^2/s^2.
    covariance: Matrix2<f64>,
}

/// The cable filter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CableFilter {
    config: CableFilterConfig,
    last: Option<Posterior>,
}

impl CableFilter {
    /// A filter that has seen nothing yet.
    pub fn new(config: CableFilterConfig) -> Self {
        Self { config, last: None }
    }

    /// Forgets what it knew: the next sample is taken as it comes.
    pub fn reset(&mut self) {
        self.last = None;
    }

    /// The sample `measured`, taken at `t_s` (s, on one clock with the previous samples), with its
    /// cable's relative state filtered. `predict(state, t_s, dt_s)` brings a state forward by `dt_s`
    /// on the model: the bridge's [`crate::prediction::DelayCompensation::predict`], under the
    /// commands the vehicle flew and the latest force estimate. A prior or a sample that is not
    /// finite leaves the sample as it is and starts again.
    pub fn update(
        &mut self,
        t_s: f64,
        measured: &Measurement,
        predict: impl FnOnce(&Measurement, f64, f64) -> Measurement,
    ) -> Measurement {
        let cable = |m: &Measurement| {
            (
                m.load_position_ned_m - m.vehicle_position_ned_m,
                m.load_velocity_ned_mps - m.vehicle_velocity_ned_mps,
            )
        };
        let r = self.config.measurement_covariance();
        let start_again = |filter: &mut Self| {
            filter.last = Some(Posterior {
                t_s,
                state: *measured,
                covariance: r,
            });
            *measured
        };
        if !self.config.enabled {
            return *measured;
        }
        let (c_meas, rate_meas) = cable(measured);
        if !(t_s.is_finite() && is_finite(&c_meas) && is_finite(&rate_meas)) {
            self.last = None;
            return *measured;
        }
        let Some(last) = self.last else {
            return start_again(self);
        };
        let dt_s = t_s - last.t_s;
        if !(dt_s > 0.0 && dt_s <= self.config.max_gap_s) {
            return start_again(self);
        }
        let (c_prior, rate_prior) = cable(&predict(&last.state, last.t_s, dt_s));
        if !(is_finite(&c_prior) && is_finite(&rate_prior)) {
            return start_again(self);
        }

        let transition = Matrix2::new(1.0, dt_s, 0.0, 1.0);
        let p_prior = transition * last.covariance * transition.transpose()
            + self.config.process_covariance(dt_s);
        let Some(innovation_inverse) = (p_prior + r).try_inverse() else {
            return start_again(self);
        };
        let gain = p_prior * innovation_inverse;
        let mut c = Vec3::zeros();
        let mut rate = Vec3::zeros();
        for axis in 0..3 {
            let prior = Vector2::new(c_prior[axis], rate_prior[axis]);
            let innovation = Vector2::new(c_meas[axis], rate_meas[axis]) - prior;
            let posterior = prior + gain * innovation;
            c[axis] = posterior.x;
            rate[axis] = posterior.y;
        }
        // Joseph's form: stays symmetric and positive whatever the rounding.
        let keep = Matrix2::identity() - gain;
        let covariance = keep * p_prior * keep.transpose() + gain * r * gain.transpose();
        let state = Measurement {
            load_position_ned_m: measured.vehicle_position_ned_m + c,
            load_velocity_ned_mps: measured.vehicle_velocity_ned_mps + rate,
            ..*measured
        };
        self.last = Some(Posterior {
            t_s,
            state,
            covariance,
        });
        state
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Quat, E3};
    use proptest::prelude::*;

    /// A Gaussian sequence that repeats from its seed (xorshift64*, Box-Muller).
    struct Noise(u64);

    impl Noise {
        fn uniform(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            (self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
        }

        fn gaussian(&mut self) -> f64 {
            let u = self.uniform().max(1e-300);
            let v = self.uniform();
            (-2.0 * u.ln()).sqrt() * (core::f64::consts::TAU * v).cos()
        }

        fn vector(&mut self, sd: f64) -> Vec3 {
            Vec3::new(self.gaussian(), self.gaussian(), self.gaussian()) * sd
        }
    }

    /// The vehicle still at the origin, the load at `c` from it moving at `rate`.
    fn sample(c: Vec3, rate: Vec3) -> Measurement {
        Measurement {
            vehicle_position_ned_m: Vec3::zeros(),
            vehicle_velocity_ned_mps: Vec3::zeros(),
            vehicle_attitude: Quat::identity(),
            load_position_ned_m: c,
            load_velocity_ned_mps: rate,
        }
    }

    /// A state brought forward by `dt_s` under the acceleration `accel(t)` of its cable, taken at
    /// the interval's middle: the model the filter is handed.
    fn forward(
        state: &Measurement,
        t_s: f64,
        dt_s: f64,
        accel: impl Fn(f64) -> Vec3,
    ) -> Measurement {
        let a = accel(t_s + 0.5 * dt_s);
        Measurement {
            load_position_ned_m: state.load_position_ned_m
                + state.load_velocity_ned_mps * dt_s
                + a * (0.5 * dt_s * dt_s),
            load_velocity_ned_mps: state.load_velocity_ned_mps + a * dt_s,
            ..*state
        }
    }

    /// The swing of a 1.2-m cable: 0.2 rad at the pendulum's 2.9 rad/s, north.
    fn swing(t: f64) -> (Vec3, Vec3, Vec3) {
        let (l, w, amp) = (1.2, 2.9, 0.2);
        let (s, c) = (w * t).sin_cos();
        let (th, th_dot, th_ddot) = (amp * s, amp * w * c, -amp * w * w * s);
        let dir = Vec3::new(th.sin(), 0.0, th.cos());
        let across = Vec3::new(th.cos(), 0.0, -th.sin());
        let position = dir * l;
        let rate = across * (l * th_dot);
        let accel = across * (l * th_ddot) - dir * (l * th_dot * th_dot);
        (position, rate, accel)
    }

    #[test]
    fn on_a_true_model_the_rate_comes_out_quieter_and_unbiased() {
        let config = CableFilterConfig::default();
        let mut filter = CableFilter::new(config);
        let mut noise = Noise(0x5EED);
        let (mut measured_sq, mut filtered_sq, mut filtered_sum) = (0.0, 0.0, Vec3::zeros());
        let mut n = 0.0;
        for k in 0..1000 {
            let t = 0.01 * f64::from(k);
            let (c, rate, _) = swing(t);
            let m = sample(
                c + noise.vector(config.position_noise_m),
                rate + noise.vector(config.velocity_noise_mps),
            );
            let out = filter.update(t, &m, |s, from, dt| forward(s, from, dt, |t| swing(t).2));
            if k >= 100 {
                measured_sq += (m.load_velocity_ned_mps - rate).norm_squared();
                filtered_sq += (out.load_velocity_ned_mps - rate).norm_squared();
                filtered_sum += out.load_velocity_ned_mps - rate;
                n += 1.0;
            }
        }
        let (measured_rms, filtered_rms) = ((measured_sq / n).sqrt(), (filtered_sq / n).sqrt());
        assert!(
            filtered_rms < 0.4 * measured_rms,
            "filtered {filtered_rms} m/s against measured {measured_rms} m/s"
        );
        assert!(
            (filtered_sum / n).norm() < 0.002,
            "bias {}",
            filtered_sum / n
        );
    }

    /// A push the model does not know: the filter's rate follows it, 30 ms behind at most (the
    /// force estimator's time constant is 100 ms).
    #[test]
    fn an_acceleration_the_model_misses_is_followed() {
        let mut filter = CableFilter::new(CableFilterConfig::default());
        let push = Vec3::new(0.5, 0.0, 0.0);
        let start = E3 * 1.2;
        let mut out = sample(start, Vec3::zeros());
        for k in 0..=100 {
            let t = 0.01 * f64::from(k);
            let truth = sample(start + push * (0.5 * t * t), push * t);
            out = filter.update(t, &truth, |s, from, dt| {
                forward(s, from, dt, |_| Vec3::zeros())
            });
        }
        let lag_s = (push * 1.0 - out.load_velocity_ned_mps).norm() / push.norm();
        assert!(lag_s < 0.03, "the rate lags by {lag_s} s of the push");
        let behind_m = (out.load_position_ned_m - (start + push * 0.5)).norm();
        // Less than the sensor's own noise.
        let noise_m = CableFilterConfig::default().position_noise_m;
        assert!(behind_m < noise_m, "the position is {behind_m} m behind");
    }

    #[test]
    fn the_vehicle_is_taken_as_measured() {
        let mut filter = CableFilter::new(CableFilterConfig::default());
        let mut m = sample(E3 * 1.2, Vec3::zeros());
        m.vehicle_position_ned_m = Vec3::new(3.0, -1.0, -5.0);
        m.vehicle_velocity_ned_mps = Vec3::new(0.5, 0.2, -0.1);
        m.vehicle_attitude = Quat::from_euler_angles(0.1, -0.2, 0.3);
        m.load_position_ned_m += m.vehicle_position_ned_m;
        m.load_velocity_ned_mps = m.vehicle_velocity_ned_mps + Vec3::new(0.03, 0.0, 0.0);
        // A model in which the cable does not move.
        let rigid = |s: &Measurement, _: f64, _: f64| Measurement {
            load_velocity_ned_mps: s.vehicle_velocity_ned_mps,
            ..*s
        };
        filter.update(0.0, &m, rigid);
        let out = filter.update(0.01, &m, rigid);
        assert_eq!(out.vehicle_position_ned_m, m.vehicle_position_ned_m);
        assert_eq!(out.vehicle_velocity_ned_mps, m.vehicle_velocity_ned_mps);
        assert_eq!(out.vehicle_attitude, m.vehicle_attitude);
        // The cable's rate lies between the model's (the vehicle's own velocity) and the sample's.
        let rate = out.load_velocity_ned_mps - m.vehicle_velocity_ned_mps;
        assert!(rate.x > 0.0 && rate.x < 0.03, "{rate}");
    }

    #[test]
    fn off_after_a_gap_or_a_step_back_the_sample_comes_as_it_is() {
        let moving = sample(E3 * 1.2, Vec3::new(0.3, 0.0, 0.0));
        let still = |s: &Measurement, _: f64, _: f64| sample(s.load_position_ned_m, Vec3::zeros());
        let mut off = CableFilter::new(CableFilterConfig {
            enabled: false,
            ..CableFilterConfig::default()
        });
        off.update(0.0, &moving, still);
        assert_eq!(off.update(0.01, &moving, still), moving);

        let mut on = CableFilter::new(CableFilterConfig::default());
        assert_eq!(on.update(0.0, &moving, still), moving);
        assert_ne!(on.update(0.01, &moving, still), moving);
        let gap = CableFilterConfig::default().max_gap_s;
        assert_eq!(on.update(0.01 + gap + 0.01, &moving, still), moving);
        assert_eq!(on.update(0.0, &moving, still), moving);
        // A prior that is not finite starts again too.
        let broken = |s: &Measurement, _: f64, _: f64| {
            sample(s.load_position_ned_m * f64::NAN, Vec3::zeros())
        };
        assert_eq!(on.update(0.01, &moving, broken), moving);
        // A sample that is not finite goes through as it is, and is forgotten.
        let mut bad = moving;
        bad.load_velocity_ned_mps.y = f64::NAN;
        assert!(on
            .update(0.02, &bad, still)
            .load_velocity_ned_mps
            .y
            .is_nan());
        assert_eq!(on.update(0.03, &moving, still), moving);
    }

    proptest! {
        /// Whatever the intervals and the noises, the covariance stays symmetric and positive, and
        /// no larger than the sample's own: the filter never knows less than one sample tells.
        #[test]
        fn the_covariance_stays_symmetric_positive_and_within_the_sample_s(
            dts in proptest::collection::vec(1e-4..0.3f64, 1..200),
            accel in 1e-3..10.0f64,
            position in 1e-5..0.05f64,
            velocity in 1e-4..1.0f64,
        ) {
            let config = CableFilterConfig {
                accel_noise_mps2_per_sqrt_hz: accel,
                position_noise_m: position,
                velocity_noise_mps: velocity,
                ..CableFilterConfig::default()
            };
            let r = config.measurement_covariance();
            let mut filter = CableFilter::new(config);
            let mut t = 0.0;
            let m = sample(E3 * 1.2, Vec3::zeros());
            for dt in dts {
                t += dt;
                filter.update(t, &m, |s, _, _| *s);
                let p = filter.last.unwrap().covariance;
                prop_assert!((p[(0, 1)] - p[(1, 0)]).abs() <= 1e-12 * (1.0 + p.abs().max()));
                prop_assert!(p[(0, 0)] > 0.0 && p[(1, 1)] > 0.0 && p.determinant() > 0.0);
                prop_assert!(p[(0, 0)] <= r[(0, 0)] * (1.0 + 1e-9));
                prop_assert!(p[(1, 1)] <= r[(1, 1)] * (1.0 + 1e-9));
            }
        }
    }
}
