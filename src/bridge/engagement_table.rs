//! The engagement state machine's transition table, walked from the machine itself: each named
//! state is reached by events from a fresh machine, each event is applied to a copy of it, and the
//! row says where it goes, what the next period sends and what the operator is told.
//! docs/safety.md shows these tables, and a test here fails when the two differ.

use super::announce::Activity;
use super::config::{Engage, Failsafe};
use super::engagement::{Engagement, Event, Send};
use super::supervisor::Health;

/// The failsafe thresholds of the table: `config/px4.toml`'s.
const FAILSAFE: Failsafe = super::config::PX4_FAILSAFE;

fn stale_load() -> Health {
    Health {
        load_age_s: None,
        ..Health::good()
    }
}

/// A machine with its clock, as the table drives it.
#[derive(Clone)]
struct Walk {
    machine: Engagement,
    ardupilot: bool,
    now_s: f64,
}

/// One event of the table's.
#[derive(Clone, Copy)]
enum Step {
    Mode {
        armed: bool,
        external: bool,
    },
    /// Disarmed, in whatever mode it was.
    Disarm,
    InAir,
    Period {
        after_s: f64,
        good: bool,
    },
    Rearm,
}

impl Walk {
    fn step(&mut self, step: Step) -> (Send, Vec<String>) {
        let out = match step {
            Step::Mode { armed, external } => self.machine.handle(Event::Heartbeat {
                ardupilot: self.ardupilot,
                armed,
                external,
            }),
            Step::Disarm => self.machine.handle(Event::Heartbeat {
                ardupilot: self.ardupilot,
                armed: false,
                external: self.machine.in_external_mode(),
            }),
            Step::InAir => self.machine.handle(Event::LandedState { in_air: true }),
            Step::Rearm => self.machine.handle(Event::OperatorRearm),
            Step::Period { after_s, good: ok } => {
                self.now_s += after_s;
                self.machine.handle(Event::Period {
                    now_s: self.now_s,
                    health: if ok { Health::good() } else { stale_load() },
                    controller_setpoint: true,
                })
            }
        };
        (out.send, out.told.into_iter().map(|a| a.text).collect())
    }

    fn name(&self) -> String {
        let m = &self.machine;
        let stopped = m.stream_stopped().is_some();
        match m.activity() {
            _ if !m.autopilot_seen() => "no autopilot heard".into(),
            Activity::Passive if stopped => "passive, stream stopped".into(),
            Activity::Passive => "passive".into(),
            Activity::Refusing(_) => "refusing".into(),
            Activity::Engaged => "flying".into(),
            Activity::Holding(_) => "holding".into(),
            Activity::Stopped(_) => "stream stopped".into(),
        }
    }
}

fn sent(send: Send) -> &'static str {
    match send {
        Send::Nothing => "nothing",
        Send::Setpoint { engaged: false } => "the passive stream",
        Send::Setpoint { engaged: true } => "the controller's setpoint",
        Send::Hold {
            last_safe: true, ..
        } => "the last safe setpoint",
        Send::Hold { .. } => "the hold",
    }
}

/// The table for PX4 (`ardupilot` false) or ArduPilot, as markdown.
pub fn transition_table(ardupilot: bool) -> String {
    let ok = Step::Period {
        after_s: 0.01,
        good: true,
    };
    let bad = Step::Period {
        after_s: 0.01,
        good: false,
    };
    let hold_out = Step::Period {
        after_s: FAILSAFE.hold_s,
        good: false,
    };
    let on = Step::Mode {
        armed: true,
        external: true,
    };
    let off = Step::Mode {
        armed: true,
        external: false,
    };
    // The named states, each reached from a fresh machine with GUID_OPTIONS bit 3 confirmed.
    let states: [&[Step]; 6] = [
        &[],
        &[off, Step::InAir, ok],
        &[off, Step::InAir, on, ok],
        &[off, Step::InAir, on, ok, bad],
        &[off, Step::InAir, on, ok, bad, hold_out],
        &[off, Step::InAir, on, ok, bad, hold_out, off, ok],
    ];
    let events: [(&str, Step); 7] = [
        ("OFFBOARD/GUIDED, armed", on),
        ("another mode", off),
        ("disarmed", Step::Disarm),
        ("a period, state good", ok),
        ("a period, state bad", bad),
        ("a period, bad for hold_s", hold_out),
        ("MAV_CMD_USER_2", Step::Rearm),
    ];
    let mut text = String::from(
        "| state | event | next state | sent at the next period | told |\n|---|---|---|---|---|\n",
    );
    for steps in states {
        let mut start = Walk {
            machine: Engagement::new(Engage::Manual, FAILSAFE),
            ardupilot,
            now_s: 0.0,
        };
        start.machine.handle(Event::GuidOptions {
            thrust_as_thrust: true,
        });
        for s in steps {
            start.step(*s);
        }
        for (event_name, event) in events {
            let mut walk = start.clone();
            let (mut send, mut told) = walk.step(event);
            if !matches!(event, Step::Period { .. }) {
                let (next_send, next_told) = walk.step(ok);
                send = next_send;
                told.extend(next_told);
            }
            let told = if told.is_empty() {
                "-".to_string()
            } else {
                told.iter()
                    .map(|t| format!("`{t}`"))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            text.push_str(&format!(
                "| {} | {event_name} | {} | {} | {told} |\n",
                start.name(),
                walk.name(),
                sent(send)
            ));
        }
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;

    /// docs/safety.md's tables are the machine's: between each marker and the next blank line.
    #[test]
    fn docs_safety_md_shows_the_machine_s_own_tables() {
        let docs = include_str!("../../docs/safety.md");
        for (ardupilot, marker) in [
            (false, "<!-- engagement table: PX4 -->\n"),
            (true, "<!-- engagement table: ArduPilot -->\n"),
        ] {
            let at = docs.find(marker).expect("the marker in docs/safety.md") + marker.len();
            let shown = &docs[at..at + docs[at..].find("\n\n").unwrap_or(docs.len() - at) + 1];
            let table = transition_table(ardupilot);
            assert!(
                shown == table,
                "docs/safety.md's table after {marker:?} is not the machine's; the machine's:\n{table}"
            );
        }
    }

    #[test]
    fn the_table_has_a_row_for_each_state_and_event() {
        let table = transition_table(false);
        assert_eq!(table.lines().count(), 2 + 6 * 7);
        assert!(table.contains(
            "| stream stopped | OFFBOARD/GUIDED, armed | stream stopped | nothing | - |"
        ));
    }
}
