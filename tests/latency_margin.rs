//! The latency margin, in-process: the paper flight with a loop delay, with and without the bridge's
//! forward prediction (`slungload_core::prediction`). The margin the docs report is measured through
//! the SITL and the bridge (`slungload sweep faults`); this is the fast check of the same claim.

use slungload::bridge::BridgeConfig;
use slungload::scenario::Scenario;
use slungload::sim::{run_delayed, run_observed, LoopDelay, RunOptions};
use slungload::summary::Summary;
use slungload_core::prediction::{Predictor, Response};
use slungload_core::{Measurement, Vec3};

const OPTIONS: RunOptions = RunOptions {
    seed: 1,
    disturbances: true,
};

/// The control-core issue's bounds for the paper flight with disturbances.
fn inside_bounds(s: &Summary) -> bool {
    s.tracking_rms_m <= 0.10
        && s.holds.len() == 2
        && s.holds.iter().all(|h| {
            h.estimation_error_n.is_some_and(|e| e <= 0.2) && h.compliance_error_ratio <= 0.10
        })
}

fn fly(delay_s: f64, prediction: bool) -> Summary {
    let scenario = Scenario::load("paper").unwrap();
    let delay = LoopDelay {
        state_s: delay_s / 2.0,
        actuation_s: delay_s / 2.0,
        prediction: prediction.then_some(BridgeConfig::built_in(false).prediction),
    };
    let rows = run_delayed(&scenario, OPTIONS, &delay).unwrap();
    Summary::of(&scenario, &rows, OPTIONS.seed, OPTIONS.disturbances)
}

#[test]
fn with_100_ms_in_the_loop_prediction_keeps_the_flight_inside_its_bounds_and_without_it_fails() {
    let without = fly(0.1, false);
    let with = fly(0.1, true);
    assert!(
        !inside_bounds(&without),
        "without prediction: tracking {:.3} m",
        without.tracking_rms_m
    );
    assert!(
        inside_bounds(&with),
        "with prediction: tracking {:.3} m, holds {:?}",
        with.tracking_rms_m,
        with.holds
    );
    // Compliance is kept: the load still yields K^-1 f to the push.
    let undelayed = fly(0.0, false);
    for (a, b) in with.holds.iter().zip(&undelayed.holds) {
        assert!((a.load_displacement_m - b.load_displacement_m).abs() < 0.05);
    }
}

#[test]
fn without_prediction_the_margin_is_below_30_ms() {
    assert!(inside_bounds(&fly(0.01, false)));
    assert!(!inside_bounds(&fly(0.03, false)));
}

/// The predictor against the plant itself: from every state of a flight, 0.1 s ahead with the
/// commands as they were sent, the load's position within a few millimetres (holding the state
/// would be off by centimetres).
#[test]
fn prediction_agrees_with_the_plant() {
    let scenario = Scenario::load("paper").unwrap();
    let mut states = Vec::new();
    let rows = run_observed(
        &scenario,
        RunOptions {
            seed: 1,
            disturbances: false,
        },
        |p| states.push((p.t_s + p.dt_s, p.after)),
    )
    .unwrap();
    let c = &scenario.controller;
    let mut predictor = Predictor::new(
        c.system,
        Response {
            attitude_time_constant_s: BridgeConfig::built_in(false)
                .prediction
                .attitude_time_constant_s,
            rotor_time_constant_s: c.rotor_time_constant_s,
            max_step_s: 0.002,
        },
    );
    let state_at = |t: f64| {
        let i = states.partition_point(|(ts, _)| *ts < t - 1e-9);
        states[i.min(states.len() - 1)].1
    };
    let horizon = 0.1;
    let (mut predicted_error, mut held_error) = (0.0f64, 0.0f64);
    for r in &rows {
        predictor.commanded(r.t, &(r.setpoint_attitude() * Vec3::z() * r.sp_thrust_n));
        if r.t < 1.0 || r.t + horizon > scenario.duration_s - 0.05 {
            continue;
        }
        let s = state_at(r.t);
        let now = Measurement {
            vehicle_position_ned_m: s.vehicle_position_ned_m,
            vehicle_velocity_ned_mps: s.vehicle_velocity_ned_mps,
            vehicle_attitude: s.vehicle_attitude,
            load_position_ned_m: s.load_position_ned_m,
            load_velocity_ned_mps: s.load_velocity_ned_mps,
        };
        let force = r.force_true().unwrap();
        let ahead = predictor.predict(&now, r.t, horizon, &force);
        let truth = state_at(r.t + horizon);
        predicted_error =
            predicted_error.max((ahead.load_position_ned_m - truth.load_position_ned_m).norm());
        held_error = held_error.max((now.load_position_ned_m - truth.load_position_ned_m).norm());
    }
    assert!(
        predicted_error < 0.003 && predicted_error < 0.1 * held_error,
        "predicted {predicted_error} m, held {held_error} m"
    );
}
