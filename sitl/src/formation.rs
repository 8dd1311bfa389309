//! The formation plant: 2 to 4 vehicles carrying one point-mass load, each on its own cable.
//!
//! Each vehicle is the single plant's quad ([`crate::vehicle`]: its own autopilot attitude loop,
//! rotors with lag and saturation, its own cable length). Each cable is a unilateral constraint
//! between its vehicle and the load that goes taut and slack on its own, as the single plant's
//! cable does, and by the same code (the crate's `cable` module and [`crate::plant`]'s): the
//! cable's geometry, the correction
//! that keeps a cable at length and catches the load when a slack cable reaches full length, the
//! `d2` disturbance pair, the ground and the air's drag. Pushes and wind act on the load as in
//! the single plant ([`ExternalInputs`]); the wind blows on every vehicle too.
//!
//! What is the formation's own is the tensions: several taut cables pull on the one load, so the
//! tensions that keep every taut cable at length without any pushing are the solution of a small
//! linear complementarity problem (the `tensions` submodule), where the single plant's is one
//! division.
//!
//! A formation is 2 to 4 vehicles; one vehicle is accepted too: it is the single [`crate::Plant`]
//! (the tests check that the two agree).
//!
//! Conventions as the crate's: NED world, FRD body, SI units; `q_i` is the unit vector from
//! vehicle `i` to the load, and cable `i` pulls vehicle `i` by `+T_i q_i`, the load by `-T_i q_i`.

use crate::autopilot::AttitudeTarget;
use crate::cable::{
    cable_direction, centripetal_mps2, disturbance_pair_n, enforce_cable, TAUT_TOLERANCE_M,
};
use crate::plant::{
    drag_ned_n, floor, ground_friction, sea_level_air_density, sit_level, ExternalInputs,
    PlantParams, PlantState,
};
use crate::vehicle::{Airframe, VehicleParams, VehicleState};
use crate::{Quat, Vec3};
use nalgebra::{Matrix4, Quaternion, Vector4};
use serde::{Deserialize, Serialize};

#[cfg(test)]
mod reference;
mod tensions;
#[cfg(test)]
mod tests;

use tensions::{cable_tensions, CableSet};

const E3: Vec3 = Vec3::new(0.0, 0.0, 1.0);

/// The most vehicles a formation has.
pub const MAX_VEHICLES: usize = 4;

/// After a step, the cables are corrected in turn, this many passes at most: correcting one moves
/// the load and so changes the others' lengths, by less at every pass.
const CABLE_PASSES: usize = 100;
/// The passes end once a pass's corrections sum to less than this (m plus m/s).
const CABLE_CONVERGED: f64 = 1e-13;

/// The formation's physical parameters (the truth).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationParams {
    /// The vehicles, each with its own cable's length: 1 to [`MAX_VEHICLES`].
    pub vehicles: Vec<VehicleParams>,
    /// Load mass, kg.
    pub load_mass_kg: f64,
    /// Gravity, m/s^2 (along +e3, down).
    pub gravity_mps2: f64,
    /// Height of the ground as a NED down coordinate, m (`None`: no ground).
    #[serde(default)]
    pub ground_down_m: Option<f64>,
    /// The load's drag area `Cd A`, m^2 (default 0: no drag).
    #[serde(default)]
    pub load_drag_area_m2: f64,
    /// Air density, kg/m^3 (default: the ISA's at sea level, 1.225).
    #[serde(default = "sea_level_air_density")]
    pub air_density_kgpm3: f64,
}

impl FormationParams {
    /// The single plant's parameters as a formation of one vehicle.
    pub fn single(p: &PlantParams) -> Self {
        Self {
            vehicles: vec![p.vehicle()],
            load_mass_kg: p.load_mass_kg,
            gravity_mps2: p.gravity_mps2,
            ground_down_m: p.ground_down_m,
            load_drag_area_m2: p.load_drag_area_m2,
            air_density_kgpm3: p.air_density_kgpm3,
        }
    }

    /// The number of vehicles (and of cables).
    pub fn count(&self) -> usize {
        self.vehicles.len()
    }

    /// Checks the parameters' ranges; returns the name of the first bad one (`"vehicles"` for a
    /// count outside 1 to [`MAX_VEHICLES`]).
    pub fn validate(&self) -> Result<(), &'static str> {
        if self.vehicles.is_empty() || self.vehicles.len() > MAX_VEHICLES {
            return Err("vehicles");
        }
        for vehicle in &self.vehicles {
            vehicle.validate()?;
        }
        let ok = |x: f64| x.is_finite() && x > 0.0;
        if !ok(self.load_mass_kg) {
            return Err("load_mass_kg");
        }
        if !(self.gravity_mps2.is_finite() && self.gravity_mps2 >= 0.0) {
            return Err("gravity_mps2");
        }
        if !(self.load_drag_area_m2.is_finite() && self.load_drag_area_m2 >= 0.0) {
            return Err("load_drag_area_m2");
        }
        if !ok(self.air_density_kgpm3) {
            return Err("air_density_kgpm3");
        }
        Ok(())
    }
}

/// The unit direction, NED, from a vehicle to the load of a cable at `cone_angle_rad` from the
/// vertical whose vehicle lies at azimuth `azimuth_rad` from the load (rad, from north towards
/// east): the vehicle is up and out along the azimuth, `q` points down and in.
pub fn cone_direction(cone_angle_rad: f64, azimuth_rad: f64) -> Vec3 {
    let (s, c) = cone_angle_rad.sin_cos();
    Vec3::new(-s * azimuth_rad.cos(), -s * azimuth_rad.sin(), c)
}

/// The mechanical state: every vehicle and the load, NED.
#[derive(Debug, Clone, PartialEq)]
pub struct FormationState {
    /// The vehicles, in the order of [`FormationParams::vehicles`].
    pub vehicles: Vec<VehicleState>,
    /// Load position, m.
    pub load_position_ned_m: Vec3,
    /// Load velocity, m/s.
    pub load_velocity_ned_mps: Vec3,
}

impl FormationState {
    /// The load still at `load_position_ned_m`, each vehicle `i` at rest and level at
    /// `p_L - l_i q_i`, its cable taut at `cone_angle_rad` from the vertical, the vehicles evenly in
    /// azimuth with vehicle 0 at `heading_rad` (from north towards east) and vehicle `i` at
    /// `heading + 2 pi i / N` ([`cone_direction`]).
    pub fn cone(
        params: &FormationParams,
        load_position_ned_m: Vec3,
        cone_angle_rad: f64,
        heading_rad: f64,
    ) -> Self {
        let n = params.count();
        let vehicles = params
            .vehicles
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let azimuth = heading_rad + core::f64::consts::TAU * i as f64 / n as f64;
                let q = cone_direction(cone_angle_rad, azimuth);
                VehicleState::at_rest(load_position_ned_m - q * v.cable_length_m)
            })
            .collect();
        Self {
            vehicles,
            load_position_ned_m,
            load_velocity_ned_mps: Vec3::zeros(),
        }
    }

    /// The single plant's state as a formation of one.
    pub fn from_plant(s: &PlantState) -> Self {
        Self {
            vehicles: vec![VehicleState {
                position_ned_m: s.vehicle_position_ned_m,
                velocity_ned_mps: s.vehicle_velocity_ned_mps,
                attitude: s.vehicle_attitude,
                rate_frd_radps: s.vehicle_rate_frd_radps,
            }],
            load_position_ned_m: s.load_position_ned_m,
            load_velocity_ned_mps: s.load_velocity_ned_mps,
        }
    }

    /// Cable `i`'s unit direction `q_i` from vehicle `i` to the load, NED.
    pub fn cable_direction(&self, i: usize) -> Vec3 {
        cable_direction(&self.vehicles[i].position_ned_m, &self.load_position_ned_m).0
    }
}

/// The formation plant: its state, and every vehicle's rotors and autopilot.
#[derive(Debug, Clone)]
pub struct Formation {
    params: FormationParams,
    airframes: Vec<Airframe>,
    state: FormationState,
    /// The forces of the last step, to compute the tensions on demand.
    last_external: ExternalInputs,
}

/// Time derivative of one vehicle's state.
struct VehicleRates {
    velocity: Vec3,
    accel: Vec3,
    attitude_dot: Quaternion<f64>,
    rate_dot: Vec3,
}

/// Time derivative of the mechanical state.
struct Rates {
    vehicles: Vec<VehicleRates>,
    load_velocity: Vec3,
    load_accel: Vec3,
}

impl Rates {
    /// RK4's weighted sum `k1 + 2 (k2 + k3) + k4`.
    fn rk4(k1: &Self, k2: &Self, k3: &Self, k4: &Self) -> Self {
        let sum3 = |a: Vec3, b: Vec3, c: Vec3, d: Vec3| a + (b + c) * 2.0 + d;
        let vehicles = (0..k1.vehicles.len())
            .map(|i| {
                let [a, b, c, d] = [
                    &k1.vehicles[i],
                    &k2.vehicles[i],
                    &k3.vehicles[i],
                    &k4.vehicles[i],
                ];
                VehicleRates {
                    velocity: sum3(a.velocity, b.velocity, c.velocity, d.velocity),
                    accel: sum3(a.accel, b.accel, c.accel, d.accel),
                    attitude_dot: a.attitude_dot
                        + (b.attitude_dot + c.attitude_dot) * 2.0
                        + d.attitude_dot,
                    rate_dot: sum3(a.rate_dot, b.rate_dot, c.rate_dot, d.rate_dot),
                }
            })
            .collect();
        Self {
            vehicles,
            load_velocity: sum3(
                k1.load_velocity,
                k2.load_velocity,
                k3.load_velocity,
                k4.load_velocity,
            ),
            load_accel: sum3(k1.load_accel, k2.load_accel, k3.load_accel, k4.load_accel),
        }
    }
}

/// The forces at one state: each cable's direction and length, and the forces other than the
/// cables' on each vehicle and on the load, N, NED.
struct Forces {
    q: Vec<Vec3>,
    distance_m: Vec<f64>,
    vehicles: Vec<Vec3>,
    load: Vec3,
}

impl Formation {
    /// A formation at `state`, each vehicle's rotors making its hover thrust `(m_i + m_L/N) g`.
    ///
    /// # Panics
    /// If `state` has not one vehicle per vehicle of `params`, or there are more than
    /// [`MAX_VEHICLES`].
    pub fn new(params: FormationParams, state: FormationState) -> Self {
        let n = params.count();
        assert!(
            (1..=MAX_VEHICLES).contains(&n),
            "a formation has 1 to {MAX_VEHICLES} vehicles, not {n}"
        );
        assert_eq!(state.vehicles.len(), n, "one state per vehicle");
        let airframes = params
            .vehicles
            .iter()
            .map(|v| {
                let hover =
                    (v.vehicle_mass_kg + params.load_mass_kg / n as f64) * params.gravity_mps2;
                Airframe::new(*v, hover)
            })
            .collect();
        Self {
            airframes,
            state,
            last_external: ExternalInputs::default(),
            params,
        }
    }

    /// The mechanical state.
    pub fn state(&self) -> &FormationState {
        &self.state
    }

    /// The parameters.
    pub fn params(&self) -> &FormationParams {
        &self.params
    }

    /// The number of vehicles.
    pub fn count(&self) -> usize {
        self.params.count()
    }

    /// The collective thrust vehicle `i`'s rotors make now, N.
    pub fn thrust_n(&self, i: usize) -> f64 {
        self.airframes[i].thrust_n
    }

    /// Vehicle `i`'s thrust vector `T r3` that acts now, NED, N.
    pub fn thrust_vector_ned_n(&self, i: usize) -> Vec3 {
        -self.airframes[i].thrust_force_ned_n(&self.state.vehicles[i].attitude)
    }

    /// `|p_L - p_i| - l_i`, m: negative when cable `i` is slack.
    pub fn cable_stretch_m(&self, i: usize) -> f64 {
        (self.state.load_position_ned_m - self.state.vehicles[i].position_ned_m).norm()
            - self.params.vehicles[i].cable_length_m
    }

    /// Whether cable `i` is at full length.
    pub fn cable_taut(&self, i: usize) -> bool {
        self.cable_stretch_m(i) > -TAUT_TOLERANCE_M
    }

    /// Every cable's tension now, under the forces of the last step, N (0 for a slack cable).
    pub fn tensions_n(&self) -> Vec<f64> {
        let forces = self.forces(&self.state, &self.last_external);
        let t = self.tensions(&self.state, &forces, self.taut_cables());
        t.iter().take(self.count()).copied().collect()
    }

    /// The air's drag on each vehicle and on the load now, under the last step's wind, N, NED.
    pub fn drag_ned_n(&self) -> (Vec<Vec3>, Vec3) {
        let wind = &self.last_external.wind_ned_mps;
        let rho = self.params.air_density_kgpm3;
        let vehicles = (self.params.vehicles.iter().zip(&self.state.vehicles))
            .map(|(p, s)| drag_ned_n(rho, p.vehicle_drag_area_m2, wind, &s.velocity_ned_mps))
            .collect();
        let load = drag_ned_n(
            rho,
            self.params.load_drag_area_m2,
            wind,
            &self.state.load_velocity_ned_mps,
        );
        (vehicles, load)
    }

    /// Whether vehicle `i` rests on the ground (with its rotors unable to lift it).
    pub fn vehicle_on_ground(&self, i: usize) -> bool {
        self.params.ground_down_m.is_some_and(|g| {
            self.airframes[i].on_ground(
                &self.state.vehicles[i].position_ned_m,
                g,
                self.params.gravity_mps2,
            )
        })
    }

    /// Advances `dt_s`: vehicle `i`'s autopilot flies `targets[i]`, the rotors follow, the bodies
    /// move.
    ///
    /// # Panics
    /// Unless there is one target per vehicle.
    pub fn step(&mut self, targets: &[AttitudeTarget], external: &ExternalInputs, dt_s: f64) {
        assert_eq!(targets.len(), self.count(), "one target per vehicle");
        for ((airframe, target), s) in self
            .airframes
            .iter_mut()
            .zip(targets)
            .zip(&self.state.vehicles)
        {
            airframe.drive(target, &s.attitude, &s.rate_frd_radps, dt_s);
        }
        self.integrate(external, dt_s);
    }

    /// Advances the bodies alone by `dt_s`, vehicle `i`'s rotors making `thrusts_n[i]` (N) and
    /// `torques_frd_nm[i]` (N m, FRD), no autopilot: for tests of the mechanics.
    ///
    /// # Panics
    /// Unless there is one thrust and one torque per vehicle.
    pub fn step_mechanics(
        &mut self,
        thrusts_n: &[f64],
        torques_frd_nm: &[Vec3],
        external: &ExternalInputs,
        dt_s: f64,
    ) {
        assert_eq!(thrusts_n.len(), self.count(), "one thrust per vehicle");
        assert_eq!(torques_frd_nm.len(), self.count(), "one torque per vehicle");
        for ((airframe, &t), torque) in self.airframes.iter_mut().zip(thrusts_n).zip(torques_frd_nm)
        {
            airframe.thrust_n = t;
            airframe.torque_frd_nm = *torque;
        }
        self.integrate(external, dt_s);
    }

    /// The cables at full length now.
    fn taut_cables(&self) -> CableSet {
        (0..self.count())
            .filter(|&i| self.cable_taut(i))
            .fold(0, |set, i| set | (1 << i))
    }

    fn integrate(&mut self, external: &ExternalInputs, dt_s: f64) {
        // A cable can pull only if it is at full length at the start of the step.
        let taut = self.taut_cables();
        let s0 = self.state.clone();
        let k1 = self.rates(&s0, external, taut);
        let s1 = advance(&s0, &k1, dt_s * 0.5);
        let k2 = self.rates(&s1, external, taut);
        let s2 = advance(&s0, &k2, dt_s * 0.5);
        let k3 = self.rates(&s2, external, taut);
        let s3 = advance(&s0, &k3, dt_s);
        let k4 = self.rates(&s3, external, taut);
        self.state = advance(&s0, &Rates::rk4(&k1, &k2, &k3, &k4), dt_s / 6.0);
        self.enforce_cables(taut);
        if let Some(ground) = self.params.ground_down_m {
            self.enforce_ground(ground, dt_s);
        }
        self.last_external = *external;
    }

    /// The forces other than the cables' at `s` ([`crate::Plant`]'s, per cable and per vehicle):
    /// on vehicle `i` its thrust, weight, drag and `-pair_i`; on the load its weight, the push,
    /// its drag and every cable's `+pair_i` (the `d2` disturbance on each cable's swing).
    fn forces(&self, s: &FormationState, external: &ExternalInputs) -> Forces {
        let p = &self.params;
        let wind = &external.wind_ned_mps;
        let n = self.count();
        let mut forces = Forces {
            q: Vec::with_capacity(n),
            distance_m: Vec::with_capacity(n),
            vehicles: Vec::with_capacity(n),
            load: E3 * (p.load_mass_kg * p.gravity_mps2) + external.load_force_ned_n,
        };
        for ((vp, vs), airframe) in p.vehicles.iter().zip(&s.vehicles).zip(&self.airframes) {
            let (q, distance) = cable_direction(&vs.position_ned_m, &s.load_position_ned_m);
            let pair = disturbance_pair_n(
                &external.cable_accel_disturbance_radps2,
                &q,
                vp.vehicle_mass_kg,
                p.load_mass_kg,
                vp.cable_length_m,
            );
            let drag = drag_ned_n(
                p.air_density_kgpm3,
                vp.vehicle_drag_area_m2,
                wind,
                &vs.velocity_ned_mps,
            );
            forces.vehicles.push(
                airframe.thrust_force_ned_n(&vs.attitude)
                    + E3 * (vp.vehicle_mass_kg * p.gravity_mps2)
                    - pair
                    + drag,
            );
            forces.load += pair;
            forces.q.push(q);
            forces.distance_m.push(distance);
        }
        forces.load += drag_ned_n(
            p.air_density_kgpm3,
            p.load_drag_area_m2,
            wind,
            &s.load_velocity_ned_mps,
        );
        forces
    }

    /// The tensions at `s` under `forces` with the cables `taut` able to pull, N.
    ///
    /// Cable `i` keeps its length while `q_i.(a_L - a_i) = -|dv_i,perp|^2 / d_i`; with
    /// `a_i = (f_i + T_i q_i)/m_i` and `a_L = (f_L - sum_j T_j q_j)/m_L` that is `A T = b`, with
    /// `A_ij = q_i.q_j / m_L + delta_ij / m_i` and `b_i = q_i.(f_L/m_L - f_i/m_i) + |dv_perp|^2/d`
    /// (for one cable, the single plant's `T = mu b`). A cable cannot push: `cable_tensions`.
    fn tensions(&self, s: &FormationState, forces: &Forces, taut: CableSet) -> Vector4<f64> {
        let p = &self.params;
        let mut a = Matrix4::zeros();
        let mut b = Vector4::zeros();
        for (i, vp) in p.vehicles.iter().enumerate() {
            if taut & (1 << i) == 0 {
                continue;
            }
            let q = &forces.q[i];
            let free = forces.load / p.load_mass_kg - forces.vehicles[i] / vp.vehicle_mass_kg;
            let centripetal = centripetal_mps2(
                q,
                forces.distance_m[i],
                &s.vehicles[i].velocity_ned_mps,
                &s.load_velocity_ned_mps,
            );
            b[i] = q.dot(&free) + centripetal;
            for (j, qj) in forces.q.iter().enumerate() {
                a[(i, j)] = q.dot(qj) / p.load_mass_kg;
            }
            a[(i, i)] += 1.0 / vp.vehicle_mass_kg;
        }
        cable_tensions(&a, &b, taut)
    }

    fn rates(&self, s: &FormationState, external: &ExternalInputs, taut: CableSet) -> Rates {
        let p = &self.params;
        let forces = self.forces(s, external);
        let t = self.tensions(s, &forces, taut);
        let mut pull_on_load = Vec3::zeros();
        let vehicles = (0..self.count())
            .map(|i| {
                let (vp, vs) = (&p.vehicles[i], &s.vehicles[i]);
                let pull = forces.q[i] * t[i];
                pull_on_load += pull;
                let (attitude_dot, rate_dot) =
                    self.airframes[i].rotation_rates(&vs.attitude, &vs.rate_frd_radps);
                VehicleRates {
                    velocity: vs.velocity_ned_mps,
                    accel: (forces.vehicles[i] + pull) / vp.vehicle_mass_kg,
                    attitude_dot,
                    rate_dot,
                }
            })
            .collect();
        Rates {
            vehicles,
            load_velocity: s.load_velocity_ned_mps,
            load_accel: (forces.load - pull_on_load) / p.load_mass_kg,
        }
    }

    /// Keeps every cable at most its length by the single plant's correction, cable after cable,
    /// pass after pass until the corrections die out: each pairwise correction keeps the total
    /// momentum, and a cable corrected once (caught) counts as taut for the passes that follow.
    fn enforce_cables(&mut self, was_taut: CableSet) {
        let p = &self.params;
        let s = &mut self.state;
        let mut taut = was_taut;
        for _ in 0..CABLE_PASSES {
            let mut total = 0.0;
            for (i, (vp, vs)) in p.vehicles.iter().zip(s.vehicles.iter_mut()).enumerate() {
                let correction = enforce_cable(
                    (
                        &mut vs.position_ned_m,
                        &mut vs.velocity_ned_mps,
                        vp.vehicle_mass_kg,
                    ),
                    (
                        &mut s.load_position_ned_m,
                        &mut s.load_velocity_ned_mps,
                        p.load_mass_kg,
                    ),
                    vp.cable_length_m,
                    taut & (1 << i) != 0,
                );
                if correction > 0.0 {
                    taut |= 1 << i;
                }
                total += correction;
            }
            if total < CABLE_CONVERGED {
                break;
            }
        }
    }

    /// The ground as the single plant's: a floor with friction for every body; a vehicle resting
    /// on it sits level, keeping its heading.
    fn enforce_ground(&mut self, ground: f64, dt_s: f64) {
        let friction = ground_friction(dt_s);
        let on_ground: Vec<bool> = (0..self.count())
            .map(|i| self.vehicle_on_ground(i))
            .collect();
        let s = &mut self.state;
        for v in &mut s.vehicles {
            floor(
                &mut v.position_ned_m,
                &mut v.velocity_ned_mps,
                ground,
                friction,
            );
        }
        floor(
            &mut s.load_position_ned_m,
            &mut s.load_velocity_ned_mps,
            ground,
            friction,
        );
        for (v, _) in s.vehicles.iter_mut().zip(&on_ground).filter(|(_, &g)| g) {
            sit_level(&mut v.attitude, &mut v.rate_frd_radps);
        }
    }
}

fn advance(s: &FormationState, k: &Rates, h: f64) -> FormationState {
    FormationState {
        vehicles: s
            .vehicles
            .iter()
            .zip(&k.vehicles)
            .map(|(v, k)| VehicleState {
                position_ned_m: v.position_ned_m + k.velocity * h,
                velocity_ned_mps: v.velocity_ned_mps + k.accel * h,
                attitude: Quat::from_quaternion(v.attitude.quaternion() + k.attitude_dot * h),
                rate_frd_radps: v.rate_frd_radps + k.rate_dot * h,
            })
            .collect(),
        load_position_ned_m: s.load_position_ned_m + k.load_velocity * h,
        load_velocity_ned_mps: s.load_velocity_ned_mps + k.load_accel * h,
    }
}
