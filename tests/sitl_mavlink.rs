//! The SITL vehicle flown over real loopback UDP by a client built on the `mavlink` crate, as a
//! companion would fly PX4 SITL or ArduPilot SITL.

mod common;

use common::{Client, Sitl, HOVER_THRUST};
use slungload::sitl_server::modes::custom_mode;
use slungload::wire::modes::{copter, px4};
use slungload::wire::{self, dialect::*, MavMessage};
use slungload_sitl::stock::{Flavor, Mode};
use std::sync::atomic::Ordering;
use std::time::Duration;

const WAIT: Duration = Duration::from_secs(30);
const NO_PARAMS: [f32; 7] = [0.0; 7];

fn arm() -> [f32; 7] {
    [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_flight_arm_takeoff_offboard_failsafe_land() {
    let sitl = Sitl::start(|_| {}).await;
    let mut c = Client::connect(sitl.offboard).await;
    c.until("a PX4 heartbeat", WAIT, |h| {
        h.heartbeat
            .as_ref()
            .is_some_and(|hb| hb.autopilot == MavAutopilot::MAV_AUTOPILOT_PX4)
    })
    .await;
    let hb = c.heard.heartbeat.as_ref().unwrap();
    assert_eq!(hb.mavtype, MavType::MAV_TYPE_QUADROTOR);
    assert!(hb
        .base_mode
        .contains(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED));

    // Arm and take off in the stock mode.
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm())
            .await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let mut takeoff = NO_PARAMS;
    takeoff[6] = f32::NAN; // default altitude (MIS_TAKEOFF_ALT 2.5 m)
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_NAV_TAKEOFF, takeoff).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    c.until("takeoff complete, in AUTO.LOITER", WAIT, |h| {
        h.heartbeat
            .as_ref()
            .is_some_and(|hb| hb.custom_mode == px4::HOLD)
            && h.position.as_ref().is_some_and(|p| p.z < -2.0)
    })
    .await;
    assert!(c.armed());
    // EXTENDED_SYS_STATE streams at 5 Hz, the heartbeat at 1 Hz: either may be the first to tell.
    c.until("landed state IN_AIR", WAIT, |h| {
        h.landed == Some(MavLandedState::MAV_LANDED_STATE_IN_AIR)
    })
    .await;

    // OFFBOARD without a stream is denied.
    let offboard = px4::set_mode_params(px4::OFFBOARD);
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_DO_SET_MODE, offboard).await,
        MavResult::MAV_RESULT_DENIED
    );
    // Still denied after 0.5 s of streaming at 50 Hz.
    let start = c.heard.time_boot_ms;
    c.stream_until(HOVER_THRUST, 20, WAIT, |h| h.time_boot_ms > start + 500)
        .await;
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_DO_SET_MODE, offboard).await,
        MavResult::MAV_RESULT_DENIED
    );
    // Accepted once the stream has run for more than 1 s.
    c.stream_until(HOVER_THRUST, 20, WAIT, |h| h.time_boot_ms > start + 1200)
        .await;
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_DO_SET_MODE, offboard).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let engaged = c.heard.time_boot_ms;
    c.stream_until(HOVER_THRUST, 20, WAIT, |h| {
        h.time_boot_ms > engaged + 2000
            && h.heartbeat
                .as_ref()
                .is_some_and(|hb| hb.custom_mode == custom_mode(Flavor::Px4, Mode::External))
    })
    .await;
    let altitude = c.altitude_m();
    assert!(
        altitude > 1.5,
        "hover thrust on a level attitude keeps it up: {altitude} m"
    );

    // Stop streaming: as the real PX4, "Failsafe activated" after COM_OF_LOSS_T (+ 0.2 s), then
    // AUTO.RTL (Position needs RC) with the system status CRITICAL.
    let stopped = c.heard.time_boot_ms;
    c.until("offboard-loss failsafe", WAIT, |h| {
        h.texts
            .iter()
            .any(|(_, t)| t.contains("Failsafe activated"))
    })
    .await;
    let (failsafe_at, _) = c
        .heard
        .texts
        .iter()
        .find(|(_, t)| t.contains("Failsafe activated"))
        .cloned()
        .unwrap();
    let delay_s = (failsafe_at - stopped) as f64 / 1e3;
    assert!(delay_s <= 1.0 + 0.2, "failsafe after {delay_s} s");
    assert!(delay_s >= 0.9, "failsafe too early: {delay_s} s");
    c.until("AUTO.RTL after the failsafe", WAIT, |h| {
        h.heartbeat.as_ref().is_some_and(|hb| {
            hb.custom_mode == px4::RTL && hb.system_status == MavState::MAV_STATE_CRITICAL
        })
    })
    .await;
    // The stream comes back, and PX4 flies OFFBOARD again by itself: it kept OFFBOARD as the mode
    // the operator chose.
    c.stream_until(HOVER_THRUST, 20, WAIT, |h| {
        h.heartbeat
            .as_ref()
            .is_some_and(|hb| hb.custom_mode == custom_mode(Flavor::Px4, Mode::External))
    })
    .await;
    // The operator hands back; then the stream may stop with no failsafe.
    let hold = px4::set_mode_params(px4::HOLD);
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_DO_SET_MODE, hold).await,
        MavResult::MAV_RESULT_ACCEPTED
    );

    // Land: on the ground and disarmed.
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_NAV_LAND, NO_PARAMS).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    c.until("landed and disarmed", Duration::from_secs(60), |h| {
        h.landed == Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
            && h.heartbeat.as_ref().is_some_and(|hb| {
                !hb.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
            })
    })
    .await;
    assert!(c.altitude_m() < 0.1);
    let report = sitl.stop().await;
    assert!(report.accepted_setpoints > 100);
    assert_eq!(report.rejected_setpoints, 0);
}

/// A PX4-flavour SITL's vehicle armed, at takeoff altitude, and in OFFBOARD on a hover stream.
async fn airborne_in_offboard(sitl: &Sitl) -> Client {
    let mut c = Client::connect(sitl.offboard).await;
    c.until("heartbeat", WAIT, |h| h.heartbeat.is_some()).await;
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm())
            .await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let mut takeoff = NO_PARAMS;
    takeoff[6] = f32::NAN;
    c.command(1, MavCmd::MAV_CMD_NAV_TAKEOFF, takeoff).await;
    c.until("in the air", WAIT, |h| {
        h.position.as_ref().is_some_and(|p| p.z < -2.0)
    })
    .await;
    let start = c.heard.time_boot_ms;
    c.stream_until(HOVER_THRUST, 20, WAIT, |h| h.time_boot_ms > start + 1200)
        .await;
    let offboard = px4::set_mode_params(px4::OFFBOARD);
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_DO_SET_MODE, offboard).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    c
}

/// ArduPilot: GUIDED, arm, NAV_TAKEOFF to 3 m (relative, as ArduPilot takes it), and wait there.
async fn guided_takeoff_to_3_m(c: &mut Client) {
    let guided = copter::set_mode_params(copter::GUIDED);
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_DO_SET_MODE, guided).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm())
            .await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let mut takeoff = NO_PARAMS;
    takeoff[6] = 3.0;
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_NAV_TAKEOFF, takeoff).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    c.until("at 3 m", WAIT, |h| {
        h.position.as_ref().is_some_and(|p| p.z < -2.6)
    })
    .await;
}

/// PX4 #27622: setpoints with THROTTLE_IGNORE must not keep OFFBOARD alive while the vehicle falls.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_throttle_ignore_does_not_keep_offboard_alive() {
    let sitl = Sitl::start(|_| {}).await;
    let mut c = airborne_in_offboard(&sitl).await;
    // Now only THROTTLE_IGNORE setpoints.
    let switched = c.heard.time_boot_ms;
    let mut last = 0;
    while !c
        .heard
        .texts
        .iter()
        .any(|(_, t)| t.contains("Failsafe activated"))
    {
        assert!(
            c.heard.time_boot_ms < switched + 3000,
            "offboard stayed alive on THROTTLE_IGNORE setpoints"
        );
        if c.heard.time_boot_ms >= last + 20 {
            last = c.heard.time_boot_ms;
            let mut m = Client::level_setpoint(0.0, last);
            if let MavMessage::SET_ATTITUDE_TARGET(ref mut d) = m {
                d.type_mask |= AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE;
            }
            c.send(&m).await;
        }
        c.pump(Duration::from_millis(5)).await;
    }
    assert!(sitl.counters.rejected_setpoints.load(Ordering::Relaxed) > 10);
    assert!(c
        .heard
        .texts
        .iter()
        .any(|(_, t)| t.contains("thrust ignored")));
    sitl.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_flight_in_guided_with_guid_options_and_timeout() {
    let sitl = Sitl::start(|c| c.flavor = Flavor::Ardupilot).await;
    let mut c = Client::connect(sitl.gcs).await;
    c.until("an ArduPilot heartbeat", WAIT, |h| {
        h.heartbeat
            .as_ref()
            .is_some_and(|hb| hb.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA)
    })
    .await;
    assert_eq!(
        c.custom_mode(),
        Some(copter::STABILIZE),
        "boots in STABILIZE"
    );

    // GUID_OPTIONS over the parameter protocol.
    c.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: 8.0,
        target_system: 1,
        target_component: 1,
        param_id: "GUID_OPTIONS".into(),
        param_type: MavParamType::MAV_PARAM_TYPE_INT32,
    }))
    .await;
    c.until("GUID_OPTIONS = 8", WAIT, |h| {
        h.params
            .iter()
            .any(|p| wire::text(&p.param_id) == "GUID_OPTIONS" && p.param_value == 8.0)
    })
    .await;

    guided_takeoff_to_3_m(&mut c).await;
    assert_eq!(c.custom_mode(), Some(copter::GUIDED), "GUIDED throughout");

    // Attitude targets with thrust as thrust (GUID_OPTIONS bit 3): hover thrust holds height.
    let start = c.heard.time_boot_ms;
    let z0 = c.heard.position.as_ref().unwrap().z;
    c.stream_until(HOVER_THRUST, 20, WAIT, |h| h.time_boot_ms > start + 2000)
        .await;
    let dz = (c.heard.position.as_ref().unwrap().z - z0).abs();
    assert!(dz < 1.0, "hover thrust drifted {dz} m in 2 s");
    // Less than hover thrust makes it sink: proof the value is a thrust (0.4 as a climb rate would
    // also sink, but 0.4 of 60 N against 29.4 N of weight accelerates it down at 1.8 m/s^2).
    let sink_start = c.heard.time_boot_ms;
    let z1 = c.heard.position.as_ref().unwrap().z;
    c.stream_until(0.4, 20, WAIT, |h| h.time_boot_ms > sink_start + 500)
        .await;
    let sunk = c.heard.position.as_ref().unwrap().z - z1;
    assert!(sunk > 0.1, "0.4 thrust must sink: {sunk} m");
    // Brake with more than hover thrust, then hover.
    let brake = c.heard.time_boot_ms;
    c.stream_until(0.6, 20, WAIT, |h| h.time_boot_ms > brake + 400)
        .await;
    let recover = c.heard.time_boot_ms;
    c.stream_until(HOVER_THRUST, 20, WAIT, |h| h.time_boot_ms > recover + 1000)
        .await;

    // Stop the targets: after GUID_TIMEOUT (3 s) it levels and holds altitude, still in GUIDED.
    let stopped = c.heard.time_boot_ms;
    c.until("GUID_TIMEOUT passed", WAIT, |h| {
        h.time_boot_ms > stopped + 3500
    })
    .await;
    let z_hold = c.heard.position.as_ref().unwrap().z;
    c.until("holding", WAIT, |h| h.time_boot_ms > stopped + 6500)
        .await;
    assert!(
        (c.heard.position.as_ref().unwrap().z - z_hold).abs() < 0.5,
        "altitude hold after GUID_TIMEOUT"
    );
    assert_eq!(c.custom_mode(), Some(copter::GUIDED));

    // LAND (mode 9) lands and disarms.
    assert_eq!(
        c.command(
            1,
            MavCmd::MAV_CMD_DO_SET_MODE,
            copter::set_mode_params(copter::LAND)
        )
        .await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    c.until("landed and disarmed", Duration::from_secs(60), |h| {
        h.landed == Some(MavLandedState::MAV_LANDED_STATE_ON_GROUND)
            && !h.heartbeat.as_ref().is_some_and(|hb| {
                hb.base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
            })
    })
    .await;
    sitl.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn telemetry_streams_intervals_params_timesync_load_tracker_and_truth_log() {
    let logs = tempfile::tempdir().unwrap();
    let log_dir = logs.path().to_path_buf();
    let sitl = Sitl::start(move |c| c.log_dir = Some(log_dir)).await;
    let mut c = Client::connect(sitl.offboard).await;
    c.until("heartbeat", WAIT, |h| h.heartbeat.is_some()).await;
    // The load tracker: component 25, ODOMETRY of the load at 100 Hz of sim time.
    let t0 = c.heard.time_boot_ms;
    c.until("a second of sim time", WAIT, |h| h.time_boot_ms > t0 + 1000)
        .await;
    let n = c
        .heard
        .load_odometry
        .iter()
        .filter(|(comp, o)| {
            *comp == 25
                && o.time_usec / 1000 > t0 as u64 + 100
                && o.time_usec / 1000 <= t0 as u64 + 900
        })
        .count();
    assert!(
        (75..=85).contains(&n),
        "load tracker sent {n} ODOMETRY in 0.8 s"
    );
    let (_, o) = c.heard.load_odometry.last().unwrap();
    assert_eq!(o.frame_id, MavFrame::MAV_FRAME_LOCAL_NED);
    assert!(
        (o.x - 0.3).abs() < 1e-3 && o.z.abs() < 1e-3,
        "the load lies 0.3 m north on the ground"
    );

    // ATTITUDE at 100 Hz by default; SET_MESSAGE_INTERVAL makes it 10 Hz.
    let interval = [30.0, 100_000.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, interval)
            .await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let t1 = c.heard.time_boot_ms;
    c.heard.attitude_times.clear();
    c.until("2 s of sim time", WAIT, |h| h.time_boot_ms > t1 + 2000)
        .await;
    let n = c.heard.attitude_times.len();
    assert!((18..=22).contains(&n), "{n} ATTITUDE in 2 s at 10 Hz");
    // As on PX4, HEARTBEAT's interval is not to be set (docs/px4.md): its mode changes come by
    // CURRENT_MODE, whose request is taken.
    let heartbeat = [0.0, 10_000.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, heartbeat)
            .await,
        MavResult::MAV_RESULT_FAILED
    );
    let current_mode = [436.0, 10_000.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, current_mode)
            .await,
        MavResult::MAV_RESULT_ACCEPTED
    );

    // REQUEST_MESSAGE for HOME_POSITION; unsupported command.
    assert_eq!(
        c.command(
            1,
            MavCmd::MAV_CMD_REQUEST_MESSAGE,
            [242.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        )
        .await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    c.until("HOME_POSITION", WAIT, |h| h.home.is_some()).await;
    assert_eq!(c.heard.home.as_ref().unwrap().latitude, 473_977_420);
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_DO_SET_SERVO, NO_PARAMS).await,
        MavResult::MAV_RESULT_UNSUPPORTED
    );

    // Parameters and TIMESYNC.
    c.send(&MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 1,
    }))
    .await;
    c.until("COM_OF_LOSS_T", WAIT, |h| {
        h.params
            .iter()
            .any(|p| wire::text(&p.param_id) == "COM_OF_LOSS_T" && p.param_value == 1.0)
    })
    .await;
    c.send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: 0,
        ts1: 12345,
        target_system: 1,
        target_component: 1,
    }))
    .await;
    c.until("TIMESYNC reply", WAIT, |h| {
        h.timesync
            .as_ref()
            .is_some_and(|t| t.ts1 == 12345 && t.tc1 > 0)
    })
    .await;
    let tc1_ms = c.heard.timesync.as_ref().unwrap().tc1 / 1_000_000;
    assert!(
        (tc1_ms - i64::from(c.heard.time_boot_ms)).abs() < 100,
        "TIMESYNC is in sim time"
    );

    // A push on the load, through the load tracker component: 2 N north for 1 s.
    let push = [2.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
    let push_sent_s = f64::from(c.heard.time_boot_ms) / 1e3;
    assert_eq!(
        c.command(25, MavCmd::MAV_CMD_USER_1, push).await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let push_acked_s = f64::from(c.heard.time_boot_ms) / 1e3;
    c.until("half a second of the push", WAIT, |h| {
        f64::from(h.time_boot_ms) / 1e3 > push_acked_s + 0.5
    })
    .await;
    let report = sitl.stop().await;

    // The truth log: a row every 10 ms of sim time (truth_rate_hz 100) up to where the SITL
    // stopped, the load lying 0.3 m north, and the push in its true force from when it was taken.
    let truth = slungload::output::read_state_csv(&logs.path().join("state.csv")).unwrap();
    assert!(truth.len() > 100, "{} truth rows", truth.len());
    for w in truth.windows(2) {
        let dt = w[1].t - w[0].t;
        assert!((0.005..0.015).contains(&dt), "truth rows {dt} s apart");
    }
    let last = truth.last().unwrap().t;
    assert!(
        (last - report.sim_time_s).abs() < 0.05,
        "truth logged to {last} s of {} s",
        report.sim_time_s
    );
    assert!((truth[0].p_l_x - truth[0].p_v_x - 0.3).abs() < 0.01);
    let force = |r: &slungload::record::Row| [r.f_ext_x, r.f_ext_y, r.f_ext_z];
    let pushed_at = truth
        .iter()
        .find(|r| force(r) != [Some(0.0); 3])
        .expect("the push in the truth log")
        .t;
    // From when the command was sent to a little after its ack was heard (the client's clock is the
    // last ATTITUDE it read, some tens of ms of sim time behind the SITL's at 10x).
    assert!(
        pushed_at >= push_sent_s && pushed_at < push_acked_s + 0.2,
        "pushed at {pushed_at} s, the command sent at {push_sent_s} s and acked by {push_acked_s} s"
    );
    let pushed: Vec<_> = truth
        .iter()
        .filter(|r| r.t >= pushed_at && r.t < pushed_at + 0.25)
        .collect();
    assert!(pushed.len() >= 20, "{} rows of the push", pushed.len());
    for r in pushed {
        assert_eq!(
            force(r),
            [Some(2.0), Some(0.0), Some(0.0)],
            "the push at {}",
            r.t
        );
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_input_is_dropped_counted_and_the_sitl_keeps_running() {
    let sitl = Sitl::start(|_| {}).await;
    let mut c = Client::connect(sitl.offboard).await;
    c.until("heartbeat", WAIT, |h| h.heartbeat.is_some()).await;

    // Noise, a truncated frame, and a frame with a corrupted CRC.
    c.send_raw(&[0xde, 0xad, 0xbe, 0xef]).await;
    let good = wire::encode(&wire::header(255, 190, 1), &Client::level_setpoint(0.5, 0));
    c.send_raw(&good[..good.len() / 2]).await;
    let mut corrupt = good.clone();
    corrupt[12] ^= 0x55;
    c.send_raw(&corrupt).await;
    // An unknown message id: a valid frame whose id byte is changed (its CRC no longer checks).
    let mut unknown = good.clone();
    unknown[7] = 0xEE;
    c.send_raw(&unknown).await;
    // A command for another system: no answer.
    let before_acks = c.heard.acks.len();
    c.send(&MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        target_system: 42,
        target_component: 1,
        ..Default::default()
    }))
    .await;
    // NaN in a setpoint, and a quaternion off unit length.
    let mut nan = Client::level_setpoint(f32::NAN, 0);
    c.send(&nan).await;
    if let MavMessage::SET_ATTITUDE_TARGET(ref mut d) = nan {
        d.thrust = 0.5;
        d.q = [0.9, 0.0, 0.0, 0.0];
    }
    c.send(&nan).await;

    let t = c.heard.time_boot_ms;
    c.until("half a second more of heartbeats and attitude", WAIT, |h| {
        h.time_boot_ms > t + 500
    })
    .await;
    assert_eq!(
        c.heard.acks.len(),
        before_acks,
        "a command for system 42 must not be answered"
    );
    assert!(!c.armed(), "and must not arm us");
    assert!(
        c.heard.texts.iter().any(|(_, t)| t.contains("NaN")),
        "{:?}",
        c.heard.texts
    );
    let k = &sitl.counters;
    assert!(
        k.garbage_bytes.load(Ordering::Relaxed) >= (4 + good.len() / 2 + 2 * good.len()) as u64,
        "garbage {}",
        k.garbage_bytes.load(Ordering::Relaxed)
    );
    assert_eq!(k.wrong_target.load(Ordering::Relaxed), 1);
    assert_eq!(k.rejected_setpoints.load(Ordering::Relaxed), 2);
    // Still answering.
    assert_eq!(
        c.command(1, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm())
            .await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let report = sitl.stop().await;
    assert_eq!(report.rejected_setpoints, 2);
}

/// Two SITLs in one process, as PX4's `-i`: each on its own sockets with its own system id (1 + the
/// instance), both running at once, and what one is told does not reach the other.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_instances_side_by_side() {
    let a = Sitl::start(|c| c.instance = 0).await;
    let b = Sitl::start(|c| c.instance = 1).await;
    assert_ne!(a.offboard, b.offboard);
    assert_ne!(a.gcs, b.gcs);
    let mut ca = Client::connect(a.offboard).await;
    let mut cb = Client::connect(b.offboard).await;
    ca.until("heartbeat a", WAIT, |h| h.heartbeat.is_some())
        .await;
    cb.until("heartbeat b", WAIT, |h| h.heartbeat.is_some())
        .await;
    assert_eq!(ca.heard.system_id, Some(1), "instance 0 is system 1");
    assert_eq!(cb.heard.system_id, Some(2), "instance 1 is system 2");
    // Side by side: each one's clock goes on while the other's does.
    for _ in 0..2 {
        let (ta, tb) = (ca.heard.time_boot_ms, cb.heard.time_boot_ms);
        ca.until("a's clock", WAIT, |h| h.time_boot_ms > ta + 200)
            .await;
        cb.until("b's clock", WAIT, |h| h.time_boot_ms > tb + 200)
            .await;
    }
    // Arm instance 0 (system 1): instance 1 stays disarmed.
    assert_eq!(
        ca.command(1, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm())
            .await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    ca.until("a armed", WAIT, |h| {
        h.heartbeat.as_ref().is_some_and(|hb| {
            hb.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
        })
    })
    .await;
    let tb = cb.heard.time_boot_ms;
    cb.until("b's heartbeats after a armed", WAIT, |h| {
        h.time_boot_ms > tb + 1500
    })
    .await;
    assert!(!cb.armed(), "arming instance 0 armed instance 1");
    let (ra, rb) = (a.stop().await, b.stop().await);
    assert_eq!(rb.commands, 0, "{rb:?}");
    assert!(ra.commands >= 1, "{ra:?}");
}

/// PX4: ATTITUDE_IGNORE means rate control; the body rates are then the command.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn px4_attitude_ignore_is_rate_control() {
    let sitl = Sitl::start(|_| {}).await;
    let mut c = airborne_in_offboard(&sitl).await;
    // Roll at 0.5 rad/s for 0.4 s of sim time: about 0.2 rad of roll.
    let t0 = c.heard.time_boot_ms;
    let mut last = 0;
    while c.heard.time_boot_ms < t0 + 400 {
        if c.heard.time_boot_ms >= last + 10 {
            last = c.heard.time_boot_ms;
            c.send(&MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                time_boot_ms: last,
                q: [1.0, 0.0, 0.0, 0.0],
                body_roll_rate: 0.5,
                thrust: HOVER_THRUST,
                target_system: 1,
                target_component: 1,
                type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
                ..Default::default()
            }))
            .await;
        }
        c.pump(Duration::from_millis(5)).await;
    }
    let roll = c.heard.roll_rad;
    assert!(
        (0.12..0.28).contains(&roll),
        "rate control: roll {roll} rad after 0.4 s at 0.5 rad/s"
    );
    sitl.stop().await;
}

/// ArduPilot without GUID_OPTIONS bit 3: thrust is a climb rate, 0.5 holds height, 0.9 climbs.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_thrust_is_a_climb_rate_by_default() {
    let sitl = Sitl::start(|c| c.flavor = Flavor::Ardupilot).await;
    let mut c = Client::connect(sitl.gcs).await;
    c.until("heartbeat", WAIT, |h| h.heartbeat.is_some()).await;
    guided_takeoff_to_3_m(&mut c).await;
    let t0 = c.heard.time_boot_ms;
    c.stream_until(0.5, 20, WAIT, |h| h.time_boot_ms > t0 + 1000)
        .await;
    let z_hold = c.heard.position.as_ref().unwrap().z;
    let t1 = c.heard.time_boot_ms;
    c.stream_until(0.5, 20, WAIT, |h| h.time_boot_ms > t1 + 1500)
        .await;
    let drift = (c.heard.position.as_ref().unwrap().z - z_hold).abs();
    assert!(
        drift < 0.3,
        "0.5 is a climb rate of zero: drifted {drift} m"
    );
    let t2 = c.heard.time_boot_ms;
    c.stream_until(0.9, 20, WAIT, |h| h.time_boot_ms > t2 + 2000)
        .await;
    let climbed = z_hold - c.heard.position.as_ref().unwrap().z;
    // 0.9 is 80 % of the climb speed (1.5 m/s): about 2.4 m in 2 s, less the time to accelerate.
    assert!((1.5..3.0).contains(&climbed), "climbed {climbed} m");
    sitl.stop().await;
}
