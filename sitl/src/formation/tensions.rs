//! The tensions of several cables on one load: a cable pulls, or is slack and carries nothing,
//! never pushes. The single plant's one cable clamps its tension at 0; with several cables on
//! one load, which ones pull depends on all of them: a small linear complementarity problem.

use super::MAX_VEHICLES;
use nalgebra::{Matrix4, Vector4};

/// A set of cables, bit `i` for cable `i`.
pub(super) type CableSet = u8;

/// The tensions of the cables `taut` (N; the others carry nothing, and entries past the formation
/// are 0): the unique `T >= 0` with `w = A T - b >= 0` and `T.w = 0` (each cable either pulls and
/// keeps its length, or pulls nothing and is not being stretched), for the symmetric positive
/// definite `A` and the `b` of [`super::Formation`]'s tension equations.
///
/// That linear complementarity problem is the minimum of `T.A T/2 - b.T` over `T >= 0`. Its
/// solution is, on its support `S`, `A_SS T_S = b_S`; every support's solution that is `>= 0` is
/// a feasible point whose objective is `-b_S.T_S/2`, so the solution is the one of those with the
/// largest `b_S.T_S`. With at most 4 cables there are at most 16 supports to try.
pub(super) fn cable_tensions(a: &Matrix4<f64>, b: &Vector4<f64>, taut: CableSet) -> Vector4<f64> {
    let mut best = Vector4::zeros();
    let mut best_value = 0.0;
    for support in 1..(1u8 << MAX_VEHICLES) {
        if support & !taut != 0 {
            continue;
        }
        let inside = |i: usize| support & (1 << i) != 0;
        // A_SS on the support, the identity elsewhere: the solution is 0 off the support.
        let m = Matrix4::from_fn(|i, j| match (inside(i), inside(j)) {
            (true, true) => a[(i, j)],
            _ if i == j => 1.0,
            _ => 0.0,
        });
        let r = Vector4::from_fn(|i, _| if inside(i) { b[i] } else { 0.0 });
        let Some(cholesky) = m.cholesky() else {
            continue;
        };
        let t = cholesky.solve(&r);
        let value = r.dot(&t);
        if t.iter().all(|&x| x >= 0.0) && value > best_value {
            best = t;
            best_value = value;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Vec3;
    use proptest::prelude::*;

    fn unit() -> impl Strategy<Value = Vec3> {
        (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0)
            .prop_filter("not tiny", |(x, y, z)| x * x + y * y + z * z > 1e-2)
            .prop_map(|(x, y, z)| Vec3::new(x, y, z).normalize())
    }

    proptest! {
        /// For any cables, masses, right-hand sides and taut set, the tensions solve the
        /// complementarity problem: none pushes, no cable is stretched, and a cable pulls only if it
        /// keeps its length (`T >= 0`, `w = A T - b >= 0`, `T.w = 0`), the slack ones carrying nothing.
        #[test]
        fn the_tensions_solve_the_complementarity_problem(
            q in proptest::collection::vec(unit(), 4),
            masses in proptest::collection::vec(0.2f64..5.0, 5),
            b in proptest::collection::vec(-30.0f64..30.0, 4),
            taut in 0u8..16,
        ) {
            let mut a = Matrix4::zeros();
            let mut rhs = Vector4::zeros();
            for i in (0..4).filter(|i| taut & (1 << i) != 0) {
                rhs[i] = b[i];
                for j in 0..4 {
                    a[(i, j)] = q[i].dot(&q[j]) / masses[4];
                }
                a[(i, i)] += 1.0 / masses[i];
            }
            let t = cable_tensions(&a, &rhs, taut);
            let w = a * t - rhs;
            for i in 0..4 {
                prop_assert!(t[i] >= 0.0);
                if taut & (1 << i) == 0 {
                    prop_assert_eq!(t[i], 0.0);
                } else {
                    prop_assert!(w[i] >= -1e-9, "cable {} stretched: {}", i, w[i]);
                    prop_assert!((t[i] * w[i]).abs() < 1e-9, "cable {}: {} N, {}", i, t[i], w[i]);
                }
            }
        }
    }
}
