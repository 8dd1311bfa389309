//! The bridge's logic, apart from its sockets: frames in, state, control core, supervisor,
//! setpoints and log rows out. Wall time comes in as an argument (seconds since the bridge started),
//! so the same engine runs under the service, in tests and under the fuzzer.
//!
//! The engine owns its parts, each sans-IO and each with one job, and wires them: it reads each
//! frame, hands it to the part it is for, takes what the part answers to its queues and its
//! counters, and hands the engagement machine ([`Engagement`]) the events that decide whether the
//! bridge flies.
//!
//! - [`link`]: the autopilot's discovery, the bridge's HEARTBEAT, the stream requests and the
//!   watch on the streams, TIMESYNC both ways, and who on the wire is addressed as the bridge;
//! - [`params`]: the gains as MAVLink parameters and their tuning file, and ArduPilot's
//!   GUID_OPTIONS;
//! - [`intake`]: the vehicle's and the load's states from the wire into the [`StateTracker`], and
//!   the check of a motion-capture tracker's frame against the EKF's;
//! - [`targets`]: the load's reference (scenario, waypoints, position targets);
//! - [`control`]: the control step, the hold's setpoint and the guard on every setpoint;
//! - [`log_rows`]: the rows of the CSVs and the live view;
//! - [`report`]: the counters.
//!
//! This file is over 600 lines for its tests, which drive the engine whole by hand-made frames
//! and a hand-made clock; its code (some 660 lines) is the wiring: each frame's dispatch and
//! counters, and what the engine does on each of the engagement machine's answers.

mod control;
mod intake;
mod link;
mod log_rows;
mod params;
mod report;
mod targets;

pub use log_rows::{EventRow, HealthRow, LogLine, SetpointRow};
pub use report::{BridgeReport, LinkHealth};

use super::announce::Announcement;
use super::config::BridgeConfig;
use super::engagement::{Change, Engagement, Event, ModeRequest, Send};
use super::state::{Peer, StateTracker};
use crate::wire::modes::{copter, px4};
use crate::wire::{dialect::*, Frame, MavMessage};
use control::Control;
use intake::{Intake, VehicleSample};
use link::{Link, Timesync};
use mavlink::{MavHeader, Message};
use params::Params;
use slungload_core::setpoint::AttitudeSetpoint;
use slungload_core::{CompliantController, Measurement, StepOutput, Vec3};
use targets::Reference;

/// MAV_CMD_USER_2 to the bridge re-arms automatic engagement after a pilot took control back.
pub const REARM_AUTO_ENGAGE: MavCmd = MavCmd::MAV_CMD_USER_2;

/// A STATUSTEXT of `text`, cut to the 50 characters the message holds.
fn statustext(severity: MavSeverity, text: &str) -> MavMessage {
    let text: String = text.chars().take(50).collect();
    MavMessage::STATUSTEXT(STATUSTEXT_DATA {
        severity,
        text: text.as_str().into(),
        ..Default::default()
    })
}

/// The bridge between one autopilot and one load tracker.
pub struct Engine {
    config: BridgeConfig,
    /// Whether the bridge flies: engagement, holds, the stream stop, what the operator is told.
    engagement: Engagement,
    tracker: StateTracker,
    /// Wall time of the call being handled, s since the bridge started.
    wall_s: f64,
    sequence: u8,
    link: Link,
    params: Params,
    intake: Intake,
    reference: Reference,
    control: Control,
    report: BridgeReport,
    health: LinkHealth,
    logs: Vec<LogLine>,
    outbox: Vec<MavMessage>,
    /// What goes to the load tracker (its TIMESYNC requests), on its own link where it has one.
    to_tracker: Vec<MavMessage>,
    replies: Vec<MavMessage>,
}

impl Engine {
    /// An engine for `config`, flying with `controller` (made from `config.controller`, and tuned).
    pub fn new(config: BridgeConfig, controller: CompliantController) -> Self {
        Self {
            params: Params::new(&config, &controller),
            control: Control::new(&config, controller),
            engagement: Engagement::new(config.engage, config.failsafe),
            tracker: StateTracker::new(config.load_clock, config.autopilot_clock),
            wall_s: 0.0,
            sequence: 0,
            link: Link::default(),
            intake: Intake::new(
                config.controller.system.cable_length_m,
                config.failsafe.cable_length_tolerance_m,
            ),
            reference: Reference::default(),
            report: BridgeReport::default(),
            health: LinkHealth::default(),
            logs: Vec::new(),
            outbox: Vec::new(),
            to_tracker: Vec::new(),
            replies: Vec::new(),
            config,
        }
    }

    /// Whether the autopilot flies the bridge's setpoints now.
    pub fn engaged(&self) -> bool {
        self.engagement.engaged()
    }

    /// The config it runs.
    pub fn config(&self) -> &BridgeConfig {
        &self.config
    }

    /// What it has done so far.
    pub fn report(&self) -> &BridgeReport {
        &self.report
    }

    /// The autopilot's seconds per wall second (1 on a real vehicle, the speedup in SITL).
    pub fn clock_rate(&self) -> f64 {
        self.tracker.clock_rate()
    }

    /// How old the latest vehicle state was when it arrived, s, by TIMESYNC (`None` until synced).
    pub fn downlink_latency_s(&self) -> Option<f64> {
        self.tracker.vehicle_latency_s()
    }

    /// The health counters since the last call, which resets them.
    pub fn take_health(&mut self) -> LinkHealth {
        std::mem::take(&mut self.health)
    }

    /// The messages to send, each with its header, in order; the queue is emptied.
    pub fn take_outbox(&mut self) -> Vec<(MavHeader, MavMessage)> {
        std::mem::take(&mut self.outbox)
            .into_iter()
            .map(|m| (self.header(), m))
            .collect()
    }

    /// The messages for the load tracker, each with its header; the queue is emptied. They go on
    /// the tracker's own link (`load_link`), or with the outbox where it shares the autopilot's.
    pub fn take_tracker_outbox(&mut self) -> Vec<(MavHeader, MavMessage)> {
        std::mem::take(&mut self.to_tracker)
            .into_iter()
            .map(|m| (self.header(), m))
            .collect()
    }

    /// The answers to the frames received since the last call, each with its header: they go back on
    /// the link those frames came in on (a load tracker's TIMESYNC on its own link, say), not to the
    /// autopilot. Take them after [`Self::take_outbox`], so that a setpoint a frame caused goes first.
    pub fn take_replies(&mut self) -> Vec<(MavHeader, MavMessage)> {
        std::mem::take(&mut self.replies)
            .into_iter()
            .map(|m| (self.header(), m))
            .collect()
    }

    /// The log rows made since the last call.
    pub fn take_logs(&mut self) -> Vec<LogLine> {
        std::mem::take(&mut self.logs)
    }

    /// The periodic work, called every few milliseconds: the bridge's HEARTBEAT at 1 Hz, the stream
    /// requests every 2 s (so an autopilot that rebooted gets them again), TIMESYNC, the watch on
    /// the streams and the stale-state watchdog.
    pub fn tick(&mut self, wall_s: f64) {
        self.wall_s = wall_s;
        self.outbox.extend(self.link.heartbeat_due(wall_s));
        self.outbox
            .extend(self.link.poll_requests(wall_s, &self.config));
        let seen = self.engagement.autopilot_seen();
        if self.link.round_due(wall_s, seen) {
            self.request_streams();
        }
        let (to_autopilot, to_tracker) =
            self.link
                .timesync_due(wall_s, seen, &mut self.tracker, &self.config);
        self.outbox.extend(to_autopilot);
        self.to_tracker.extend(to_tracker);
        for text in self.link.check_streams(wall_s, &self.config) {
            self.statustext(text);
        }
        self.watchdog();
    }

    fn header(&mut self) -> MavHeader {
        self.sequence = self.sequence.wrapping_add(1);
        crate::wire::header(
            self.config.autopilot_system,
            self.config.component_id,
            self.sequence,
        )
    }

    /// A new round of stream requests, and on ArduPilot the question whether GUID_OPTIONS makes
    /// the thrust a thrust, until it is answered.
    fn request_streams(&mut self) {
        let ardupilot = self.engagement.ardupilot();
        self.outbox.extend(
            self.link
                .request_streams(self.wall_s, ardupilot, &self.config),
        );
        if ardupilot && self.engagement.guid_options_unconfirmed() {
            self.outbox.push(params::guid_options_request(&self.config));
        }
    }

    /// A message addressed to another system or component, which the bridge would otherwise take:
    /// dropped, and counted.
    fn misaddressed(&mut self, message_name: &str) {
        self.report.wrong_target += 1;
        self.health.dropped += 1;
        if self.report.wrong_target == 1 {
            tracing::info!(
                "ignored a {message_name} addressed to another system or component; further ones are counted"
            );
        }
    }

    /// One frame from a link, received at `wall_s`.
    pub fn receive(&mut self, frame: Frame, wall_s: f64) {
        self.wall_s = wall_s;
        let Frame {
            header,
            message,
            signed,
        } = frame;
        if !signed && self.config.signing.is_some() && link::needs_signature(&self.config, &message)
        {
            self.report.unsigned_refused += 1;
            self.health.dropped += 1;
            if self.report.unsigned_refused == 1 {
                tracing::warn!(
                    "refused an unsigned {} addressed to the bridge (signing is on); further ones are counted",
                    message.message_name()
                );
            }
            return;
        }
        let controller = self.control.controller_mut();
        if self
            .params
            .handle(&message, &self.config, controller, &mut self.outbox)
        {
            return;
        }
        let from_system = header.system_id == u32::from(self.config.autopilot_system);
        let from_autopilot = from_system && header.component_id == self.config.autopilot_component;
        let from_tracker = from_system && header.component_id == self.config.load_tracker_component;
        let ardupilot = self.engagement.ardupilot();
        let wall = wall_s;
        match message {
            MavMessage::HEARTBEAT(hb) if from_autopilot => {
                self.link.autopilot_heard(wall);
                self.heartbeat(&hb)
            }
            MavMessage::TIMESYNC(t) => {
                let peer = match (from_autopilot, from_tracker) {
                    (true, _) => Some(Peer::Autopilot),
                    (_, true) => Some(Peer::LoadTracker),
                    _ => None,
                };
                let config = &self.config;
                match self.link.timesync_received(
                    &header,
                    &t,
                    peer,
                    &mut self.tracker,
                    wall,
                    config,
                ) {
                    Timesync::Answer(a) => self.replies.push(MavMessage::TIMESYNC(a)),
                    Timesync::Handled => {}
                    Timesync::NotOurs => self.misaddressed("TIMESYNC"),
                }
            }
            MavMessage::CURRENT_MODE(c) if from_autopilot => {
                self.engagement_event(link::current_mode_event(&c));
            }
            MavMessage::COMMAND_ACK(a) if from_autopilot => {
                match self.link.command_ack(&a, wall, &self.config) {
                    Ok(next) => self.outbox.extend(next),
                    Err(link::NotOurs) => self.misaddressed("COMMAND_ACK"),
                }
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(t)
                if t.target_system == self.config.autopilot_system
                    && t.target_component == self.config.component_id =>
            {
                self.position_target(&t)
            }
            MavMessage::ODOMETRY(o) if from_autopilot && !ardupilot => {
                let sample = self.intake.px4_odometry(&o, &mut self.tracker);
                self.vehicle_sample(sample, wall);
            }
            // ArduPilot sends no ODOMETRY: its EKF's attitude and local position make the sample.
            MavMessage::ATTITUDE_QUATERNION(a) if from_autopilot && ardupilot => {
                self.intake.ardupilot_attitude(&a, &mut self.tracker);
            }
            MavMessage::LOCAL_POSITION_NED(l) if from_autopilot && ardupilot => {
                if let Some(sample) = self.intake.ardupilot_position(&l) {
                    self.vehicle_sample(sample, wall);
                }
            }
            MavMessage::ODOMETRY(o) if from_tracker => {
                let load_before = self.tracker.load_time_s();
                let engaged = self.engagement.engaged();
                match self.intake.load(&o, &mut self.tracker, engaged) {
                    Ok(()) => {
                        self.health.load_samples += 1;
                        self.link.load_came(wall);
                        self.step_on_a_new_load(load_before);
                    }
                    Err(_) => {
                        self.report.rejected_states += 1;
                        self.health.dropped += 1;
                    }
                }
            }
            MavMessage::EXTENDED_SYS_STATE(s) if from_autopilot => {
                self.engagement_event(Event::LandedState {
                    in_air: s.landed_state == MavLandedState::MAV_LANDED_STATE_IN_AIR,
                });
            }
            MavMessage::PARAM_VALUE(p) if from_autopilot => {
                if let Some(event) = params::guid_options(&p) {
                    self.engagement_event(event);
                    params::say_guid_options(&p);
                }
            }
            MavMessage::STATUSTEXT(t) if from_autopilot => {
                tracing::info!(text = crate::wire::text(&t.text), "autopilot says")
            }
            MavMessage::COMMAND_LONG(c)
                if c.target_component == self.config.component_id
                    && c.command == REARM_AUTO_ENGAGE =>
            {
                // The bridge's component of another vehicle's system is another bridge.
                if c.target_system == 0 || c.target_system == self.config.autopilot_system {
                    self.engagement_event(Event::OperatorRearm);
                } else {
                    self.misaddressed("COMMAND_LONG");
                }
            }
            _ if from_autopilot || from_tracker => {}
            _ => {
                self.report.foreign_messages += 1;
                self.health.dropped += 1;
            }
        }
    }

    /// A vehicle state sample, received at wall time `wall`.
    fn vehicle_sample(&mut self, s: VehicleSample, wall: f64) {
        let load_before = self.tracker.load_time_s();
        let taken = self.tracker.vehicle(
            s.t_s,
            s.position_ned_m,
            s.velocity_body_mps,
            s.attitude,
            wall,
        );
        if taken.is_err() {
            self.report.rejected_states += 1;
            self.health.dropped += 1;
            return;
        }
        self.health.vehicle_samples += 1;
        self.link.vehicle_came(wall);
        // A relative load sample that waited for this vehicle sample is a fresh load sample;
        // without one for a while, the loop goes on on the model.
        self.step_on_a_new_load(load_before);
        if self.tracker.load_time_s() == load_before {
            self.coast_on_the_model(s.t_s);
        }
    }

    /// With the control loop run on each load sample: a step, if the load's state is newer than
    /// it was at `load_before`.
    fn step_on_a_new_load(&mut self, load_before: Option<f64>) {
        self.intake.log_alignment(&self.tracker);
        let load = self.tracker.load_time_s();
        if self.config.control_rate_hz.is_none() && load.is_some() && load != load_before {
            let at = load.unwrap_or_default();
            self.control_step(at, at);
        }
    }

    /// With the control loop run on each load sample, while the load's samples are late but not
    /// yet stale: a step at the vehicle sample at `vehicle_s`, on the model ([`Control::coasts`]).
    fn coast_on_the_model(&mut self, vehicle_s: f64) {
        let Some(load_s) = self.tracker.load_time_s() else {
            return;
        };
        if self.control.coasts(vehicle_s, load_s, &self.config) {
            self.control_step(vehicle_s, load_s);
        }
    }

    fn statustext(&mut self, text: &str) {
        self.statustext_at(MavSeverity::MAV_SEVERITY_WARNING, text);
    }

    fn statustext_at(&mut self, severity: MavSeverity, text: &str) {
        self.outbox.push(statustext(severity, text));
    }

    /// Hands `event` to the engagement state machine, and acts on what it answers: the changes
    /// (logged, counted, a disengagement restarts the controller), the mode request, and what the
    /// operator is told. Returns what goes to the autopilot this period.
    fn engagement_event(&mut self, event: Event) -> Send {
        let out = self.engagement.handle(event);
        for change in &out.changes {
            self.engagement_change(*change);
        }
        if let Some(mode) = out.mode_request {
            tracing::info!("requesting OFFBOARD/GUIDED (engage = auto)");
            let params = match mode {
                ModeRequest::Guided => copter::set_mode_params(copter::GUIDED),
                ModeRequest::Offboard => px4::set_mode_params(px4::OFFBOARD),
            };
            self.outbox.push(crate::wire::command_long(
                self.config.autopilot_system,
                self.config.autopilot_component,
                MavCmd::MAV_CMD_DO_SET_MODE,
                params,
            ));
        }
        let now = match event {
            Event::Period { now_s, .. } => Some(now_s),
            _ => self.tracker.now_s(self.wall_s),
        };
        let mut told = out.told;
        if let Some(activity) = out.new_activity {
            let frames_off = self.intake.frames_disagreement();
            told.extend(self.control.hold_detail(activity, frames_off, &self.config));
        }
        for said in told {
            self.tell(now, said);
        }
        out.send
    }

    /// What the engine does on each of the state machine's changes.
    fn engagement_change(&mut self, change: Change) {
        match change {
            Change::AutopilotFound { ardupilot } => {
                tracing::info!(ardupilot, "autopilot found");
                self.request_streams();
            }
            Change::EnteredExternalMode => {
                self.report.engaged_once = true;
                tracing::info!("autopilot engaged the bridge");
            }
            Change::LeftExternalMode => {
                self.report.disengagements += 1;
                self.restart_passive();
                tracing::warn!("autopilot left OFFBOARD/GUIDED: bridge passive");
            }
            Change::StreamStopped(reason) => {
                self.report.stream_stops += 1;
                tracing::error!(
                    "{} for the whole hold: stream stopped, the autopilot's failsafe flies; it stays stopped until MAV_CMD_USER_2 to the bridge or a disarm",
                    reason.text()
                );
            }
            Change::Silent(reason) => tracing::debug!("silent: {}", reason.text()),
            Change::StreamRearmed => {
                tracing::warn!("stream re-armed by the operator: setpoints flow again")
            }
            Change::AutoEngageRearmed => {
                tracing::info!("automatic engagement re-armed by the operator")
            }
            Change::StopEndedByDisarm => {
                tracing::info!("vehicle disarmed: the stopped stream may run again")
            }
            Change::AwaitingGuidOptions => {
                tracing::info!("ArduPilot: no setpoints until GUID_OPTIONS bit 3 is confirmed")
            }
        }
    }

    /// Passive: the controller and the reference start from scratch, so that engagement is
    /// bumpless and holds the load where it is then.
    fn restart_passive(&mut self) {
        self.control.restart();
        self.reference.restart();
    }

    /// One line for the operator: a STATUSTEXT, the log, and events.csv (at autopilot time `now`,
    /// where the autopilot's clock is known).
    fn tell(&mut self, now: Option<f64>, said: Announcement) {
        tracing::info!(severity = ?said.severity, "{}", said.text);
        self.statustext_at(said.severity, &said.text);
        if let (Some(now), Some(_)) = (now, &self.config.log_dir) {
            let row = EventRow::of(self.wall_s, now, said);
            self.logs.push(LogLine::Event(row));
        }
    }

    fn heartbeat(&mut self, hb: &HEARTBEAT_DATA) {
        self.engagement_event(link::heartbeat_event(hb));
        self.outbox.extend(self.params.applied_notice());
    }

    /// When the load stream has gone quiet, the state machine still decides (so that staleness
    /// leads to a hold), but the controller does not step: its estimator and filter integrate only
    /// real samples.
    fn watchdog(&mut self) {
        if self.config.control_rate_hz.is_some() {
            return; // the fixed-rate loop decides on every tick anyway
        }
        let Some(now) = self.tracker.now_s(self.wall_s) else {
            return;
        };
        if !self
            .control
            .last_step_s()
            .is_some_and(|last| now - last > 0.02)
        {
            return;
        }
        let frames_disagree = self.intake.frames_disagreement().is_some();
        let health = control::quiet_health(self.tracker.ages(now), frames_disagree);
        let send = self.engagement_event(Event::Period {
            now_s: now,
            health,
            controller_setpoint: false,
        });
        if let Send::Hold { reason, .. } = send {
            self.report.hold_setpoints += 1;
            let sp = control::hold_setpoint(now, &self.tracker, &self.config);
            self.send_setpoint(now, &sp, &format!("hold: {}", reason.text()));
        }
    }

    /// SET_POSITION_TARGET_LOCAL_NED to the bridge: a new target for the load
    /// ([`Reference::position_target`]), taken or refused and said why.
    fn position_target(&mut self, t: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let load = self.tracker.measurement().map(|m| m.load_position_ned_m);
        let taken = self.reference.position_target(
            t,
            self.engagement.engaged(),
            self.control.last_step_s(),
            load,
            &self.config,
        );
        match taken {
            Ok(()) => self.report.targets_taken += 1,
            Err(why) => {
                self.report.targets_refused += 1;
                tracing::warn!("position target refused: {why}");
                self.statustext(&format!("SL target refused: {why}"));
            }
        }
    }

    /// A step of the fixed-rate control loop (`control_rate_hz`), at wall time `wall_s`: the state is
    /// brought to the autopilot's time now, and the estimator takes the load sample if it is new.
    pub fn control_tick(&mut self, wall_s: f64) {
        self.wall_s = wall_s;
        if self.config.control_rate_hz.is_none() {
            return;
        }
        if let Some(now) = self.tracker.now_s(wall_s) {
            if self.control.last_step_s().is_none_or(|last| now > last) {
                self.control_step(now, now);
            }
        }
    }

    /// One control step at autopilot time `now`, on both bodies as they were at `sample_s`
    /// ([`Control::step`]); the engagement machine judges it and says what is sent.
    fn control_step(&mut self, now: f64, sample_s: f64) {
        let Some(stepped) = self.control.step(
            now,
            sample_s,
            self.engagement.engaged(),
            self.wall_s,
            &mut self.tracker,
            &mut self.reference,
            &self.config,
            &mut self.report,
        ) else {
            return;
        };
        if let Some(frozen) = stepped.frozen_changed {
            self.engagement_event(Event::AdmittanceFrozen(frozen));
            tracing::warn!(
                frozen,
                "force estimate bound: admittance filter {}",
                if frozen { "frozen" } else { "released" }
            );
        }
        let health = stepped.health(self.intake.frames_disagreement().is_some());
        let send = self.engagement_event(Event::Period {
            now_s: now,
            health,
            controller_setpoint: stepped.step.is_some(),
        });
        let Some((setpoint, mode)) = self.control.setpoint_for(
            send,
            stepped.step.as_ref(),
            now,
            &self.tracker,
            &self.config,
            &mut self.report,
        ) else {
            return;
        };
        self.send_setpoint(now, &setpoint, &mode);
        if let (Some((m, for_s)), Some(out), Some(reference)) = (
            &stepped.acted_on,
            &stepped.step,
            &stepped.reference_position,
        ) {
            let tension_n = stepped.tension_n.unwrap_or(0.0);
            self.log_state(*for_s, m, out, reference, tension_n, &mode);
        }
    }

    /// Sends setpoint `sp` for autopilot time `now`, flown as `mode`, unless the last guard
    /// ([`Control::setpoint_message`]) stops it; and its row.
    fn send_setpoint(&mut self, now: f64, sp: &AttitudeSetpoint, mode: &str) {
        let engaged = self.engagement.engaged();
        let sent_s = self.tracker.now_s(self.wall_s);
        let Some((message, thrust)) =
            self.control
                .setpoint_message(now, sp, engaged, sent_s, &self.config)
        else {
            self.report.rejected_steps += 1;
            return;
        };
        self.outbox.push(message);
        self.report.setpoints_sent += 1;
        if self.config.log_dir.is_some() {
            let row = SetpointRow::of(self.wall_s, now, sp, thrust, mode);
            self.logs.push(LogLine::Setpoint(row));
        }
    }

    /// The `state.csv` row of a step, where there is a log.
    fn log_state(
        &mut self,
        now: f64,
        m: &Measurement,
        out: &StepOutput,
        reference: &Vec3,
        tension_n: f64,
        mode: &str,
    ) {
        if self.config.log_dir.is_some() {
            let row = log_rows::state_row(now, m, out, reference, tension_n, mode);
            self.logs.push(LogLine::State(Box::new(row)));
        }
    }
}

#[cfg(test)]
mod tests {
    //! The engine driven by hand-made frames and a hand-made clock: no sockets, no time.
    use super::super::config::ReferenceKind;
    use super::*;

    /// An engine next to a PX4 in OFFBOARD, armed, with the load hanging still under the vehicle.
    struct Rig {
        engine: Engine,
        t_s: f64,
    }

    impl Rig {
        fn new(edit: impl FnOnce(&mut BridgeConfig)) -> Self {
            let mut config = BridgeConfig::built_in(false);
            config.log_dir = Some("unused: the engine only makes rows".into());
            config.tuning_file = None;
            edit(&mut config);
            let controller = CompliantController::new(config.controller).unwrap();
            Rig {
                engine: Engine::new(config, controller),
                t_s: 0.0,
            }
        }

        fn frame(&mut self, component: u8, message: MavMessage) {
            self.frame_from(1, component, message);
        }

        fn frame_from(&mut self, system: u8, component: u8, message: MavMessage) {
            let header = crate::wire::header(system, component, 0);
            let wall = self.t_s;
            self.engine.receive(Frame::unsigned(header, message), wall);
        }

        /// `seconds` of 100 Hz vehicle and load samples, with the PX4 heartbeat at 10 Hz.
        fn fly(&mut self, seconds: f64) {
            self.fly_with_load_velocity(seconds, |_| [0.0; 3]);
        }

        /// As [`Self::fly`], the load's velocity at step `k` given by `velocity(k)` (NED, m/s),
        /// as a noisy sensor would give it around a load at rest.
        fn fly_with_load_velocity(
            &mut self,
            seconds: f64,
            mut velocity: impl FnMut(usize) -> [f32; 3],
        ) {
            let steps = (seconds * 100.0).round() as usize;
            for k in 0..steps {
                self.t_s += 0.01;
                if k % 10 == 0 {
                    self.frame(1, crate::loadgen::px4_offboard_heartbeat());
                }
                let odometry = |z: f32, [vx, vy, vz]: [f32; 3], child| {
                    MavMessage::ODOMETRY(ODOMETRY_DATA {
                        time_usec: (self.t_s * 1e6) as u64,
                        z,
                        vx,
                        vy,
                        vz,
                        q: [1.0, 0.0, 0.0, 0.0],
                        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                        child_frame_id: child,
                        ..Default::default()
                    })
                };
                let (vehicle, load) = (
                    odometry(-4.2, [0.0; 3], MavFrame::MAV_FRAME_BODY_FRD),
                    odometry(-3.0, velocity(k), MavFrame::MAV_FRAME_LOCAL_NED),
                );
                self.frame(1, vehicle);
                self.frame(25, load);
                self.engine.tick(self.t_s);
            }
        }

        /// `seconds` of the vehicle's samples and heartbeat alone: the load tracker is lost.
        fn fly_without_load(&mut self, seconds: f64) {
            let steps = (seconds * 100.0).round() as usize;
            for k in 0..steps {
                self.t_s += 0.01;
                if k % 10 == 0 {
                    self.frame(1, crate::loadgen::px4_offboard_heartbeat());
                }
                let vehicle = MavMessage::ODOMETRY(ODOMETRY_DATA {
                    time_usec: (self.t_s * 1e6) as u64,
                    z: -4.2,
                    q: [1.0, 0.0, 0.0, 0.0],
                    frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
                    ..Default::default()
                });
                self.frame(1, vehicle);
                self.engine.tick(self.t_s);
            }
        }

        /// Setpoints the engine has sent since the last call.
        fn setpoints(&mut self) -> usize {
            self.engine
                .take_outbox()
                .iter()
                .filter(|(_, m)| matches!(m, MavMessage::SET_ATTITUDE_TARGET(_)))
                .count()
        }

        fn target(&mut self, frame: MavFrame, x: f32, y: f32, z: f32) {
            self.frame(
                190,
                MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
                    x,
                    y,
                    z,
                    target_system: 1,
                    target_component: 191,
                    coordinate_frame: frame,
                    type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE,
                    ..Default::default()
                }),
            );
        }

        /// The references logged so far: (t, p_ref).
        fn references(&mut self) -> Vec<(f64, Vec3)> {
            self.engine
                .take_logs()
                .into_iter()
                .filter_map(|line| match line {
                    LogLine::State(r) => Some((r.t, Vec3::new(r.p_ref_x?, r.p_ref_y?, r.p_ref_z?))),
                    LogLine::Setpoint(_) | LogLine::Event(_) | LogLine::Health(_) => None,
                })
                .collect()
        }

        /// The message ids of the SET_MESSAGE_INTERVAL requests sent since the outbox was last
        /// taken (the outbox is emptied).
        fn interval_requests(&mut self) -> Vec<u32> {
            self.engine
                .take_outbox()
                .iter()
                .filter_map(|(_, m)| match m {
                    MavMessage::COMMAND_LONG(c)
                        if c.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL =>
                    {
                        Some(c.param1 as u32)
                    }
                    _ => None,
                })
                .collect()
        }
    }

    #[test]
    fn a_position_target_moves_the_reference_smoothly_within_the_limits() {
        let mut rig = Rig::new(|_| {});
        rig.fly(1.0);
        let start = rig.references();
        let held = start.last().unwrap().1;
        assert!(
            (held - Vec3::new(0.0, 0.0, -3.0)).norm() < 1e-6,
            "holds at engagement"
        );

        rig.target(MavFrame::MAV_FRAME_LOCAL_NED, 2.0, 0.0, -3.5);
        rig.fly(8.0);
        assert_eq!(rig.engine.report().targets_taken, 1);
        let path = rig.references();
        let limits = rig.engine.config().targets;
        for pair in path.windows(2) {
            let speed = (pair[1].1 - pair[0].1).norm() / (pair[1].0 - pair[0].0);
            assert!(speed <= limits.max_speed_mps * 1.01, "speed {speed}");
        }
        let end = path.last().unwrap().1;
        assert!((end - Vec3::new(2.0, 0.0, -3.5)).norm() < 1e-6, "{end:?}");

        // An offset from the current target.
        rig.target(MavFrame::MAV_FRAME_LOCAL_OFFSET_NED, -1.0, 1.0, 0.0);
        rig.fly(6.0);
        let end = rig.references().last().unwrap().1;
        assert!((end - Vec3::new(1.0, 1.0, -3.5)).norm() < 1e-6, "{end:?}");
    }

    #[test]
    fn stream_requests_go_one_at_a_time_and_again_until_answered() {
        let answer = |rig: &mut Rig, result| {
            let to = rig.engine.config().component_id;
            rig.frame(
                1,
                MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                    result,
                    target_system: 1,
                    target_component: to,
                    ..Default::default()
                }),
            );
        };
        let mut rig = Rig::new(|_| {});
        rig.fly(0.1);
        // ODOMETRY first, alone; unanswered, it goes again every 0.25 s.
        assert_eq!(rig.interval_requests(), vec![331]);
        rig.fly(0.5);
        assert_eq!(rig.interval_requests(), vec![331, 331]);
        // Each answer (a refusal too, as PX4's to HEARTBEAT) sends the next at once: HEARTBEAT,
        // CURRENT_MODE, then EXTENDED_SYS_STATE.
        answer(&mut rig, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(rig.interval_requests(), vec![0]);
        answer(&mut rig, MavResult::MAV_RESULT_FAILED);
        assert_eq!(rig.interval_requests(), vec![436]);
        answer(&mut rig, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(rig.interval_requests(), vec![245]);
        answer(&mut rig, MavResult::MAV_RESULT_ACCEPTED);
        // Then nothing until the periodic round, 2 s after the round began.
        rig.fly(1.2);
        assert_eq!(rig.interval_requests(), Vec::<u32>::new());
        rig.fly(0.3);
        assert_eq!(rig.interval_requests(), vec![331]);
    }

    #[test]
    fn px4s_current_mode_hands_back_at_once_and_a_late_heartbeat_cannot_undo_it() {
        let mut rig = Rig::new(|_| {});
        rig.fly(1.0);
        assert!(rig.engine.engaged());
        let current_mode = |custom_mode: u32| {
            MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
                standard_mode: MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
                custom_mode,
                intended_custom_mode: custom_mode,
            })
        };
        // AUTO.LOITER (Hold), between two 1 Hz HEARTBEATs: passive at once.
        rig.frame(1, current_mode(px4::HOLD));
        assert!(!rig.engine.engaged());
        assert_eq!(rig.engine.report().disengagements, 1);
        // A HEARTBEAT sent before the change and delivered after it changes nothing.
        rig.frame(1, crate::loadgen::px4_offboard_heartbeat());
        assert!(!rig.engine.engaged());
        assert_eq!(rig.engine.report().disengagements, 1);
    }

    #[test]
    fn missing_streams_are_reported_once() {
        let mut rig = Rig::new(|_| {});
        rig.fly(0.5);
        let texts = |rig: &mut Rig| -> Vec<String> {
            rig.engine
                .take_outbox()
                .into_iter()
                .filter_map(|(_, m)| match m {
                    MavMessage::STATUSTEXT(t) => Some(crate::wire::text(&t.text)),
                    _ => None,
                })
                .collect()
        };
        assert!(texts(&mut rig).iter().all(|t| !t.contains("ODOMETRY")));
        // Only heartbeats from now on.
        for k in 0..100 {
            rig.t_s += 0.1;
            if k % 5 == 0 {
                rig.frame(1, MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()));
            }
            rig.engine.tick(rig.t_s);
        }
        let said = texts(&mut rig);
        for stream in ["vehicle state", "load ODOMETRY"] {
            let n = said.iter().filter(|t| t.contains(stream)).count();
            assert_eq!(n, 1, "{stream}: {said:?}");
        }
    }

    #[test]
    fn bad_targets_are_refused_and_change_nothing() {
        let mut rig = Rig::new(|_| {});
        rig.fly(1.0);
        rig.target(MavFrame::MAV_FRAME_BODY_FRD, 1.0, 0.0, -3.0);
        rig.target(MavFrame::MAV_FRAME_LOCAL_NED, 50.0, 0.0, -3.0);
        rig.target(MavFrame::MAV_FRAME_LOCAL_NED, f32::NAN, 0.0, -3.0);
        rig.fly(1.0);
        assert_eq!(rig.engine.report().targets_refused, 3);
        assert_eq!(rig.engine.report().targets_taken, 0);
        let end = rig.references().last().unwrap().1;
        assert!((end - Vec3::new(0.0, 0.0, -3.0)).norm() < 1e-6);

        // The scenario's reference takes no targets.
        let mut rig = Rig::new(|c| c.reference = ReferenceKind::Scenario);
        rig.fly(1.0);
        rig.target(MavFrame::MAV_FRAME_LOCAL_NED, 1.0, 0.0, -3.0);
        assert_eq!(rig.engine.report().targets_refused, 1);
    }

    #[test]
    fn a_trajectory_file_is_flown_waypoint_by_waypoint_from_the_engagement_point() {
        let mut rig = Rig::new(|c| {
            c.reference = ReferenceKind::File;
            c.waypoints = vec![
                super::super::config::Waypoint {
                    t: 1.0,
                    x: 1.0,
                    y: 0.0,
                    z: 0.0,
                },
                super::super::config::Waypoint {
                    t: 6.0,
                    x: 1.0,
                    y: -1.0,
                    z: -0.5,
                },
            ];
        });
        rig.fly(5.5);
        let at_first = rig.references().last().unwrap().1;
        assert!(
            (at_first - Vec3::new(1.0, 0.0, -3.0)).norm() < 1e-6,
            "{at_first:?}"
        );
        rig.fly(6.0);
        let at_second = rig.references().last().unwrap().1;
        assert!(
            (at_second - Vec3::new(1.0, -1.0, -3.5)).norm() < 1e-6,
            "{at_second:?}"
        );
    }

    /// A load sensor whose velocity is noisy (0.02 m/s, as the bundled encoder's): through the
    /// cable filter, its noise moves the setpoints less than a third of what it moves them
    /// unfiltered (a sixth, measured).
    #[test]
    fn a_noisy_load_velocity_is_filtered_before_it_reaches_the_setpoints() {
        let thrust_steps_n = |enabled: bool| {
            let mut rig = Rig::new(|c| c.cable_filter.enabled = enabled);
            rig.fly(2.0);
            let _ = rig.engine.take_logs();
            // A repeatable noise: a uniform draw of 0.02 m/s standard deviation on each axis.
            let mut seed = 0x9E37_79B9_7F4A_7C15_u64;
            let mut draw = move || {
                seed ^= seed << 13;
                seed ^= seed >> 7;
                seed ^= seed << 17;
                ((seed >> 11) as f64 / (1u64 << 53) as f64 - 0.5) as f32 * 0.02 * 12f32.sqrt()
            };
            rig.fly_with_load_velocity(2.0, |_| [draw(), draw(), draw()]);
            let thrusts: Vec<f64> = rig
                .engine
                .take_logs()
                .into_iter()
                .filter_map(|line| match line {
                    LogLine::Setpoint(r) => Some(r.thrust_n),
                    LogLine::State(_) | LogLine::Event(_) | LogLine::Health(_) => None,
                })
                .collect();
            let steps: Vec<f64> = thrusts.windows(2).map(|w| w[1] - w[0]).collect();
            assert!(steps.len() > 150, "{} setpoints", thrusts.len());
            (steps.iter().map(|d| d * d).sum::<f64>() / steps.len() as f64).sqrt()
        };
        let (filtered, raw) = (thrust_steps_n(true), thrust_steps_n(false));
        assert!(
            filtered < 0.3 * raw,
            "thrust steps {filtered} N RMS filtered, {raw} N unfiltered"
        );
    }

    /// A gap in the load's samples shorter than `load_stale_s`: the loop goes on at the vehicle's
    /// rate on the model, flying, rather than leaving the autopilot on the last setpoint; past
    /// `load_stale_s`, the hold.
    #[test]
    fn a_gap_in_the_load_s_samples_is_flown_through_on_the_model() {
        let mut rig = Rig::new(|_| {});
        rig.fly(3.0);
        let _ = rig.engine.take_logs();
        let modes = |rig: &mut Rig| -> Vec<String> {
            rig.engine
                .take_logs()
                .into_iter()
                .filter_map(|line| match line {
                    LogLine::Setpoint(r) => Some(r.mode),
                    LogLine::State(_) | LogLine::Event(_) | LogLine::Health(_) => None,
                })
                .collect()
        };
        rig.fly_without_load(0.15);
        let gap = modes(&mut rig);
        // From 25 ms late on, one a vehicle sample: 13 of the 15.
        assert!(gap.len() >= 12, "{gap:?}");
        assert!(gap.iter().all(|m| m == "engaged"), "{gap:?}");
        rig.fly_without_load(0.1);
        let stale = modes(&mut rig);
        assert!(
            stale.iter().any(|m| m == "hold: load state stale"),
            "{stale:?}"
        );
    }

    /// Engaged in OFFBOARD, the load tracker is lost: the bridge holds for `hold_s`, then stops.
    /// When the tracker comes back it stays silent (PX4 would take OFFBOARD back by itself from a
    /// new stream) until the operator re-arms it with MAV_CMD_USER_2.
    #[test]
    fn a_stream_stopped_in_flight_stays_stopped_until_the_operator_rearms_it() {
        let mut rig = Rig::new(|_| {});
        rig.fly(1.0);
        assert!(rig.setpoints() > 50, "engaged: it streams");
        rig.fly_without_load(1.0);
        assert!(rig.setpoints() > 50, "the hold streams");
        rig.fly_without_load(2.0);
        let _ = rig.setpoints();
        rig.fly_without_load(0.5);
        assert_eq!(rig.setpoints(), 0, "after the hold, silent");
        assert_eq!(rig.engine.report().stream_stops, 1);
        rig.fly(2.0);
        assert_eq!(
            rig.setpoints(),
            0,
            "the tracker is back, and the bridge stays silent"
        );
        // A re-arm for the bridge of another vehicle (system 2) is not this one's.
        rig.frame(
            255,
            crate::wire::command_long(2, 191, REARM_AUTO_ENGAGE, [0.0; 7]),
        );
        rig.fly(1.0);
        assert_eq!(rig.setpoints(), 0, "another system's re-arm: still silent");
        assert_eq!(rig.engine.report().wrong_target, 1);
        rig.frame(
            255,
            crate::wire::command_long(1, 191, REARM_AUTO_ENGAGE, [0.0; 7]),
        );
        rig.fly(1.0);
        assert!(
            rig.setpoints() > 50,
            "re-armed by the operator: it streams again"
        );
    }

    /// COMMAND_ACK is the bridge's only addressed to it (or broadcast, as a MAVLink 1 one is): the
    /// autopilot's answer to another component's SET_MESSAGE_INTERVAL does not answer the
    /// bridge's, and is counted.
    #[test]
    fn an_ack_addressed_to_someone_else_is_ignored_and_counted() {
        let ack = |target_system, target_component| {
            MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                result: MavResult::MAV_RESULT_ACCEPTED,
                target_system,
                target_component,
                ..Default::default()
            })
        };
        let mut rig = Rig::new(|_| {});
        rig.fly(0.1);
        assert_eq!(rig.interval_requests(), vec![331]);
        let us = rig.engine.config().component_id;
        // To the ground station, to the autopilot's own component, to the bridge's id on another
        // system: none is the bridge's.
        for (system, component) in [(1, 190), (1, 1), (2, us)] {
            rig.frame(1, ack(system, component));
        }
        assert_eq!(rig.interval_requests(), Vec::<u32>::new());
        assert_eq!(rig.engine.report().wrong_target, 3);
        assert_eq!(rig.engine.report().foreign_messages, 0);
        // MAVLink 1's ACK has no targets: taken; and then one to the bridge.
        rig.frame(1, ack(0, 0));
        assert_eq!(rig.interval_requests(), vec![0]);
        rig.frame(1, ack(1, us));
        assert_eq!(rig.interval_requests(), vec![436]);
        assert_eq!(rig.engine.report().wrong_target, 3);
    }

    /// A TIMESYNC request is answered on the link it came in on, addressed to whoever asked; one
    /// addressed to another component is not the bridge's to answer.
    #[test]
    fn a_timesync_request_is_answered_to_its_requester() {
        let mut rig = Rig::new(|_| {});
        rig.fly(0.5);
        let _ = rig.engine.take_outbox();
        let request = |target_system, target_component| {
            MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: 42,
                target_system,
                target_component,
            })
        };
        rig.frame_from(255, 190, request(0, 0));
        rig.frame(25, request(1, 191));
        let answers: Vec<TIMESYNC_DATA> = rig
            .engine
            .take_replies()
            .into_iter()
            .filter_map(|(_, m)| match m {
                MavMessage::TIMESYNC(t) => Some(t),
                _ => None,
            })
            .collect();
        assert_eq!(answers.len(), 2, "{answers:?}");
        for (a, to) in answers.iter().zip([(255, 190), (1, 25)]) {
            assert_eq!((a.target_system, a.target_component), to);
            assert_eq!(a.ts1, 42);
            assert!(a.tc1 > 0);
        }
        // The ground station asking the autopilot: no answer, counted.
        rig.frame_from(255, 190, request(1, 1));
        assert!(rig.engine.take_replies().is_empty());
        assert_eq!(rig.engine.report().wrong_target, 1);
        assert!(rig
            .engine
            .take_outbox()
            .iter()
            .all(|(_, m)| !matches!(m, MavMessage::TIMESYNC(t) if t.tc1 != 0)));
    }
}
