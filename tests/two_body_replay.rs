//! The plant against a separately written model of the same physics.
//!
//! The plant solves the cable tension in closed form and projects onto the constraint. Here the two
//! bodies are written as four Cartesian point-mass equations with the constraint
//! `phi = (|p_L - p_V|^2 - l^2)/2 = 0` enforced by a Lagrange multiplier: at every stage the 7x7 KKT
//! system `[M G^T; G 0] [a; -lambda] = [F; -dG v - Baumgarte]` is solved numerically. Nothing of
//! the plant's code is used. The logged thrust vector and forces of the closed-loop paper flight are
//! replayed into it over 0.2 s windows, and the load positions must agree within 3 mm.

use nalgebra::{SMatrix, SVector};
use slungload::scenario::Scenario;
use slungload::sim::{self, PhysicsStep, RunOptions};
use slungload_core::Vec3;

struct TwoBody {
    m_v: f64,
    m_l: f64,
    l: f64,
    g: f64,
}

/// `[p_V, v_V, p_L, v_L]`.
type State = SVector<f64, 12>;

impl TwoBody {
    fn derivative(
        &self,
        x: &State,
        thrust_vector: &Vec3,
        load_force: &Vec3,
        vehicle_force: &Vec3,
    ) -> State {
        let p_v = x.fixed_rows::<3>(0).into_owned();
        let v_v = x.fixed_rows::<3>(3).into_owned();
        let p_l = x.fixed_rows::<3>(6).into_owned();
        let v_l = x.fixed_rows::<3>(9).into_owned();
        let d = p_l - p_v;
        let dv = v_l - v_v;
        let e3 = Vec3::z();
        // Applied forces (no cable): rotors' -T r3, gravity, and the logged external forces.
        let f_v = -thrust_vector + e3 * (self.m_v * self.g) + vehicle_force;
        let f_l = e3 * (self.m_l * self.g) + load_force;
        // KKT system for the accelerations (a_V, a_L) and the multiplier.
        let mut k = SMatrix::<f64, 7, 7>::zeros();
        let mut rhs = SVector::<f64, 7>::zeros();
        for i in 0..3 {
            k[(i, i)] = self.m_v;
            k[(3 + i, 3 + i)] = self.m_l;
            // G = d phi/d x = [-d^T, d^T]
            k[(6, i)] = -d[i];
            k[(6, 3 + i)] = d[i];
            k[(i, 6)] = -d[i];
            k[(3 + i, 6)] = d[i];
            rhs[i] = f_v[i];
            rhs[3 + i] = f_l[i];
        }
        // phi'' = d.(a_L - a_V) + |dv|^2 = -2 zeta w phi' - w^2 phi (Baumgarte, against drift).
        let phi = 0.5 * (d.norm_squared() - self.l * self.l);
        let phi_dot = d.dot(&dv);
        let w = 50.0;
        rhs[6] = -dv.norm_squared() - 2.0 * w * phi_dot - w * w * phi;
        let sol = k
            .lu()
            .solve(&rhs)
            .expect("KKT system is regular for a non-degenerate cable");
        let mut out = State::zeros();
        out.fixed_rows_mut::<3>(0).copy_from(&v_v);
        out.fixed_rows_mut::<3>(3)
            .copy_from(&sol.fixed_rows::<3>(0));
        out.fixed_rows_mut::<3>(6).copy_from(&v_l);
        out.fixed_rows_mut::<3>(9)
            .copy_from(&sol.fixed_rows::<3>(3));
        out
    }

    /// One RK4 step with the thrust vector varying linearly from `u0` to `u1` over the step.
    fn step(
        &self,
        x: &State,
        u0: &Vec3,
        u1: &Vec3,
        load_force: &Vec3,
        vehicle_force: &Vec3,
        h: f64,
    ) -> State {
        let um = (u0 + u1) * 0.5;
        let k1 = self.derivative(x, u0, load_force, vehicle_force);
        let k2 = self.derivative(&(x + k1 * (h / 2.0)), &um, load_force, vehicle_force);
        let k3 = self.derivative(&(x + k2 * (h / 2.0)), &um, load_force, vehicle_force);
        let k4 = self.derivative(&(x + k3 * h), u1, load_force, vehicle_force);
        x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0)
    }
}

fn pack(s: &slungload_sitl::PlantState) -> State {
    let mut x = State::zeros();
    x.fixed_rows_mut::<3>(0)
        .copy_from(&s.vehicle_position_ned_m);
    x.fixed_rows_mut::<3>(3)
        .copy_from(&s.vehicle_velocity_ned_mps);
    x.fixed_rows_mut::<3>(6).copy_from(&s.load_position_ned_m);
    x.fixed_rows_mut::<3>(9).copy_from(&s.load_velocity_ned_mps);
    x
}

#[test]
fn plant_agrees_with_an_independent_constrained_two_body_model() {
    let scenario = Scenario::load("paper").unwrap();
    let mut log: Vec<PhysicsStep> = Vec::new();
    sim::run_observed(
        &scenario,
        RunOptions {
            seed: 1,
            disturbances: true,
        },
        |s| log.push(*s),
    )
    .unwrap();
    let p = &scenario.plant;
    let model = TwoBody {
        m_v: p.vehicle_mass_kg,
        m_l: p.load_mass_kg,
        l: p.cable_length_m,
        g: p.gravity_mps2,
    };
    let mu = p.vehicle_mass_kg * p.load_mass_kg / (p.vehicle_mass_kg + p.load_mass_kg);

    let window = (0.2 / log[0].dt_s).round() as usize;
    let mut worst = 0.0f64;
    let mut windows = 0;
    for chunk in log.chunks_exact(window) {
        assert!(
            chunk.iter().all(|s| s.tension_n > 0.0),
            "the replay model is bilateral: the cable must stay taut"
        );
        let mut x = pack(&chunk[0].before);
        for s in chunk {
            let e3 = Vec3::z();
            let u0 = s.before.vehicle_attitude * e3 * s.thrust_n;
            let u1 = s.after.vehicle_attitude * e3 * s.thrust_n;
            // d2 acts as an internal pair +/- mu l (d2 x q) (slungload_sitl::DisturbanceConfig).
            let q = (s.before.load_position_ned_m - s.before.vehicle_position_ned_m).normalize();
            let pair =
                s.external.cable_accel_disturbance_radps2.cross(&q) * (mu * p.cable_length_m);
            x = model.step(
                &x,
                &u0,
                &u1,
                &(s.external.load_force_ned_n + pair),
                &(-pair),
                s.dt_s,
            );
            let err = (x.fixed_rows::<3>(6) - s.after.load_position_ned_m).norm();
            worst = worst.max(err);
        }
        windows += 1;
    }
    assert_eq!(windows, 150);
    assert!(worst < 3e-3, "worst load position disagreement {worst} m");
    eprintln!("worst load position disagreement over {windows} windows of 0.2 s: {worst:.3e} m");
}
