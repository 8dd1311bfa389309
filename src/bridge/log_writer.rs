//! The bridge's log thread: the CSVs (`setpoints.csv`, `state.csv`, `events.csv`), the MCAP record
//! (`flight.mcap`) and the live view, all from the rows the engine makes. The control loop only
//! hands batches of rows over a queue; every write, every encoding and the WebSocket server's own
//! runtime live on this thread's side, off the control loop's CPU.

use super::config::BridgeConfig;
use super::engine::{EventRow, LogLine, SetpointRow};
use super::error::BridgeError;
use crate::view::{self, JsonChannel, LogView, Rate, RowView, Sinks};
use foxglove::Context;
use serde::Serialize;
use std::sync::mpsc::{Receiver, Sender};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The writer flushes at least this often, so a crash or `kill -9` loses at most this much: the
/// CSVs' rows and the MCAP's chunk alike.
pub const LOG_FLUSH_S: f64 = 0.5;

/// The rate of `/bridge/health`, Hz of the autopilot's clock.
pub const HEALTH_HZ: f64 = 1.0;

/// The log queue and its writer thread (which returns the number of setpoint rows written).
pub type Logs = (
    Sender<Vec<LogLine>>,
    std::thread::JoinHandle<Result<u64, String>>,
);

/// A CSV file written in whole rows: rows gather in memory and reach the file together at each
/// flush, in one write, so that a crash (`kill -9`) can cut the file only between rows.
pub struct RowFile {
    rows: Vec<u8>,
    header_written: bool,
    file: std::fs::File,
}

impl RowFile {
    /// A new file at `path`.
    pub fn create(path: &std::path::Path) -> std::io::Result<Self> {
        Ok(RowFile {
            rows: Vec::new(),
            header_written: false,
            file: std::fs::File::create(path)?,
        })
    }

    /// Adds a row (the header first, once).
    pub fn write(&mut self, row: impl serde::Serialize) -> Result<(), String> {
        let mut csv = csv::WriterBuilder::new()
            .has_headers(!self.header_written)
            .from_writer(&mut self.rows);
        csv.serialize(row).map_err(|e| e.to_string())?;
        csv.flush().map_err(|e| e.to_string())?;
        self.header_written = true;
        Ok(())
    }

    /// Writes the rows gathered.
    pub fn flush(&mut self) -> Result<(), String> {
        use std::io::Write;
        self.file.write_all(&self.rows).map_err(|e| e.to_string())?;
        self.rows.clear();
        Ok(())
    }
}

struct CsvFiles {
    setpoints: RowFile,
    states: RowFile,
    events: RowFile,
}

impl CsvFiles {
    fn flush(&mut self) -> Result<(), String> {
        self.setpoints.flush()?;
        self.states.flush()?;
        self.events.flush()
    }
}

/// What the bridge does, for `/bridge/status`: published when it changes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Status {
    /// The autopilot's time of the change, s.
    pub autopilot_time_s: f64,
    /// `engaged`, `passive` or `hold`.
    pub mode: String,
    /// Why it holds (none when it does not).
    pub reason: Option<String>,
}

impl Status {
    /// The status a setpoint's mode (`engaged`, `passive`, `hold: <reason>`) says.
    pub fn of(row: &SetpointRow) -> Self {
        let (mode, reason) = match row.mode.split_once(": ") {
            Some((mode, reason)) => (mode.to_string(), Some(reason.to_string())),
            None => (row.mode.clone(), None),
        };
        Status {
            autopilot_time_s: row.autopilot_time_s,
            mode,
            reason,
        }
    }
}

/// The bridge's channels on a context.
struct BridgeView {
    rows: RowView,
    log: LogView,
    setpoint: JsonChannel,
    status: JsonChannel,
    health: JsonChannel,
    last_status: Option<Status>,
    /// The process's log lines, if this view took them.
    lines: Option<Receiver<view::tap::LogEntry>>,
    /// The Unix time of the bridge's wall-clock zero, ns: log times are it plus a row's wall time.
    unix_start_ns: u64,
    /// The wall time of the latest setpoint, for the state row of its step (which has none).
    last_wall_s: f64,
}

fn sample_setpoint() -> SetpointRow {
    SetpointRow {
        wall_time_s: 0.0,
        autopilot_time_s: 0.0,
        q_w: 1.0,
        q_x: 0.0,
        q_y: 0.0,
        q_z: 0.0,
        thrust_normalized: 0.0,
        thrust_n: 0.0,
        mode: String::new(),
    }
}

fn sample_status() -> Status {
    Status {
        autopilot_time_s: 0.0,
        mode: String::new(),
        reason: Some(String::new()),
    }
}

fn sample_health() -> super::engine::HealthRow {
    super::engine::HealthRow {
        wall_time_s: 0.0,
        report: super::engine::BridgeReport {
            kernel_drops: Some(0),
            ..Default::default()
        },
        downlink_latency_ms: Some(0.0),
        log_lines_dropped: 0,
    }
}

impl BridgeView {
    fn new(context: &Arc<Context>, unix_start_ns: u64) -> Result<Self, foxglove::FoxgloveError> {
        let (status, health) = (sample_status(), sample_health());
        Ok(BridgeView {
            rows: RowView::new(context, "/bridge", "/tf", view::scene::BODY_FRAME)?,
            log: LogView::new(context),
            setpoint: JsonChannel::new(
                context,
                "/bridge/setpoint",
                "slungload.Setpoint",
                &sample_setpoint(),
                Rate::EveryRow,
            )?,
            status: JsonChannel::new(
                context,
                "/bridge/status",
                "slungload.Status",
                &status,
                Rate::OnChange,
            )?,
            health: JsonChannel::new(
                context,
                "/bridge/health",
                "slungload.Health",
                &health,
                Rate::Hz(HEALTH_HZ),
            )?,
            last_status: None,
            lines: view::tap::take_lines(),
            unix_start_ns,
            last_wall_s: 0.0,
        })
    }

    fn ns(&self, wall_s: f64) -> u64 {
        self.unix_start_ns + (wall_s.max(0.0) * 1e9) as u64
    }

    fn line(&mut self, line: &LogLine) {
        match line {
            LogLine::Setpoint(r) => {
                self.last_wall_s = r.wall_time_s;
                let ns = self.ns(r.wall_time_s);
                self.setpoint.log(r, ns);
                let status = Status::of(r);
                let changed = self
                    .last_status
                    .as_ref()
                    .is_none_or(|s| (&s.mode, &s.reason) != (&status.mode, &status.reason));
                if changed {
                    self.status.log(&status, ns);
                    self.last_status = Some(status);
                }
            }
            LogLine::State(r) => {
                let ns = self.ns(self.last_wall_s);
                self.rows.row(r, ns);
            }
            LogLine::Event(r) => self.event(r),
            LogLine::Health(h) => self.health.log(h, self.ns(h.wall_time_s)),
        }
    }

    /// A STATUSTEXT, as a `Log` line at its severity.
    fn event(&mut self, r: &EventRow) {
        use foxglove::messages::log::Level;
        let level = match r.severity {
            "EMERGENCY" | "ALERT" | "CRITICAL" => Level::Fatal,
            "ERROR" => Level::Error,
            "WARNING" => Level::Warning,
            "NOTICE" | "INFO" => Level::Info,
            _ => Level::Debug,
        };
        self.log.line(&view::tap::LogEntry {
            unix_ns: self.ns(r.wall_time_s),
            level,
            target: "STATUSTEXT".into(),
            message: r.text.clone(),
            file: String::new(),
            line: 0,
        });
    }

    fn drain_log_lines(&mut self) {
        self.log.drain(self.lines.as_ref());
    }
}

/// Starts the log thread, if the config asks for anything it writes: the CSVs and `flight.mcap`
/// with `log_dir`, the live view with `[live]`. With `context`, the view publishes on that context
/// and its owner serves it live (the demo, whose SITL publishes beside it).
pub fn spawn(
    config: &BridgeConfig,
    context: Option<Arc<Context>>,
    unix_start_ns: u64,
) -> Result<Option<Logs>, BridgeError> {
    let live = config.live.clone().filter(|_| context.is_none());
    if config.log_dir.is_none() && live.is_none() && context.is_none() {
        return Ok(None);
    }
    let mut csv = None;
    if let Some(dir) = &config.log_dir {
        std::fs::create_dir_all(dir)
            .map_err(|e| BridgeError::Log(format!("{}: {e}", dir.display())))?;
        let open = |name: &str| {
            RowFile::create(&dir.join(name)).map_err(|e| BridgeError::Log(format!("{name}: {e}")))
        };
        csv = Some(CsvFiles {
            setpoints: open("setpoints.csv")?,
            states: open("state.csv")?,
            events: open("events.csv")?,
        });
    }
    let mcap_path = (config.flight_mcap)
        .then(|| config.log_dir.as_ref().map(|d| d.join("flight.mcap")))
        .flatten();
    let (tx, rx) = std::sync::mpsc::channel::<Vec<LogLine>>();
    let (started_tx, started_rx) = std::sync::mpsc::sync_channel::<Result<(), String>>(1);
    let control_cpu = config.control_cpu;
    let handle = std::thread::spawn(move || {
        if let Some(cpu) = control_cpu {
            match super::host::keep_off(cpu) {
                Ok(true) => {}
                Ok(false) => tracing::warn!(
                    "the log writer shares CPU {cpu} with the control loop: it is the only one"
                ),
                Err(e) => tracing::warn!("the log writer could not be kept off CPU {cpu}: {e}"),
            }
        }
        // After the affinity: the server's runtime threads inherit it.
        let opened = open_view(context, live.as_ref(), mcap_path.as_deref(), unix_start_ns);
        let (mut view, sinks) = match opened {
            Ok(v) => {
                let _ = started_tx.send(Ok(()));
                v
            }
            Err(e) => {
                let _ = started_tx.send(Err(e.clone()));
                return Err(e);
            }
        };
        write_until_closed(&rx, csv.as_mut(), view.as_mut(), sinks.as_ref()).and_then(|rows| {
            if let Some(sinks) = sinks {
                sinks.close().map_err(|e| format!("flight.mcap: {e}"))?;
            }
            Ok(rows)
        })
    });
    match started_rx.recv() {
        Ok(Ok(())) => Ok(Some((tx, handle))),
        Ok(Err(e)) => Err(BridgeError::Log(e)),
        Err(_) => Err(BridgeError::Log("the log thread stopped at start".into())),
    }
}

type OpenedView = (Option<BridgeView>, Option<Sinks>);

fn open_view(
    context: Option<Arc<Context>>,
    live: Option<&view::LiveConfig>,
    mcap: Option<&std::path::Path>,
    unix_start_ns: u64,
) -> Result<OpenedView, String> {
    let context = match context {
        Some(c) => c,
        None if live.is_some() || mcap.is_some() => Context::new(),
        None => return Ok((None, None)),
    };
    let mut sinks = Sinks::default();
    if let Some(path) = mcap {
        sinks
            .add_record(&context, path)
            .map_err(|e| format!("{}: {e}", path.display()))?;
    }
    if let Some(live) = live {
        sinks
            .add_live_blocking(&context, live)
            .map_err(|e| format!("live view at {}: {e}", live.address))?;
    }
    let view = BridgeView::new(&context, unix_start_ns).map_err(|e| e.to_string())?;
    Ok((Some(view), Some(sinks)))
}

/// Writes every batch until the queue closes; flushes every [`LOG_FLUSH_S`] and at the end.
fn write_until_closed(
    rx: &Receiver<Vec<LogLine>>,
    mut csv: Option<&mut CsvFiles>,
    mut view: Option<&mut BridgeView>,
    sinks: Option<&Sinks>,
) -> Result<u64, String> {
    let mut rows = 0u64;
    let flush_every = Duration::from_secs_f64(LOG_FLUSH_S);
    let mut last_flush = Instant::now();
    let flush = |csv: &mut Option<&mut CsvFiles>| -> Result<(), String> {
        if let Some(files) = csv {
            files.flush()?;
        }
        if let Some(sinks) = sinks {
            sinks.flush().map_err(|e| format!("flight.mcap: {e}"))?;
        }
        Ok(())
    };
    loop {
        let batch = match rx.recv_timeout(flush_every) {
            Ok(batch) => batch,
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => Vec::new(),
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => break,
        };
        for line in &batch {
            if let Some(files) = csv.as_deref_mut() {
                match line {
                    LogLine::Setpoint(r) => {
                        files.setpoints.write(r)?;
                        rows += 1;
                    }
                    LogLine::State(r) => files.states.write(r.as_ref())?,
                    LogLine::Event(r) => files.events.write(r)?,
                    LogLine::Health(_) => {}
                }
            }
            if let Some(view) = view.as_deref_mut() {
                view.line(line);
            }
        }
        if let Some(view) = view.as_deref_mut() {
            view.drain_log_lines();
        }
        if last_flush.elapsed() >= flush_every {
            last_flush = Instant::now();
            flush(&mut csv)?;
        }
    }
    if let Some(view) = view {
        view.drain_log_lines();
    }
    flush(&mut csv)?;
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_channel_sample_is_typed_in_full() {
        let samples = [
            serde_json::to_value(sample_setpoint()).unwrap(),
            serde_json::to_value(sample_status()).unwrap(),
            serde_json::to_value(sample_health()).unwrap(),
        ];
        for sample in samples {
            assert_eq!(crate::view::json::has_null(&sample), None, "{sample}");
        }
    }

    #[test]
    fn a_row_file_holds_only_whole_rows_and_one_header() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.csv");
        let mut f = RowFile::create(&path).unwrap();
        #[derive(serde::Serialize)]
        struct R {
            a: f64,
            mode: &'static str,
        }
        for i in 0..1000 {
            f.write(R {
                a: i as f64 / 7.0,
                mode: "hold: load state stale",
            })
            .unwrap();
            if i == 500 {
                // Nothing reaches the file between flushes.
                assert_eq!(std::fs::metadata(&path).unwrap().len(), 0);
                f.flush().unwrap();
                let text = std::fs::read_to_string(&path).unwrap();
                assert!(text.ends_with('\n') && text.lines().count() == 502);
            }
        }
        f.flush().unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.ends_with('\n'));
        assert_eq!(text.lines().filter(|l| l.starts_with("a,")).count(), 1);
        assert_eq!(
            csv::Reader::from_path(&path).unwrap().records().count(),
            1000
        );
    }

    #[test]
    fn the_status_is_the_setpoint_s_mode_and_its_reason() {
        let mut row = sample_setpoint();
        row.mode = "hold: load state stale".into();
        row.autopilot_time_s = 12.5;
        let s = Status::of(&row);
        assert_eq!(
            (s.mode.as_str(), s.reason.as_deref(), s.autopilot_time_s),
            ("hold", Some("load state stale"), 12.5)
        );
        row.mode = "engaged".into();
        assert_eq!(Status::of(&row).reason, None);
    }
}
