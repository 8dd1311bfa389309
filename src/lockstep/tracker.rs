//! The load tracker of a firmware flight: a device of its own on a UDP link to the companion
//! (ODOMETRY of the load, HEARTBEAT, pushes by MAV_CMD_USER_1), and the companion gate.

use super::{PhysicsError, PhysicsOptions, PhysicsReport, Shared, COMPANION_GONE};
use crate::sitl_server::config::SitlConfig;
use crate::sitl_server::server::PUSH_COMMAND;
use crate::sitl_server::tracker_odometry::load_tracker_odometry;
use crate::sitl_server::vehicle::SimVehicle;
use crate::wire::{self, dialect::*, MavMessage};
use slungload_sitl::Vec3;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// The load tracker: ODOMETRY of the load at its rate, each followed by a TIMESYNC request for the
/// companion gate, HEARTBEAT at 1 Hz, and pushes by MAV_CMD_USER_1 (as `slungload push` sends) on
/// its own UDP socket.
pub(crate) struct Tracker {
    socket: UdpSocket,
    to: SocketAddr,
    system: u8,
    component: u8,
    sequence: u8,
    next_s: f64,
    heartbeat_next_s: f64,
    period_s: f64,
    sent: u64,
    max_lead_s: Option<f64>,
    /// Stamp of the newest sample sent, and of the newest the companion answered (tracker clock),
    /// ns as the TIMESYNC carries it.
    last_sent_ns: Option<i64>,
    answered_ns: Option<i64>,
    /// When the companion last answered.
    answered_at: Option<Instant>,
    waits: u64,
    wait_s: f64,
}

impl Tracker {
    /// The tracker of `options`, on its own socket.
    pub(crate) fn bind(options: &PhysicsOptions) -> Result<Self, PhysicsError> {
        let socket = UdpSocket::bind(options.tracker_bind)
            .map_err(PhysicsError::socket("load tracker socket"))?;
        socket
            .set_nonblocking(true)
            .map_err(PhysicsError::socket("load tracker socket"))?;
        Ok(Self {
            socket,
            to: options.tracker_to,
            system: options.sitl.system_id(),
            component: options.sitl.load_tracker_component,
            sequence: 0,
            next_s: 0.0,
            heartbeat_next_s: 0.0,
            period_s: 1.0 / options.sitl.load_tracker_rate_hz,
            sent: 0,
            max_lead_s: options.max_companion_lead_s,
            last_sent_ns: None,
            answered_ns: None,
            answered_at: None,
            waits: 0,
            wait_s: 0.0,
        })
    }

    /// Writes the tracker's figures into `report`.
    pub(crate) fn report(&self, report: &mut PhysicsReport) {
        report.tracker_samples = self.sent;
        report.companion_waits = self.waits;
        report.companion_wait_s = self.wait_s;
    }

    fn send(&mut self, to: SocketAddr, message: &MavMessage) {
        self.sequence = self.sequence.wrapping_add(1);
        let bytes = wire::encode(
            &wire::header(self.system, self.component, self.sequence),
            message,
        );
        // A full socket buffer drops one sample; the next one follows within a period.
        let _ = self.socket.send_to(&bytes, to);
    }

    /// Sends what is due at the vehicle's time and takes what arrived. The stamps are on the
    /// firmware's clock (the physics time plus `shared`'s clock offset).
    pub(crate) fn step(&mut self, vehicle: &mut SimVehicle, config: &SitlConfig, shared: &Shared) {
        let clock_offset_s = shared.clock_offset_s();
        let now = vehicle.time_s();
        if now + 1e-9 >= self.heartbeat_next_s {
            self.heartbeat_next_s += 1.0;
            let hb = HEARTBEAT_DATA {
                mavtype: MavType::MAV_TYPE_GENERIC,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
                ..Default::default()
            };
            self.send(self.to, &MavMessage::HEARTBEAT(hb));
        }
        if now + 1e-9 >= self.next_s {
            self.next_s += self.period_s;
            let dropped = shared.tracker_silent.load(Ordering::Relaxed)
                || config
                    .load_tracker_dropouts
                    .iter()
                    .any(|d| now >= d.start_s && now < d.end_s);
            let sample = (!dropped)
                .then(|| load_tracker_odometry(vehicle, config, now, clock_offset_s))
                .flatten();
            if let Some(mut odometry) = sample {
                if let Some(offset) = shared.tracker_offset_ned_m.lock().ok().and_then(|o| *o) {
                    // In the sample's own frame: the tracker is wrong by this much.
                    odometry.x += offset.x as f32;
                    odometry.y += offset.y as f32;
                    odometry.z += offset.z as f32;
                }
                if shared.tracker_nan_once.swap(false, Ordering::Relaxed) {
                    (odometry.x, odometry.vx) = (f32::NAN, f32::NAN);
                }
                let stamp_ns = odometry.time_usec as i64 * 1000;
                self.send(self.to, &MavMessage::ODOMETRY(odometry));
                self.sent += 1;
                if self.max_lead_s.is_some() {
                    // Answered once the companion has read the sample before it.
                    let request = TIMESYNC_DATA {
                        tc1: 0,
                        ts1: stamp_ns,
                        target_system: self.system,
                        target_component: 0,
                    };
                    self.send(self.to, &MavMessage::TIMESYNC(request));
                    self.last_sent_ns = Some(stamp_ns);
                }
            }
        }
        self.take_incoming(vehicle, shared);
    }

    /// Holds the physics while the companion has not answered the samples sent more than the lead
    /// ago: returns once it has, or once it is gone ([`COMPANION_GONE`]), or when `stop` is set.
    pub(crate) fn wait_for_companion(&mut self, vehicle: &mut SimVehicle, shared: &Shared) {
        let stop = &shared.stop;
        let Some(lead) = self.max_lead_s else {
            return;
        };
        let lead_ns = (lead * 1e9) as i64;
        let behind = |t: &Self| match (t.last_sent_ns, t.answered_ns) {
            (Some(sent), Some(answered)) => sent - answered > lead_ns,
            _ => false,
        };
        if !behind(self) {
            return;
        }
        let started = Instant::now();
        let mut waited = false;
        while behind(self) && !stop.load(Ordering::Relaxed) {
            if self
                .answered_at
                .is_none_or(|at| at.elapsed() > COMPANION_GONE)
            {
                break;
            }
            waited = true;
            std::thread::sleep(Duration::from_micros(100));
            self.take_incoming(vehicle, shared);
        }
        if waited {
            self.waits += 1;
            self.wait_s += started.elapsed().as_secs_f64();
        }
    }

    /// Pushes (answered with COMMAND_ACK) and the companion's TIMESYNC answers.
    fn take_incoming(&mut self, vehicle: &mut SimVehicle, shared: &Shared) {
        let mut buf = [0u8; 2048];
        while let Ok((n, from)) = self.socket.recv_from(&mut buf) {
            for frame in wire::decode(&buf[..n]).frames {
                match frame.message {
                    // A request: the tracker's clock now, as a motion-capture PC answers.
                    MavMessage::TIMESYNC(t) if t.tc1 == 0 => {
                        let now_s = vehicle.time_s() + shared.clock_offset_s();
                        let answer = TIMESYNC_DATA {
                            tc1: (now_s * 1e9).round() as i64,
                            ts1: t.ts1,
                            target_system: u8::try_from(frame.header.system_id).unwrap_or(0),
                            target_component: frame.header.component_id,
                        };
                        self.send(from, &MavMessage::TIMESYNC(answer));
                    }
                    MavMessage::TIMESYNC(t) => {
                        if self.answered_ns.is_none_or(|a| t.ts1 > a) {
                            self.answered_ns = Some(t.ts1);
                        }
                        self.answered_at = Some(Instant::now());
                    }
                    MavMessage::COMMAND_LONG(c)
                        if c.target_system == self.system
                            && c.target_component == self.component
                            && c.command == PUSH_COMMAND =>
                    {
                        let force = Vec3::new(c.param1.into(), c.param2.into(), c.param3.into());
                        let ok = force.iter().all(|x| x.is_finite()) && c.param4.is_finite();
                        if ok {
                            vehicle.push_load(force, c.param4.into());
                            tracing::info!(?force, duration_s = c.param4, "push on the load");
                        }
                        let ack = COMMAND_ACK_DATA {
                            command: c.command,
                            result: if ok {
                                MavResult::MAV_RESULT_ACCEPTED
                            } else {
                                MavResult::MAV_RESULT_DENIED
                            },
                            ..Default::default()
                        };
                        self.send(from, &MavMessage::COMMAND_ACK(ack));
                    }
                    _ => {}
                }
            }
        }
    }
}
