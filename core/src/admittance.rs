//! The admittance filter of eq. 13: `M x'' + D x' + K x = F`, with `x = p_des - p_ref`.

use crate::Vec3;
use serde::{Deserialize, Serialize};

/// Diagonal mass, damping and stiffness of the desired compliant behaviour, per NED axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Admittance {
    /// Virtual mass `M`, kg.
    pub mass_kg: [f64; 3],
    /// Damping `D`, N s/m.
    pub damping_nspm: [f64; 3],
    /// Stiffness `K`, N/m.
    pub stiffness_npm: [f64; 3],
}

/// The filter's state and its integration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AdmittanceFilter {
    params: Admittance,
    offset_m: Vec3,
    rate_mps: Vec3,
}

impl AdmittanceFilter {
    /// A filter at rest (`p_des = p_ref`).
    pub fn new(params: Admittance) -> Self {
        Self {
            params,
            offset_m: Vec3::zeros(),
            rate_mps: Vec3::zeros(),
        }
    }

    /// New mass, damping and stiffness, keeping the current offset and rate (live tuning).
    pub fn set_params(&mut self, params: Admittance) {
        self.params = params;
    }

    /// Back to rest.
    pub fn reset(&mut self) {
        self.offset_m = Vec3::zeros();
        self.rate_mps = Vec3::zeros();
    }

    fn accel(&self, force: &Vec3, offset: &Vec3, rate: &Vec3) -> Vec3 {
        let m = Vec3::from(self.params.mass_kg);
        let d = Vec3::from(self.params.damping_nspm);
        let k = Vec3::from(self.params.stiffness_npm);
        (force - d.component_mul(rate) - k.component_mul(offset)).component_div(&m)
    }

    /// Advances by `dt_s` under the force `force_ned_n` (held over the step), and returns
    /// `[x, x', x'', x''', x'''']`, the offset of the desired position and its derivatives.
    ///
    /// Integration is semi-implicit Euler, stable for `dt < 2/omega_n`. The 3rd and 4th
    /// derivatives, which flatness needs, are those of eq. 13 with the force taken as constant over the
    /// step (`dF/dt = 0`): the estimate's own rate is not measurable, and this is exact at rest.
    pub fn step(&mut self, force_ned_n: &Vec3, dt_s: f64) -> [Vec3; 5] {
        let a = self.accel(force_ned_n, &self.offset_m, &self.rate_mps);
        self.rate_mps += a * dt_s;
        self.offset_m += self.rate_mps * dt_s;
        self.derivatives(force_ned_n)
    }

    /// Holds the offset where it is, at rest: `[x, 0, 0, 0, 0]`. Used when the force estimate is not
    /// to be trusted, so that nothing can run away.
    pub fn freeze(&mut self) -> [Vec3; 5] {
        self.rate_mps = Vec3::zeros();
        [
            self.offset_m,
            Vec3::zeros(),
            Vec3::zeros(),
            Vec3::zeros(),
            Vec3::zeros(),
        ]
    }

    /// `[x, x', x'', x''', x'''']` now, under `force_ned_n`.
    pub fn derivatives(&self, force_ned_n: &Vec3) -> [Vec3; 5] {
        let m = Vec3::from(self.params.mass_kg);
        let d = Vec3::from(self.params.damping_nspm);
        let k = Vec3::from(self.params.stiffness_npm);
        let x = self.offset_m;
        let v = self.rate_mps;
        let a = self.accel(force_ned_n, &x, &v);
        let j = (-d.component_mul(&a) - k.component_mul(&v)).component_div(&m);
        let s = (-d.component_mul(&j) - k.component_mul(&a)).component_div(&m);
        [x, v, a, j, s]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Under a constant force the offset settles at K^-1 F (the compliance the user asked for).
        #[test]
        fn settles_at_force_over_stiffness(f in (-5.0f64..5.0, -5.0f64..5.0, -5.0f64..5.0), k in 1.0f64..20.0) {
            let mut filter = AdmittanceFilter::new(Admittance { mass_kg: [1.0; 3], damping_nspm: [2.0 * k.sqrt(); 3], stiffness_npm: [k; 3] });
            let force = Vec3::new(f.0, f.1, f.2);
            let mut out = [Vec3::zeros(); 5];
            for _ in 0..4000 {
                out = filter.step(&force, 0.01);
            }
            prop_assert!((out[0] - force / k).norm() < 1e-6);
            prop_assert!(out[1].norm() < 1e-6 && out[2].norm() < 1e-6);
        }
    }

    #[test]
    fn jerk_is_the_rate_of_acceleration_under_constant_force() {
        let mut filter = AdmittanceFilter::new(Admittance {
            mass_kg: [1.0; 3],
            damping_nspm: [4.0; 3],
            stiffness_npm: [4.0; 3],
        });
        let force = Vec3::new(2.0, 0.0, -1.0);
        let dt = 1e-5;
        for _ in 0..30_000 {
            filter.step(&force, dt);
        }
        let before = filter.derivatives(&force);
        filter.step(&force, dt);
        let after = filter.derivatives(&force);
        let fd = (after[2] - before[2]) / dt;
        assert!(
            (fd - before[3]).norm() < 1e-3 * (1.0 + fd.norm()),
            "{fd} vs {}",
            before[3]
        );
    }
}
