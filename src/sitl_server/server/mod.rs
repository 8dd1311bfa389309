//! The SITL's UDP service: it receives MAVLink on two links, runs the simulated vehicle in
//! simulated time at `speedup`, and streams telemetry. Parsing lives in [`crate::wire`]; this module
//! routes frames to the vehicle and paces the sim, and its parts build the replies:
//!
//! - `commands`: COMMAND_LONG/INT, modes, message intervals and attitude setpoints, answered;
//! - `params`: the flavour's few parameters (PARAM_REQUEST_*, PARAM_SET);
//! - `telemetry`: the streams, the load tracker's messages and the truth log's rows;
//! - `report`: what the SITL counted.

use super::config::SitlConfig;
use super::modes;
use super::pacer::Pacer;
use super::truth_log::spawn_truth_writer;
use super::vehicle::SimVehicle;
use crate::faults::DelayLine;
use crate::record::Row;
use crate::scenario::Scenario;
use crate::wire::{self, dialect::*, MavMessage};
use mavlink::Message;
use slungload_sitl::stock::{ExternalTarget, Flavor, LandedState, Mode, Severity, TargetRejection};
use slungload_sitl::{Quat, Vec3};
use std::collections::HashMap;
use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};
use thiserror::Error;
use tokio::net::UdpSocket;

mod commands;
mod params;
mod report;
mod telemetry;

use report::bump;
pub use report::{Counters, SitlReport};
use telemetry::{default_streams, Stream, CURRENT_MODE};

/// The autopilot's component id.
const AUTOPILOT_COMPONENT: u8 = 1;
/// The `force` magic number of MAV_CMD_COMPONENT_ARM_DISARM.
const FORCE_MAGIC: f32 = 21196.0;
/// MAV_CMD_USER_1 pushes the load: param1..3 force NED (N), param4 duration (s).
pub const PUSH_COMMAND: MavCmd = MavCmd::MAV_CMD_USER_1;
/// Largest sim time advanced between two looks at the sockets, s.
const MAX_CHUNK_S: f64 = 0.001;
/// The pacing tick, s of wall time.
const TICK_S: f64 = 0.001;
/// Smallest lag of the sim behind the wall clock (times speedup) that is caught up, s.
const MIN_LAG_S: f64 = 0.01;

/// Why the SITL stopped with an error.
#[derive(Debug, Error)]
pub enum SitlError {
    /// A socket could not be bound.
    #[error("cannot bind {link} link to {addr}: {source}")]
    Bind {
        /// Link name.
        link: &'static str,
        /// The address.
        addr: SocketAddr,
        /// Why.
        source: std::io::Error,
    },
    /// The scenario did not load.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    /// The log could not be written.
    #[error("truth log {path}: {message}")]
    Log {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
}

/// The two links' sockets, bound.
pub struct BoundLinks {
    /// GCS link socket.
    pub gcs: UdpSocket,
    /// Offboard link socket.
    pub offboard: UdpSocket,
}

impl BoundLinks {
    /// The local addresses (GCS, offboard).
    pub fn local_addrs(&self) -> (SocketAddr, SocketAddr) {
        (
            self.gcs.local_addr().expect("bound"),
            self.offboard.local_addr().expect("bound"),
        )
    }
}

/// Binds both links' sockets (with the instance offset).
pub async fn bind(config: &SitlConfig) -> Result<BoundLinks, SitlError> {
    let (gcs_addr, _) = config.addresses(&config.gcs);
    let (offboard_addr, _) = config.addresses(&config.offboard);
    let gcs = UdpSocket::bind(gcs_addr)
        .await
        .map_err(|source| SitlError::Bind {
            link: "gcs",
            addr: gcs_addr,
            source,
        })?;
    let offboard = UdpSocket::bind(offboard_addr)
        .await
        .map_err(|source| SitlError::Bind {
            link: "offboard",
            addr: offboard_addr,
            source,
        })?;
    Ok(BoundLinks { gcs, offboard })
}

/// One link's routing state.
struct Link {
    name: &'static str,
    destinations: Vec<SocketAddr>,
    inbound: DelayLine<(SocketAddr, Vec<u8>)>,
    outbound: DelayLine<Vec<u8>>,
}

impl Link {
    /// Remembers whoever talks to us, so that they are answered (as PX4 does).
    fn learn(&mut self, peer: SocketAddr) {
        if !self.destinations.contains(&peer) && self.destinations.len() < 16 {
            self.destinations.push(peer);
        }
    }
}

/// The whole SITL state between socket events.
struct Sitl {
    config: SitlConfig,
    vehicle: SimVehicle,
    links: [Link; 2],
    streams: HashMap<u32, Stream>,
    defaults: HashMap<u32, f64>,
    counters: Arc<Counters>,
    sequence: HashMap<u8, u8>,
    tracker_next_s: f64,
    truth_next_s: f64,
    tracker_heartbeat_next_s: f64,
    /// The custom mode CURRENT_MODE last told (PX4 flavour).
    told_custom_mode: Option<u32>,
    log: Option<std::sync::mpsc::SyncSender<Row>>,
    rejected_notice_s: f64,
}

/// Runs the SITL on `links` until `shutdown` resolves; `counters` can be watched meanwhile.
pub async fn run(
    config: SitlConfig,
    links: BoundLinks,
    counters: Arc<Counters>,
    shutdown: impl Future<Output = ()>,
) -> Result<SitlReport, SitlError> {
    run_in(config, links, counters, None, shutdown).await
}

/// As [`run`], its ground truth also published on `view` (as `/truth/...`), whose owner serves it.
pub async fn run_in(
    config: SitlConfig,
    links: BoundLinks,
    counters: Arc<Counters>,
    view: Option<Arc<foxglove::Context>>,
    shutdown: impl Future<Output = ()>,
) -> Result<SitlReport, SitlError> {
    let scenario = Scenario::load(&config.scenario)?;
    let (log, writer) = if config.log_dir.is_some() || view.is_some() {
        let (tx, handle) = spawn_truth_writer(config.log_dir.clone(), view)?;
        (Some(tx), Some(handle))
    } else {
        (None, None)
    };
    let link = |name: &'static str, cfg: &super::config::LinkConfig, salt: u64| {
        let (_, remote) = config.addresses(cfg);
        Link {
            name,
            destinations: remote.into_iter().collect(),
            inbound: DelayLine::new(cfg.inbound, config.seed ^ salt),
            outbound: DelayLine::new(cfg.outbound, config.seed ^ (salt << 1)),
        }
    };
    let defaults: HashMap<u32, f64> = default_streams()
        .into_iter()
        .filter(|&(id, _)| id != CURRENT_MODE || config.flavor == Flavor::Px4)
        .map(|(id, hz)| (id, 1.0 / hz))
        .collect();
    let mut sitl = Sitl {
        vehicle: SimVehicle::new(&config, &scenario),
        links: [
            link("gcs", &config.gcs, 0x9c5),
            link("offboard", &config.offboard, 0x0ff),
        ],
        streams: defaults
            .iter()
            .map(|(&id, &interval)| {
                (
                    id,
                    Stream {
                        interval_s: Some(interval),
                        next_s: 0.0,
                    },
                )
            })
            .collect(),
        defaults,
        counters: counters.clone(),
        sequence: HashMap::new(),
        tracker_next_s: 0.0,
        truth_next_s: 0.0,
        tracker_heartbeat_next_s: 0.0,
        told_custom_mode: None,
        log,
        rejected_notice_s: f64::NEG_INFINITY,
        config,
    };
    tracing::info!(
        flavor = ?sitl.config.flavor,
        system_id = sitl.config.system_id(),
        gcs = %links.gcs.local_addr().map(|a| a.to_string()).unwrap_or_default(),
        offboard = %links.offboard.local_addr().map(|a| a.to_string()).unwrap_or_default(),
        speedup = sitl.config.speedup,
        "SITL vehicle up"
    );

    let sockets = [links.gcs, links.offboard];
    let mut buffers = [vec![0u8; 65_536], vec![0u8; 65_536]];
    let started = Instant::now();
    // A tick's worth of sim time, with margin, may be caught up; more is let slip.
    let mut pacer = Pacer::new(
        sitl.config.speedup,
        MIN_LAG_S.max(3.0 * TICK_S * sitl.config.speedup),
    );
    let mut tick = tokio::time::interval(Duration::from_secs_f64(TICK_S));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut next_report_s = 10.0;
    tokio::pin!(shutdown);
    loop {
        let [b0, b1] = &mut buffers;
        // Where the wall clock says the sim should be; behind it, the sim runs a chunk at a time, as
        // fast as it can, and the sockets are read between chunks.
        let target = pacer.target_s(started.elapsed().as_secs_f64(), sitl.vehicle.time_s());
        let behind = target > sitl.vehicle.time_s() + 0.5 * sitl.vehicle.dt_s();
        tokio::select! {
            biased;
            _ = &mut shutdown => break,
            r = sockets[0].recv_from(b0) => if let Ok((n, from)) = r { sitl.receive(0, from, &b0[..n]) },
            r = sockets[1].recv_from(b1) => if let Ok((n, from)) = r { sitl.receive(1, from, &b1[..n]) },
            _ = std::future::ready(()), if behind => {
                let chunk_end = (sitl.vehicle.time_s() + MAX_CHUNK_S).min(target);
                while sitl.vehicle.time_s() + 0.5 * sitl.vehicle.dt_s() < chunk_end {
                    sitl.step(&sockets);
                }
                if sitl.vehicle.time_s() >= next_report_s {
                    next_report_s += 10.0;
                    let r = counters.report();
                    tracing::info!(t = sitl.vehicle.time_s(), frames = r.frames, garbage_bytes = r.garbage_bytes, malformed = r.malformed, wrong_target = r.wrong_target, rejected_setpoints = r.rejected_setpoints, "SITL counters");
                }
            }
            _ = tick.tick(), if !behind => {}
        }
    }
    // What the peers sent before they were told to stop is already in the sockets' buffers; take
    // it, so the report counts every datagram a peer sent while the SITL ran.
    for (index, socket) in sockets.iter().enumerate() {
        let buffer = &mut buffers[index];
        while let Ok((n, from)) = socket.try_recv_from(buffer) {
            sitl.receive(index, from, &buffer[..n]);
        }
    }
    let mut report = counters.report();
    report.sim_time_s = sitl.vehicle.time_s();
    report.wall_time_s = pacer.last_wall_s();
    report.slipped_wall_s = pacer.slipped_wall_s();
    for l in &sitl.links {
        report
            .faults
            .push((format!("{}.inbound", l.name), l.inbound.counts));
        report
            .faults
            .push((format!("{}.outbound", l.name), l.outbound.counts));
    }
    drop(sitl.log.take());
    if let Some(handle) = writer {
        match handle.join() {
            Ok(Ok(())) => {}
            Ok(Err(message)) => {
                return Err(SitlError::Log {
                    path: "state.csv".into(),
                    message,
                })
            }
            Err(_) => {
                return Err(SitlError::Log {
                    path: "state.csv".into(),
                    message: "writer thread panicked".into(),
                })
            }
        }
    }
    tracing::info!(?report, "SITL stopped");
    Ok(report)
}

impl Sitl {
    fn system_id(&self) -> u8 {
        self.config.system_id()
    }

    fn header(&mut self, component: u8) -> mavlink::MavHeader {
        let system_id = self.system_id();
        let seq = self.sequence.entry(component).or_insert(0);
        *seq = seq.wrapping_add(1);
        wire::header(system_id, component, *seq)
    }

    /// Queues `message` from `component` on link `index` (or on both with `None`).
    fn send(&mut self, link: Option<usize>, component: u8, message: &MavMessage) {
        let header = self.header(component);
        let bytes = wire::encode(&header, message);
        let now = self.vehicle.time_s();
        match link {
            Some(i) => self.links[i].outbound.push(now, bytes),
            None => {
                for l in &mut self.links {
                    l.outbound.push(now, bytes.clone());
                }
            }
        }
    }

    fn notice(&mut self, warning: bool, text: &str) {
        let severity = if warning {
            MavSeverity::MAV_SEVERITY_WARNING
        } else {
            MavSeverity::MAV_SEVERITY_INFO
        };
        self.statustext(severity, text);
    }

    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        let text: String = text.chars().take(50).collect();
        tracing::info!(%text, "STATUSTEXT");
        self.send(
            None,
            AUTOPILOT_COMPONENT,
            &MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity,
                text: text.as_str().into(),
                ..Default::default()
            }),
        );
    }

    /// A datagram arrived on link `index` from `from`: through the inbound faults, then parsed.
    fn receive(&mut self, index: usize, from: SocketAddr, bytes: &[u8]) {
        bump(&self.counters.datagrams, 1);
        let now = self.vehicle.time_s();
        self.links[index].inbound.push(now, (from, bytes.to_vec()));
        self.drain_inbound(index);
    }

    fn drain_inbound(&mut self, index: usize) {
        let now = self.vehicle.time_s();
        while let Some((from, bytes)) = self.links[index].inbound.pop_due(now) {
            self.links[index].learn(from);
            let decoded = wire::decode(&bytes);
            bump(&self.counters.garbage_bytes, decoded.garbage_bytes as u64);
            bump(&self.counters.malformed, decoded.malformed as u64);
            bump(&self.counters.frames, decoded.frames.len() as u64);
            if decoded.garbage_bytes > 0 || decoded.malformed > 0 {
                tracing::debug!(%from, garbage = decoded.garbage_bytes, malformed = decoded.malformed, "dropped undecodable input");
            }
            for frame in decoded.frames {
                self.handle(index, frame);
            }
        }
    }

    /// Whether a frame's target (if it has one) is us; counts it otherwise.
    fn addressed_to_us(&self, message: &MavMessage) -> Option<u8> {
        let system = message.target_system_id();
        let component = message.target_component_id().unwrap_or(0);
        let ours =
            |c: u8| c == 0 || c == AUTOPILOT_COMPONENT || c == self.config.load_tracker_component;
        match system {
            Some(s) if s != 0 && s != self.system_id() => None,
            _ if !ours(component) => None,
            _ => Some(component),
        }
    }

    // SET_MODE and REQUEST_AUTOPILOT_CAPABILITIES are superseded, but MAVProxy and older MAVSDK still send them.
    #[allow(deprecated)]
    fn handle(&mut self, link: usize, frame: wire::Frame) {
        let Some(component) = self.addressed_to_us(&frame.message) else {
            bump(&self.counters.wrong_target, 1);
            tracing::debug!(
                msg = frame.message.message_name(),
                "dropped: addressed to another system or component"
            );
            return;
        };
        let sender = (frame.header.system_id as u8, frame.header.component_id);
        match frame.message {
            MavMessage::COMMAND_LONG(c) => {
                let params = [
                    c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
                ];
                let result = self.command(c.command, params, component);
                self.ack(link, c.command, result, sender, component);
            }
            MavMessage::COMMAND_INT(c) => {
                let params = [
                    c.param1, c.param2, c.param3, c.param4, c.x as f32, c.y as f32, c.z,
                ];
                let result = self.command(c.command, params, component);
                self.ack(link, c.command, result, sender, component);
            }
            MavMessage::SET_MODE(m) => {
                let (main, sub) = crate::wire::modes::px4::split(m.custom_mode);
                let (main, sub) = match self.config.flavor {
                    Flavor::Px4 => (main, sub),
                    Flavor::Ardupilot => (m.custom_mode, 0),
                };
                let result = self.set_mode(main, sub);
                self.ack(
                    link,
                    MavCmd::MAV_CMD_DO_SET_MODE,
                    result,
                    sender,
                    AUTOPILOT_COMPONENT,
                );
            }
            MavMessage::SET_ATTITUDE_TARGET(sp) => self.attitude_target(&sp),
            MavMessage::PARAM_REQUEST_LIST(_) => self.send_all_params(link),
            MavMessage::PARAM_REQUEST_READ(r) => {
                let id = crate::wire::text(&r.param_id);
                let index = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                } else {
                    None
                };
                self.send_param(Some(link), index, &id);
            }
            MavMessage::PARAM_SET(p) => {
                let id = crate::wire::text(&p.param_id);
                if self.set_param(&id, p.param_value) {
                    // A change is announced on every link, as PX4 and ArduPilot do, so that a
                    // companion learns what the GCS set.
                    self.send_param(None, None, &id);
                } else {
                    self.notice(true, &format!("Unknown or invalid parameter {id}"));
                }
            }
            MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                // The load tracker answers for its own clock, the autopilot for the sim's.
                let tracker = component == self.config.load_tracker_component;
                let (from, now_s) = if tracker {
                    (component, self.tracker_time_s(self.vehicle.time_s()))
                } else {
                    (AUTOPILOT_COMPONENT, self.vehicle.time_s())
                };
                let reply = TIMESYNC_DATA {
                    tc1: (now_s * 1e9) as i64,
                    ts1: t.ts1,
                    target_system: sender.0,
                    target_component: sender.1,
                };
                self.send(Some(link), from, &MavMessage::TIMESYNC(reply));
            }
            _ => {} // HEARTBEAT and other traffic: nothing to do.
        }
    }

    /// One physics step, then whatever falls due: inbound frames, notices, telemetry, logs, sends.
    fn step(&mut self, sockets: &[UdpSocket; 2]) {
        for i in 0..2 {
            self.drain_inbound(i);
        }
        self.vehicle.step();
        for n in self.vehicle.autopilot.take_notices() {
            let severity = match n.severity {
                Severity::Info => MavSeverity::MAV_SEVERITY_INFO,
                Severity::Warning => MavSeverity::MAV_SEVERITY_WARNING,
                Severity::Critical => MavSeverity::MAV_SEVERITY_CRITICAL,
            };
            self.statustext(severity, &n.text);
        }
        let now = self.vehicle.time_s();
        let custom_mode = modes::custom_mode(self.config.flavor, self.vehicle.autopilot.mode());
        let mode_changed = self
            .told_custom_mode
            .is_some_and(|told| told != custom_mode);
        let mut due: Vec<u32> = self
            .streams
            .iter_mut()
            .filter_map(|(&id, s)| {
                let interval = s.interval_s?;
                (now + 1e-9 >= s.next_s).then(|| {
                    s.next_s = (s.next_s + interval).max(now);
                    id
                })
            })
            .collect();
        if mode_changed && self.streams.contains_key(&CURRENT_MODE) && !due.contains(&CURRENT_MODE)
        {
            due.push(CURRENT_MODE);
        }
        if due.contains(&CURRENT_MODE) || self.told_custom_mode.is_none() {
            self.told_custom_mode = Some(custom_mode);
        }
        for id in due {
            if let Some(m) = self.telemetry(id) {
                self.send(None, AUTOPILOT_COMPONENT, &m);
            }
        }
        self.load_tracker(now);
        if now + 1e-9 >= self.truth_next_s {
            self.truth_next_s += 1.0 / self.config.truth_rate_hz;
            self.log_truth();
        }
        for (i, link) in self.links.iter_mut().enumerate() {
            while let Some(bytes) = link.outbound.pop_due(now) {
                for dest in &link.destinations {
                    if sockets[i].try_send_to(&bytes, *dest).is_err() {
                        bump(&self.counters.send_failures, 1);
                    }
                }
            }
        }
    }
}
