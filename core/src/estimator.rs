//! Momentum-based estimation of the external force on the load (paper eq. 20-21).
//!
//! With a momentum `rho` whose rate is `d rho/dt = model + F_e`, the estimator
//! `F^ = k_I (rho - rho(0) - int (model + F^) dt)` obeys `dF^/dt = k_I (F_e - F^)`: a first-order
//! filter of the true force, whatever the motion, with no acceleration measurement.
//!
//! In discrete time each step takes the external force the momentum shows over it,
//! `(Delta rho - int model dt) / dt`, and moves the estimate toward it by `1 - exp(-k_I dt)`: the
//! filter's exact response to a force constant over the step, which stays a filter across a gap in
//! the load's samples (150 ms of a tracker's dropout, `k_I dt` = 1.5), where a forward-Euler gain
//! overshoots.
//!
//! The model's integral over the step is the caller's thrust impulse when it has one (the bridge
//! integrates the thrust over the vehicle's samples inside the step, which across a gap is the only
//! way to see what the vehicle did). Without one, it is the model's rate at the step's start times
//! `dt`, as the continuous estimator's integral is discretized. The trapezoid of the step's two ends
//! is a closer integral, but it puts the newest thrust vector straight into this step's estimate and,
//! through the force compensation, into this step's command, with no step of delay on the way; the
//! autopilot's own dead time then costs the loop its margin. Measured with `sweep mismatch` (paper flight, calm): with
//! the trapezoid, 10 ms of attitude dead time took tracking from 0.033 m to 0.073 m, and a load 30 %
//! lighter than configured, without identification, lost the flight (1.77 m); with the rate at the
//! step's start, both track 0.033 m, and up to 20 ms of dead time meets every bound.
//!
//! Two momenta are available ([`MomentumKind`]):
//! - **Load** (the paper's eq. 20): `rho = m_L v_L`, `model = -T_L q + m_L g e3` with `T_L` from
//!   eq. 7. Because eq. 7 has no `F_e` term while the real tension does
//!   (`m_V/(m_V+m_L) q.F_e`, see [`crate::model`]), this converges along the cable to only
//!   `m_L/(m_V+m_L)` of the true force.
//! - **Total** (the default): `rho = m_V v_V + m_L v_L`, `model = -T r3 + (m_V+m_L) g e3`. The
//!   tension is internal to the two bodies and drops out, so the estimate has no such bias.

use crate::model::{CableMap, LoadState, SystemParams};
use crate::{Vec3, E3};
use num_traits::Float;
use serde::{Deserialize, Serialize};

/// Which momentum the estimator balances.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MomentumKind {
    /// `m_L v_L`, the paper's eq. 20-21 (biased along the cable; kept for comparison).
    Load,
    /// `m_V v_V + m_L v_L` (unbiased; default).
    Total,
}

/// Inputs of one estimator step, all NED.
#[derive(Debug, Clone, Copy)]
pub struct EstimatorInput<'a> {
    /// The load state (velocity, cable direction and rate).
    pub load: &'a LoadState,
    /// Vehicle velocity, m/s.
    pub vehicle_velocity_ned_mps: &'a Vec3,
    /// The thrust vector `T r3` acting now: thrust believed applied times the *measured* body z axis, N.
    pub thrust_vector_ned_n: &'a Vec3,
    /// `int T r3 dt` over the step ending now, N s, when the caller integrated the thrust vector
    /// over the vehicle's samples inside it. `None`: the model's rate at the step's start, held over
    /// the step (see the module's docs), which misses what the vehicle did inside a long step: over
    /// a tracker's 150 ms dropout the attitude swings on the last setpoint, and the two ends put the
    /// estimate 1 N off (measured, encoder at the hook).
    pub thrust_impulse_ned_ns: Option<&'a Vec3>,
}

/// The estimator of eq. 21 in discrete time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForceEstimator {
    kind: MomentumKind,
    gain_per_s: Vec3,
    params: SystemParams,
    /// The previous step's momentum and model rate, and the estimate, once started.
    running: Option<Running>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Running {
    /// `rho` at the previous step.
    momentum: Vec3,
    /// `model` at the previous step: the rate held over the interval now ending, without an impulse.
    model_rate: Vec3,
    estimate: Vec3,
}

impl ForceEstimator {
    /// A new estimator with gain `k_I` (1/s per axis).
    pub fn new(kind: MomentumKind, gain_per_s: Vec3, params: SystemParams) -> Self {
        Self {
            kind,
            gain_per_s,
            params,
            running: None,
        }
    }

    /// The current estimate, N, NED (zero before the first step).
    pub fn estimate(&self) -> Vec3 {
        self.running.map_or(Vec3::zeros(), |r| r.estimate)
    }

    /// A new gain `k_I`, keeping the running estimate (live tuning).
    pub fn set_gain(&mut self, gain_per_s: Vec3) {
        self.gain_per_s = gain_per_s;
    }

    /// New masses (an identified load mass), keeping the running estimate. The momentum is then
    /// reckoned with the new mass; a change of `dm` at load speed `v_L` reads as a step of
    /// `k_I dm v_L` in the estimate, nothing in hover and negligible at the identification's rates.
    pub fn set_params(&mut self, params: SystemParams) {
        self.params = params;
    }

    /// Forgets everything: the next step starts from zero.
    pub fn reset(&mut self) {
        self.running = None;
    }

    /// One step of `dt_s` seconds ending now; returns the new estimate (N, NED).
    pub fn update(&mut self, input: &EstimatorInput<'_>, dt_s: f64) -> Vec3 {
        let p = &self.params;
        let (momentum, model_rate) = match self.kind {
            MomentumKind::Load => {
                let tension =
                    CableMap::new(p, input.load, None).tension_n(input.thrust_vector_ned_n);
                (
                    input.load.velocity_ned_mps * p.load_mass_kg,
                    E3 * (p.load_mass_kg * p.gravity_mps2) - input.load.cable_dir_ned * tension,
                )
            }
            MomentumKind::Total => (
                input.vehicle_velocity_ned_mps * p.vehicle_mass_kg
                    + input.load.velocity_ned_mps * p.load_mass_kg,
                E3 * (p.total_mass_kg() * p.gravity_mps2) - input.thrust_vector_ned_n,
            ),
        };
        let Some(running) = self.running.as_mut() else {
            self.running = Some(Running {
                momentum,
                model_rate,
                estimate: Vec3::zeros(),
            });
            return Vec3::zeros();
        };
        if dt_s > 0.0 {
            let impulse = match (self.kind, input.thrust_impulse_ned_ns) {
                (MomentumKind::Total, Some(thrust_impulse)) => {
                    E3 * (p.total_mass_kg() * p.gravity_mps2 * dt_s) - thrust_impulse
                }
                _ => running.model_rate * dt_s,
            };
            let shown = (momentum - running.momentum - impulse) / dt_s;
            let keep = self.gain_per_s.map(|k| Float::exp(-k * dt_s));
            running.estimate = shown + (running.estimate - shown).component_mul(&keep);
        }
        running.momentum = momentum;
        running.model_rate = model_rate;
        running.estimate
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use crate::model::tests::PAPER as P;

    /// A free body of total mass pushed by a constant force: the estimate converges to it at rate k_I.
    #[test]
    fn total_momentum_estimate_converges_as_a_first_order_filter() {
        let force = Vec3::new(2.0, -1.5, -1.0);
        let k = 10.0;
        let mut est = ForceEstimator::new(MomentumKind::Total, Vec3::repeat(k), P);
        let thrust = E3 * (P.total_mass_kg() * P.gravity_mps2);
        let mut v = Vec3::zeros();
        let dt = 0.001;
        let mut at_0_1 = Vec3::zeros();
        for i in 0..2000 {
            let load = LoadState {
                position_ned_m: Vec3::zeros(),
                velocity_ned_mps: v,
                cable_dir_ned: E3,
                cable_rate_ned_radps: Vec3::zeros(),
            };
            let f = est.update(
                &EstimatorInput {
                    load: &load,
                    vehicle_velocity_ned_mps: &v,
                    thrust_vector_ned_n: &thrust,
                    thrust_impulse_ned_ns: None,
                },
                dt,
            );
            if i == 100 {
                at_0_1 = f;
            }
            v += force / P.total_mass_kg() * dt; // hover thrust cancels gravity exactly
        }
        assert!((est.estimate() - force).norm() < 1e-3, "{}", est.estimate());
        // After 0.1 s = one time constant, 1 - e^-1 = 63 % of the force.
        let fraction = at_0_1.norm() / force.norm();
        assert!((fraction - 0.632).abs() < 0.03, "{fraction}");
    }

    /// A gap in the samples (a tracker's 150 ms dropout, `k_I dt` = 1.5) while the thrust ramps, its
    /// impulse given as the bridge gives it: the estimate of a constant force stays on it, through
    /// the regular steps and across the gap. Without the impulse, the rate of each step's start
    /// misses half the ramp's change over the step: the force it shows is `1 N/s x dt / 2` off,
    /// 5 mN on 10 ms steps and 75 mN across the gap (59 mN in the estimate after its step).
    #[test]
    fn a_gap_in_the_samples_keeps_the_estimate_on_the_force_given_the_thrust_impulse() {
        let force = Vec3::new(2.0, 0.0, 0.0);
        let hover = P.total_mass_kg() * P.gravity_mps2;
        // The thrust ramps from hover by 1 N/s north, against the force (integrated exactly into the
        // velocity).
        let velocity_at =
            |t: f64| (force * t - Vec3::new(0.5 * t * t, 0.0, 0.0)) / P.total_mass_kg();
        let thrust_at = |t: f64| E3 * hover + Vec3::new(t, 0.0, 0.0);
        let step = |est: &mut ForceEstimator, t: f64, dt: f64, with_impulse: bool| {
            let v = velocity_at(t);
            let load = LoadState {
                position_ned_m: Vec3::zeros(),
                velocity_ned_mps: v,
                cable_dir_ned: E3,
                cable_rate_ned_radps: Vec3::zeros(),
            };
            let t0 = t - dt;
            let impulse = E3 * (hover * dt) + Vec3::new(0.5 * (t * t - t0 * t0), 0.0, 0.0);
            est.update(
                &EstimatorInput {
                    load: &load,
                    vehicle_velocity_ned_mps: &v,
                    thrust_vector_ned_n: &thrust_at(t),
                    thrust_impulse_ned_ns: with_impulse.then_some(&impulse),
                },
                dt,
            )
        };
        for (with_impulse, regular_bias, gap_bias) in [(true, 0.0, 0.0), (false, 0.005, 0.075)] {
            let mut est = ForceEstimator::new(MomentumKind::Total, Vec3::repeat(10.0), P);
            let mut t = 0.0;
            step(&mut est, t, 0.01, with_impulse);
            for _ in 0..400 {
                t += 0.01;
                step(&mut est, t, 0.01, with_impulse);
            }
            let off = (est.estimate() - force).norm();
            assert!(
                (off - regular_bias).abs() < 1e-6,
                "{with_impulse}: {off} N off"
            );
            t += 0.15;
            let after_gap = step(&mut est, t, 0.15, with_impulse);
            // The gap's step moves the estimate 1 - exp(-1.5) of the way to what it shows.
            let expected = gap_bias + (regular_bias - gap_bias) * (-1.5f64).exp();
            let off = (after_gap - force).norm();
            assert!(
                (off - expected).abs() < 1e-6,
                "{with_impulse}: after the gap {off} N off, {expected} expected"
            );
        }
    }

    /// A gap in which the thrust swings out and back (`a sin(pi t / gap)` north, zero at both ends):
    /// the trapezoid of the two ends misses the whole swing, the impulse integrated over the gap
    /// does not.
    #[test]
    fn a_thrust_swing_inside_a_gap_is_seen_through_its_impulse() {
        let force = Vec3::new(2.0, 0.0, 0.0);
        let hover = E3 * (P.total_mass_kg() * P.gravity_mps2);
        let (gap, swing) = (0.15, 3.0);
        // The swing's impulse, N s: a (2 gap / pi), north.
        let impulse_north = swing * 2.0 * gap / core::f64::consts::PI;
        let estimate_after_gap = |impulse: Option<&Vec3>| {
            let mut est = ForceEstimator::new(MomentumKind::Total, Vec3::repeat(10.0), P);
            let mut v = Vec3::zeros();
            let step = |est: &mut ForceEstimator, v: &Vec3, impulse: Option<&Vec3>, dt: f64| {
                let load = LoadState {
                    position_ned_m: Vec3::zeros(),
                    velocity_ned_mps: *v,
                    cable_dir_ned: E3,
                    cable_rate_ned_radps: Vec3::zeros(),
                };
                est.update(
                    &EstimatorInput {
                        load: &load,
                        vehicle_velocity_ned_mps: v,
                        thrust_vector_ned_n: &hover,
                        thrust_impulse_ned_ns: impulse,
                    },
                    dt,
                )
            };
            for _ in 0..300 {
                v += force / P.total_mass_kg() * 0.01;
                step(&mut est, &v, None, 0.01);
            }
            // The force and the swing's thrust (along -r3, so the push goes north) act together.
            let gap_impulse = hover * gap + Vec3::new(-impulse_north, 0.0, 0.0);
            v += (force * gap - Vec3::new(-impulse_north, 0.0, 0.0)) / P.total_mass_kg();
            step(&mut est, &v, impulse.map(|_| &gap_impulse), gap)
        };
        let trapezoid = estimate_after_gap(None);
        let integrated = estimate_after_gap(Some(&Vec3::zeros()));
        assert!(
            (integrated - force).norm() < 1e-6,
            "with the impulse: {integrated}"
        );
        // Without it, the swing reads as k_I-filtered force: impulse / gap x (1 - e^-1.5), 4.5 N.
        let expected_miss = impulse_north / gap * (1.0 - (-1.5f64).exp());
        assert!(
            ((trapezoid - force).norm() - expected_miss).abs() < 1e-6,
            "two ends only: {trapezoid}"
        );
    }
}
