//! The real `slungload bridge` binary under load and when killed: a short soak at 250 Hz with its
//! memory sampled, a flood at 10x the rate, SIGTERM and `kill -9` while it streams. A synthetic
//! autopilot over loopback UDP feeds it (`slungload::loadgen`).
//!
//! Timing is reported here, not asserted (CI's machine is shared): the deadline figures come from
//! `cargo bench --bench bridge_latency` (docs/robustness.md, section 4). What is asserted: memory flat,
//! no row lost, drops counted, files that parse.

use slungload::loadgen::{self, SyntheticAutopilot, PERIOD};
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// These are load tests: one at a time, or they measure each other.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// A `slungload bridge` child listening on a free loopback port, logging under a temp dir.
struct Bridge {
    child: Child,
    port: u16,
    logs: Option<tempfile::TempDir>,
}

impl Bridge {
    fn start() -> Bridge {
        let port = std::net::UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let logs = tempfile::tempdir().unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_slungload"))
            .current_dir(env!("CARGO_MANIFEST_DIR"))
            .args([
                "bridge",
                "--link",
                &format!("udpin:127.0.0.1:{port}"),
                "--log",
            ])
            .arg(logs.path())
            .arg("--tuning-file")
            .arg(logs.path().join("tuning.toml"))
            .env("RUST_LOG", "warn")
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        Bridge {
            child,
            port,
            logs: Some(logs),
        }
    }

    fn address(&self) -> std::net::SocketAddr {
        format!("127.0.0.1:{}", self.port).parse().unwrap()
    }

    fn signal(&self, signal: &str) {
        let ok = Command::new("kill")
            .args([signal, &self.child.id().to_string()])
            .status()
            .unwrap()
            .success();
        assert!(ok, "kill {signal}");
    }

    /// Waits for the exit (at most 20 s) and returns the status and what it printed.
    fn wait(mut self) -> (std::process::ExitStatus, String, tempfile::TempDir) {
        let give_up = Instant::now() + Duration::from_secs(20);
        let status = loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                break status;
            }
            assert!(Instant::now() < give_up, "the bridge did not exit");
            std::thread::sleep(Duration::from_millis(20));
        };
        let mut out = String::new();
        std::io::Read::read_to_string(&mut self.child.stdout.take().unwrap(), &mut out).unwrap();
        (status, out, self.logs.take().unwrap())
    }

    /// SIGTERM, then its closing report (the JSON it prints).
    fn stop(self) -> (serde_json::Value, tempfile::TempDir) {
        self.signal("-TERM");
        let (status, out, logs) = self.wait();
        assert!(status.success(), "{status}: {out}");
        (serde_json::from_str(&out).unwrap(), logs)
    }
}

impl Drop for Bridge {
    fn drop(&mut self) {
        let _ = self.child.kill();
    }
}

fn autopilot(bridge: &Bridge) -> SyntheticAutopilot {
    let mut ap = SyntheticAutopilot::new(bridge.address(), 0, 4).unwrap();
    assert!(
        ap.wait_for_bridge(Duration::from_secs(20)),
        "the bridge never answered"
    );
    ap
}

/// Every row of a CSV log, each parsed (a row that does not parse fails), and whether the file
/// ends on a row boundary.
fn rows(path: &Path) -> (Vec<csv::StringRecord>, bool) {
    let bytes = std::fs::read(path).unwrap();
    let whole = bytes.is_empty() || bytes.ends_with(b"\n");
    let rows = csv::Reader::from_reader(&bytes[..])
        .records()
        .collect::<Result<Vec<_>, _>>()
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    (rows, whole)
}

fn setpoint_rows(logs: &Path) -> Vec<csv::StringRecord> {
    let (rows, whole) = rows(&logs.join("setpoints.csv"));
    assert!(whole, "setpoints.csv ends inside a row");
    rows
}

fn report_u64(report: &serde_json::Value, key: &str) -> u64 {
    report[key]
        .as_u64()
        .unwrap_or_else(|| panic!("no {key} in {report}"))
}

fn print_latencies(what: &str, latencies: &[Duration], missed: u64) {
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    eprintln!(
        "{what}: {} answered, p50 {:.0} us, p99 {:.0} us, max {:.0} us, missed 4 ms deadlines {missed} (shared machine: reported, not asserted)",
        latencies.len(),
        us(loadgen::percentile(latencies, 0.5)),
        us(loadgen::percentile(latencies, 0.99)),
        us(latencies.last().copied().unwrap_or_default())
    );
}

#[test]
fn short_soak_at_250_hz_keeps_memory_flat_and_every_row() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let bridge = Bridge::start();
    let mut ap = autopilot(&bridge);
    let pid = bridge.child.id();
    let soak_s = 15;
    let figures = ap.hold_rate(PERIOD, soak_s * 250, Some(Some(pid)));
    let (report, logs) = bridge.stop();
    print_latencies("soak 15 s at 250 Hz", &figures.latencies, figures.missed);
    eprintln!("soak RSS (s, KiB): {:?}", figures.rss_kib);
    // Flat: after a 3 s warm-up, the bridge's memory grows by less than 1 MiB.
    let growth = loadgen::rss_growth_kib(&figures.rss_kib, 3.0).expect("RSS samples");
    assert!(
        growth < 1024,
        "RSS grew {growth} KiB: {:?}",
        figures.rss_kib
    );
    let sent = report_u64(&report, "setpoints_sent");
    assert!(sent >= figures.latencies.len() as u64);
    assert!(sent > soak_s * 250 / 2, "{sent} setpoints in {soak_s} s");
    assert_eq!(report_u64(&report, "setpoint_rows"), sent, "{report}");
    assert_eq!(setpoint_rows(logs.path()).len() as u64, sent);
}

#[test]
fn a_flood_at_ten_times_the_rate_is_bounded_and_every_row_kept() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let bridge = Bridge::start();
    let ap = autopilot(&bridge);
    let pid = bridge.child.id();
    // 1 ms of autopilot clock per cycle, so that each setpoint names its state at 2500 cycles/s.
    let mut flood = SyntheticAutopilot::new(bridge.address(), ap.time_us() + 1_000_000, 1).unwrap();
    let figures = flood
        .flood(2500.0, Duration::from_secs(6), Some(Some(pid)))
        .unwrap();
    // The kernel's drops at both ends: the bridge's socket (its only intake queue), and the
    // autopilot's (setpoints back).
    let at_bridge = loadgen::udp_drops(bridge.port).unwrap_or(0);
    let kernel_drops = at_bridge + loadgen::udp_drops(flood.local_port()).unwrap_or(0);
    // Afterwards the normal stream is answered at once: nothing was left queued.
    let mut after =
        SyntheticAutopilot::new(bridge.address(), flood.time_us() + 1_000_000, 4).unwrap();
    let calm = after.hold_rate(PERIOD, 250, None);
    let (report, logs) = bridge.stop();
    print_latencies("flood 6 s at 2500 Hz", &figures.latencies, 0);
    print_latencies(
        "after the flood, 1 s at 250 Hz",
        &calm.latencies,
        calm.missed,
    );
    // The bridge counts the drops at its own socket, as the kernel does.
    let counted = report_u64(&report, "kernel_drops");
    assert_eq!(counted, at_bridge, "{report}");
    eprintln!(
        "flood: {} states ({:.0}/s, {} datagrams/s), {} answered, {} other setpoints (watchdog holds), kernel drops {kernel_drops} datagrams ({counted} counted by the bridge at its socket), RSS (s, KiB) {:?}",
        figures.states,
        figures.states as f64 / figures.elapsed.as_secs_f64(),
        (3.0 * figures.states as f64 / figures.elapsed.as_secs_f64()).round(),
        figures.answered,
        figures.unmatched,
        figures.rss_kib
    );
    // Every state is answered or one of its frames was dropped where it is counted, by the kernel
    // (one datagram per frame). (Setpoints that answer no state are the watchdog's holds, when a
    // lost load state left a gap.)
    let unanswered = figures.states - figures.answered;
    assert!(
        unanswered <= kernel_drops,
        "{unanswered} states neither answered nor counted as dropped ({kernel_drops} datagrams)"
    );
    // Bounded: the worst answer is far from what a queue without limit would make of 6 s of
    // overload (seconds); the bound is loose because the machine is shared (figures: the bench).
    let worst = figures.latencies.last().copied().unwrap_or_default();
    assert!(worst < Duration::from_secs(1), "worst {worst:?}");
    assert!(
        !calm.latencies.is_empty(),
        "nothing answered after the flood"
    );
    let growth = loadgen::rss_growth_kib(&figures.rss_kib, 1.0).expect("RSS samples");
    assert!(growth < 2048, "RSS grew {growth} KiB under the flood");
    let sent = report_u64(&report, "setpoints_sent");
    assert_eq!(setpoint_rows(logs.path()).len() as u64, sent);
}

#[test]
fn sigterm_while_streaming_loses_nothing() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let bridge = Bridge::start();
    let mut ap = autopilot(&bridge);
    let before = ap.hold_rate(PERIOD, 500, None);
    // The signal lands while states keep coming: 300 ms into a stream of 1 s.
    let pid = bridge.child.id();
    let streaming = std::thread::spawn(move || {
        let figures = ap.hold_rate(PERIOD, 250, None);
        (figures.latencies.len(), figures.missed)
    });
    std::thread::sleep(Duration::from_millis(300));
    let ok = Command::new("kill")
        .args(["-TERM", &pid.to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let (status, out, logs) = bridge.wait();
    let (during, unanswered) = streaming.join().unwrap();
    assert!(status.success(), "{status}");
    // While streaming: answered up to the signal, and silent for the rest of the stream after it
    // (a few missed answers besides are the machine's; 175 cycles came after the signal).
    assert!(
        during > 0 && unanswered >= 50,
        "{during} answered and {unanswered} not in the stream the signal cut"
    );
    let report: serde_json::Value = serde_json::from_str(&out).unwrap();
    let sent = report_u64(&report, "setpoints_sent");
    let received = before.latencies.len() + during;
    assert!(
        sent as usize >= received && received > 400,
        "{sent} sent, {received} received"
    );
    assert_eq!(report_u64(&report, "setpoint_rows"), sent);
    assert_eq!(setpoint_rows(logs.path()).len() as u64, sent, "{report}");
    let (states, whole) = rows(&logs.path().join("state.csv"));
    assert!(whole && !states.is_empty());
    eprintln!("SIGTERM: exit {status}, {sent} setpoints sent, {sent} rows in setpoints.csv, {received} received by the autopilot");
}

#[test]
fn kill_9_loses_at_most_the_last_second_and_the_logs_parse() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let bridge = Bridge::start();
    let mut ap = autopilot(&bridge);
    // Stream for 3 s, noting when each setpoint came back.
    let started = Instant::now();
    let mut answered_at: Vec<Instant> = Vec::new();
    while started.elapsed() < Duration::from_secs(3) {
        let sent = Instant::now();
        let (key, asked) = ap.send_cycle().unwrap();
        if let Some(at) = ap.answer(Some(key), asked, sent + PERIOD) {
            answered_at.push(at);
        }
        std::thread::sleep((sent + PERIOD).saturating_duration_since(Instant::now()));
    }
    let killed_at = Instant::now();
    bridge.signal("-KILL");
    let (status, _, logs) = bridge.wait();
    assert!(!status.success());
    let logged = setpoint_rows(logs.path()).len();
    let older_than_a_second = answered_at
        .iter()
        .filter(|&&t| t + Duration::from_secs(1) <= killed_at)
        .count();
    eprintln!(
        "kill -9: {} setpoints received, {logged} rows on disk, {older_than_a_second} of them older than 1 s at the kill",
        answered_at.len()
    );
    assert!(
        logged >= older_than_a_second && older_than_a_second > 250,
        "{logged} rows logged; {older_than_a_second} setpoints were older than 1 s"
    );
    let (states, whole) = rows(&logs.path().join("state.csv"));
    assert!(whole && !states.is_empty(), "state.csv ends inside a row");
    // The typed reader takes them too.
    let typed = slungload::output::read_state_csv(&logs.path().join("state.csv")).unwrap();
    assert_eq!(typed.len(), states.len());
}
