//! The bridge's promises, checked after every event of random event sequences: the engagement
//! state machine (`src/bridge/engagement.rs`) is driven as the engine drives it, and a reference
//! model written apart from it says what each promise allows.
//!
//! The model is the promises as docs/safety.md and docs/bridge.md state them, not the machine's
//! code: what the autopilot said (with PX4's CURRENT_MODE taking over from HEARTBEAT), when a hold
//! began (its first bad period after the state was last good for 0.5 s), when the stream stopped,
//! who re-armed it. The sequences mix single events with the moves a real flight makes: PX4 leaving
//! OFFBOARD in its failsafe and going back to it by itself, ArduPilot's own takeoff in GUIDED, a
//! reboot, GUID_OPTIONS arriving late, the pilot switching modes mid-hold, a disarm in a hold, a
//! re-arm while the state is stale, and states that flicker.

use proptest::prelude::*;
use slungload::bridge::announce::Activity;
use slungload::bridge::config::{Engage, Failsafe};
use slungload::bridge::engagement::{Change, Engagement, Event, ModeRequest, Send};
use slungload::bridge::supervisor::{Health, HoldReason, RECOVERY_S};

const FAILSAFE: Failsafe = Failsafe {
    vehicle_stale_s: 0.1,
    load_stale_s: 0.2,
    hold_s: 2.0,
    slack_tension_n: 2.0,
    slack_s: 0.3,
    max_force_estimate_n: 10.0,
    cable_length_tolerance_m: 0.3,
    max_cable_angle_deg: 60.0,
};

/// The state's health in one period: good, or one thing wrong.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum State {
    Good,
    Bad(HoldReason),
    /// The cable slack (tension under 2 N): a fault only once it has lasted 0.3 s.
    Slack,
}

impl State {
    fn health(self) -> Health {
        let good = Health {
            vehicle_age_s: Some(0.01),
            load_age_s: Some(0.01),
            tension_n: Some(9.8),
            step_ok: true,
            cable_plausible: true,
            cable_angle_rad: Some(0.1),
            frames_disagree: false,
        };
        match self {
            State::Good => good,
            State::Slack => Health {
                tension_n: Some(0.5),
                ..good
            },
            State::Bad(reason) => match reason {
                HoldReason::StaleVehicle => Health {
                    vehicle_age_s: Some(0.5),
                    ..good
                },
                HoldReason::StaleLoad => Health {
                    load_age_s: None,
                    ..good
                },
                HoldReason::SlackCable => unreachable!("State::Slack"),
                HoldReason::BadStep => Health {
                    step_ok: false,
                    ..good
                },
                HoldReason::ImplausibleCable => Health {
                    cable_plausible: false,
                    ..good
                },
                HoldReason::CableFarFromVertical => Health {
                    cable_angle_rad: Some(1.5),
                    ..good
                },
                HoldReason::FramesDisagree => Health {
                    frames_disagree: true,
                    ..good
                },
            },
        }
    }
}

/// One move of the sequence: an event, or a few that a real flight makes together.
#[derive(Debug, Clone)]
enum Move {
    Heartbeat {
        armed: bool,
        external: bool,
    },
    CurrentMode {
        external: bool,
    },
    Landed {
        in_air: bool,
    },
    GuidOptions {
        ok: bool,
    },
    Rearm,
    Frozen(bool),
    /// `n` periods of `dt_s` each in `state`, the controller making a setpoint when it can.
    Periods {
        n: usize,
        dt_s: f64,
        state: State,
    },
    /// A state that flickers: `bad` for 0.3 s, good for 0.1 s, `n` times.
    Flicker {
        n: usize,
        bad: HoldReason,
    },
    /// PX4's failsafe: it leaves OFFBOARD, then goes back to it by itself.
    Px4FailsafeReturn,
    /// The autopilot reboots: disarmed, on the ground, in a mode of its own.
    Reboot,
}

fn reason() -> impl Strategy<Value = HoldReason> {
    prop_oneof![
        Just(HoldReason::StaleVehicle),
        Just(HoldReason::StaleLoad),
        Just(HoldReason::BadStep),
        Just(HoldReason::ImplausibleCable),
        Just(HoldReason::CableFarFromVertical),
        Just(HoldReason::FramesDisagree),
    ]
}

fn state() -> impl Strategy<Value = State> {
    prop_oneof![
        4 => Just(State::Good),
        3 => reason().prop_map(State::Bad),
        1 => Just(State::Slack),
    ]
}

fn a_move() -> impl Strategy<Value = Move> {
    prop_oneof![
        4 => (any::<bool>(), any::<bool>()).prop_map(|(armed, external)| Move::Heartbeat { armed, external }),
        2 => any::<bool>().prop_map(|external| Move::CurrentMode { external }),
        2 => any::<bool>().prop_map(|in_air| Move::Landed { in_air }),
        1 => any::<bool>().prop_map(|ok| Move::GuidOptions { ok }),
        2 => Just(Move::Rearm),
        1 => any::<bool>().prop_map(Move::Frozen),
        8 => (1usize..40, prop_oneof![Just(0.01), Just(0.05), Just(0.2), Just(0.7)], state())
            .prop_map(|(n, dt_s, state)| Move::Periods { n, dt_s, state }),
        1 => (1usize..12, reason()).prop_map(|(n, bad)| Move::Flicker { n, bad }),
        1 => Just(Move::Px4FailsafeReturn),
        1 => Just(Move::Reboot),
    ]
}

/// What the promises allow, from what was said to the bridge and what it sent.
#[derive(Debug, Default)]
struct Model {
    ardupilot: bool,
    seen: bool,
    armed: bool,
    external: bool,
    current_mode_seen: bool,
    in_air: bool,
    guid_ok: Option<bool>,
    /// The stream stopped while engaged, for this reason, and no re-arm or disarm since.
    stopped: Option<HoldReason>,
    /// The pilot took over, or the mode was requested, since the last re-arm.
    spent: bool,
    /// The hold under way: when it began, and why.
    hold: Option<(f64, HoldReason)>,
    good_since_s: Option<f64>,
    slack_since_s: Option<f64>,
    /// Since when every period has been bad (none good in between).
    bad_run_since_s: Option<f64>,
    frozen: bool,
    frozen_said: bool,
    /// The activity last told, as the model sees it.
    told: Option<Activity>,
}

impl Model {
    fn engaged(&self) -> bool {
        self.external && self.armed && (!self.ardupilot || self.in_air)
    }

    fn mode(&mut self, external: bool) {
        if self.external && !external {
            self.spent = true;
        }
        self.external = external;
    }

    /// The period's state at `now_s`, as the failsafe table reads it.
    fn period(&mut self, now_s: f64, state: State) -> Option<HoldReason> {
        let fault = match state {
            State::Good => {
                self.slack_since_s = None;
                None
            }
            State::Bad(reason) => {
                self.slack_since_s = None;
                Some(reason)
            }
            State::Slack => {
                let since = *self.slack_since_s.get_or_insert(now_s);
                (now_s - since >= FAILSAFE.slack_s).then_some(HoldReason::SlackCable)
            }
        };
        match fault {
            Some(reason) => {
                self.good_since_s = None;
                self.hold.get_or_insert((now_s, reason));
                self.bad_run_since_s.get_or_insert(now_s);
            }
            None => {
                self.bad_run_since_s = None;
                let since = *self.good_since_s.get_or_insert(now_s);
                if now_s - since >= RECOVERY_S {
                    self.hold = None;
                }
            }
        }
        fault
    }

    fn activity(&self) -> Activity {
        let reason = self.hold.map(|(_, r)| r);
        if !self.engaged() {
            return match reason {
                Some(HoldReason::FramesDisagree) => Activity::Refusing(HoldReason::FramesDisagree),
                _ => Activity::Passive,
            };
        }
        match (self.stopped, reason) {
            (Some(r), _) => Activity::Stopped(r),
            (None, Some(r)) => Activity::Holding(r),
            (None, None) => Activity::Engaged,
        }
    }

    /// The lines a change from the activity last told to `now` calls for.
    fn lines(&self, now: Activity) -> Vec<String> {
        if self.told == Some(now) {
            return Vec::new();
        }
        let was_engaged = matches!(
            self.told,
            Some(Activity::Engaged | Activity::Holding(_) | Activity::Stopped(_))
        );
        match now {
            Activity::Passive => vec!["SL: passive".into()],
            Activity::Engaged if matches!(self.told, Some(Activity::Holding(_))) => {
                vec!["SL: hold over, flying the load".into()]
            }
            Activity::Engaged => vec!["SL: engaged, flying the load".into()],
            Activity::Holding(r) if !was_engaged => vec![
                "SL: engaged, flying the load".into(),
                format!("SL: hold: {}", r.text()),
            ],
            Activity::Holding(r) | Activity::Refusing(r) => vec![format!("SL: hold: {}", r.text())],
            Activity::Stopped(r) => vec![
                format!("SL: stream stopped: {}", r.text()),
                "SL: MAV_CMD_USER_2 re-arms the bridge".into(),
            ],
        }
    }
}

/// Drives one machine and its model through `moves`, checking every promise after each event.
struct Run {
    machine: Engagement,
    model: Model,
    engage: Engage,
    now_s: f64,
    /// Mode requests since the last re-arm.
    requests: usize,
    events: usize,
}

impl Run {
    fn new(ardupilot: bool, engage: Engage) -> Self {
        Run {
            machine: Engagement::new(engage, FAILSAFE),
            model: Model {
                ardupilot,
                ..Model::default()
            },
            engage,
            now_s: 0.0,
            requests: 0,
            events: 0,
        }
    }

    fn play(&mut self, m: &Move) -> Result<(), TestCaseError> {
        let ardupilot = self.model.ardupilot;
        match *m {
            Move::Heartbeat { armed, external } => self.heartbeat(armed, external)?,
            Move::CurrentMode { external } => {
                // A PX4's, once a HEARTBEAT has said it is one.
                if !ardupilot && self.model.seen {
                    self.model.current_mode_seen = true;
                    self.model.mode(external);
                }
                self.event(Event::CurrentMode { external })?;
            }
            Move::Landed { in_air } => {
                self.model.in_air = in_air;
                self.event(Event::LandedState { in_air })?;
            }
            Move::GuidOptions { ok } => {
                self.model.guid_ok = Some(ok);
                self.event(Event::GuidOptions {
                    thrust_as_thrust: ok,
                })?;
            }
            Move::Rearm => {
                self.model.spent = false;
                self.model.stopped = None;
                self.requests = 0;
                self.event(Event::OperatorRearm)?;
            }
            Move::Frozen(frozen) => {
                self.model.frozen = frozen;
                self.event(Event::AdmittanceFrozen(frozen))?;
            }
            Move::Periods { n, dt_s, state } => {
                for _ in 0..n {
                    self.period(dt_s, state)?;
                }
            }
            Move::Flicker { n, bad } => {
                for _ in 0..n {
                    for _ in 0..6 {
                        self.period(0.05, State::Bad(bad))?;
                    }
                    for _ in 0..2 {
                        self.period(0.05, State::Good)?;
                    }
                }
            }
            Move::Px4FailsafeReturn => {
                let armed = self.model.armed;
                if self.model.current_mode_seen {
                    self.play(&Move::CurrentMode { external: false })?;
                    self.play(&Move::CurrentMode { external: true })?;
                } else {
                    self.heartbeat(armed, false)?;
                    self.heartbeat(armed, true)?;
                }
            }
            Move::Reboot => {
                self.heartbeat(false, false)?;
                self.play(&Move::Landed { in_air: false })?;
            }
        }
        Ok(())
    }

    fn heartbeat(&mut self, armed: bool, external: bool) -> Result<(), TestCaseError> {
        let model = &mut self.model;
        model.seen = true;
        if model.armed && !armed {
            model.stopped = None;
        }
        model.armed = armed;
        if !model.current_mode_seen {
            model.mode(external);
        }
        let ardupilot = model.ardupilot;
        self.event(Event::Heartbeat {
            ardupilot,
            armed,
            external,
        })
    }

    fn period(&mut self, dt_s: f64, state: State) -> Result<(), TestCaseError> {
        self.now_s += dt_s;
        let now_s = self.now_s;
        let model_before_engaged = self.model.engaged();
        let fault = self.model.period(now_s, state);
        let controller_setpoint = !matches!(state, State::Bad(HoldReason::BadStep));
        let out = self.machine.handle(Event::Period {
            now_s,
            health: state.health(),
            controller_setpoint,
        });
        self.events += 1;
        let model = &mut self.model;
        let engaged = model_before_engaged;

        // Promise 2: a stop comes only while engaged, after the whole hold; then nothing goes out
        // until a re-arm or a disarm.
        if let Some(Change::StreamStopped(reason)) = out
            .changes
            .iter()
            .find(|c| matches!(c, Change::StreamStopped(_)))
        {
            // It names what is wrong when the hold runs out.
            let (began, _) = model.hold.expect("a stop ends a hold");
            prop_assert!(engaged, "stopped while not engaged");
            prop_assert!(
                now_s - began >= FAILSAFE.hold_s - 1e-9,
                "stopped {} s into the hold",
                now_s - began
            );
            prop_assert_eq!(Some(*reason), fault);
            prop_assert!(model.stopped.is_none(), "stopped twice");
            model.stopped = Some(*reason);
        }
        if let (true, None, Some(since)) = (engaged, model.stopped, model.bad_run_since_s) {
            prop_assert!(
                now_s - since < FAILSAFE.hold_s,
                "bad for {} s while engaged, and streaming",
                now_s - since
            );
        }
        prop_assert_eq!(model.stopped, self.machine.stream_stopped());
        if model.stopped.is_some() {
            prop_assert_eq!(out.send, Send::Nothing, "a stopped stream sent");
        }

        // Promise 1: it flies only engaged; PX4 gets the passive stream before, ArduPilot nothing.
        match out.send {
            Send::Nothing => {}
            Send::Setpoint { engaged: flown } => {
                prop_assert!(model.seen);
                prop_assert_eq!(flown, engaged, "setpoint marked as flown or not wrongly");
                prop_assert!(fault.is_none() && controller_setpoint, "flew a bad state");
            }
            Send::Hold { reason, last_safe } => {
                // The hold flies what is wrong now, for at most hold_s from the hold's start.
                prop_assert!(model.seen);
                prop_assert_eq!(Some(reason), fault);
                let (began, _) = model.hold.expect("a hold");
                prop_assert!(now_s - began < FAILSAFE.hold_s, "held past hold_s");
                prop_assert_eq!(last_safe, reason == HoldReason::BadStep);
            }
        }
        if out.send != Send::Nothing && model.ardupilot {
            prop_assert!(engaged, "ArduPilot got a setpoint while not engaged");
            prop_assert_eq!(
                model.guid_ok,
                Some(true),
                "ArduPilot without GUID_OPTIONS bit 3"
            );
        }
        // A healthy state with the controller's setpoint goes out, wherever the promises let it.
        let may = model.seen
            && model.stopped.is_none()
            && (!model.ardupilot || (engaged && model.guid_ok == Some(true)));
        if may && fault.is_none() && controller_setpoint {
            prop_assert_eq!(out.send, Send::Setpoint { engaged });
        }

        // Promise 3: a mode request only while auto, not spent, armed, in the air, not in the mode.
        if let Some(request) = out.mode_request {
            prop_assert_eq!(self.engage, Engage::Auto);
            prop_assert!(!model.spent, "asked for the mode after the pilot took over");
            prop_assert!(!model.external && model.armed && model.in_air);
            prop_assert!(model.stopped.is_none());
            prop_assert_eq!(
                request,
                if model.ardupilot {
                    ModeRequest::Guided
                } else {
                    ModeRequest::Offboard
                }
            );
            self.requests += 1;
            prop_assert_eq!(self.requests, 1, "asked twice without a re-arm");
            model.spent = true;
        }

        // Promise 4: each change told once, at the period that makes it, and nothing else.
        let activity = model.activity();
        prop_assert_eq!(activity, self.machine.activity());
        let mut expected = model.lines(activity);
        model.told = Some(activity);
        if model.frozen != model.frozen_said {
            model.frozen_said = model.frozen;
            expected.push(if model.frozen {
                "SL: admittance frozen (force bound)".into()
            } else {
                "SL: admittance released".into()
            });
        }
        let told: Vec<String> = out.told.iter().map(|a| a.text.clone()).collect();
        prop_assert_eq!(told, expected);
        Ok(())
    }

    fn event(&mut self, event: Event) -> Result<(), TestCaseError> {
        self.events += 1;
        let out = self.machine.handle(event);
        let model = &self.model;
        prop_assert_eq!(out.send, Send::Nothing, "only a period sends");
        prop_assert_eq!(out.mode_request, None, "only a period asks for the mode");
        prop_assert_eq!(self.machine.engaged(), model.engaged());
        prop_assert_eq!(self.machine.stream_stopped(), model.stopped);
        let rearmed_stream = out.changes.contains(&Change::StreamRearmed);
        let told: Vec<&str> = out.told.iter().map(|a| a.text.as_str()).collect();
        // Between periods only a re-armed stream is told, at once.
        prop_assert_eq!(told.is_empty(), !rearmed_stream);
        Ok(())
    }
}

/// Enough cases to find a one-flag mistake: the sequences are long (up to 60 moves, each up to 40
/// periods), and every promise is checked after each of their events.
const CASES: u32 = 2000;

proptest! {
    #![proptest_config(ProptestConfig { cases: CASES, ..ProptestConfig::default() })]

    #[test]
    fn every_promise_holds_after_every_event(
        ardupilot in any::<bool>(),
        auto in any::<bool>(),
        moves in prop::collection::vec(a_move(), 1..60),
    ) {
        let engage = if auto { Engage::Auto } else { Engage::Manual };
        let mut run = Run::new(ardupilot, engage);
        for m in &moves {
            run.play(m)?;
        }
        prop_assert!(run.events >= moves.len());
    }
}

/// The moves named in the module's doc, each at least once, in one flight: the machine keeps every
/// promise through them (the random sequences meet them too, but not in a known order).
#[test]
fn a_flight_through_every_named_move_keeps_the_promises() {
    for ardupilot in [false, true] {
        let mut run = Run::new(ardupilot, Engage::Auto);
        let good = |n| Move::Periods {
            n,
            dt_s: 0.01,
            state: State::Good,
        };
        let stale = |n| Move::Periods {
            n,
            dt_s: 0.05,
            state: State::Bad(HoldReason::StaleLoad),
        };
        let moves = [
            Move::Heartbeat {
                armed: true,
                external: true,
            },
            good(10),
            Move::Landed { in_air: true },
            good(10),
            Move::GuidOptions { ok: true },
            good(10),
            stale(20),
            Move::Heartbeat {
                armed: true,
                external: false,
            },
            Move::Heartbeat {
                armed: true,
                external: true,
            },
            stale(40),
            Move::Px4FailsafeReturn,
            good(100),
            Move::Rearm,
            stale(10),
            Move::Rearm,
            good(100),
            Move::Flicker {
                n: 8,
                bad: HoldReason::ImplausibleCable,
            },
            stale(10),
            Move::Heartbeat {
                armed: false,
                external: true,
            },
            Move::Reboot,
            good(10),
        ];
        for m in &moves {
            run.play(m).unwrap();
        }
        assert!(run.model.stopped.is_none() && run.events > 300);
    }
}
