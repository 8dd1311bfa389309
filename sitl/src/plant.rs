//! The two-body plant: vehicle rigid body, rotors, autopilot attitude loop, cable and load.
//!
//! Its length past 600 lines is its unit tests' (about 420 lines): the physics checked against
//! conservation laws, the analytic drag and a hanging load's equilibrium angle in wind (the
//! constrained two-body model written apart is `tests/two_body_replay.rs`).

use crate::autopilot::{AttitudeGains, AttitudeTarget};
use crate::cable::{
    cable_direction, centripetal_mps2, disturbance_pair_n, enforce_cable, TAUT_TOLERANCE_M,
};
use crate::vehicle::{Airframe, VehicleParams};
use crate::{Quat, Vec3};
use nalgebra::Quaternion;
use serde::{Deserialize, Serialize};

const E3: Vec3 = Vec3::new(0.0, 0.0, 1.0);

/// The ISA's air density at sea level, kg/m^3.
pub const SEA_LEVEL_AIR_DENSITY_KGPM3: f64 = 1.225;

pub(crate) fn sea_level_air_density() -> f64 {
    SEA_LEVEL_AIR_DENSITY_KGPM3
}

/// The air's drag on a body of drag area `drag_area_m2` (`Cd A`) moving at `body_velocity_ned_mps`
/// in air moving at `wind_ned_mps`: `0.5 rho CdA |v_air - v_body| (v_air - v_body)`, N, NED.
/// Quadratic, as for a bluff body at the Reynolds numbers of a multirotor and a parcel.
pub fn drag_ned_n(
    air_density_kgpm3: f64,
    drag_area_m2: f64,
    wind_ned_mps: &Vec3,
    body_velocity_ned_mps: &Vec3,
) -> Vec3 {
    let relative = wind_ned_mps - body_velocity_ned_mps;
    relative * (0.5 * air_density_kgpm3 * drag_area_m2 * relative.norm())
}

/// Physical parameters of the plant (the truth, which the controller's config may get wrong).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlantParams {
    /// Vehicle mass, kg.
    pub vehicle_mass_kg: f64,
    /// Vehicle principal inertia about body FRD axes, kg m^2.
    pub vehicle_inertia_kgm2: [f64; 3],
    /// Load mass, kg.
    pub load_mass_kg: f64,
    /// Cable length, m.
    pub cable_length_m: f64,
    /// Gravity, m/s^2.
    pub gravity_mps2: f64,
    /// Largest collective thrust, N.
    pub max_thrust_n: f64,
    /// Largest torque per body axis, N m.
    pub max_torque_nm: [f64; 3],
    /// Rotor time constant: thrust and torque follow their commands through this first-order lag, s.
    pub rotor_time_constant_s: f64,
    /// The autopilot's attitude and rate loops.
    pub autopilot: AttitudeGains,
    /// Height of the ground as a NED down coordinate, m (`None`: no ground, free flight only).
    #[serde(default)]
    pub ground_down_m: Option<f64>,
    /// The vehicle's drag area `Cd A`, m^2. Default 0: no drag, as before the plant had air; drag
    /// damps every motion even in still air, so a flight without wind changes once it is set.
    #[serde(default)]
    pub vehicle_drag_area_m2: f64,
    /// The load's drag area `Cd A`, m^2 (default 0: no drag).
    #[serde(default)]
    pub load_drag_area_m2: f64,
    /// Air density, kg/m^3 (default: the ISA's at sea level, 1.225).
    #[serde(default = "sea_level_air_density")]
    pub air_density_kgpm3: f64,
}

impl PlantParams {
    /// The vehicle's part: its airframe, rotors, autopilot and cable.
    pub fn vehicle(&self) -> VehicleParams {
        VehicleParams {
            vehicle_mass_kg: self.vehicle_mass_kg,
            vehicle_inertia_kgm2: self.vehicle_inertia_kgm2,
            cable_length_m: self.cable_length_m,
            max_thrust_n: self.max_thrust_n,
            max_torque_nm: self.max_torque_nm,
            rotor_time_constant_s: self.rotor_time_constant_s,
            autopilot: self.autopilot,
            vehicle_drag_area_m2: self.vehicle_drag_area_m2,
        }
    }

    /// Checks the parameters' ranges; returns the name of the first bad one: the vehicle's (as
    /// [`VehicleParams::validate`] checks them), then the load's and the air's.
    pub fn validate(&self) -> Result<(), &'static str> {
        self.vehicle().validate()?;
        let ok = |x: f64| x.is_finite() && x > 0.0;
        let checks: [(&'static str, bool); 3] = [
            ("load_mass_kg", ok(self.load_mass_kg)),
            (
                "load_drag_area_m2",
                self.load_drag_area_m2.is_finite() && self.load_drag_area_m2 >= 0.0,
            ),
            ("air_density_kgpm3", ok(self.air_density_kgpm3)),
        ];
        match checks.iter().find(|(_, good)| !good) {
            Some((name, _)) => Err(name),
            None => Ok(()),
        }
    }
}

/// The mechanical state: both bodies, NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantState {
    /// Vehicle position, m.
    pub vehicle_position_ned_m: Vec3,
    /// Vehicle velocity, m/s.
    pub vehicle_velocity_ned_mps: Vec3,
    /// Vehicle attitude, body FRD to NED.
    pub vehicle_attitude: Quat,
    /// Vehicle body rates, FRD, rad/s.
    pub vehicle_rate_frd_radps: Vec3,
    /// Load position, m.
    pub load_position_ned_m: Vec3,
    /// Load velocity, m/s.
    pub load_velocity_ned_mps: Vec3,
}

impl PlantState {
    /// The vehicle hovering level at `load_position - l e3`, the load hanging still below it.
    pub fn hanging(load_position_ned_m: Vec3, cable_length_m: f64) -> Self {
        Self {
            vehicle_position_ned_m: load_position_ned_m - E3 * cable_length_m,
            vehicle_velocity_ned_mps: Vec3::zeros(),
            vehicle_attitude: Quat::identity(),
            vehicle_rate_frd_radps: Vec3::zeros(),
            load_position_ned_m,
            load_velocity_ned_mps: Vec3::zeros(),
        }
    }
}

/// Forces from outside the vehicle's own rotors, held over one step.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ExternalInputs {
    /// Force on the load from the environment (a push, plus `d1`), N, NED.
    pub load_force_ned_n: Vec3,
    /// Cable angular-acceleration disturbance `d2`, rad/s^2, NED (applied as an internal force pair).
    pub cable_accel_disturbance_radps2: Vec3,
    /// The air's velocity at both bodies, m/s, NED (default: still air). The plant computes each
    /// body's drag from it and from its own velocity at every stage of the step, so the drag
    /// damps as the body moves; with the drag areas at 0 it does nothing.
    pub wind_ned_mps: Vec3,
}

/// The plant: state, rotors, autopilot.
#[derive(Debug, Clone)]
pub struct Plant {
    params: PlantParams,
    /// The vehicle's rotors, attitude loop and rotation.
    airframe: Airframe,
    state: PlantState,
    /// The forces of the last step, to compute the tension on demand.
    last_external: ExternalInputs,
    /// False once the load is released: the load then flies free and the cable carries nothing.
    load_attached: bool,
}

/// Time derivative of the mechanical state.
struct Rates {
    vehicle_velocity: Vec3,
    vehicle_accel: Vec3,
    attitude_dot: Quaternion<f64>,
    rate_dot: Vec3,
    load_velocity: Vec3,
    load_accel: Vec3,
}

impl Plant {
    /// A plant at `state`, rotors producing hover thrust for vehicle and load.
    pub fn new(params: PlantParams, state: PlantState) -> Self {
        let hover = (params.vehicle_mass_kg + params.load_mass_kg) * params.gravity_mps2;
        Self {
            airframe: Airframe::new(params.vehicle(), hover),
            state,
            last_external: ExternalInputs::default(),
            load_attached: true,
            params,
        }
    }

    /// Releases the load: from now on the vehicle flies bare and the load falls on its own.
    pub fn release_load(&mut self) {
        self.load_attached = false;
    }

    /// The mechanical state.
    pub fn state(&self) -> &PlantState {
        &self.state
    }

    /// The parameters.
    pub fn params(&self) -> &PlantParams {
        &self.params
    }

    /// The collective thrust the rotors make now, N.
    pub fn thrust_n(&self) -> f64 {
        self.airframe.thrust_n
    }

    /// The cable tension now, under the forces of the last step, N (0 when slack or released).
    pub fn tension_n(&self) -> f64 {
        let taut = self.load_attached && self.cable_taut();
        self.tension(&self.state, &self.last_external, taut).0
    }

    /// Whether the cable is at full length.
    pub fn cable_taut(&self) -> bool {
        self.cable_stretch_m() > -TAUT_TOLERANCE_M
    }

    /// `|p_L - p_V| - l`, m: negative when slack.
    pub fn cable_stretch_m(&self) -> f64 {
        (self.state.load_position_ned_m - self.state.vehicle_position_ned_m).norm()
            - self.params.cable_length_m
    }

    /// The air's drag on the vehicle and on the load now, under the last step's wind, N, NED.
    pub fn drag_ned_n(&self) -> (Vec3, Vec3) {
        self.drag(&self.state, &self.last_external.wind_ned_mps)
    }

    /// The drag on (vehicle, load) at state `s` in `wind`, N, NED.
    fn drag(&self, s: &PlantState, wind: &Vec3) -> (Vec3, Vec3) {
        let p = &self.params;
        (
            drag_ned_n(
                p.air_density_kgpm3,
                p.vehicle_drag_area_m2,
                wind,
                &s.vehicle_velocity_ned_mps,
            ),
            drag_ned_n(
                p.air_density_kgpm3,
                p.load_drag_area_m2,
                wind,
                &s.load_velocity_ned_mps,
            ),
        )
    }

    /// The thrust vector `T r3` that acts now, NED, N.
    pub fn thrust_vector_ned_n(&self) -> Vec3 {
        self.state.vehicle_attitude * E3 * self.airframe.thrust_n
    }

    /// Advances `dt_s`: the autopilot flies `target`, the rotors follow, and the bodies move.
    pub fn step(&mut self, target: &AttitudeTarget, external: &ExternalInputs, dt_s: f64) {
        self.airframe.drive(
            target,
            &self.state.vehicle_attitude,
            &self.state.vehicle_rate_frd_radps,
            dt_s,
        );
        self.integrate(external, dt_s);
    }

    /// Advances the bodies alone by `dt_s` with the rotors' current thrust and torque (no autopilot):
    /// for tests of the mechanics.
    pub fn step_mechanics(
        &mut self,
        thrust_n: f64,
        torque_frd_nm: Vec3,
        external: &ExternalInputs,
        dt_s: f64,
    ) {
        self.airframe.thrust_n = thrust_n;
        self.airframe.torque_frd_nm = torque_frd_nm;
        self.integrate(external, dt_s);
    }

    fn integrate(&mut self, external: &ExternalInputs, dt_s: f64) {
        // The cable can pull only if it is at full length at the start of the step.
        let taut = self.load_attached && self.cable_taut();
        let s0 = self.state;
        let k1 = self.rates(&s0, external, taut);
        let s1 = advance(&s0, &k1, dt_s * 0.5);
        let k2 = self.rates(&s1, external, taut);
        let s2 = advance(&s0, &k2, dt_s * 0.5);
        let k3 = self.rates(&s2, external, taut);
        let s3 = advance(&s0, &k3, dt_s);
        let k4 = self.rates(&s3, external, taut);
        let sum = Rates {
            vehicle_velocity: k1.vehicle_velocity
                + (k2.vehicle_velocity + k3.vehicle_velocity) * 2.0
                + k4.vehicle_velocity,
            vehicle_accel: k1.vehicle_accel
                + (k2.vehicle_accel + k3.vehicle_accel) * 2.0
                + k4.vehicle_accel,
            attitude_dot: k1.attitude_dot
                + (k2.attitude_dot + k3.attitude_dot) * 2.0
                + k4.attitude_dot,
            rate_dot: k1.rate_dot + (k2.rate_dot + k3.rate_dot) * 2.0 + k4.rate_dot,
            load_velocity: k1.load_velocity
                + (k2.load_velocity + k3.load_velocity) * 2.0
                + k4.load_velocity,
            load_accel: k1.load_accel + (k2.load_accel + k3.load_accel) * 2.0 + k4.load_accel,
        };
        self.state = advance(&s0, &sum, dt_s / 6.0);
        if self.load_attached {
            self.enforce_cable(taut);
        }
        if let Some(ground) = self.params.ground_down_m {
            self.enforce_ground(ground, dt_s);
        }
        self.last_external = *external;
    }

    /// Forces on each body other than the cable's: (vehicle, load), N, NED. The drag is each body's
    /// own, from its velocity at `s`; the tension that follows from these forces carries the load's
    /// drag to the vehicle as physics does.
    fn forces(&self, s: &PlantState, external: &ExternalInputs, q: &Vec3) -> (Vec3, Vec3) {
        let p = &self.params;
        let pair = disturbance_pair_n(
            &external.cable_accel_disturbance_radps2,
            q,
            p.vehicle_mass_kg,
            p.load_mass_kg,
            p.cable_length_m,
        );
        let (drag_vehicle, drag_load) = self.drag(s, &external.wind_ned_mps);
        let vehicle = self.airframe.thrust_force_ned_n(&s.vehicle_attitude)
            + E3 * (p.vehicle_mass_kg * p.gravity_mps2)
            - pair
            + drag_vehicle;
        let load =
            E3 * (p.load_mass_kg * p.gravity_mps2) + external.load_force_ned_n + pair + drag_load;
        (vehicle, load)
    }

    /// The cable tension that keeps the length constant, and the direction `q` (vehicle to load).
    /// Zero when the cable is slack or would have to push.
    fn tension(
        &self,
        s: &PlantState,
        external: &ExternalInputs,
        taut: bool,
    ) -> (f64, Vec3, Vec3, Vec3) {
        let p = &self.params;
        let (q, distance) = cable_direction(&s.vehicle_position_ned_m, &s.load_position_ned_m);
        let (f_vehicle, f_load) = self.forces(s, external, &q);
        if !taut {
            return (0.0, q, f_vehicle, f_load);
        }
        // q.(a_L - a_V) = -|dv_perp|^2 / d keeps the length: solve for the tension t.
        let centripetal = centripetal_mps2(
            &q,
            distance,
            &s.vehicle_velocity_ned_mps,
            &s.load_velocity_ned_mps,
        );
        let free = f_load / p.load_mass_kg - f_vehicle / p.vehicle_mass_kg;
        let reduced_mass =
            p.vehicle_mass_kg * p.load_mass_kg / (p.vehicle_mass_kg + p.load_mass_kg);
        let t = reduced_mass * (q.dot(&free) + centripetal);
        (t.max(0.0), q, f_vehicle, f_load)
    }

    fn rates(&self, s: &PlantState, external: &ExternalInputs, taut: bool) -> Rates {
        let p = &self.params;
        let (t, q, f_vehicle, f_load) = self.tension(s, external, taut);
        let (attitude_dot, rate_dot) = self
            .airframe
            .rotation_rates(&s.vehicle_attitude, &s.vehicle_rate_frd_radps);
        Rates {
            vehicle_velocity: s.vehicle_velocity_ned_mps,
            vehicle_accel: (f_vehicle + q * t) / p.vehicle_mass_kg,
            attitude_dot,
            rate_dot,
            load_velocity: s.load_velocity_ned_mps,
            load_accel: (f_load - q * t) / p.load_mass_kg,
        }
    }

    /// Whether the vehicle rests on the ground (with the rotors unable to lift it).
    pub fn vehicle_on_ground(&self) -> bool {
        self.params.ground_down_m.is_some_and(|g| {
            self.airframe.on_ground(
                &self.state.vehicle_position_ned_m,
                g,
                self.params.gravity_mps2,
            )
        })
    }

    /// The ground is a floor with friction for both bodies: no body goes below it, a body on it stops
    /// sinking and its horizontal motion dies out; a vehicle resting on it sits level (the ground's
    /// reaction torque), keeping its heading.
    fn enforce_ground(&mut self, ground: f64, dt_s: f64) {
        let friction = ground_friction(dt_s);
        let on_ground = self.vehicle_on_ground();
        let s = &mut self.state;
        for (p, v) in [
            (
                &mut s.vehicle_position_ned_m,
                &mut s.vehicle_velocity_ned_mps,
            ),
            (&mut s.load_position_ned_m, &mut s.load_velocity_ned_mps),
        ] {
            floor(p, v, ground, friction);
        }
        if on_ground {
            sit_level(&mut s.vehicle_attitude, &mut s.vehicle_rate_frd_radps);
        }
    }

    /// Keeps the cable at most `l` long. Corrections are mass-weighted along `q`, so they move neither
    /// the centre of mass nor the total momentum:
    /// - a cable that was pulling stays at length, with no relative radial velocity (removes the
    ///   integrator's drift);
    /// - a slack cable that reaches full length catches the load inelastically (the radial relative
    ///   velocity is removed, as a real rope that does not bounce).
    fn enforce_cable(&mut self, was_taut: bool) {
        let p = &self.params;
        let s = &mut self.state;
        enforce_cable(
            (
                &mut s.vehicle_position_ned_m,
                &mut s.vehicle_velocity_ned_mps,
                p.vehicle_mass_kg,
            ),
            (
                &mut s.load_position_ned_m,
                &mut s.load_velocity_ned_mps,
                p.load_mass_kg,
            ),
            p.cable_length_m,
            was_taut,
        );
    }
}

/// The ground's friction over a step of `dt_s`: the factor by which a body on it keeps its
/// horizontal velocity (a 0.05 s time constant).
pub(crate) fn ground_friction(dt_s: f64) -> f64 {
    (-dt_s / 0.05).exp()
}

/// The ground as a floor with friction for one body: it does not go below `ground`, stops sinking
/// on it, and its horizontal motion dies out by `friction` per step.
pub(crate) fn floor(p: &mut Vec3, v: &mut Vec3, ground: f64, friction: f64) {
    if p.z >= ground {
        p.z = ground;
        v.z = v.z.min(0.0);
        v.x *= friction;
        v.y *= friction;
    }
}

/// A vehicle resting on the ground sits level (the ground's reaction torque), keeping its heading.
pub(crate) fn sit_level(attitude: &mut Quat, rate_frd_radps: &mut Vec3) {
    let (_, _, yaw) = attitude.euler_angles();
    *attitude = Quat::from_euler_angles(0.0, 0.0, yaw);
    *rate_frd_radps = Vec3::zeros();
}

fn advance(s: &PlantState, k: &Rates, h: f64) -> PlantState {
    let q = s.vehicle_attitude.quaternion() + k.attitude_dot * h;
    PlantState {
        vehicle_position_ned_m: s.vehicle_position_ned_m + k.vehicle_velocity * h,
        vehicle_velocity_ned_mps: s.vehicle_velocity_ned_mps + k.vehicle_accel * h,
        vehicle_attitude: Quat::from_quaternion(q),
        vehicle_rate_frd_radps: s.vehicle_rate_frd_radps + k.rate_dot * h,
        load_position_ned_m: s.load_position_ned_m + k.load_velocity * h,
        load_velocity_ned_mps: s.load_velocity_ned_mps + k.load_accel * h,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;

    fn params(gravity: f64) -> PlantParams {
        PlantParams {
            vehicle_mass_kg: 2.0,
            vehicle_inertia_kgm2: [0.025, 0.0636, 0.0809],
            load_mass_kg: 1.0,
            cable_length_m: 1.2,
            gravity_mps2: gravity,
            max_thrust_n: 60.0,
            max_torque_nm: [2.0, 2.0, 1.0],
            rotor_time_constant_s: 0.02,
            ground_down_m: None,
            vehicle_drag_area_m2: 0.0,
            load_drag_area_m2: 0.0,
            air_density_kgpm3: SEA_LEVEL_AIR_DENSITY_KGPM3,
            autopilot: AttitudeGains {
                attitude_p: [6.5, 6.5, 2.8],
                max_rate_radps: [3.8, 3.8, 3.5],
                rate_p: [20.0; 3],
                rate_i: [5.0; 3],
                rate_d: [0.0; 3],
                rate_integral_limit: 0.3,
            },
        }
    }

    fn energy(p: &PlantParams, s: &PlantState, inertia: &Matrix3<f64>) -> f64 {
        let w = s.vehicle_rate_frd_radps;
        0.5 * p.vehicle_mass_kg * s.vehicle_velocity_ned_mps.norm_squared()
            + 0.5 * p.load_mass_kg * s.load_velocity_ned_mps.norm_squared()
            + 0.5 * w.dot(&(inertia * w))
            - p.gravity_mps2
                * (p.vehicle_mass_kg * s.vehicle_position_ned_m.z
                    + p.load_mass_kg * s.load_position_ned_m.z)
    }

    fn momentum(p: &PlantParams, s: &PlantState) -> Vec3 {
        s.vehicle_velocity_ned_mps * p.vehicle_mass_kg + s.load_velocity_ned_mps * p.load_mass_kg
    }

    fn angular_momentum(p: &PlantParams, s: &PlantState) -> Vec3 {
        s.vehicle_position_ned_m.cross(&s.vehicle_velocity_ned_mps) * p.vehicle_mass_kg
            + s.load_position_ned_m.cross(&s.load_velocity_ned_mps) * p.load_mass_kg
    }

    /// A tumbling vehicle and a load whirling on a taut cable, no thrust, no gravity: energy, linear and
    /// angular momentum are conserved, and the cable keeps its length.
    #[test]
    fn free_whirl_conserves_energy_and_momentum() {
        let p = params(0.0);
        let mut s = PlantState::hanging(Vec3::new(0.0, 0.0, -3.0), p.cable_length_m);
        s.load_velocity_ned_mps = Vec3::new(1.5, 0.7, 0.0);
        s.vehicle_velocity_ned_mps = Vec3::new(-0.5, 0.1, 0.3);
        s.vehicle_rate_frd_radps = Vec3::new(0.5, -1.0, 2.0);
        // Start with no radial relative velocity so the cable is taut and stays so.
        let q = (s.load_position_ned_m - s.vehicle_position_ned_m).normalize();
        let dv = s.load_velocity_ned_mps - s.vehicle_velocity_ned_mps;
        s.load_velocity_ned_mps -= q * q.dot(&dv);
        let mut plant = Plant::new(p, s);
        let (e0, m0, l0) = (
            energy(&p, plant.state(), &plant.airframe.inertia),
            momentum(&p, plant.state()),
            angular_momentum(&p, plant.state()),
        );
        let mut min_tension = f64::INFINITY;
        for _ in 0..10_000 {
            plant.step_mechanics(0.0, Vec3::zeros(), &ExternalInputs::default(), 1e-3);
            min_tension = min_tension.min(plant.tension_n());
        }
        let s = plant.state();
        let e1 = energy(&p, s, &plant.airframe.inertia);
        assert!(((e1 - e0) / e0).abs() < 1e-7, "energy {e0} -> {e1}");
        assert!((momentum(&p, s) - m0).norm() < 1e-9);
        assert!(
            (angular_momentum(&p, s) - l0).norm() < 1e-6 * l0.norm(),
            "{} vs {}",
            angular_momentum(&p, s),
            l0
        );
        assert!(plant.cable_stretch_m().abs() < 1e-9);
        assert!(
            min_tension > 0.1,
            "the cable must be pulling throughout: {min_tension}"
        );
    }

    /// With gravity and no thrust both bodies fall while the load swings: the total energy, potential
    /// included, is conserved.
    #[test]
    fn falling_pendulum_conserves_energy() {
        let p = params(9.81);
        let mut s = PlantState::hanging(Vec3::new(0.0, 0.0, -3.0), p.cable_length_m);
        s.load_velocity_ned_mps = Vec3::new(0.8, 0.0, 0.0);
        let mut plant = Plant::new(p, s);
        let e0 = energy(&p, plant.state(), &plant.airframe.inertia);
        for _ in 0..3000 {
            plant.step_mechanics(0.0, Vec3::zeros(), &ExternalInputs::default(), 1e-3);
        }
        let e1 = energy(&p, plant.state(), &plant.airframe.inertia);
        assert!((e1 - e0).abs() < 1e-6 * (1.0 + e0.abs()), "{e0} -> {e1}");
    }

    /// A push up on the load stronger than its weight slackens the cable (it cannot push); the load
    /// rises towards the vehicle and the tension is zero.
    #[test]
    fn cable_goes_slack_when_the_load_is_pushed_up() {
        let p = params(9.81);
        let s = PlantState::hanging(Vec3::new(0.0, 0.0, -3.0), p.cable_length_m);
        let mut plant = Plant::new(p, s);
        let push = ExternalInputs {
            load_force_ned_n: Vec3::new(0.0, 0.0, -15.0),
            ..Default::default()
        };
        let hover = (p.vehicle_mass_kg) * p.gravity_mps2;
        for _ in 0..200 {
            plant.step_mechanics(hover, Vec3::zeros(), &push, 1e-3);
        }
        assert_eq!(plant.tension_n(), 0.0);
        assert!(
            plant.cable_stretch_m() < -0.05,
            "slack by {}",
            plant.cable_stretch_m()
        );
        // The vehicle, held by its own weight's thrust, has not moved.
        assert!((plant.state().vehicle_position_ned_m - s.vehicle_position_ned_m).norm() < 1e-9);
    }

    /// A slack cable snapping taut conserves momentum and loses energy (an inelastic catch).
    #[test]
    fn snap_taut_conserves_momentum_and_dissipates() {
        let p = params(0.0);
        let mut s = PlantState::hanging(Vec3::new(0.0, 0.0, -3.0), p.cable_length_m);
        s.load_position_ned_m -= E3 * 0.3; // 0.3 m of slack
        s.load_velocity_ned_mps = E3 * 2.0; // flying away from the vehicle
        let mut plant = Plant::new(p, s);
        let (e0, m0) = (
            energy(&p, plant.state(), &plant.airframe.inertia),
            momentum(&p, plant.state()),
        );
        for _ in 0..400 {
            plant.step_mechanics(0.0, Vec3::zeros(), &ExternalInputs::default(), 1e-3);
        }
        let st = *plant.state();
        assert!((momentum(&p, &st) - m0).norm() < 1e-9);
        assert!(
            energy(&p, &st, &plant.airframe.inertia) < 0.5 * e0,
            "the catch dissipates the radial energy"
        );
        assert!(plant.cable_stretch_m() <= 1e-9);
        // After the catch both bodies move together at the centre-of-mass velocity.
        assert!((st.load_velocity_ned_mps - st.vehicle_velocity_ned_mps).norm() < 1e-6);
    }

    /// The autopilot holds level hover: thrust equal to the weight keeps the vehicle where it is.
    #[test]
    fn autopilot_holds_level_hover() {
        let p = params(9.81);
        let s = PlantState::hanging(Vec3::new(0.0, 0.0, -3.0), p.cable_length_m);
        let mut plant = Plant::new(p, s);
        let target = AttitudeTarget {
            attitude: Quat::identity(),
            thrust_n: 3.0 * 9.81,
            body_rate_ff_radps: None,
        };
        for _ in 0..2000 {
            plant.step(&target, &ExternalInputs::default(), 1e-3);
        }
        assert!((plant.state().vehicle_position_ned_m - s.vehicle_position_ned_m).norm() < 1e-9);
        assert!(plant.state().vehicle_attitude.angle() < 1e-12);
        assert!((plant.tension_n() - 9.81).abs() < 1e-9);
    }

    /// A released load falls free and pulls nothing: the vehicle alone holds hover at its own weight.
    #[test]
    fn released_load_falls_away() {
        let p = params(9.81);
        let s = PlantState::hanging(Vec3::new(0.0, 0.0, -3.0), p.cable_length_m);
        let mut plant = Plant::new(p, s);
        plant.release_load();
        // Rotors already at the bare vehicle's hover thrust.
        plant.step_mechanics(2.0 * 9.81, Vec3::zeros(), &ExternalInputs::default(), 1e-3);
        let s = *plant.state();
        let target = AttitudeTarget {
            attitude: Quat::identity(),
            thrust_n: 2.0 * 9.81,
            body_rate_ff_radps: None,
        };
        for _ in 0..1000 {
            plant.step(&target, &ExternalInputs::default(), 1e-3);
        }
        assert!((plant.state().vehicle_position_ned_m - s.vehicle_position_ned_m).norm() < 1e-9);
        let fallen = plant.state().load_position_ned_m.z - s.load_position_ned_m.z;
        let expected = s.load_velocity_ned_mps.z * 1.0 + 0.5 * 9.81;
        assert!(
            (fallen - expected).abs() < 1e-6,
            "fell {fallen} m, expected {expected} m"
        );
        assert_eq!(plant.tension_n(), 0.0);
    }

    /// `params` with the drag areas of the windy scenario: Cd A 0.05 m^2 (vehicle), 0.025 m^2 (load).
    fn draggy(gravity: f64) -> PlantParams {
        PlantParams {
            vehicle_drag_area_m2: 0.05,
            load_drag_area_m2: 0.025,
            ..params(gravity)
        }
    }

    /// The drag is 0.5 rho CdA |v_rel| v_rel: along the air's velocity relative to the body, against
    /// the body's velocity relative to the air, zero when the two move together.
    #[test]
    fn drag_opposes_the_velocity_through_the_air() {
        let wind = Vec3::new(3.0, -1.0, 0.5);
        for body in [
            Vec3::zeros(),
            Vec3::new(1.0, 2.0, -3.0),
            Vec3::new(-4.0, 0.0, 0.0),
            wind,
        ] {
            let f = drag_ned_n(1.225, 0.05, &wind, &body);
            let relative = wind - body;
            assert!(f.dot(&relative) >= 0.0);
            assert!(f.cross(&relative).norm() < 1e-12);
            assert!((f.norm() - 0.5 * 1.225 * 0.05 * relative.norm_squared()).abs() < 1e-12);
        }
        assert_eq!(
            drag_ned_n(1.225, 0.05, &wind, &wind),
            Vec3::zeros(),
            "moving with the air"
        );
        assert_eq!(
            drag_ned_n(1.225, 0.0, &wind, &Vec3::zeros()),
            Vec3::zeros(),
            "no area"
        );
    }

    /// Still air and still bodies: no drag, and the hover of `autopilot_holds_level_hover` holds
    /// with the drag areas set.
    #[test]
    fn no_drag_when_the_air_and_the_bodies_are_still() {
        let p = draggy(9.81);
        let s = PlantState::hanging(Vec3::new(0.0, 0.0, -3.0), p.cable_length_m);
        let mut plant = Plant::new(p, s);
        assert_eq!(plant.drag_ned_n(), (Vec3::zeros(), Vec3::zeros()));
        let target = AttitudeTarget {
            attitude: Quat::identity(),
            thrust_n: 3.0 * 9.81,
            body_rate_ff_radps: None,
        };
        for _ in 0..2000 {
            plant.step(&target, &ExternalInputs::default(), 1e-3);
        }
        // The integrator's rounding leaves speeds of 1e-16 m/s, drags of 1e-32 N.
        let (v, l) = plant.drag_ned_n();
        assert!(v.norm() < 1e-20 && l.norm() < 1e-20, "{v} {l}");
        assert!((plant.state().vehicle_position_ned_m - s.vehicle_position_ned_m).norm() < 1e-9);
    }

    /// A released load falls from rest in still air as `v = v_t tanh(g t / v_t)`, towards its
    /// terminal speed `v_t = sqrt(2 m g / (rho CdA))`; the vehicle coasting level in still air
    /// slows as `v0 / (1 + k v0 t / m)`, `k = rho CdA / 2`.
    #[test]
    fn drag_slows_each_body_as_the_analytic_solution() {
        let p = draggy(9.81);
        let mut s = PlantState::hanging(Vec3::new(0.0, 0.0, -3.0), p.cable_length_m);
        s.vehicle_velocity_ned_mps = Vec3::new(8.0, 0.0, 0.0);
        s.load_velocity_ned_mps = Vec3::zeros();
        let mut plant = Plant::new(p, s);
        plant.release_load();
        // Thrust equal to the vehicle's weight: only the drag acts on it.
        let hover = p.vehicle_mass_kg * p.gravity_mps2;
        let t = 3.0;
        for _ in 0..3000 {
            plant.step_mechanics(hover, Vec3::zeros(), &ExternalInputs::default(), 1e-3);
        }
        let k = |area: f64| 0.5 * p.air_density_kgpm3 * area;
        let v_t = (p.load_mass_kg * p.gravity_mps2 / k(p.load_drag_area_m2)).sqrt();
        let falling = v_t * (p.gravity_mps2 * t / v_t).tanh();
        let v = plant.state().load_velocity_ned_mps;
        assert!((v.z - falling).abs() < 1e-8, "{} vs {falling}", v.z);
        let coasting = 8.0 / (1.0 + k(p.vehicle_drag_area_m2) * 8.0 * t / p.vehicle_mass_kg);
        let v = plant.state().vehicle_velocity_ned_mps;
        assert!((v.x - coasting).abs() < 1e-8, "{} vs {coasting}", v.x);
        assert!(v.z.abs() < 1e-12);
    }

    /// In a steady wind, with the thrust vector that balances the weight and both drags, the
    /// constrained equilibrium is both bodies still, the load hanging downwind at
    /// `tan(theta) = |D_L| / (m_L g)` (the load's balance of weight, drag and tension). Started
    /// there, the plant stays; started with the load hanging straight down, the swing and the
    /// drift die out by the drag and it settles there.
    #[test]
    fn a_load_in_a_steady_wind_hangs_at_the_equilibrium_angle() {
        let p = draggy(9.81);
        let wind = Vec3::new(0.0, 5.0, 0.0); // from the west
        let external = ExternalInputs {
            wind_ned_mps: wind,
            ..Default::default()
        };
        let still = Vec3::zeros();
        let drag_load = drag_ned_n(p.air_density_kgpm3, p.load_drag_area_m2, &wind, &still);
        let drag_vehicle = drag_ned_n(p.air_density_kgpm3, p.vehicle_drag_area_m2, &wind, &still);
        let theta = (drag_load.norm() / (p.load_mass_kg * p.gravity_mps2)).atan();
        // 5 m/s on 0.025 m^2: 0.383 N, 2.24 deg.
        assert!((drag_load.norm() - 0.3828125).abs() < 1e-9);
        assert!(
            (theta.to_degrees() - 2.2353).abs() < 1e-3,
            "{}",
            theta.to_degrees()
        );
        // T r3 = total weight + total drag (the rotors push up and upwind).
        let weight = E3 * ((p.vehicle_mass_kg + p.load_mass_kg) * p.gravity_mps2);
        let thrust = weight + drag_vehicle + drag_load;
        let attitude = Quat::rotation_between(&E3, &(thrust / thrust.norm())).unwrap();
        let thrust_n = thrust.norm();
        let at_rest = |cable: Vec3| PlantState {
            vehicle_position_ned_m: Vec3::new(0.0, 0.0, -4.2),
            vehicle_velocity_ned_mps: Vec3::zeros(),
            vehicle_attitude: attitude,
            vehicle_rate_frd_radps: Vec3::zeros(),
            load_position_ned_m: Vec3::new(0.0, 0.0, -4.2) + cable * p.cable_length_m,
            load_velocity_ned_mps: Vec3::zeros(),
        };
        let downwind = Vec3::new(0.0, theta.sin(), theta.cos());
        let mut plant = Plant::new(p, at_rest(downwind));
        for _ in 0..20_000 {
            plant.step_mechanics(thrust_n, Vec3::zeros(), &external, 1e-3);
        }
        let s = plant.state();
        assert!(s.vehicle_velocity_ned_mps.norm() < 1e-9);
        assert!(s.load_velocity_ned_mps.norm() < 1e-9);
        assert!((s.vehicle_position_ned_m - Vec3::new(0.0, 0.0, -4.2)).norm() < 1e-8);
        assert!((plant.tension_n() - (p.load_mass_kg * p.gravity_mps2) / theta.cos()).abs() < 1e-9);

        let mut plant = Plant::new(p, at_rest(E3));
        for _ in 0..200_000 {
            plant.step_mechanics(thrust_n, Vec3::zeros(), &external, 1e-3);
        }
        let s = plant.state();
        let cable = (s.load_position_ned_m - s.vehicle_position_ned_m).normalize();
        let angle = cable.y.atan2(cable.z);
        assert!(
            (angle - theta).abs() < 1e-4,
            "settled at {} deg, expected {} deg",
            angle.to_degrees(),
            theta.to_degrees()
        );
        assert!(cable.x.abs() < 1e-6);
        assert!(s.vehicle_velocity_ned_mps.norm() < 1e-4);
    }

    /// Falling and whirling in a wind with no thrust, the total momentum changes by the weight's
    /// impulse plus the drags' (trapezoid over each step); the cable's forces are internal.
    #[test]
    fn the_momentum_changes_by_the_impulse_of_gravity_and_drag() {
        let p = draggy(9.81);
        let mut s = PlantState::hanging(Vec3::new(0.0, 0.0, -3.0), p.cable_length_m);
        s.load_velocity_ned_mps = Vec3::new(1.5, 0.7, 0.0);
        s.vehicle_velocity_ned_mps = Vec3::new(-0.5, 0.1, 0.0);
        let external = ExternalInputs {
            wind_ned_mps: Vec3::new(4.0, -3.0, 0.5),
            ..Default::default()
        };
        let mut plant = Plant::new(p, s);
        let m0 = momentum(&p, plant.state());
        let drag_now = |plant: &Plant| {
            let (v, l) = plant.drag(plant.state(), &external.wind_ned_mps);
            v + l
        };
        let dt = 1e-3;
        let mut impulse = Vec3::zeros();
        let mut before = drag_now(&plant);
        for _ in 0..2000 {
            plant.step_mechanics(0.0, Vec3::zeros(), &external, dt);
            let after = drag_now(&plant);
            impulse += (before + after) * (0.5 * dt);
            before = after;
        }
        let (v, l) = plant.drag_ned_n();
        assert_eq!(
            v + l,
            before,
            "drag_ned_n is the drag under the last step's wind"
        );
        let weight = E3 * ((p.vehicle_mass_kg + p.load_mass_kg) * p.gravity_mps2 * 2.0);
        let change = momentum(&p, plant.state()) - m0;
        assert!(impulse.norm() > 1.0, "the drag does act: {impulse}");
        assert!(
            (change - weight - impulse).norm() < 1e-6,
            "{change} vs {} + {impulse}",
            weight
        );
    }

    /// A tilt step is tracked like a stock autopilot: within 10 % by 0.5 s, no overshoot beyond 20 %.
    #[test]
    fn autopilot_tracks_a_tilt_step() {
        let p = params(9.81);
        let mut plant = Plant::new(
            p,
            PlantState::hanging(Vec3::new(0.0, 0.0, -30.0), p.cable_length_m),
        );
        let target = AttitudeTarget {
            attitude: Quat::from_euler_angles(0.2, 0.0, 0.0),
            thrust_n: 3.0 * 9.81,
            body_rate_ff_radps: None,
        };
        let mut peak = 0.0f64;
        let mut roll = 0.0;
        for k in 0..1000 {
            plant.step(&target, &ExternalInputs::default(), 1e-3);
            roll = plant.state().vehicle_attitude.euler_angles().0;
            peak = peak.max(roll);
            if k == 499 {
                assert!((roll - 0.2f64).abs() < 0.02, "roll at 0.5 s: {roll}");
            }
        }
        assert!(peak < 0.24, "overshoot: {peak}");
        assert!((roll - 0.2f64).abs() < 0.01);
    }
}
