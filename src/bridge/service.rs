//! The bridge as a MAVLink service: the links, the log writer and the clock around the
//! [`Engine`], which does the rest. Like mini-redis's server, it only moves bytes and time:
//! `run(config, shutdown)`.

use super::config::BridgeConfig;
use super::engine::{BridgeReport, Engine, HealthRow, LogLine};
use super::error::BridgeError;
use super::log_writer;
use super::tuning;
use crate::wire::{Frame, MavMessage};
use mavlink::AsyncMavConnection;
use slungload_core::CompliantController;
use std::future::Future;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

/// The engine's periodic work comes this often, in the autopilot's time: its watchdog's
/// resolution, and the rate of the hold stream when states stop (100 Hz; PX4 wants more than 2 Hz).
/// Each tick wakes the bridge's thread, which on a small computer costs the next state's answer
/// a little, so it is no more often than the watchdog needs.
const TICK_PERIOD: Duration = Duration::from_millis(10);

/// Rows go to the log writer in batches at most this often (see [`Logs`]).
const LOG_BATCH: Duration = Duration::from_millis(20);

/// The engine's report with the counters the service keeps: frames that did not parse, drops at
/// the socket (`kernel_drops`, read from /proc by the caller), missed deadlines.
fn full_report(
    engine: &Engine,
    malformed: &AtomicU64,
    kernel_drops: Option<u64>,
    missed_deadlines: u64,
) -> BridgeReport {
    let mut report = engine.report().clone();
    report.malformed_frames = malformed.load(Ordering::Relaxed);
    report.kernel_drops = kernel_drops;
    report.missed_deadlines = missed_deadlines;
    report
}

/// The autopilot's seconds per wall second, for the loop's timers (1 until it is known).
fn clock_rate(engine: &Engine) -> f64 {
    Some(engine.clock_rate())
        .filter(|r| r.is_finite() && *r > 0.0)
        .unwrap_or(1.0)
}

/// Hands the rows the engine has made since the last batch to the log writer.
fn ship_logs(
    engine: &mut Engine,
    logs: &Option<std::sync::mpsc::Sender<Vec<LogLine>>>,
    failed: &mut bool,
) {
    let batch = engine.take_logs();
    if let Some(tx) = logs {
        if !batch.is_empty() && tx.send(batch).is_err() && !*failed {
            *failed = true;
            tracing::error!("the log writer stopped; rows are being lost");
        }
    }
}

type Connection = mavlink::AsyncConnection<MavMessage>;

/// Hands `frame` to the engine, keeping the worst time it took (the turnaround of a state).
fn receive(engine: &mut Engine, frame: Frame, wall_s: f64, worst_turnaround_s: &mut f64) {
    let arrived = Instant::now();
    engine.receive(frame, wall_s);
    *worst_turnaround_s = worst_turnaround_s.max(arrived.elapsed().as_secs_f64());
}

/// The next frame from `link` that the crate accepts (CRC and signature checked) and that parses;
/// frames that do not parse are counted in `malformed`. Without a link it never resolves.
async fn next_frame(link: Option<&Connection>, malformed: &AtomicU64) -> Frame {
    let Some(link) = link else {
        return std::future::pending().await;
    };
    loop {
        // Raw first: the crate has checked CRC and signature; whether it was signed is kept.
        match link.recv_raw().await {
            Ok(raw) => match Frame::from_raw(&raw) {
                Ok(frame) => return frame,
                Err(_) => {
                    malformed.fetch_add(1, Ordering::Relaxed);
                }
            },
            Err(mavlink::error::MessageReadError::Io(e))
                if e.kind() != std::io::ErrorKind::WouldBlock
                    && e.kind() != std::io::ErrorKind::TimedOut =>
            {
                tracing::warn!("link read error: {e}");
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            Err(_) => {}
        }
    }
}

/// The control core of `config`, with the values tuned in flight before, if the config keeps them.
/// A tuning file that cannot be read or applied is said and left out, and the config flies as
/// written. (The engine says which saved values fly instead of the config's.)
pub fn tuned_controller(config: &BridgeConfig) -> Result<CompliantController, BridgeError> {
    let mut controller = CompliantController::new(config.controller)?;
    if let Some(path) = &config.tuning_file {
        if let Err(e) = tuning::read(path, controller.config())
            .and_then(|t| t.map_or(Ok(()), |c| controller.retune(c).map_err(|e| e.to_string())))
        {
            tracing::warn!(file = %path.display(), "ignored the tuning file: {e}");
        }
    }
    tuning::publishable(controller.config()).map_err(BridgeError::Tuning)?;
    Ok(controller)
}

/// Runs the bridge until `shutdown` resolves. With `control_cpu`, it pins the thread that polls it:
/// run it on a current-thread runtime of its own, as `slungload bridge` does.
pub async fn run(
    config: BridgeConfig,
    shutdown: impl Future<Output = ()>,
) -> Result<BridgeReport, BridgeError> {
    run_in(config, None, shutdown).await
}

/// As [`run`], its view published on `context` (whose owner serves it live) instead of a context
/// of its own: the demo's, where the SITL's ground truth is published beside it.
pub async fn run_in(
    config: BridgeConfig,
    context: Option<std::sync::Arc<foxglove::Context>>,
    shutdown: impl Future<Output = ()>,
) -> Result<BridgeReport, BridgeError> {
    let controller = tuned_controller(&config)?;
    let link = |url: String| async move {
        mavlink::connect_async::<MavMessage>(&url)
            .await
            .map_err(|source| BridgeError::Link { url, source })
    };
    let signing = match &config.signing {
        Some(s) => Some(s.link_config().map_err(BridgeError::Signing)?),
        None => None,
    };
    let link = |url: String| {
        let signing = signing.clone();
        async move {
            let mut conn = link(url).await?;
            conn.setup_signing(signing);
            Ok::<_, BridgeError>(conn)
        }
    };
    let main: Connection = link(config.link.clone()).await?;
    let load_link: Option<Connection> = match &config.load_link {
        Some(url) => Some(link(url.clone()).await?),
        None => None,
    };
    let unix_start_ns = crate::view::tap::unix_ns();
    let started = Instant::now();
    let (logs, writer) = match log_writer::spawn(&config, context, unix_start_ns)? {
        Some((tx, handle)) => (Some(tx), Some(handle)),
        None => (None, None),
    };
    // After the writer has started: it must not inherit the pin.
    if let Some(cpu) = config.control_cpu {
        super::host::pin_to(cpu).map_err(|source| BridgeError::Affinity { cpu, source })?;
        tracing::info!(cpu, "control loop pinned");
    }
    // The links are read right here, in the control loop's own task: a datagram wakes this thread
    // and is answered in the same turn, with no hand-over to another task or thread on the way. The
    // kernel's socket buffer is the only queue.
    let malformed = AtomicU64::new(0);
    let mut from_main = std::pin::pin!(next_frame(Some(&main), &malformed));
    let mut from_load = std::pin::pin!(next_frame(load_link.as_ref(), &malformed));
    // The kernel's count is since the socket was made, which is now.
    let drop_port = super::host::udpin_port(&config.link);
    let kernel_drops = || drop_port.and_then(super::host::udp_drops);
    let wall_s = || started.elapsed().as_secs_f64();
    let mut engine = Engine::new(config, controller);
    tracing::info!(link = %engine.config().link, "bridge up, waiting for the autopilot's heartbeat");
    // Timers made once and reset, not remade on every turn of the loop: a timer made and dropped
    // per datagram is a trip through the runtime's timer wheel for each of them.
    let mut tick = std::pin::pin!(tokio::time::sleep(Duration::ZERO));
    // The fixed-rate control loop, if configured, on the autopilot's clock (whose rate against the
    // wall is the speedup in SITL). A tick more than one period late is a missed deadline.
    let control_hz = engine.config().control_rate_hz;
    let busy_poll = engine.config().busy_poll;
    let mut control = std::pin::pin!(tokio::time::sleep(Duration::ZERO));
    let mut missed_deadlines = 0u64;
    let health_period_s = 5.0;
    let mut next_health_log = health_period_s;
    let mut next_view_health = 0.0;
    // Read from /proc with the 5 s health line only: the view's health row, several times a
    // second of wall time in a sped-up SITL, must not add file reads to the control loop.
    let mut last_kernel_drops = kernel_drops();
    let mut worst_turnaround_s: f64 = 0.0;
    let mut log_failed = false;
    let mut next_log_batch = Instant::now();
    tokio::pin!(shutdown);
    loop {
        // The link the frame of this turn came in on: its answers go back there.
        let mut reply_on: Option<&Connection> = None;
        tokio::select! {
            // In this order: shutdown first, the timers, then the links.
            biased;
            _ = &mut shutdown => break,
            _ = &mut control, if control_hz.is_some() => {
                let hz = control_hz.unwrap_or(100.0) * clock_rate(&engine);
                let period = Duration::from_secs_f64(1.0 / hz.clamp(1.0, 1e5));
                let late = control.deadline().elapsed();
                let mut next_control = control.deadline() + period;
                if late > period {
                    // Skip what was missed rather than burst to catch up.
                    missed_deadlines += (late.as_secs_f64() / period.as_secs_f64()) as u64;
                    next_control = tokio::time::Instant::now() + period;
                }
                control.as_mut().reset(next_control);
                engine.control_tick(wall_s());
            }
            _ = &mut tick => {
                // On the autopilot's clock, so that a SITL sped up gets its holds as often in sim
                // time as a real vehicle does.
                tick.as_mut().reset(tokio::time::Instant::now()
                    + TICK_PERIOD.div_f64(clock_rate(&engine).clamp(1.0, 1000.0)));
                let wall = wall_s();
                engine.tick(wall);
                if wall >= next_view_health {
                    next_view_health = wall + 1.0 / (log_writer::HEALTH_HZ * clock_rate(&engine));
                    if let Some(tx) = &logs {
                        let report =
                            full_report(&engine, &malformed, last_kernel_drops, missed_deadlines);
                        let _ = tx.send(vec![LogLine::Health(Box::new(HealthRow {
                            wall_time_s: wall,
                            report,
                            downlink_latency_ms: engine.downlink_latency_s().map(|s| s * 1e3),
                            log_lines_dropped: crate::view::tap::dropped(),
                        }))]);
                    }
                }
                if wall >= next_health_log {
                    next_health_log = wall + health_period_s;
                    last_kernel_drops = kernel_drops();
                    let h = engine.take_health();
                    let r = engine.report();
                    tracing::info!(
                        vehicle_hz = h.vehicle_samples as f64 / health_period_s,
                        load_hz = h.load_samples as f64 / health_period_s,
                        dropped = h.dropped,
                        kernel_drops = last_kernel_drops,
                        malformed = malformed.load(Ordering::Relaxed),
                        worst_turnaround_us = (worst_turnaround_s * 1e6).round(),
                        downlink_latency_ms = engine
                            .downlink_latency_s()
                            .map(|s| (s * 1e4).round() / 10.0),
                        missed_deadlines,
                        sent = r.setpoints_sent,
                        holds = r.hold_setpoints,
                        "bridge health"
                    );
                    worst_turnaround_s = 0.0;
                }
            }
            // The links after the timers: a timer is due at most every few ms, and under a flood of
            // frames the heartbeat, the watchdog and the fixed-rate loop still get their turn.
            frame = &mut from_main => {
                from_main.set(next_frame(Some(&main), &malformed));
                receive(&mut engine, frame, wall_s(), &mut worst_turnaround_s);
                reply_on = Some(&main);
            }
            frame = &mut from_load => {
                from_load.set(next_frame(load_link.as_ref(), &malformed));
                receive(&mut engine, frame, wall_s(), &mut worst_turnaround_s);
                reply_on = load_link.as_ref();
            }
            // Busy polling: the loop never parks, so the runtime polls the sockets between turns.
            _ = tokio::task::yield_now(), if busy_poll => {}
        }
        let mut answered = false;
        for (header, message) in engine.take_outbox() {
            answered |= matches!(message, MavMessage::SET_ATTITUDE_TARGET(_));
            if let Err(e) = main.send(&header, &message).await {
                tracing::warn!("send failed: {e}");
            }
        }
        for (header, message) in engine.take_tracker_outbox() {
            if let Err(e) = load_link
                .as_ref()
                .unwrap_or(&main)
                .send(&header, &message)
                .await
            {
                tracing::warn!("send to the load tracker failed: {e}");
            }
        }
        for (header, message) in engine.take_replies() {
            if let Some(link) = reply_on {
                if let Err(e) = link.send(&header, &message).await {
                    tracing::warn!("reply failed: {e}");
                }
            }
        }
        // Right after a setpoint has gone, the next state is a control period away: waking the
        // writer then costs no state its answer. (Without setpoints, on the tick.)
        if next_log_batch.elapsed() > Duration::ZERO
            && (answered || next_log_batch.elapsed() > LOG_BATCH)
        {
            next_log_batch = Instant::now() + LOG_BATCH;
            ship_logs(&mut engine, &logs, &mut log_failed);
        }
    }
    ship_logs(&mut engine, &logs, &mut log_failed);
    let mut report = full_report(&engine, &malformed, kernel_drops(), missed_deadlines);
    drop(logs);
    if let Some(handle) = writer {
        report.setpoint_rows = handle
            .join()
            .map_err(|_| BridgeError::Log("log thread panicked".into()))?
            .map_err(BridgeError::Log)?;
    }
    tracing::info!(?report, "bridge stopped");
    Ok(report)
}
