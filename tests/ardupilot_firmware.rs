//! The bridge flies the real ArduCopter SITL firmware, which flies our plant through its JSON physics
//! interface in lockstep: the whole demo flight (EKF, GUIDED, arm, takeoff, hover-thrust measurement,
//! hand-over, the paper scenario with its pushes, LAND), measured on the plant's ground truth.
//!
//! Each test needs the firmware at ../shared/ardupilot/arducopter (or
//! `$SLUNGLOAD_SHARED_DIR/ardupilot/arducopter`; docs/ardupilot.md, "Building the firmware", says how
//! to build it), so each is `#[ignore]`d: `cargo test` lists them as ignored, and with
//! `--include-ignored` (README's test command, CI's) each runs and fails, saying what is missing,
//! without the firmware.

mod common;

use slungload::ardupilot_json::demo::{self, Ending, FirmwareDemoOptions, FirmwareDemoSummary};
use slungload::ardupilot_json::firmware;
use slungload::demo::Flight;
use slungload::sitl_server::config::{LoadTrackerKind, VehicleState};
use slungload_sitl::stock::Flavor;
use std::time::Instant;
use tokio::sync::Mutex;

/// One firmware at a time: each takes a core, and the flights are timed in sim time.
static FIRMWARE: Mutex<()> = Mutex::const_new(());

#[derive(Debug, serde::Deserialize)]
struct SetpointRow {
    q_w: f64,
    q_x: f64,
    q_y: f64,
    q_z: f64,
    thrust_normalized: f64,
}

/// The firmware, or a failure that says what is missing.
fn required_firmware(test: &str) -> std::path::PathBuf {
    let path = common::shared_dir().join("ardupilot/arducopter");
    common::required_firmware(test, firmware::resolve(Some(&path)))
}

/// The paper flight on the firmware.
async fn paper_flight(name: &str) -> (FirmwareDemoSummary, tempfile::TempDir) {
    fly(name, Flight::paper(Flavor::Ardupilot).unwrap(), 30.0).await
}

/// `flight` on the firmware for `fly_s` after the pushes start.
async fn fly(name: &str, flight: Flight, fly_s: f64) -> (FirmwareDemoSummary, tempfile::TempDir) {
    let firmware = required_firmware(name);
    let speedup = 10.0;
    let out = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let s = demo::run(FirmwareDemoOptions {
        firmware,
        speedup,
        out: out.path().to_path_buf(),
        fly_s,
        ending: Ending::Land,
        flight,
    })
    .await
    .unwrap();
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
    (s, out)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real ArduCopter at ../shared/ardupilot/arducopter (run with --include-ignored)"]
async fn the_bridge_flies_the_paper_scenario_on_the_ardupilot_firmware() {
    let _one = FIRMWARE.lock().await;
    let (s, out) = paper_flight("ardupilot paper flight").await;
    common::assert_firmware_paper_flight(s.tracking_rms_m, &s.holds);
    // The thrust calibration from the firmware's own hover: the plant's rotors make 60 N in all, and
    // the firmware scales its command by its air-density compensation (a few per cent at 488 m).
    assert!(
        (s.calibrated_max_thrust_n / 60.0 - 1.0).abs() < 0.1,
        "calibrated {} N for 60 N of rotors",
        s.calibrated_max_thrust_n
    );
    // Lockstep: every packet answered once, none lost.
    assert_eq!(s.physics.bad_packets, 0);
    assert_eq!(s.physics.missed_frames, 0);
    // The load tracker's clock is the firmware's.
    assert!(
        s.clock_offset_s.abs() < 0.2,
        "clock offset {}",
        s.clock_offset_s
    );
    // Every setpoint logged and sane; the bridge went passive on the pilot's LAND and stayed so.
    let rows: Vec<SetpointRow> = csv::Reader::from_path(out.path().join("bridge/setpoints.csv"))
        .unwrap()
        .deserialize()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(rows.len() as u64, s.bridge.setpoints_sent);
    for r in &rows {
        let norm = (r.q_w * r.q_w + r.q_x * r.q_x + r.q_y * r.q_y + r.q_z * r.q_z).sqrt();
        assert!((norm - 1.0).abs() < 1e-6 && (0.0..=1.0).contains(&r.thrust_normalized));
    }
    assert!(s.bridge.engaged_once);
    assert_eq!(s.bridge.disengagements, 1);
    assert_eq!(s.bridge.rejected_steps, 0);
}

/// The same flight with two busy loops on this 2-core machine: the lockstep waits for the bridge
/// (the companion gate), and the bridge takes the firmware's time from its stamps, not from its
/// wall clock (`autopilot_clock = "lockstep"`), so the verdict is the idle machine's.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real ArduCopter at ../shared/ardupilot/arducopter (run with --include-ignored)"]
async fn the_ardupilot_paper_flight_holds_on_a_loaded_machine() {
    let _one = FIRMWARE.lock().await;
    let _load = common::BusyLoops::start(2);
    let (s, _out) = paper_flight("ardupilot paper flight, loaded").await;
    common::assert_firmware_paper_flight(s.tracking_rms_m, &s.holds);
    assert_eq!(s.physics.bad_packets, 0);
}

/// A steady 5 m/s wind (config/windy_hover.toml without its turbulence) on the real ArduCopter: the
/// bridge learns the drag as wind and compensates it, so the load holds its reference instead of
/// yielding 0.29 m downwind as to a push (measured 0.049-0.062 m, the flight's own tracking).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real ArduCopter at ../shared/ardupilot/arducopter (run with --include-ignored)"]
async fn in_a_steady_wind_the_load_holds_its_reference_on_ardupilot() {
    let _one = FIRMWARE.lock().await;
    let scenario = common::steady_wind_scenario();
    let (sitl, bridge) = slungload::demo::airframe_configs(
        Flavor::Ardupilot,
        scenario.path().to_str(),
        None,
        slungload::sitl_server::config::VehicleState::Exact,
    )
    .unwrap();
    let stiffness_npm = bridge.controller.admittance.stiffness_npm[0];
    let flight = Flight {
        sitl,
        bridge,
        bridge_command: None,
        live: None,
    };
    let (s, _out) = fly("ardupilot steady wind", flight, 20.0).await;
    common::assert_holds_in_steady_wind(s.reference_offset_rms_m, s.tracking_rms_m, stiffness_npm);
    assert_eq!(s.bridge.setpoint_rows, s.bridge.setpoints_sent);
}

/// Outdoors on the real ArduCopter: the hook encoder senses the load, and EKF3 gives the vehicle's
/// state from the firmware's own GPS simulation set to config/sitl.toml's receiver, the receiver's
/// horizontal error and the vibrating IMU. The setpoints move from one to the next at most twice as
/// much as with motion capture on ArduCopter (2.58 deg and 0.188 N RMS measured, README's table).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real ArduCopter at ../shared/ardupilot/arducopter (run with --include-ignored)"]
async fn outdoors_the_encoder_and_ekf3_on_gps_fly_the_paper_scenario() {
    let _one = FIRMWARE.lock().await;
    let mut flight = Flight::paper(Flavor::Ardupilot).unwrap();
    flight.sitl.load_tracker.kind = LoadTrackerKind::CableAngle;
    flight.sitl.set_vehicle_state(VehicleState::OutdoorGps);
    let (s, _out) = fly("ardupilot outdoors", flight, 30.0).await;
    common::assert_outdoor_flight(
        s.estimate_tracking_rms_m,
        &s.holds,
        &s.setpoint_steps,
        [2.0 * 2.58, 2.0 * 0.188],
    );
    assert!(s.vehicle_estimate.horizontal_position_rms_m > 0.05);
    assert_eq!(s.bridge.setpoint_rows, s.bridge.setpoints_sent);
}

/// The companion is lost in GUIDED: after GUID_TIMEOUT (3 s) the firmware levels the vehicle and
/// holds its height, in GUIDED, until the pilot lands. Until then it flies the last setpoint, so
/// the height drifts some first; the two are bounded apart.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
#[ignore = "needs the real ArduCopter at ../shared/ardupilot/arducopter (run with --include-ignored)"]
async fn when_the_bridge_stops_the_firmware_levels_and_holds_height() {
    let firmware = required_firmware("when_the_bridge_stops_the_firmware_levels_and_holds_height");
    let _one = FIRMWARE.lock().await;
    let out = tempfile::tempdir().unwrap();
    let s = demo::run(FirmwareDemoOptions {
        firmware,
        speedup: 10.0,
        out: out.path().to_path_buf(),
        fly_s: 6.0,
        ending: Ending::CompanionLost,
        flight: Flight::paper(Flavor::Ardupilot).unwrap(),
    })
    .await
    .unwrap();
    let lost = s.companion_lost.unwrap();
    eprintln!("companion lost: {lost:?}");
    assert!(lost.stayed_in_guided, "{lost:?}");
    // Before it levels, the firmware flies the last setpoint for GUID_TIMEOUT: 1 m in 3 s is a
    // thrust 2 % off hover, which the load's swing at that instant can ask for.
    assert!(lost.drift_before_level_m < 2.0, "{lost:?}");
    assert!(lost.height_change_after_level_m < 0.5, "{lost:?}");
    assert!(lost.tilt_after_deg < 5.0, "{lost:?}");
    // The bridge stopped streaming, so it never saw the LAND: no disengagement.
    assert_eq!(s.bridge.disengagements, 0);
}
