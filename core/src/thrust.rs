//! The airframe's thrust curve: normalized thrust (what MAVLink's SET_ATTITUDE_TARGET carries, 0..1)
//! to newtons and back. The autopilot (or the SITL) turns a command into rotor thrust through it;
//! the companion inverts it to send a thrust it computed in newtons.

use num_traits::Float;
use serde::{Deserialize, Serialize};

/// Normalized thrust (0..1) to newtons: the airframe's thrust curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThrustCurve {
    /// Thrust at full command, N.
    pub max_thrust_n: f64,
    /// PX4's THR_MDL_FAC: `F = F_max ((1 - k) u + k u^2)`; 0 is linear.
    #[serde(default)]
    pub model_factor: f64,
}

impl ThrustCurve {
    /// Newtons for a normalized command `u` (clamped to 0..1).
    pub fn newtons(&self, u: f64) -> f64 {
        let u = u.clamp(0.0, 1.0);
        let k = self.model_factor;
        self.max_thrust_n * ((1.0 - k) * u + k * u * u)
    }

    /// The normalized command that gives `newtons` (the inverse of [`Self::newtons`]).
    pub fn normalized(&self, newtons: f64) -> f64 {
        let f = (newtons / self.max_thrust_n).clamp(0.0, 1.0);
        let k = self.model_factor;
        if k.abs() < 1e-9 {
            f
        } else {
            // k u^2 + (1 - k) u - f = 0, the positive root.
            ((-(1.0 - k) + Float::sqrt((1.0 - k) * (1.0 - k) + 4.0 * k * f)) / (2.0 * k))
                .clamp(0.0, 1.0)
        }
    }
}

impl ThrustCurve {
    /// The curve of shape `model_factor` on which normalized thrust `hover` holds up `weight_n`:
    /// a hover-thrust calibration, from PX4's MPC_THR_HOVER or ArduPilot's MOT_THST_HOVER measured
    /// with a known weight.
    pub fn from_hover(
        hover: f64,
        weight_n: f64,
        model_factor: f64,
    ) -> Result<Self, crate::CoreError> {
        if !(hover > 0.0 && hover < 1.0 && weight_n.is_finite() && weight_n > 0.0) {
            return Err(crate::CoreError::InvalidParameter {
                name: "hover_calibration",
                reason: "hover thrust in (0, 1) and a positive weight",
            });
        }
        let unit = ThrustCurve {
            max_thrust_n: 1.0,
            model_factor,
        };
        unit.validate()?;
        Ok(ThrustCurve {
            max_thrust_n: weight_n / unit.newtons(hover),
            model_factor,
        })
    }

    /// Checks the curve's parameters.
    pub fn validate(&self) -> Result<(), crate::CoreError> {
        if !(self.max_thrust_n.is_finite()
            && self.max_thrust_n > 0.0
            && (0.0..=1.0).contains(&self.model_factor))
        {
            return Err(crate::CoreError::InvalidParameter {
                name: "thrust_curve",
                reason: "max_thrust_n > 0 and model_factor in 0..1",
            });
        }
        Ok(())
    }
}

/// The thrust the rotors make now, believed from the commands sent: a first-order lag of the
/// last command through the rotors' time constant, in commanded newtons.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ThrustBelief {
    /// The command as the lag has let it through so far (`None` before the first step).
    lagged_n: Option<f64>,
    /// The last command (`None` before the first).
    last_command_n: Option<f64>,
}

impl ThrustBelief {
    /// Advances the belief by `dt_s` through a lag of `time_constant_s` (0: the command acts at
    /// once) and returns it. Before any command the rotors are believed to make `hover_n`.
    pub fn advance(&mut self, hover_n: f64, time_constant_s: f64, dt_s: f64) -> f64 {
        let believed = self.lagged_n.unwrap_or(hover_n);
        let command = self.last_command_n.unwrap_or(believed);
        let alpha = if time_constant_s > 0.0 {
            1.0 - Float::exp(-dt_s / time_constant_s)
        } else {
            1.0
        };
        let next = believed + alpha * (command - believed);
        self.lagged_n = Some(next);
        next
    }

    /// The command just sent, N.
    pub fn commanded(&mut self, thrust_n: f64) {
        self.last_command_n = Some(thrust_n);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The thrust curve and its inverse round-trip, for PX4's THR_MDL_FAC from linear to quadratic.
        #[test]
        fn thrust_curve_inverts(u in 0.0f64..1.0, k in 0.0f64..1.0) {
            let c = ThrustCurve { max_thrust_n: 60.0, model_factor: k };
            prop_assert!((c.normalized(c.newtons(u)) - u).abs() < 1e-9);
        }

        /// More command is more thrust.
        #[test]
        fn hover_calibration_hovers_its_weight(hover in 0.1f64..0.9, weight in 5.0f64..100.0, k in 0.0f64..1.0) {
            let c = ThrustCurve::from_hover(hover, weight, k).unwrap();
            prop_assert!((c.normalized(weight) - hover).abs() < 1e-9);
            prop_assert!((c.newtons(hover) - weight).abs() < 1e-9 * weight);
        }

        #[test]
        fn thrust_curve_is_monotonic(u in 0.0f64..0.99, k in 0.0f64..1.0) {
            let c = ThrustCurve { max_thrust_n: 60.0, model_factor: k };
            prop_assert!(c.newtons(u + 0.01) > c.newtons(u));
        }
    }

    #[test]
    fn linear_curve_is_linear_and_quadratic_is_not() {
        let linear = ThrustCurve {
            max_thrust_n: 60.0,
            model_factor: 0.0,
        };
        let quadratic = ThrustCurve {
            max_thrust_n: 60.0,
            model_factor: 1.0,
        };
        assert_eq!(linear.newtons(0.5), 30.0);
        assert_eq!(quadratic.newtons(0.5), 15.0);
        assert_eq!(linear.newtons(1.5), 60.0, "clamped");
    }
}
