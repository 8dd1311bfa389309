//! The formation controller's tests: the hanging hold, the cables' tensions solved apart against
//! the load's demand (proptest), a slack cable, a clamped share, a refused demand and a refused
//! measurement.

use super::*;
use crate::model::STANDARD_GRAVITY;
use nalgebra::{Matrix4, Vector4};
use proptest::prelude::*;

const G: f64 = STANDARD_GRAVITY;
/// No two vehicles alike, so nothing balances by symmetry.
const MASSES_KG: [f64; 4] = [2.0, 1.6, 2.4, 1.8];
const CABLES_M: [f64; 4] = [1.2, 1.0, 1.5, 1.3];
const LOAD_KG: f64 = 1.0;

fn config(mode: Mode) -> FormationControllerConfig {
    FormationControllerConfig {
        mode,
        flight_controller: FlightControllerKind::SeedPd,
        gains: Gains {
            position: [4.0; 3],
            velocity: [3.6; 3],
            axis_angle: 36.0,
            axis_rate: 12.0,
        },
        estimator: FormationEstimatorConfig {
            gain_per_s: [10.0; 3],
        },
        admittance: Admittance {
            mass_kg: [1.0; 3],
            damping_nspm: [4.0; 3],
            stiffness_npm: [4.0; 3],
        },
        baseline_integral: BaselineIntegral {
            gain_per_s3: 3.0,
            max_force_n: 5.0,
        },
        limits: Limits {
            max_tilt_rad: 35f64.to_radians(),
            min_thrust_n: 5.0,
            max_thrust_n: 60.0,
        },
        rotor_time_constant_s: 0.02,
    }
}

fn formation(count: usize) -> FormationConfig {
    FormationConfig {
        count,
        cable_lengths_m: CABLES_M,
        cone_angle_rad: 30f64.to_radians(),
        heading_rad: 0.3,
        max_tilt_rad: 20f64.to_radians(),
        min_tension_n: 0.5,
        min_separation_m: 0.5,
    }
}

fn controller(count: usize, mode: Mode) -> FormationController {
    FormationController::new(
        config(mode),
        FormationBodies {
            load_mass_kg: LOAD_KG,
            vehicle_masses_kg: MASSES_KG,
            gravity_mps2: G,
        },
        formation(count),
    )
    .unwrap()
}

/// The vehicles level at the attachment points of `allocation` for the load at `load_ned_m`, every
/// body moving at `velocity_ned_mps`.
fn placed(
    allocation: &Allocation,
    load_ned_m: &Vec3,
    velocity_ned_mps: &Vec3,
) -> Vec<VehicleMeasurement> {
    (0..allocation.shares().len())
        .map(|i| VehicleMeasurement {
            position_ned_m: allocation.attachment_ned_m(load_ned_m, i),
            velocity_ned_mps: *velocity_ned_mps,
            attitude: Quat::identity(),
        })
        .collect()
}

fn measurement<'a>(
    load_ned_m: Vec3,
    velocity_ned_mps: Vec3,
    vehicles: &'a [VehicleMeasurement],
) -> FormationMeasurement<'a> {
    FormationMeasurement {
        load_position_ned_m: load_ned_m,
        load_velocity_ned_mps: velocity_ned_mps,
        vehicles,
    }
}

/// The tensions the taut cables carry, solved apart from the controller as the plant solves them:
/// every cable keeps its length, `A T = b` with `A_ij = q_i.q_j / m_L + delta_ij / m_i` and
/// `b_i = q_i.(f_L / m_L - f_i / m_i)`, `f_L = m_L g e3` and `f_i = -u_i + m_i g e3` (every body
/// moving together: no centripetal terms).
fn tensions(q: &[Vec3], thrust_vectors: &[Vec3]) -> Vec<f64> {
    let mut a = Matrix4::identity();
    let mut b = Vector4::zeros();
    let f_load = E3 * (LOAD_KG * G);
    for i in 0..q.len() {
        let f_vehicle = -thrust_vectors[i] + E3 * (MASSES_KG[i] * G);
        b[i] = q[i].dot(&(f_load / LOAD_KG - f_vehicle / MASSES_KG[i]));
        for j in 0..q.len() {
            a[(i, j)] = q[i].dot(&q[j]) / LOAD_KG;
        }
        a[(i, i)] += 1.0 / MASSES_KG[i];
    }
    let t = a.lu().solve(&b).expect("taut cables have tensions");
    (0..q.len()).map(|i| t[i]).collect()
}

fn still(p: Vec3) -> FlatReference {
    FlatReference::hold(p, 0.0)
}

proptest! {
    /// With every cable on its share and nothing clamped or saturated, the vehicles' setpoints make
    /// the cables carry their shares, so the cables put on the load exactly what the load's law
    /// demands: the tensions solved apart from the setpoints' thrust vectors.
    #[test]
    fn the_vehicles_thrusts_make_the_cables_carry_the_demand(
        count in 2usize..=4,
        offset in (-0.4f64..0.4, -0.4f64..0.4, -0.4f64..0.4),
        velocity in (-1.0f64..1.0, -1.0f64..1.0, -0.5f64..0.5),
        accel in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
        mode in prop_oneof![Just(Mode::Transferred), Just(Mode::Baseline)],
    ) {
        let load = Vec3::new(1.0, -2.0, -3.0);
        let velocity = Vec3::new(velocity.0, velocity.1, velocity.2);
        let reference = FlatReference {
            acceleration_ned_mps2: Vec3::new(accel.0, accel.1, accel.2),
            ..still(load + Vec3::new(offset.0, offset.1, offset.2))
        };
        // The demand does not depend on where the vehicles are: find it, then put them on it.
        let mut first = controller(count, mode);
        let hanging = first.last_allocation;
        let anywhere = placed(&hanging, &load, &velocity);
        let found = first.step(&measurement(load, velocity, &anywhere), &reference, 0.01).unwrap();
        prop_assume!(found.allocation_error.is_none() && !found.allocation.clamped());
        let vehicles = placed(&found.allocation, &load, &velocity);
        let out = controller(count, mode)
            .step(&measurement(load, velocity, &vehicles), &reference, 0.01)
            .unwrap();
        prop_assert_eq!(out.cable_force_demand_ned_n, found.cable_force_demand_ned_n);
        prop_assume!(out.vehicles().iter().all(|v| !v.setpoint.saturated));
        let q: Vec<Vec3> = out.vehicles().iter().map(|v| v.cable_dir_ned).collect();
        let u: Vec<Vec3> = out.vehicles().iter().map(|v| v.setpoint.thrust_vector_ned_n).collect();
        let t = tensions(&q, &u);
        for (v, t) in out.vehicles().iter().zip(&t) {
            prop_assert!((v.share.tension_n - t).abs() < 1e-6, "share {} carried {}", v.share.tension_n, t);
        }
        let on_load = q.iter().zip(&t).fold(Vec3::zeros(), |sum, (q, t)| sum - q * *t);
        prop_assert!((on_load - out.cable_force_demand_ned_n).norm() < 1e-6,
            "{on_load} vs {}", out.cable_force_demand_ned_n);
    }
}

#[test]
fn hanging_at_rest_each_vehicle_holds_its_share_and_its_weight() {
    for count in 2..=4 {
        let mut c = controller(count, Mode::Transferred);
        let load = Vec3::new(0.0, 0.0, -3.0);
        let vehicles = placed(&c.last_allocation, &load, &Vec3::zeros());
        let out = c
            .step(
                &measurement(load, Vec3::zeros(), &vehicles),
                &still(load),
                0.01,
            )
            .unwrap();
        assert!((out.cable_force_demand_ned_n + E3 * (LOAD_KG * G)).norm() < 1e-9);
        assert!(out.allocation_error.is_none());
        for (i, v) in out.vehicles().iter().enumerate() {
            let want = v.share.cable_dir_ned * v.share.tension_n + E3 * (MASSES_KG[i] * G);
            assert!(
                (v.setpoint.thrust_vector_ned_n - want).norm() < 1e-9,
                "{count} vehicles, {i}: {} vs {want}",
                v.setpoint.thrust_vector_ned_n
            );
            assert!(!v.slack && !v.share.clamped);
        }
    }
}

/// A cable 30 cm short of its length carries nothing: the vehicle still flies its share, its
/// thrust pulling it away from the load, and the step says the cable is slack.
#[test]
fn a_slack_cable_is_reported_and_flown_without_nan() {
    let mut c = controller(3, Mode::Transferred);
    let load = Vec3::new(0.0, 0.0, -3.0);
    let mut vehicles = placed(&c.last_allocation, &load, &Vec3::zeros());
    let q0 = c.last_allocation.shares()[0].cable_dir_ned;
    vehicles[0].position_ned_m += q0 * 0.3;
    for _ in 0..20 {
        let out = c
            .step(
                &measurement(load, Vec3::zeros(), &vehicles),
                &still(load),
                0.01,
            )
            .unwrap();
        let slack: Vec<bool> = out.vehicles().iter().map(|v| v.slack).collect();
        assert_eq!(slack, [true, false, false]);
        for v in out.vehicles() {
            assert!(v.setpoint.thrust_vector_ned_n.iter().all(|x| x.is_finite()));
            assert!(v.setpoint.attitude.coords.iter().all(|x| x.is_finite()));
        }
        // The force on the vehicle, -u, has a part away from the load (along -q).
        let u = out.vehicles()[0].setpoint.thrust_vector_ned_n - E3 * (MASSES_KG[0] * G);
        assert!(u.dot(&out.vehicles()[0].cable_dir_ned) > 0.0);
    }
}

/// A load 2 m north of its reference: the cables must pull it south and up, 39 deg from up, past
/// the 20-deg tilt, so the tensions make up the rest and the northern vehicle's share would push.
#[test]
fn a_share_that_would_push_is_clamped_and_reported() {
    let mut c = controller(3, Mode::Baseline);
    let reference = Vec3::new(0.0, 0.0, -3.0);
    let load = reference + Vec3::new(2.0, 0.0, 0.0);
    let vehicles = placed(&c.last_allocation, &load, &Vec3::zeros());
    let out = c
        .step(
            &measurement(load, Vec3::zeros(), &vehicles),
            &still(reference),
            0.01,
        )
        .unwrap();
    assert!(out.allocation_error.is_none());
    let clamped: Vec<bool> = out.vehicles().iter().map(|v| v.share.clamped).collect();
    assert_eq!(clamped.iter().filter(|c| **c).count(), 1, "{clamped:?}");
    assert!(out.allocation.force_error_ned_n.norm() > 0.1);
    for v in out.vehicles() {
        assert!(v.share.tension_n >= formation(3).min_tension_n);
        assert!(v.setpoint.thrust_vector_ned_n.iter().all(|x| x.is_finite()));
    }
}

/// A load 5 m above its reference: the position loop asks the cables to pull it down, which they
/// cannot. The allocation of the step before stays in force, and the step says why.
#[test]
fn a_refused_demand_holds_the_last_allocation_and_says_why() {
    let mut c = controller(2, Mode::Baseline);
    let reference = Vec3::new(0.0, 0.0, -3.0);
    let vehicles = placed(&c.last_allocation, &reference, &Vec3::zeros());
    let good = c
        .step(
            &measurement(reference, Vec3::zeros(), &vehicles),
            &still(reference),
            0.01,
        )
        .unwrap();
    let high = reference - E3 * 5.0;
    let vehicles = placed(&good.allocation, &high, &Vec3::zeros());
    let out = c
        .step(
            &measurement(high, Vec3::zeros(), &vehicles),
            &still(reference),
            0.01,
        )
        .unwrap();
    assert!(
        matches!(
            out.allocation_error,
            Some(AllocationError::NotUpward { .. })
        ),
        "{:?}",
        out.allocation_error
    );
    assert_eq!(out.allocation, good.allocation);
    for v in out.vehicles() {
        assert!(v.setpoint.thrust_vector_ned_n.iter().all(|x| x.is_finite()));
    }
}

#[test]
fn a_bad_measurement_is_refused_and_leaves_the_state_untouched() {
    let load = Vec3::new(0.0, 0.0, -3.0);
    let (mut clean, mut hit) = (
        controller(3, Mode::Transferred),
        controller(3, Mode::Transferred),
    );
    let vehicles = placed(&clean.last_allocation, &load, &Vec3::zeros());
    let m = measurement(load, Vec3::new(0.1, 0.0, 0.0), &vehicles);
    for c in [&mut clean, &mut hit] {
        c.step(&m, &still(load), 0.01).unwrap();
    }
    assert!(matches!(
        hit.step(
            &measurement(load, Vec3::zeros(), &vehicles[..2]),
            &still(load),
            0.01
        ),
        Err(CoreError::InvalidParameter {
            name: "vehicles",
            ..
        })
    ));
    let mut nan = vehicles.clone();
    nan[1].velocity_ned_mps.y = f64::NAN;
    assert_eq!(
        hit.step(&measurement(load, Vec3::zeros(), &nan), &still(load), 0.01),
        Err(CoreError::NonFinite("vehicle velocity"))
    );
    let mut on_the_load = vehicles.clone();
    on_the_load[2].position_ned_m = load;
    assert!(matches!(
        hit.step(
            &measurement(load, Vec3::zeros(), &on_the_load),
            &still(load),
            0.01
        ),
        Err(CoreError::DegenerateCable { .. })
    ));
    assert!(hit.step(&m, &still(load), 0.0).is_err());
    assert_eq!(
        clean.step(&m, &still(load), 0.01).unwrap(),
        hit.step(&m, &still(load), 0.01).unwrap()
    );
}

#[test]
fn a_bad_config_is_refused() {
    let bodies = FormationBodies {
        load_mass_kg: LOAD_KG,
        vehicle_masses_kg: MASSES_KG,
        gravity_mps2: G,
    };
    let mut bad = config(Mode::Transferred);
    bad.gains.axis_rate = 0.0;
    assert!(FormationController::new(bad, bodies, formation(2)).is_err());
    let no_mass = FormationBodies {
        vehicle_masses_kg: [2.0, 0.0, 2.0, 2.0],
        ..bodies
    };
    assert!(FormationController::new(config(Mode::Transferred), no_mass, formation(3)).is_err());
    assert!(
        FormationController::new(config(Mode::Transferred), bodies, formation(1)).is_err(),
        "one vehicle is no formation"
    );
}
