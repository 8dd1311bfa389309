//! The load and cable model (paper eq. 7-9), derived here from first principles.
//!
//! ## The physical system
//! Two point masses joined by a rigid, massless cable of length `l` attached at the vehicle's
//! centre of mass; NED, `q` from vehicle to load, `p_L = p_V + l q`, tension `t >= 0`:
//!
//! ```text
//! m_V a_V = -T r3 + m_V g e3 + t q            (the cable pulls the vehicle towards the load)
//! m_L a_L =         m_L g e3 - t q + F_e      (and the load towards the vehicle)
//! ```
//!
//! The constraint `|p_L - p_V| = l` differentiated twice gives `q . (a_L - a_V) = -l |w_L|^2`.
//! Substituting the two laws and solving for `t`:
//!
//! ```text
//! t = [ m_L q.(T r3) + m_V m_L l |w_L|^2 + m_V q.F_e ] / (m_V + m_L)                 (T_L)
//! ```
//!
//! and the tangential part, `dw_L/dt = q x (a_L - a_V) / l`:
//!
//! ```text
//! dw_L/dt = q x (T r3) / (m_V l)  +  q x F_e / (m_L l)                               (tau_L)
//! ```
//!
//! ## Where the paper differs
//! - Eq. 7 writes `tau_L = -(1/(m_V l)) q^ T R e3`. With `q` from vehicle to load the sign is `+`:
//!   a vehicle accelerating towards +x (thrust tilted so that `r3` has a -x part) leaves the load
//!   behind, so `q` swings towards -x. Eq. 1's sign follows Sreenath's convention, in which `q`
//!   points from load to vehicle; the paper mixes the two. The tests in this module prove ours.
//! - Eq. 3 and eq. 7 drop `F_e` from the tension and from the cable's angular dynamics. That is
//!   the *controller's* model in the paper's "seed" form; physics has both `F_e` terms. A
//!   force estimate can be put back into `B` ([`CableMap::offset`]), which is the default.
//!
//! ## Eq. 9 in this convention
//! With the virtual input `v = (T_L/m_L, tau_L)` and the vehicle thrust vector `u = T r3`:
//!
//! ```text
//! v = A u + B,   A = [ q^T/(m_V+m_L) ; q^/(m_V l) ]   (4x3),
//!                B = [ m_V l|w_L|^2/(m_V+m_L) + m_V q.F/(m_L (m_V+m_L)) ; q x F/(m_L l) ]
//! ```
//!
//! `A` has full column rank for every `q` on the sphere, and its pseudo-inverse has the closed
//! form `A+ (a, b) = (m_V+m_L) a q + m_V l (b x q)` (eq. 16).

use crate::error::{check_finite, CoreError};
use crate::math::reject;
use crate::Vec3;
use serde::{Deserialize, Serialize};

/// Standard gravity, m/s^2.
pub const STANDARD_GRAVITY: f64 = 9.806_65;

/// Masses and geometry the controller believes in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SystemParams {
    /// Vehicle mass `m_V`, kg.
    pub vehicle_mass_kg: f64,
    /// Load mass `m_L`, kg.
    pub load_mass_kg: f64,
    /// Cable length `l`, m.
    pub cable_length_m: f64,
    /// Gravity `g`, m/s^2 (positive: it points along +e3, down).
    #[serde(default = "default_gravity")]
    pub gravity_mps2: f64,
}

fn default_gravity() -> f64 {
    STANDARD_GRAVITY
}

impl SystemParams {
    /// No airframe: zero masses and length, refused by [`SystemParams::validate`].
    pub const UNSET: Self = Self {
        vehicle_mass_kg: 0.0,
        load_mass_kg: 0.0,
        cable_length_m: 0.0,
        gravity_mps2: STANDARD_GRAVITY,
    };

    /// [`SystemParams::UNSET`], for serde.
    pub fn unset() -> Self {
        Self::UNSET
    }

    /// Checks that masses and length are positive and finite.
    pub fn validate(&self) -> Result<(), CoreError> {
        let positive = |name, x: f64| {
            if x.is_finite() && x > 0.0 {
                Ok(())
            } else {
                Err(CoreError::InvalidParameter {
                    name,
                    reason: "must be positive and finite",
                })
            }
        };
        positive("vehicle_mass_kg", self.vehicle_mass_kg)?;
        positive("load_mass_kg", self.load_mass_kg)?;
        positive("cable_length_m", self.cable_length_m)?;
        positive("gravity_mps2", self.gravity_mps2)
    }

    /// `m_V + m_L`, kg.
    pub fn total_mass_kg(&self) -> f64 {
        self.vehicle_mass_kg + self.load_mass_kg
    }
}

/// State of the load subsystem `x_L = (p_L, v_L, q, w_L)`, NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadState {
    /// Load position, NED, m.
    pub position_ned_m: Vec3,
    /// Load velocity, NED, m/s.
    pub velocity_ned_mps: Vec3,
    /// Unit cable direction from vehicle to load, NED.
    pub cable_dir_ned: Vec3,
    /// Cable angular velocity `w_L`, NED, rad/s; orthogonal to `cable_dir_ned`.
    pub cable_rate_ned_radps: Vec3,
}

impl LoadState {
    /// Builds the load state from the two bodies' positions and velocities (NED).
    ///
    /// The direction is measured (`(p_L - p_V)/|p_L - p_V|`) rather than assumed at length `l`, so
    /// a stretched or slack cable shows up as a direction error, not as a scaled rate.
    pub fn from_bodies(
        vehicle_position_ned_m: &Vec3,
        vehicle_velocity_ned_mps: &Vec3,
        load_position_ned_m: &Vec3,
        load_velocity_ned_mps: &Vec3,
    ) -> Result<Self, CoreError> {
        for (what, v) in [
            ("vehicle position", vehicle_position_ned_m),
            ("vehicle velocity", vehicle_velocity_ned_mps),
            ("load position", load_position_ned_m),
            ("load velocity", load_velocity_ned_mps),
        ] {
            check_finite(what, v.as_slice())?;
        }
        let offset = load_position_ned_m - vehicle_position_ned_m;
        let distance_m = offset.norm();
        if distance_m < 1e-3 {
            return Err(CoreError::DegenerateCable { distance_m });
        }
        let q = offset / distance_m;
        // dq/dt = (I - q q^T)(v_L - v_V)/d and w_L = q x dq/dt (so that w_L . q = 0).
        let q_dot = reject(&(load_velocity_ned_mps - vehicle_velocity_ned_mps), &q) / distance_m;
        Ok(Self {
            position_ned_m: *load_position_ned_m,
            velocity_ned_mps: *load_velocity_ned_mps,
            cable_dir_ned: q,
            cable_rate_ned_radps: q.cross(&q_dot),
        })
    }
}

/// The virtual input of the load subsystem, `(T_L/m_L, tau_L)` of eq. 8.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VirtualInput {
    /// Cable tension per load mass, `T_L/m_L`, m/s^2.
    pub tension_per_mass_mps2: f64,
    /// Cable angular acceleration `tau_L`, NED, rad/s^2 (its part along `q` is not actuated).
    pub cable_accel_ned_radps2: Vec3,
}

/// Eq. 9 and its inverse eq. 16 at one load state: `v = A u + B`, `u = A+ (v - B)`.
#[derive(Debug, Clone, Copy)]
pub struct CableMap {
    q: Vec3,
    total_mass_kg: f64,
    vehicle_mass_kg: f64,
    /// `m_V l`, kg m.
    vehicle_mass_times_length: f64,
    offset: VirtualInput,
}

impl CableMap {
    /// The map at `state`, with `force_on_load_ned_n` the external force believed to act on the load
    /// (`None` for the paper's eq. 7, which has no such term).
    pub fn new(
        params: &SystemParams,
        state: &LoadState,
        force_on_load_ned_n: Option<&Vec3>,
    ) -> Self {
        let m_v = params.vehicle_mass_kg;
        let m_l = params.load_mass_kg;
        let l = params.cable_length_m;
        let m = m_v + m_l;
        let q = state.cable_dir_ned;
        let w = state.cable_rate_ned_radps;
        let mut offset = VirtualInput {
            tension_per_mass_mps2: m_v * l * w.norm_squared() / m,
            cable_accel_ned_radps2: Vec3::zeros(),
        };
        if let Some(f) = force_on_load_ned_n {
            offset.tension_per_mass_mps2 += m_v * q.dot(f) / (m_l * m);
            offset.cable_accel_ned_radps2 = q.cross(f) / (m_l * l);
        }
        Self {
            q,
            total_mass_kg: m,
            vehicle_mass_kg: m_v,
            vehicle_mass_times_length: m_v * l,
            offset,
        }
    }

    /// `B(x_L)` of eq. 9.
    pub fn offset(&self) -> VirtualInput {
        self.offset
    }

    /// `A u + B`: the virtual input that the vehicle thrust vector `u = T r3` (NED, N) produces.
    pub fn forward(&self, thrust_vector_ned_n: &Vec3) -> VirtualInput {
        let u = thrust_vector_ned_n;
        VirtualInput {
            tension_per_mass_mps2: self.q.dot(u) / self.total_mass_kg
                + self.offset.tension_per_mass_mps2,
            cable_accel_ned_radps2: self.q.cross(u) / self.vehicle_mass_times_length
                + self.offset.cable_accel_ned_radps2,
        }
    }

    /// `A+ (v - B)`: the vehicle thrust vector `T r3` (NED, N) that best produces `v` (eq. 16).
    /// The component of `tau_L` along `q` cannot be produced and is ignored, as the pseudo-inverse does.
    pub fn inverse(&self, v: &VirtualInput) -> Vec3 {
        let a = v.tension_per_mass_mps2 - self.offset.tension_per_mass_mps2;
        let b = v.cable_accel_ned_radps2 - self.offset.cable_accel_ned_radps2;
        self.q * (self.total_mass_kg * a) + b.cross(&self.q) * self.vehicle_mass_times_length
    }

    /// The cable tension `T_L` (N) that the thrust vector produces.
    pub fn tension_n(&self, thrust_vector_ned_n: &Vec3) -> f64 {
        self.forward(thrust_vector_ned_n).tension_per_mass_mps2 * self.load_mass_kg()
    }

    fn load_mass_kg(&self) -> f64 {
        self.total_mass_kg - self.vehicle_mass_kg
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::E3;
    use nalgebra::{Matrix4x3, Vector4};
    use proptest::prelude::*;

    /// The paper scenario's masses and cable, for the tests of every module.
    pub(crate) const PAPER: SystemParams = SystemParams {
        vehicle_mass_kg: 2.0,
        load_mass_kg: 1.0,
        cable_length_m: 1.2,
        gravity_mps2: STANDARD_GRAVITY,
    };

    fn unit() -> impl Strategy<Value = Vec3> {
        (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
            .prop_filter("not tiny", |(x, y, z)| x * x + y * y + z * z > 1e-2)
            .prop_map(|(x, y, z)| Vec3::new(x, y, z).normalize())
    }
    fn vec(scale: f64) -> impl Strategy<Value = Vec3> {
        (-scale..scale, -scale..scale, -scale..scale).prop_map(|(x, y, z)| Vec3::new(x, y, z))
    }
    fn params() -> impl Strategy<Value = SystemParams> {
        (0.3f64..10.0, 0.05f64..5.0, 0.2f64..5.0).prop_map(|(m_v, m_l, l)| SystemParams {
            vehicle_mass_kg: m_v,
            load_mass_kg: m_l,
            cable_length_m: l,
            gravity_mps2: STANDARD_GRAVITY,
        })
    }
    fn state(q: Vec3, w: Vec3) -> LoadState {
        LoadState {
            position_ned_m: Vec3::zeros(),
            velocity_ned_mps: Vec3::zeros(),
            cable_dir_ned: q,
            cable_rate_ned_radps: reject(&w, &q),
        }
    }

    /// The physical two-body accelerations, written out directly from Newton's law and the constraint.
    fn two_body_truth(p: &SystemParams, q: &Vec3, w: &Vec3, u: &Vec3, f: &Vec3) -> (f64, Vec3) {
        let (m_v, m_l, l) = (p.vehicle_mass_kg, p.load_mass_kg, p.cable_length_m);
        // Unknowns: tension t, and the relative acceleration must satisfy q.(a_L - a_V) = -l|w|^2.
        // a_L - a_V = (g e3 - t q/m_L + f/m_L) - (-u/m_V + g e3 + t q/m_V)
        let free = f / m_l + u / m_v;
        let t = (q.dot(&free) + l * w.norm_squared()) / (1.0 / m_l + 1.0 / m_v);
        let rel = free - q * (t * (1.0 / m_l + 1.0 / m_v));
        // q'' = rel/l = w' x q - |w|^2 q  =>  w' = q x rel / l (taking w' orthogonal to q).
        (t, q.cross(&rel) / l)
    }

    proptest! {
        /// Eq. 16 inverts eq. 9: A+(A u + B - B) = u for every q on the sphere, any rate and force.
        #[test]
        fn inverse_round_trips_forward(p in params(), q in unit(), w in vec(3.0), u in vec(80.0), f in vec(10.0), with_force in any::<bool>()) {
            let s = state(q, w);
            let map = CableMap::new(&p, &s, with_force.then_some(&f));
            let back = map.inverse(&map.forward(&u));
            prop_assert!((back - u).norm() < 1e-9 * (1.0 + u.norm()), "u {u} back {back}");
        }

        /// And A A+ is the identity on the range of A (virtual inputs with tau_L orthogonal to q).
        #[test]
        fn forward_round_trips_inverse(p in params(), q in unit(), w in vec(3.0), a in -50.0f64..50.0, b in vec(20.0)) {
            let s = state(q, w);
            let map = CableMap::new(&p, &s, None);
            let v = VirtualInput { tension_per_mass_mps2: a, cable_accel_ned_radps2: reject(&b, &q) };
            let again = map.forward(&map.inverse(&v));
            prop_assert!((again.tension_per_mass_mps2 - a).abs() < 1e-9 * (1.0 + a.abs()));
            prop_assert!((again.cable_accel_ned_radps2 - v.cable_accel_ned_radps2).norm() < 1e-9 * (1.0 + b.norm()));
        }

        /// The closed-form pseudo-inverse equals the Moore-Penrose inverse of A computed numerically.
        #[test]
        fn closed_form_equals_numerical_pseudo_inverse(p in params(), q in unit(), a in -50.0f64..50.0, b in vec(20.0)) {
            let map = CableMap::new(&p, &state(q, Vec3::zeros()), None);
            let qh = q.cross_matrix() / (p.vehicle_mass_kg * p.cable_length_m);
            let mut big_a = Matrix4x3::zeros();
            big_a.row_mut(0).copy_from(&(q.transpose() / p.total_mass_kg()));
            big_a.fixed_view_mut::<3, 3>(1, 0).copy_from(&qh);
            // Moore-Penrose inverse of a full-column-rank matrix: (A^T A)^-1 A^T.
            let pinv = (big_a.transpose() * big_a).try_inverse().unwrap() * big_a.transpose();
            let numeric = pinv * Vector4::new(a, b.x, b.y, b.z);
            let closed = map.inverse(&VirtualInput { tension_per_mass_mps2: a, cable_accel_ned_radps2: b });
            prop_assert!((numeric - closed).norm() < 1e-7 * (1.0 + closed.norm()), "numeric {numeric} closed {closed}");
        }

        /// With the force term in B, the map is the physics: tension and cable angular acceleration
        /// equal those of the two-body system solved independently.
        #[test]
        fn map_with_force_is_the_two_body_physics(p in params(), q in unit(), w in vec(3.0), u in vec(80.0), f in vec(10.0)) {
            let s = state(q, w);
            let (t, w_dot) = two_body_truth(&p, &q, &s.cable_rate_ned_radps, &u, &f);
            let v = CableMap::new(&p, &s, Some(&f)).forward(&u);
            prop_assert!((v.tension_per_mass_mps2 * p.load_mass_kg - t).abs() < 1e-9 * (1.0 + t.abs()));
            prop_assert!((v.cable_accel_ned_radps2 - w_dot).norm() < 1e-9 * (1.0 + w_dot.norm()));
        }

        /// Without it (eq. 7), the tension misses exactly m_V/(m_V+m_L) q.F_e.
        #[test]
        fn seed_tension_misses_the_force_term(p in params(), q in unit(), w in vec(3.0), u in vec(80.0), f in vec(10.0)) {
            let s = state(q, w);
            let (t, _) = two_body_truth(&p, &q, &s.cable_rate_ned_radps, &u, &f);
            let seed = CableMap::new(&p, &s, None).tension_n(&u);
            let missing = p.vehicle_mass_kg / p.total_mass_kg() * q.dot(&f);
            prop_assert!((t - seed - missing).abs() < 1e-9 * (1.0 + t.abs()));
        }
    }

    #[test]
    fn hover_tension_is_the_load_weight() {
        let s = state(E3, Vec3::zeros());
        let u = E3 * (PAPER.total_mass_kg() * PAPER.gravity_mps2);
        let t = CableMap::new(&PAPER, &s, None).tension_n(&u);
        assert!((t - PAPER.load_mass_kg * PAPER.gravity_mps2).abs() < 1e-12);
    }

    /// The sign of tau_L: tilting the thrust so the vehicle accelerates towards +x (north) makes the
    /// hanging cable swing towards -x: dq/dt = w_L x q has a negative x component.
    #[test]
    fn thrust_towards_north_swings_the_load_south() {
        let s = state(E3, Vec3::zeros());
        let tilt = 0.2_f64;
        // Thrust force -T r3 points up and north, so r3 points down and south.
        let u = Vec3::new(-tilt.sin(), 0.0, tilt.cos()) * 30.0;
        let w_dot = CableMap::new(&PAPER, &s, None)
            .forward(&u)
            .cable_accel_ned_radps2;
        let q_ddot = w_dot.cross(&E3);
        assert!(q_ddot.x < -1.0, "q'' = {q_ddot}");
        assert!(q_ddot.y.abs() < 1e-12);
    }

    #[test]
    fn load_state_from_bodies_measures_direction_and_rate() {
        let p_v = Vec3::new(1.0, 2.0, -4.0);
        let p_l = p_v + E3 * 1.2;
        // Load moving north relative to the vehicle: q turns towards north, w_L about -y... check by definition.
        let s =
            LoadState::from_bodies(&p_v, &Vec3::zeros(), &p_l, &Vec3::new(0.6, 0.0, 0.0)).unwrap();
        assert!((s.cable_dir_ned - E3).norm() < 1e-12);
        let q_dot = s.cable_rate_ned_radps.cross(&s.cable_dir_ned);
        assert!((q_dot - Vec3::new(0.5, 0.0, 0.0)).norm() < 1e-12);
        assert!(s.cable_rate_ned_radps.dot(&s.cable_dir_ned).abs() < 1e-12);
    }

    #[test]
    fn load_state_rejects_nan_and_coincident_bodies() {
        let z = Vec3::zeros();
        let nan = Vec3::new(f64::NAN, 0.0, 0.0);
        assert_eq!(
            LoadState::from_bodies(&nan, &z, &E3, &z),
            Err(CoreError::NonFinite("vehicle position"))
        );
        assert!(matches!(
            LoadState::from_bodies(&z, &z, &z, &z),
            Err(CoreError::DegenerateCable { .. })
        ));
    }
}
