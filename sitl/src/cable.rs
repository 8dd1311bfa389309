//! One cable between a vehicle and the load, as both plants ([`crate::Plant`] and
//! [`crate::formation`]) model it: a rigid, massless, *unilateral* constraint at most its length
//! long. Its geometry, the radial acceleration that keeps it at length, the `d2` disturbance as an
//! internal force pair, and the corrections after each step that keep it at most its length and
//! catch the load when a slack cable reaches full length. NED, SI; `q` from vehicle to load.

use crate::Vec3;

/// A cable this close to full length (m) counts as at full length: the integrator's drift is far
/// smaller, a cable starting to go slack grows past it within one step.
pub(crate) const TAUT_TOLERANCE_M: f64 = 1e-7;
/// A radial relative speed (m/s) above minus this, on a cable that was pulling, is integrator drift.
const DRIFT_SPEED_MPS: f64 = 1e-5;

/// The cable's direction `q` from the vehicle at `vehicle_ned_m` to the load at `load_ned_m` (unit,
/// NED) and the distance between them, m (at least 1e-9 m, so that `q` is always defined).
pub(crate) fn cable_direction(vehicle_ned_m: &Vec3, load_ned_m: &Vec3) -> (Vec3, f64) {
    let offset = load_ned_m - vehicle_ned_m;
    let distance = offset.norm().max(1e-9);
    (offset / distance, distance)
}

/// `|dv_perp|^2 / d`, m/s^2: the relative radial acceleration a cable of direction `q` and length
/// `distance_m` needs to keep its length while the load moves at `load_mps` relative to the
/// vehicle at `vehicle_mps` (NED): a taut cable holds `q.(a_L - a_V) = -|dv_perp|^2 / d`.
pub(crate) fn centripetal_mps2(
    q: &Vec3,
    distance_m: f64,
    vehicle_mps: &Vec3,
    load_mps: &Vec3,
) -> f64 {
    let dv = load_mps - vehicle_mps;
    let dv_perp_sq = dv.norm_squared() - q.dot(&dv).powi(2);
    dv_perp_sq / distance_m
}

/// The cable angular-acceleration disturbance `d2` (rad/s^2, NED) on a cable of direction `q`
/// between a vehicle of `vehicle_kg` and a load of `load_kg` on `length_m`, as an internal force
/// pair: `+pair` on the load, `-pair` on the vehicle, N, NED. `pair = mu l (d2 x q)` with the
/// reduced mass `mu`, so that `q x (pair/m_L + pair/m_V)/l = (d2)_perp`.
pub(crate) fn disturbance_pair_n(
    d2_radps2: &Vec3,
    q: &Vec3,
    vehicle_kg: f64,
    load_kg: f64,
    length_m: f64,
) -> Vec3 {
    let mu = vehicle_kg * load_kg / (vehicle_kg + load_kg);
    d2_radps2.cross(q) * (mu * length_m)
}

/// A body's position, velocity and mass, for the cable's corrections.
pub(crate) type BodyMut<'a> = (&'a mut Vec3, &'a mut Vec3, f64);

/// Keeps one cable between `vehicle` and `load` at most `length_m` long, by corrections along the
/// cable weighted by the masses (so they move neither the pair's centre of mass nor its momentum,
/// and, being along the line between the bodies, not its angular momentum either):
/// - a cable that was pulling (`was_taut`) stays at length, with no relative radial velocity
///   (removes the integrator's drift);
/// - a slack cable that reaches full length catches the load inelastically (the radial relative
///   velocity is removed, as a real rope that does not bounce).
///
/// Returns the size of the correction, m plus m/s (0 when none was needed).
pub(crate) fn enforce_cable(
    vehicle: BodyMut<'_>,
    load: BodyMut<'_>,
    length_m: f64,
    was_taut: bool,
) -> f64 {
    let (p_v, v_v, m_v) = vehicle;
    let (p_l, v_l, m_l) = load;
    let offset = *p_l - *p_v;
    let distance = offset.norm();
    if distance < 1e-9 {
        return 0.0;
    }
    let q = offset / distance;
    let total = m_v + m_l;
    let (share_vehicle, share_load) = (m_l / total, m_v / total);
    let stretch = distance - length_m;
    let radial_speed = q.dot(&(*v_l - *v_v));
    let mut correction = 0.0;
    if stretch > 0.0 || (was_taut && stretch > -TAUT_TOLERANCE_M) {
        *p_v += q * (stretch * share_vehicle);
        *p_l -= q * (stretch * share_load);
        correction += stretch.abs();
        if radial_speed > 0.0 || (was_taut && radial_speed > -DRIFT_SPEED_MPS) {
            *v_v += q * (radial_speed * share_vehicle);
            *v_l -= q * (radial_speed * share_load);
            correction += radial_speed.abs();
        }
    }
    correction
}
