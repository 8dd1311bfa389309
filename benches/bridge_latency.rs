//! Latency of the bridge on loopback: from a load-state datagram in to the SET_ATTITUDE_TARGET
//! datagram out, p50 and p99; then the same for a minimal pymavlink relay (receive the state, send a
//! fixed setpoint) in the same run, when pymavlink is installed. Then a 250 Hz stream held for a
//! while, counting missed deadlines (a setpoint not back within the 4 ms period).
//!
//! `cargo bench --bench bridge_latency` (`SOAK_S=600` for the 10-minute soak; default 20 s).

use slungload::bridge::{self, BridgeConfig};
use slungload::wire::{self, dialect::*, MavMessage};
use std::net::SocketAddr;
use std::time::{Duration, Instant};
use tokio::net::UdpSocket;

fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Autopilot {
    socket: UdpSocket,
    to: SocketAddr,
    t_us: u64,
}

impl Autopilot {
    async fn send(&self, component: u8, m: &MavMessage) {
        self.socket
            .send_to(&wire::encode(&wire::header(1, component, 0), m), self.to)
            .await
            .unwrap();
    }

    fn odometry(&self, z: f32, load: bool) -> MavMessage {
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: self.t_us,
            z,
            q: [1.0, 0.0, 0.0, 0.0],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: if load {
                MavFrame::MAV_FRAME_LOCAL_NED
            } else {
                MavFrame::MAV_FRAME_BODY_FRD
            },
            ..Default::default()
        })
    }

    /// One control cycle: heartbeat and vehicle state, then the load state, timed to the setpoint.
    async fn cycle(&mut self, buf: &mut [u8]) -> Option<Duration> {
        self.t_us += 4_000;
        let hb = MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
            custom_mode: 6 << 16,
            mavlink_version: 3,
            ..Default::default()
        });
        self.send(1, &hb).await;
        self.send(1, &self.odometry(-5.0, false)).await;
        let load = self.odometry(-3.8, true);
        let sent = Instant::now();
        self.send(25, &load).await;
        let deadline = sent + Duration::from_millis(4);
        while let Ok(Ok((n, _))) =
            tokio::time::timeout_at(deadline.into(), self.socket.recv_from(buf)).await
        {
            if wire::decode(&buf[..n])
                .frames
                .iter()
                .any(|f| matches!(f.message, MavMessage::SET_ATTITUDE_TARGET(_)))
            {
                return Some(sent.elapsed());
            }
        }
        None
    }
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Latencies of `samples` cycles against whatever listens on `port`, and the cycles with no answer.
/// The autopilot's clock starts at `t_us` (it must not go back for a peer that has seen it).
async fn measure(port: u16, samples: usize, t_us: u64) -> (Vec<Duration>, usize, u64) {
    let mut ap = Autopilot {
        socket: UdpSocket::bind("127.0.0.1:0").await.unwrap(),
        to: format!("127.0.0.1:{port}").parse().unwrap(),
        t_us,
    };
    let mut buf = vec![0u8; 4096];
    // Warm up: let the peer see the autopilot and settle.
    for _ in 0..250 {
        ap.cycle(&mut buf).await;
    }
    let mut latencies = Vec::with_capacity(samples);
    let mut missed = 0;
    let period = Duration::from_millis(4);
    let mut next = Instant::now();
    for _ in 0..samples {
        match ap.cycle(&mut buf).await {
            Some(l) => latencies.push(l),
            None => missed += 1,
        }
        next += period;
        tokio::time::sleep_until(next.into()).await;
    }
    latencies.sort();
    (latencies, missed, ap.t_us)
}

fn report(name: &str, latencies: &[Duration], missed: usize) -> Option<Duration> {
    if latencies.is_empty() {
        println!("{name}: no answers");
        return None;
    }
    let (p50, p99) = (percentile(latencies, 0.5), percentile(latencies, 0.99));
    println!("{name}: {} samples, p50 {:.1} us, p99 {:.1} us, max {:.1} us, missed 4 ms deadlines {missed}", latencies.len(), p50.as_secs_f64() * 1e6, p99.as_secs_f64() * 1e6, latencies.last().unwrap().as_secs_f64() * 1e6);
    Some(p99)
}

fn main() {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let port = free_port();
        let mut config = BridgeConfig::built_in(false);
        config.link = format!("udpin:127.0.0.1:{port}");
        config.log_dir = None;
        config.tuning_file = None;
        // The bridge on a thread and a single-threaded runtime of its own, as `slungload bridge` runs.
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let task = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(bridge::run(config, async {
                let _ = stopped.await;
            }))
        });
        let (latencies, missed, t_us) = measure(port, 5000, 0).await;
        let bridge_p99 = report(
            "bridge (state in -> SET_ATTITUDE_TARGET out)",
            &latencies,
            missed,
        );

        // The pymavlink relay, if pymavlink is installed.
        let relay_port = free_port();
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/pymavlink_relay.py");
        match std::process::Command::new("python3")
            .arg(script)
            .arg(relay_port.to_string())
            .stdout(std::process::Stdio::piped())
            .spawn()
        {
            Ok(mut child) => {
                let mut line = String::new();
                let ready = child
                    .stdout
                    .take()
                    .map(|out| {
                        std::io::BufRead::read_line(&mut std::io::BufReader::new(out), &mut line)
                            .is_ok()
                            && line.starts_with("ready")
                    })
                    .unwrap_or(false);
                if ready {
                    let (latencies, missed, _) = measure(relay_port, 5000, 0).await;
                    if let (Some(b), Some(r)) = (
                        bridge_p99,
                        report("pymavlink relay (fixed setpoint)", &latencies, missed),
                    ) {
                        println!(
                            "p99 ratio bridge / pymavlink relay: {:.3}",
                            b.as_secs_f64() / r.as_secs_f64()
                        );
                    }
                } else {
                    println!("pymavlink relay did not start (is pymavlink installed?)");
                }
                let _ = child.kill();
            }
            Err(e) => println!("pymavlink relay not run: {e}"),
        }

        // The soak: a 250 Hz stream held, counting missed deadlines.
        let soak_s: f64 = std::env::var("SOAK_S")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(20.0);
        let (latencies, missed, _) = measure(port, (soak_s * 250.0) as usize, t_us).await;
        report(
            &format!("bridge soak, {soak_s} s at 250 Hz"),
            &latencies,
            missed,
        );
        let _ = stop.send(());
        let r = task.join().unwrap().unwrap();
        println!(
            "bridge: {} control steps, {} setpoints sent",
            r.control_steps, r.setpoints_sent
        );
    });
}
