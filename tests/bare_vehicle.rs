//! Each flight controller of the core flies the bare vehicle (no load) in the physical plant, through
//! its own attitude law: the multirotor half of the paper's claim, before any transfer.

use slungload::scenario::Scenario;
use slungload_core::flat::ReducedState;
use slungload_core::flight_controller::{Body, FlightController, FlightControllerKind, Gains};
use slungload_core::trajectory::HoverThenCircle;
use slungload_core::Vec3;
use slungload_sitl::plant::ExternalInputs;
use slungload_sitl::{Plant, PlantState};

/// Gains for the vehicle itself: here the axis loop drives torque directly, so it can be fast.
const VEHICLE_GAINS: Gains = Gains {
    position: [4.0; 3],
    velocity: [3.6; 3],
    axis_angle: 150.0,
    axis_rate: 24.0,
};

/// Flies the bare vehicle for 20 s; returns the worst position error after t = 12 s, m.
fn fly_bare(kind: FlightControllerKind) -> f64 {
    let scenario = Scenario::load("paper").unwrap();
    let p = scenario.plant;
    let mut plant = Plant::new(
        p,
        PlantState::hanging(Vec3::new(0.5, -0.3, -2.0), p.cable_length_m),
    );
    plant.release_load();
    let inertia = nalgebra::Matrix3::from_diagonal(&Vec3::from(p.vehicle_inertia_kgm2));
    let reference = HoverThenCircle {
        center_ned_m: [0.0, 0.0, -5.0],
        radius_m: 1.0,
        period_s: 10.0,
        hover_s: 4.0,
        blend_s: 3.0,
        yaw_rad: 0.0,
    };
    let body = Body {
        mass_kg: p.vehicle_mass_kg,
        feedback_mass_kg: p.vehicle_mass_kg,
        gravity_mps2: p.gravity_mps2,
    };
    let mut controller = kind.build(VEHICLE_GAINS);
    let dt = 1e-3;
    let mut worst = 0.0f64;
    for k in 0..20_000 {
        let t = k as f64 * dt;
        let s = *plant.state();
        let r = s.vehicle_attitude.to_rotation_matrix();
        let r3 = r * Vec3::z();
        let omega = r * s.vehicle_rate_frd_radps; // world frame
        let state = ReducedState {
            position_ned_m: s.vehicle_position_ned_m,
            velocity_ned_mps: s.vehicle_velocity_ned_mps,
            axis_ned: r3,
            axis_rate_ned_radps: omega - r3 * r3.dot(&omega),
        };
        let cmd = controller.command(&body, &state, &reference.sample(t), &Vec3::zeros());
        // Eq. 24 inverted: dW/dt = (dw/dt)_perp - (r3.w) dr3/dt, plus yaw-rate damping along r3.
        let yaw_rate = r3.dot(&omega);
        let accel_world =
            cmd.axis_accel_ned_radps2 + omega.cross(&r3) * yaw_rate - r3 * (5.0 * yaw_rate);
        let w_b = s.vehicle_rate_frd_radps;
        let torque = inertia * (r.transpose() * accel_world) + w_b.cross(&(inertia * w_b));
        plant.step_mechanics(cmd.thrust_n, torque, &ExternalInputs::default(), dt);
        if t > 12.0 {
            worst = worst.max(
                (plant.state().vehicle_position_ned_m - reference.sample(t + dt).position_ned_m)
                    .norm(),
            );
        }
    }
    worst
}

#[test]
fn every_flight_controller_flies_the_bare_vehicle() {
    for (kind, name) in FlightControllerKind::ALL {
        let worst = fly_bare(kind);
        eprintln!("{name}: worst position error on the circle {worst:.2e} m");
        assert!(worst < 0.02, "{name}: worst error {worst} m on the circle");
    }
}
