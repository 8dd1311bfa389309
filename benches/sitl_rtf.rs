//! The SITL's real-time factor at a speedup as high as it goes, with a client streaming attitude
//! setpoints at 100 Hz of sim time over loopback UDP.
//!
//! `cargo bench --bench sitl_rtf` (the RTF is printed per speedup).

use criterion::{criterion_group, criterion_main, Criterion};
use slungload::sitl_server::{self, Counters, SitlConfig};
use slungload::wire::{self, dialect::*, MavMessage};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;

/// Flies `sim_s` of sim time at `speedup`; returns (wall time, setpoints the SITL accepted).
async fn fly(speedup: f64, sim_s: f64) -> (Duration, u64) {
    let mut config = SitlConfig::load(None).unwrap().on_loopback();
    config.speedup = speedup;
    let links = sitl_server::bind(&config).await.unwrap();
    let (_, addr) = links.local_addrs();
    let counters = Arc::new(Counters::default());
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let c = counters.clone();
    let task = tokio::spawn(async move {
        sitl_server::run(config, links, c, async {
            let _ = rx.await;
        })
        .await
    });
    let socket = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let hello = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        mavlink_version: 3,
        ..Default::default()
    });
    socket
        .send_to(&wire::encode(&wire::header(1, 191, 0), &hello), addr)
        .await
        .unwrap();
    let started = Instant::now();
    let mut buf = vec![0u8; 65536];
    let (mut last_sent, mut seq) = (0u32, 0u8);
    loop {
        let Ok(Ok((n, _))) =
            tokio::time::timeout(Duration::from_secs(2), socket.recv_from(&mut buf)).await
        else {
            break;
        };
        let Some(t) = wire::decode(&buf[..n])
            .frames
            .iter()
            .find_map(|f| match &f.message {
                MavMessage::ATTITUDE(a) => Some(a.time_boot_ms),
                _ => None,
            })
        else {
            continue;
        };
        if f64::from(t) / 1e3 >= sim_s {
            break;
        }
        if t >= last_sent + 10 {
            last_sent = t;
            seq = seq.wrapping_add(1);
            let sp = MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                time_boot_ms: t,
                q: [1.0, 0.0, 0.0, 0.0],
                thrust: 0.49,
                target_system: 1,
                target_component: 1,
                type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                    | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                    | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
                ..Default::default()
            });
            socket
                .send_to(&wire::encode(&wire::header(1, 191, seq), &sp), addr)
                .await
                .unwrap();
        }
    }
    let wall = started.elapsed();
    let _ = tx.send(());
    let report = task.await.unwrap().unwrap();
    (wall, report.accepted_setpoints)
}

fn sitl_rtf(c: &mut Criterion) {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let mut group = c.benchmark_group("sitl");
    group.sample_size(10);
    const SIM_S: f64 = 5.0;
    for speedup in [20.0, 100.0, 300.0, 1000.0] {
        let (wall, accepted) = runtime.block_on(fly(speedup, SIM_S));
        println!(
            "sitl speedup {speedup}: real-time factor {:.0}x ({SIM_S} s of sim in {:.3} s), {accepted} setpoints accepted of {:.0} sent at 100 Hz sim",
            SIM_S / wall.as_secs_f64(),
            wall.as_secs_f64(),
            SIM_S * 100.0
        );
        group.bench_function(
            format!("{SIM_S} s of sim at speedup {speedup}, setpoints at 100 Hz"),
            |b| {
                b.iter_custom(|iters| {
                    (0..iters)
                        .map(|_| runtime.block_on(fly(speedup, SIM_S)).0)
                        .sum()
                })
            },
        );
    }
    group.finish();
}

criterion_group!(benches, sitl_rtf);
criterion_main!(benches);
