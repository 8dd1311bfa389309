//! The process's log lines, for the view's `Log` channel: a `tracing` layer that hands each event
//! to a bounded queue and never waits. The thread that publishes the view takes the lines from the
//! queue; a line that finds it full is dropped and counted. A control loop that logs a warning thus
//! pays a format and a queue push, never a write.

use foxglove::messages::log::Level;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Mutex, OnceLock};
use std::time::{SystemTime, UNIX_EPOCH};
use tracing::field::{Field, Visit};
use tracing::{Event, Subscriber};
use tracing_subscriber::layer::Context;
use tracing_subscriber::Layer;

/// Lines the queue holds before it drops.
const QUEUE: usize = 1024;

/// One log line.
#[derive(Debug, Clone, PartialEq)]
pub struct LogEntry {
    /// When it was logged, ns since the Unix epoch.
    pub unix_ns: u64,
    /// Its level, as Foxglove's `Log` has it.
    pub level: Level,
    /// The module that logged it.
    pub target: String,
    /// The message and its fields, as the terminal shows them.
    pub message: String,
    /// Where in the source.
    pub file: String,
    /// The line there.
    pub line: u32,
}

struct Tap {
    queue: SyncSender<LogEntry>,
    lines: Mutex<Option<Receiver<LogEntry>>>,
    dropped: AtomicU64,
}

static TAP: OnceLock<Tap> = OnceLock::new();

fn tap() -> &'static Tap {
    TAP.get_or_init(|| {
        let (queue, lines) = std::sync::mpsc::sync_channel(QUEUE);
        Tap {
            queue,
            lines: Mutex::new(Some(lines)),
            dropped: AtomicU64::new(0),
        }
    })
}

/// The layer to add to the process's subscriber.
pub fn layer() -> LogTap {
    tap();
    LogTap
}

/// The queue's lines, for the one view that publishes them (the first to ask); `None` after.
pub fn take_lines() -> Option<Receiver<LogEntry>> {
    tap().lines.lock().ok()?.take()
}

/// Lines dropped on a full queue.
pub fn dropped() -> u64 {
    tap().dropped.load(Ordering::Relaxed)
}

/// Hands log lines to the view.
pub struct LogTap;

#[derive(Default)]
struct Message(String);

impl Visit for Message {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        use std::fmt::Write;
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        } else {
            let _ = write!(self.0, " {}={value:?}", field.name());
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        use std::fmt::Write;
        if field.name() == "message" {
            self.0.push_str(value);
        } else {
            let _ = write!(self.0, " {}={value}", field.name());
        }
    }
}

fn level(l: &tracing::Level) -> Level {
    match *l {
        tracing::Level::ERROR => Level::Error,
        tracing::Level::WARN => Level::Warning,
        tracing::Level::INFO => Level::Info,
        _ => Level::Debug,
    }
}

impl<S: Subscriber> Layer<S> for LogTap {
    fn on_event(&self, event: &Event<'_>, _: Context<'_, S>) {
        let tap = tap();
        // Nobody publishes the lines: keep nothing.
        if tap.lines.lock().is_ok_and(|l| l.is_some()) {
            return;
        }
        let meta = event.metadata();
        // The SDK's own lines (a closed channel, a client gone) would feed back into its channels.
        if meta.target().starts_with("foxglove") {
            return;
        }
        let mut message = Message::default();
        event.record(&mut message);
        let entry = LogEntry {
            unix_ns: unix_ns(),
            level: level(meta.level()),
            target: meta.target().to_string(),
            message: message.0,
            file: meta.file().unwrap_or_default().to_string(),
            line: meta.line().unwrap_or_default(),
        };
        if let Err(TrySendError::Full(_)) = tap.queue.try_send(entry) {
            tap.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Now, ns since the Unix epoch.
pub fn unix_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::layer::SubscriberExt;

    #[test]
    fn a_line_reaches_the_view_with_its_level_and_fields_and_a_full_queue_drops() {
        let lines = take_lines().expect("the first to ask gets the lines");
        assert!(take_lines().is_none(), "and only the first");
        let subscriber = tracing_subscriber::registry().with(layer());
        tracing::subscriber::with_default(subscriber, || {
            tracing::warn!(cpu = 3, "control loop pinned");
            for _ in 0..QUEUE + 10 {
                tracing::info!("flood");
            }
        });
        let first = lines.try_recv().unwrap();
        assert_eq!(first.level, Level::Warning);
        assert_eq!(first.message, "control loop pinned cpu=3");
        assert!(first.file.ends_with("tap.rs"));
        assert_eq!(lines.try_iter().count(), QUEUE - 1);
        assert_eq!(dropped(), 11);
    }
}
