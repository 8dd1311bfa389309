//! The formation plant's tests: against the two-body [`Plant`] (one vehicle), against the
//! independent model of [`super::reference`] (every cable taut), against the analytic hanging
//! equilibrium, against the core's allocation, and on its conservation laws and each cable's
//! slack, catch and contact. (Past 600 lines: each check sets up its own flight, and splitting
//! them would scatter the shared helpers; the reference model is apart, in `reference.rs`.)

use super::reference::{RefVehicle, Reference};
use super::*;
use crate::autopilot::AttitudeGains;
use crate::plant::{Plant, SEA_LEVEL_AIR_DENSITY_KGPM3};

const DT: f64 = 1e-3;
const G: f64 = 9.81;
/// The vehicles' masses and cable lengths, in turn: no two alike, so nothing balances by symmetry.
const MASSES_KG: [f64; 4] = [2.0, 1.6, 2.4, 1.8];
const CABLES_M: [f64; 4] = [1.2, 1.0, 1.5, 1.3];

fn gains() -> AttitudeGains {
    AttitudeGains {
        attitude_p: [6.5, 6.5, 2.8],
        max_rate_radps: [3.8, 3.8, 3.5],
        rate_p: [20.0; 3],
        rate_i: [5.0; 3],
        rate_d: [0.0; 3],
        rate_integral_limit: 0.3,
    }
}

fn quad(mass_kg: f64, cable_m: f64) -> VehicleParams {
    VehicleParams {
        vehicle_mass_kg: mass_kg,
        vehicle_inertia_kgm2: [0.025, 0.0636, 0.0809],
        cable_length_m: cable_m,
        max_thrust_n: 60.0,
        max_torque_nm: [2.0, 2.0, 1.0],
        rotor_time_constant_s: 0.02,
        autopilot: gains(),
        vehicle_drag_area_m2: 0.0,
    }
}

/// `n` vehicles of [`MASSES_KG`] and [`CABLES_M`] under a 1 kg load, no air, no ground.
fn params(n: usize, gravity: f64) -> FormationParams {
    FormationParams {
        vehicles: (0..n).map(|i| quad(MASSES_KG[i], CABLES_M[i])).collect(),
        load_mass_kg: 1.0,
        gravity_mps2: gravity,
        ground_down_m: None,
        load_drag_area_m2: 0.0,
        air_density_kgpm3: SEA_LEVEL_AIR_DENSITY_KGPM3,
    }
}

fn energy(p: &FormationParams, s: &FormationState) -> f64 {
    let vehicles: f64 = p
        .vehicles
        .iter()
        .zip(&s.vehicles)
        .map(|(vp, vs)| {
            let w = vs.rate_frd_radps;
            let j = Vec3::from(vp.vehicle_inertia_kgm2);
            0.5 * vp.vehicle_mass_kg * vs.velocity_ned_mps.norm_squared()
                + 0.5 * w.dot(&j.component_mul(&w))
                - p.gravity_mps2 * vp.vehicle_mass_kg * vs.position_ned_m.z
        })
        .sum();
    vehicles + 0.5 * p.load_mass_kg * s.load_velocity_ned_mps.norm_squared()
        - p.gravity_mps2 * p.load_mass_kg * s.load_position_ned_m.z
}

fn momentum(p: &FormationParams, s: &FormationState) -> Vec3 {
    (p.vehicles.iter().zip(&s.vehicles))
        .map(|(vp, vs)| vs.velocity_ned_mps * vp.vehicle_mass_kg)
        .fold(s.load_velocity_ned_mps * p.load_mass_kg, |a, b| a + b)
}

fn angular_momentum(p: &FormationParams, s: &FormationState) -> Vec3 {
    (p.vehicles.iter().zip(&s.vehicles))
        .map(|(vp, vs)| vs.position_ned_m.cross(&vs.velocity_ned_mps) * vp.vehicle_mass_kg)
        .fold(
            s.load_position_ned_m.cross(&s.load_velocity_ned_mps) * p.load_mass_kg,
            |a, b| a + b,
        )
}

/// The reference for `p`'s bodies with each vehicle's thrust vector held at `thrust_vectors`.
fn reference(p: &FormationParams, thrust_vectors: &[Vec3], external: &ExternalInputs) -> Reference {
    Reference {
        vehicles: (p.vehicles.iter().zip(thrust_vectors))
            .map(|(v, u)| RefVehicle {
                mass_kg: v.vehicle_mass_kg,
                cable_m: v.cable_length_m,
                drag_area_m2: v.vehicle_drag_area_m2,
                thrust_vector_n: *u,
            })
            .collect(),
        load_mass_kg: p.load_mass_kg,
        load_drag_area_m2: p.load_drag_area_m2,
        gravity_mps2: p.gravity_mps2,
        air_density_kgpm3: p.air_density_kgpm3,
        wind_ned_mps: external.wind_ned_mps,
        push_ned_n: external.load_force_ned_n,
    }
}

/// The attitude whose body z axis `r3` is along `u`, heading north.
fn along(u: &Vec3) -> Quat {
    Quat::rotation_between(&E3, &u.normalize()).unwrap_or_else(Quat::identity)
}

/// Flies `formation` with vehicle `i`'s thrust vector held at `u[i]` (its attitude along it, no
/// torque) and the reference beside it for `seconds`, the reference taking `substeps` steps per
/// plant step. Returns the largest distance between the two's bodies (m), the largest tension
/// difference (N), and the smallest and the largest tension (N) seen.
fn fly_beside_the_reference(
    formation: &mut Formation,
    u: &[Vec3],
    external: &ExternalInputs,
    seconds: f64,
    substeps: usize,
) -> (f64, f64, f64, f64) {
    let p = formation.params().clone();
    let reference = reference(&p, u, external);
    let bodies = |s: &FormationState| -> Vec<(Vec3, Vec3)> {
        s.vehicles
            .iter()
            .map(|v| (v.position_ned_m, v.velocity_ned_mps))
            .collect()
    };
    let s0 = formation.state().clone();
    let mut r = reference.coordinates(
        &bodies(&s0),
        s0.load_position_ned_m,
        s0.load_velocity_ned_mps,
    );
    let thrusts: Vec<f64> = u.iter().map(|u| u.norm()).collect();
    let torques = vec![Vec3::zeros(); u.len()];
    let (mut distance, mut tension) = (0.0f64, 0.0f64);
    let (mut min_tension, mut max_tension) = (f64::INFINITY, 0.0f64);
    for _ in 0..(seconds / DT).round() as usize {
        formation.step_mechanics(&thrusts, &torques, external, DT);
        for _ in 0..substeps {
            r = reference.step(&r, DT / substeps as f64);
        }
        let s = formation.state();
        distance = distance.max((s.load_position_ned_m - r.load_m).norm());
        for i in 0..u.len() {
            distance =
                distance.max((s.vehicles[i].position_ned_m - reference.vehicle_m(&r, i)).norm());
        }
        for (t, t_ref) in formation.tensions_n().iter().zip(reference.tensions(&r)) {
            tension = tension.max((t - t_ref).abs());
            min_tension = min_tension.min(*t);
            max_tension = max_tension.max(*t);
        }
    }
    (distance, tension, min_tension, max_tension)
}

/// A formation spinning about the vertical through its load, each vehicle tumbling and its cable
/// swinging a little across the spin, with no thrust: in free space (no gravity) and falling
/// (gravity as potential energy), energy and momentum are conserved, and every body follows the
/// reference model within 1e-9 m, every tension within 1e-9 of the largest.
#[test]
fn a_spinning_formation_conserves_energy_and_momentum_and_follows_the_reference() {
    for gravity in [0.0, G] {
        for n in 2..=MAX_VEHICLES {
            let p = params(n, gravity);
            let mut s =
                FormationState::cone(&p, Vec3::new(0.0, 0.0, -50.0), 80f64.to_radians(), 0.4);
            let spin = Vec3::new(0.2, -0.1, 3.0);
            s.load_velocity_ned_mps = Vec3::new(0.5, -0.3, 0.2);
            for (i, v) in s.vehicles.iter_mut().enumerate() {
                let arm = v.position_ned_m - s.load_position_ned_m;
                let swing = Vec3::new(0.3 * i as f64, -0.2, 0.1).cross(&arm);
                v.velocity_ned_mps = s.load_velocity_ned_mps + spin.cross(&arm) + swing;
                v.rate_frd_radps = Vec3::new(0.5, -1.0 + i as f64, 2.0);
            }
            let mut formation = Formation::new(p.clone(), s);
            let s0 = formation.state().clone();
            let (e0, m0, l0) = (
                energy(&p, &s0),
                momentum(&p, &s0),
                angular_momentum(&p, &s0),
            );
            let u = vec![Vec3::zeros(); n];
            let (distance, tension, min_tension, max_tension) =
                fly_beside_the_reference(&mut formation, &u, &ExternalInputs::default(), 3.0, 4);
            let s = formation.state();
            let weight =
                E3 * ((p.load_mass_kg + MASSES_KG[..n].iter().sum::<f64>()) * gravity * 3.0);
            let (e1, m1, l1) = (energy(&p, s), momentum(&p, s), angular_momentum(&p, s));
            println!(
                "spin n={n} g={gravity}: reference {distance:.2e} m {tension:.2e} N, energy {:.2e}, \
                 momentum {:.2e}, tensions {min_tension:.1} to {max_tension:.1} N",
                (e1 - e0) / e0.abs(),
                (m1 - m0 - weight).norm(),
            );
            assert!(
                min_tension > 0.5,
                "every cable pulls throughout: {min_tension}"
            );
            assert!(
                distance < 1e-9,
                "n={n} g={gravity}: {distance} m from the reference"
            );
            assert!(
                tension < 1e-9 * max_tension,
                "n={n} g={gravity}: {tension} N from the reference"
            );
            assert!(((e1 - e0) / e0).abs() < 1e-9, "energy {e0} -> {e1}");
            assert!((m1 - m0 - weight).norm() < 1e-9, "momentum {m0} -> {m1}");
            if gravity == 0.0 {
                assert!(
                    (l1 - l0).norm() < 1e-9 * l0.norm(),
                    "angular momentum {l0} -> {l1}"
                );
            }
            for i in 0..n {
                assert!(formation.cable_stretch_m(i).abs() < 1e-9);
            }
        }
    }
}

/// The symmetric hanging formation's thrust vectors: each cable at `cone_angle_rad` pulling
/// `m_L g / (N cos theta)`, each vehicle's rotors holding its weight and its cable's pull.
fn hover_thrust_vectors(p: &FormationParams, s: &FormationState, cone_angle_rad: f64) -> Vec<Vec3> {
    let tension = p.load_mass_kg * p.gravity_mps2 / (p.count() as f64 * cone_angle_rad.cos());
    (0..p.count())
        .map(|i| {
            E3 * (p.vehicles[i].vehicle_mass_kg * p.gravity_mps2) + s.cable_direction(i) * tension
        })
        .collect()
}

/// Hovering with the thrust vectors of [`hover_thrust_vectors`] under the symmetric formation's
/// statics, the formation stays where it is and every cable's tension is `m_L g / (N cos theta)`:
/// first with the rotors held, then flown by each vehicle's autopilot holding its attitude.
#[test]
fn a_hanging_formation_is_in_the_static_equilibrium() {
    for n in 2..=MAX_VEHICLES {
        for cone_deg in [15.0f64, 30.0, 45.0] {
            let theta = cone_deg.to_radians();
            let p = params(n, G);
            let mut s = FormationState::cone(&p, Vec3::new(1.0, -2.0, -5.0), theta, 0.3);
            let u = hover_thrust_vectors(&p, &s, theta);
            for (v, u) in s.vehicles.iter_mut().zip(&u) {
                v.attitude = along(u);
            }
            let expected = p.load_mass_kg * G / (n as f64 * theta.cos());
            let mut formation = Formation::new(p.clone(), s.clone());
            let thrusts: Vec<f64> = u.iter().map(|u| u.norm()).collect();
            let torques = vec![Vec3::zeros(); n];
            for _ in 0..2000 {
                formation.step_mechanics(&thrusts, &torques, &ExternalInputs::default(), DT);
            }
            let targets: Vec<AttitudeTarget> = (0..n)
                .map(|i| AttitudeTarget {
                    attitude: s.vehicles[i].attitude,
                    thrust_n: thrusts[i],
                    body_rate_ff_radps: None,
                })
                .collect();
            for _ in 0..3000 {
                formation.step(&targets, &ExternalInputs::default(), DT);
            }
            let end = formation.state();
            let moved = (0..n)
                .map(|i| (end.vehicles[i].position_ned_m - s.vehicles[i].position_ned_m).norm())
                .fold(
                    (end.load_position_ned_m - s.load_position_ned_m).norm(),
                    f64::max,
                );
            let worst = (formation.tensions_n().iter())
                .map(|t| ((t - expected) / expected).abs())
                .fold(0.0, f64::max);
            println!("hanging n={n} {cone_deg} deg: moved {moved:.1e} m, tension {worst:.1e} of {expected:.3} N");
            assert!(moved < 1e-9, "n={n} {cone_deg} deg: moved {moved} m");
            assert!(
                worst < 1e-9,
                "n={n} {cone_deg} deg: tensions {:?} vs {expected}",
                formation.tensions_n()
            );
        }
    }
}

/// Near the hanging equilibrium, pushed and blown (drag on every body) with the rotors held, the
/// formation drifts, swings and pulls on every cable; every body follows the reference model
/// within 1e-9 m, every tension within 1e-8 N.
#[test]
fn a_pushed_formation_in_a_wind_follows_the_reference() {
    for n in 2..=MAX_VEHICLES {
        let theta = 30f64.to_radians();
        let mut p = params(n, G);
        p.load_drag_area_m2 = 0.025;
        for v in &mut p.vehicles {
            v.vehicle_drag_area_m2 = 0.05;
        }
        let mut s = FormationState::cone(&p, Vec3::new(0.0, 0.0, -20.0), theta, -0.7);
        let u = hover_thrust_vectors(&p, &s, theta);
        s.load_velocity_ned_mps = Vec3::new(0.3, 0.0, 0.0);
        for (v, u) in s.vehicles.iter_mut().zip(&u) {
            v.attitude = along(u);
            v.velocity_ned_mps = Vec3::new(0.3, 0.0, 0.0);
        }
        let external = ExternalInputs {
            load_force_ned_n: Vec3::new(1.5, -1.0, 0.5),
            wind_ned_mps: Vec3::new(3.0, 2.0, 0.0),
            ..Default::default()
        };
        let mut formation = Formation::new(p, s);
        let (distance, tension, min_tension, _) =
            fly_beside_the_reference(&mut formation, &u, &external, 3.0, 4);
        println!("pushed n={n}: reference {distance:.2e} m {tension:.2e} N, min tension {min_tension:.2} N");
        assert!(
            min_tension > 0.5,
            "every cable pulls throughout: {min_tension}"
        );
        assert!(distance < 1e-9, "n={n}: {distance} m from the reference");
        assert!(tension < 1e-8, "n={n}: {tension} N from the reference");
    }
}

/// A formation of one is today's two-body [`Plant`]: flown by the same autopilot targets with the
/// same pushes, `d2`, wind and drag, through a slack cable (a push up) and a landing (the thrust
/// cut), every state and the tension agree within 1e-9 relative over 20 s.
#[test]
fn a_formation_of_one_is_the_two_body_plant() {
    let p = PlantParams {
        vehicle_mass_kg: 2.0,
        vehicle_inertia_kgm2: [0.025, 0.0636, 0.0809],
        load_mass_kg: 1.0,
        cable_length_m: 1.2,
        gravity_mps2: G,
        max_thrust_n: 60.0,
        max_torque_nm: [2.0, 2.0, 1.0],
        rotor_time_constant_s: 0.02,
        ground_down_m: Some(0.0),
        vehicle_drag_area_m2: 0.05,
        load_drag_area_m2: 0.025,
        air_density_kgpm3: SEA_LEVEL_AIR_DENSITY_KGPM3,
        autopilot: gains(),
    };
    let s = PlantState::hanging(Vec3::new(0.0, 0.0, -3.0), p.cable_length_m);
    let mut plant = Plant::new(p, s);
    let mut formation = Formation::new(FormationParams::single(&p), FormationState::from_plant(&s));
    let close = |a: &[f64], b: &[f64]| {
        a.iter()
            .zip(b)
            .map(|(a, b)| (a - b).abs() / (1.0 + b.abs()))
            .fold(0.0, f64::max)
    };
    let (mut worst, mut slack, mut landed) = (0.0f64, 0, false);
    for k in 0..20_000 {
        let t = k as f64 * DT;
        let push_up = if (2.0..2.5).contains(&t) { -25.0 } else { 0.0 };
        let external = ExternalInputs {
            load_force_ned_n: Vec3::new((t * 0.7).sin() * 3.0, 0.0, push_up),
            cable_accel_disturbance_radps2: Vec3::new(0.1, -0.2, 0.0),
            wind_ned_mps: Vec3::new(2.0, 1.0, 0.0),
        };
        let cut = if t > 15.0 { 25.0 } else { 0.0 };
        let target = AttitudeTarget {
            attitude: Quat::from_euler_angles(0.1 * (t * 0.5).sin(), 0.05, 0.0),
            thrust_n: 29.0 + 5.0 * (t * 0.3).sin() - cut,
            body_rate_ff_radps: None,
        };
        plant.step(&target, &external, DT);
        formation.step(&[target], &external, DT);
        let (a, b) = (plant.state(), &formation.state().vehicles[0]);
        let l = formation.state();
        let ours = [
            b.position_ned_m.as_slice(),
            b.velocity_ned_mps.as_slice(),
            b.attitude.coords.as_slice(),
            b.rate_frd_radps.as_slice(),
            l.load_position_ned_m.as_slice(),
            l.load_velocity_ned_mps.as_slice(),
            &[formation.tensions_n()[0], formation.thrust_n(0)],
        ]
        .concat();
        let theirs = [
            a.vehicle_position_ned_m.as_slice(),
            a.vehicle_velocity_ned_mps.as_slice(),
            a.vehicle_attitude.coords.as_slice(),
            a.vehicle_rate_frd_radps.as_slice(),
            a.load_position_ned_m.as_slice(),
            a.load_velocity_ned_mps.as_slice(),
            &[plant.tension_n(), plant.thrust_n()],
        ]
        .concat();
        worst = worst.max(close(&ours, &theirs));
        slack += usize::from(!plant.cable_taut());
        landed |= plant.vehicle_on_ground();
        assert_eq!(formation.cable_taut(0), plant.cable_taut(), "at {t} s");
        assert_eq!(
            formation.vehicle_on_ground(0),
            plant.vehicle_on_ground(),
            "at {t} s"
        );
    }
    println!("one vehicle: {worst:.2e} relative from the plant; {slack} steps slack");
    assert!(
        slack > 100 && landed,
        "the flight goes slack ({slack} steps) and lands ({landed})"
    );
    assert!(worst < 1e-9, "{worst} relative from the two-body plant");
}

/// A push towards vehicle 0 that its cable could resist only by pushing slackens it at once,
/// while the other cable pulls: until it comes taut again, vehicle 0 flies on its own (its thrust
/// and weight: a parabola) and the load and vehicle 1 move as a formation of vehicle 1 alone.
#[test]
fn a_cable_goes_slack_on_its_own() {
    let theta = 30f64.to_radians();
    let p = params(2, G);
    let mut s = FormationState::cone(&p, Vec3::new(0.0, 0.0, -20.0), theta, 0.0);
    let u = hover_thrust_vectors(&p, &s, theta);
    for (v, u) in s.vehicles.iter_mut().zip(&u) {
        v.attitude = along(u);
    }
    let external = ExternalInputs {
        load_force_ned_n: Vec3::new(20.0, 0.0, 0.0), // north, towards vehicle 0
        ..Default::default()
    };
    let alone = FormationParams {
        vehicles: vec![p.vehicles[1]],
        ..p.clone()
    };
    let mut pair = Formation::new(p.clone(), s.clone());
    let mut single = Formation::new(
        alone,
        FormationState {
            vehicles: vec![s.vehicles[1]],
            ..s.clone()
        },
    );
    let thrusts: Vec<f64> = u.iter().map(|u| u.norm()).collect();
    let torque = [Vec3::zeros(); 2];
    let free_fall =
        (E3 * (p.vehicles[0].vehicle_mass_kg * G) - u[0]) / p.vehicles[0].vehicle_mass_kg;
    for k in 1..=300 {
        pair.step_mechanics(&thrusts, &torque, &external, DT);
        single.step_mechanics(&thrusts[1..], &torque[1..], &external, DT);
        let t = pair.tensions_n();
        assert_eq!(t[0], 0.0, "step {k}: cable 0 pulls {} N", t[0]);
        assert!(t[1] > 5.0);
        let (a, b) = (pair.state(), single.state());
        assert!((a.load_position_ned_m - b.load_position_ned_m).norm() < 1e-12);
        assert!((a.vehicles[1].position_ned_m - b.vehicles[0].position_ned_m).norm() < 1e-12);
        let time = k as f64 * DT;
        let parabola = s.vehicles[0].position_ned_m + free_fall * (0.5 * time * time);
        assert!((a.vehicles[0].position_ned_m - parabola).norm() < 1e-9);
    }
    assert!(
        pair.cable_stretch_m(0) < -0.05,
        "slack by {}",
        pair.cable_stretch_m(0)
    );
    assert!(pair.cable_stretch_m(1).abs() < 1e-9);
}

/// A push up on the load stronger than its weight slackens every cable (none can push): the
/// tensions are 0 and the vehicles, their rotors holding their own weight, stay where they are.
#[test]
fn a_push_up_slackens_every_cable() {
    for n in 2..=MAX_VEHICLES {
        let p = params(n, G);
        let s = FormationState::cone(&p, Vec3::new(0.0, 0.0, -20.0), 0.5, 0.0);
        let mut formation = Formation::new(p.clone(), s.clone());
        let thrusts: Vec<f64> = p.vehicles.iter().map(|v| v.vehicle_mass_kg * G).collect();
        let push = ExternalInputs {
            load_force_ned_n: E3 * -15.0,
            ..Default::default()
        };
        for _ in 0..200 {
            formation.step_mechanics(&thrusts, &vec![Vec3::zeros(); n], &push, DT);
            assert!(formation.tensions_n().iter().all(|&t| t == 0.0));
        }
        for i in 0..n {
            assert!(formation.cable_stretch_m(i) < -0.01);
            assert!(
                (formation.state().vehicles[i].position_ned_m - s.vehicles[i].position_ned_m)
                    .norm()
                    < 1e-9
            );
        }
    }
}

/// Slack cables that reach full length while the load flies away catch it: in free space the
/// momentum is kept, energy is lost (no cable bounces), no cable ends longer than its length and
/// none is still stretching.
#[test]
fn cables_snapping_taut_keep_the_momentum_and_dissipate() {
    for n in 2..=MAX_VEHICLES {
        let p = params(n, 0.0);
        let mut s = FormationState::cone(&p, Vec3::new(0.0, 0.0, -20.0), 0.7, 0.2);
        s.load_position_ned_m -= E3 * 0.3; // up, towards the vehicles: every cable slack
        s.load_velocity_ned_mps = Vec3::new(0.4, 0.0, 2.0);
        let mut formation = Formation::new(p.clone(), s);
        for i in 0..n {
            assert!(!formation.cable_taut(i));
        }
        let (e0, m0) = (
            energy(&p, formation.state()),
            momentum(&p, formation.state()),
        );
        let torques = vec![Vec3::zeros(); n];
        for _ in 0..600 {
            formation.step_mechanics(&vec![0.0; n], &torques, &ExternalInputs::default(), DT);
        }
        let s = formation.state();
        assert!((momentum(&p, s) - m0).norm() < 1e-9);
        assert!(energy(&p, s) < 0.9 * e0, "{e0} -> {}", energy(&p, s));
        let taut = (0..n).filter(|&i| formation.cable_taut(i)).count();
        assert!(taut >= 1, "the load was caught");
        for (i, v) in s.vehicles.iter().enumerate() {
            assert!(formation.cable_stretch_m(i) <= 1e-9);
            let q = s.cable_direction(i);
            assert!(q.dot(&(s.load_velocity_ned_mps - v.velocity_ned_mps)) < 1e-6);
        }
    }
}

/// With the rotors cut over the ground, the formation falls and rests on it: no body below it,
/// every body stopped, every vehicle level.
#[test]
fn a_formation_lands_on_the_ground() {
    let mut p = params(3, G);
    p.ground_down_m = Some(0.0);
    let mut s = FormationState::cone(&p, Vec3::new(0.0, 0.0, -2.0), 0.6, 0.0);
    for v in &mut s.vehicles {
        v.attitude = Quat::from_euler_angles(0.1, -0.05, 1.0);
    }
    let mut formation = Formation::new(p, s);
    for _ in 0..4000 {
        formation.step_mechanics(
            &[0.0; 3],
            &[Vec3::zeros(); 3],
            &ExternalInputs::default(),
            DT,
        );
    }
    let s = formation.state();
    assert_eq!(s.load_position_ned_m.z, 0.0);
    for (i, v) in s.vehicles.iter().enumerate() {
        assert_eq!(v.position_ned_m.z, 0.0);
        assert!(formation.vehicle_on_ground(i));
        let (roll, pitch, yaw) = v.attitude.euler_angles();
        assert!(roll == 0.0 && pitch == 0.0 && (yaw - 1.0).abs() < 1e-9);
        assert!(v.velocity_ned_mps.norm() < 1e-6);
    }
}

#[test]
fn the_parameters_are_checked() {
    assert_eq!(params(2, G).validate(), Ok(()));
    assert_eq!(params(1, G).validate(), Ok(()));
    let mut p = params(4, G);
    p.vehicles.push(quad(1.0, 1.0));
    assert_eq!(p.validate(), Err("vehicles"));
    p.vehicles.clear();
    assert_eq!(p.validate(), Err("vehicles"));
    let mut p = params(3, G);
    p.vehicles[2].cable_length_m = 0.0;
    assert_eq!(p.validate(), Err("cable_length_m"));
    p = params(3, G);
    p.load_mass_kg = f64::NAN;
    assert_eq!(p.validate(), Err("load_mass_kg"));
}

/// The core's allocation and the plant agree on the conventions: for a load held against its
/// weight and a steady push, the core shares out the cable force the load needs (tilt limited, so
/// the tensions are uneven); vehicles hung where it says, each rotor holding its weight and its
/// cable's pull, stay still, and the plant's tensions are the core's.
#[test]
fn the_plant_holds_the_core_allocation() {
    use slungload_core::formation::{FormationAllocator, FormationConfig};
    let push = Vec3::new(1.5, -2.0, 0.0);
    for n in 2..=MAX_VEHICLES {
        let p = params(n, G);
        let mut cable_lengths_m = [1.0; 4];
        cable_lengths_m[..n].copy_from_slice(&CABLES_M[..n]);
        let allocator = FormationAllocator::new(FormationConfig {
            count: n,
            cable_lengths_m,
            cone_angle_rad: 30f64.to_radians(),
            // A pair's line nearly along the push: a pair leans across its line only by tilting.
            heading_rad: push.y.atan2(push.x) + 0.1,
            max_tilt_rad: 5f64.to_radians(),
            min_tension_n: 0.1,
            min_separation_m: 0.5,
        })
        .unwrap();
        let demand = -(E3 * (p.load_mass_kg * G) + push);
        let a = allocator.allocate(&demand).unwrap();
        assert!(!a.clamped());
        let load = Vec3::new(0.0, 0.0, -10.0);
        let mut s = FormationState::cone(&p, load, 0.0, 0.0);
        let mut u = Vec::new();
        for (i, v) in s.vehicles.iter_mut().enumerate() {
            let share = a.shares()[i];
            v.position_ned_m = a.attachment_ned_m(&load, i);
            u.push(
                E3 * (p.vehicles[i].vehicle_mass_kg * G) + share.cable_dir_ned * share.tension_n,
            );
            v.attitude = along(&u[i]);
        }
        let external = ExternalInputs {
            load_force_ned_n: push,
            ..Default::default()
        };
        let mut formation = Formation::new(p, s.clone());
        let thrusts: Vec<f64> = u.iter().map(|u| u.norm()).collect();
        for _ in 0..2000 {
            formation.step_mechanics(&thrusts, &vec![Vec3::zeros(); n], &external, DT);
        }
        let end = formation.state();
        assert!((end.load_position_ned_m - load).norm() < 1e-9);
        for (i, t) in formation.tensions_n().iter().enumerate() {
            assert!((end.vehicles[i].position_ned_m - s.vehicles[i].position_ned_m).norm() < 1e-9);
            let want = a.shares()[i].tension_n;
            assert!(
                (t - want).abs() < 1e-9 * want,
                "n={n} cable {i}: {t} vs {want}"
            );
        }
        let shares: Vec<f64> = a.shares().iter().map(|s| s.tension_n).collect();
        println!("core allocation n={n}: tensions {shares:.3?} N held");
    }
}
