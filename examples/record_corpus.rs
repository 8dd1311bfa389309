//! Regenerates tests/corpus, the recorded traffic the fuzzer mutates (docs/robustness.md): two short
//! flights of the bundled SITL (PX4 and ArduPilot flavours) flown by the bridge, in real time; every
//! datagram the SITL sent on its offboard link, as the bridge received it, with its arrival time,
//! plus what a GCS tuning the bridge would send it.
//!
//! `cargo run --release --example record_corpus`

#[path = "../tests/common/mod.rs"]
mod common;

use common::{Client, Sitl};
use slungload::bridge::{self, BridgeConfig};
use slungload::fuzz::corpus::{self, Datagram, Recording};
use slungload::wire::modes::{copter, px4};
use slungload::wire::{self, dialect::*, MavMessage};
use slungload_sitl::stock::Flavor;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn corpus_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus")
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() {
    for flavor in [Flavor::Px4, Flavor::Ardupilot] {
        let recording = record_flight(flavor).await;
        let name = match flavor {
            Flavor::Px4 => "px4_flight",
            Flavor::Ardupilot => "ardupilot_flight",
        };
        let path = corpus_dir().join(format!("{name}.{}", corpus::EXTENSION));
        std::fs::create_dir_all(corpus_dir()).unwrap();
        recording.save(&path).unwrap();
        println!(
            "{}: {} datagrams, {} bytes",
            path.display(),
            recording.datagrams.len(),
            recording.to_bytes().len()
        );
    }
}

/// A GCS on the bridge's component: list and read its parameters, set one (once within its bounds,
/// once not), re-arm automatic engagement.
fn gcs_frames() -> Vec<Vec<u8>> {
    let to_bridge = |m: MavMessage| wire::encode(&wire::header(255, 190, 0), &m);
    vec![
        to_bridge(MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 191,
        })),
        to_bridge(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system: 1,
            target_component: 191,
            param_id: "SL_ADM_K".into(),
        })),
        to_bridge(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: 8.0,
            target_system: 1,
            target_component: 191,
            param_id: "SL_ADM_K".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })),
        to_bridge(MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: -1.0,
            target_system: 1,
            target_component: 191,
            param_id: "SL_ADM_M".into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })),
        to_bridge(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            command: bridge::REARM_AUTO_ENGAGE,
            target_system: 1,
            target_component: 191,
            ..Default::default()
        })),
    ]
}

/// Sends `command` with `params` to the autopilot (component 1), which must accept it.
async fn command_accepted(pilot: &mut Client, command: MavCmd, params: [f32; 7]) {
    assert_eq!(
        pilot.command(1, command, params).await,
        MavResult::MAV_RESULT_ACCEPTED,
        "{command:?}"
    );
}

async fn record_flight(flavor: Flavor) -> Recording {
    let ardupilot = flavor == Flavor::Ardupilot;
    let sitl = Sitl::start(|c| {
        c.flavor = flavor;
        c.speedup = 1.0; // real time: the wall times are those of a real link
    })
    .await;
    // The tap: a peer of the offboard link, which the SITL sends to as to the bridge.
    let tap = tokio::net::UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let hello = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_GCS,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        mavlink_version: 3,
        ..Default::default()
    });
    tap.send_to(
        &wire::encode(&wire::header(255, 190, 0), &hello),
        sitl.offboard,
    )
    .await
    .unwrap();
    let started = Instant::now();
    let datagrams = Arc::new(Mutex::new(Vec::<Datagram>::new()));
    let recording = Arc::new(std::sync::atomic::AtomicBool::new(true));
    let push = {
        let datagrams = datagrams.clone();
        move |bytes: Vec<u8>| {
            datagrams.lock().unwrap().push(Datagram {
                wall_us: started.elapsed().as_micros() as u32,
                bytes,
            })
        }
    };
    let tap_task = {
        let (push, recording) = (push.clone(), recording.clone());
        tokio::spawn(async move {
            let mut buf = vec![0u8; 65536];
            while let Ok((n, _)) = tap.recv_from(&mut buf).await {
                if recording.load(std::sync::atomic::Ordering::Relaxed) {
                    push(buf[..n].to_vec());
                }
            }
        })
    };

    let mut config = BridgeConfig::built_in(ardupilot);
    config.link = format!("udpout:{}", sitl.offboard);
    config.log_dir = None;
    config.tuning_file = None;
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let bridge_task = tokio::spawn(bridge::run(config, async {
        let _ = stopped.await;
    }));

    let mut pilot = Client::connect(sitl.gcs).await;
    let limit = Duration::from_secs(60);
    pilot
        .until("the autopilot", limit, |h| h.time_boot_ms > 500)
        .await;
    let set_param = |name: &str, value: f32| {
        MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        })
    };
    let arm = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    if ardupilot {
        pilot.send(&set_param("GUID_OPTIONS", 8.0)).await;
        pilot.send(&set_param("ATC_ANGLE_BOOST", 0.0)).await;
        let guided = copter::set_mode_params(copter::GUIDED);
        command_accepted(&mut pilot, MavCmd::MAV_CMD_DO_SET_MODE, guided).await;
        command_accepted(&mut pilot, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm).await;
        let takeoff = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0];
        command_accepted(&mut pilot, MavCmd::MAV_CMD_NAV_TAKEOFF, takeoff).await;
    } else {
        command_accepted(&mut pilot, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm).await;
        let takeoff = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 488.0 + 5.0];
        command_accepted(&mut pilot, MavCmd::MAV_CMD_NAV_TAKEOFF, takeoff).await;
    }
    // The climb is long and says little that the boot and the flight do not: keep half a second of it.
    let t_climb = pilot.heard.time_boot_ms;
    pilot
        .until("the climb", limit, |h| h.time_boot_ms > t_climb + 500)
        .await;
    recording.store(false, std::sync::atomic::Ordering::Relaxed);
    pilot
        .until("4 m", limit, |h| {
            h.position.as_ref().is_some_and(|p| -p.z > 4.0)
        })
        .await;
    recording.store(true, std::sync::atomic::Ordering::Relaxed);
    pilot
        .until("5 m", limit, |h| {
            h.position.as_ref().is_some_and(|p| -p.z > 4.7)
        })
        .await;
    if !ardupilot {
        let offboard = px4::set_mode_params(px4::OFFBOARD);
        command_accepted(&mut pilot, MavCmd::MAV_CMD_DO_SET_MODE, offboard).await;
    }
    let t_engaged = pilot.heard.time_boot_ms;
    for (k, frame) in gcs_frames().into_iter().enumerate() {
        let t = t_engaged + 300 * (k as u32 + 1);
        pilot.until("sim time", limit, |h| h.time_boot_ms > t).await;
        push(frame);
    }
    pilot
        .until("the flight", limit, |h| h.time_boot_ms > t_engaged + 2500)
        .await;
    let hand_back = if ardupilot {
        copter::set_mode_params(copter::LOITER)
    } else {
        px4::set_mode_params(px4::HOLD)
    };
    command_accepted(&mut pilot, MavCmd::MAV_CMD_DO_SET_MODE, hand_back).await;
    let t_back = pilot.heard.time_boot_ms;
    pilot
        .until("after the hand-back", limit, |h| {
            h.time_boot_ms > t_back + 600
        })
        .await;
    let _ = stop.send(());
    let report = bridge_task.await.unwrap().unwrap();
    assert!(
        report.engaged_once && report.setpoints_sent > 200,
        "{report:?}"
    );
    tap_task.abort();
    sitl.stop().await;
    let datagrams = std::mem::take(&mut *datagrams.lock().unwrap());
    Recording {
        name: format!("{flavor:?}"),
        datagrams,
    }
}
