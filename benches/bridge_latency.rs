//! Latency of the bridge on loopback: from a load-state datagram in to the SET_ATTITUDE_TARGET
//! datagram out, p50 and p99; then the same for a minimal pymavlink relay (receive the state, send a
//! fixed setpoint, stamped with the state's time as the bridge stamps its own) in the same run, when
//! pymavlink is installed, and for the floor of this machine, a blocking Rust echo. The harness is a
//! blocking socket on a thread (`loadgen`), and times each answer by the kernel's stamp of when it
//! reached the harness's socket: its own wake-up is in no figure. The bridge is timed as configured
//! by default, with `busy_poll`, and (on a machine with CPUs 0 and 1) with `busy_poll` and
//! `control_cpu = 1` while the harness keeps to CPU 0, as on a companion with a core given to it.
//! Then a 250 Hz stream held for a while, counting missed deadlines (a state whose setpoint is not
//! back within the 4 ms period), with the process's memory sampled every second and every
//! setpoint's log row counted; then a flood at 10x the rate.
//!
//! Last, the live view's cost: a bridge without it and one serving it to a subscribed Foxglove
//! client (`tests/live/foxglove_client.py`, Python's `websockets`), back to back, p99 of each.
//!
//! `cargo bench --bench bridge_latency` (`SOAK_S=600` for the 10-minute soak, default 20 s, with the
//! floor soaked beside it; `SOAK_BUSY=1` soaks the bridge with `busy_poll` on CPU 1 of its own;
//! `FLOOD_S`, default 5 s).

use slungload::bridge::{self, host, BridgeConfig};
use slungload::loadgen::{self, SyntheticAutopilot, PERIOD};
use slungload::wire::{self, dialect::*, MavMessage};
use std::time::Duration;

fn free_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// Latencies of `samples` cycles against whatever listens on `port`, which stamps its setpoints
/// with the state's time as the bridge does. The autopilot's clock starts at `t_us` (it must not go
/// back for a peer that has seen it).
fn measure(port: u16, samples: u64, t_us: u64, rss: bool) -> (loadgen::RateFigures, u64) {
    let to = format!("127.0.0.1:{port}").parse().unwrap();
    let mut ap = SyntheticAutopilot::new(to, t_us, 4).unwrap();
    // Warm up: let the peer see the autopilot and settle.
    ap.hold_rate(PERIOD, 250, None);
    let figures = ap.hold_rate(PERIOD, samples, rss.then_some(None));
    (figures, ap.time_us())
}

/// The floor: the least any companion can do on this machine, in Rust, with a blocking socket on a
/// thread of its own: receive, decode, answer each load state with a fixed setpoint stamped with
/// its time. What it measures is the machine's wake-ups and loopback, not a controller.
fn spawn_floor_echo() -> u16 {
    let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = socket.local_addr().unwrap().port();
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 65536];
        while let Ok((n, from)) = socket.recv_from(&mut buf) {
            for frame in wire::decode(&buf[..n]).frames {
                if let (MavMessage::ODOMETRY(state), 25) =
                    (&frame.message, frame.header.component_id)
                {
                    let setpoint = MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                        time_boot_ms: (state.time_usec / 1000) as u32,
                        q: [1.0, 0.0, 0.0, 0.0],
                        thrust: 0.49,
                        ..Default::default()
                    });
                    let _ =
                        socket.send_to(&wire::encode(&wire::header(1, 191, 0), &setpoint), from);
                }
            }
        }
    });
    port
}

/// The hypervisor's steal on each vCPU, sampled every 100 ms on a thread of its own, into storage
/// written through before the soak (so that the memory the soak samples does not grow with it).
struct StealSampler {
    sampling: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<StealLog>,
}

/// What [`StealSampler`] saw: when each sample was taken, and each vCPU's steal then.
struct StealLog {
    at: Vec<std::time::Instant>,
    /// `cpus` values per sample, in order.
    steal: Vec<Duration>,
    cpus: usize,
}

impl StealSampler {
    fn start(slots: usize) -> StealSampler {
        let sampling = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(true));
        let cpus = loadgen::steal_per_cpu().map_or(0, |v| v.len());
        let mut log = StealLog {
            at: vec![std::time::Instant::now(); slots],
            steal: vec![Duration::ZERO; slots * cpus],
            cpus,
        };
        let running = sampling.clone();
        let thread = std::thread::spawn(move || {
            let mut taken = 0;
            while running.load(std::sync::atomic::Ordering::Relaxed) && taken < slots {
                if let Some(steal) = loadgen::steal_per_cpu().filter(|v| v.len() == cpus) {
                    log.at[taken] = std::time::Instant::now();
                    log.steal[taken * cpus..(taken + 1) * cpus].copy_from_slice(&steal);
                    taken += 1;
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            log.at.truncate(taken);
            log.steal.truncate(taken * cpus);
            log
        });
        StealSampler { sampling, thread }
    }

    fn stop(self) -> StealLog {
        self.sampling
            .store(false, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap()
    }
}

impl StealLog {
    fn sample(&self, i: usize) -> &[Duration] {
        &self.steal[i * self.cpus..(i + 1) * self.cpus]
    }

    /// The most any one vCPU lost between samples `a` and `b`.
    fn most_lost(&self, a: usize, b: usize) -> Duration {
        let (a, b) = (self.sample(a), self.sample(b));
        b.iter()
            .zip(a)
            .map(|(b, a)| *b - *a)
            .max()
            .unwrap_or_default()
    }

    /// All vCPUs together, over the whole log.
    fn total(&self) -> Option<Duration> {
        let last = self.at.len().checked_sub(1)?;
        let (a, b) = (self.sample(0), self.sample(last));
        Some(b.iter().zip(a).map(|(b, a)| *b - *a).sum())
    }

    /// The most any one vCPU lost within 200 ms of `t` (the samples' 100 ms and /proc/stat's
    /// 10 ms resolution make the window that wide).
    fn near(&self, t: std::time::Instant) -> Duration {
        let span = Duration::from_millis(200);
        let before = self.at.iter().rposition(|at| *at + span <= t);
        let after = self.at.iter().position(|at| *at >= t + span);
        match (before, after) {
            (Some(a), Some(b)) => self.most_lost(a, b),
            _ => Duration::ZERO,
        }
    }
}

/// The calling thread kept to CPU 0 until this is dropped: the harness's side of a bridge that has
/// CPU 1 to itself. (Threads spawned meanwhile inherit it.)
struct OnCpu0 {
    mask_before: nix::sched::CpuSet,
}

impl OnCpu0 {
    fn pin() -> OnCpu0 {
        let mask_before = nix::sched::sched_getaffinity(nix::unistd::Pid::from_raw(0)).unwrap();
        host::pin_to(0).unwrap();
        OnCpu0 { mask_before }
    }
}

impl Drop for OnCpu0 {
    fn drop(&mut self) {
        let _ = nix::sched::sched_setaffinity(nix::unistd::Pid::from_raw(0), &self.mask_before);
    }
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

/// The live view's cost to the loop: a bridge without it, then one serving it to a Foxglove client
/// subscribed to every channel (`tests/live/foxglove_client.py`), back to back, three rounds of
/// each taken in turn so that the machine's drift falls on both; p99 of each's pooled latencies.
fn live_view_on_and_off(samples: u64) {
    let rounds = 3;
    let (mut off, mut on) = (empty_figures(), empty_figures());
    for _ in 0..rounds {
        let bridge = BenchBridge::start(false, None);
        pool(&mut off, measure(bridge.port, samples, 0, false).0);
        bridge.stop();
        match measure_with_a_client(samples) {
            Ok(figures) => pool(&mut on, figures),
            Err(why) => {
                println!("live view: {why}");
                return;
            }
        }
    }
    let off_p99 = report(&format!("bridge, live view off ({rounds} rounds)"), &off);
    let on_p99 = report(
        &format!("bridge, live view on, a Foxglove client subscribed ({rounds} rounds)"),
        &on,
    );
    if let (Some(on), Some(off)) = (on_p99, off_p99) {
        println!(
            "p99 ratio live view on / off: {:.3}",
            on.as_secs_f64() / off.as_secs_f64()
        );
    }
}

fn empty_figures() -> loadgen::RateFigures {
    loadgen::RateFigures {
        states: 0,
        latencies: Vec::new(),
        missed: 0,
        missed_at: Vec::new(),
        rss_kib: Vec::new(),
    }
}

fn pool(into: &mut loadgen::RateFigures, figures: loadgen::RateFigures) {
    into.states += figures.states;
    into.missed += figures.missed;
    into.latencies.extend(figures.latencies);
    into.latencies.sort();
}

/// One bridge serving the live view to a client subscribed to every channel, measured.
fn measure_with_a_client(samples: u64) -> Result<loadgen::RateFigures, &'static str> {
    let address: std::net::SocketAddr = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap()
    };
    let bridge = BenchBridge::start_with(false, None, Some(address));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/live/foxglove_client.py");
    let client = std::process::Command::new("python3")
        .arg(script)
        .args(["--address", &address.to_string(), "--seconds", "600"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn();
    let Ok(mut client) = client else {
        bridge.stop();
        return Err("no client (python3 did not start)");
    };
    // The client says when it has subscribed; what else it says is read and dropped.
    let (said, subscribed) = std::sync::mpsc::channel();
    if let Some(err) = client.stderr.take() {
        std::thread::spawn(move || {
            for line in std::io::BufRead::lines(std::io::BufReader::new(err)).map_while(Result::ok)
            {
                if line.starts_with("subscribed") {
                    let _ = said.send(());
                }
            }
        });
    }
    let result = match subscribed.recv_timeout(Duration::from_secs(60)) {
        Ok(()) => Ok(measure(bridge.port, samples, 0, false).0),
        Err(_) => Err("the client did not subscribe (is Python's websockets installed?)"),
    };
    let _ = client.kill();
    bridge.stop();
    result
}

/// A bridge on a thread and a single-threaded runtime of its own, as `slungload bridge` runs it,
/// with its logs on (as deployed: the soak checks that every setpoint has its row).
struct BenchBridge {
    port: u16,
    stop: tokio::sync::oneshot::Sender<()>,
    thread: std::thread::JoinHandle<Result<bridge::BridgeReport, bridge::BridgeError>>,
    logs: tempfile::TempDir,
}

impl BenchBridge {
    fn start(busy_poll: bool, control_cpu: Option<usize>) -> BenchBridge {
        Self::start_with(busy_poll, control_cpu, None)
    }

    /// With `live`, the live view served there.
    fn start_with(
        busy_poll: bool,
        control_cpu: Option<usize>,
        live: Option<std::net::SocketAddr>,
    ) -> BenchBridge {
        let port = free_port();
        let mut config = BridgeConfig::built_in(false);
        config.live = live.map(|address| slungload::view::LiveConfig { address });
        config.link = format!("udpin:127.0.0.1:{port}");
        let logs = tempfile::tempdir().unwrap();
        config.log_dir = Some(logs.path().to_path_buf());
        config.tuning_file = None;
        config.busy_poll = busy_poll;
        config.control_cpu = control_cpu;
        let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            rt.block_on(bridge::run(config, async {
                let _ = stopped.await;
            }))
        });
        BenchBridge {
            port,
            stop,
            thread,
            logs,
        }
    }

    fn stop(self) -> (bridge::BridgeReport, usize, tempfile::TempDir) {
        let _ = self.stop.send(());
        let report = self.thread.join().unwrap().unwrap();
        let rows = csv::Reader::from_path(self.logs.path().join("setpoints.csv"))
            .unwrap()
            .records()
            .count();
        (report, rows, self.logs)
    }
}

fn main() {
    let bridge = BenchBridge::start(false, None);
    let port = bridge.port;
    let samples = 5000;
    let (figures, _) = measure(port, samples, 0, false);
    let bridge_p99 = report("bridge (state in -> SET_ATTITUDE_TARGET out)", &figures);
    let busy = BenchBridge::start(true, None);
    let (busy_figures, _) = measure(busy.port, samples, 0, false);
    let busy_p99 = report("bridge with busy_poll = true", &busy_figures);
    busy.stop();
    let pinned_p99 = if host::may_run_on(0) && host::may_run_on(1) {
        let pinned = BenchBridge::start(true, Some(1));
        let on_cpu0 = OnCpu0::pin();
        let (pinned_figures, _) = measure(pinned.port, samples, 0, false);
        drop(on_cpu0);
        pinned.stop();
        report(
            "bridge with busy_poll = true, control_cpu = 1, harness on CPU 0",
            &pinned_figures,
        )
    } else {
        None
    };
    let (floor, _) = measure(spawn_floor_echo(), samples, 0, false);
    let floor_p99 = report("floor: blocking Rust echo (fixed setpoint)", &floor);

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
                let (figures, _) = measure(relay_port, samples, 0, false);
                if let Some(relay_p99) = report("pymavlink relay (fixed setpoint)", &figures) {
                    for (name, p99) in [
                        ("bridge", bridge_p99),
                        ("bridge, busy_poll", busy_p99),
                        ("bridge, busy_poll, control_cpu", pinned_p99),
                        ("floor", floor_p99),
                    ] {
                        if let Some(p99) = p99 {
                            println!(
                                "p99 ratio {name} / pymavlink relay: {:.3}",
                                p99.as_secs_f64() / relay_p99.as_secs_f64()
                            );
                        }
                    }
                }
            } else {
                println!("pymavlink relay did not start (is pymavlink installed?)");
            }
            let _ = child.kill();
        }
        Err(e) => println!("pymavlink relay not run: {e}"),
    }

    // The soak: a 250 Hz stream held, counting missed deadlines, with the memory sampled. The
    // floor is soaked beside it, in the same minutes, half a period out of step: what it misses is
    // what this machine misses on its own, and a miss of both within the same half-second is the
    // machine's, not the bridge's.
    let soak_s: f64 = std::env::var("SOAK_S")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20.0);
    let cycles = (soak_s * 250.0) as u64;
    // `SOAK_BUSY=1`: soak a bridge that has CPU 1 to itself and polls (`busy_poll`, `control_cpu =
    // 1`), everything else on CPU 0, as on a companion with a core given to the control loop.
    let busy_soak =
        std::env::var("SOAK_BUSY").is_ok() && host::may_run_on(0) && host::may_run_on(1);
    // A fresh bridge: one left without states since its own measurement has held, run out its
    // hold and stopped its stream, as it must, until an operator re-arms it.
    let soaked = BenchBridge::start(busy_soak, busy_soak.then_some(1));
    let on_cpu0 = busy_soak.then(OnCpu0::pin);
    let soaked_name = if busy_soak {
        "bridge (busy_poll, control_cpu = 1)"
    } else {
        "bridge"
    };
    let (soak_port, soak_t_us) = (soaked.port, 0);
    let floor_port = spawn_floor_echo();
    let sampler = StealSampler::start((soak_s * 10.0) as usize + 100);
    // The soak proper starts after the harness's 1 s warm-up.
    let soak_started = std::time::Instant::now() + Duration::from_secs(1);
    // The same moment on CLOCK_MONOTONIC, the clock of `perf` traces (benches/vcpu_stalls.py).
    let soak_started_mono_s = nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC)
        .ok()
        .map(|t| t.tv_sec() as f64 + t.tv_nsec() as f64 * 1e-9 + 1.0);
    let beside = std::thread::spawn(move || {
        std::thread::sleep(PERIOD / 2);
        measure(floor_port, cycles, 0, false).0
    });
    let (figures, soak_end_us) = measure(soak_port, cycles, soak_t_us, true);
    let t_us = soak_end_us;
    let floor = beside.join().unwrap();
    drop(on_cpu0);
    let steal = sampler.stop();
    let stolen = steal.total();
    report(
        &format!("{soaked_name} soak, {soak_s} s at 250 Hz"),
        &figures,
    );
    report(
        &format!("floor soaked beside it, {soak_s} s at 250 Hz"),
        &floor,
    );
    // A stall of the machine (the hypervisor, a kernel thread) can last longer than a period, and
    // then it makes each stream miss at a different moment: misses within half a second of the
    // other stream's are counted as shared.
    let window = Duration::from_millis(500);
    let near = |t: &std::time::Instant, others: &[std::time::Instant]| {
        others.iter().any(|o| {
            let gap = if o > t { *o - *t } else { *t - *o };
            gap < window
        })
    };
    let shared = figures
        .missed_at
        .iter()
        .filter(|t| near(t, &floor.missed_at))
        .count();
    // Each miss: when (s from the soak's start), and the most a vCPU lost to the hypervisor
    // around it (ms).
    let at = |misses: &[std::time::Instant]| {
        misses
            .iter()
            .map(|t| {
                format!(
                    "{:.1} s (steal {} ms)",
                    t.saturating_duration_since(soak_started).as_secs_f64(),
                    steal.near(*t).as_millis()
                )
            })
            .collect::<Vec<_>>()
    };
    let in_steal = |misses: &[std::time::Instant]| {
        misses
            .iter()
            .filter(|t| steal.near(**t) >= Duration::from_millis(10))
            .count()
    };
    if let Some(at) = soak_started_mono_s {
        println!("the soak started at {at:.3} s of CLOCK_MONOTONIC");
    }
    println!(
        "soak misses: bridge {} at {:?}, floor {} at {:?}; in a burst of steal (>= 10 ms on one vCPU within 200 ms): bridge {}, floor {}; bridge misses within {} ms of a floor miss: {shared}; hypervisor steal during the soak {}",
        figures.missed,
        at(&figures.missed_at),
        floor.missed,
        at(&floor.missed_at),
        in_steal(&figures.missed_at),
        in_steal(&floor.missed_at),
        window.as_millis(),
        stolen.map_or("unknown".into(), |d| format!("{} ms", d.as_millis())),
    );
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
    // On the soaked bridge, its stream going on.
    let to = format!("127.0.0.1:{soak_port}").parse().unwrap();
    let mut flood = SyntheticAutopilot::new(to, t_us + 1_000_000, 1).unwrap();
    let f = flood
        .flood(2500.0, Duration::from_secs_f64(flood_s), None)
        .unwrap();
    let kernel_drops = loadgen::udp_drops(soak_port).unwrap_or(0);
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    println!(
        "bridge flood, {flood_s} s at 2500 Hz: {} states, {} answered, p50 {:.1} us, p99 {:.1} us, max {:.1} us, kernel drops at the bridge's socket {kernel_drops}",
        f.states,
        f.answered,
        us(loadgen::percentile(&f.latencies, 0.5)),
        us(loadgen::percentile(&f.latencies, 0.99)),
        us(f.latencies.last().copied().unwrap_or_default())
    );
    for (name, bridge) in [("bridge, first measured", bridge), (soaked_name, soaked)] {
        let (r, rows, _logs) = bridge.stop();
        println!(
            "{name}: {} control steps, {} setpoints sent, {} rows in setpoints.csv, kernel drops at its socket {:?}",
            r.control_steps, r.setpoints_sent, rows, r.kernel_drops
        );
    }
    // Last: its fresh bridges leave the soaked one no gap in its stream.
    live_view_on_and_off(samples);
}
