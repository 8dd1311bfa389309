//! The SITL's UDP service: it receives MAVLink on two links, runs the simulated vehicle in
//! simulated time at `speedup`, and streams telemetry. Parsing lives in [`crate::wire`]; this module
//! routes frames to the vehicle and builds the replies.

use super::config::{LoadTrackerFrame, LoadTrackerKind, SensorNoise, SitlConfig};
use super::modes;
use super::pacer::Pacer;
use super::vehicle::{BodyEstimate, SimVehicle};
use crate::faults::{DelayLine, FaultCounts};
use crate::record::Row;
use crate::scenario::Scenario;
use crate::wire::{self, dialect::*, MavMessage};
use mavlink::Message;
use serde::Serialize;
use slungload_sitl::stock::{ExternalTarget, Flavor, LandedState, Mode, Severity, TargetRejection};
use slungload_sitl::{Quat, Vec3};
use std::collections::HashMap;
use std::future::Future;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use thiserror::Error;
use tokio::net::UdpSocket;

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

/// What the SITL dropped or refused, live (tests and logs read it).
#[derive(Debug, Default)]
pub struct Counters {
    /// Datagrams received.
    pub datagrams: AtomicU64,
    /// Frames parsed.
    pub frames: AtomicU64,
    /// Bytes that were no valid frame (noise, corruption, unknown message ids).
    pub garbage_bytes: AtomicU64,
    /// CRC-valid frames whose payload did not parse.
    pub malformed: AtomicU64,
    /// Frames addressed to another system or component.
    pub wrong_target: AtomicU64,
    /// Attitude setpoints refused (NaN, bad quaternion, THROTTLE_IGNORE, ...).
    pub rejected_setpoints: AtomicU64,
    /// Attitude setpoints accepted.
    pub accepted_setpoints: AtomicU64,
    /// Commands answered.
    pub commands: AtomicU64,
    /// Datagrams that could not be sent (socket buffer full).
    pub send_failures: AtomicU64,
}

/// A snapshot of the counters, and what the fault injection did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct SitlReport {
    /// Sim time reached, s.
    pub sim_time_s: f64,
    /// Wall time at the sim clock's last look at it, s.
    pub wall_time_s: f64,
    /// Wall time that the sim clock let slip because the machine could not keep up, s: sim time
    /// is `(wall_time_s - slipped_wall_s) × speedup`, less the lag still to catch up.
    pub slipped_wall_s: f64,
    /// Datagrams received.
    pub datagrams: u64,
    /// Frames parsed.
    pub frames: u64,
    /// Bytes that were no valid frame.
    pub garbage_bytes: u64,
    /// Frames whose payload did not parse.
    pub malformed: u64,
    /// Frames for another system or component.
    pub wrong_target: u64,
    /// Attitude setpoints refused.
    pub rejected_setpoints: u64,
    /// Attitude setpoints accepted.
    pub accepted_setpoints: u64,
    /// Commands answered.
    pub commands: u64,
    /// Datagrams that could not be sent.
    pub send_failures: u64,
    /// Faults injected, per link and direction.
    pub faults: Vec<(String, FaultCounts)>,
}

impl Counters {
    fn report(&self) -> SitlReport {
        let g = |a: &AtomicU64| a.load(Ordering::Relaxed);
        SitlReport {
            datagrams: g(&self.datagrams),
            frames: g(&self.frames),
            garbage_bytes: g(&self.garbage_bytes),
            malformed: g(&self.malformed),
            wrong_target: g(&self.wrong_target),
            rejected_setpoints: g(&self.rejected_setpoints),
            accepted_setpoints: g(&self.accepted_setpoints),
            commands: g(&self.commands),
            send_failures: g(&self.send_failures),
            ..Default::default()
        }
    }
}

fn bump(a: &AtomicU64, n: u64) {
    a.fetch_add(n, Ordering::Relaxed);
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

/// The message streams and their intervals (PX4's onboard-link defaults).
fn default_streams() -> Vec<(u32, f64)> {
    vec![
        (0, 1.0),    // HEARTBEAT
        (1, 5.0),    // SYS_STATUS
        (30, 100.0), // ATTITUDE
        (31, 50.0),  // ATTITUDE_QUATERNION
        (32, 30.0),  // LOCAL_POSITION_NED
        (33, 50.0),  // GLOBAL_POSITION_INT
        (242, 0.5),  // HOME_POSITION
        (245, 5.0),  // EXTENDED_SYS_STATE
        (331, 30.0), // ODOMETRY
        (436, 2.0),  // CURRENT_MODE (PX4 flavour only; and at once on each change)
    ]
}

/// PX4 streams CURRENT_MODE every 0.5 s and sends it at once when its mode changes; a request for
/// 100 Hz was accepted and left it at 0.5 s (measured, docs/px4.md). ArduPilot's flavour has none.
const CURRENT_MODE: u32 = 436;

struct Stream {
    interval_s: Option<f64>,
    next_s: f64,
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

/// What the load tracker sends at sim time `now_s`, stamped on a clock `clock_offset_s` ahead of
/// the sim's: the encoder at the hook's latest sample (the cable's offset and rate, body FRD,
/// stamped when it was read), or motion capture's, absolute in its frame or relative to the vehicle
/// in the vehicle's body frame. `None` while the encoder has not read a window yet. The bundled
/// SITL and the firmware backends send the same.
pub(crate) fn load_tracker_odometry(
    vehicle: &mut SimVehicle,
    config: &SitlConfig,
    now_s: f64,
    clock_offset_s: f64,
) -> Option<ODOMETRY_DATA> {
    let noise = &config.noise;
    let body = MavFrame::MAV_FRAME_BODY_FRD;
    Some(
        match (config.load_tracker.kind, config.load_tracker_frame) {
            (LoadTrackerKind::CableAngle, _) => {
                let s = vehicle.cable_angle_sample()?;
                let stamp_s = s.read_at_s + clock_offset_s;
                odometry_of_a_point(stamp_s, &s.offset_frd_m, &s.velocity_frd_mps, body, noise)
            }
            (LoadTrackerKind::Mocap, LoadTrackerFrame::LocalNed) => {
                load_odometry(now_s + clock_offset_s, &vehicle.measured_load(), noise)
            }
            (LoadTrackerKind::Mocap, LoadTrackerFrame::BodyFrd) => {
                let (offset, velocity) = vehicle.measured_load_relative();
                odometry_of_a_point(now_s + clock_offset_s, &offset, &velocity, body, noise)
            }
        },
    )
}

/// The load tracker's ODOMETRY of `load` at sim time `now_s`: local NED position and velocity, with
/// the variances of `noise`; the attitude of a point mass is not measured.
/// The load tracker's ODOMETRY of the load at `now_s`, absolute in the EKF's local frame (NED).
pub(crate) fn load_odometry(now_s: f64, load: &BodyEstimate, noise: &SensorNoise) -> ODOMETRY_DATA {
    let frame = MavFrame::MAV_FRAME_LOCAL_NED;
    odometry_of_a_point(
        now_s,
        &load.position_ned_m,
        &load.velocity_ned_mps,
        frame,
        noise,
    )
}

/// A point mass's ODOMETRY: `position_m` and `velocity_mps` in `frame`, with the tracker's noise as
/// their covariance and the attitude unmeasured.
fn odometry_of_a_point(
    now_s: f64,
    position_m: &Vec3,
    velocity_mps: &Vec3,
    frame: MavFrame,
    noise: &SensorNoise,
) -> ODOMETRY_DATA {
    let mut pose_covariance = [0.0f32; 21];
    // Upper triangle of the 6x6 pose covariance, row-major: x, y, z variances; the attitude of a
    // point mass is not measured (a very large variance).
    let pv = (noise.load_position_m * noise.load_position_m) as f32;
    let vv = (noise.load_velocity_mps * noise.load_velocity_mps) as f32;
    for (i, v) in [(0, pv), (6, pv), (11, pv), (15, 1e6), (18, 1e6), (20, 1e6)] {
        pose_covariance[i] = v;
    }
    let mut velocity_covariance = [0.0f32; 21];
    for (i, v) in [(0, vv), (6, vv), (11, vv), (15, 1e6), (18, 1e6), (20, 1e6)] {
        velocity_covariance[i] = v;
    }
    ODOMETRY_DATA {
        time_usec: (now_s * 1e6) as u64,
        x: position_m.x as f32,
        y: position_m.y as f32,
        z: position_m.z as f32,
        q: [1.0, 0.0, 0.0, 0.0],
        vx: velocity_mps.x as f32,
        vy: velocity_mps.y as f32,
        vz: velocity_mps.z as f32,
        pose_covariance,
        velocity_covariance,
        frame_id: frame,
        child_frame_id: frame,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_MOCAP,
        quality: 100,
        ..Default::default()
    }
}

/// The truth log's queue and its writer thread.
pub(crate) type TruthLog = (
    std::sync::mpsc::SyncSender<Row>,
    std::thread::JoinHandle<Result<(), String>>,
);

/// A thread that writes the truth rows to `dir/state.csv` and publishes them on `view`'s context
/// as `/truth/...` (the live view and the demo's MCAP), whichever is given.
pub(crate) fn spawn_truth_writer(
    dir: Option<PathBuf>,
    view: Option<Arc<foxglove::Context>>,
) -> Result<TruthLog, SitlError> {
    let log_err = |path: &std::path::Path, e: &dyn std::fmt::Display| SitlError::Log {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let mut writer = match &dir {
        Some(dir) => {
            std::fs::create_dir_all(dir).map_err(|e| log_err(dir, &e))?;
            let path = dir.join("state.csv");
            Some(csv::Writer::from_path(&path).map_err(|e| log_err(&path, &e))?)
        }
        None => None,
    };
    let mut view = match view {
        Some(context) => Some(
            crate::view::RowView::new(
                &context,
                "/truth",
                "/truth/tf",
                crate::view::scene::TRUTH_BODY_FRAME,
            )
            .map_err(|e| log_err(std::path::Path::new("/truth"), &e))?,
        ),
        None => None,
    };
    let (tx, rx) = std::sync::mpsc::sync_channel::<Row>(8192);
    let handle = std::thread::spawn(move || {
        let mut since_flush = 0;
        for row in rx {
            if let Some(view) = view.as_mut() {
                view.row(&row, crate::view::tap::unix_ns());
            }
            let Some(writer) = writer.as_mut() else {
                continue;
            };
            writer.serialize(&row).map_err(|e| e.to_string())?;
            since_flush += 1;
            // Flush about once a second of rows, so that a killed SITL loses at most that.
            if since_flush >= 100 {
                writer.flush().map_err(|e| e.to_string())?;
                since_flush = 0;
            }
        }
        match writer.as_mut() {
            Some(w) => w.flush().map_err(|e| e.to_string()),
            None => Ok(()),
        }
    });
    Ok((tx, handle))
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

    fn ack(
        &mut self,
        link: usize,
        command: MavCmd,
        result: MavResult,
        sender: (u8, u8),
        component: u8,
    ) {
        bump(&self.counters.commands, 1);
        let from = if component == self.config.load_tracker_component {
            component
        } else {
            AUTOPILOT_COMPONENT
        };
        let ack = COMMAND_ACK_DATA {
            command,
            result,
            target_system: sender.0,
            target_component: sender.1,
            ..Default::default()
        };
        self.send(Some(link), from, &MavMessage::COMMAND_ACK(ack));
    }

    fn refused(&mut self, why: &str) -> MavResult {
        self.notice(true, why);
        MavResult::MAV_RESULT_DENIED
    }

    #[allow(deprecated)]
    fn command(&mut self, command: MavCmd, p: [f32; 7], component: u8) -> MavResult {
        let now = self.vehicle.time_s();
        let plant = &self.vehicle.plant;
        let result = match command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let force = (p[1] - FORCE_MAGIC).abs() < 0.5;
                self.vehicle.autopilot.arm(p[0] > 0.5, force, now, plant)
            }
            MavCmd::MAV_CMD_DO_SET_MODE => return self.set_mode(p[1] as u32, p[2] as u32),
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                // PX4 takes an AMSL altitude in param7, ArduPilot a relative one; NaN means the default.
                let altitude = match self.config.flavor {
                    Flavor::Px4 => p[6]
                        .is_finite()
                        .then(|| f64::from(p[6]) - self.config.home.altitude_m),
                    Flavor::Ardupilot => p[6].is_finite().then_some(f64::from(p[6])),
                };
                self.vehicle.autopilot.takeoff(altitude, now, plant)
            }
            MavCmd::MAV_CMD_NAV_LAND => self.vehicle.autopilot.land(now, plant),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => return self.set_interval(p[0] as u32, p[1]),
            MavCmd::MAV_CMD_REQUEST_MESSAGE => return self.request_message(p[0] as u32),
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => return self.request_message(148),
            c if c == PUSH_COMMAND => {
                let force = Vec3::new(p[0].into(), p[1].into(), p[2].into());
                let duration = f64::from(p[3]);
                if !(force.iter().all(|x| x.is_finite())
                    && duration.is_finite()
                    && duration >= 0.0
                    && force.norm() < 50.0)
                {
                    return MavResult::MAV_RESULT_DENIED;
                }
                self.vehicle.push_load(force, duration);
                tracing::info!(?force, duration, component, "push on the load");
                Ok(())
            }
            _ => return MavResult::MAV_RESULT_UNSUPPORTED,
        };
        match result {
            Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
            Err(why) => self.refused(why),
        }
    }

    fn set_mode(&mut self, main_or_number: u32, sub: u32) -> MavResult {
        let Some(mode) = modes::mode_from_request(self.config.flavor, main_or_number, sub) else {
            return self.refused("Mode not available");
        };
        let now = self.vehicle.time_s();
        match self
            .vehicle
            .autopilot
            .set_mode(mode, now, &self.vehicle.plant)
        {
            Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
            Err(why) => self.refused(why),
        }
    }

    fn set_interval(&mut self, id: u32, interval_us: f32) -> MavResult {
        if id == CURRENT_MODE && self.streams.contains_key(&id) {
            return MavResult::MAV_RESULT_ACCEPTED; // and left at 0.5 s, as PX4 does
        }
        if id == 0 && self.config.flavor == Flavor::Px4 {
            // PX4's HEARTBEAT goes at its own constant 1 Hz: the real firmware answers a request
            // for another interval with MAV_RESULT_FAILED (measured, docs/px4.md).
            return MavResult::MAV_RESULT_FAILED;
        }
        let Some(stream) = self.streams.get_mut(&id) else {
            return MavResult::MAV_RESULT_DENIED;
        };
        stream.interval_s = match interval_us {
            x if x < 0.0 => None,
            0.0 => self.defaults.get(&id).copied(),
            x => Some(f64::from(x) * 1e-6),
        };
        stream.next_s = self.vehicle.time_s();
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn request_message(&mut self, id: u32) -> MavResult {
        if id == 148 {
            let version = AUTOPILOT_VERSION_DATA {
                capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | match self.config.flavor {
                        Flavor::Px4 => {
                            MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                        }
                        Flavor::Ardupilot => {
                            MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                        }
                    },
                flight_sw_version: 0x010f_0000,
                uid: 0x51_0000 + u64::from(self.system_id()),
                ..Default::default()
            };
            self.send(
                None,
                AUTOPILOT_COMPONENT,
                &MavMessage::AUTOPILOT_VERSION(version),
            );
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        match self.telemetry(id) {
            Some(m) => {
                self.send(None, AUTOPILOT_COMPONENT, &m);
                MavResult::MAV_RESULT_ACCEPTED
            }
            None => MavResult::MAV_RESULT_DENIED,
        }
    }

    fn attitude_target(&mut self, sp: &SET_ATTITUDE_TARGET_DATA) {
        let mask = sp.type_mask;
        let q = sp.q.map(f64::from);
        let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        let attitude = (!mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE))
        .then(|| Quat::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3])));
        let rate_bits = [
            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        ];
        let ignored = rate_bits.iter().filter(|b| mask.contains(**b)).count();
        let rates = Vec3::new(
            sp.body_roll_rate.into(),
            sp.body_pitch_rate.into(),
            sp.body_yaw_rate.into(),
        );
        let rates = rates.zip_map(&Vec3::new(0.0, 1.0, 2.0), |r, i| {
            if mask.contains(rate_bits[i as usize]) {
                0.0
            } else {
                r
            }
        });
        let target = ExternalTarget {
            attitude,
            body_rates_frd_radps: (ignored < 3).then_some(rates),
            thrust: (!mask
                .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE))
            .then_some(f64::from(sp.thrust)),
            partial_rates: ignored == 1 || ignored == 2,
            quaternion_norm: if attitude.is_some() { norm } else { 1.0 },
        };
        let now = self.vehicle.time_s();
        match self.vehicle.autopilot.external_target(target, now) {
            Ok(()) => bump(&self.counters.accepted_setpoints, 1),
            Err(why) => {
                bump(&self.counters.rejected_setpoints, 1);
                // At most one explanation a second, so a bad stream cannot flood the GCS.
                if now - self.rejected_notice_s > 1.0 {
                    self.rejected_notice_s = now;
                    let text = match why {
                        TargetRejection::NonFinite => "Setpoint rejected: NaN or infinite",
                        TargetRejection::QuaternionNotUnit => {
                            "Setpoint rejected: quaternion not unit"
                        }
                        TargetRejection::ThrottleIgnored => "Setpoint rejected: thrust ignored",
                        TargetRejection::PartialRates => "Setpoint rejected: partial body rates",
                        TargetRejection::ThrustOutOfRange => {
                            "Setpoint rejected: thrust outside 0..1"
                        }
                    };
                    self.notice(true, text);
                }
            }
        }
    }

    /// The parameters of the flavor: (name, value, type).
    fn params(&self) -> Vec<(&'static str, f32, MavParamType)> {
        let s = &self.vehicle.autopilot.params;
        let c = self.vehicle.autopilot.thrust_curve();
        let hover = (self.vehicle.plant.params().vehicle_mass_kg
            * self.vehicle.plant.params().gravity_mps2
            / c.max_thrust_n) as f32;
        match self.config.flavor {
            Flavor::Px4 => vec![
                (
                    "COM_OF_LOSS_T",
                    s.com_of_loss_t_s as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                ),
                (
                    "MIS_TAKEOFF_ALT",
                    s.takeoff_altitude_m as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                ),
                (
                    "MPC_LAND_SPEED",
                    s.land_speed_mps as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                ),
                ("MPC_THR_HOVER", hover, MavParamType::MAV_PARAM_TYPE_REAL32),
                (
                    "THR_MDL_FAC",
                    c.model_factor as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                ),
            ],
            Flavor::Ardupilot => vec![
                (
                    "ATC_ANGLE_BOOST",
                    if s.angle_boost { 1.0 } else { 0.0 },
                    MavParamType::MAV_PARAM_TYPE_INT8,
                ),
                (
                    "GUID_OPTIONS",
                    s.guid_options as f32,
                    MavParamType::MAV_PARAM_TYPE_INT32,
                ),
                (
                    "GUID_TIMEOUT",
                    s.guid_timeout_s as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                ),
                (
                    "LAND_SPEED",
                    (s.land_speed_mps * 100.0) as f32,
                    MavParamType::MAV_PARAM_TYPE_INT16,
                ),
                ("MOT_THST_HOVER", hover, MavParamType::MAV_PARAM_TYPE_REAL32),
                (
                    "PILOT_SPEED_UP",
                    (s.climb_speed_mps * 100.0) as f32,
                    MavParamType::MAV_PARAM_TYPE_INT16,
                ),
            ],
        }
    }

    fn set_param(&mut self, id: &str, value: f32) -> bool {
        if !value.is_finite() {
            return false;
        }
        let v = f64::from(value);
        let s = &mut self.vehicle.autopilot.params;
        match (self.config.flavor, id) {
            (Flavor::Px4, "COM_OF_LOSS_T") if v >= 0.0 => s.com_of_loss_t_s = v,
            (Flavor::Px4, "MIS_TAKEOFF_ALT") if v > 0.0 => s.takeoff_altitude_m = v,
            (Flavor::Px4, "MPC_LAND_SPEED") if v > 0.0 => s.land_speed_mps = v,
            (Flavor::Ardupilot, "ATC_ANGLE_BOOST") => s.angle_boost = v != 0.0,
            (Flavor::Ardupilot, "GUID_OPTIONS") if v >= 0.0 => s.guid_options = v as u32,
            (Flavor::Ardupilot, "GUID_TIMEOUT") if v >= 0.0 => s.guid_timeout_s = v,
            (Flavor::Ardupilot, "LAND_SPEED") if v > 0.0 => s.land_speed_mps = v / 100.0,
            (Flavor::Ardupilot, "PILOT_SPEED_UP") if v > 0.0 => s.climb_speed_mps = v / 100.0,
            _ => return false,
        }
        true
    }

    fn param_value(&self, index: usize) -> Option<MavMessage> {
        let all = self.params();
        let (name, value, kind) = *all.get(index)?;
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value,
            param_count: all.len() as u16,
            param_index: index as u16,
            param_id: name.into(),
            param_type: kind,
        }))
    }

    fn send_all_params(&mut self, link: usize) {
        for i in 0..self.params().len() {
            if let Some(m) = self.param_value(i) {
                self.send(Some(link), AUTOPILOT_COMPONENT, &m);
            }
        }
    }

    fn send_param(&mut self, link: Option<usize>, index: Option<usize>, id: &str) {
        let index = index.or_else(|| self.params().iter().position(|(n, _, _)| *n == id));
        match index.and_then(|i| self.param_value(i)) {
            Some(m) => self.send(link, AUTOPILOT_COMPONENT, &m),
            None => self.notice(true, &format!("Unknown parameter {id}")),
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

    /// The load tracker's clock at sim time `now`: the sim's, or one of its own ahead of it.
    fn tracker_time_s(&self, now: f64) -> f64 {
        now + self.config.load_tracker_clock_offset_s
    }

    fn load_tracker(&mut self, now: f64) {
        let component = self.config.load_tracker_component;
        if now + 1e-9 >= self.tracker_heartbeat_next_s {
            self.tracker_heartbeat_next_s += 1.0;
            let hb = HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_GENERIC,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            };
            self.send(None, component, &MavMessage::HEARTBEAT(hb));
        }
        if now + 1e-9 < self.tracker_next_s {
            return;
        }
        self.tracker_next_s += 1.0 / self.config.load_tracker_rate_hz;
        if self
            .config
            .load_tracker_dropouts
            .iter()
            .any(|d| now >= d.start_s && now < d.end_s)
        {
            return;
        }
        let offset_s = self.config.load_tracker_clock_offset_s;
        let Some(odometry) = load_tracker_odometry(&mut self.vehicle, &self.config, now, offset_s)
        else {
            return;
        };
        self.send(None, component, &MavMessage::ODOMETRY(odometry));
    }

    fn log_truth(&mut self) {
        let Some(tx) = &self.log else { return };
        let mode = format!("{:?}", self.vehicle.autopilot.mode()).to_lowercase();
        // A full queue means the disk cannot keep up; the row is dropped rather than stall the sim.
        let _ = tx.try_send(self.vehicle.truth_row(&mode));
    }

    /// A telemetry message by id, from the vehicle's (noisy) estimate.
    fn telemetry(&mut self, id: u32) -> Option<MavMessage> {
        let now = self.vehicle.time_s();
        let time_boot_ms = (now * 1e3) as u32;
        let (est, attitude, rates) = self.vehicle.measured_vehicle();
        let (roll, pitch, yaw) = attitude.euler_angles();
        let ap = &self.vehicle.autopilot;
        let (p, v) = (est.position_ned_m, est.velocity_ned_mps);
        Some(match id {
            CURRENT_MODE => {
                let custom_mode = modes::custom_mode(self.config.flavor, ap.mode());
                MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
                    standard_mode: MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
                    custom_mode,
                    intended_custom_mode: custom_mode,
                })
            }
            0 => {
                let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
                if ap.armed() {
                    base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                }
                let auto = matches!(
                    ap.mode(),
                    Mode::Hold | Mode::Takeoff | Mode::Land | Mode::Return
                );
                match self.config.flavor {
                    // PX4 (HEARTBEAT.hpp) sets AUTO and GUIDED in its auto modes, neither in OFFBOARD.
                    Flavor::Px4 if auto => {
                        base |= MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED
                            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
                    }
                    Flavor::Ardupilot if ap.mode() == Mode::External => {
                        base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
                    }
                    _ => {}
                }
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: modes::custom_mode(self.config.flavor, ap.mode()),
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot: match self.config.flavor {
                        Flavor::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                        Flavor::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    },
                    base_mode: base,
                    system_status: if ap.failsafe() {
                        MavState::MAV_STATE_CRITICAL
                    } else if ap.armed() {
                        MavState::MAV_STATE_ACTIVE
                    } else {
                        MavState::MAV_STATE_STANDBY
                    },
                    mavlink_version: 3,
                })
            }
            1 => {
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    voltage_battery: 16_200,
                    current_battery: -1,
                    battery_remaining: 100,
                    ..Default::default()
                })
            }
            30 => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: rates.x as f32,
                pitchspeed: rates.y as f32,
                yawspeed: rates.z as f32,
            }),
            31 => {
                let q = attitude.quaternion();
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms,
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: rates.x as f32,
                    pitchspeed: rates.y as f32,
                    yawspeed: rates.z as f32,
                    ..Default::default()
                })
            }
            32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                vx: v.x as f32,
                vy: v.y as f32,
                vz: v.z as f32,
            }),
            33 => {
                let (lat, lon, alt_mm) = self.global(&p);
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat,
                    lon,
                    alt: alt_mm,
                    relative_alt: (-p.z * 1e3) as i32,
                    vx: (v.x * 100.0) as i16,
                    vy: (v.y * 100.0) as i16,
                    vz: (v.z * 100.0) as i16,
                    hdg: ((yaw.to_degrees().rem_euclid(360.0)) * 100.0) as u16,
                })
            }
            242 => {
                let (lat, lon, alt) = self.global(&Vec3::zeros());
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: lat,
                    longitude: lon,
                    altitude: alt,
                    q: [1.0, 0.0, 0.0, 0.0],
                    time_usec: (now * 1e6) as u64,
                    ..Default::default()
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
                landed_state: match ap.landed_state() {
                    LandedState::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                    LandedState::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
                    LandedState::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                    LandedState::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
                },
            }),
            331 => {
                // As PX4's ODOMETRY stream: velocity in the local NED frame, rates in the body's.
                let q = attitude.quaternion();
                MavMessage::ODOMETRY(ODOMETRY_DATA {
                    time_usec: (now * 1e6) as u64,
                    x: p.x as f32,
                    y: p.y as f32,
                    z: p.z as f32,
                    q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                    vx: v.x as f32,
                    vy: v.y as f32,
                    vz: v.z as f32,
                    rollspeed: rates.x as f32,
                    pitchspeed: rates.y as f32,
                    yawspeed: rates.z as f32,
                    frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    child_frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_AUTOPILOT,
                    quality: 100,
                    ..Default::default()
                })
            }
            _ => return None,
        })
    }

    /// Latitude, longitude (1e-7 deg) and altitude AMSL (mm) of a local NED point, flat-earth about home.
    fn global(&self, p: &Vec3) -> (i32, i32, i32) {
        const EARTH_RADIUS_M: f64 = 6_371_000.0;
        let h = self.config.home;
        let lat = h.latitude_deg + (p.x / EARTH_RADIUS_M).to_degrees();
        let lon = h.longitude_deg
            + (p.y / (EARTH_RADIUS_M * h.latitude_deg.to_radians().cos())).to_degrees();
        (
            (lat * 1e7) as i32,
            (lon * 1e7) as i32,
            ((h.altitude_m - p.z) * 1e3) as i32,
        )
    }
}
