//! The flight as Foxglove shows it: live, over the Foxglove WebSocket protocol, and recorded, as
//! MCAP. Both through the official SDK (the `foxglove` crate): a [`Context`] per flight, its
//! channels, and two kinds of sink on it ([`Sinks`]).
//!
//! Channels, under a prefix per source (`/bridge`, `/truth` for the SITL's ground truth, `/sim`):
//! - `PREFIX/scene` (`foxglove.SceneUpdate`): vehicle, cable, load, `p_ref`, `p_des`, the force
//!   arrows, in NED; `/tf` (`foxglove.FrameTransforms`) stands NED upright in `world`;
//! - `PREFIX/load_pose` (`foxglove.PoseInFrame`);
//! - `PREFIX/series` (JSON): the errors, forces, offset, thrust, tilt, tension, identified values;
//! - `PREFIX/state` (JSON): every row of `state.csv`, by its column names;
//! - `/log` (`foxglove.Log`): the process's log lines ([`tap`]) and, from the bridge, its
//!   STATUSTEXTs.
//!
//! The bridge adds its own ([`crate::bridge`]'s log writer): `/bridge/setpoint`, `/bridge/status`,
//! `/bridge/health`.
//!
//! Every decimated channel claims its rate in its advertisement (`rate_hz`, in seconds of the
//! flight's clock). Log times are Unix nanoseconds.

pub mod json;
pub mod scene;
pub mod sinks;
pub mod tap;

pub use json::{JsonChannel, Rate};
pub use sinks::{LiveConfig, Sinks};

use crate::record::Row;
use foxglove::messages::{FrameTransforms, Log, PoseInFrame, SceneUpdate};
use foxglove::{Channel, Context, FoxgloveError};
use std::sync::Arc;

/// The scene's rate, Hz of the flight's clock: a 3D panel needs no more.
pub const SCENE_HZ: f64 = 25.0;
/// The series' rate, Hz of the flight's clock.
pub const SERIES_HZ: f64 = 50.0;

/// Publishes at most once per period of a clock, on the first instant past each period's start.
#[derive(Debug, Clone, Copy)]
pub struct Decimator {
    period_s: f64,
    next_s: Option<f64>,
}

impl Decimator {
    /// At most `hz` times per second.
    pub fn new(hz: f64) -> Self {
        Decimator {
            period_s: 1.0 / hz,
            next_s: None,
        }
    }

    /// Whether an instant `t_s` is due; if so, the next is a period after the slot it fell in.
    pub fn due(&mut self, t_s: f64) -> bool {
        match self.next_s {
            // A clock that stepped back (a new flight, a reset clock) starts over.
            Some(next) if t_s < next - 10.0 * self.period_s => {
                self.next_s = Some(t_s + self.period_s);
                true
            }
            // (A row's time is a sum of steps: 1 ns of slack keeps 0.08 from falling short of itself.)
            Some(next) if t_s < next - 1e-9 => false,
            _ => {
                let slot = (t_s / self.period_s + 1e-9).floor();
                self.next_s = Some((slot + 1.0) * self.period_s);
                true
            }
        }
    }
}

/// The channels of one source of rows.
pub struct RowView {
    /// Channels close with their context: a view keeps its own alive.
    _context: Arc<Context>,
    scene: Channel<SceneUpdate>,
    transforms: Channel<FrameTransforms>,
    load_pose: Channel<PoseInFrame>,
    series: JsonChannel,
    state: JsonChannel,
    scene_due: Decimator,
    series_due: Decimator,
    body_frame: &'static str,
}

fn with_rate<T: foxglove::Encode>(context: &Arc<Context>, topic: &str, rate: Rate) -> Channel<T> {
    let mut builder = context.channel_builder(topic);
    for (key, value) in rate.metadata() {
        builder = builder.add_metadata(key, &value);
    }
    builder.build()
}

impl RowView {
    /// The channels of rows under `prefix` (`/bridge`), on `context`, the frame transforms on
    /// `transforms_topic`, the vehicle as frame `body_frame`.
    pub fn new(
        context: &Arc<Context>,
        prefix: &str,
        transforms_topic: &str,
        body_frame: &'static str,
    ) -> Result<Self, FoxgloveError> {
        let sample = sample_row();
        Ok(RowView {
            _context: context.clone(),
            scene: with_rate(context, &format!("{prefix}/scene"), Rate::Hz(SCENE_HZ)),
            transforms: with_rate(context, transforms_topic, Rate::Hz(SCENE_HZ)),
            load_pose: with_rate(context, &format!("{prefix}/load_pose"), Rate::Hz(SCENE_HZ)),
            series: JsonChannel::new(
                context,
                &format!("{prefix}/series"),
                "slungload.Series",
                &scene::series(&sample),
                Rate::Hz(SERIES_HZ),
            )?,
            state: JsonChannel::new(
                context,
                &format!("{prefix}/state"),
                "slungload.StateRow",
                &sample,
                Rate::EveryRow,
            )?,
            scene_due: Decimator::new(SCENE_HZ),
            series_due: Decimator::new(SERIES_HZ),
            body_frame,
        })
    }

    /// Whether every channel of the view has a sink (a client subscribed to it, or a file).
    pub fn subscribed(&self) -> bool {
        self.scene.has_sinks()
            && self.transforms.has_sinks()
            && self.load_pose.has_sinks()
            && self.series.has_sinks()
            && self.state.has_sinks()
    }

    /// Publishes `row` (its `t` on the flight's clock), logged at `unix_ns`.
    pub fn row(&mut self, row: &Row, unix_ns: u64) {
        self.state.log(row, unix_ns);
        if self.series_due.due(row.t) {
            self.series.log(&scene::series(row), unix_ns);
        }
        if self.scene_due.due(row.t) {
            self.scene
                .log_with_time(&scene::scene(row, unix_ns), unix_ns);
            self.transforms
                .log_with_time(&scene::transforms(row, unix_ns, self.body_frame), unix_ns);
            self.load_pose
                .log_with_time(&scene::load_pose(row, unix_ns), unix_ns);
        }
    }
}

/// The `/log` channel: log lines and STATUSTEXTs.
pub struct LogView {
    channel: Channel<Log>,
}

impl LogView {
    /// The channel on `context`.
    pub fn new(context: &Arc<Context>) -> Self {
        LogView {
            channel: with_rate(context, "/log", Rate::OnChange),
        }
    }

    /// Publishes one line.
    pub fn line(&self, entry: &tap::LogEntry) {
        self.channel.log_with_time(
            &Log {
                timestamp: Some(scene::timestamp(entry.unix_ns)),
                level: entry.level as i32,
                message: entry.message.clone(),
                name: entry.target.clone(),
                file: entry.file.clone(),
                line: entry.line,
            },
            entry.unix_ns,
        );
    }

    /// Publishes the lines the process has logged since the last call, if this view took them.
    pub fn drain(&self, lines: Option<&std::sync::mpsc::Receiver<tap::LogEntry>>) {
        for entry in lines.into_iter().flat_map(|l| l.try_iter()) {
            self.line(&entry);
        }
    }
}

/// Writes `rows` (a flight of the in-process simulation) to an MCAP file at `path`, under
/// `prefix`, each logged at `unix_start_ns` plus its time.
pub fn record_rows(
    path: &std::path::Path,
    prefix: &str,
    rows: &[Row],
    unix_start_ns: u64,
) -> Result<(), FoxgloveError> {
    let context = Context::new();
    let sinks = Sinks::record(&context, path)?;
    let mut view = RowView::new(&context, prefix, "/tf", scene::BODY_FRAME)?;
    for row in rows {
        view.row(row, unix_start_ns + (row.t.max(0.0) * 1e9) as u64);
    }
    sinks.close()
}

/// How long a replay waits for a connected client to subscribe before it starts regardless.
const SUBSCRIPTION_WAIT: std::time::Duration = std::time::Duration::from_secs(10);

/// Publishes `rows` on `context` at the pace of their own clock (a replay for the live view), with
/// the log times of now, from when the client has subscribed to every channel.
pub fn replay_rows(
    context: &Arc<Context>,
    prefix: &str,
    rows: &[Row],
) -> Result<(), FoxgloveError> {
    let mut view = RowView::new(context, prefix, "/tf", scene::BODY_FRAME)?;
    // A client subscribes only once it has read the channels' advertisement: wait for it, so that
    // the replay starts at the flight's start rather than wherever the subscription caught it.
    let asked = std::time::Instant::now();
    while !view.subscribed() && asked.elapsed() < SUBSCRIPTION_WAIT {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let started = std::time::Instant::now();
    let t0 = rows.first().map_or(0.0, |r| r.t);
    for row in rows {
        let due = std::time::Duration::from_secs_f64((row.t - t0).max(0.0));
        if let Some(wait) = due.checked_sub(started.elapsed()) {
            std::thread::sleep(wait);
        }
        view.row(row, tap::unix_ns());
    }
    Ok(())
}

/// A row of the right shape for a schema: every optional field set, so that nested fields show.
fn sample_row() -> Row {
    let zero = slungload_core::Vec3::zeros();
    let q = slungload_core::Quat::identity();
    let mut row = Row::from(crate::record::RowParts {
        t: 0.0,
        load_position: &zero,
        load_velocity: &zero,
        vehicle_position: &zero,
        vehicle_velocity: &zero,
        cable_dir: &slungload_core::Vec3::z(),
        cable_rate: &zero,
        attitude: &q,
        reference: Some(&zero),
        desired: Some(&zero),
        force_true: Some(&zero),
        force_estimate: Some(&zero),
        thrust_n: 0.0,
        setpoint_attitude: &q,
        setpoint_thrust_n: 0.0,
        tension_n: 0.0,
        mode: "",
        cable_dir_desired: Some(&zero),
        saturated: false,
    });
    row.m_l_hat_kg = Some(0.0);
    row.m_l_adapting = Some(0);
    row.cable_length_meas_m = Some(0.0);
    row.thrust_scale_hat = Some(0.0);
    row.set_wind(Some(&zero));
    row
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_row_channels_samples_are_typed_in_full() {
        let row = sample_row();
        for sample in [
            serde_json::to_value(&row).unwrap(),
            serde_json::to_value(scene::series(&row)).unwrap(),
        ] {
            assert_eq!(json::has_null(&sample), None, "{sample}");
        }
    }

    #[test]
    fn the_decimator_passes_one_instant_per_period_whatever_the_rows_rate() {
        let mut d = Decimator::new(25.0);
        // Rows at 100 Hz for 2 s: 50 pass, one per 40 ms.
        let passed: Vec<f64> = (0..200)
            .map(|k| k as f64 * 0.01)
            .filter(|t| d.due(*t))
            .collect();
        assert_eq!(passed.len(), 50);
        assert!(passed.windows(2).all(|w| (w[1] - w[0] - 0.04).abs() < 1e-9));
        // Rows slower than the rate all pass.
        let mut d = Decimator::new(25.0);
        assert_eq!((0..20).filter(|k| d.due(*k as f64 * 0.1)).count(), 20);
        // A clock that starts over is followed.
        let mut d = Decimator::new(25.0);
        assert!(d.due(100.0) && !d.due(100.01) && d.due(0.0) && !d.due(0.01));
    }

    #[test]
    fn an_mcap_of_a_row_holds_every_channel_with_its_schema() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("flight.mcap");
        let context = Context::new();
        let sinks = Sinks::record(&context, &path).unwrap();
        let mut view = RowView::new(&context, "/sim", "/tf", scene::BODY_FRAME).unwrap();
        let log = LogView::new(&context);
        for k in 0..10 {
            let mut row = sample_row();
            row.t = k as f64 * 0.01;
            view.row(&row, 1_000 + k);
        }
        log.line(&tap::LogEntry {
            unix_ns: 2_000,
            level: foxglove::messages::log::Level::Info,
            target: "slungload".into(),
            message: "hello".into(),
            file: "x.rs".into(),
            line: 1,
        });
        sinks.close().unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
        let mut topics: Vec<(String, String, String)> = summary
            .channels
            .values()
            .map(|c| {
                let schema = c
                    .schema
                    .as_ref()
                    .map(|s| s.name.clone())
                    .unwrap_or_default();
                (c.topic.clone(), c.message_encoding.clone(), schema)
            })
            .collect();
        topics.sort();
        let names: Vec<&str> = topics.iter().map(|t| t.0.as_str()).collect();
        assert_eq!(
            names,
            [
                "/log",
                "/sim/load_pose",
                "/sim/scene",
                "/sim/series",
                "/sim/state",
                "/tf"
            ]
        );
        let of = |topic: &str| topics.iter().find(|t| t.0 == topic).unwrap().clone();
        assert_eq!(of("/sim/scene").2, "foxglove.SceneUpdate");
        assert_eq!(of("/sim/state").1, "json");
        let stats = summary.stats.unwrap();
        // 10 states, the 10 rows at 100 Hz give 5 series (50 Hz) and 3 scenes, transforms and
        // poses (25 Hz: t = 0, 0.04, 0.08), and one log line.
        assert_eq!(stats.message_count, 10 + 5 + 3 * 3 + 1);
    }
}
