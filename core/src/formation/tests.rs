//! The allocation's tests: the hanging split, the exact and separated split of any feasible
//! demand (proptests), the tensions against a split solved apart (a pseudo-inverse solved numerically), and
//! every degenerate case.

use super::*;
use nalgebra::Matrix3x4;
use proptest::prelude::*;

const G: f64 = 9.81;

fn config(count: usize) -> FormationConfig {
    FormationConfig {
        count,
        cable_lengths_m: [1.5, 1.2, 1.8, 1.4],
        cone_angle_rad: 30f64.to_radians(),
        heading_rad: 0.3,
        max_tilt_rad: 20f64.to_radians(),
        min_tension_n: 0.5,
        min_separation_m: 0.8,
    }
}

/// A demand of `magnitude_n` whose direction is `angle_rad` from straight up, leaning towards
/// azimuth `azimuth_rad`: the force on the load, up and out.
fn demand(magnitude_n: f64, angle_rad: f64, azimuth_rad: f64) -> Vec3 {
    let (s, c) = (angle_rad.sin(), angle_rad.cos());
    Vec3::new(s * azimuth_rad.cos(), s * azimuth_rad.sin(), -c) * magnitude_n
}

/// The least-norm tensions with `sum T_i q_i = -F` for the allocation's directions, by the
/// pseudo-inverse `Q^T (Q Q^T)^-1` solved numerically: written apart from the closed forms.
fn least_norm(a: &Allocation, force: &Vec3) -> Vec<f64> {
    let mut q = Matrix3x4::zeros();
    for (i, s) in a.shares().iter().enumerate() {
        q.set_column(i, &s.cable_dir_ned);
    }
    let inverse = (q * q.transpose())
        .try_inverse()
        .expect("the cables span space");
    let t = q.transpose() * (inverse * -force);
    t.iter().take(a.shares().len()).copied().collect()
}

/// A hanging load's weight, straight up: the shape unrotated, every tension `m_L g / (N cos a)`,
/// the SITL's static equilibrium.
#[test]
fn a_hanging_load_is_shared_evenly_on_the_cone() {
    for n in 2..=MAX_VEHICLES {
        let c = config(n);
        let allocator = FormationAllocator::new(c).unwrap();
        let weight = 1.3 * G;
        let a = allocator.allocate(&(-E3 * weight)).unwrap();
        assert!(!a.clamped());
        assert!(a.tilt_rad.abs() < 1e-12);
        for (i, s) in a.shares().iter().enumerate() {
            let azimuth = c.heading_rad + core::f64::consts::TAU * i as f64 / n as f64;
            let q = Vec3::new(
                -c.cone_angle_rad.sin() * azimuth.cos(),
                -c.cone_angle_rad.sin() * azimuth.sin(),
                c.cone_angle_rad.cos(),
            );
            assert!((s.cable_dir_ned - q).norm() < 1e-12, "n={n} cable {i}");
            let expected = weight / (n as f64 * c.cone_angle_rad.cos());
            assert!((s.tension_n - expected).abs() < 1e-12 * expected);
        }
        assert!((a.cable_force_ned_n() + E3 * weight).norm() < 1e-12);
    }
}

/// A demand within the tilt leans the whole shape onto it: the axis is `d`, the split even.
#[test]
fn a_demand_within_the_tilt_leans_the_shape_onto_it() {
    for n in 2..=MAX_VEHICLES {
        let allocator = FormationAllocator::new(config(n)).unwrap();
        let f = demand(20.0, 15f64.to_radians(), 2.0);
        let a = allocator.allocate(&f).unwrap();
        assert!((a.axis_ned + f.normalize()).norm() < 1e-12);
        assert!((a.tilt_rad - 15f64.to_radians()).abs() < 1e-12);
        for s in a.shares() {
            assert!((s.tension_n - 20.0 / (n as f64 * 30f64.to_radians().cos())).abs() < 1e-12);
        }
        assert!(a.force_error_ned_n.norm() < 1e-12);
    }
}

/// Beyond the tilt, three or more vehicles lean by the tilt and pull unevenly: exactly, with the
/// least-norm split (the one for three, the least `sum T^2` of the line of them for four).
#[test]
fn beyond_the_tilt_the_tensions_make_up_the_rest() {
    for n in 3..=MAX_VEHICLES {
        let allocator = FormationAllocator::new(config(n)).unwrap();
        let f = demand(20.0, 30f64.to_radians(), -1.0);
        let a = allocator.allocate(&f).unwrap();
        assert!((a.tilt_rad - 20f64.to_radians()).abs() < 1e-12);
        assert!(!a.clamped());
        let reference = least_norm(&a, &f);
        for (s, t) in a.shares().iter().zip(&reference) {
            assert!(
                (s.tension_n - t).abs() < 1e-9,
                "n={n}: {} vs {t}",
                s.tension_n
            );
        }
        let spread = reference.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - reference.iter().cloned().fold(f64::INFINITY, f64::min);
        assert!(spread > 1.0, "uneven: {reference:?}");
        assert!(a.force_error_ned_n.norm() < 1e-12);
    }
}

/// A pair's split is underdetermined along its line: a demand along it beyond the tilt leans the
/// pair by the tilt exactly, and the cable on the side the load is pulled to pulls harder.
#[test]
fn a_pair_leans_along_its_line_by_the_tilt_and_pulls_unevenly() {
    let c = config(2);
    let allocator = FormationAllocator::new(c).unwrap();
    // Towards vehicle 0's azimuth: the load is pulled out towards vehicle 0.
    let f = demand(20.0, 35f64.to_radians(), c.heading_rad);
    let a = allocator.allocate(&f).unwrap();
    assert!((a.tilt_rad - c.max_tilt_rad).abs() < 1e-12);
    let [t0, t1] = [a.shares()[0].tension_n, a.shares()[1].tension_n];
    assert!(t0 > t1 + 1.0, "{t0} {t1}");
    assert!(a.force_error_ned_n.norm() < 1e-12);
    // Across the line, the pair must lean all the way: within the tilt it does, exactly.
    let across = demand(
        20.0,
        18f64.to_radians(),
        c.heading_rad + core::f64::consts::FRAC_PI_2,
    );
    let a = allocator.allocate(&across).unwrap();
    assert!((a.tilt_rad - 18f64.to_radians()).abs() < 1e-12);
    assert!(a.force_error_ned_n.norm() < 1e-12);
    // Beyond it, it cannot.
    let too_far = demand(
        20.0,
        25f64.to_radians(),
        c.heading_rad + core::f64::consts::FRAC_PI_2,
    );
    assert!(matches!(
        allocator.allocate(&too_far),
        Err(AllocationError::AcrossThePair { across_rad, limit_rad })
            if (across_rad - 25f64.to_radians()).abs() < 1e-12 && limit_rad == c.max_tilt_rad
    ));
}

/// A share the exact split would make negative (a cable pushing) is raised to the minimum
/// tension and reported; the force error is what that adds, against the split solved apart.
#[test]
fn a_negative_share_is_clamped_and_reported() {
    // No tilt: the cone stays upright, and a demand pulling the load 25 deg away from vehicle 0
    // (inside the 30 deg cone, outside the three cables' hull) would need cable 0 to push.
    let c = FormationConfig {
        max_tilt_rad: 0.0,
        min_tension_n: 1.0,
        ..config(3)
    };
    let allocator = FormationAllocator::new(c).unwrap();
    let f = demand(
        20.0,
        25f64.to_radians(),
        c.heading_rad + core::f64::consts::PI,
    );
    let a = allocator.allocate(&f).unwrap();
    let exact = least_norm(&a, &f);
    assert!(exact[0] < 0.0, "{exact:?}");
    let s = a.shares();
    assert!(s[0].clamped && !s[1].clamped && !s[2].clamped);
    assert_eq!(s[0].tension_n, 1.0);
    assert!((s[1].tension_n - exact[1]).abs() < 1e-9);
    let added = -s[0].cable_dir_ned * (1.0 - exact[0]);
    assert!(
        (a.force_error_ned_n - added).norm() < 1e-9,
        "{} vs {added}",
        a.force_error_ned_n
    );
    // A small demand's even split below the minimum is raised too.
    let a = allocator.allocate(&(-E3 * 1.0)).unwrap();
    assert!(a.shares().iter().all(|s| s.clamped && s.tension_n == 1.0));
    assert!(a.force_error_ned_n.norm() > 1.0);
}

/// No direction, not up, or too near the horizontal: no split, a typed error.
#[test]
fn a_demand_with_no_split_is_refused() {
    let allocator = FormationAllocator::new(config(3)).unwrap();
    assert_eq!(
        allocator.allocate(&Vec3::zeros()),
        Err(AllocationError::NoForce { magnitude_n: 0.0 })
    );
    assert_eq!(
        allocator.allocate(&Vec3::new(f64::NAN, 0.0, -1.0)),
        Err(AllocationError::NonFinite)
    );
    for f in [E3 * 10.0, Vec3::new(10.0, 0.0, 0.0), demand(10.0, 1.6, 0.3)] {
        assert!(
            matches!(
                allocator.allocate(&f),
                Err(AllocationError::NotUpward { .. })
            ),
            "{f}"
        );
    }
    let limit = 50f64.to_radians();
    for angle in [limit + 1e-9, 70f64.to_radians()] {
        match allocator.allocate(&demand(10.0, angle, 1.0)) {
            Err(AllocationError::BeyondReach {
                angle_from_up_rad,
                limit_rad,
            }) => {
                assert!((angle_from_up_rad - angle).abs() < 1e-9);
                assert!((limit_rad - limit).abs() < 1e-12);
            }
            other => panic!("{angle}: {other:?}"),
        }
    }
    // Just within reach, a split: finite, the vehicles still above the load.
    let a = allocator
        .allocate(&demand(10.0, limit - 1e-6, 1.0))
        .unwrap();
    for s in a.shares() {
        assert!(s.tension_n.is_finite() && s.cable_dir_ned.z > 0.0);
    }
}

/// Shapes that cannot fly are refused: the wrong count, vehicles nearly in line (a cone too
/// narrow, or cone and tilt too near the horizontal), too close together, bad numbers.
#[test]
fn the_config_is_checked() {
    let name = |c: FormationConfig| match c.validate() {
        Err(CoreError::InvalidParameter { name, .. }) => name,
        other => panic!("{other:?}"),
    };
    for n in 2..=MAX_VEHICLES {
        assert_eq!(config(n).validate(), Ok(()));
    }
    assert_eq!(name(config(1)), "count");
    assert_eq!(name(config(5)), "count");
    let narrow = FormationConfig {
        cone_angle_rad: 2f64.to_radians(),
        min_separation_m: 0.0,
        ..config(3)
    };
    assert_eq!(name(narrow), "cone_angle_rad");
    let flat = FormationConfig {
        cone_angle_rad: 60f64.to_radians(),
        max_tilt_rad: 25f64.to_radians(),
        ..config(3)
    };
    assert_eq!(name(flat), "max_tilt_rad");
    let crowded = FormationConfig {
        min_separation_m: 2.0,
        ..config(4)
    };
    assert!(crowded.separation_m() < 2.0);
    assert_eq!(name(crowded), "min_separation_m");
    let mut short = config(2);
    short.cable_lengths_m[1] = 0.0;
    assert_eq!(name(short), "cable_lengths_m");
    short.cable_lengths_m = [1.0, 1.0, 0.0, f64::NAN]; // past the count: ignored
    assert_eq!(short.validate(), Ok(()));
    assert_eq!(
        name(FormationConfig {
            min_tension_n: -1.0,
            ..config(2)
        }),
        "min_tension_n"
    );
    assert!(FormationAllocator::new(config(1)).is_err());
}

/// Any valid shape: 2 to 4 vehicles, cone 10 to 60 deg, tilt up to the 80 deg limit, any
/// heading, cables 0.5 to 3 m, and a separation the shape keeps (90 % of its own).
fn shapes() -> impl Strategy<Value = FormationConfig> {
    (
        2usize..=MAX_VEHICLES,
        proptest::array::uniform4(0.5f64..3.0),
        10f64..60.0,
        0f64..1.0,
        -4f64..4.0,
        0f64..2.0,
    )
        .prop_map(
            |(count, cable_lengths_m, cone_deg, tilt_share, heading_rad, min_tension_n)| {
                let cone_angle_rad = cone_deg.to_radians();
                let mut c = FormationConfig {
                    count,
                    cable_lengths_m,
                    cone_angle_rad,
                    heading_rad,
                    max_tilt_rad: tilt_share * (MAX_CABLE_ANGLE_RAD - cone_angle_rad),
                    min_tension_n,
                    min_separation_m: 0.0,
                };
                c.min_separation_m = 0.9 * c.separation_m();
                c
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// For any shape and any demand within its reach: the vehicles' attachment points are at
    /// least the configured separation apart, every cable is at most 80 deg from the vertical,
    /// every tension at least the minimum; an unclamped split reproduces the demand,
    /// `sum T_i q_i = -F`, to 1e-9 N, and for three or more vehicles is the least-norm split; a
    /// clamped one reports its error exactly.
    #[test]
    fn any_feasible_demand_is_met_exactly_with_the_vehicles_apart(
        c in shapes(),
        magnitude_n in 1f64..200.0,
        reach_share in 0f64..0.999,
        azimuth_rad in -4f64..4.0,
        load in (-50f64..50.0, -50f64..50.0, -50f64..0.0),
    ) {
        let allocator = FormationAllocator::new(c).unwrap();
        let angle = reach_share * (c.cone_angle_rad + c.max_tilt_rad);
        let f = demand(magnitude_n, angle, azimuth_rad);
        let a = match allocator.allocate(&f) {
            Ok(a) => a,
            Err(AllocationError::AcrossThePair { across_rad, limit_rad }) => {
                prop_assert_eq!(c.count, 2);
                prop_assert!(across_rad > limit_rad);
                return Ok(());
            }
            Err(e) => return Err(TestCaseError::fail(format!("{e}"))),
        };
        let p_load = Vec3::new(load.0, load.1, load.2);
        for i in 0..c.count {
            let s = &a.shares()[i];
            prop_assert!((s.cable_dir_ned.norm() - 1.0).abs() < 1e-12);
            prop_assert!(s.cable_dir_ned.z >= MAX_CABLE_ANGLE_RAD.cos() - 1e-12);
            prop_assert!(s.tension_n >= c.min_tension_n);
            for j in (i + 1)..c.count {
                let gap = (a.attachment_ned_m(&p_load, i) - a.attachment_ned_m(&p_load, j)).norm();
                prop_assert!(gap >= c.min_separation_m, "{} and {}: {} m", i, j, gap);
                prop_assert!(gap >= c.separation_m() - 1e-9);
            }
        }
        let sum = a.shares().iter().fold(Vec3::zeros(), |t, s| t + s.cable_dir_ned * s.tension_n);
        prop_assert!((a.force_error_ned_n - (-sum - f)).norm() < 1e-9);
        if !a.clamped() {
            prop_assert!((sum + f).norm() < 1e-9, "sum T q = {}, -F = {}", sum, -f);
            if c.count >= 3 {
                for (s, t) in a.shares().iter().zip(least_norm(&a, &f)) {
                    prop_assert!((s.tension_n - t).abs() < 1e-9 * (1.0 + t.abs()));
                }
            }
        }
    }

    /// Within the tilt and above the minimum tension no demand is clamped (the even split on the
    /// leaned shape), so feasible demands are met exactly, not merely reported.
    #[test]
    fn within_the_tilt_nothing_is_clamped(
        c in shapes(),
        share in 0f64..1.0,
        azimuth_rad in -4f64..4.0,
    ) {
        let allocator = FormationAllocator::new(c).unwrap();
        let magnitude_n = 1.01 * c.min_tension_n * c.count as f64 * c.cone_angle_rad.cos() + 1e-3;
        let f = demand(magnitude_n, share * c.max_tilt_rad, azimuth_rad);
        let a = allocator.allocate(&f).unwrap();
        prop_assert!(!a.clamped());
        prop_assert!(a.force_error_ned_n.norm() < 1e-9);
    }
}
