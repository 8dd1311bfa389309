//! The bridge's logic, apart from its sockets: frames in, state, control core, supervisor,
//! setpoints and log rows out. Wall time comes in as an argument (seconds since the bridge started),
//! so the same engine runs under the service, in tests and under the fuzzer.

use super::config::{BridgeConfig, Engage, ReferenceKind};
use super::state::StateTracker;
use super::supervisor::{Decision, Health, HoldReason, Supervisor};
use super::tuning;
use crate::record::{Row, RowParts};
use crate::scenario::Scenario;
use crate::wire::{dialect::*, MavMessage};
use mavlink::MavHeader;
use serde::Serialize;
use slungload_core::flat::FlatReference;
use slungload_core::model::{CableMap, LoadState};
use slungload_core::prediction::DelayCompensation;
use slungload_core::setpoint::AttitudeSetpoint;
use slungload_core::{CompliantController, CoreError, Measurement, Quat, StepOutput, Vec3};

/// MAV_CMD_USER_2 to the bridge re-arms automatic engagement after a pilot took control back.
pub const REARM_AUTO_ENGAGE: MavCmd = MavCmd::MAV_CMD_USER_2;

/// What the bridge did, for its closing log and the tests.
#[derive(Debug, Clone, Default, Serialize)]
pub struct BridgeReport {
    /// SET_ATTITUDE_TARGET sent.
    pub setpoints_sent: u64,
    /// Of which vehicle holds.
    pub hold_setpoints: u64,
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
    /// Frames dropped because the intake queue was full (a flood).
    pub queue_overflow: u64,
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

/// A row for one of the two CSV logs.
#[derive(Debug, Clone)]
pub enum LogLine {
    /// A row of `setpoints.csv`.
    Setpoint(SetpointRow),
    /// A row of `state.csv`.
    State(Box<Row>),
}

/// What the autopilot says about itself.
#[derive(Debug, Clone, Copy, Default)]
struct Autopilot {
    ardupilot: bool,
    seen: bool,
    armed: bool,
    external: bool,
    in_air: bool,
    /// ArduPilot's GUID_OPTIONS has bit 3 (thrust as thrust).
    guid_thrust_ok: Option<bool>,
}

/// The bridge between one autopilot and one load tracker.
pub struct Engine {
    config: BridgeConfig,
    scenario: Scenario,
    controller: CompliantController,
    supervisor: Supervisor,
    tracker: StateTracker,
    autopilot: Autopilot,
    /// Wall time of the call being handled, s since the bridge started.
    wall_s: f64,
    sequence: u8,
    /// Load position and autopilot time at engagement.
    origin: Option<(Vec3, f64)>,
    last_step_s: Option<f64>,
    last_safe: Option<AttitudeSetpoint>,
    auto_engage_spent: bool,
    frozen: bool,
    report: BridgeReport,
    logs: Vec<LogLine>,
    outbox: Vec<MavMessage>,
    next_heartbeat_s: f64,
    next_request_s: f64,
    refused_logged: bool,
    health: LinkHealth,
    /// The loop's delay, and the state brought forward over it.
    delay: DelayCompensation,
    /// The latest force estimate, for the prediction, N, NED.
    last_force: Option<Vec3>,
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
    /// An engine for `config`, flying `scenario` with `controller` (already tuned).
    pub fn new(config: BridgeConfig, scenario: Scenario, controller: CompliantController) -> Self {
        let core = &scenario.controller;
        let delay =
            DelayCompensation::new(config.prediction, core.system, core.rotor_time_constant_s);
        Self {
            delay,
            last_force: None,
            supervisor: Supervisor::new(config.failsafe),
            scenario,
            controller,
            tracker: StateTracker::default(),
            autopilot: Autopilot::default(),
            wall_s: 0.0,
            sequence: 0,
            origin: None,
            last_step_s: None,
            last_safe: None,
            auto_engage_spent: false,
            frozen: false,
            report: BridgeReport::default(),
            logs: Vec::new(),
            outbox: Vec::new(),
            next_heartbeat_s: 0.0,
            next_request_s: 0.0,
            refused_logged: false,
            health: LinkHealth::default(),
            config,
        }
    }

    /// The config it runs.
    pub fn config(&self) -> &BridgeConfig {
        &self.config
    }

    /// What it has done so far.
    pub fn report(&self) -> &BridgeReport {
        &self.report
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
        if self.autopilot.seen && wall_s >= self.next_request_s {
            self.next_request_s = wall_s + 2.0;
            self.request_streams();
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

    fn command(&mut self, command: MavCmd, params: [f32; 7]) {
        self.outbox
            .push(MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                param1: params[0],
                param2: params[1],
                param3: params[2],
                param4: params[3],
                param5: params[4],
                param6: params[5],
                param7: params[6],
                command,
                target_system: self.config.autopilot_system,
                target_component: self.config.autopilot_component,
                confirmation: 0,
            }));
    }

    fn request_streams(&mut self) {
        let us = |hz: f64| (1e6 / hz) as f32;
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [
                331.0,
                us(self.config.vehicle_odometry_hz),
                0.0,
                0.0,
                0.0,
                0.0,
                0.0,
            ],
        );
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [0.0, us(self.config.heartbeat_hz), 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        self.command(
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [245.0, us(10.0), 0.0, 0.0, 0.0, 0.0, 0.0],
        );
        if self.autopilot.ardupilot && self.autopilot.guid_thrust_ok != Some(true) {
            self.outbox
                .push(MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
                    param_index: -1,
                    target_system: self.config.autopilot_system,
                    target_component: self.config.autopilot_component,
                    param_id: "GUID_OPTIONS".into(),
                }));
        }
    }

    /// One frame from a link, received at `wall_s`.
    pub fn receive(&mut self, header: MavHeader, message: MavMessage, wall_s: f64) {
        self.wall_s = wall_s;
        if self.tune(&message) {
            return;
        }
        let from_system = header.system_id == u32::from(self.config.autopilot_system);
        let from_autopilot = from_system && header.component_id == self.config.autopilot_component;
        let from_tracker = from_system && header.component_id == self.config.load_tracker_component;
        let wall = wall_s;
        match message {
            MavMessage::HEARTBEAT(hb) if from_autopilot => self.heartbeat(&hb),
            MavMessage::ODOMETRY(o) if from_autopilot => {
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
                if self
                    .tracker
                    .vehicle(o.time_usec as f64 * 1e-6, p, velocity_body, q, wall)
                    .is_err()
                {
                    self.report.rejected_states += 1;
                    self.health.dropped += 1;
                } else {
                    self.health.vehicle_samples += 1;
                }
            }
            MavMessage::ODOMETRY(o) if from_tracker => {
                let p = Vec3::new(o.x.into(), o.y.into(), o.z.into());
                let v = Vec3::new(o.vx.into(), o.vy.into(), o.vz.into());
                match self.tracker.load(o.time_usec as f64 * 1e-6, p, v) {
                    Ok(()) => {
                        self.health.load_samples += 1;
                        self.control_step();
                    }
                    Err(_) => {
                        self.report.rejected_states += 1;
                        self.health.dropped += 1;
                    }
                }
            }
            MavMessage::EXTENDED_SYS_STATE(s) if from_autopilot => {
                self.autopilot.in_air = s.landed_state == MavLandedState::MAV_LANDED_STATE_IN_AIR
            }
            MavMessage::PARAM_VALUE(p) if from_autopilot => {
                if crate::wire::text(&p.param_id) == "GUID_OPTIONS" {
                    let ok = (p.param_value as u32) & 8 != 0;
                    self.autopilot.guid_thrust_ok = Some(ok);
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
                self.auto_engage_spent = false;
                tracing::info!("automatic engagement re-armed by the operator");
            }
            _ if from_autopilot || from_tracker => {}
            _ => {
                self.report.foreign_messages += 1;
                self.health.dropped += 1;
            }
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
        let text: String = text.chars().take(50).collect();
        self.outbox.push(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity: MavSeverity::MAV_SEVERITY_WARNING,
            text: text.as_str().into(),
            ..Default::default()
        }));
    }

    fn heartbeat(&mut self, hb: &HEARTBEAT_DATA) {
        let first = !self.autopilot.seen;
        self.autopilot.seen = true;
        self.autopilot.ardupilot = hb.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA;
        self.autopilot.armed = hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
        let external = if self.autopilot.ardupilot {
            hb.custom_mode == 4
        } else {
            (hb.custom_mode >> 16) & 0xFF == 6
        };
        if first {
            tracing::info!(ardupilot = self.autopilot.ardupilot, "autopilot found");
            self.request_streams();
        }
        if self.autopilot.external && !external {
            // The pilot or the autopilot took control back: passive at once, never re-request.
            self.report.disengagements += 1;
            self.auto_engage_spent = true;
            self.origin = None;
            self.controller.reset();
            tracing::warn!("autopilot left OFFBOARD/GUIDED: bridge passive");
        }
        if !self.autopilot.external && external {
            self.report.engaged_once = true;
            tracing::info!("autopilot engaged the bridge");
        }
        self.autopilot.external = external;
    }

    /// When the load stream has gone quiet, the supervisor still decides (so that staleness leads to
    /// a hold), but the controller does not step: its estimator and filter integrate only real samples.
    fn watchdog(&mut self) {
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
        };
        match self.supervisor.decide(now, &health) {
            Decision::Fly => {}
            Decision::Hold(reason) if self.may_send() => {
                self.report.hold_setpoints += 1;
                let sp = self.hold_setpoint();
                self.send_setpoint(now, &sp, &format!("hold: {}", reason.text()));
            }
            Decision::Hold(_) => {}
            Decision::Silent(reason) => tracing::debug!("silent: {}", reason.text()),
        }
    }

    /// Whether the autopilot flies the bridge's setpoints now. ArduPilot takes off in GUIDED on its own
    /// (NAV_TAKEOFF); its GUIDED becomes the bridge's only once the vehicle is in the air.
    fn engaged(&self) -> bool {
        self.autopilot.external
            && self.autopilot.armed
            && (!self.autopilot.ardupilot || self.autopilot.in_air)
    }

    /// PX4 wants the stream before OFFBOARD; ArduPilot acts on any attitude target in GUIDED, so it gets
    /// none until engaged, and none at all unless GUID_OPTIONS makes thrust a thrust.
    fn may_send(&mut self) -> bool {
        // Nothing before the autopilot has said who it is: its flavour decides what a setpoint means.
        if !self.autopilot.seen {
            return false;
        }
        if !self.autopilot.ardupilot {
            return true;
        }
        if self.autopilot.guid_thrust_ok != Some(true) {
            if !self.refused_logged {
                self.refused_logged = true;
                tracing::error!(
                    "ArduPilot: GUID_OPTIONS bit 3 not confirmed; no setpoints are sent"
                );
            }
            return false;
        }
        self.engaged()
    }

    fn reference(&mut self, now: f64, load_position: Vec3) -> FlatReference {
        let yaw = self.tracker.yaw_rad();
        let (origin, t0) = *self.origin.get_or_insert((load_position, now));
        match self.config.reference {
            ReferenceKind::Hold => FlatReference::hold(origin, yaw),
            ReferenceKind::Scenario => {
                let r = self.scenario.reference;
                let mut sample = r.sample(now - t0);
                sample.position_ned_m += origin - Vec3::from(r.center_ned_m);
                sample
            }
        }
    }

    /// One control step, on a fresh load sample, timed by the sample's own stamp (so dt is the
    /// tracker's period, not the link's jitter).
    fn control_step(&mut self) {
        let Some(now) = self.tracker.load_time_s() else {
            return;
        };
        let dt = self
            .last_step_s
            .map_or(0.01, |last| (now - last).clamp(1e-4, 0.1));
        self.last_step_s = Some(now);
        self.report.control_steps += 1;
        let ages = self.tracker.ages(now);
        if !self.engaged() {
            // Passive: start from scratch every step, so that engagement is bumpless and holds the load.
            self.controller.reset();
            self.origin = None;
        }
        let measurement = self.tracker.measurement();
        let params = self.scenario.controller.system;
        let mut step = None;
        let mut cable_plausible = true;
        let mut tension = None;
        let mut reference_position = None;
        let mut acted_on = None;
        if let Some(m) = &measurement {
            let distance = (m.load_position_ned_m - m.vehicle_position_ned_m).norm();
            cable_plausible = (distance - params.cable_length_m).abs()
                <= self.config.failsafe.cable_length_tolerance_m;
            let (result, ahead, for_s, reference) = self.step_ahead(m, now, dt);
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
                        self.controller.set_admittance_frozen(too_big);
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
        };
        let decision = self.supervisor.decide(now, &health);
        if !self.may_send() {
            return;
        }
        let (setpoint, mode) = match decision {
            Decision::Fly => match step.as_ref() {
                Some(out) => (
                    out.setpoint,
                    if self.engaged() { "engaged" } else { "passive" }.to_string(),
                ),
                None => return,
            },
            Decision::Hold(reason) => {
                self.report.hold_setpoints += 1;
                if reason == HoldReason::BadStep {
                    match self.last_safe {
                        Some(sp) => (sp, format!("hold: {}", reason.text())),
                        None => (self.hold_setpoint(), format!("hold: {}", reason.text())),
                    }
                } else {
                    (self.hold_setpoint(), format!("hold: {}", reason.text()))
                }
            }
            Decision::Silent(reason) => {
                tracing::debug!("silent: {}", reason.text());
                return;
            }
        };
        if decision == Decision::Fly {
            self.last_safe = Some(setpoint);
        }
        self.send_setpoint(now, &setpoint, &mode);
        if let (Some((m, for_s)), Some(out), Some(reference)) =
            (&acted_on, &step, &reference_position)
        {
            self.log_state(*for_s, m, out, reference, tension.unwrap_or(0.0), &mode);
        }
        if self.config.engage == Engage::Auto
            && !self.auto_engage_spent
            && !self.autopilot.external
            && self.autopilot.armed
            && self.autopilot.in_air
            && decision == Decision::Fly
        {
            self.auto_engage_spent = true;
            // ArduPilot's GUIDED is mode 4; PX4's OFFBOARD is main mode 6.
            let number = if self.autopilot.ardupilot { 4.0 } else { 6.0 };
            tracing::info!("requesting OFFBOARD/GUIDED (engage = auto)");
            self.command(
                MavCmd::MAV_CMD_DO_SET_MODE,
                [1.0, number, 0.0, 0.0, 0.0, 0.0, 0.0],
            );
        }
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
        dt: f64,
    ) -> (Result<StepOutput, CoreError>, Measurement, f64, Vec3) {
        if !self.engaged() {
            // Passive: the autopilot flies its own mode, so no command sent is in the pipeline.
            self.delay.reset();
            self.last_force = None;
        }
        let age_s = self
            .tracker
            .now_s(self.wall_s)
            .map_or(0.0, |now| now - sample_s);
        let horizon_s = self.delay.horizon_s(age_s);
        if horizon_s <= 0.0 {
            let reference = self.reference(sample_s, m.load_position_ned_m);
            let result = self.controller.step(m, &reference, dt);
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
                .step_ahead(m, thrust_n, &ahead, &reference, dt)
        });
        (result, ahead, for_s, reference.position_ned_m)
    }

    /// Level at the current heading, hover thrust for vehicle and load.
    fn hold_setpoint(&self) -> AttitudeSetpoint {
        let p = self.scenario.controller.system;
        AttitudeSetpoint::level(self.tracker.yaw_rad(), p.total_mass_kg() * p.gravity_mps2)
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
        if self.engaged() {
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
        let row = Row::from(RowParts {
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
        self.logs.push(LogLine::State(Box::new(row)));
    }
}
