//! Small geometric helpers on R^3 and SO(3) that the controllers share.

use crate::{Mat3, Vec3};
use num_traits::Float;

/// `(I - n n^T) v`: the part of `v` orthogonal to the unit vector `n`.
pub fn reject(v: &Vec3, n: &Vec3) -> Vec3 {
    v - n * n.dot(v)
}

/// Rodrigues' formula: the rotation matrix `exp(hat(xi))` of a rotation vector `xi` (rad).
pub fn so3_exp(xi: &Vec3) -> Mat3 {
    let angle = xi.norm();
    let k = xi.cross_matrix();
    if angle < 1e-9 {
        // Second-order series: exact to rounding for such small angles.
        Mat3::identity() + k + k * k * 0.5
    } else {
        Mat3::identity()
            + k * (Float::sin(angle) / angle)
            + k * k * ((1.0 - Float::cos(angle)) / (angle * angle))
    }
}

/// The rotation vector of the shortest rotation that takes unit vector `from` onto unit vector `to`:
/// its direction is `from x to` and its length the angle between them (rad).
/// For antipodal vectors, any perpendicular axis is a valid answer; one is chosen deterministically.
pub fn rotation_vector_between(from: &Vec3, to: &Vec3) -> Vec3 {
    let axis = from.cross(to);
    let sin = axis.norm();
    let cos = from.dot(to);
    let angle = Float::atan2(sin, cos);
    if sin > 1e-12 {
        axis * (angle / sin)
    } else if cos > 0.0 {
        Vec3::zeros()
    } else {
        // Antipodal: rotate by pi about an axis orthogonal to `from`.
        let helper = if from.x.abs() < 0.9 {
            Vec3::x()
        } else {
            Vec3::y()
        };
        from.cross(&helper).normalize() * core::f64::consts::PI
    }
}

/// The direction of a thrust vector, or straight down (`e3`) when it is too small to have one.
pub fn thrust_axis(v: &Vec3) -> Vec3 {
    let n = v.norm();
    if n > 1e-9 {
        v / n
    } else {
        crate::E3
    }
}

/// `true` when all three components are finite.
pub fn is_finite(v: &Vec3) -> bool {
    v.iter().all(|x| x.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn unit() -> impl Strategy<Value = Vec3> {
        (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
            .prop_filter("not tiny", |(x, y, z)| x * x + y * y + z * z > 1e-2)
            .prop_map(|(x, y, z)| Vec3::new(x, y, z).normalize())
    }

    proptest! {
        #[test]
        fn exp_of_rotation_vector_maps_from_onto_to(a in unit(), b in unit()) {
            prop_assume!(a.dot(&b) > -0.999);
            let xi = rotation_vector_between(&a, &b);
            let r = so3_exp(&xi);
            prop_assert!((r * a - b).norm() < 1e-9);
            prop_assert!((r.transpose() * r - Mat3::identity()).norm() < 1e-9);
        }

        #[test]
        fn reject_is_orthogonal(v in unit(), n in unit()) {
            prop_assert!(reject(&v, &n).dot(&n).abs() < 1e-12);
        }
    }
}
