//! Steady wind told apart from a push: a slowly learnt horizontal bias of the force estimate.
//!
//! The total-momentum estimator sees every force the model misses, and outdoors the drag of a
//! steady wind on vehicle and load is one: without this, the admittance filter yields to the wind
//! as to a push, by `F / K` (0.3 m for 1.2 N on the paper's `K` = 4 N/m). What tells them apart is
//! time and size: a person pushes for seconds and by more than the estimate's noise; a wind blows
//! for minutes. So the bias follows the horizontal estimate through a first-order lag of
//! `time_constant_s`, but only while the estimate stays within `gate_n` of it. A push beyond the gate
//! stops the learning, and the admittance filter yields to all of it; a push (or a wind's step) that
//! stays beyond the gate for longer than `longest_push_s` is taken as the new wind and learnt.
//!
//! The vertical axis is left to the load identification, which takes a steady vertical force as
//! weight (`load_identification`). The whole estimate is still compensated (eq. 16), but not all of
//! it on the load: a wind blows on the vehicle too, and the share of the steady force that does
//! (`1 - load_share`) is compensated by the vehicle's thrust directly. Taken as a force on the
//! load, the vehicle's drag tilted the cable against a force the load never felt, and in a steady
//! 5 m/s wind the load sat 0.13 m upwind of `p_des`.
//!
//! The wind blows before the bridge engages, and the estimate starts from zero then: while the load
//! identification settles (its first `settle_s` after engagement, in hover, before any push), every
//! horizontal force is taken as wind.
//!
//! Where it cannot tell: a push held longer than `longest_push_s` is learnt away; a push within the
//! gate is learnt at `1 / time_constant_s` (2 % of it over the paper's 7-s hold); gusts faster than
//! `time_constant_s` are yielded to, as pushes are (docs/safety.md, "Wind").

use crate::Vec3;
use num_traits::Float;
use serde::{Deserialize, Serialize};

/// While the load identification settles, the steady force follows the estimate this fast, s.
pub const SETTLING_TIME_CONSTANT_S: f64 = 0.5;

/// `[controller.steady_force]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SteadyForceConfig {
    /// Whether a steady horizontal force is learnt as wind (off: the admittance filter yields to
    /// every force the estimator sees).
    pub enabled: bool,
    /// How slowly the bias follows the estimate, s.
    pub time_constant_s: f64,
    /// The estimate must stay within this of the bias for it to learn, N.
    pub gate_n: f64,
    /// A force beyond the gate for longer than this is the new wind, s.
    pub longest_push_s: f64,
    /// The share of the wind's drag that acts on the load, 0..1 (the load's drag area over the
    /// whole's): the transfer compensates that much on the load and the rest on the vehicle.
    pub load_share: f64,
}

impl Default for SteadyForceConfig {
    /// Off; when on, 20 s, 0.4 N (four times the estimate's noise in the SITL flights), 30 s, and
    /// a third of the drag on the load (the paper's airframe: C_d A 0.025 m^2 of the load's against
    /// 0.05 m^2 of the vehicle's).
    fn default() -> Self {
        Self {
            enabled: false,
            time_constant_s: 20.0,
            gate_n: 0.4,
            longest_push_s: 30.0,
            load_share: 1.0 / 3.0,
        }
    }
}

impl SteadyForceConfig {
    /// Checks ranges: the name of the first bad field.
    pub fn validate(&self) -> Result<(), &'static str> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !positive(self.time_constant_s) {
            return Err("steady_force.time_constant_s");
        }
        if !positive(self.gate_n) {
            return Err("steady_force.gate_n");
        }
        if !positive(self.longest_push_s) {
            return Err("steady_force.longest_push_s");
        }
        if !(0.0..=1.0).contains(&self.load_share) {
            return Err("steady_force.load_share");
        }
        Ok(())
    }
}

/// The learnt steady force and how long the estimate has been beyond the gate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteadyForce {
    config: SteadyForceConfig,
    /// The steady horizontal force, NED, N (its down component is zero).
    bias_ned_n: Vec3,
    /// How long the estimate has stayed beyond the gate, s.
    beyond_s: f64,
}

impl SteadyForce {
    /// Nothing learnt yet.
    pub fn new(config: SteadyForceConfig) -> Self {
        Self {
            config,
            bias_ned_n: Vec3::zeros(),
            beyond_s: 0.0,
        }
    }

    /// New settings; what was learnt is kept.
    pub fn set_config(&mut self, config: SteadyForceConfig) {
        self.config = config;
        if !config.enabled {
            self.reset();
        }
    }

    /// Forgets what was learnt.
    pub fn reset(&mut self) {
        self.bias_ned_n = Vec3::zeros();
        self.beyond_s = 0.0;
    }

    /// The steady force learnt, NED, N.
    pub fn bias_ned_n(&self) -> Vec3 {
        self.bias_ned_n
    }

    /// The part of the steady force that acts on the vehicle, NED, N.
    pub fn on_vehicle_ned_n(&self) -> Vec3 {
        self.bias_ned_n * (1.0 - self.config.load_share)
    }

    /// One step of `dt_s` with the interaction estimate `force_ned_n`: learns (unless `frozen`, when
    /// the estimate is not trusted), and returns what the admittance filter yields to, the estimate
    /// less the steady force. While `settling` (the first seconds after engagement, in hover, when
    /// the load identification takes every vertical force as weight), every horizontal force is
    /// taken as wind, and followed within [`SETTLING_TIME_CONSTANT_S`]: the wind blew before the
    /// bridge engaged, and its estimate rises from zero then.
    pub fn step(&mut self, force_ned_n: &Vec3, dt_s: f64, frozen: bool, settling: bool) -> Vec3 {
        if !self.config.enabled {
            return *force_ned_n;
        }
        let horizontal = Vec3::new(force_ned_n.x, force_ned_n.y, 0.0);
        let departure = horizontal - self.bias_ned_n;
        if !frozen && dt_s.is_finite() && dt_s > 0.0 && departure.iter().all(|x| x.is_finite()) {
            let within = departure.norm() <= self.config.gate_n;
            self.beyond_s = if within || settling {
                0.0
            } else {
                self.beyond_s + dt_s
            };
            let time_constant_s = if settling {
                SETTLING_TIME_CONSTANT_S
            } else {
                self.config.time_constant_s
            };
            if within || settling || self.beyond_s > self.config.longest_push_s {
                self.bias_ned_n += departure * (1.0 - Float::exp(-dt_s / time_constant_s));
            }
        }
        force_ned_n - self.bias_ned_n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn on() -> SteadyForceConfig {
        SteadyForceConfig {
            enabled: true,
            ..SteadyForceConfig::default()
        }
    }

    /// Run `force(t)` for `seconds` at 100 Hz; the last yielded force.
    fn run(s: &mut SteadyForce, seconds: f64, force: impl Fn(f64) -> Vec3) -> Vec3 {
        let dt = 0.01;
        let mut out = Vec3::zeros();
        for i in 0..(seconds / dt) as usize {
            out = s.step(&force(i as f64 * dt), dt, false, false);
        }
        out
    }

    /// A steady wind is learnt: after five time constants the admittance filter sees under 1 % of
    /// it; the vertical part is left to the load identification.
    #[test]
    fn a_steady_wind_is_learnt() {
        let mut s = SteadyForce::new(on());
        let wind = Vec3::new(0.3, -0.2, 0.1);
        let yielded = run(&mut s, 100.0, |_| wind);
        assert!(yielded.xy().norm() < 0.01 * wind.xy().norm(), "{yielded}");
        assert!((yielded.z - 0.1).abs() < 1e-12);
    }

    /// A 2 N push held 7 s in a learnt wind is yielded to whole, and the wind stays learnt.
    #[test]
    fn a_push_beyond_the_gate_is_yielded_to() {
        let mut s = SteadyForce::new(on());
        let wind = Vec3::new(0.3, 0.0, 0.0);
        run(&mut s, 100.0, |_| wind);
        let before = s.bias_ned_n();
        let push = Vec3::new(0.0, 2.0, 0.0);
        let yielded = run(&mut s, 7.0, |_| wind + push);
        assert!((yielded - push).norm() < 0.01, "{yielded}");
        assert_eq!(s.bias_ned_n(), before);
    }

    /// A force beyond the gate for longer than the longest push is the new wind.
    #[test]
    fn a_lasting_force_becomes_the_wind() {
        let mut s = SteadyForce::new(on());
        let new_wind = Vec3::new(1.5, 0.0, 0.0);
        let after_a_push = run(&mut s, 20.0, |_| new_wind);
        assert!((after_a_push - new_wind).norm() < 1e-9);
        let much_later = run(&mut s, 200.0, |_| new_wind);
        assert!(much_later.norm() < 0.05 * new_wind.norm(), "{much_later}");
    }

    /// While settling, the wind that blew before engagement is taken at once, however strong.
    #[test]
    fn while_settling_every_horizontal_force_is_wind() {
        let mut s = SteadyForce::new(on());
        let wind = Vec3::new(1.2, 0.5, 0.0);
        for _ in 0..300 {
            s.step(&wind, 0.01, false, true);
        }
        assert!((s.bias_ned_n() - wind).norm() < 0.01 * wind.norm());
    }

    /// Off, or frozen, nothing is learnt.
    #[test]
    fn off_or_frozen_it_learns_nothing() {
        let wind = Vec3::new(0.3, 0.0, 0.0);
        let mut off = SteadyForce::new(SteadyForceConfig::default());
        assert_eq!(run(&mut off, 100.0, |_| wind), wind);
        let mut frozen = SteadyForce::new(on());
        for _ in 0..1000 {
            frozen.step(&wind, 0.01, true, false);
        }
        assert_eq!(frozen.bias_ned_n(), Vec3::zeros());
    }

    proptest! {
        /// Whatever the estimate does, the bias stays horizontal and within the largest horizontal
        /// force seen, and the yielded force is the estimate less the bias.
        #[test]
        fn the_bias_is_bounded_by_what_was_seen(
            forces in proptest::collection::vec((-5.0..5.0f64, -5.0..5.0f64, -5.0..5.0f64), 1..400),
            dt in 0.001..0.1f64,
        ) {
            let mut s = SteadyForce::new(SteadyForceConfig { longest_push_s: 0.5, ..on() });
            let mut largest = 0.0f64;
            for (x, y, z) in forces {
                let f = Vec3::new(x, y, z);
                largest = largest.max(f.xy().norm());
                let out = s.step(&f, dt, false, false);
                let b = s.bias_ned_n();
                prop_assert_eq!(b.z, 0.0);
                prop_assert!(b.norm() <= largest + 1e-9);
                prop_assert!((out - (f - b)).norm() < 1e-12);
            }
        }
    }
}
