//! Four rotors in ArduPilot's quad-X layout, driven by servo PWM: what a real autopilot's motor
//! outputs do to the airframe. Each rotor has a thrust curve, a drag torque proportional to its
//! thrust, and a first-order lag; together they give the collective thrust and the body torque that
//! [`crate::Plant::step_mechanics`] takes.
//!
//! The layout and spin directions are those of ArduPilot's `AP_MotorsMatrix` for FRAME_CLASS 1
//! (quad), FRAME_TYPE 1 (X), in output order 1-4:
//!
//! | output | position | spins (seen from above) |
//! |---|---|---|
//! | 1 | front right, 45° | counter-clockwise |
//! | 2 | rear left, -135° | counter-clockwise |
//! | 3 | front left, -45° | clockwise |
//! | 4 | rear right, 135° | clockwise |
//!
//! The thrust curve is the one ArduPilot's `AP_MotorsMulticopter` linearizes: with the PWM range
//! mapped to an actuator value `a` in 0..1 and `s = (a - spin_min) / (spin_max - spin_min)`, a rotor
//! makes `T_max ((1 - e) s + e s^2)` (`e` = MOT_THST_EXPO). So a firmware that asks for a fraction `u`
//! of its thrust, and inverts this curve with the same parameters, gets `u` of `4 T_max`: the thrust
//! of SET_ATTITUDE_TARGET in GUIDED with GUID_OPTIONS 8 is linear in newtons.

use crate::Vec3;
use serde::{Deserialize, Serialize};

/// Output order 1-4: angle of each arm from the nose, clockwise seen from above (deg), and whether
/// the rotor spins counter-clockwise seen from above.
pub const QUAD_X: [(f64, bool); 4] = [(45.0, true), (-135.0, true), (-45.0, false), (135.0, false)];

/// The rotors' physical parameters, and the PWM range and thrust-curve shape they respond to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadParams {
    /// Distance from the centre to each rotor, m.
    pub arm_length_m: f64,
    /// One rotor's thrust at full output, N.
    pub rotor_max_thrust_n: f64,
    /// Drag torque per newton of thrust, N m / N (m).
    pub drag_torque_per_thrust_m: f64,
    /// Motor and propeller lag: thrust follows the command through this first-order lag, s.
    pub motor_time_constant_s: f64,
    /// Thrust curve shape, 0 linear to 1 quadratic (ArduPilot's MOT_THST_EXPO).
    pub thrust_expo: f64,
    /// Actuator value at which thrust starts (MOT_SPIN_MIN).
    pub spin_min: f64,
    /// Actuator value at which thrust saturates (MOT_SPIN_MAX).
    pub spin_max: f64,
    /// PWM of actuator 0, µs (MOT_PWM_MIN, or RC3_MIN).
    pub pwm_min_us: f64,
    /// PWM of actuator 1, µs (MOT_PWM_MAX, or RC3_MAX).
    pub pwm_max_us: f64,
}

impl Default for QuadParams {
    /// A 2 kg class quad-X (the paper's vehicle): four rotors of 15 N (60 N in all) on 0.25 m arms,
    /// ArduPilot's default curve (MOT_THST_EXPO 0.65, MOT_SPIN_MIN 0.15, MOT_SPIN_MAX 0.95) on
    /// 1000-2000 µs, a 20 ms motor lag, and 0.016 m of drag torque per newton (a 10-inch prop).
    fn default() -> Self {
        Self {
            arm_length_m: 0.25,
            rotor_max_thrust_n: 15.0,
            drag_torque_per_thrust_m: 0.016,
            motor_time_constant_s: 0.02,
            thrust_expo: 0.65,
            spin_min: 0.15,
            spin_max: 0.95,
            pwm_min_us: 1000.0,
            pwm_max_us: 2000.0,
        }
    }
}

impl QuadParams {
    /// The rotors of an airframe whose full collective thrust is `max_thrust_n` and whose rotors lag
    /// by `rotor_time_constant_s` (a scenario's `[plant]`): four equal rotors sharing that thrust, with
    /// the arms, drag torque, curve and PWM range of [`Default`]. The paper's airframe (60 N, 20 ms)
    /// gets the default rotors exactly.
    pub fn for_airframe(max_thrust_n: f64, rotor_time_constant_s: f64) -> Self {
        Self {
            rotor_max_thrust_n: max_thrust_n / 4.0,
            motor_time_constant_s: rotor_time_constant_s,
            ..Self::default()
        }
    }

    /// Steady thrust of one rotor at `pwm_us`, N.
    pub fn rotor_thrust_n(&self, pwm_us: f64) -> f64 {
        let actuator = (pwm_us - self.pwm_min_us) / (self.pwm_max_us - self.pwm_min_us);
        let s = ((actuator - self.spin_min) / (self.spin_max - self.spin_min)).clamp(0.0, 1.0);
        let e = self.thrust_expo;
        self.rotor_max_thrust_n * ((1.0 - e) * s + e * s * s)
    }

    /// The PWM at which one rotor makes the fraction `u` of its maximum thrust: ArduPilot's
    /// `thrust_to_actuator` with no battery or density compensation, written independently (for tests).
    pub fn pwm_for_fraction(&self, u: f64) -> f64 {
        let e = self.thrust_expo;
        let u = u.clamp(0.0, 1.0);
        let s = if e.abs() < 1e-3 {
            u
        } else {
            ((e - 1.0) + ((1.0 - e) * (1.0 - e) + 4.0 * e * u).sqrt()) / (2.0 * e)
        };
        let actuator = self.spin_min + (self.spin_max - self.spin_min) * s;
        self.pwm_min_us + (self.pwm_max_us - self.pwm_min_us) * actuator
    }

    /// Checks ranges; returns the first bad parameter's name.
    pub fn validate(&self) -> Result<(), &'static str> {
        let positive = |x: f64| x.is_finite() && x > 0.0;
        if !positive(self.arm_length_m) {
            return Err("arm_length_m");
        }
        if !positive(self.rotor_max_thrust_n) {
            return Err("rotor_max_thrust_n");
        }
        if !(self.drag_torque_per_thrust_m.is_finite() && self.drag_torque_per_thrust_m >= 0.0) {
            return Err("drag_torque_per_thrust_m");
        }
        if !(self.motor_time_constant_s.is_finite() && self.motor_time_constant_s >= 0.0) {
            return Err("motor_time_constant_s");
        }
        if !(0.0..=1.0).contains(&self.thrust_expo) {
            return Err("thrust_expo");
        }
        if !(0.0 <= self.spin_min && self.spin_min < self.spin_max && self.spin_max <= 1.0) {
            return Err("spin_min/spin_max");
        }
        if !(self.pwm_min_us.is_finite() && self.pwm_max_us - self.pwm_min_us > 0.0) {
            return Err("pwm_min_us/pwm_max_us");
        }
        Ok(())
    }
}

/// The four rotors' state: the thrust each makes now.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadRotors {
    params: QuadParams,
    thrust_n: [f64; 4],
}

impl QuadRotors {
    /// Rotors at rest.
    pub fn new(params: QuadParams) -> Self {
        Self {
            params,
            thrust_n: [0.0; 4],
        }
    }

    /// The parameters.
    pub fn params(&self) -> &QuadParams {
        &self.params
    }

    /// Each rotor's thrust now, output order, N.
    pub fn rotor_thrust_n(&self) -> [f64; 4] {
        self.thrust_n
    }

    /// Advances the motors by `dt_s` towards the thrust that `pwm_us` (outputs 1-4) commands; the lag
    /// is integrated exactly over the step.
    pub fn step(&mut self, pwm_us: &[u16; 4], dt_s: f64) {
        let targets = pwm_us.map(|pwm| self.params.rotor_thrust_n(f64::from(pwm)));
        self.approach(targets, dt_s);
    }

    /// Advances the motors by `dt_s` towards the thrust that normalized outputs `controls` (0..1,
    /// outputs 1-4) command, as PX4's actuator outputs are: `T_max ((1 - k) u + k u^2)`, with `k`
    /// PX4's THR_MDL_FAC (0: thrust linear in the output). Out-of-range or non-finite outputs make no
    /// thrust beyond the range.
    pub fn step_controls(&mut self, controls: &[f64; 4], model_factor: f64, dt_s: f64) {
        let targets = controls.map(|u| {
            let u = if u.is_finite() {
                u.clamp(0.0, 1.0)
            } else {
                0.0
            };
            self.params.rotor_max_thrust_n * ((1.0 - model_factor) * u + model_factor * u * u)
        });
        self.approach(targets, dt_s);
    }

    /// The first-order lag towards `targets`, integrated exactly over the step.
    fn approach(&mut self, targets: [f64; 4], dt_s: f64) {
        let tau = self.params.motor_time_constant_s;
        let alpha = if tau > 0.0 {
            1.0 - (-dt_s / tau).exp()
        } else {
            1.0
        };
        for (thrust, target) in self.thrust_n.iter_mut().zip(targets) {
            *thrust += alpha * (target - *thrust);
        }
    }

    /// The collective thrust along body -z, N.
    pub fn collective_n(&self) -> f64 {
        self.thrust_n.iter().sum()
    }

    /// The torque about the centre, body FRD, N m: each rotor's thrust (along -z) at its arm, and its
    /// drag torque, which turns the body against the rotor's spin.
    pub fn torque_frd_nm(&self) -> Vec3 {
        let p = &self.params;
        QUAD_X
            .iter()
            .zip(self.thrust_n)
            .map(|(&(angle_deg, ccw), thrust)| {
                let (sin, cos) = angle_deg.to_radians().sin_cos();
                let arm = Vec3::new(cos, sin, 0.0) * p.arm_length_m;
                let lift = arm.cross(&Vec3::new(0.0, 0.0, -thrust));
                // A rotor spinning counter-clockwise seen from above is dragged clockwise by the air,
                // and the body with it: positive yaw about FRD z (down).
                let spin = if ccw { 1.0 } else { -1.0 };
                lift + Vec3::new(0.0, 0.0, spin * p.drag_torque_per_thrust_m * thrust)
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settled(pwm: [u16; 4]) -> QuadRotors {
        let mut r = QuadRotors::new(QuadParams::default());
        for _ in 0..2000 {
            r.step(&pwm, 1e-3);
        }
        r
    }

    /// An airframe's rotors make its full thrust at full output, and lag as it says.
    #[test]
    fn an_airframes_rotors_make_its_full_thrust() {
        let q = QuadParams::for_airframe(32.0, 0.03);
        assert!((4.0 * q.rotor_thrust_n(q.pwm_max_us) - 32.0).abs() < 1e-9);
        assert_eq!(q.motor_time_constant_s, 0.03);
        assert_eq!(QuadParams::for_airframe(60.0, 0.02), QuadParams::default());
    }

    /// Equal outputs: thrust and no torque.
    #[test]
    fn equal_outputs_lift_without_torque() {
        let r = settled([1600; 4]);
        assert!(r.collective_n() > 10.0);
        assert!(r.torque_frd_nm().norm() < 1e-9, "{}", r.torque_frd_nm());
    }

    /// The signs of ArduPilot's quad-X mixer: more on the right rotors (1, 4) rolls left (negative
    /// roll torque); more on the front rotors (1, 3) pitches up; more on the counter-clockwise rotors
    /// (1, 2) yaws right.
    #[test]
    fn differential_outputs_turn_the_body_as_ardupilot_mixes() {
        let base = 1500;
        let right = settled([base + 50, base - 50, base - 50, base + 50]).torque_frd_nm();
        assert!(right.x < 0.0 && right.y.abs() < 1e-9, "{right}");
        let front = settled([base + 50, base - 50, base + 50, base - 50]).torque_frd_nm();
        assert!(front.y > 0.0 && front.x.abs() < 1e-9, "{front}");
        let ccw = settled([base + 50, base + 50, base - 50, base - 50]).torque_frd_nm();
        assert!(
            ccw.z > 0.0 && ccw.x.abs() < 1e-9 && ccw.y.abs() < 1e-9,
            "{ccw}"
        );
    }

    /// The firmware's linearization inverts the rotor curve: a fraction u of full thrust gives u of
    /// the maximum, for any u, so thrust is linear in the firmware's command.
    #[test]
    fn firmware_linearization_makes_thrust_linear() {
        let p = QuadParams::default();
        for k in 0..=20 {
            let u = f64::from(k) / 20.0;
            let t = p.rotor_thrust_n(p.pwm_for_fraction(u));
            assert!((t - u * p.rotor_max_thrust_n).abs() < 1e-9, "u {u}: {t} N");
        }
        // Below MOT_SPIN_MIN a rotor makes nothing.
        assert_eq!(p.rotor_thrust_n(1100.0), 0.0);
    }

    /// The lag: 63 % of a step after one time constant.
    #[test]
    fn motors_lag_by_their_time_constant() {
        let p = QuadParams::default();
        let mut r = QuadRotors::new(p);
        let pwm = p.pwm_for_fraction(0.5) as u16;
        let steps = (p.motor_time_constant_s / 1e-4).round() as usize;
        for _ in 0..steps {
            r.step(&[pwm; 4], 1e-4);
        }
        let full = 4.0 * p.rotor_thrust_n(f64::from(pwm));
        let ratio = r.collective_n() / full;
        assert!((ratio - (1.0 - (-1.0f64).exp())).abs() < 1e-3, "{ratio}");
    }

    /// PX4's outputs: linear at THR_MDL_FAC 0, quadratic at 1, and an output out of range or NaN
    /// makes nothing beyond the rotor's range.
    #[test]
    fn normalized_outputs_follow_px4s_thrust_model() {
        let p = QuadParams {
            motor_time_constant_s: 0.0,
            ..QuadParams::default()
        };
        let mut r = QuadRotors::new(p);
        r.step_controls(&[0.5; 4], 0.0, 1e-3);
        assert!((r.collective_n() - 2.0 * p.rotor_max_thrust_n).abs() < 1e-9);
        r.step_controls(&[0.5; 4], 1.0, 1e-3);
        assert!((r.collective_n() - p.rotor_max_thrust_n).abs() < 1e-9);
        r.step_controls(&[f64::NAN, 2.0, -1.0, 1.0], 0.0, 1e-3);
        assert_eq!(
            r.rotor_thrust_n(),
            [0.0, p.rotor_max_thrust_n, 0.0, p.rotor_max_thrust_n]
        );
    }
}
