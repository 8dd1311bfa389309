//! Whether the bridge flies: engagement, the holds and the stream stop, as one pure state machine.
//!
//! It is fed what the autopilot says of itself (its flavour, armed, its mode, in the air,
//! ArduPilot's GUID_OPTIONS), the operator's re-arm, and at every control period the state's
//! [`Health`]. It answers with what goes out this period ([`Send`]), a mode request if any, what the
//! operator is told, and the [`Change`]s the engine acts on (a disengagement restarts the
//! controller). It does no IO and reads no clock: time comes with each period. Every rule of
//! docs/safety.md's tables and docs/bridge.md "Engaging" is kept here, as PX4 keeps its own in
//! `commander/failsafe`: the [`Supervisor`] judges the state's health and runs the hold's timers,
//! this machine decides what that means for what the autopilot gets.
//!
//! The promises, each checked after every event by `tests/engagement_sequences.rs`:
//! 1. It flies only while the autopilot is in OFFBOARD/GUIDED and armed (ArduPilot: and in the air,
//!    since it takes off in GUIDED on its own). Before that PX4 gets the passive stream it needs
//!    before OFFBOARD, and ArduPilot, which flies any target in GUIDED, gets nothing.
//! 2. After a stream stop it stays silent until the operator re-arms it (MAV_CMD_USER_2) or the
//!    vehicle is disarmed: PX4 goes back to OFFBOARD by itself after its failsafe, and ArduPilot's
//!    GUIDED flies any new target, so the state coming back must not fly the vehicle again.
//! 3. After the pilot takes over (the mode leaves OFFBOARD/GUIDED) it never asks for the mode
//!    again until the operator re-arms it.
//! 4. Every change of what it does is told to the operator once, at the period that makes it.

use super::announce::{Activity, Announcement, Announcer};
use super::config::{Engage, Failsafe};
use super::supervisor::{Decision, Health, HoldReason, Supervisor};
use crate::wire::dialect::MavSeverity;

/// Something the bridge learnt, or a period's turn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The autopilot's HEARTBEAT: ArduPilot or PX4, armed, and whether its `custom_mode` is
    /// OFFBOARD (PX4) or GUIDED (ArduPilot).
    Heartbeat {
        ardupilot: bool,
        armed: bool,
        external: bool,
    },
    /// CURRENT_MODE: PX4 sends it at once on a change. Once it has come from a PX4, the mode is taken
    /// from it alone, so that a HEARTBEAT sent before a change and delivered after it cannot undo it.
    CurrentMode { external: bool },
    /// EXTENDED_SYS_STATE: whether the autopilot says it is in the air.
    LandedState { in_air: bool },
    /// ArduPilot's GUID_OPTIONS came: whether bit 3 makes SET_ATTITUDE_TARGET's thrust a thrust.
    GuidOptions { thrust_as_thrust: bool },
    /// MAV_CMD_USER_2 to the bridge: the operator re-arms automatic engagement and a stopped stream.
    OperatorRearm,
    /// The force bound froze (`true`) or released the admittance filter.
    AdmittanceFrozen(bool),
    /// A control period at autopilot time `now_s`: the state's health, and whether the controller
    /// made a setpoint (`false` when the load stream is quiet and only the watchdog runs).
    Period {
        now_s: f64,
        health: Health,
        controller_setpoint: bool,
    },
}

/// What goes to the autopilot this period.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Send {
    /// Nothing: not yet, not to ArduPilot outside GUIDED, or the stream stopped.
    #[default]
    Nothing,
    /// The transferred controller's setpoint; `engaged` when the autopilot flies it, else the
    /// passive stream PX4 wants before OFFBOARD (the controller restarts at every such step).
    Setpoint { engaged: bool },
    /// The vehicle hold, for `reason`; `last_safe` flies the last good setpoint instead where there
    /// is one (a rejected step, while the state itself is fine).
    Hold { reason: HoldReason, last_safe: bool },
}

/// The mode the bridge asks the autopilot for (`engage = "auto"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ModeRequest {
    /// PX4's OFFBOARD.
    Offboard,
    /// ArduPilot's GUIDED.
    Guided,
}

/// A change the engine acts on or logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Change {
    /// The first HEARTBEAT: the autopilot's flavour is known, its streams may be asked for.
    AutopilotFound { ardupilot: bool },
    /// The mode became OFFBOARD/GUIDED.
    EnteredExternalMode,
    /// The pilot or the autopilot left OFFBOARD/GUIDED: passive at once, the controller restarts,
    /// and automatic engagement is spent.
    LeftExternalMode,
    /// The hold ran out while engaged: the stream stopped, for this reason.
    StreamStopped(HoldReason),
    /// The hold ran out while the autopilot did not fly the setpoints: nothing goes out this period.
    Silent(HoldReason),
    /// The operator re-armed a stopped stream.
    StreamRearmed,
    /// The operator re-armed automatic engagement, no stream having stopped.
    AutoEngageRearmed,
    /// A disarm ended a stream stop.
    StopEndedByDisarm,
    /// ArduPilot gets nothing before its GUID_OPTIONS is confirmed (said once).
    AwaitingGuidOptions,
}

/// What one event gives.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Output {
    /// What goes to the autopilot (periods only).
    pub send: Send,
    /// A mode to request, at most once until the operator re-arms.
    pub mode_request: Option<ModeRequest>,
    /// For the operator: STATUSTEXT, the log, events.csv.
    pub told: Vec<Announcement>,
    /// The activity when this event changed it (what `told` announces).
    pub new_activity: Option<Activity>,
    /// What changed, in order.
    pub changes: Vec<Change>,
}

/// What the autopilot has said of itself.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Autopilot {
    seen: bool,
    ardupilot: bool,
    armed: bool,
    external: bool,
    current_mode_seen: bool,
    in_air: bool,
    guid_thrust_ok: Option<bool>,
}

/// The state machine.
#[derive(Debug, Clone)]
pub struct Engagement {
    engage: Engage,
    supervisor: Supervisor,
    announcer: Announcer,
    autopilot: Autopilot,
    /// The stream stopped while engaged, with the hold's reason: silent until re-arm or disarm.
    stream_stopped: Option<HoldReason>,
    /// The automatic mode request was made, or the pilot took over: none until re-armed.
    auto_engage_spent: bool,
    frozen: bool,
    said_awaiting_guid_options: bool,
}

impl Engagement {
    /// A machine that engages per `engage`, its holds per `failsafe`.
    pub fn new(engage: Engage, failsafe: Failsafe) -> Self {
        Engagement {
            engage,
            supervisor: Supervisor::new(failsafe),
            announcer: Announcer::default(),
            autopilot: Autopilot::default(),
            stream_stopped: None,
            auto_engage_spent: false,
            frozen: false,
            said_awaiting_guid_options: false,
        }
    }

    /// Whether the autopilot flies the bridge's setpoints now: OFFBOARD/GUIDED and armed, and for
    /// ArduPilot in the air (its GUIDED takes off on its own before it is the bridge's).
    pub fn engaged(&self) -> bool {
        let a = &self.autopilot;
        a.external && a.armed && (!a.ardupilot || a.in_air)
    }

    /// Whether the autopilot's mode is OFFBOARD/GUIDED, armed or not.
    pub fn in_external_mode(&self) -> bool {
        self.autopilot.external
    }

    /// Whether a HEARTBEAT has come: the autopilot's flavour is known.
    pub fn autopilot_seen(&self) -> bool {
        self.autopilot.seen
    }

    /// Whether the autopilot is ArduPilot (as its HEARTBEAT says).
    pub fn ardupilot(&self) -> bool {
        self.autopilot.ardupilot
    }

    /// Whether ArduPilot's GUID_OPTIONS has been read without bit 3 (a setpoint's thrust would be a
    /// climb rate), or not yet read.
    pub fn guid_options_unconfirmed(&self) -> bool {
        self.autopilot.guid_thrust_ok != Some(true)
    }

    /// The stream stop under way, by the reason of the hold that ran out.
    pub fn stream_stopped(&self) -> Option<HoldReason> {
        self.stream_stopped
    }

    /// The hold under way, by the reason it began with.
    pub fn hold(&self) -> Option<HoldReason> {
        self.supervisor.hold()
    }

    /// What the operator is to know the bridge is doing.
    pub fn activity(&self) -> Activity {
        let hold = self.supervisor.hold();
        if !self.engaged() {
            // Before engagement a hold is the passive stream's business, but frames that disagree
            // are found only then, and are why the bridge will not fly.
            return match hold {
                Some(HoldReason::FramesDisagree) => Activity::Refusing(HoldReason::FramesDisagree),
                _ => Activity::Passive,
            };
        }
        match (self.stream_stopped, hold) {
            (Some(reason), _) => Activity::Stopped(reason),
            (None, Some(reason)) => Activity::Holding(reason),
            (None, None) => Activity::Engaged,
        }
    }

    /// Takes `event`.
    pub fn handle(&mut self, event: Event) -> Output {
        let mut out = Output::default();
        match event {
            Event::Heartbeat {
                ardupilot,
                armed,
                external,
            } => {
                let first = !self.autopilot.seen;
                self.autopilot.seen = true;
                self.autopilot.ardupilot = ardupilot;
                if self.autopilot.armed && !armed && self.stream_stopped.take().is_some() {
                    out.changes.push(Change::StopEndedByDisarm);
                }
                self.autopilot.armed = armed;
                if first {
                    out.changes.push(Change::AutopilotFound { ardupilot });
                }
                if !self.autopilot.current_mode_seen {
                    self.mode_seen(external, &mut out);
                }
            }
            Event::CurrentMode { external } => {
                // PX4's only: before a HEARTBEAT has said which autopilot sent it, its custom_mode
                // cannot be read (an ArduPilot's, taken for PX4's, would hide its HEARTBEATs' modes).
                if self.autopilot.seen && !self.autopilot.ardupilot {
                    self.autopilot.current_mode_seen = true;
                    self.mode_seen(external, &mut out);
                }
            }
            Event::LandedState { in_air } => self.autopilot.in_air = in_air,
            Event::GuidOptions { thrust_as_thrust } => {
                self.autopilot.guid_thrust_ok = Some(thrust_as_thrust)
            }
            Event::OperatorRearm => {
                self.auto_engage_spent = false;
                if self.stream_stopped.take().is_some() {
                    out.changes.push(Change::StreamRearmed);
                    out.told.push(Announcement {
                        severity: MavSeverity::MAV_SEVERITY_WARNING,
                        text: "SL: re-armed, streaming".into(),
                    });
                } else {
                    out.changes.push(Change::AutoEngageRearmed);
                }
            }
            Event::AdmittanceFrozen(frozen) => self.frozen = frozen,
            Event::Period {
                now_s,
                health,
                controller_setpoint,
            } => {
                self.period(now_s, &health, controller_setpoint, &mut out);
                let activity = self.activity();
                if self.announcer.announced() != Some(activity) {
                    out.new_activity = Some(activity);
                }
                out.told
                    .extend(self.announcer.update(activity, self.frozen));
            }
        }
        out
    }

    /// The mode as HEARTBEAT or CURRENT_MODE gives it: `external` is OFFBOARD or GUIDED.
    fn mode_seen(&mut self, external: bool, out: &mut Output) {
        if self.autopilot.external && !external {
            // The pilot or the autopilot took control back: never re-request until re-armed.
            self.auto_engage_spent = true;
            out.changes.push(Change::LeftExternalMode);
        }
        if !self.autopilot.external && external {
            out.changes.push(Change::EnteredExternalMode);
        }
        self.autopilot.external = external;
    }

    /// Whether setpoints may go to the autopilot at all: not before its flavour is known, not after
    /// a stream stop, and to ArduPilot (which acts on any attitude target in GUIDED) only engaged
    /// and with GUID_OPTIONS making thrust a thrust. PX4 wants the stream before OFFBOARD.
    fn may_send(&mut self, out: &mut Output) -> bool {
        if !self.autopilot.seen || self.stream_stopped.is_some() {
            return false;
        }
        if !self.autopilot.ardupilot {
            return true;
        }
        if self.guid_options_unconfirmed() {
            if !std::mem::replace(&mut self.said_awaiting_guid_options, true) {
                out.changes.push(Change::AwaitingGuidOptions);
            }
            return false;
        }
        self.engaged()
    }

    fn period(&mut self, now_s: f64, health: &Health, controller_setpoint: bool, out: &mut Output) {
        let decision = self.supervisor.decide(now_s, health);
        if let Decision::Silent(reason) = decision {
            if self.engaged() && self.stream_stopped.is_none() {
                self.stream_stopped = Some(reason);
                out.changes.push(Change::StreamStopped(reason));
            } else {
                out.changes.push(Change::Silent(reason));
            }
        }
        let may_send = self.may_send(out);
        out.send = match decision {
            _ if !may_send => Send::Nothing,
            Decision::Fly if controller_setpoint => Send::Setpoint {
                engaged: self.engaged(),
            },
            Decision::Fly | Decision::Silent(_) => Send::Nothing,
            Decision::Hold(reason) => Send::Hold {
                reason,
                last_safe: reason == HoldReason::BadStep,
            },
        };
        // engage = "auto": once, when the vehicle is armed and in the air and the controller flies
        // a healthy state. ArduPilot's setpoints wait for GUIDED, so its request does not wait
        // for one to have gone out; a GUID_OPTIONS without bit 3 is never asked for.
        let a = self.autopilot;
        let healthy = decision == Decision::Fly && controller_setpoint;
        let flavour_ready = !a.ardupilot || !self.guid_options_unconfirmed();
        if self.engage == Engage::Auto
            && !self.auto_engage_spent
            && a.seen
            && !a.external
            && a.armed
            && a.in_air
            && healthy
            && self.stream_stopped.is_none()
            && flavour_ready
        {
            self.auto_engage_spent = true;
            out.mode_request = Some(if a.ardupilot {
                ModeRequest::Guided
            } else {
                ModeRequest::Offboard
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const FAILSAFE: Failsafe = crate::bridge::config::PX4_FAILSAFE;

    fn stale_load() -> Health {
        Health {
            load_age_s: Some(1.0),
            ..Health::good()
        }
    }

    fn period(m: &mut Engagement, now_s: f64, health: Health) -> Output {
        m.handle(Event::Period {
            now_s,
            health,
            controller_setpoint: health.step_ok,
        })
    }

    fn px4_heartbeat(armed: bool, external: bool) -> Event {
        Event::Heartbeat {
            ardupilot: false,
            armed,
            external,
        }
    }

    fn texts(out: &Output) -> Vec<&str> {
        out.told.iter().map(|a| a.text.as_str()).collect()
    }

    #[test]
    fn px4_gets_the_passive_stream_and_flies_once_in_offboard() {
        let mut m = Engagement::new(Engage::Manual, FAILSAFE);
        let out = period(&mut m, 0.0, Health::good());
        assert_eq!(
            (out.send, texts(&out)),
            (Send::Nothing, vec!["SL: passive"])
        );
        m.handle(px4_heartbeat(true, false));
        let out = period(&mut m, 0.01, Health::good());
        assert_eq!(out.send, Send::Setpoint { engaged: false });
        assert!(out.told.is_empty());
        m.handle(px4_heartbeat(true, true));
        let out = period(&mut m, 0.02, Health::good());
        assert_eq!(out.send, Send::Setpoint { engaged: true });
        assert_eq!(texts(&out), ["SL: engaged, flying the load"]);
    }

    #[test]
    fn engaging_straight_into_a_hold_says_both_in_order() {
        let mut m = Engagement::new(Engage::Manual, FAILSAFE);
        m.handle(px4_heartbeat(true, false));
        period(&mut m, 0.0, Health::good());
        period(&mut m, 0.01, stale_load());
        m.handle(px4_heartbeat(true, true));
        let out = period(&mut m, 0.02, stale_load());
        assert_eq!(
            texts(&out),
            ["SL: engaged, flying the load", "SL: hold: load state stale"]
        );
        assert_eq!(
            out.new_activity,
            Some(Activity::Holding(HoldReason::StaleLoad))
        );
    }

    #[test]
    fn a_stream_stop_outlasts_px4_s_return_to_offboard_until_rearmed() {
        let mut m = Engagement::new(Engage::Manual, FAILSAFE);
        m.handle(px4_heartbeat(true, true));
        period(&mut m, 0.0, Health::good());
        period(&mut m, 0.1, stale_load());
        let out = period(&mut m, 2.2, stale_load());
        assert_eq!(out.changes, [Change::StreamStopped(HoldReason::StaleLoad)]);
        // PX4's failsafe leaves OFFBOARD, then goes back to it by itself; the state comes back.
        m.handle(px4_heartbeat(true, false));
        m.handle(px4_heartbeat(true, true));
        for k in 0..100 {
            let out = period(&mut m, 3.0 + f64::from(k) * 0.01, Health::good());
            assert_eq!(out.send, Send::Nothing);
        }
        let out = m.handle(Event::OperatorRearm);
        assert_eq!(texts(&out), ["SL: re-armed, streaming"]);
        assert_eq!(
            period(&mut m, 4.1, Health::good()).send,
            Send::Setpoint { engaged: true }
        );
    }

    #[test]
    fn a_disarm_ends_a_stream_stop() {
        let mut m = Engagement::new(Engage::Manual, FAILSAFE);
        m.handle(px4_heartbeat(true, true));
        period(&mut m, 0.0, stale_load());
        period(&mut m, 2.1, stale_load());
        assert!(m.stream_stopped().is_some());
        let out = m.handle(px4_heartbeat(false, true));
        assert_eq!(out.changes, [Change::StopEndedByDisarm]);
        assert_eq!(m.stream_stopped(), None);
    }

    #[test]
    fn a_late_heartbeat_cannot_undo_px4_s_current_mode() {
        let mut m = Engagement::new(Engage::Manual, FAILSAFE);
        m.handle(px4_heartbeat(true, true));
        let out = m.handle(Event::CurrentMode { external: false });
        assert_eq!(out.changes, [Change::LeftExternalMode]);
        m.handle(px4_heartbeat(true, true));
        assert!(!m.engaged());
    }

    #[test]
    fn ardupilot_gets_nothing_until_guided_in_the_air_with_guid_options_confirmed() {
        let mut m = Engagement::new(Engage::Manual, FAILSAFE);
        m.handle(Event::Heartbeat {
            ardupilot: true,
            armed: true,
            external: true,
        });
        // GUIDED on the ground: its own takeoff, not the bridge's.
        let out = period(&mut m, 0.0, Health::good());
        assert_eq!(out.send, Send::Nothing);
        assert_eq!(out.changes, [Change::AwaitingGuidOptions]);
        m.handle(Event::GuidOptions {
            thrust_as_thrust: true,
        });
        assert_eq!(period(&mut m, 0.01, Health::good()).send, Send::Nothing);
        m.handle(Event::LandedState { in_air: true });
        assert_eq!(
            period(&mut m, 0.02, Health::good()).send,
            Send::Setpoint { engaged: true }
        );
        m.handle(Event::GuidOptions {
            thrust_as_thrust: false,
        });
        assert_eq!(period(&mut m, 0.03, Health::good()).send, Send::Nothing);
    }

    #[test]
    fn auto_engagement_asks_once_and_never_after_the_pilot_took_over() {
        let mut m = Engagement::new(Engage::Auto, FAILSAFE);
        m.handle(px4_heartbeat(true, false));
        assert_eq!(period(&mut m, 0.0, Health::good()).mode_request, None);
        m.handle(Event::LandedState { in_air: true });
        assert_eq!(
            period(&mut m, 0.01, Health::good()).mode_request,
            Some(ModeRequest::Offboard)
        );
        assert_eq!(period(&mut m, 0.02, Health::good()).mode_request, None);
        m.handle(px4_heartbeat(true, true));
        m.handle(px4_heartbeat(true, false));
        assert_eq!(period(&mut m, 0.03, Health::good()).mode_request, None);
        m.handle(Event::OperatorRearm);
        assert_eq!(
            period(&mut m, 0.04, Health::good()).mode_request,
            Some(ModeRequest::Offboard)
        );
    }

    #[test]
    fn a_bad_step_holds_on_the_last_safe_setpoint() {
        let mut m = Engagement::new(Engage::Manual, FAILSAFE);
        m.handle(px4_heartbeat(true, true));
        let bad = Health {
            step_ok: false,
            ..Health::good()
        };
        assert_eq!(
            period(&mut m, 0.0, bad).send,
            Send::Hold {
                reason: HoldReason::BadStep,
                last_safe: true
            }
        );
    }
}
