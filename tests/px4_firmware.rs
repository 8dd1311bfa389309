//! The bridge flies the real PX4 SITL firmware, which flies our plant through MAVLink HIL in
//! lockstep: the whole demo flight (arm, AUTO.TAKEOFF, hover-thrust measurement, OFFBOARD, the paper
//! scenario with its pushes, a parameter tuned over PX4's forwarding, a NaN load sample, hand-back,
//! AUTO.LAND), measured on the plant's ground truth; the same flight with two busy loops beside it;
//! and the load tracker lost in OFFBOARD, against PX4's own failsafe.
//!
//! Each test needs the firmware at ../shared/px4 (or `$SLUNGLOAD_SHARED_DIR/px4`; docs/px4.md, "The
//! real PX4 firmware on our plant"), so each is `#[ignore]`d: `cargo test` lists them as ignored,
//! and with `--include-ignored` (README's test command, CI's) each runs and fails, saying what is
//! missing, without the firmware.

mod common;

use slungload::bridge::config::Signing;
use slungload::demo::Flight;
use slungload::px4_hil::demo::{self, Ending, LoadFault, Px4DemoOptions, Px4DemoSummary};
use slungload::px4_hil::firmware;
use slungload::sitl_server::config::VehicleState;
use slungload_sitl::stock::Flavor;
use std::time::Instant;
use tokio::sync::Mutex;

/// One firmware at a time: each takes a core, and the flights are timed in sim time.
static FIRMWARE: Mutex<()> = Mutex::const_new(());

async fn fly(name: &str, fly_s: f64, ending: Ending) -> Px4DemoSummary {
    fly_with(name, fly_s, ending, |_| {}).await
}

async fn fly_with(
    name: &str,
    fly_s: f64,
    ending: Ending,
    edit: impl FnOnce(&mut Px4DemoOptions),
) -> Px4DemoSummary {
    let firmware = common::required_firmware(
        name,
        firmware::resolve(Some(&common::shared_dir().join("px4"))),
    );
    let out = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let mut options = Px4DemoOptions {
        firmware,
        speedup: 10.0,
        out: out.path().to_path_buf(),
        fly_s,
        ending,
        signing: None,
        tracker_own_clock_s: None,
        flight: Flight::paper(Flavor::Px4).unwrap(),
    };
    edit(&mut options);
    let speedup = options.speedup;
    let s = demo::run(options).await.unwrap();
    let wall_s = started.elapsed().as_secs_f64();
    common::assert_paced(&s.physics, speedup, wall_s);
    common::describe_firmware_flight(
        name,
        s.tracking_rms_m,
        &s.holds,
        s.hover_thrust,
        &s.physics,
        wall_s,
    );
    s
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real PX4 at ../shared/px4 (run with --include-ignored)"]
async fn the_bridge_flies_the_paper_scenario_on_the_px4_firmware() {
    let _one = FIRMWARE.lock().await;
    let s = fly("px4 paper flight", 30.0, Ending::HandBack).await;
    common::assert_firmware_paper_flight(s.tracking_rms_m, &s.holds);
    // The hover thrust PX4 commands is what the plant needs: 29.42 N of 60 N.
    assert!(
        (s.hover_thrust - 29.41995 / 60.0).abs() < 0.01,
        "{}",
        s.hover_thrust
    );
    assert!((s.calibrated_max_thrust_n / 60.0 - 1.0).abs() < 0.03);
    // Lockstep: every sensor frame answered but for the few PX4's lockstep loses (px4_hil's
    // STALL_TIMEOUT: up to 0.13 % measured), nothing foreign on the simulator link.
    assert_eq!(s.physics.missed_frames, 0);
    assert!(
        s.physics.unanswered_frames * 200 <= s.physics.steps,
        "{} of {} frames unanswered",
        s.physics.unanswered_frames,
        s.physics.steps
    );
    assert_eq!(s.physics.bad_packets, 0);
    assert!(
        s.clock_offset_s.abs() < 0.05,
        "clock offset {}",
        s.clock_offset_s
    );
    // A parameter set on PX4's GCS link reached the bridge through PX4, and its answer came back.
    assert_eq!(s.tuned_over_px4, Some(4.0));
    // A position target sent through PX4's forwarding reached the bridge, which refused it: this
    // flight's reference is the scenario.
    assert_eq!(s.bridge.targets_refused, 1);
    assert_eq!(s.bridge.targets_taken, 0);
    // The NaN load sample was dropped, and no bad setpoint reached PX4.
    assert!(s.bridge.rejected_states >= 1);
    assert!(s.attitude_targets > 100);
    assert_eq!(s.bad_attitude_targets, 0);
    // OFFBOARD once, handed back once: the bridge went passive at once.
    assert!(s.bridge.engaged_once);
    assert_eq!(s.bridge.disengagements, 1);
    assert_eq!(s.bridge.rejected_steps, 0);
    assert_eq!(s.bridge.stream_stops, 0);
    let modes: Vec<&str> = s.px4_modes.iter().map(|(_, m)| m.as_str()).collect();
    for m in ["AUTO.TAKEOFF", "OFFBOARD", "AUTO.LAND"] {
        assert!(modes.contains(&m), "{modes:?}");
    }
}

/// A steady 5 m/s wind (config/windy_hover.toml without its turbulence) on the real PX4: the bridge
/// learns the drag as wind and compensates it, a third on the load and the rest by the thrust, so
/// the load holds its reference (measured 0.009 m RMS) instead of yielding 0.29 m downwind.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real PX4 at ../shared/px4 (run with --include-ignored)"]
async fn in_a_steady_wind_the_load_holds_its_reference_on_px4() {
    let _one = FIRMWARE.lock().await;
    let scenario = common::steady_wind_scenario();
    let (sitl, bridge) = slungload::demo::airframe_configs(
        Flavor::Px4,
        scenario.path().to_str(),
        None,
        VehicleState::Exact,
    )
    .unwrap();
    let stiffness_npm = bridge.controller.admittance.stiffness_npm[0];
    let s = fly_with("px4 steady wind", 20.0, Ending::HandBack, |o| {
        o.flight = Flight {
            sitl,
            bridge,
            bridge_command: None,
            live: None,
        };
    })
    .await;
    common::assert_holds_in_steady_wind(s.reference_offset_rms_m, s.tracking_rms_m, stiffness_npm);
    assert_eq!(s.bridge.setpoint_rows, s.bridge.setpoints_sent);
}

/// Outdoors on the real PX4: the hook encoder senses the load, and EKF2 gives the vehicle's state
/// from config/sitl.toml's GPS receiver (0.5 m of slow error) and vibrating IMU. In the EKF's frame
/// the flight is the paper's; against the ground it carries the receiver's error, which no
/// controller on that EKF can see. The setpoints move from one to the next at most twice as much
/// as with motion capture on PX4 (1.06 deg and 0.075 N RMS measured, README's table), and the
/// bridge never holds while engaged.
///
/// It flies config/px4_outdoor.toml, the demo's outdoor default: on config/px4.toml's estimator
/// gain (10/s) the flight went out in about half the flights, its tilt circling at 3 Hz and growing
/// to the tilt limit (docs/own-airframe.md, "Outdoors").
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real PX4 at ../shared/px4 (run with --include-ignored)"]
async fn outdoors_the_encoder_and_ekf2_on_gps_fly_the_paper_scenario() {
    let _one = FIRMWARE.lock().await;
    let (mut sitl, bridge) =
        slungload::demo::airframe_configs(Flavor::Px4, None, None, VehicleState::OutdoorGps)
            .unwrap();
    // What the demo flies outdoors without --config: config/px4_outdoor.toml's estimator.
    assert_eq!(bridge.controller.estimator.gain_per_s, [5.0; 3]);
    sitl.load_tracker.kind = slungload::sitl_server::config::LoadTrackerKind::CableAngle;
    let s = fly_with("px4 outdoors", 30.0, Ending::HandBack, |o| {
        o.flight.sitl = sitl;
        o.flight.bridge = bridge;
    })
    .await;
    common::assert_outdoor_flight(
        s.estimate_tracking_rms_m,
        &s.holds,
        &s.setpoint_steps,
        [2.0 * 1.06, 2.0 * 0.075],
    );
    // The receiver's slow error is in the EKF's position, and only there.
    assert!(s.vehicle_estimate.horizontal_position_rms_m > 0.05);
    assert_eq!(s.bridge.setpoint_rows, s.bridge.setpoints_sent);
    assert_eq!(s.bad_attitude_targets, 0);
}

/// The same flight with two busy loops on this 2-core machine: the lockstep waits for the bridge
/// (the companion gate), so the verdict is the idle machine's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real PX4 at ../shared/px4 (run with --include-ignored)"]
async fn the_px4_paper_flight_holds_on_a_loaded_machine() {
    let _one = FIRMWARE.lock().await;
    let _load = common::BusyLoops::start(2);
    let s = fly("px4 paper flight, loaded", 30.0, Ending::HandBack).await;
    common::assert_firmware_paper_flight(s.tracking_rms_m, &s.holds);
    assert_eq!(s.bad_attitude_targets, 0);
}

/// The load tracker is lost in OFFBOARD, or reports the load where it is not (0.5 m low: 1.7 m from
/// the vehicle on a 1.2 m cable). Either way the bridge holds (level, hover) for `hold_s`, then
/// stops streaming; PX4's own failsafe takes over after COM_OF_LOSS_T. When the state is good again
/// the bridge stays silent, so PX4 does not go back to OFFBOARD, until the operator re-arms it; then
/// PX4 does, by itself.
async fn a_bad_load_state_hands_to_px4s_failsafe(name: &str, fault: LoadFault) {
    let _one = FIRMWARE.lock().await;
    let s = fly(name, 10.0, Ending::LoadFault(fault)).await;
    let lost = s.tracker_lost.clone().unwrap();
    eprintln!("{name}: {lost:#?}");
    // The hold: level at hover thrust for hold_s (2 s), from when the state is bad (a stale load
    // after 0.2 s, a wrong one at once).
    assert!(lost.hold_setpoints > 50, "{lost:?}");
    assert!((lost.hold_s - 2.0).abs() < 0.3, "{lost:?}");
    assert!(
        lost.stream_stopped_after_s > 1.9 && lost.stream_stopped_after_s < 2.6,
        "{lost:?}"
    );
    // PX4's failsafe, COM_OF_LOSS_T (1 s) after the last setpoint, seen at the GCS link's 1 Hz.
    let left = lost.px4_left_offboard_after_s.unwrap();
    assert!(left > 0.8 && left < 2.5, "{lost:?}");
    assert_eq!(lost.px4_mode_after, "AUTO.RTL", "{lost:?}");
    // The promise: nothing flies until the operator acts.
    assert_eq!(lost.setpoints_before_rearm, 0, "{lost:?}");
    assert!(!lost.offboard_before_rearm, "{lost:?}");
    assert_eq!(s.bridge.stream_stops, 1);
    // And what PX4 does then: back to OFFBOARD by itself once the stream runs.
    assert!(lost.offboard_after_rearm_s.is_some(), "{lost:?}");
    assert_eq!(s.bad_attitude_targets, 0);
    // The operator at PX4's GCS link was told why, and that the stream stopped.
    let told = |start: &str| lost.px4_said.iter().any(|t| t.contains(start));
    let reason = match fault {
        LoadFault::Lost => "SL: hold: load state stale",
        LoadFault::Offset(_) => "SL: hold: load not a cable length away",
    };
    for text in [
        reason,
        "SL: stream stopped: ",
        "SL: MAV_CMD_USER_2 re-arms the bridge",
    ] {
        assert!(told(text), "{text} not told: {:?}", lost.px4_said);
    }
    if let LoadFault::Offset(_) = fault {
        // With what was measured: about 1.7 m (the load swings) on the 1.2 m cable.
        let measured = lost
            .px4_said
            .iter()
            .find_map(|t| {
                let (_, rest) = t.split_once("SL: load ")?;
                rest.strip_suffix(" m away, cable 1.20 m")?
                    .parse::<f64>()
                    .ok()
            })
            .unwrap_or_else(|| panic!("no measured distance told: {:?}", lost.px4_said));
        assert!(measured > 1.5 && measured < 1.9, "told {measured} m");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real PX4 at ../shared/px4 (run with --include-ignored)"]
async fn when_the_tracker_is_lost_px4s_failsafe_flies_and_the_bridge_waits_for_the_operator() {
    a_bad_load_state_hands_to_px4s_failsafe("px4 tracker lost", LoadFault::Lost).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real PX4 at ../shared/px4 (run with --include-ignored)"]
async fn when_the_load_is_not_a_cable_length_away_px4s_failsafe_flies() {
    // Down: a sideways error of 0.5 m leaves the load 1.3 m away, within the 0.3 m tolerance.
    let fault = LoadFault::Offset([0.0, 0.0, 0.5]);
    a_bad_load_state_hands_to_px4s_failsafe("px4 load misplaced", fault).await;
}

/// The load lifted by more than its weight, then shoved beyond the force estimate's bound, in
/// OFFBOARD. The lift slackens the cable and swings the load up over the vehicle: the bridge holds
/// the vehicle (the cable far from vertical, slack, or the load nearer than a cable length) and
/// flies again once the load hangs; the vehicle keeps its height. The shove freezes the admittance
/// filter (its bound lowered to 6 N for this flight), so the compliant target stands. PX4 stays in
/// OFFBOARD through both, since the stream never stops. (Without the cable-angle hold, this lift
/// had the bridge pull the vehicle down after the load: it lost 4.3 m and the load hit the ground.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real PX4 at ../shared/px4 (run with --include-ignored)"]
async fn when_the_load_is_lifted_and_shoved_the_bridge_holds_then_freezes_and_px4_stays_offboard() {
    let _one = FIRMWARE.lock().await;
    let s = fly("px4 load shoved", 12.0, Ending::Shoved).await;
    let shoved = s.shoved.expect("the shoves' figures");
    eprintln!("{shoved:#?}");
    let (_, first_hold_s, _) = shoved.lift_holds.first().expect("a hold for the lift");
    assert!(
        *first_hold_s < 1.0,
        "held {first_hold_s:.2} s after the lift"
    );
    // Once the load hangs again: at once, or after a second swing past 60° has held it again.
    let again = shoved.flew_again_after_lift_s.expect("flying again");
    assert!(again < 3.5, "flew again {again:.2} s after the lift");
    // The engaged controller pulls the vehicle down after the rising load until the cable passes
    // 60° from vertical; the hold, damped, then stops the descent.
    // (0.85-2.03 m over 9 flights: the swing's phase decides how long the pull lasts; without the
    // cable-angle hold, 4.3 m and the load on the ground.)
    assert!(
        shoved.height_lost_m < 2.5,
        "lost {:.2} m",
        shoved.height_lost_m
    );
    assert!(
        shoved.longest_setpoint_gap_s < 0.1,
        "the stream never stopped"
    );
    assert!(s.bridge.admittance_freezes >= 1);
    assert!(shoved.frozen_steps > 10 && shoved.frozen_s > 0.5);
    assert!(
        shoved.offset_moved_while_frozen_m < 1e-3,
        "p_des - p_ref moved {:.4} m while frozen",
        shoved.offset_moved_while_frozen_m
    );
    assert!(shoved.max_setpoint_tilt_deg <= 35.0 + 1e-6);
    assert_eq!(shoved.px4_modes, ["OFFBOARD"]);
    assert_eq!(s.bad_attitude_targets, 0);
    // The operator at the ground station was told, through PX4's forwarding.
    let told = |text: &str| s.statustexts.iter().any(|(_, t)| t == text);
    for text in [
        "SL: engaged, flying the load",
        "SL: hold over, flying the load",
        "SL: admittance frozen (force bound)",
        "SL: admittance released",
    ] {
        assert!(told(text), "{text} not seen: {:?}", s.statustexts);
    }
    assert!(
        s.statustexts
            .iter()
            .any(|(_, t)| t.starts_with("SL: hold: ")),
        "{:?}",
        s.statustexts
    );
}

/// With signing on, the bridge's setpoints go to PX4 signed, and PX4 (which has no signing code in
/// this build) flies them. The pilot's unsigned PARAM_SET, forwarded by PX4, is refused without an
/// answer. The same PARAM_SET signed with the bridge's key is not taken either: PX4 forwards a
/// signed frame with its signed flag but not its signature (`pass_message` copies the header and
/// payload only, mavlink_main.cpp:1251-1254), so the bridge drops it as badly signed. Signed tuning
/// needs a link to the bridge that does not pass through PX4.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real PX4 at ../shared/px4 (run with --include-ignored)"]
async fn with_signing_px4_flies_the_signed_setpoints_and_no_tuning_gets_through_px4() {
    let _one = FIRMWARE.lock().await;
    let signing = Signing {
        key_hex: None,
        passphrase: Some("slungload px4".into()),
        link_id: 3,
    };
    let sign = |o: &mut Px4DemoOptions| o.signing = Some(signing);
    let s = fly_with("px4 signed", 10.0, Ending::HandBack, sign).await;
    assert_eq!(s.unsigned_tuning_answered, Some(None));
    // The unsigned PARAM_SET and the unsigned position target.
    assert_eq!(s.bridge.unsigned_refused, 2, "{:?}", s.bridge);
    assert_eq!(s.bridge.targets_refused, 0);
    assert_eq!(
        s.tuned_over_px4, None,
        "a signature survived PX4's forwarding"
    );
    assert!(s.bridge.engaged_once);
    assert!(s.tracking_rms_m < 0.2, "tracking {}", s.tracking_rms_m);
    assert_eq!(s.bad_attitude_targets, 0);
    let offboard_s: f64 = s
        .px4_modes
        .windows(2)
        .filter(|w| w[0].1 == "OFFBOARD")
        .map(|w| w[1].0 - w[0].0)
        .sum();
    assert!(offboard_s > 10.0, "{:?}", s.px4_modes);
}

/// A load tracker on a clock of its own (a motion-capture PC whose clock is 1000 s ahead of PX4's),
/// on a link of its own: the bridge synchronizes with both by TIMESYNC, refuses the tracker's
/// samples until it has, and then flies the paper flight within its bounds on the mapped stamps.
/// (The bridge's TIMESYNC requests for the tracker must go on the tracker's link: sent on the
/// autopilot's, they never reach it, and it never synchronizes.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real PX4 at ../shared/px4 (run with --include-ignored)"]
async fn a_tracker_on_its_own_clock_is_mapped_onto_px4s_and_the_flight_holds() {
    let _one = FIRMWARE.lock().await;
    // TIMESYNC measures both clocks against the bridge's wall clock, so the lockstep must run at a
    // steady rate: at 10x, where the gate's waits make the rate jump, one run on a fresh machine
    // mapped the stamps far enough off to fly 0.68 m from the target. At 2x it holds.
    let own = |o: &mut Px4DemoOptions| {
        o.tracker_own_clock_s = Some(1000.0);
        o.speedup = 2.0;
    };
    let s = fly_with("px4 own-clock tracker", 30.0, Ending::HandBack, own).await;
    common::assert_firmware_paper_flight(s.tracking_rms_m, &s.holds);
    // The samples before both clocks were measured were refused (the bridge, passive then, held
    // the vehicle for want of a load state), and the NaN one.
    assert!(s.bridge.rejected_states > 1, "{:?}", s.bridge);
    assert!(s.bridge.engaged_once);
    assert_eq!(s.bridge.stream_stops, 0);
    assert_eq!(s.bad_attitude_targets, 0);
}
