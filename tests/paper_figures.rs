//! The figures issue #2 asks of the paper scenario (seed 1), measured on the closed loop.

use slungload::scenario::Scenario;
use slungload::sim::{self, RunOptions};
use slungload::summary::Summary;
use slungload_core::estimator::MomentumKind;
use slungload_core::flight_controller::FlightControllerKind;
use slungload_core::transfer::ForceCompensation;
use slungload_core::Mode;

fn fly(configure: impl FnOnce(&mut Scenario), disturbances: bool) -> Summary {
    let mut scenario = Scenario::load("paper").expect("paper scenario");
    configure(&mut scenario);
    let options = RunOptions {
        seed: 1,
        disturbances,
    };
    let rows = sim::run(&scenario, options).expect("flight");
    Summary::of(&scenario, &rows, options.seed, disturbances)
}

fn assert_compliant(s: &Summary) {
    assert_eq!(s.holds.len(), 2);
    for h in &s.holds {
        assert!(
            h.compliance_error_ratio <= 0.10,
            "{}: p_des - p_ref = {:?}, K^-1 f = {:?}",
            s.flight_controller,
            h.compliant_offset_m,
            h.expected_offset_m
        );
    }
}

#[test]
fn tracking_estimation_and_compliance_without_disturbance() {
    let s = fly(|_| {}, false);
    assert!(
        s.tracking_rms_m <= 0.05,
        "tracking RMS {} m",
        s.tracking_rms_m
    );
    for h in &s.holds {
        let e = h
            .estimation_error_n
            .expect("the transferred controller runs an estimator");
        assert!(e <= 0.2, "estimation error {e} N at t = {}", h.t_s);
    }
    assert_compliant(&s);
}

#[test]
fn tracking_with_disturbances() {
    let s = fly(|_| {}, true);
    assert!(
        s.tracking_rms_m <= 0.10,
        "tracking RMS {} m",
        s.tracking_rms_m
    );
    assert_compliant(&s);
}

#[test]
fn both_flight_controllers_transferred_meet_the_tracking_figure() {
    for (kind, name) in FlightControllerKind::ALL {
        let s = fly(|sc| sc.controller.flight_controller = kind, false);
        assert_eq!(s.flight_controller, name);
        assert!(
            s.tracking_rms_m <= 0.05,
            "{name}: tracking RMS {} m",
            s.tracking_rms_m
        );
        let d = fly(|sc| sc.controller.flight_controller = kind, true);
        assert!(
            d.tracking_rms_m <= 0.10,
            "{name} with disturbances: tracking RMS {} m",
            d.tracking_rms_m
        );
        assert_compliant(&s);
    }
}

#[test]
fn baseline_resists_where_the_compliant_controller_yields() {
    let compliant = fly(|_| {}, false);
    let baseline = fly(|sc| sc.controller.mode = Mode::Baseline, false);
    assert!(
        baseline
            .holds
            .iter()
            .all(|h| h.estimation_error_n.is_none()),
        "the baseline runs no estimator"
    );
    let (c, b) = (
        compliant.holds[0].load_displacement_m,
        baseline.holds[0].load_displacement_m,
    );
    assert!(
        c > 0.4,
        "the compliant load must yield about K^-1 f = 0.5 m, yielded {c}"
    );
    assert!(b < 0.25 * c, "baseline displaced {b} m, compliant {c} m");
}

/// The seed's eq. 20-21 estimator converges along the cable to m_L/(m_V+m_L) = 1/3 of the force, and
/// to all of it across the cable; the total-momentum one has no such bias. Measured at the end of each
/// hold, along and across the cable direction of that instant.
#[test]
fn load_momentum_estimator_is_biased_along_the_cable_and_total_is_not() {
    let scenario = Scenario::load("paper").unwrap();
    for (momentum, expected_along) in [(MomentumKind::Load, 1.0 / 3.0), (MomentumKind::Total, 1.0)]
    {
        let mut sc = scenario.clone();
        sc.controller.estimator.momentum = momentum;
        let rows = sim::run(
            &sc,
            RunOptions {
                seed: 1,
                disturbances: false,
            },
        )
        .unwrap();
        for push in &sc.external_force.pushes {
            let row = rows.iter().rev().find(|r| r.t <= push.release_s).unwrap();
            let (q, f, f_hat) = (
                row.cable_dir(),
                row.force_true().unwrap(),
                row.force_estimate().unwrap(),
            );
            let along = q.dot(&f_hat) / q.dot(&f);
            let across_error = ((f_hat - q * q.dot(&f_hat)) - (f - q * q.dot(&f))).norm();
            assert!(
                (along - expected_along).abs() < 0.03,
                "{momentum:?}: along-cable ratio {along}, expected {expected_along}"
            );
            assert!(
                across_error < 0.02,
                "{momentum:?}: across-cable error {across_error} N"
            );
        }
    }
}

/// The literal eq. 16 compensates only along the cable: a force across it is left to the PD feedback,
/// and the load is pushed past p_des.
#[test]
fn seed_compensation_tracks_worse_than_full() {
    let seed = fly(
        |sc| sc.controller.compensation = ForceCompensation::Seed,
        false,
    );
    let full = fly(|_| {}, false);
    assert!(
        seed.tracking_rms_m > 2.0 * full.tracking_rms_m,
        "seed {} vs full {}",
        seed.tracking_rms_m,
        full.tracking_rms_m
    );
}

#[test]
fn the_same_seed_gives_the_same_flight_bit_for_bit() {
    let scenario = Scenario::load("paper").unwrap();
    let mut short = scenario.clone();
    short.duration_s = 3.0;
    let a = sim::run(
        &short,
        RunOptions {
            seed: 7,
            disturbances: true,
        },
    )
    .unwrap();
    let b = sim::run(
        &short,
        RunOptions {
            seed: 7,
            disturbances: true,
        },
    )
    .unwrap();
    let c = sim::run(
        &short,
        RunOptions {
            seed: 8,
            disturbances: true,
        },
    )
    .unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
}
