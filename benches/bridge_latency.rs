//! Latency of the bridge on loopback: from a load-state datagram in to the SET_ATTITUDE_TARGET
//! datagram out, p50 and p99; then the same for a minimal pymavlink relay (receive the state, send a
//! fixed setpoint) in the same run, when pymavlink is installed. Then a 250 Hz stream held for a
//! while, counting missed deadlines (a state whose setpoint is not back within the 4 ms period),
//! with the process's memory sampled every second and every setpoint's log row counted; then a
//! flood at 10x the rate.
//!
//! `cargo bench --bench bridge_latency` (`SOAK_S=600` for the 10-minute soak, default 20 s;
//! `FLOOD_S`, default 5 s).

use slungload::bridge::{self, BridgeConfig};
use slungload::loadgen::{self, SyntheticAutopilot, PERIOD};
use std::time::Duration;

fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Latencies of `samples` cycles against whatever listens on `port` (`stamped`: it stamps its
/// setpoints with the state's time, as the bridge does). The autopilot's clock starts at `t_us`
/// (it must not go back for a peer that has seen it).
async fn measure(
    port: u16,
    samples: u64,
    t_us: u64,
    stamped: bool,
    rss: bool,
) -> (loadgen::RateFigures, u64) {
    let to = format!("127.0.0.1:{port}").parse().unwrap();
    let mut ap = SyntheticAutopilot::new(to, t_us, 4).await.unwrap();
    // Warm up: let the peer see the autopilot and settle.
    ap.hold_rate(PERIOD, 250, stamped, None).await;
    let figures = ap
        .hold_rate(PERIOD, samples, stamped, rss.then_some(None))
        .await;
    (figures, ap.time_us())
}

fn report(name: &str, figures: &loadgen::RateFigures) -> Option<Duration> {
    let latencies = &figures.latencies;
    if latencies.is_empty() {
        println!("{name}: no answers");
        return None;
    }
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    let (p50, p99) = (
        loadgen::percentile(latencies, 0.5),
        loadgen::percentile(latencies, 0.99),
    );
    println!(
        "{name}: {} states, {} answered, p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us, missed 4 ms deadlines {}",
        figures.states,
        latencies.len(),
        us(p50),
        us(p99),
        us(loadgen::percentile(latencies, 0.999)),
        us(*latencies.last().unwrap()),
        figures.missed
    );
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
        // Logs on, as deployed: the soak checks that every setpoint has its row.
        let logs = tempfile::tempdir().unwrap();
        config.log_dir = Some(logs.path().to_path_buf());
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
        let (figures, t_us) = measure(port, 5000, 0, true, false).await;
        let bridge_p99 = report("bridge (state in -> SET_ATTITUDE_TARGET out)", &figures);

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
                    let (figures, _) = measure(relay_port, 5000, 0, false, false).await;
                    if let (Some(b), Some(r)) = (
                        bridge_p99,
                        report("pymavlink relay (fixed setpoint)", &figures),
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

        // The soak: a 250 Hz stream held, counting missed deadlines, with the memory sampled.
        let soak_s: f64 = std::env::var("SOAK_S")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(20.0);
        let (figures, t_us) = measure(port, (soak_s * 250.0) as u64, t_us, true, true).await;
        report(&format!("bridge soak, {soak_s} s at 250 Hz"), &figures);
        let rss = &figures.rss_kib;
        if let (Some(first), Some(last), Some(growth)) = (
            rss.first(),
            rss.last(),
            loadgen::rss_growth_kib(rss, 10.0_f64.min(soak_s / 2.0)),
        ) {
            let max = rss.iter().map(|(_, k)| *k).max().unwrap_or(0);
            println!(
                "soak RSS (this process: bridge and sender): {} KiB at start, {} KiB at {:.0} s, max {max} KiB, growth after warm-up {growth} KiB, {} samples",
                first.1,
                last.1,
                last.0,
                rss.len()
            );
        }

        // The flood: 10x the rate, every setpoint matched to its state.
        let flood_s: f64 = std::env::var("FLOOD_S")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(5.0);
        let to = format!("127.0.0.1:{port}").parse().unwrap();
        let mut flood = SyntheticAutopilot::new(to, t_us + 1_000_000, 1)
            .await
            .unwrap();
        let f = flood
            .flood(2500.0, Duration::from_secs_f64(flood_s), None)
            .await;
        let kernel_drops = loadgen::udp_drops(port).unwrap_or(0);
        let us = |d: Duration| d.as_secs_f64() * 1e6;
        println!(
            "bridge flood, {flood_s} s at 2500 Hz: {} states, {} answered, p50 {:.1} us, p99 {:.1} us, max {:.1} us, kernel drops at the bridge's socket {kernel_drops}",
            f.states,
            f.answered,
            us(loadgen::percentile(&f.latencies, 0.5)),
            us(loadgen::percentile(&f.latencies, 0.99)),
            us(f.latencies.last().copied().unwrap_or_default())
        );
        let _ = stop.send(());
        let r = task.join().unwrap().unwrap();
        let rows = csv::Reader::from_path(logs.path().join("setpoints.csv"))
            .unwrap()
            .records()
            .count();
        println!(
            "bridge: {} control steps, {} setpoints sent, {} rows in setpoints.csv, intake queue overflow {}",
            r.control_steps, r.setpoints_sent, rows, r.queue_overflow
        );
    });
}
