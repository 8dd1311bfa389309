//! The transfer (eq. 25-27): any [`FlightController`] flies the load.
//!
//! The load subsystem has the reduced multirotor form with `r = q`, `T = T_L`, `m = m_L`
//! ([`crate::flat`]), so the flight controller is handed the load's state and its compliant
//! reference and returns the *virtual* inputs `(T_L/m_L, tau_L)`. Eq. 16 then turns them into the
//! vehicle thrust vector `T r3 = A+ (v - B)`.

use crate::flat::{FlatReference, ReducedState};
use crate::flight_controller::{Body, FlightController};
use crate::model::{CableMap, LoadState, SystemParams, VirtualInput};
use crate::Vec3;
use serde::{Deserialize, Serialize};

/// How the force estimate enters the transferred controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ForceCompensation {
    /// The paper's eq. 16 as written: `h^-1 w_e^*` adds `q.F^/m_L` to the tension channel only,
    /// and `B` is eq. 7's (no force term). A force across the cable is left to the feedback.
    Seed,
    /// The estimate is a known force in the flight controller's translational loop (so the desired
    /// cable direction tilts against it), and enters `B` with its physical tension and cable-torque
    /// terms. Default.
    Full,
}

/// The adapter: a flight controller `C` transferred to the load.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transfer<C> {
    /// The flight controller being transferred, with the load's gains `K_2`.
    pub flight_controller: C,
    params: SystemParams,
    /// The load mass the gains were tuned for (see [`Body::feedback_mass_kg`]).
    tuned_load_mass_kg: f64,
    compensation: ForceCompensation,
}

/// What one transfer step computed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TransferOutput {
    /// The desired vehicle thrust vector `T_d r3_d`, NED, N, before output limits.
    pub thrust_vector_ned_n: Vec3,
    /// The virtual input the flight controller asked of the load.
    pub virtual_input: VirtualInput,
    /// The desired cable direction `q_d` (the flight controller's desired axis).
    pub cable_dir_desired_ned: Vec3,
}

impl<C: FlightController> Transfer<C> {
    /// Transfers `flight_controller`, whose gains were tuned for the load of `params`, to that load.
    pub fn new(
        flight_controller: C,
        params: SystemParams,
        compensation: ForceCompensation,
    ) -> Self {
        Self {
            flight_controller,
            params,
            tuned_load_mass_kg: params.load_mass_kg,
            compensation,
        }
    }

    /// New masses and length (an identified load mass); the gains keep the stiffness they were
    /// tuned with.
    pub fn set_params(&mut self, params: SystemParams) {
        self.params = params;
    }

    /// Eq. 27. `force_estimate_ned_n` is the estimated external force on the load (`None`: no
    /// estimator); `extra_known_force_ned_n` is any other force to cancel in the translational loop
    /// (the baseline's integrator).
    pub fn step(
        &mut self,
        load: &LoadState,
        desired: &FlatReference,
        force_estimate_ned_n: Option<&Vec3>,
        extra_known_force_ned_n: &Vec3,
    ) -> TransferOutput {
        let p = &self.params;
        let body = Body {
            mass_kg: p.load_mass_kg,
            feedback_mass_kg: self.tuned_load_mass_kg,
            gravity_mps2: p.gravity_mps2,
        };
        let reduced = ReducedState {
            position_ned_m: load.position_ned_m,
            velocity_ned_mps: load.velocity_ned_mps,
            axis_ned: load.cable_dir_ned,
            axis_rate_ned_radps: load.cable_rate_ned_radps,
        };
        let (known_force, force_in_b) = match (self.compensation, force_estimate_ned_n) {
            (ForceCompensation::Full, Some(f)) => (f + extra_known_force_ned_n, Some(f)),
            _ => (*extra_known_force_ned_n, None),
        };
        let command = self
            .flight_controller
            .command(&body, &reduced, desired, &known_force);
        let mut virtual_input = VirtualInput {
            tension_per_mass_mps2: command.thrust_n / p.load_mass_kg,
            cable_accel_ned_radps2: command.axis_accel_ned_radps2,
        };
        if let (ForceCompensation::Seed, Some(f)) = (self.compensation, force_estimate_ned_n) {
            // h^-1 w_e^*: the pseudo-inverse of h maps a force on the load onto the tension channel only.
            virtual_input.tension_per_mass_mps2 += load.cable_dir_ned.dot(f) / p.load_mass_kg;
        }
        let map = CableMap::new(p, load, force_in_b);
        TransferOutput {
            thrust_vector_ned_n: map.inverse(&virtual_input),
            virtual_input,
            cable_dir_desired_ned: command.axis_desired_ned,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flight_controller::{FlightControllerKind, Gains};
    use crate::model::tests::PAPER as P;
    use crate::E3;
    const GAINS: Gains = Gains {
        position: [1.0; 3],
        velocity: [1.5; 3],
        axis_angle: 12.0,
        axis_rate: 5.0,
    };

    /// One step holding the origin, with the load hanging still at `load_position_ned_m` and no
    /// force estimated.
    fn hold_the_origin<C: FlightController>(
        t: &mut Transfer<C>,
        load_position_ned_m: Vec3,
    ) -> TransferOutput {
        let load = LoadState {
            position_ned_m: load_position_ned_m,
            velocity_ned_mps: Vec3::zeros(),
            cable_dir_ned: E3,
            cable_rate_ned_radps: Vec3::zeros(),
        };
        t.step(
            &load,
            &FlatReference::hold(Vec3::zeros(), 0.0),
            Some(&Vec3::zeros()),
            &Vec3::zeros(),
        )
    }

    #[test]
    fn hanging_at_rest_on_target_needs_the_total_weight() {
        for (kind, _) in FlightControllerKind::ALL {
            let mut t = Transfer::new(kind.build(GAINS), P, ForceCompensation::Full);
            let out = hold_the_origin(&mut t, Vec3::zeros());
            let weight = P.total_mass_kg() * P.gravity_mps2;
            assert!(
                (out.thrust_vector_ned_n - E3 * weight).norm() < 1e-9,
                "{kind:?}: {}",
                out.thrust_vector_ned_n
            );
        }
    }

    /// With an identified load mass that differs from the configured one, the weight is the
    /// identified load's, and the feedback force for a position error keeps the stiffness the
    /// gains were tuned with (the configured mass times `k_p`).
    #[test]
    fn an_identified_mass_keeps_the_tuned_stiffness_and_its_own_weight() {
        for (kind, _) in FlightControllerKind::ALL {
            let mut t = Transfer::new(kind.build(GAINS), P, ForceCompensation::Full);
            let identified = SystemParams {
                load_mass_kg: 0.7 * P.load_mass_kg,
                ..P
            };
            t.set_params(identified);
            let error_north_m = 0.1;
            let out = hold_the_origin(&mut t, Vec3::new(error_north_m, 0.0, 0.0));
            // The desired axis leans by the feedback force against the weight (both controllers
            // point it along their desired T r_d).
            let axis = out.cable_dir_desired_ned;
            let stiffness_n = GAINS.position[0] * P.load_mass_kg * error_north_m;
            let weight_n = identified.load_mass_kg * identified.gravity_mps2;
            assert!(
                (axis.x / axis.z - stiffness_n / weight_n).abs() < 1e-9,
                "{kind:?}: axis {axis:?}, want {stiffness_n} N north against {weight_n} N down"
            );
        }
    }

    /// A known push north on a load at rest on target: the cable must pull the load south, so the
    /// vehicle must move south of the load and `q_d` (vehicle to load) points north and down.
    #[test]
    fn full_compensation_tilts_the_cable_against_the_force_and_seed_does_not() {
        let load = LoadState {
            position_ned_m: Vec3::zeros(),
            velocity_ned_mps: Vec3::zeros(),
            cable_dir_ned: E3,
            cable_rate_ned_radps: Vec3::zeros(),
        };
        let f = Vec3::new(2.0, 0.0, 0.0);
        let reference = FlatReference::hold(Vec3::zeros(), 0.0);
        let mut full = Transfer::new(
            FlightControllerKind::SeedPd.build(GAINS),
            P,
            ForceCompensation::Full,
        );
        let mut seed = Transfer::new(
            FlightControllerKind::SeedPd.build(GAINS),
            P,
            ForceCompensation::Seed,
        );
        let of = full.step(&load, &reference, Some(&f), &Vec3::zeros());
        let os = seed.step(&load, &reference, Some(&f), &Vec3::zeros());
        // The cable must pull the load towards -x: -T_L q_d has a -x part, so q_d has a +x part.
        assert!(
            of.cable_dir_desired_ned.x > 0.1,
            "{}",
            of.cable_dir_desired_ned
        );
        // It asks the cable to swing that way now: tau_L x q has a +x part.
        assert!(of.virtual_input.cable_accel_ned_radps2.cross(&E3).x > 0.1);
        // The seed form, with the force across the cable, leaves the cable alone at first.
        assert!(os.virtual_input.cable_accel_ned_radps2.norm() < 1e-9);
    }
}
