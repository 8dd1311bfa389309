//! The live view and the MCAP record, as a user meets them: a Foxglove WebSocket client during the
//! demo, the demo's MCAP read back with Python's `mcap`, and a bridge's MCAP after SIGTERM and
//! after `kill -9`.
//!
//! The clients are Python (`tests/live/`): `websockets` and `mcap` from PyPI, which `.ci/run`
//! installs. Each test fails, saying so, when they are missing.

use slungload::demo;
use slungload::sitl_server::{self, Counters};
use slungload_sitl::stock::Flavor;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/live")
        .join(name)
}

fn python_has_the_clients() {
    let ok = Command::new("python3")
        .args(["-c", "import websockets, mcap"])
        .status()
        .is_ok_and(|s| s.success());
    assert!(
        ok,
        "these tests need Python's websockets and mcap: python3 -m pip install websockets mcap (.ci/run does)"
    );
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The JSON report a script printed, and whether it passed.
fn report(output: &Output) -> (bool, serde_json::Value) {
    let stdout = String::from_utf8_lossy(&output.stdout);
    let value = serde_json::from_str(&stdout).unwrap_or_else(|e| {
        panic!(
            "not a report ({e}): {stdout}\n{}",
            String::from_utf8_lossy(&output.stderr)
        )
    });
    (output.status.success(), value)
}

fn read_mcap(dir: &Path, truncated: bool) -> (bool, serde_json::Value) {
    read_mcap_with(dir, truncated, &[])
}

fn read_mcap_with(dir: &Path, truncated: bool, args: &[&str]) -> (bool, serde_json::Value) {
    let mut command = Command::new("python3");
    command.arg(script("read_mcap.py")).arg(dir).args(args);
    if truncated {
        command.arg("--truncated");
    }
    report(&command.output().unwrap())
}

/// The demo serves its flight live: a Foxglove client subscribes to every channel and gets each
/// at the rate it claims; afterwards the demo's MCAP holds the same channels, its setpoint
/// messages are the rows of setpoints.csv, and it holds every topic and field that the layout in
/// docs/ plots.
#[test]
fn a_foxglove_client_sees_every_channel_of_the_demo_at_its_rate_and_the_mcap_matches_the_csv() {
    python_has_the_clients();
    let out = tempfile::tempdir().unwrap();
    let address = format!("127.0.0.1:{}", free_port());
    let speedup = 5.0;
    let demo = Command::new(env!("CARGO_BIN_EXE_slungload"))
        .args(["demo", "--fly", "20", "--live", &address, "--out"])
        .arg(out.path())
        .arg("--speedup")
        .arg(speedup.to_string())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let expect = [
        "/bridge/scene",
        "/bridge/series",
        "/bridge/state",
        "/bridge/setpoint",
        "/bridge/status",
        "/bridge/health",
        "/bridge/load_pose",
        "/tf",
        "/log",
        "/truth/scene",
        "/truth/series",
        "/truth/state",
    ]
    .join(",");
    let client = Command::new("python3")
        .arg(script("foxglove_client.py"))
        .args(["--address", &address, "--seconds", "8", "--expect", &expect])
        .arg("--speedup")
        .arg(speedup.to_string())
        .output()
        .unwrap();
    let demo_output = demo.wait_with_output().unwrap();
    let (client_ok, client_report) = report(&client);
    assert!(client_ok, "the live view: {client_report:#}");
    let channels = client_report["channels"].as_array().unwrap();
    assert!(channels.len() >= 12, "{client_report:#}");
    assert!(
        demo_output.status.success(),
        "the demo failed: {}",
        String::from_utf8_lossy(&demo_output.stderr)
    );

    // The layout in docs/ opens panels on what the demo records.
    let layout = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/foxglove_layout.json");
    let (mcap_ok, mcap_report) = read_mcap_with(
        &out.path().join("bridge"),
        false,
        &["--layout", layout.to_str().unwrap()],
    );
    assert!(mcap_ok, "the demo's MCAP: {mcap_report:#}");
    assert!(
        mcap_report["layout_paths"].as_u64().unwrap() >= 15,
        "{mcap_report:#}"
    );
    let recorded: Vec<&str> = mcap_report["channels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["topic"].as_str().unwrap())
        .collect();
    for c in channels {
        let topic = c["topic"].as_str().unwrap();
        assert!(
            recorded.contains(&topic),
            "{topic} is live but not recorded"
        );
    }
    assert!(mcap_report["setpoint_rows"].as_u64().unwrap() > 1000);
}

/// Rows in `file` (a CSV with a header), 0 before it exists.
fn rows(file: &Path) -> usize {
    std::fs::read_to_string(file).map_or(0, |t| t.lines().count().saturating_sub(1))
}

/// A child process that is killed if the test panics before it ends (else it outlives the test).
struct KilledOnDrop(std::process::Child);

impl Drop for KilledOnDrop {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

/// A bridge process against the bundled SITL (in this process), logging to `dir`, once it has
/// logged `setpoints` rows; then `signal` ends it.
async fn fly_a_bridge_until(
    dir: &Path,
    setpoints: usize,
    signal: &str,
) -> std::process::ExitStatus {
    let (sitl, _) = demo::default_configs(Flavor::Px4).unwrap();
    let mut sitl = sitl.on_loopback();
    sitl.speedup = 2.0;
    let links = sitl_server::bind(&sitl).await.unwrap();
    let (_, offboard) = links.local_addrs();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let sitl_task = tokio::spawn(sitl_server::run(
        sitl,
        links,
        Arc::new(Counters::default()),
        async {
            let _ = stopped.await;
        },
    ));
    let mut bridge = KilledOnDrop(
        Command::new(env!("CARGO_BIN_EXE_slungload"))
            .args(["bridge", "--link", &format!("udpout:{offboard}"), "--log"])
            .arg(dir)
            .arg("--tuning-file")
            .arg(dir.join("tuning.toml"))
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let started = Instant::now();
    while rows(&dir.join("setpoints.csv")) < setpoints {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the bridge logged {} setpoints in 60 s",
            rows(&dir.join("setpoints.csv"))
        );
        assert!(bridge.0.try_wait().unwrap().is_none(), "the bridge stopped");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let ok = Command::new("kill")
        .args([signal, &bridge.0.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok);
    let status = bridge.0.wait().unwrap();
    let _ = stop.send(());
    sitl_task.await.unwrap().unwrap();
    status
}

/// SIGTERM, as systemd stops the service: the bridge finishes its MCAP, which reads whole, its
/// setpoints the rows of setpoints.csv.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bridge_stopped_by_sigterm_leaves_a_whole_mcap_that_matches_its_csv() {
    python_has_the_clients();
    let dir = tempfile::tempdir().unwrap();
    let status = fly_a_bridge_until(dir.path(), 60, "-TERM").await;
    assert!(status.success(), "{status}");
    let (ok, report) = read_mcap(dir.path(), false);
    assert!(ok, "{report:#}");
    assert!(report["setpoint_messages"].as_u64().unwrap() >= 60);
}

/// `kill -9`: no summary, perhaps a chunk cut, and still every whole chunk reads, its setpoints
/// the first rows of setpoints.csv.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bridge_killed_leaves_an_mcap_that_reads_up_to_its_last_chunk() {
    python_has_the_clients();
    let dir = tempfile::tempdir().unwrap();
    let status = fly_a_bridge_until(dir.path(), 60, "-KILL").await;
    assert!(!status.success());
    let flush_s = slungload::bridge::log_writer::LOG_FLUSH_S.to_string();
    let (ok, report) = read_mcap_with(dir.path(), true, &["--flush-s", &flush_s]);
    assert!(ok, "{report:#}");
    assert_eq!(
        report["complete"], false,
        "a killed file has no footer: {report:#}"
    );
    // Chunks are finished with each flush of the CSV's rows: the rows the CSV had at the kill are
    // in the MCAP, but for those of the last flush (the reader counts them from the rows' own
    // wall-clock stamps). On the ground the passive stream lasts until the slack cable's hold
    // stops it, a second or so: most of its rows may fall in the last flush.
    let messages = report["setpoint_messages"].as_u64().unwrap();
    let before_last_flush = report["rows_before_the_last_flush"].as_u64().unwrap();
    assert!(messages >= before_last_flush.max(1), "{report:#}");
    // And a file damaged before its end is not taken for a cut one.
    let damaged = tempfile::tempdir().unwrap();
    std::fs::copy(
        dir.path().join("setpoints.csv"),
        damaged.path().join("setpoints.csv"),
    )
    .unwrap();
    let mut bytes = std::fs::read(dir.path().join("flight.mcap")).unwrap();
    let inner = first_chunk_records(&bytes);
    bytes[inner + 1..inner + 9].copy_from_slice(&[0xff; 8]);
    std::fs::write(damaged.path().join("flight.mcap"), bytes).unwrap();
    let (ok, report) = read_mcap_with(damaged.path(), true, &["--flush-s", &flush_s]);
    assert!(!ok, "{report:#}");
    assert!(
        report["problem"].as_str().unwrap().contains("corrupt"),
        "{report:#}"
    );
}

/// Where the records inside an MCAP file's first chunk start: after the magic, records are an
/// opcode byte, a u64 length and the content; a chunk (0x06) holds its times, size and CRC, its
/// compression's name, and its records' length before them.
fn first_chunk_records(mcap: &[u8]) -> usize {
    let u64_at = |at: usize| u64::from_le_bytes(mcap[at..at + 8].try_into().unwrap()) as usize;
    let mut at = 8;
    while mcap[at] != 0x06 {
        at += 9 + u64_at(at + 1);
    }
    let compression = at + 9 + 8 + 8 + 8 + 4;
    let name_len = u32::from_le_bytes(mcap[compression..compression + 4].try_into().unwrap());
    compression + 4 + name_len as usize + 8
}

/// `sim` records its flight (`/sim/...`, every row in `/sim/state`), and with `--live` replays it
/// at its own pace to a client, once one connects.
#[test]
fn the_sim_records_its_flight_and_replays_it_live_to_a_client() {
    python_has_the_clients();
    let out = tempfile::tempdir().unwrap();
    let address = format!("127.0.0.1:{}", free_port());
    let sim = Command::new(env!("CARGO_BIN_EXE_slungload"))
        .args([
            "sim",
            "--scenario",
            "paper",
            "--duration",
            "4",
            "--no-plots",
        ])
        .args(["--live", &address, "--out"])
        .arg(out.path())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let client = Command::new("python3")
        .arg(script("foxglove_client.py"))
        .args(["--address", &address, "--seconds", "2.5"])
        .args([
            "--expect",
            "/sim/scene,/sim/series,/sim/state,/sim/load_pose,/tf",
        ])
        .output()
        .unwrap();
    let sim_output = sim.wait_with_output().unwrap();
    assert!(
        sim_output.status.success(),
        "{}",
        String::from_utf8_lossy(&sim_output.stderr)
    );
    let (ok, client_report) = report(&client);
    assert!(ok, "the replay: {client_report:#}");

    let bytes = std::fs::read(out.path().join("flight.mcap")).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let rows = std::fs::read_to_string(out.path().join("state.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    let state = summary
        .channels
        .values()
        .find(|c| c.topic == "/sim/state")
        .expect("a /sim/state channel");
    let stats = summary.stats.unwrap();
    assert_eq!(stats.channel_message_counts[&state.id] as usize, rows);
}
