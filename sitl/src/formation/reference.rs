//! An independent model of a formation whose cables all stay taut, for the tests.
//!
//! Written apart from the plant and sharing none of its code: the plant moves every body in
//! Cartesian coordinates and finds the tensions that keep the cables at length (a complementarity
//! problem), then corrects the lengths; this model has no tensions at all. Its coordinates are the
//! load's position and each cable's direction on its sphere, `(p_L, q_1..q_N)`, with each vehicle
//! at `p_i = p_L - l_i q_i`, so every cable has its length by construction. Its equations are
//! d'Alembert's (the Lagrangian's) on those coordinates: the virtual displacements are a common
//! translation `dp_L` and each cable's rotation `dq_i = xi_i x q_i`, which give
//!
//! ```text
//! m_L a_L + sum_i m_i a_i = F_L + sum_i F_i                (all bodies, translation)
//! (I - q_i q_i^T) (m_i a_i - F_i) = 0                      (vehicle i, across its cable)
//! a_i = a_L - l_i (alpha_i x q_i - |w_i|^2 q_i)            (q_i' = w_i x q_i, w_i . q_i = 0)
//! ```
//!
//! solved for `a_L` and the cables' angular accelerations `alpha_i` (two components each, across
//! the cable) as one dense linear system, and integrated by RK4 on `(p_L, v_L, q_i, w_i)`, each
//! `q_i` put back on its sphere after every step. A cable's tension, which the equations never
//! need, is read off vehicle `i`'s law along its cable: `T_i = q_i.(m_i a_i - F_i)`.
//!
//! The vehicles' forces are held: a constant thrust vector each (their attitudes do not move),
//! their weight and their drag in a constant wind; on the load, its weight, a constant push and
//! its drag.

use crate::Vec3;
use nalgebra::{DMatrix, DVector};

/// One vehicle of the reference.
#[derive(Debug, Clone, Copy)]
pub(super) struct RefVehicle {
    pub mass_kg: f64,
    pub cable_m: f64,
    pub drag_area_m2: f64,
    /// The thrust vector `T r3` held, NED, N (the force on the vehicle is its opposite).
    pub thrust_vector_n: Vec3,
}

/// The reference formation: bodies and the forces held on them.
#[derive(Debug, Clone)]
pub(super) struct Reference {
    pub vehicles: Vec<RefVehicle>,
    pub load_mass_kg: f64,
    pub load_drag_area_m2: f64,
    pub gravity_mps2: f64,
    pub air_density_kgpm3: f64,
    pub wind_ned_mps: Vec3,
    pub push_ned_n: Vec3,
}

/// The reference's coordinates: the load, and each cable's direction and angular velocity.
#[derive(Debug, Clone)]
pub(super) struct RefState {
    pub load_m: Vec3,
    pub load_mps: Vec3,
    pub q: Vec<Vec3>,
    pub w: Vec<Vec3>,
}

impl Reference {
    /// The coordinates of the bodies at `vehicles` (positions, velocities) and the load at
    /// `load_m`, `load_mps`: each cable's direction, and `w_i = q_i x q_i'`.
    pub fn coordinates(&self, vehicles: &[(Vec3, Vec3)], load_m: Vec3, load_mps: Vec3) -> RefState {
        let (q, w) = vehicles
            .iter()
            .zip(&self.vehicles)
            .map(|((p, v), rv)| {
                let q = (load_m - p).normalize();
                let q_dot = (load_mps - v) / rv.cable_m;
                (q, q.cross(&q_dot))
            })
            .unzip();
        RefState {
            load_m,
            load_mps,
            q,
            w,
        }
    }

    /// Vehicle `i`'s position, m, NED.
    pub fn vehicle_m(&self, s: &RefState, i: usize) -> Vec3 {
        s.load_m - s.q[i] * self.vehicles[i].cable_m
    }

    /// Vehicle `i`'s velocity, m/s, NED.
    pub fn vehicle_mps(&self, s: &RefState, i: usize) -> Vec3 {
        s.load_mps - s.w[i].cross(&s.q[i]) * self.vehicles[i].cable_m
    }

    fn air(&self, area: f64, v: &Vec3) -> Vec3 {
        let rel = self.wind_ned_mps - v;
        rel * (0.5 * self.air_density_kgpm3 * area * rel.norm())
    }

    /// The forces held: on each vehicle, and on the load, N, NED.
    fn applied(&self, s: &RefState) -> (Vec<Vec3>, Vec3) {
        let down = Vec3::z();
        let vehicles = (0..self.vehicles.len())
            .map(|i| {
                let rv = &self.vehicles[i];
                down * (rv.mass_kg * self.gravity_mps2) - rv.thrust_vector_n
                    + self.air(rv.drag_area_m2, &self.vehicle_mps(s, i))
            })
            .collect();
        let load = down * (self.load_mass_kg * self.gravity_mps2)
            + self.push_ned_n
            + self.air(self.load_drag_area_m2, &s.load_mps);
        (vehicles, load)
    }

    /// Two unit vectors across `q`, `e1 x e2 = q`.
    fn across(q: &Vec3) -> (Vec3, Vec3) {
        let helper = if q.x.abs() < 0.8 {
            Vec3::x()
        } else {
            Vec3::y()
        };
        let e1 = q.cross(&helper).normalize();
        (e1, q.cross(&e1))
    }

    /// `a_L` and each `alpha_i` (across `q_i`), and each vehicle's `a_i`.
    fn accelerations(&self, s: &RefState) -> (Vec3, Vec<Vec3>, Vec<Vec3>) {
        let n = self.vehicles.len();
        let (f, f_load) = self.applied(s);
        let dim = 3 + 2 * n;
        let mut m = DMatrix::<f64>::zeros(dim, dim);
        let mut rhs = DVector::<f64>::zeros(dim);
        let total: f64 = self.load_mass_kg + self.vehicles.iter().map(|v| v.mass_kg).sum::<f64>();
        let mut right = f_load;
        for r in 0..3 {
            m[(r, r)] = total;
        }
        let bases: Vec<(Vec3, Vec3)> = s.q.iter().map(Self::across).collect();
        for (i, rv) in self.vehicles.iter().enumerate() {
            let (q, (e1, e2)) = (s.q[i], bases[i]);
            let ml = rv.mass_kg * rv.cable_m;
            // a_i = a_L - l (b1 (e1 x q) + b2 (e2 x q)) + l |w|^2 q.
            let cols = [e1.cross(&q), e2.cross(&q)];
            for (k, c) in cols.iter().enumerate() {
                for r in 0..3 {
                    m[(r, 3 + 2 * i + k)] = -ml * c[r];
                }
            }
            right += f[i] - q * (ml * s.w[i].norm_squared());
            for (row, e) in [e1, e2].iter().enumerate() {
                let r = 3 + 2 * i + row;
                for c in 0..3 {
                    m[(r, c)] = rv.mass_kg * e[c];
                }
                for (k, col) in cols.iter().enumerate() {
                    m[(r, 3 + 2 * i + k)] = -ml * e.dot(col);
                }
                rhs[r] = e.dot(&f[i]);
            }
        }
        for r in 0..3 {
            rhs[r] = right[r];
        }
        let y = m
            .lu()
            .solve(&rhs)
            .expect("the reference's system is regular");
        let a_load = Vec3::new(y[0], y[1], y[2]);
        let alpha: Vec<Vec3> = (0..n)
            .map(|i| bases[i].0 * y[3 + 2 * i] + bases[i].1 * y[4 + 2 * i])
            .collect();
        let a_vehicles = (0..n)
            .map(|i| {
                let q_ddot = alpha[i].cross(&s.q[i]) - s.q[i] * s.w[i].norm_squared();
                a_load - q_ddot * self.vehicles[i].cable_m
            })
            .collect();
        (a_load, alpha, a_vehicles)
    }

    /// Each cable's tension, N: vehicle `i`'s law along its cable.
    pub fn tensions(&self, s: &RefState) -> Vec<f64> {
        let (f, _) = self.applied(s);
        let (_, _, a) = self.accelerations(s);
        (0..self.vehicles.len())
            .map(|i| s.q[i].dot(&(a[i] * self.vehicles[i].mass_kg - f[i])))
            .collect()
    }

    fn derivative(&self, s: &RefState) -> RefState {
        let (a_load, alpha, _) = self.accelerations(s);
        RefState {
            load_m: s.load_mps,
            load_mps: a_load,
            q: s.q.iter().zip(&s.w).map(|(q, w)| w.cross(q)).collect(),
            w: alpha,
        }
    }

    /// One RK4 step of `dt_s`.
    pub fn step(&self, s: &RefState, dt_s: f64) -> RefState {
        let plus = |s: &RefState, k: &RefState, h: f64| RefState {
            load_m: s.load_m + k.load_m * h,
            load_mps: s.load_mps + k.load_mps * h,
            q: s.q.iter().zip(&k.q).map(|(a, b)| a + b * h).collect(),
            w: s.w.iter().zip(&k.w).map(|(a, b)| a + b * h).collect(),
        };
        let k1 = self.derivative(s);
        let k2 = self.derivative(&plus(s, &k1, dt_s / 2.0));
        let k3 = self.derivative(&plus(s, &k2, dt_s / 2.0));
        let k4 = self.derivative(&plus(s, &k3, dt_s));
        let mut next = s.clone();
        for (k, weight) in [(&k1, 1.0), (&k2, 2.0), (&k3, 2.0), (&k4, 1.0)] {
            next = plus(&next, k, dt_s * weight / 6.0);
        }
        for (q, w) in next.q.iter_mut().zip(next.w.iter_mut()) {
            *q = q.normalize();
            *w -= *q * q.dot(w);
        }
        next
    }
}
