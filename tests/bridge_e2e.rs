//! The bridge and the SITL as separate MAVLink peers over loopback UDP, with the SITL's speedup.
//!
//! It runs past 700 lines because each test is one whole flight (the demo's, faults, holds, targets,
//! tuning) over the same two peers and helpers; split, the helpers would be shared across files.

mod common;

use slungload::bridge::config::LoadClock;
use slungload::bridge::{self, BridgeConfig};
use slungload::demo::{self, DemoOptions};
use slungload::output;
use slungload::sitl_server::config::{Dropout, LoadTrackerFrame, LoadTrackerKind, SitlConfig};
use slungload::wire::modes::copter;
use slungload::wire::{self, dialect::*, MavMessage};
use slungload_sitl::stock::Flavor;
use std::time::Duration;

#[derive(Debug, serde::Deserialize)]
struct SetpointRow {
    autopilot_time_s: f64,
    q_w: f64,
    q_x: f64,
    q_y: f64,
    q_z: f64,
    thrust_normalized: f64,
    mode: String,
}

fn setpoints(path: &std::path::Path) -> Vec<SetpointRow> {
    csv::Reader::from_path(path)
        .unwrap()
        .deserialize()
        .collect::<Result<_, _>>()
        .unwrap()
}

/// Flies the demo in `flavor` and checks it: the paper figures on the SITL's ground truth (tracking
/// within 1.5x of its bound for the link's latency, compliance and estimation within theirs), every
/// setpoint logged and sane, and the pilot's hand-back obeyed at once and for good. Returns the
/// bridge's setpoints.
async fn fly_and_check_the_paper_flight(
    flavor: Flavor,
    speedup: f64,
    edit: impl FnOnce(&mut SitlConfig, &mut BridgeConfig),
) -> Vec<SetpointRow> {
    let (mut sitl, mut bridge) = demo::default_configs(flavor).unwrap();
    edit(&mut sitl, &mut bridge);
    fly_and_check(flavor, speedup, sitl, bridge).await
}

/// As [`fly_and_check_the_paper_flight`], for the airframe and bridge of `sitl` and `bridge`.
async fn fly_and_check(
    flavor: Flavor,
    speedup: f64,
    sitl: SitlConfig,
    bridge: BridgeConfig,
) -> Vec<SetpointRow> {
    let out = tempfile::tempdir().unwrap();
    let options = DemoOptions {
        speedup,
        out: out.path().to_path_buf(),
        fly_s: 30.0,
        flavor,
        live: None,
    };
    let summary = demo::run_with(options, sitl, bridge).await.unwrap();
    assert!(
        summary.tracking_rms_m <= 1.5 * 0.10,
        "{flavor:?}: tracking RMS {} m",
        summary.tracking_rms_m
    );
    assert_eq!(summary.holds.len(), 2);
    for h in &summary.holds {
        assert!(
            h.compliance_error_ratio <= 0.10,
            "{flavor:?}: compliance off by {}",
            h.compliance_error_ratio
        );
        let e = h.estimation_error_n.unwrap();
        assert!(
            e <= 0.3,
            "{flavor:?}: estimation error {e} N (disturbances on; the SITL slipped {} s of wall time)",
            summary.sitl.slipped_wall_s
        );
        assert!(h.load_displacement_m > 0.35, "{flavor:?}: the load yields");
    }
    let rows = setpoints(&out.path().join("bridge/setpoints.csv"));
    assert_eq!(rows.len() as u64, summary.bridge.setpoints_sent);
    assert_eq!(
        summary.sitl.accepted_setpoints, summary.bridge.setpoints_sent,
        "the SITL accepted every one"
    );
    for r in &rows {
        let norm = (r.q_w * r.q_w + r.q_x * r.q_x + r.q_y * r.q_y + r.q_z * r.q_z).sqrt();
        assert!((norm - 1.0).abs() < 1e-6 && (0.0..=1.0).contains(&r.thrust_normalized));
    }
    // The pilot's switch to the hold mode: passive within a control period of the heartbeat that
    // told (100 Hz), and never engaged again.
    let truth = output::read_state_csv(&out.path().join("sitl/state.csv")).unwrap();
    let engaged_at = truth.iter().find(|r| r.mode == "external").unwrap().t;
    let handed_back = truth
        .iter()
        .find(|r| r.mode == "hold" && r.t > engaged_at)
        .unwrap()
        .t;
    let late = rows
        .iter()
        .filter(|r| r.autopilot_time_s > handed_back + 0.03 && r.mode == "engaged")
        .count();
    assert_eq!(
        late, 0,
        "{flavor:?}: setpoints still marked engaged 30 ms after the pilot took over"
    );
    assert!(
        truth
            .iter()
            .filter(|r| r.t > handed_back)
            .all(|r| r.mode != "external"),
        "never re-engaged"
    );
    assert_eq!(summary.bridge.disengagements, 1);
    rows
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paper_flight_through_the_wire_px4() {
    fly_and_check_the_paper_flight(Flavor::Px4, 10.0, |_, _| {}).await;
}

/// An airframe of one's own (1.5 kg, a 0.5 kg load on 2.0 m of cable): its bridge config, flown on
/// a SITL scenario of the same airframe, inside the paper flight's bounds.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_airframe_of_one_s_own_flies_inside_the_bounds() {
    let (sitl, bridge) = demo::airframe_configs(
        Flavor::Px4,
        Some("long_cable"),
        Some(std::path::Path::new("config/px4_long_cable.toml")),
        slungload::sitl_server::config::VehicleState::Exact,
    )
    .unwrap();
    assert_eq!(bridge.controller.system.cable_length_m, 2.0);
    assert_eq!(sitl.thrust_curve.max_thrust_n, 32.0);
    fly_and_check(Flavor::Px4, 10.0, sitl, bridge).await;
}

/// The load sensed from the vehicle, by a two-axis encoder at the hook (16384 counts a turn, 0.5 mrad
/// of noise, 5 ms of latency, a 20 ms line fit for the velocity): the paper flight within its bounds.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paper_flight_with_the_load_sensed_by_a_cable_angle_encoder() {
    fly_and_check_the_paper_flight(Flavor::Px4, 10.0, |sitl, _| {
        sitl.load_tracker.kind = LoadTrackerKind::CableAngle;
    })
    .await;
}

/// The load sensed from the vehicle: the tracker's ODOMETRY is the load's offset from the vehicle
/// and its velocity relative to it, in body FRD (an encoder at the hook, a camera looking down).
/// The bridge makes it absolute with the vehicle's state: the load where it is, within 1 cm, all
/// flight long.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_load_sensed_from_the_vehicle_is_placed_where_it_is() {
    let out = tempfile::tempdir().unwrap();
    let (mut sitl, bridge) = demo::default_configs(Flavor::Px4).unwrap();
    sitl.load_tracker_frame = LoadTrackerFrame::BodyFrd;
    let options = DemoOptions {
        speedup: 10.0,
        out: out.path().to_path_buf(),
        fly_s: 15.0,
        flavor: Flavor::Px4,
        live: None,
    };
    let summary = demo::run_with(options, sitl, bridge).await.unwrap();
    assert!(summary.bridge.engaged_once);
    // Only the samples that came before the first vehicle state (nothing to place them by).
    assert!(summary.bridge.rejected_states < 10, "{:?}", summary.bridge);
    let truth = output::read_state_csv(&out.path().join("sitl/state.csv")).unwrap();
    let placed = output::read_state_csv(&out.path().join("bridge/state.csv")).unwrap();
    let errors: Vec<f64> = placed
        .iter()
        .filter_map(|r| {
            // The truth between its two rows around the bridge's sample, linearly.
            let i = truth.partition_point(|t| t.t < r.t);
            let (a, b) = (truth.get(i.checked_sub(1)?)?, truth.get(i)?);
            let w = (r.t - a.t) / (b.t - a.t);
            let there = a.load_position() * (1.0 - w) + b.load_position() * w;
            Some((there - r.load_position()).norm())
        })
        .collect();
    assert!(errors.len() > 1000, "{} rows compared", errors.len());
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    assert!(
        rms < 0.01,
        "the load placed {rms:.4} m RMS from where it is"
    );
}

/// The same flight with the control loop at a fixed 100 Hz of the autopilot's clock instead of on
/// each load sample (at speedup 5, a 2 ms wall period). The load tracker sends at 200 Hz here, so
/// that a step on each sample would be told apart: the setpoints come 10 ms apart, not 5.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paper_flight_at_a_fixed_control_rate() {
    let rows = fly_and_check_the_paper_flight(Flavor::Px4, 5.0, |sitl, bridge| {
        sitl.load_tracker_rate_hz = 200.0;
        bridge.control_rate_hz = Some(100.0);
        // Each tick asks how old the state is by the wall clock, and at speedup 5 a 20 ms stall of
        // this shared machine would be 100 ms of the SITL's time: the thresholds are scaled for it.
        bridge.failsafe.vehicle_stale_s = 0.3;
        bridge.failsafe.load_stale_s = 0.4;
    })
    .await;
    let engaged: Vec<f64> = rows
        .iter()
        .filter(|r| r.mode == "engaged")
        .map(|r| r.autopilot_time_s)
        .collect();
    assert!(engaged.len() > 1000, "{} engaged setpoints", engaged.len());
    let mut gaps: Vec<f64> = engaged.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_by(f64::total_cmp);
    let median = gaps[gaps.len() / 2];
    assert!(
        (median - 0.010).abs() < 0.002,
        "setpoints a median {median} s apart at 100 Hz"
    );
    // And on the whole at most 100 per second of the autopilot's clock while engaged, not the
    // tracker's 200 (fewer, by the ticks a loaded machine made late: skipped, not burst).
    let rate = (engaged.len() - 1) as f64 / (engaged[engaged.len() - 1] - engaged[0]);
    assert!(rate <= 105.0, "{rate} setpoints/s");
}

/// The same flight against the SITL's ArduPilot flavour, in GUIDED with GUID_OPTIONS 8; the load
/// tracker stamps with a clock of its own, which the bridge maps onto the autopilot's by TIMESYNC.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn paper_flight_through_the_wire_ardupilot() {
    fly_and_check_the_paper_flight(Flavor::Ardupilot, 10.0, |sitl, bridge| {
        // A motion-capture PC whose clock has run 1000 s longer than the autopilot's.
        sitl.load_tracker_clock_offset_s = 1000.0;
        bridge.load_clock = LoadClock::Own;
    })
    .await;
}

/// Kill the load tracker in flight: the hold begins within 100 ms after the 200 ms timeout, lasts
/// hold_s, then the bridge falls silent and PX4's own offboard-loss failsafe holds the vehicle.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn load_tracker_loss_holds_then_hands_to_the_autopilot() {
    let out = tempfile::tempdir().unwrap();
    let (mut sitl, bridge_config) = demo::default_configs(Flavor::Px4).unwrap();
    // Engagement comes ~11 s after boot; the tracker dies 10 s later, for the rest of the flight.
    sitl.load_tracker_dropouts = vec![Dropout {
        start_s: 21.0,
        end_s: 1e9,
    }];
    let result = demo::run_with(
        DemoOptions {
            speedup: 10.0,
            out: out.path().to_path_buf(),
            fly_s: 15.0,
            flavor: Flavor::Px4,
            live: None,
        },
        sitl,
        bridge_config,
    )
    .await;
    // The flight itself completes (the pilot lands); the figures are not the point here.
    let _ = result;
    let rows = setpoints(&out.path().join("bridge/setpoints.csv"));
    let first_hold = rows
        .iter()
        .find(|r| r.autopilot_time_s > 21.0 && r.mode.starts_with("hold: load"))
        .expect("a hold on load loss");
    let last_load_sample = 21.0;
    assert!(
        first_hold.autopilot_time_s <= last_load_sample + 0.2 + 0.1,
        "hold began at {}",
        first_hold.autopilot_time_s
    );
    // Level at hover thrust (2 + 1 kg on a 60 N curve), damped by the vehicle's vertical speed
    // (2 m/s^2 per m/s; the bridge's speed is the SITL's noisy EKF estimate, within 5 cm/s).
    assert!(first_hold.q_x.abs() < 1e-9 && first_hold.q_y.abs() < 1e-9);
    let truth = output::read_state_csv(&out.path().join("sitl/state.csv")).unwrap();
    let sinking_mps = truth
        .iter()
        .find(|r| r.t >= first_hold.autopilot_time_s)
        .expect("truth at the hold")
        .v_v_z;
    let damped = 3.0 * (9.80665 + 2.0 * sinking_mps) / 60.0;
    assert!(
        (first_hold.thrust_normalized - damped).abs() < 3.0 * 2.0 * 0.05 / 60.0,
        "hold thrust {} against {damped} for {sinking_mps} m/s down",
        first_hold.thrust_normalized
    );
    // Then silence after hold_s (2 s): nothing is sent while the state stays bad.
    let after = rows
        .iter()
        .filter(|r| {
            r.autopilot_time_s > first_hold.autopilot_time_s + 2.1 && r.autopilot_time_s < 30.0
        })
        .count();
    assert_eq!(after, 0, "the bridge must stop streaming after the hold");
    // And PX4's failsafe took over: AUTO.RTL, as the real PX4 with no RC.
    let failsafe = truth
        .iter()
        .find(|r| r.t > first_hold.autopilot_time_s && r.mode == "return")
        .expect("AUTO.RTL after the loss")
        .t;
    assert!(
        failsafe < first_hold.autopilot_time_s + 2.0 + 1.0 + 0.3,
        "failsafe at {failsafe}"
    );

    // The operator was told each change once, within 100 ms of it: engaged, the hold and its
    // reason, the stream stopped. (events.csv holds the STATUSTEXTs the bridge sent.)
    let events: Vec<EventRow> = csv::Reader::from_path(out.path().join("bridge/events.csv"))
        .unwrap()
        .deserialize()
        .collect::<Result<_, _>>()
        .unwrap();
    let said =
        |text: &str| -> Vec<&EventRow> { events.iter().filter(|e| e.text == text).collect() };
    let engaged_at = rows
        .iter()
        .find(|r| r.mode == "engaged")
        .expect("an engaged setpoint")
        .autopilot_time_s;
    let last_setpoint = rows
        .iter()
        .rfind(|r| r.autopilot_time_s < 30.0)
        .unwrap()
        .autopilot_time_s;
    for (text, at, severity) in [
        ("SL: engaged, flying the load", engaged_at, "INFO"),
        (
            "SL: hold: load state stale",
            first_hold.autopilot_time_s,
            "WARNING",
        ),
        (
            "SL: stream stopped: load state stale",
            last_setpoint,
            "CRITICAL",
        ),
    ] {
        let e = said(text);
        assert_eq!(e.len(), 1, "{text} said {} times: {events:?}", e.len());
        assert!(
            (e[0].autopilot_time_s - at).abs() <= 0.1,
            "{text} at {} for a change at {at}",
            e[0].autopilot_time_s
        );
        assert_eq!(e[0].severity, severity);
    }
    assert!(events.iter().all(|e| e.text.len() <= 50));
}

#[derive(Debug, serde::Deserialize)]
struct EventRow {
    autopilot_time_s: f64,
    severity: String,
    text: String,
}

/// A fake autopilot feeds the bridge garbage, NaN states and a stranger's messages: every
/// SET_ATTITUDE_TARGET that comes out is finite, unit, within 0..1 and never THROTTLE_IGNORE.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_frames_and_nan_states_never_make_a_bad_setpoint() {
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut config = BridgeConfig::load(None).unwrap();
    config.link = format!("udpin:127.0.0.1:{port}");
    config.log_dir = None;
    config.tuning_file = None;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(bridge::run(config, async {
        let _ = stopped.await;
    }));
    let socket = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let bridge_addr: std::net::SocketAddr = format!("127.0.0.1:{port}").parse().unwrap();
    let send = |system: u8, component: u8, m: MavMessage| {
        wire::encode(&wire::header(system, component, 0), &m)
    };
    let heartbeat = slungload::loadgen::px4_offboard_heartbeat();
    let odometry = |t_us: u64, z: f32, component: u8| {
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: t_us,
            z,
            q: [1.0, 0.0, 0.0, 0.0],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: if component == 1 {
                MavFrame::MAV_FRAME_BODY_FRD
            } else {
                MavFrame::MAV_FRAME_LOCAL_NED
            },
            ..Default::default()
        })
    };
    let mut buf = vec![0u8; 4096];
    let mut received = 0;
    for k in 0..300u64 {
        let t = k * 10_000;
        let mut datagrams = vec![
            send(1, 1, heartbeat.clone()),
            send(1, 1, odometry(t, -5.0, 1)),
        ];
        // Every third step a NaN load state; the others a good one hanging 1.2 m below.
        let z = if k % 3 == 0 { f32::NAN } else { -3.8 };
        datagrams.push(send(1, 25, odometry(t, z, 25)));
        datagrams.push(send(7, 1, odometry(t, f32::INFINITY, 1))); // another system
        datagrams.push(vec![0xFD, 0x01, 0x02, 0x03, 0xFF]); // garbage
        for d in datagrams {
            socket.send_to(&d, bridge_addr).await.unwrap();
        }
        while let Ok(Ok((n, _))) =
            tokio::time::timeout(Duration::from_millis(2), socket.recv_from(&mut buf)).await
        {
            for f in wire::decode(&buf[..n]).frames {
                if let MavMessage::SET_ATTITUDE_TARGET(sp) = f.message {
                    received += 1;
                    let norm = sp.q.iter().map(|x| x * x).sum::<f32>().sqrt();
                    assert!(
                        sp.q.iter().all(|x| x.is_finite()) && (norm - 1.0).abs() < 1e-5,
                        "{sp:?}"
                    );
                    assert!(
                        sp.thrust.is_finite() && (0.0..=1.0).contains(&sp.thrust),
                        "{sp:?}"
                    );
                    assert!(!sp.type_mask.contains(
                        AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
                    ));
                }
            }
        }
    }
    let _ = stop.send(());
    let report = task.await.unwrap().unwrap();
    assert!(
        received > 100,
        "the bridge flew on the good samples: {received} setpoints"
    );
    assert!(
        report.rejected_states >= 99,
        "NaN load states rejected: {}",
        report.rejected_states
    );
    assert!(
        report.foreign_messages >= 299,
        "the stranger's messages dropped: {}",
        report.foreign_messages
    );
}

/// ArduPilot with GUID_OPTIONS 0 would read the thrust as a climb rate: the bridge sends nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ardupilot_without_guid_options_gets_no_setpoint() {
    let sitl = common::Sitl::start(|c| c.flavor = Flavor::Ardupilot).await;
    let mut config = BridgeConfig::built_in(true);
    config.link = format!("udpout:{}", sitl.offboard);
    config.log_dir = None;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(bridge::run(config, async {
        let _ = stopped.await;
    }));
    // Watch from the GCS side for 3 s of sim time while the vehicle, in GUIDED, flies its own hold.
    let mut c = common::Client::connect(sitl.gcs).await;
    c.until("heartbeat", Duration::from_secs(10), |h| {
        h.heartbeat.is_some()
    })
    .await;
    assert_eq!(
        c.command(
            1,
            MavCmd::MAV_CMD_DO_SET_MODE,
            copter::set_mode_params(copter::GUIDED)
        )
        .await,
        MavResult::MAV_RESULT_ACCEPTED
    );
    let t0 = c.heard.time_boot_ms;
    c.until("3 s", Duration::from_secs(10), |h| {
        h.time_boot_ms > t0 + 3000
    })
    .await;
    let _ = stop.send(());
    let report = task.await.unwrap().unwrap();
    assert_eq!(report.setpoints_sent, 0);
    assert!(report.control_steps > 100, "it ran, and chose not to send");
    assert_eq!(sitl.stop().await.accepted_setpoints, 0);
}

/// A UDP port that was free a moment ago, and its loopback address.
fn free_port() -> (u16, std::net::SocketAddr) {
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    (port, format!("127.0.0.1:{port}").parse().unwrap())
}

/// The next PARAM_VALUE of `name` the bridge sends, and whether it came signed, resending `request`
/// until it answers.
async fn answer(
    socket: &tokio::net::UdpSocket,
    to: std::net::SocketAddr,
    request: &[u8],
    name: &str,
) -> (f32, bool) {
    let mut buf = vec![0u8; 4096];
    for _ in 0..50 {
        socket.send_to(request, to).await.unwrap();
        while let Ok(Ok((n, _))) =
            tokio::time::timeout(Duration::from_millis(100), socket.recv_from(&mut buf)).await
        {
            for f in wire::decode(&buf[..n]).frames {
                if let MavMessage::PARAM_VALUE(p) = f.message {
                    if slungload::wire::text(&p.param_id) == name {
                        return (p.param_value, f.signed);
                    }
                }
            }
        }
    }
    panic!("no PARAM_VALUE for {name}");
}

fn param_set(name: &str, value: f32) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 191,
        param_id: name.into(),
        param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
    })
}

/// With a signing key in the config, unsigned PARAM_SET and commands addressed to the bridge are
/// refused, signed ones with the same key are taken, a replayed signed frame is refused, and what the
/// bridge sends is signed.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn signing_refuses_unsigned_changes() {
    let signing = bridge::config::Signing {
        key_hex: None,
        passphrase: Some("slungload e2e".into()),
        link_id: 3,
    };
    let key = signing.key().unwrap();
    let mut config = BridgeConfig::built_in(false);
    let (port, to) = free_port();
    config.link = format!("udpin:127.0.0.1:{port}");
    config.log_dir = None;
    config.tuning_file = None;
    config.signing = Some(signing);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(bridge::run(config, async {
        let _ = stopped.await;
    }));
    let socket = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let gcs = mavlink::SigningData::from_config(mavlink::SigningConfig::new(key, 7, true, false));
    let header = wire::header(255, 190, 0);
    let read = wire::encode(
        &header,
        &MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 191,
            param_id: "SL_ADM_K".into(),
        }),
    );
    let (before, signed) = answer(&socket, to, &read, "SL_ADM_K").await;
    assert!(signed, "the bridge signs what it sends");

    // Unsigned: refused, whatever is asked.
    for _ in 0..5 {
        let unsigned = wire::encode(&header, &param_set("SL_ADM_K", before + 4.0));
        socket.send_to(&unsigned, to).await.unwrap();
        let command = wire::encode(
            &header,
            &MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                command: bridge::REARM_AUTO_ENGAGE,
                target_system: 1,
                target_component: 191,
                ..Default::default()
            }),
        );
        socket.send_to(&command, to).await.unwrap();
    }
    assert_eq!(answer(&socket, to, &read, "SL_ADM_K").await.0, before);

    // Signed with the shared key: taken. Replayed: refused.
    let first = wire::encode_signed(&header, &param_set("SL_ADM_K", before + 4.0), &gcs);
    assert!(wire::decode(&first).frames[0].signed);
    assert_eq!(
        answer(&socket, to, &first, "SL_ADM_K").await.0,
        before + 4.0
    );
    let second = wire::encode_signed(&header, &param_set("SL_ADM_K", before + 5.0), &gcs);
    assert_eq!(
        answer(&socket, to, &second, "SL_ADM_K").await.0,
        before + 5.0
    );
    socket.send_to(&first, to).await.unwrap();
    assert_eq!(
        answer(&socket, to, &read, "SL_ADM_K").await.0,
        before + 5.0,
        "a replayed signed frame is refused"
    );

    // Signed with another key: refused.
    let other =
        mavlink::SigningData::from_config(mavlink::SigningConfig::new([9u8; 32], 7, true, false));
    let forged = wire::encode_signed(&header, &param_set("SL_ADM_K", 1.0), &other);
    socket.send_to(&forged, to).await.unwrap();
    assert_eq!(answer(&socket, to, &read, "SL_ADM_K").await.0, before + 5.0);

    let _ = stop.send(());
    let report = task.await.unwrap().unwrap();
    assert!(report.unsigned_refused >= 10, "{report:?}");
}

/// Live tuning over the parameter protocol on component 191: in-range values take, out-of-range ones
/// are refused and the old value kept, and what was tuned is written back and read at the next start.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn parameters_tune_the_core_and_persist() {
    let dir = tempfile::tempdir().unwrap();
    let tuning_file = dir.path().join("tuning.toml");
    let start = |port: u16| {
        let mut config = BridgeConfig::built_in(false);
        config.link = format!("udpin:127.0.0.1:{port}");
        config.log_dir = None;
        config.tuning_file = Some(tuning_file.clone());
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = tokio::spawn(bridge::run(config, async {
            let _ = stopped.await;
        }));
        (stop, task)
    };
    let socket = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let frame = |m: MavMessage| wire::encode(&wire::header(255, 190, 0), &m);
    let set = |value: f32| frame(param_set("SL_ADM_K", value));
    let (port, to) = free_port();
    let (stop, task) = start(port);
    assert_eq!(answer(&socket, to, &set(8.0), "SL_ADM_K").await.0, 8.0);
    assert_eq!(
        answer(&socket, to, &set(-1.0), "SL_ADM_K").await.0,
        8.0,
        "a negative stiffness is refused"
    );
    let list = frame(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 191,
    }));
    assert!((answer(&socket, to, &list, "SL_TILT_MAX").await.0 - 35.0).abs() < 1e-3);
    let _ = stop.send(());
    task.await.unwrap().unwrap();
    assert!(std::fs::read_to_string(&tuning_file)
        .unwrap()
        .contains("SL_ADM_K = 8.0"));

    // A new bridge reads the tuned value back.
    let (port, to) = free_port();
    let (stop, task) = start(port);
    let read = frame(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 191,
        param_id: "SL_ADM_K".into(),
    }));
    assert_eq!(answer(&socket, to, &read, "SL_ADM_K").await.0, 8.0);
    let _ = stop.send(());
    task.await.unwrap().unwrap();
}

/// Motion capture whose origin is not the EKF's: the load comes in the absolute form, 0.5 m north
/// of where it hangs, still a plausible distance away (1.30 m for a 1.20 m cable). The bridge names
/// the offset it measures, within 100 ms of the hold it begins before engagement, and does not fly:
/// after the hold it stops its stream, so OFFBOARD is refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_motion_capture_frame_off_the_ekf_s_is_named_and_not_flown() {
    let out = tempfile::tempdir().unwrap();
    let (mut sitl, bridge) = demo::default_configs(Flavor::Px4).unwrap();
    // The room's origin 0.5 m south of the EKF's: the tracker puts everything 0.5 m north.
    sitl.load_tracker.mocap_origin_ned_m = [-0.5, 0.0, 0.0];
    let options = DemoOptions {
        speedup: 10.0,
        out: out.path().to_path_buf(),
        fly_s: 10.0,
        flavor: Flavor::Px4,
        live: None,
    };
    let flown = demo::run_with(options, sitl, bridge).await;
    assert!(flown.is_err(), "OFFBOARD must be refused: {flown:?}");
    let rows = setpoints(&out.path().join("bridge/setpoints.csv"));
    assert!(rows.iter().all(|r| r.mode != "engaged"), "never flew");
    let events: Vec<EventRow> = csv::Reader::from_path(out.path().join("bridge/events.csv"))
        .unwrap()
        .deserialize()
        .collect::<Result<_, _>>()
        .unwrap();
    let hold = rows
        .iter()
        .find(|r| r.mode == "hold: load frame is not the EKF's")
        .expect("a hold for the frames");
    let told = |prefix: &str| -> &EventRow {
        let said: Vec<&EventRow> = events
            .iter()
            .filter(|e| e.text.starts_with(prefix))
            .collect();
        assert_eq!(
            said.len(),
            1,
            "{prefix} said {} times: {events:?}",
            said.len()
        );
        said[0]
    };
    let hold_said = told("SL: hold: load frame is not the EKF's");
    assert!((hold_said.autopilot_time_s - hold.autopilot_time_s).abs() <= 0.1);
    let offset = told("SL: load frame off N");
    assert_eq!(offset.severity, "ERROR");
    // "SL: load frame off N0.50 E0.00 D0.00 m": the shift, measured.
    let north: f64 = offset.text["SL: load frame off N".len()..]
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!((north - 0.5).abs() < 0.05, "{}", offset.text);
    // After hold_s (2 s) of it, nothing more is sent: PX4 refuses OFFBOARD without a stream.
    let late = rows
        .iter()
        .filter(|r| r.autopilot_time_s > hold.autopilot_time_s + 2.1)
        .count();
    assert_eq!(late, 0, "the stream must stop");
    assert!(events.iter().all(|e| e.text.len() <= 50));
}
