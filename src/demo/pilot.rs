//! The pilot on the GCS link: what a person with QGroundControl does to the autopilot (arm, take
//! off, switch modes, read its parameters, measure its clock and its hover thrust), and what it
//! hears back.

use super::DemoError;
use crate::wire::modes::copter;
use crate::wire::{self, dialect::*, MavMessage};
use mavlink::AsyncMavConnection;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::UdpSocket;

/// How the pilot reaches the autopilot.
pub(crate) enum PilotLink {
    /// Datagrams to the SITL's GCS link.
    Udp(UdpSocket, SocketAddr),
    /// A `mavlink` crate connection (the firmware's TCP port), read by a task of its own.
    Connection(
        Arc<mavlink::AsyncConnection<MavMessage>>,
        tokio::sync::mpsc::Receiver<(mavlink::MavHeader, MavMessage)>,
    ),
}

impl PilotLink {
    /// A connection to `url` (`tcpout:...`), with a task that forwards what arrives.
    pub(crate) async fn connect(url: &str) -> Result<Self, DemoError> {
        let connection = Arc::new(mavlink::connect_async::<MavMessage>(url).await?);
        let (tx, rx) = tokio::sync::mpsc::channel(4096);
        let reader = connection.clone();
        tokio::spawn(async move {
            while let Ok(frame) = reader.recv().await {
                if tx.send(frame).await.is_err() {
                    break;
                }
            }
        });
        Ok(Self::Connection(connection, rx))
    }
}

/// A pilot on the GCS link.
pub(crate) struct Pilot {
    pub(crate) link: PilotLink,
    pub(crate) sequence: u8,
    pub(crate) time_ms: u32,
    pub(crate) custom_mode: u32,
    pub(crate) armed: bool,
    pub(crate) altitude_m: f32,
    pub(crate) landed: bool,
    pub(crate) in_air: bool,
    pub(crate) acks: Vec<(MavCmd, MavResult)>,
    pub(crate) heartbeats: u64,
    /// TIMESYNC answers: (our stamp, the autopilot's), ns.
    pub(crate) timesync: Vec<(i64, i64)>,
    /// ATTITUDE_TARGET's thrust: what the autopilot's attitude controller asks of the motors, 0..1.
    pub(crate) thrust_samples: Vec<f32>,
    pub(crate) params: std::collections::HashMap<String, f32>,
    /// The autopilot's system id (1 + its instance).
    pub(crate) target_system: u8,
    /// The STATUSTEXTs on the link, the autopilot's and those of a companion it forwards: (the
    /// autopilot's time, ms; the text).
    pub(crate) statustexts: Vec<(u32, String)>,
    /// Every change of the autopilot's custom mode: (its time, ms; the new mode).
    pub(crate) mode_changes: Vec<(u32, u32)>,
    /// ATTITUDE_TARGETs seen, and those with a non-finite or non-unit quaternion or a thrust outside
    /// 0..1: what the autopilot took as its setpoint.
    pub(crate) attitude_targets: u64,
    pub(crate) bad_attitude_targets: u64,
    /// A MAVLink 2 signing key: when set, what the pilot sends on a UDP link is signed.
    pub(crate) signing: Option<mavlink::SigningData>,
}

impl Pilot {
    pub(crate) fn new(link: PilotLink) -> Self {
        Self {
            link,
            sequence: 0,
            time_ms: 0,
            custom_mode: 0,
            armed: false,
            altitude_m: 0.0,
            landed: true,
            in_air: false,
            acks: Vec::new(),
            heartbeats: 0,
            timesync: Vec::new(),
            thrust_samples: Vec::new(),
            params: Default::default(),
            target_system: 1,
            statustexts: Vec::new(),
            mode_changes: Vec::new(),
            attitude_targets: 0,
            bad_attitude_targets: 0,
            signing: None,
        }
    }

    pub(crate) async fn send(&mut self, m: &MavMessage) -> Result<(), DemoError> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = wire::header(255, 190, self.sequence);
        match &self.link {
            PilotLink::Udp(socket, to) => {
                let bytes = match &self.signing {
                    Some(key) => wire::encode_signed(&header, m, key),
                    None => wire::encode(&header, m),
                };
                socket.send_to(&bytes, to).await?;
            }
            PilotLink::Connection(c, _) => {
                c.send(&header, m)
                    .await
                    .map_err(|e| DemoError::Flight(e.to_string()))?;
            }
        }
        Ok(())
    }

    /// A GCS heartbeat, so that the autopilot knows the pilot is there.
    pub(crate) async fn hello(&mut self) -> Result<(), DemoError> {
        self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            mavlink_version: 3,
            ..Default::default()
        }))
        .await
    }

    /// Switches ArduCopter to mode `number` (MAV_CMD_DO_SET_MODE), which must be accepted.
    pub(crate) async fn set_mode(&mut self, number: u32, what: &str) -> Result<(), DemoError> {
        let p = copter::set_mode_params(number);
        self.require(MavCmd::MAV_CMD_DO_SET_MODE, p, what).await
    }

    async fn pump(&mut self) {
        let wait = Duration::from_millis(20);
        let mut frames = Vec::new();
        match &mut self.link {
            PilotLink::Udp(socket, _) => {
                let mut buf = [0u8; 4096];
                if let Ok(Ok((n, _))) = tokio::time::timeout(wait, socket.recv_from(&mut buf)).await
                {
                    frames.extend(
                        wire::decode(&buf[..n])
                            .frames
                            .into_iter()
                            .map(|f| (f.header, f.message)),
                    );
                }
            }
            PilotLink::Connection(_, rx) => {
                if let Ok(Some(frame)) = tokio::time::timeout(wait, rx.recv()).await {
                    frames.push(frame);
                    while let Ok(frame) = rx.try_recv() {
                        frames.push(frame);
                    }
                }
            }
        }
        for (header, message) in frames {
            self.handle(&header, message);
        }
    }

    fn handle(&mut self, header: &mavlink::MavHeader, message: MavMessage) {
        tracing::trace!(
            ?header,
            id = mavlink::Message::message_id(&message),
            "pilot received"
        );
        if let MavMessage::PARAM_VALUE(p) = &message {
            // The autopilot's and, forwarded by it, the companion's.
            self.params.insert(wire::text(&p.param_id), p.param_value);
        }
        if let MavMessage::STATUSTEXT(t) = &message {
            // The autopilot's and, forwarded by it, the companion's ("SL: ...").
            let text = wire::text(&t.text);
            tracing::info!(text, component = header.component_id, "pilot told");
            self.statustexts.push((self.time_ms, text));
        }
        if header.component_id != 1 {
            return;
        }
        match message {
            MavMessage::HEARTBEAT(h) => {
                self.heartbeats += 1;
                if h.custom_mode != self.custom_mode || self.mode_changes.is_empty() {
                    self.mode_changes.push((self.time_ms, h.custom_mode));
                }
                self.custom_mode = h.custom_mode;
                self.armed = h
                    .base_mode
                    .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            }
            MavMessage::ATTITUDE(a) => self.time_ms = a.time_boot_ms,
            MavMessage::LOCAL_POSITION_NED(p) => {
                self.altitude_m = -p.z;
                self.time_ms = self.time_ms.max(p.time_boot_ms);
            }
            MavMessage::EXTENDED_SYS_STATE(s) => {
                self.landed = s.landed_state == MavLandedState::MAV_LANDED_STATE_ON_GROUND;
                self.in_air = s.landed_state == MavLandedState::MAV_LANDED_STATE_IN_AIR;
            }
            MavMessage::COMMAND_ACK(a) => self.acks.push((a.command, a.result)),
            MavMessage::ATTITUDE_TARGET(a) => {
                self.attitude_targets += 1;
                let norm = a.q.iter().map(|x| x * x).sum::<f32>().sqrt();
                let sane = a.q.iter().all(|x| x.is_finite())
                    && (norm - 1.0).abs() < 1e-3
                    && (0.0..=1.0).contains(&a.thrust);
                if !sane {
                    self.bad_attitude_targets += 1;
                }
                self.thrust_samples.push(a.thrust)
            }
            MavMessage::TIMESYNC(t) if t.tc1 != 0 => self.timesync.push((t.ts1, t.tc1)),
            _ => {}
        }
    }

    pub(crate) async fn until(
        &mut self,
        what: &str,
        wall_limit: Duration,
        done: impl Fn(&Pilot) -> bool,
    ) -> Result<(), DemoError> {
        let deadline = tokio::time::Instant::now() + wall_limit;
        while !done(self) {
            if tokio::time::Instant::now() > deadline {
                return Err(DemoError::Flight(format!("timed out waiting for {what}")));
            }
            self.pump().await;
        }
        Ok(())
    }

    pub(crate) async fn command(
        &mut self,
        command: MavCmd,
        p: [f32; 7],
    ) -> Result<MavResult, DemoError> {
        for _ in 0..5 {
            let before = self.acks.len();
            let target = self.target_system;
            self.send(&wire::command_long(target, 1, command, p))
                .await?;
            // No ack within the wait is not an error yet: the command protocol resends.
            let _ = self
                .until("ack", Duration::from_millis(500), |s| {
                    s.acks[before..].iter().any(|(c, _)| *c == command)
                })
                .await;
            if let Some((_, r)) = self.acks[before..].iter().find(|(c, _)| *c == command) {
                return Ok(*r);
            }
        }
        Err(DemoError::Flight(format!("no ack for {command:?}")))
    }

    /// Sends a command that must be accepted.
    pub(crate) async fn require(
        &mut self,
        command: MavCmd,
        p: [f32; 7],
        what: &str,
    ) -> Result<(), DemoError> {
        match self.command(command, p).await? {
            MavResult::MAV_RESULT_ACCEPTED => Ok(()),
            result => Err(DemoError::Flight(format!("{what} refused: {result:?}"))),
        }
    }

    /// Arms, asking again every second of sim time while the autopilot refuses (its EKF is not
    /// ready yet), for at most `wall_limit`.
    pub(crate) async fn arm_when_ready(&mut self, wall_limit: Duration) -> Result<(), DemoError> {
        let deadline = tokio::time::Instant::now() + wall_limit;
        loop {
            // A GCS says it is there at 1 Hz; an autopilot that hears none may not arm.
            self.hello().await?;
            let arm = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
            if self
                .command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, arm)
                .await?
                == MavResult::MAV_RESULT_ACCEPTED
            {
                return Ok(());
            }
            if tokio::time::Instant::now() > deadline {
                return Err(DemoError::Flight(
                    "the autopilot never accepted arming".into(),
                ));
            }
            self.wait_sim(1.0, Duration::from_secs(20)).await?;
        }
    }

    pub(crate) async fn set_param(&mut self, name: &str, value: f32) -> Result<(), DemoError> {
        self.send(&MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: value,
            target_system: self.target_system,
            target_component: 1,
            param_id: name.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }))
        .await
    }

    pub(crate) async fn wait_sim(
        &mut self,
        seconds: f64,
        wall_limit: Duration,
    ) -> Result<(), DemoError> {
        let until = self.time_ms + (seconds * 1e3) as u32;
        self.until("sim time", wall_limit, |s| s.time_ms >= until)
            .await
    }
}

/// The firmware's clock minus the physics time, s: TIMESYNC stamped with the physics time, answered
/// with the firmware's; of five exchanges, the one with the shortest round trip (in sim time), halved.
pub(crate) async fn measure_clock_offset(
    pilot: &mut Pilot,
    physics: &crate::lockstep::Physics,
    wall: Duration,
) -> Result<f64, DemoError> {
    let mut best: Option<(f64, f64)> = None;
    for _ in 0..5 {
        pilot.timesync.clear();
        let sent_ns = (physics.sim_time_s() * 1e9) as i64;
        pilot
            .send(&MavMessage::TIMESYNC(TIMESYNC_DATA {
                tc1: 0,
                ts1: sent_ns,
                ..Default::default()
            }))
            .await?;
        pilot
            .until("TIMESYNC", wall, |p| {
                p.timesync.iter().any(|(ts, _)| *ts == sent_ns)
            })
            .await?;
        let received_s = physics.sim_time_s();
        let (_, firmware_ns) = pilot
            .timesync
            .iter()
            .find(|(ts, _)| *ts == sent_ns)
            .copied()
            .unwrap_or_default();
        let sent_s = sent_ns as f64 * 1e-9;
        let round_trip = received_s - sent_s;
        let offset = firmware_ns as f64 * 1e-9 - (sent_s + 0.5 * round_trip);
        if best.is_none_or(|(rt, _)| round_trip < rt) {
            best = Some((round_trip, offset));
        }
    }
    let (round_trip, offset) = best.expect("five exchanges");
    tracing::debug!(round_trip, offset, "TIMESYNC");
    Ok(offset)
}

/// The hover thrust, measured from the firmware's own command: the mean of ATTITUDE_TARGET's
/// `thrust` (its attitude controller's collective thrust, 0..1) over 10 s of sim time, after 15 s
/// for the load's swing from the takeoff to die down. Also returns the firmware's own hover
/// parameter `hover_param` (ArduPilot's MOT_THST_HOVER, PX4's MPC_THR_HOVER), for the record.
pub(crate) async fn measure_hover(
    pilot: &mut Pilot,
    hover_param: &str,
    wall: Duration,
) -> Result<(f64, f64), DemoError> {
    pilot.wait_sim(15.0, wall).await?;
    pilot.thrust_samples.clear();
    pilot.wait_sim(10.0, wall).await?;
    let samples = std::mem::take(&mut pilot.thrust_samples);
    if samples.len() < 20 {
        return Err(DemoError::Flight(format!(
            "only {} ATTITUDE_TARGET samples in 10 s of hover",
            samples.len()
        )));
    }
    let mean = samples.iter().map(|&x| f64::from(x)).sum::<f64>() / samples.len() as f64;
    pilot.params.remove(hover_param);
    let target_system = pilot.target_system;
    pilot
        .send(&MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: -1,
            target_system,
            target_component: 1,
            param_id: hover_param.into(),
        }))
        .await?;
    pilot
        .until(hover_param, wall, |p| p.params.contains_key(hover_param))
        .await?;
    Ok((mean, f64::from(pilot.params[hover_param])))
}
