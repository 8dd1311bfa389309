//! Load identification end to end: the plant is the truth, the controller's config is wrong, and
//! with identification on the control core's figures (issue #2) must still hold.

use slungload::scenario::Scenario;
use slungload::sweep::mismatch::{fly_case, CaseResult, Mismatch};

fn case(mismatch: Mismatch, identification: bool) -> CaseResult {
    let scenario = Scenario::load("paper").expect("paper scenario");
    fly_case(&scenario, mismatch, identification, 1).expect("flight")
}

fn assert_estimation_and_compliance(r: &CaseResult) {
    let e = r.calm.estimation_error_max_n.expect("an estimator runs");
    assert!(e <= 0.2, "{:?}: |f_hat - f_ext| = {e} N", r.mismatch);
    assert!(
        r.compliance_error_max() <= 0.10,
        "{:?}: compliance error {}",
        r.mismatch,
        r.compliance_error_max()
    );
}

#[test]
fn a_heavier_load_than_configured_meets_every_figure_with_identification() {
    let before = case(Mismatch::LoadMass(1.3), false);
    assert!(
        !before.meets_bounds(),
        "without identification 30 % more load must show (the admittance moves it by dm g / K)"
    );
    let after = case(Mismatch::LoadMass(1.3), true);
    assert!(after.meets_bounds(), "{after:?}");
    let m = after.calm.load_mass_hat_kg.unwrap();
    assert!((m - 1.3).abs() < 0.01, "identified {m} kg of 1.3");
}

/// A 30 % lighter load is identified as well, and meets every figure: the position loop keeps the
/// stiffness (N/m) and damping (N s/m) its gains were tuned with for the configured load, so a
/// force the estimator has not caught up with moves the lighter load no further. It then flies as a
/// correctly configured 0.7-kg load does whose gains were scaled to that same stiffness.
#[test]
fn a_lighter_load_than_configured_meets_every_figure_with_the_tuned_stiffness() {
    let after = case(Mismatch::LoadMass(0.7), true);
    assert!(after.meets_bounds(), "{after:?}");
    assert_estimation_and_compliance(&after);
    let m = after.calm.load_mass_hat_kg.unwrap();
    assert!((m - 0.7).abs() < 0.01, "identified {m} kg of 0.7");

    let mut configured = Scenario::load("paper").unwrap();
    let tuned_mass = configured.controller.system.load_mass_kg;
    configured.plant.load_mass_kg = 0.7;
    configured.controller.system.load_mass_kg = 0.7;
    let same_stiffness = tuned_mass / 0.7;
    let gains = &mut configured.controller.gains;
    gains.position = gains.position.map(|k| k * same_stiffness);
    gains.velocity = gains.velocity.map(|k| k * same_stiffness);
    let right =
        slungload::sweep::mismatch::fly_case(&configured, Mismatch::None, false, 1).unwrap();
    for (a, b) in [
        (after.calm.tracking_rms_m, right.calm.tracking_rms_m),
        (
            after.disturbed.tracking_rms_m,
            right.disturbed.tracking_rms_m,
        ),
    ] {
        assert!(
            (a - b).abs() < 0.05 * b,
            "identified {a} m vs configured right at the same stiffness {b} m"
        );
    }
}

#[test]
fn thrust_model_errors_are_identified_and_meet_every_figure() {
    for s in [0.85, 1.15] {
        assert!(!case(Mismatch::ThrustScale(s), false).meets_bounds());
        let after = case(Mismatch::ThrustScale(s), true);
        assert!(after.meets_bounds(), "{after:?}");
        let found = after.calm.thrust_scale_hat.unwrap();
        assert!(
            (found - s).abs() < 0.02,
            "identified thrust scale {found} of {s}"
        );
    }
}

#[test]
fn a_wrong_cable_length_is_measured_and_meets_every_figure() {
    for x in [0.8, 1.2] {
        let after = case(Mismatch::CableLength(x), true);
        assert!(after.meets_bounds(), "{after:?}");
        let l = after.calm.cable_length_meas_m.unwrap();
        assert!((l - 1.2 * x).abs() < 0.01, "measured {l} m of {}", 1.2 * x);
    }
}

/// Dead time in the autopilot's attitude loop is not identified; the loop's own margin covers up to
/// 20 ms of it with every figure, identification off and on. (An estimator step that passed the
/// step's newest thrust vector straight into the estimate, the trapezoid of the step's ends, halved
/// that margin: 0.073 m of calm tracking at 10 ms.)
#[test]
fn up_to_20_ms_of_attitude_dead_time_meets_every_figure() {
    for identification in [false, true] {
        let r = case(Mismatch::AttitudeDelay(0.02), identification);
        assert!(
            r.meets_bounds(),
            "identification {identification}: tracking {} / {} m, estimate {:?} N, compliance {}",
            r.calm.tracking_rms_m,
            r.disturbed.tracking_rms_m,
            r.calm.estimation_error_max_n,
            r.compliance_error_max()
        );
    }
}

/// Without identification a 30 % lighter load reads as an upward push, and the admittance lifts it
/// by `dm g / K` (the compliance figure is off by design), but the flight keeps tracking its
/// compliant target.
#[test]
fn a_lighter_load_without_identification_still_tracks_its_target() {
    let r = case(Mismatch::LoadMass(0.7), false);
    assert!(
        r.calm.tracking_rms_m <= 0.05 && r.disturbed.tracking_rms_m <= 0.10,
        "tracking {} / {} m",
        r.calm.tracking_rms_m,
        r.disturbed.tracking_rms_m
    );
}
