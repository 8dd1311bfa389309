//! One vehicle's airframe as the plants fly it: its rigid body's rotation, its rotors' lag and
//! saturation, and the stock autopilot's attitude loop. [`crate::Plant`] has one; the formation
//! plant ([`crate::formation`]) has one per vehicle, so both fly the same code.

use crate::autopilot::{AttitudeController, AttitudeGains, AttitudeTarget};
use crate::{Quat, Vec3};
use nalgebra::{Matrix3, Quaternion};
use serde::{Deserialize, Serialize};

const E3: Vec3 = Vec3::new(0.0, 0.0, 1.0);

/// One vehicle's physical parameters and its cable's length: the vehicle part of
/// [`crate::PlantParams`] ([`crate::PlantParams::vehicle`]), and one entry of a formation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VehicleParams {
    /// Vehicle mass, kg.
    pub vehicle_mass_kg: f64,
    /// Vehicle principal inertia about body FRD axes, kg m^2.
    pub vehicle_inertia_kgm2: [f64; 3],
    /// Length of the vehicle's cable to the load, m.
    pub cable_length_m: f64,
    /// Largest collective thrust, N.
    pub max_thrust_n: f64,
    /// Largest torque per body axis, N m.
    pub max_torque_nm: [f64; 3],
    /// Rotor time constant: thrust and torque follow their commands through this first-order lag, s.
    pub rotor_time_constant_s: f64,
    /// The autopilot's attitude and rate loops.
    pub autopilot: AttitudeGains,
    /// The vehicle's drag area `Cd A`, m^2 (default 0: no drag).
    #[serde(default)]
    pub vehicle_drag_area_m2: f64,
}

impl VehicleParams {
    /// Checks the parameters' ranges; returns the name of the first bad one.
    pub fn validate(&self) -> Result<(), &'static str> {
        let ok = |x: f64| x.is_finite() && x > 0.0;
        let checks: [(&'static str, bool); 7] = [
            ("vehicle_mass_kg", ok(self.vehicle_mass_kg)),
            (
                "vehicle_inertia_kgm2",
                self.vehicle_inertia_kgm2.iter().all(|&x| ok(x)),
            ),
            ("cable_length_m", ok(self.cable_length_m)),
            ("max_thrust_n", ok(self.max_thrust_n)),
            ("max_torque_nm", self.max_torque_nm.iter().all(|&x| ok(x))),
            (
                "rotor_time_constant_s",
                self.rotor_time_constant_s.is_finite() && self.rotor_time_constant_s >= 0.0,
            ),
            (
                "vehicle_drag_area_m2",
                self.vehicle_drag_area_m2.is_finite() && self.vehicle_drag_area_m2 >= 0.0,
            ),
        ];
        match checks.iter().find(|(_, good)| !good) {
            Some((name, _)) => Err(name),
            None => Ok(()),
        }
    }
}

/// One vehicle's mechanical state, NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    /// Position, m.
    pub position_ned_m: Vec3,
    /// Velocity, m/s.
    pub velocity_ned_mps: Vec3,
    /// Attitude, body FRD to NED.
    pub attitude: Quat,
    /// Body rates, FRD, rad/s.
    pub rate_frd_radps: Vec3,
}

impl VehicleState {
    /// At rest and level at `position_ned_m`.
    pub fn at_rest(position_ned_m: Vec3) -> Self {
        Self {
            position_ned_m,
            velocity_ned_mps: Vec3::zeros(),
            attitude: Quat::identity(),
            rate_frd_radps: Vec3::zeros(),
        }
    }
}

/// A vehicle's rotors and attitude loop, and the rotation of its body.
#[derive(Debug, Clone)]
pub(crate) struct Airframe {
    pub(crate) params: VehicleParams,
    pub(crate) inertia: Matrix3<f64>,
    /// The principal inertia as a vector: the body axes are principal, so J w is component-wise.
    inertia_diag: Vec3,
    /// The collective thrust the rotors make now, N.
    pub(crate) thrust_n: f64,
    /// The torque the rotors make now, body FRD, N m.
    pub(crate) torque_frd_nm: Vec3,
    autopilot: AttitudeController,
}

impl Airframe {
    /// An airframe whose rotors make `thrust_n` (saturated) and no torque.
    pub(crate) fn new(params: VehicleParams, thrust_n: f64) -> Self {
        Self {
            inertia: Matrix3::from_diagonal(&Vec3::from(params.vehicle_inertia_kgm2)),
            inertia_diag: Vec3::from(params.vehicle_inertia_kgm2),
            thrust_n: thrust_n.min(params.max_thrust_n),
            torque_frd_nm: Vec3::zeros(),
            autopilot: AttitudeController::new(params.autopilot),
            params,
        }
    }

    /// One step of `dt_s` of the autopilot flying `target` from `attitude`/`rate_frd_radps`, and of
    /// the rotors following its saturated commands through their first-order lag, integrated
    /// exactly over the step.
    pub(crate) fn drive(
        &mut self,
        target: &AttitudeTarget,
        attitude: &Quat,
        rate_frd_radps: &Vec3,
        dt_s: f64,
    ) {
        let p = &self.params;
        let torque_cmd =
            self.autopilot
                .torque(target, attitude, rate_frd_radps, &self.inertia, dt_s);
        let alpha = if p.rotor_time_constant_s > 0.0 {
            1.0 - (-dt_s / p.rotor_time_constant_s).exp()
        } else {
            1.0
        };
        let thrust_cmd = target.thrust_n.clamp(0.0, p.max_thrust_n);
        let torque_cmd =
            torque_cmd.zip_map(&Vec3::from(p.max_torque_nm), |t, max| t.clamp(-max, max));
        self.thrust_n += alpha * (thrust_cmd - self.thrust_n);
        self.torque_frd_nm += (torque_cmd - self.torque_frd_nm) * alpha;
    }

    /// The rotors' force on the body at `attitude`: `-T r3`, NED, N.
    pub(crate) fn thrust_force_ned_n(&self, attitude: &Quat) -> Vec3 {
        -(attitude * E3) * self.thrust_n
    }

    /// The attitude's and the body rate's time derivatives under the rotors' torque (Euler's
    /// equations about principal axes).
    pub(crate) fn rotation_rates(&self, attitude: &Quat, w: &Vec3) -> (Quaternion<f64>, Vec3) {
        let omega = Quaternion::new(0.0, w.x, w.y, w.z);
        (
            attitude.quaternion() * omega * 0.5,
            (self.torque_frd_nm - w.cross(&self.inertia_diag.component_mul(w)))
                .component_div(&self.inertia_diag),
        )
    }

    /// Whether a vehicle at `position` rests on the ground at `ground_down_m` with the rotors unable
    /// to lift it.
    pub(crate) fn on_ground(
        &self,
        position_ned_m: &Vec3,
        ground_down_m: f64,
        gravity: f64,
    ) -> bool {
        position_ned_m.z >= ground_down_m - 1e-3
            && self.thrust_n < self.params.vehicle_mass_kg * gravity
    }
}
