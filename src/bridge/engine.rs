//! The bridge's logic, apart from its sockets: frames in, state, control core, supervisor,
//! setpoints and log rows out. Wall time comes in as an argument (seconds since the bridge started),
//! so the same engine runs under the service, in tests and under the fuzzer.

use super::announce::{Activity, Announcement};
use super::config::{BridgeConfig, ReferenceKind};
use super::engagement::{Change, Engagement, Event, ModeRequest, Send};
use super::frames::FrameCheck;
use super::state::{Peer, Rejected, StateTracker};
use super::stream_requests::{self, Request, StreamRequests, Trouble};
use super::supervisor::{Health, HoldReason};
use super::tuning;
use crate::record::{Row, RowParts};
use crate::wire::{dialect::*, Frame, MavMessage};
use mavlink::{MavHeader, Message};
use serde::Serialize;
use slungload_core::cable_filter::CableFilter;
use slungload_core::flat::FlatReference;
use slungload_core::model::{CableMap, LoadState};
use slungload_core::prediction::DelayCompensation;
use slungload_core::setpoint::AttitudeSetpoint;
use slungload_core::smooth_move::{MotionLimits, TargetFollower};
use slungload_core::{
    CompliantController, CoreError, LoadInterval, Measurement, Quat, StepOutput, Vec3,
};

/// How late the load's sample may be before the loop goes on without it, on the model, s: two
/// and a half periods of a 100 Hz tracker.
const COAST_AFTER_S: f64 = 0.025;

/// How often the bridge measures the autopilot's (and an own-clock tracker's) clock, wall s.
const TIMESYNC_PERIOD_S: f64 = 0.2;

/// How often the stream requests are asked again once answered (an autopilot that rebooted), wall s.
const STREAM_REQUEST_PERIOD_S: f64 = 2.0;

/// Whether a PX4 `custom_mode` (HEARTBEAT, CURRENT_MODE) is OFFBOARD: main mode 6.
fn px4_offboard(custom_mode: u32) -> bool {
    (custom_mode >> 16) & 0xFF == 6
}

/// MAV_CMD_USER_2 to the bridge re-arms automatic engagement after a pilot took control back.
pub const REARM_AUTO_ENGAGE: MavCmd = MavCmd::MAV_CMD_USER_2;

/// What the bridge did, for its closing log and the tests.
#[derive(Debug, Clone, Default, Serialize, serde::Deserialize)]
pub struct BridgeReport {
    /// SET_ATTITUDE_TARGET sent.
    pub setpoints_sent: u64,
    /// Of which vehicle holds.
    pub hold_setpoints: u64,
    /// Times the stream stopped while engaged (a hold ran out), to stay stopped until re-armed.
    pub stream_stops: u64,
    /// Rows written to setpoints.csv.
    pub setpoint_rows: u64,
    /// Control steps run.
    pub control_steps: u64,
    /// Messages from a source that is neither the autopilot nor the load tracker.
    pub foreign_messages: u64,
    /// State samples refused (NaN, out of order).
    pub rejected_states: u64,
    /// Control steps the core rejected.
    pub rejected_steps: u64,
    /// Times the bridge went passive because the autopilot left OFFBOARD/GUIDED.
    pub disengagements: u64,
    /// Whether the autopilot ever engaged.
    pub engaged_once: bool,
    /// Datagrams the kernel dropped at the bridge's socket because its receive buffer was full (a
    /// flood), while the bridge ran: the socket's buffer is the bridge's only intake queue. Counted
    /// for a `udpin` link on a fixed port (Linux); none where the kernel cannot say.
    pub kernel_drops: Option<u64>,
    /// Unsigned PARAM_SET and commands to the bridge refused because signing is on.
    pub unsigned_refused: u64,
    /// Frames with a good CRC whose payload did not parse.
    pub malformed_frames: u64,
    /// Fixed-rate control ticks that came more than one period late.
    pub missed_deadlines: u64,
    /// Position targets taken.
    pub targets_taken: u64,
    /// Position targets refused (frame, mask, distance, not engaged, NaN).
    pub targets_refused: u64,
    /// Times the force estimate passed its bound and froze the admittance filter.
    pub admittance_freezes: u64,
}

/// One row of `events.csv`: what the bridge told the operator.
#[derive(Debug, Clone, Serialize)]
pub struct EventRow {
    /// Wall time since the bridge started, s.
    pub wall_time_s: f64,
    /// The autopilot's time of the step that made the change, s.
    pub autopilot_time_s: f64,
    /// MAVLink severity, as its name without the prefix (`WARNING`).
    pub severity: &'static str,
    /// The STATUSTEXT sent.
    pub text: String,
}

/// A MAVLink severity's name without the `MAV_SEVERITY_` prefix.
fn severity_name(severity: MavSeverity) -> &'static str {
    match severity {
        MavSeverity::MAV_SEVERITY_EMERGENCY => "EMERGENCY",
        MavSeverity::MAV_SEVERITY_ALERT => "ALERT",
        MavSeverity::MAV_SEVERITY_CRITICAL => "CRITICAL",
        MavSeverity::MAV_SEVERITY_ERROR => "ERROR",
        MavSeverity::MAV_SEVERITY_WARNING => "WARNING",
        MavSeverity::MAV_SEVERITY_NOTICE => "NOTICE",
        MavSeverity::MAV_SEVERITY_INFO => "INFO",
        MavSeverity::MAV_SEVERITY_DEBUG => "DEBUG",
    }
}

/// One row of `setpoints.csv`.
#[derive(Debug, Clone, Serialize)]
pub struct SetpointRow {
    /// Wall time since the bridge started, s.
    pub wall_time_s: f64,
    /// The autopilot's time, s.
    pub autopilot_time_s: f64,
    /// Attitude, body FRD to NED (MAVLink: NED to FRD), scalar first.
    pub q_w: f64,
    pub q_x: f64,
    pub q_y: f64,
    pub q_z: f64,
    /// Thrust as sent, 0..1.
    pub thrust_normalized: f64,
    /// The same thrust in newtons.
    pub thrust_n: f64,
    /// `engaged` (the autopilot flies these), `passive` (streamed, not used), `hold: <reason>`.
    pub mode: String,
}

/// The bridge's counters at one instant, for the live view's `/bridge/health`.
#[derive(Debug, Clone, Serialize)]
pub struct HealthRow {
    /// Wall time since the bridge started, s.
    pub wall_time_s: f64,
    /// The counters since the start.
    #[serde(flatten)]
    pub report: BridgeReport,
    /// The downlink's one-way latency by TIMESYNC, ms (none until measured).
    pub downlink_latency_ms: Option<f64>,
    /// Log lines the live view dropped on a full queue.
    pub log_lines_dropped: u64,
}

/// A row for one of the logs: the CSVs, and the live view and MCAP record.
#[derive(Debug, Clone)]
pub enum LogLine {
    /// A row of `setpoints.csv`.
    Setpoint(SetpointRow),
    /// A row of `events.csv`.
    Event(EventRow),
    /// A row of `state.csv`.
    State(Box<Row>),
    /// The counters (the view only).
    Health(Box<HealthRow>),
}

/// The bridge between one autopilot and one load tracker.
pub struct Engine {
    config: BridgeConfig,
    controller: CompliantController,
    /// Whether the bridge flies: engagement, holds, the stream stop, what the operator is told.
    engagement: Engagement,
    tracker: StateTracker,
    /// Wall time of the call being handled, s since the bridge started.
    wall_s: f64,
    sequence: u8,
    /// Load position and autopilot time at engagement.
    origin: Option<(Vec3, f64)>,
    /// The reference while it is made of targets and waypoints (`hold`, `file`).
    follower: Option<TargetFollower>,
    /// The next waypoint of the trajectory file (its length once a target has ended the file).
    next_waypoint: usize,
    last_step_s: Option<f64>,
    /// Stamp of the last load sample the estimator took.
    last_load_taken_s: Option<f64>,
    last_safe: Option<AttitudeSetpoint>,
    /// ArduPilot's latest ATTITUDE_QUATERNION (it has no ODOMETRY): joined to LOCAL_POSITION_NED.
    attitude: Option<Quat>,
    /// The force bound has frozen the admittance filter.
    frozen: bool,
    /// How many saved tuned values fly instead of the config's, until the operator is told.
    untold_tuned_values: Option<usize>,
    /// Whether the log has said once that the load came in a frame the bridge does not take.
    said_unknown_load_frame: bool,
    /// At the last step: vehicle to load, m, NED (what the cable-length check measured).
    cable_vector_ned_m: Option<Vec3>,
    /// Whether a motion-capture tracker's frame is the EKF's, judged before engagement.
    frames: FrameCheck,
    report: BridgeReport,
    logs: Vec<LogLine>,
    outbox: Vec<MavMessage>,
    /// What goes to the load tracker (its TIMESYNC requests), on its own link where it has one.
    to_tracker: Vec<MavMessage>,
    replies: Vec<MavMessage>,
    next_heartbeat_s: f64,
    next_request_s: f64,
    /// The stream requests, one at a time until each is answered.
    stream_requests: StreamRequests,
    next_timesync_s: f64,
    streams: StreamWatch,
    health: LinkHealth,
    /// The loop's delay, and the state brought forward over it.
    delay: DelayCompensation,
    /// The load's samples, filtered on the model.
    cable_filter: CableFilter,
    /// The latest force estimate, for the prediction, N, NED.
    last_force: Option<Vec3>,
    /// The relative load samples' alignment with the vehicle's attitude last logged, s.
    logged_alignment_s: f64,
}

/// Whether the requested streams come: when each last arrived (wall s), and whether the lack of
/// it has been said.
#[derive(Debug, Default, Clone, Copy)]
struct StreamWatch {
    autopilot_seen_s: Option<f64>,
    vehicle_s: Option<f64>,
    load_s: Option<f64>,
    vehicle_missing_said: bool,
    load_missing_said: bool,
}

/// A change of the relative load samples' alignment with the vehicle's attitude this large (s) is
/// logged.
const ALIGNMENT_LOGGED_S: f64 = 0.001;

/// A requested stream silent for this long (wall s, after the autopilot was found) is reported.
const STREAM_MISSING_S: f64 = 3.0;

/// The hold's vertical damping, (m/s^2) per (m/s) of the vehicle's vertical speed.
const HOLD_DAMPING_PER_S: f64 = 2.0;

/// The hold's thrust, N: the hover thrust of vehicle and load (`total_mass_kg`), plus a damping of
/// the vehicle's vertical speed `down_mps` (NED, `None` when its state is not fresh), bounded to
/// half a g either way. A hold flies attitude and thrust only, and open-loop hover thrust would let
/// a vehicle that was sinking when it began go on sinking: measured on PX4, a load lifted by hand
/// had the engaged controller pull the vehicle down after it, and the plain hover hold that
/// followed lost another 0.6 m before the descent stopped.
fn hold_thrust_n(total_mass_kg: f64, gravity_mps2: f64, down_mps: Option<f64>) -> f64 {
    let bound = 0.5 * gravity_mps2;
    let damping = down_mps.map_or(0.0, |v| (HOLD_DAMPING_PER_S * v).clamp(-bound, bound));
    total_mass_kg * (gravity_mps2 + damping)
}

/// What the health line reports, since the last one.
#[derive(Debug, Default, Clone, Copy)]
pub struct LinkHealth {
    /// Vehicle states taken.
    pub vehicle_samples: u64,
    /// Load states taken.
    pub load_samples: u64,
    /// Frames and samples dropped (foreign, NaN, out of order).
    pub dropped: u64,
}

impl Engine {
    /// An engine for `config`, flying with `controller` (made from `config.controller`, and tuned).
    pub fn new(config: BridgeConfig, controller: CompliantController) -> Self {
        let core = &config.controller;
        let delay =
            DelayCompensation::new(config.prediction, core.system, core.rotor_time_constant_s);
        // Saved values that fly instead of the config's: each in the log now, and their number to
        // the first autopilot heard.
        let tuned = tuning::differences(core, controller.config());
        for v in &tuned {
            tracing::warn!(
                file = %config.tuning_file.as_deref().unwrap_or(std::path::Path::new("-")).display(),
                "tuned value applied: {} = {} (config: {})",
                v.name,
                v.tuned,
                v.configured
            );
        }
        Self {
            delay,
            cable_filter: CableFilter::new(config.cable_filter),
            last_force: None,
            logged_alignment_s: 0.0,
            engagement: Engagement::new(config.engage, config.failsafe),
            controller,
            tracker: StateTracker::new(config.load_clock, config.autopilot_clock),
            wall_s: 0.0,
            sequence: 0,
            origin: None,
            follower: None,
            next_waypoint: 0,
            last_step_s: None,
            last_load_taken_s: None,
            last_safe: None,
            attitude: None,
            said_unknown_load_frame: false,
            cable_vector_ned_m: None,
            frames: FrameCheck::new(
                core.system.cable_length_m,
                config.failsafe.cable_length_tolerance_m,
            ),
            frozen: false,
            untold_tuned_values: Some(tuned.len()).filter(|&n| n > 0),
            report: BridgeReport::default(),
            logs: Vec::new(),
            outbox: Vec::new(),
            to_tracker: Vec::new(),
            replies: Vec::new(),
            next_heartbeat_s: 0.0,
            next_request_s: 0.0,
            stream_requests: StreamRequests::default(),
            next_timesync_s: 0.0,
            streams: StreamWatch::default(),
            health: LinkHealth::default(),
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
    /// requests every 2 s (so an autopilot that rebooted gets them again), and the stale-state watchdog.
    pub fn tick(&mut self, wall_s: f64) {
        self.wall_s = wall_s;
        if wall_s >= self.next_heartbeat_s {
            self.next_heartbeat_s = wall_s + 1.0;
            self.outbox.push(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
                ..Default::default()
            }));
        }
        let (trouble, next) = self.stream_requests.poll(wall_s);
        self.stream_request_step(trouble, next);
        // The periodic round waits for the last to end: an autopilot that never answers still gets
        // every request.
        if self.engagement.autopilot_seen()
            && wall_s >= self.next_request_s
            && self.stream_requests.pending() == 0
        {
            self.request_streams();
        }
        if self.engagement.autopilot_seen() && wall_s >= self.next_timesync_s {
            self.next_timesync_s = wall_s + TIMESYNC_PERIOD_S;
            for (peer, component) in [
                (Peer::Autopilot, self.config.autopilot_component),
                (Peer::LoadTracker, self.config.load_tracker_component),
            ] {
                if let Some(ts1) = self.tracker.timesync_request(peer, wall_s) {
                    let request = self.timesync(ts1, component);
                    match peer {
                        Peer::Autopilot => self.outbox.push(request),
                        Peer::LoadTracker => self.to_tracker.push(request),
                    }
                }
            }
        }
        self.check_streams(wall_s);
        self.watchdog();
    }

    /// Says clearly, once per silence, when the vehicle's or the load's ODOMETRY does not come.
    fn check_streams(&mut self, wall_s: f64) {
        let Some(found) = self.streams.autopilot_seen_s else {
            return;
        };
        let silent = |last: Option<f64>| wall_s - last.unwrap_or(found) > STREAM_MISSING_S;
        let w = self.streams;
        if silent(w.vehicle_s) && !w.vehicle_missing_said {
            self.streams.vehicle_missing_said = true;
            self.statustext("SL: no vehicle state");
            tracing::error!(
                "no vehicle state from the autopilot ({}, {}) for {STREAM_MISSING_S} s, though requested at {} Hz (ODOMETRY; ArduPilot: LOCAL_POSITION_NED and ATTITUDE_QUATERNION): check its MAVLink link (PX4 MAV_x_MODE Onboard, ArduPilot SRx rates, EKF origin)",
                self.config.autopilot_system, self.config.autopilot_component, self.config.vehicle_odometry_hz
            );
        }
        if silent(w.load_s) && !w.load_missing_said {
            self.streams.load_missing_said = true;
            self.statustext("SL: no load ODOMETRY");
            tracing::error!(
                "no load ODOMETRY from component {} for {STREAM_MISSING_S} s: is the load tracker running, on this link or on load_link?",
                self.config.load_tracker_component
            );
        }
    }

    fn header(&mut self) -> MavHeader {
        self.sequence = self.sequence.wrapping_add(1);
        crate::wire::header(
            self.config.autopilot_system,
            self.config.component_id,
            self.sequence,
        )
    }

    fn command(&mut self, command: MavCmd, params: [f32; 7]) {
        self.outbox.push(crate::wire::command_long(
            self.config.autopilot_system,
            self.config.autopilot_component,
            command,
            params,
        ));
    }

    /// A TIMESYNC request (`tc1 = 0`) to a component of the autopilot's system.
    fn timesync(&self, ts1: i64, component: u8) -> MavMessage {
        MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: 0,
            ts1,
            target_system: self.config.autopilot_system,
            target_component: component,
        })
    }

    /// TIMESYNC: a request from anyone is answered with the bridge's clock, as every MAVLink
    /// component with a clock should; a reply to the bridge's own request measures that peer's clock.
    fn timesync_received(&mut self, t: &TIMESYNC_DATA, from_autopilot: bool, from_tracker: bool) {
        let to_us = (t.target_system == 0 || t.target_system == self.config.autopilot_system)
            && (t.target_component == 0 || t.target_component == self.config.component_id);
        if !to_us {
            return;
        }
        if t.tc1 == 0 {
            self.replies.push(MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: (self.wall_s * 1e9) as i64,
                ts1: t.ts1,
                target_system: 0,
                target_component: 0,
            }));
            return;
        }
        let peer = match (from_autopilot, from_tracker) {
            (true, _) => Peer::Autopilot,
            (_, true) => Peer::LoadTracker,
            _ => return,
        };
        if self.tracker.timesync_reply(peer, t.tc1, t.ts1, self.wall_s) {
            let clock = self.tracker.autopilot_clock();
            tracing::info!(
                ?peer,
                autopilot_rate = clock.rate(),
                rtt_us = clock.last_rtt_s().map(|r| (r * 1e6).round()),
                "clock synchronized (TIMESYNC)"
            );
        }
    }

    /// A new round of stream requests ([`StreamRequests`]): the vehicle's state at
    /// `vehicle_odometry_hz`, HEARTBEAT (and PX4's CURRENT_MODE) at `heartbeat_hz` and
    /// EXTENDED_SYS_STATE at 10 Hz.
    fn request_streams(&mut self) {
        self.next_request_s = self.wall_s + STREAM_REQUEST_PERIOD_S;
        let request = |message_id: u32, hz: f64| Request {
            message_id,
            interval_us: (1e6 / hz) as f32,
        };
        // ArduPilot has no ODOMETRY stream: ATTITUDE_QUATERNION (31) and LOCAL_POSITION_NED (32).
        let ardupilot = self.engagement.ardupilot();
        let vehicle: &[u32] = if ardupilot { &[31, 32] } else { &[331] };
        // PX4's HEARTBEAT stays at 1 Hz whatever is asked; its CURRENT_MODE comes at each change.
        let mode: &[u32] = if ardupilot { &[0] } else { &[0, 436] };
        let requests: Vec<Request> = vehicle
            .iter()
            .map(|&id| request(id, self.config.vehicle_odometry_hz))
            .chain(mode.iter().map(|&id| request(id, self.config.heartbeat_hz)))
            .chain([request(245, 10.0)])
            .collect();
        let first = self.stream_requests.start(requests, self.wall_s);
        self.stream_request_step(None, first);
        if ardupilot && self.engagement.guid_options_unconfirmed() {
            self.outbox
                .push(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: self.config.autopilot_system,
                    target_component: self.config.autopilot_component,
                    param_id: "GUID_OPTIONS".into(),
                }));
        }
    }

    /// Says what went wrong with a stream request, and sends the next one.
    fn stream_request_step(&mut self, trouble: Option<Trouble>, next: Option<Request>) {
        let name =
            |id: u32| MavMessage::default_message_from_id(id).map_or("?", |m| m.message_name());
        match trouble {
            Some(Trouble::Refused { message_id, result }) => tracing::warn!(
                ?result,
                "the autopilot refused SET_MESSAGE_INTERVAL for {} ({message_id})",
                name(message_id)
            ),
            Some(Trouble::Unanswered { message_id }) => tracing::warn!(
                tries = stream_requests::TRIES,
                "no answer to SET_MESSAGE_INTERVAL for {} ({message_id}): it may stream at the \
                 autopilot's default rate; asked again every {STREAM_REQUEST_PERIOD_S} s",
                name(message_id)
            ),
            None => {}
        }
        if let Some(r) = next {
            self.command(
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
                [r.message_id as f32, r.interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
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
        if !signed && self.config.signing.is_some() && self.needs_signature(&message) {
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
        if self.tune(&message) {
            return;
        }
        let from_system = header.system_id == u32::from(self.config.autopilot_system);
        let from_autopilot = from_system && header.component_id == self.config.autopilot_component;
        let from_tracker = from_system && header.component_id == self.config.load_tracker_component;
        let wall = wall_s;
        match message {
            MavMessage::HEARTBEAT(hb) if from_autopilot => {
                self.streams.autopilot_seen_s.get_or_insert(wall);
                self.heartbeat(&hb)
            }
            MavMessage::TIMESYNC(t) => self.timesync_received(&t, from_autopilot, from_tracker),
            MavMessage::CURRENT_MODE(c) if from_autopilot => {
                self.engagement_event(Event::CurrentMode {
                    external: px4_offboard(c.custom_mode),
                });
            }
            MavMessage::COMMAND_ACK(a)
                if from_autopilot
                    && a.command == MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL
                    && (a.target_component == 0
                        || a.target_component == self.config.component_id) =>
            {
                let (trouble, next) = self.stream_requests.answered(a.result, wall);
                self.stream_request_step(trouble, next);
            }
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(t)
                if t.target_system == self.config.autopilot_system
                    && t.target_component == self.config.component_id =>
            {
                self.position_target(&t)
            }
            MavMessage::ODOMETRY(o) if from_autopilot && !self.engagement.ardupilot() => {
                let q = Quat::from_quaternion(nalgebra::Quaternion::new(
                    o.q[0].into(),
                    o.q[1].into(),
                    o.q[2].into(),
                    o.q[3].into(),
                ));
                let v = Vec3::new(o.vx.into(), o.vy.into(), o.vz.into());
                let velocity_body = if o.child_frame_id == MavFrame::MAV_FRAME_BODY_FRD {
                    v
                } else {
                    q.inverse() * v
                };
                let p = Vec3::new(o.x.into(), o.y.into(), o.z.into());
                let rates = Vec3::new(o.rollspeed.into(), o.pitchspeed.into(), o.yawspeed.into());
                self.tracker.body_rates(rates);
                self.vehicle_sample(o.time_usec as f64 * 1e-6, p, velocity_body, q, wall);
            }
            // ArduPilot sends no ODOMETRY: its EKF's attitude and local position make the sample.
            MavMessage::ATTITUDE_QUATERNION(a) if from_autopilot && self.engagement.ardupilot() => {
                let rates = Vec3::new(a.rollspeed.into(), a.pitchspeed.into(), a.yawspeed.into());
                self.tracker.body_rates(rates);
                self.attitude = Some(Quat::from_quaternion(nalgebra::Quaternion::new(
                    a.q1.into(),
                    a.q2.into(),
                    a.q3.into(),
                    a.q4.into(),
                )));
            }
            MavMessage::LOCAL_POSITION_NED(l) if from_autopilot && self.engagement.ardupilot() => {
                if let Some(q) = self.attitude {
                    let p = Vec3::new(l.x.into(), l.y.into(), l.z.into());
                    let v = Vec3::new(l.vx.into(), l.vy.into(), l.vz.into());
                    let t = f64::from(l.time_boot_ms) * 1e-3;
                    self.vehicle_sample(t, p, q.inverse() * v, q, wall);
                }
            }
            MavMessage::ODOMETRY(o) if from_tracker => {
                let p = Vec3::new(o.x.into(), o.y.into(), o.z.into());
                let v = Vec3::new(o.vx.into(), o.vy.into(), o.vz.into());
                let stamp_s = o.time_usec as f64 * 1e-6;
                // Absolute in the EKF's local frame (motion capture), or relative to the vehicle in
                // its body frame (a sensor on the vehicle). Any other frame is not understood.
                let load_before = self.tracker.load_time_s();
                let taken = match o.frame_id {
                    MavFrame::MAV_FRAME_LOCAL_NED => {
                        let taken = self.tracker.load(stamp_s, p, v);
                        if let (Ok(()), false, Some(m)) = (
                            &taken,
                            self.engagement.engaged(),
                            self.tracker.measurement(),
                        ) {
                            self.frames.sample(
                                stamp_s,
                                &m.vehicle_position_ned_m,
                                &m.vehicle_velocity_ned_mps,
                                &m.load_position_ned_m,
                                &m.load_velocity_ned_mps,
                            );
                        }
                        taken
                    }
                    MavFrame::MAV_FRAME_BODY_FRD => self.tracker.load_relative(stamp_s, p, v),
                    other => {
                        if !std::mem::replace(&mut self.said_unknown_load_frame, true) {
                            tracing::warn!(
                                frame = ?other,
                                "load ODOMETRY in a frame the bridge does not take: only LOCAL_NED (absolute) or BODY_FRD (relative to the vehicle)"
                            );
                        }
                        Err(Rejected::UnknownFrame)
                    }
                };
                match taken {
                    Ok(()) => {
                        self.health.load_samples += 1;
                        self.streams.load_s = Some(wall);
                        if std::mem::take(&mut self.streams.load_missing_said) {
                            tracing::info!("the load tracker's ODOMETRY is coming");
                        }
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
                if crate::wire::text(&p.param_id) == "GUID_OPTIONS" {
                    let ok = (p.param_value as u32) & 8 != 0;
                    self.engagement_event(Event::GuidOptions {
                        thrust_as_thrust: ok,
                    });
                    if ok {
                        tracing::info!(
                            "ArduPilot GUID_OPTIONS = {}: thrust as thrust",
                            p.param_value
                        );
                    } else {
                        tracing::error!("ArduPilot GUID_OPTIONS = {} lacks bit 3 (8): SET_ATTITUDE_TARGET thrust would be a climb rate. Refusing to fly; set GUID_OPTIONS 8.", p.param_value);
                    }
                }
            }
            MavMessage::STATUSTEXT(t) if from_autopilot => {
                tracing::info!(text = crate::wire::text(&t.text), "autopilot says")
            }
            MavMessage::COMMAND_LONG(c)
                if c.target_component == self.config.component_id
                    && c.command == REARM_AUTO_ENGAGE =>
            {
                self.engagement_event(Event::OperatorRearm);
            }
            _ if from_autopilot || from_tracker => {}
            _ => {
                self.report.foreign_messages += 1;
                self.health.dropped += 1;
            }
        }
    }

    /// A vehicle state sample (position NED, velocity body FRD, attitude) on the autopilot's clock.
    fn vehicle_sample(&mut self, t_s: f64, p: Vec3, velocity_body: Vec3, q: Quat, wall: f64) {
        let load_before = self.tracker.load_time_s();
        if self
            .tracker
            .vehicle(t_s, p, velocity_body, q, wall)
            .is_err()
        {
            self.report.rejected_states += 1;
            self.health.dropped += 1;
        } else {
            self.health.vehicle_samples += 1;
            self.streams.vehicle_s = Some(wall);
            if std::mem::take(&mut self.streams.vehicle_missing_said) {
                tracing::info!("the autopilot's vehicle state is coming");
            }
            // A relative load sample that waited for this vehicle sample is a fresh load sample;
            // without one for a while, the loop goes on on the model.
            self.step_on_a_new_load(load_before);
            if self.tracker.load_time_s() == load_before {
                self.coast_on_the_model(t_s);
            }
        }
    }

    /// With the control loop run on each load sample: a step, if the load's state is newer than
    /// it was at `load_before`.
    fn step_on_a_new_load(&mut self, load_before: Option<f64>) {
        let alignment_s = self.tracker.relative_alignment_s();
        if (alignment_s - self.logged_alignment_s).abs() >= ALIGNMENT_LOGGED_S {
            self.logged_alignment_s = alignment_s;
            tracing::info!(
                alignment_ms = alignment_s * 1e3,
                "relative load samples: the vehicle's attitude shows their instants this much after their stamps"
            );
        }
        let load = self.tracker.load_time_s();
        if self.config.control_rate_hz.is_none() && load.is_some() && load != load_before {
            let at = load.unwrap_or_default();
            self.control_step(at, at);
        }
    }

    /// With the control loop run on each load sample, while the load's samples are late (a
    /// tracker's dropout, lost datagrams) but not yet stale: a step at each vehicle sample at
    /// `vehicle_s`, on the last load sample brought forward by the two-body model over its age.
    /// Silent, the autopilot would hold the last setpoint for the whole gap: a tilt held 150 ms
    /// under a swinging load (0.2-0.5 m of tracking with a cable-angle sensor, measured).
    fn coast_on_the_model(&mut self, vehicle_s: f64) {
        let Some(load_s) = self.tracker.load_time_s() else {
            return;
        };
        let late_s = vehicle_s - load_s;
        if self.config.control_rate_hz.is_none()
            && self.config.prediction.enabled
            && late_s > COAST_AFTER_S
            && late_s <= self.config.failsafe.load_stale_s
            && self.last_step_s.is_some_and(|last| vehicle_s > last)
        {
            self.control_step(vehicle_s, load_s);
        }
    }

    /// With a key set, what changes the bridge must be signed: PARAM_SET, commands and position
    /// targets addressed to it.
    /// Reading parameters stays open, as it is on a signed ArduPilot.
    fn needs_signature(&self, message: &MavMessage) -> bool {
        let ours = |system: u8, component: u8| {
            (system == self.config.autopilot_system || system == 0)
                && component == self.config.component_id
        };
        match message {
            MavMessage::PARAM_SET(p) => ours(p.target_system, p.target_component),
            MavMessage::COMMAND_LONG(c) => ours(c.target_system, c.target_component),
            MavMessage::COMMAND_INT(c) => ours(c.target_system, c.target_component),
            MavMessage::SET_POSITION_TARGET_LOCAL_NED(t) => {
                ours(t.target_system, t.target_component)
            }
            _ => false,
        }
    }

    /// The parameter protocol on the bridge's own component. Returns whether the message was one.
    fn tune(&mut self, message: &MavMessage) -> bool {
        let ours = |system: u8, component: u8| {
            system == self.config.autopilot_system && component == self.config.component_id
        };
        match message {
            MavMessage::PARAM_REQUEST_LIST(r) if ours(r.target_system, r.target_component) => {
                for i in 0..tuning::PARAMS.len() {
                    self.param_value(i);
                }
            }
            MavMessage::PARAM_REQUEST_READ(r) if ours(r.target_system, r.target_component) => {
                let name = crate::wire::text(&r.param_id);
                let index = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                } else {
                    tuning::index_of(&name)
                };
                if let Some(i) = index.filter(|&i| i < tuning::PARAMS.len()) {
                    self.param_value(i);
                }
            }
            MavMessage::PARAM_SET(p) if ours(p.target_system, p.target_component) => {
                let name = crate::wire::text(&p.param_id);
                let Some(i) = tuning::index_of(&name) else {
                    tracing::warn!("PARAM_SET of unknown parameter {name}");
                    return true;
                };
                let candidate = tuning::with(self.controller.config(), i, f64::from(p.param_value));
                match self.controller.retune(candidate) {
                    Ok(()) => {
                        tracing::info!("{name} = {} (tuned)", p.param_value);
                        self.save_tuning();
                    }
                    Err(e) => {
                        tracing::warn!(
                            "{name} = {} refused: {e}; keeping the old value",
                            p.param_value
                        );
                        self.statustext(&format!("{name} refused: out of range"));
                    }
                }
                // Either way, answer with the value in force.
                self.param_value(i);
            }
            _ => return false,
        }
        true
    }

    fn param_value(&mut self, index: usize) {
        let (name, get, _) = tuning::PARAMS[index];
        self.outbox.push(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: get(self.controller.config()) as f32,
            param_count: tuning::PARAMS.len() as u16,
            param_index: index as u16,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }));
    }

    fn save_tuning(&self) {
        let Some(path) = &self.config.tuning_file else {
            return;
        };
        if let Some(dir) = path.parent() {
            let _ = std::fs::create_dir_all(dir);
        }
        if let Err(e) = std::fs::write(path, tuning::to_toml(self.controller.config())) {
            tracing::warn!(file = %path.display(), "could not write the tuning file: {e}");
        }
    }

    fn statustext(&mut self, text: &str) {
        self.statustext_at(MavSeverity::MAV_SEVERITY_WARNING, text);
    }

    fn statustext_at(&mut self, severity: MavSeverity, text: &str) {
        let text: String = text.chars().take(50).collect();
        self.outbox.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: text.as_str().into(),
            ..Default::default()
        }));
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
            // ArduPilot's GUIDED is mode 4; PX4's OFFBOARD is main mode 6.
            let number = match mode {
                ModeRequest::Guided => 4.0,
                ModeRequest::Offboard => 6.0,
            };
            self.command(
                MavCmd::MAV_CMD_DO_SET_MODE,
                [1.0, number, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
        }
        let now = match event {
            Event::Period { now_s, .. } => Some(now_s),
            _ => self.tracker.now_s(self.wall_s),
        };
        let mut told = out.told;
        if let Some(activity) = out.new_activity {
            told.extend(self.measured_detail(activity));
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
        self.controller.reset();
        self.origin = None;
        self.follower = None;
        self.next_waypoint = 0;
    }

    /// The measured figures that name why a hold began, said with it: a tracker whose frame is not
    /// the EKF's (an origin moved, a yaw between them) puts the load off where it hangs.
    fn measured_detail(&self, activity: Activity) -> Option<Announcement> {
        match activity {
            Activity::Holding(HoldReason::ImplausibleCable) => {
                let cable = self.cable_vector_ned_m?;
                let length = self.config.controller.system.cable_length_m;
                let off = cable - Vec3::new(0.0, 0.0, length);
                tracing::error!(
                    distance_m = cable.norm(),
                    cable_length_m = length,
                    "the load is {:.2} m N, {:.2} m E, {:.2} m D of where it would hang: the load tracker's frame and the EKF's may disagree",
                    off.x,
                    off.y,
                    off.z
                );
                Some(Announcement {
                    severity: MavSeverity::MAV_SEVERITY_WARNING,
                    text: format!("SL: load {:.2} m away, cable {length:.2} m", cable.norm()),
                })
            }
            Activity::Holding(HoldReason::FramesDisagree)
            | Activity::Refusing(HoldReason::FramesDisagree) => {
                let off = self.frames.disagreement()?;
                tracing::error!(
                    "the load hangs still {:.2} m N, {:.2} m E, {:.2} m D of straight below the vehicle: the load tracker's frame is offset from the EKF's by that much (a shifted origin, or a yaw about an origin away from the vehicle); the bridge will not fly",
                    off.x,
                    off.y,
                    off.z
                );
                Some(Announcement {
                    severity: MavSeverity::MAV_SEVERITY_ERROR,
                    text: format!(
                        "SL: load frame off N{:.2} E{:.2} D{:.2} m",
                        off.x, off.y, off.z
                    ),
                })
            }
            _ => None,
        }
    }

    /// One line for the operator: a STATUSTEXT, the log, and events.csv (at autopilot time `now`,
    /// where the autopilot's clock is known).
    fn tell(&mut self, now: Option<f64>, said: Announcement) {
        tracing::info!(severity = ?said.severity, "{}", said.text);
        self.statustext_at(said.severity, &said.text);
        if let (Some(now), Some(_)) = (now, &self.config.log_dir) {
            self.logs.push(LogLine::Event(EventRow {
                wall_time_s: self.wall_s,
                autopilot_time_s: now,
                severity: severity_name(said.severity),
                text: said.text,
            }));
        }
    }

    fn heartbeat(&mut self, hb: &HEARTBEAT_DATA) {
        let ardupilot = hb.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA;
        let external = if ardupilot {
            hb.custom_mode == 4
        } else {
            px4_offboard(hb.custom_mode)
        };
        self.engagement_event(Event::Heartbeat {
            ardupilot,
            armed: hb
                .base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
            external,
        });
        if let Some(count) = self.untold_tuned_values.take() {
            // Once, to the first autopilot heard (it forwards to the ground station): values saved
            // in an earlier flight fly instead of the config's.
            self.statustext_at(
                MavSeverity::MAV_SEVERITY_NOTICE,
                &tuning::applied_text(count),
            );
        }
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
        if !self.last_step_s.is_some_and(|last| now - last > 0.02) {
            return;
        }
        let ages = self.tracker.ages(now);
        let health = Health {
            vehicle_age_s: ages.vehicle_s,
            load_age_s: ages.load_s,
            tension_n: None,
            step_ok: true,
            cable_plausible: true,
            cable_angle_rad: None,
            frames_disagree: self.frames.disagreement().is_some(),
        };
        let send = self.engagement_event(Event::Period {
            now_s: now,
            health,
            controller_setpoint: false,
        });
        if let Send::Hold { reason, .. } = send {
            self.report.hold_setpoints += 1;
            let sp = self.hold_setpoint(now);
            self.send_setpoint(now, &sp, &format!("hold: {}", reason.text()));
        }
    }

    /// The load's reference at `now`; the first call after engagement fixes its origin there.
    fn reference(&mut self, now: f64, load_position: Vec3) -> FlatReference {
        let yaw = self.tracker.yaw_rad();
        let (origin, t0) = *self.origin.get_or_insert((load_position, now));
        let limits = MotionLimits {
            max_speed_mps: self.config.targets.max_speed_mps,
            max_acceleration_mps2: self.config.targets.max_acceleration_mps2,
        };
        if let (ReferenceKind::Scenario, Some(r)) =
            (self.config.reference, self.config.scenario_reference)
        {
            let mut sample = r.sample(now - t0);
            sample.position_ned_m += origin - Vec3::from(r.center_ned_m);
            return sample;
        }
        let follower = self
            .follower
            .get_or_insert_with(|| TargetFollower::at_rest(origin, yaw, limits));
        // Each waypoint sets off at its own time, whatever the control loop's phase.
        while let Some(w) = self.config.waypoints.get(self.next_waypoint) {
            if t0 + w.t > now {
                break;
            }
            let target = origin + Vec3::new(w.x, w.y, w.z);
            if follower.go_to(t0 + w.t, target).is_err() {
                tracing::warn!(
                    waypoint = self.next_waypoint,
                    "waypoint refused: too many moves"
                );
            }
            self.next_waypoint += 1;
        }
        follower.sample(now)
    }

    /// SET_POSITION_TARGET_LOCAL_NED to the bridge: a new target for the load, in the local NED frame
    /// (`MAV_FRAME_LOCAL_NED`) or as an offset from the current target (`MAV_FRAME_LOCAL_OFFSET_NED`).
    /// Only the position is used: the smooth move makes velocity, acceleration and their derivatives.
    fn position_target(&mut self, t: &SET_POSITION_TARGET_LOCAL_NED_DATA) {
        let refuse = |engine: &mut Self, why: &str| {
            engine.report.targets_refused += 1;
            tracing::warn!("position target refused: {why}");
            engine.statustext(&format!("SL target refused: {why}"));
        };
        let ignored = PositionTargetTypemask::POSITION_TARGET_TYPEMASK_X_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Y_IGNORE
            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_Z_IGNORE;
        if t.type_mask.intersects(ignored) {
            return refuse(self, "position must be set");
        }
        let position = Vec3::new(t.x.into(), t.y.into(), t.z.into());
        if !position.iter().all(|x| x.is_finite()) {
            return refuse(self, "not finite");
        }
        if self.config.reference == ReferenceKind::Scenario {
            return refuse(self, "reference is the scenario");
        }
        if !self.engagement.engaged() {
            return refuse(self, "not engaged");
        }
        let (Some(follower), Some(now)) = (self.follower.as_mut(), self.last_step_s) else {
            return refuse(self, "not engaged");
        };
        let target = match t.coordinate_frame {
            MavFrame::MAV_FRAME_LOCAL_NED => position,
            MavFrame::MAV_FRAME_LOCAL_OFFSET_NED => follower.target_ned_m() + position,
            _ => return refuse(self, "frame must be LOCAL_NED or LOCAL_OFFSET_NED"),
        };
        let load = self.tracker.measurement().map(|m| m.load_position_ned_m);
        if load.is_none_or(|p| (target - p).norm() > self.config.targets.max_distance_m) {
            return refuse(self, "too far from the load");
        }
        match follower.go_to(now, target) {
            Ok(arrival_s) => {
                // A target ends the trajectory file's waypoints.
                self.next_waypoint = self.config.waypoints.len();
                self.report.targets_taken += 1;
                tracing::info!(
                    target = ?target.as_slice(),
                    arrive_in_s = arrival_s - now,
                    "new load target"
                );
            }
            Err(_) => refuse(self, "too many moves under way"),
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
            if self.last_step_s.is_none_or(|last| now > last) {
                self.control_step(now, now);
            }
        }
    }

    /// One control step at autopilot time `now`, on both bodies as they were at `sample_s`: on a
    /// fresh load sample, at its stamp (event-driven, so dt is the tracker's period, not the
    /// link's jitter); at the fixed rate's tick, at the tick; coasting, at the last load sample.
    fn control_step(&mut self, now: f64, sample_s: f64) {
        let Some(load_s) = self.tracker.load_time_s() else {
            return;
        };
        let dt = self
            .last_step_s
            .map_or(0.01, |last| (now - last).clamp(1e-4, 0.1));
        self.last_step_s = Some(now);
        // The estimator integrates each load sample once, over the whole time since the one
        // before: a tracker's dropout (150 ms, more with a lost sample beside it) counted short
        // would put the momentum of the whole gap into part of it (2 N of estimate off, measured).
        // Its step is a filter's exact response, stable over any interval; beyond a second the
        // load has long been stale and the vehicle held.
        let fresh_load = match self.last_load_taken_s {
            Some(last) if load_s <= last => None,
            Some(last) if load_s - last > 1.0 => Some(LoadInterval::of(1.0)),
            Some(last) => Some(LoadInterval {
                dt_s: (load_s - last).max(1e-4),
                // Across a gap the vehicle swings on its last setpoint: the thrust is integrated
                // along the attitudes it reported in between, not taken at the two ends.
                commanded_thrust_impulse_ned_ns: self
                    .tracker
                    .thrust_impulse(last, load_s, |t_s| self.delay.commanded_thrust_at_n(t_s)),
            }),
            None => Some(LoadInterval::of(dt)),
        };
        self.last_load_taken_s = Some(load_s);
        if fresh_load.is_some() {
            self.filter_load(load_s);
        }
        self.report.control_steps += 1;
        let ages = self.tracker.ages(now);
        if !self.engagement.engaged() {
            // Passive: start from scratch every step.
            self.restart_passive();
        }
        let measurement = self.tracker.measurement_at(sample_s);
        let params = self.config.controller.system;
        let mut step = None;
        let mut cable_plausible = true;
        let mut cable_angle_rad = None;
        let mut tension = None;
        let mut reference_position = None;
        let mut acted_on = None;
        if let Some(m) = &measurement {
            let cable = m.load_position_ned_m - m.vehicle_position_ned_m;
            self.cable_vector_ned_m = Some(cable);
            let distance = cable.norm();
            cable_plausible = self.a_cable_length_away(distance);
            // q, vehicle to load, NED: straight down is +z.
            let q = (m.load_position_ned_m - m.vehicle_position_ned_m) / distance.max(1e-6);
            cable_angle_rad = Some(q.z.clamp(-1.0, 1.0).acos());
            let (result, ahead, for_s, reference) =
                self.step_ahead(m, sample_s, now - sample_s, dt, fresh_load);
            reference_position = Some(reference);
            acted_on = Some((ahead, for_s));
            match result {
                Ok(out) => {
                    self.last_force = out.force_estimate_ned_n;
                    let body_z = ahead.vehicle_attitude * Vec3::z();
                    let force = out.force_estimate_ned_n;
                    tension = Some(
                        CableMap::new(&params, &out.load, force.as_ref())
                            .tension_n(&(body_z * out.thrust_believed_n)),
                    );
                    let too_big =
                        force.is_some_and(|f| f.norm() > self.config.failsafe.max_force_estimate_n);
                    if too_big != self.frozen {
                        self.frozen = too_big;
                        self.report.admittance_freezes += u64::from(too_big);
                        self.controller.set_admittance_frozen(too_big);
                        self.engagement_event(Event::AdmittanceFrozen(too_big));
                        tracing::warn!(
                            frozen = too_big,
                            "force estimate bound: admittance filter {}",
                            if too_big { "frozen" } else { "released" }
                        );
                    }
                    step = Some(out);
                }
                Err(e) => {
                    self.report.rejected_steps += 1;
                    tracing::warn!("control step rejected: {e}");
                }
            }
        }
        let health = Health {
            vehicle_age_s: ages.vehicle_s,
            load_age_s: ages.load_s,
            tension_n: tension,
            step_ok: step.is_some(),
            cable_plausible,
            cable_angle_rad,
            frames_disagree: self.frames.disagreement().is_some(),
        };
        let send = self.engagement_event(Event::Period {
            now_s: now,
            health,
            controller_setpoint: step.is_some(),
        });
        let (setpoint, mode) = match (send, &step) {
            (Send::Nothing, _) => return,
            (Send::Setpoint { engaged }, Some(out)) => {
                self.last_safe = Some(out.setpoint);
                let mode = if engaged { "engaged" } else { "passive" };
                (out.setpoint, mode.to_string())
            }
            (Send::Setpoint { .. }, None) => return,
            (Send::Hold { reason, last_safe }, _) => {
                self.report.hold_setpoints += 1;
                let sp = match (last_safe, self.last_safe) {
                    (true, Some(sp)) => sp,
                    _ => self.hold_setpoint(now),
                };
                (sp, format!("hold: {}", reason.text()))
            }
        };
        self.send_setpoint(now, &setpoint, &mode);
        if let (Some((m, for_s)), Some(out), Some(reference)) =
            (&acted_on, &step, &reference_position)
        {
            self.log_state(*for_s, m, out, reference, tension.unwrap_or(0.0), &mode);
        }
    }

    /// Whether a load `distance_m` from the vehicle hangs on the cable as configured, within
    /// `failsafe.cable_length_tolerance_m`.
    fn a_cable_length_away(&self, distance_m: f64) -> bool {
        (distance_m - self.config.controller.system.cable_length_m).abs()
            <= self.config.failsafe.cable_length_tolerance_m
    }

    /// The load's new sample, taken at `load_s`, with its cable filtered on the model
    /// ([`CableFilter`]): the commands the vehicle flew since the sample before, and the latest
    /// force estimate. Every later use of the sample takes it as filtered.
    fn filter_load(&mut self, load_s: f64) {
        let Some(measured) = self.tracker.measurement_at(load_s) else {
            return;
        };
        // The model is of a taut cable. A load that is not a cable length away (on the ground
        // beside a landed vehicle, in a hand) is taken as it comes, and the filter starts again
        // once it is: a prior that flies a vehicle on the ground had a load 8 mm from it filtered
        // to under 1 mm, where the cable has no direction.
        let cable_m = (measured.load_position_ned_m - measured.vehicle_position_ned_m).norm();
        if !self.a_cable_length_away(cable_m) {
            self.cable_filter.reset();
            return;
        }
        // The commands are kept by when they were sent, on the bridge's clock; the vehicle flies
        // each of them the actuation delay later (the link both ways), so the prior, which must
        // fly what the vehicle flew, looks them up that much earlier.
        let lead_s = self.delay.config().actuation_delay_s;
        let (delay, force) = (&self.delay, self.last_force);
        let filtered = self
            .cable_filter
            .update(load_s, &measured, |state, from_s, dt_s| {
                delay.predict(state, from_s - lead_s, dt_s, force.as_ref())
            });
        self.tracker.refine_load(
            load_s,
            filtered.load_position_ned_m,
            filtered.load_velocity_ned_mps,
        );
    }

    /// The core's step on measurement `m`, sampled at `sample_s`, brought forward over the loop's
    /// delay: the state's age on the autopilot's clock (now, from the tracker) plus the actuation
    /// delay. The reference is for the instant the setpoint will act. Returns the step, the state it
    /// acted on, that instant, and the reference position there. With prediction off (or nothing to
    /// predict over), the plain step on the sample.
    fn step_ahead(
        &mut self,
        m: &Measurement,
        sample_s: f64,
        coast_s: f64,
        dt: f64,
        fresh_load: Option<LoadInterval>,
    ) -> (Result<StepOutput, CoreError>, Measurement, f64, Vec3) {
        if !self.engagement.engaged() {
            // Passive: the autopilot flies its own mode, so no command sent is in the pipeline.
            self.delay.reset();
            self.last_force = None;
        }
        let age_s = self
            .tracker
            .now_s(self.wall_s)
            .map_or(0.0, |now| now - sample_s);
        // Coasting, the sample's age beyond the link's is not the link's delay: it is predicted
        // over, but kept out of the delay's estimate (and the gain schedule on it).
        let horizon_s = match self.delay.horizon_s(age_s - coast_s) {
            h if h > 0.0 => h + coast_s,
            h => h,
        };
        if horizon_s <= 0.0 {
            let reference = self.reference(sample_s, m.load_position_ned_m);
            let result = self.controller.step_at_rate(m, &reference, dt, fresh_load);
            return (result, *m, sample_s, reference.position_ned_m);
        }
        let ahead = self
            .delay
            .predict(m, sample_s, horizon_s, self.last_force.as_ref());
        let for_s = sample_s + horizon_s;
        let reference = self.reference(for_s, ahead.load_position_ned_m);
        let scheduled = self.delay.gains(&self.controller.config().gains);
        let result = self.controller.schedule_gains(scheduled).and_then(|()| {
            let thrust_n = self.delay.sampled_thrust_n(sample_s);
            self.controller
                .step_ahead(m, thrust_n, &ahead, &reference, dt, fresh_load)
        });
        (result, ahead, for_s, reference.position_ned_m)
    }

    /// Level at the current heading, hover thrust for vehicle and load, damped by the vehicle's
    /// vertical speed while its state is fresh at `now` (autopilot time, s).
    fn hold_setpoint(&self, now: f64) -> AttitudeSetpoint {
        let p = self.config.controller.system;
        let fresh = self
            .tracker
            .ages(now)
            .vehicle_s
            .is_some_and(|age| age <= self.config.failsafe.vehicle_stale_s);
        let down_mps = self
            .tracker
            .vehicle_velocity_ned_mps()
            .filter(|_| fresh)
            .map(|v| v.z);
        let thrust = hold_thrust_n(p.total_mass_kg(), p.gravity_mps2, down_mps);
        AttitudeSetpoint::level(self.tracker.yaw_rad(), thrust)
    }

    fn send_setpoint(&mut self, now: f64, sp: &AttitudeSetpoint, mode: &str) {
        let q = sp.attitude.quaternion();
        let thrust = self.config.thrust_curve.normalized(sp.thrust_n);
        // The last guard: nothing non-finite, non-unit or out of range ever leaves.
        let values = [q.w, q.i, q.j, q.k, thrust];
        if !values.iter().all(|x| x.is_finite())
            || (q.norm() - 1.0).abs() > 1e-6
            || !(0.0..=1.0).contains(&thrust)
        {
            self.report.rejected_steps += 1;
            return;
        }
        let message = MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: (now * 1e3) as u32,
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            thrust: thrust as f32,
            target_system: self.config.autopilot_system,
            target_component: self.config.autopilot_component,
            type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
            ..Default::default()
        });
        self.outbox.push(message);
        self.report.setpoints_sent += 1;
        if self.engagement.engaged() {
            if let Some(sent_s) = self.tracker.now_s(self.wall_s) {
                self.delay.commanded(sent_s, &sp.thrust_vector_ned_n);
            }
        }
        if self.config.log_dir.is_some() {
            self.logs.push(LogLine::Setpoint(SetpointRow {
                wall_time_s: self.wall_s,
                autopilot_time_s: now,
                q_w: q.w,
                q_x: q.i,
                q_y: q.j,
                q_z: q.k,
                thrust_normalized: thrust,
                thrust_n: sp.thrust_n,
                mode: mode.to_string(),
            }));
        }
    }

    fn log_state(
        &mut self,
        now: f64,
        m: &slungload_core::Measurement,
        out: &slungload_core::StepOutput,
        reference: &Vec3,
        tension_n: f64,
        mode: &str,
    ) {
        if self.config.log_dir.is_none() {
            return;
        }
        let load: &LoadState = &out.load;
        let mut row = Row::from(RowParts {
            t: now,
            load_position: &m.load_position_ned_m,
            load_velocity: &m.load_velocity_ned_mps,
            vehicle_position: &m.vehicle_position_ned_m,
            vehicle_velocity: &m.vehicle_velocity_ned_mps,
            cable_dir: &load.cable_dir_ned,
            cable_rate: &load.cable_rate_ned_radps,
            attitude: &m.vehicle_attitude,
            reference: Some(reference),
            desired: Some(&out.desired.position_ned_m),
            force_true: None,
            force_estimate: out.force_estimate_ned_n.as_ref(),
            thrust_n: out.thrust_believed_n,
            setpoint_attitude: &out.setpoint.attitude,
            setpoint_thrust_n: out.setpoint.thrust_n,
            tension_n,
            mode,
            cable_dir_desired: Some(&out.cable_dir_desired_ned),
            saturated: out.setpoint.saturated,
        });
        row.set_load_identification(out.load_identification.as_ref());
        self.logs.push(LogLine::State(Box::new(row)));
    }
}

#[cfg(test)]
mod tests {
    //! The engine driven by hand-made frames and a hand-made clock: no sockets, no time.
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
            let header = crate::wire::header(1, component, 0);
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
    }

    #[test]
    fn the_hold_damps_a_vertical_speed_and_is_plain_hover_without_a_fresh_state() {
        let hover = hold_thrust_n(3.0, 9.81, None);
        assert!((hover - 3.0 * 9.81).abs() < 1e-12);
        assert!((hold_thrust_n(3.0, 9.81, Some(0.0)) - hover).abs() < 1e-12);
        // Sinking at 1 m/s: 2 m/s^2 more; climbing: less; never beyond half a g.
        assert!((hold_thrust_n(3.0, 9.81, Some(1.0)) - 3.0 * 11.81).abs() < 1e-9);
        assert!((hold_thrust_n(3.0, 9.81, Some(-1.0)) - 3.0 * 7.81).abs() < 1e-9);
        assert!((hold_thrust_n(3.0, 9.81, Some(10.0)) - 3.0 * 1.5 * 9.81).abs() < 1e-9);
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
        let requested = |rig: &mut Rig| -> Vec<u32> {
            rig.engine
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
        };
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
        assert_eq!(requested(&mut rig), vec![331]);
        rig.fly(0.5);
        assert_eq!(requested(&mut rig), vec![331, 331]);
        // Each answer (a refusal too, as PX4's to HEARTBEAT) sends the next at once: HEARTBEAT,
        // CURRENT_MODE, then EXTENDED_SYS_STATE.
        answer(&mut rig, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(requested(&mut rig), vec![0]);
        answer(&mut rig, MavResult::MAV_RESULT_FAILED);
        assert_eq!(requested(&mut rig), vec![436]);
        answer(&mut rig, MavResult::MAV_RESULT_ACCEPTED);
        assert_eq!(requested(&mut rig), vec![245]);
        answer(&mut rig, MavResult::MAV_RESULT_ACCEPTED);
        // Then nothing until the periodic round, 2 s after the round began.
        rig.fly(1.2);
        assert_eq!(requested(&mut rig), Vec::<u32>::new());
        rig.fly(0.3);
        assert_eq!(requested(&mut rig), vec![331]);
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
        // AUTO.LOITER (main 4, sub 3), between two 1 Hz HEARTBEATs: passive at once.
        rig.frame(1, current_mode(3 << 24 | 4 << 16));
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
}
