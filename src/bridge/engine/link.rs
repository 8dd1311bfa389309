//! The engine's link with the autopilot: finding it (its HEARTBEAT and PX4's CURRENT_MODE, read
//! for the engagement machine), the bridge's own HEARTBEAT, the stream requests (one at a time,
//! again until answered, and again every few seconds for an autopilot that rebooted), whether the
//! requested streams come, TIMESYNC both ways, and who on the wire is addressed as the bridge.
//!
//! It owns the link's timers and the stream requests; it makes messages and the engine sends them.

use super::super::config::BridgeConfig;
use super::super::engagement::Event;
use super::super::state::{Peer, StateTracker};
use super::super::stream_requests::{self, Request, StreamRequests, Trouble};
use crate::wire::modes::{copter, px4};
use crate::wire::{dialect::*, MavMessage};
use mavlink::{MavHeader, Message};

/// How often the bridge measures the autopilot's (and an own-clock tracker's) clock, wall s.
const TIMESYNC_PERIOD_S: f64 = 0.2;

/// How often the stream requests are asked again once answered (an autopilot that rebooted), wall s.
const STREAM_REQUEST_PERIOD_S: f64 = 2.0;

/// A requested stream silent for this long (wall s, after the autopilot was found) is reported.
const STREAM_MISSING_S: f64 = 3.0;

/// Whether `(target_system, target_component)` addresses the bridge, which speaks as component
/// `component_id` of the autopilot's system: exactly, or by MAVLink's broadcast (0 for all
/// systems, 0 for all components of a system). A MAVLink 1 COMMAND_ACK, or one from a sender that
/// leaves its extension fields out, carries zeros: a broadcast.
pub(super) fn addressed_to_bridge(config: &BridgeConfig, system: u8, component: u8) -> bool {
    (system == 0 || system == config.autopilot_system)
        && (component == 0 || component == config.component_id)
}

/// With a key set, what changes the bridge must be signed: PARAM_SET, commands and position
/// targets addressed to it.
/// Reading parameters stays open, as it is on a signed ArduPilot.
pub(super) fn needs_signature(config: &BridgeConfig, message: &MavMessage) -> bool {
    let ours = |system: u8, component: u8| {
        (system == config.autopilot_system || system == 0) && component == config.component_id
    };
    match message {
        MavMessage::PARAM_SET(p) => ours(p.target_system, p.target_component),
        MavMessage::COMMAND_LONG(c) => ours(c.target_system, c.target_component),
        MavMessage::COMMAND_INT(c) => ours(c.target_system, c.target_component),
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(t) => ours(t.target_system, t.target_component),
        _ => false,
    }
}

/// The engagement machine's reading of an autopilot's HEARTBEAT: ArduPilot's, or PX4's, and
/// whether it flies the bridge's mode (ArduCopter's GUIDED, PX4's OFFBOARD).
pub(super) fn heartbeat_event(hb: &HEARTBEAT_DATA) -> Event {
    let ardupilot = hb.autopilot == MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA;
    let external = if ardupilot {
        hb.custom_mode == copter::GUIDED
    } else {
        px4::is_offboard(hb.custom_mode)
    };
    Event::Heartbeat {
        ardupilot,
        armed: hb
            .base_mode
            .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED),
        external,
    }
}

/// The engagement machine's reading of PX4's CURRENT_MODE, which comes at each change of mode,
/// between two HEARTBEATs.
pub(super) fn current_mode_event(c: &CURRENT_MODE_DATA) -> Event {
    Event::CurrentMode {
        external: px4::is_offboard(c.custom_mode),
    }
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

/// What became of a TIMESYNC received.
#[derive(Debug)]
pub(super) enum Timesync {
    /// A request: the answer, addressed to the requester, goes back on the link it came in on.
    Answer(TIMESYNC_DATA),
    /// An answer to the bridge's request (taken or not by the peer's clock), or from no peer.
    Handled,
    /// Addressed to another system or component: dropped.
    NotOurs,
}

/// The link's timers, its stream requests and its watch on the streams.
#[derive(Debug, Default)]
pub(super) struct Link {
    next_heartbeat_s: f64,
    next_request_s: f64,
    /// The stream requests, one at a time until each is answered.
    stream_requests: StreamRequests,
    next_timesync_s: f64,
    streams: StreamWatch,
}

impl Link {
    /// The bridge's HEARTBEAT, at 1 Hz from `wall_s` on.
    pub fn heartbeat_due(&mut self, wall_s: f64) -> Option<MavMessage> {
        if wall_s < self.next_heartbeat_s {
            return None;
        }
        self.next_heartbeat_s = wall_s + 1.0;
        Some(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            system_status: MavState::MAV_STATE_ACTIVE,
            mavlink_version: 3,
            ..Default::default()
        }))
    }

    /// A stream request that timed out: what went wrong, and the request to send next.
    pub fn poll_requests(&mut self, wall_s: f64, config: &BridgeConfig) -> Option<MavMessage> {
        let (trouble, next) = self.stream_requests.poll(wall_s);
        stream_request_step(trouble, next, config)
    }

    /// Whether a new round of stream requests is due, for an autopilot seen (`autopilot_seen`). The
    /// periodic round waits for the last to end: an autopilot that never answers still gets every
    /// request.
    pub fn round_due(&self, wall_s: f64, autopilot_seen: bool) -> bool {
        autopilot_seen && wall_s >= self.next_request_s && self.stream_requests.pending() == 0
    }

    /// A new round of stream requests ([`StreamRequests`]): the vehicle's state at
    /// `vehicle_odometry_hz`, HEARTBEAT (and PX4's CURRENT_MODE) at `heartbeat_hz` and
    /// EXTENDED_SYS_STATE at 10 Hz. Returns the first request.
    pub fn request_streams(
        &mut self,
        wall_s: f64,
        ardupilot: bool,
        config: &BridgeConfig,
    ) -> Option<MavMessage> {
        self.next_request_s = wall_s + STREAM_REQUEST_PERIOD_S;
        let request = |message_id: u32, hz: f64| Request {
            message_id,
            interval_us: (1e6 / hz) as f32,
        };
        // ArduPilot has no ODOMETRY stream: ATTITUDE_QUATERNION (31) and LOCAL_POSITION_NED (32).
        let vehicle: &[u32] = if ardupilot { &[31, 32] } else { &[331] };
        // PX4's HEARTBEAT stays at 1 Hz whatever is asked; its CURRENT_MODE comes at each change.
        let mode: &[u32] = if ardupilot { &[0] } else { &[0, 436] };
        let requests: Vec<Request> = vehicle
            .iter()
            .map(|&id| request(id, config.vehicle_odometry_hz))
            .chain(mode.iter().map(|&id| request(id, config.heartbeat_hz)))
            .chain([request(245, 10.0)])
            .collect();
        let first = self.stream_requests.start(requests, wall_s);
        stream_request_step(None, first, config)
    }

    /// The autopilot's COMMAND_ACK `a`, at `wall_s`: one for the bridge answers a stream request
    /// (and returns the next); one addressed to another system or component is `Err`.
    pub fn command_ack(
        &mut self,
        a: &COMMAND_ACK_DATA,
        wall_s: f64,
        config: &BridgeConfig,
    ) -> Result<Option<MavMessage>, NotOurs> {
        if !addressed_to_bridge(config, a.target_system, a.target_component) {
            return Err(NotOurs);
        }
        if a.command != MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL {
            return Ok(None);
        }
        let (trouble, next) = self.stream_requests.answered(a.result, wall_s);
        Ok(stream_request_step(trouble, next, config))
    }

    /// The TIMESYNC requests due at `wall_s` once the autopilot is seen: (to the autopilot, to the
    /// load tracker where its clock is its own).
    pub fn timesync_due(
        &mut self,
        wall_s: f64,
        autopilot_seen: bool,
        tracker: &mut StateTracker,
        config: &BridgeConfig,
    ) -> (Option<MavMessage>, Option<MavMessage>) {
        if !autopilot_seen || wall_s < self.next_timesync_s {
            return (None, None);
        }
        self.next_timesync_s = wall_s + TIMESYNC_PERIOD_S;
        let mut request = |peer, component| {
            let ts1 = tracker.timesync_request(peer, wall_s)?;
            Some(timesync_request(ts1, config.autopilot_system, component))
        };
        (
            request(Peer::Autopilot, config.autopilot_component),
            request(Peer::LoadTracker, config.load_tracker_component),
        )
    }

    /// TIMESYNC `t` from `header` at `wall_s`: a request from anyone is answered with the bridge's
    /// clock, as every MAVLink component with a clock should, and the answer is addressed to the
    /// requester; a reply to the bridge's own request measures that peer's clock. Either is taken
    /// only addressed to the bridge or broadcast.
    pub fn timesync_received(
        &self,
        header: &MavHeader,
        t: &TIMESYNC_DATA,
        peer: Option<Peer>,
        tracker: &mut StateTracker,
        wall_s: f64,
        config: &BridgeConfig,
    ) -> Timesync {
        if !addressed_to_bridge(config, t.target_system, t.target_component) {
            return Timesync::NotOurs;
        }
        if t.tc1 == 0 {
            return Timesync::Answer(TIMESYNC_DATA {
                tc1: (wall_s * 1e9) as i64,
                ts1: t.ts1,
                // A system id beyond a `u8` (the header allows one) fits no target field: broadcast.
                target_system: u8::try_from(header.system_id).unwrap_or(0),
                target_component: header.component_id,
            });
        }
        let Some(peer) = peer else {
            return Timesync::Handled;
        };
        if tracker.timesync_reply(peer, t.tc1, t.ts1, wall_s) {
            let clock = tracker.autopilot_clock();
            tracing::info!(
                ?peer,
                autopilot_rate = clock.rate(),
                rtt_us = clock.last_rtt_s().map(|r| (r * 1e6).round()),
                "clock synchronized (TIMESYNC)"
            );
        }
        Timesync::Handled
    }

    /// The autopilot's HEARTBEAT came at `wall_s`: the streams are watched from the first on.
    pub fn autopilot_heard(&mut self, wall_s: f64) {
        self.streams.autopilot_seen_s.get_or_insert(wall_s);
    }

    /// A vehicle state was taken at `wall_s`.
    pub fn vehicle_came(&mut self, wall_s: f64) {
        self.streams.vehicle_s = Some(wall_s);
        if std::mem::take(&mut self.streams.vehicle_missing_said) {
            tracing::info!("the autopilot's vehicle state is coming");
        }
    }

    /// A load state was taken at `wall_s`.
    pub fn load_came(&mut self, wall_s: f64) {
        self.streams.load_s = Some(wall_s);
        if std::mem::take(&mut self.streams.load_missing_said) {
            tracing::info!("the load tracker's ODOMETRY is coming");
        }
    }

    /// Says clearly, once per silence, when the vehicle's or the load's ODOMETRY does not come:
    /// the log's line here, and the STATUSTEXTs' texts returned.
    pub fn check_streams(&mut self, wall_s: f64, config: &BridgeConfig) -> Vec<&'static str> {
        let mut said = Vec::new();
        let Some(found) = self.streams.autopilot_seen_s else {
            return said;
        };
        let silent = |last: Option<f64>| wall_s - last.unwrap_or(found) > STREAM_MISSING_S;
        let w = self.streams;
        if silent(w.vehicle_s) && !w.vehicle_missing_said {
            self.streams.vehicle_missing_said = true;
            said.push("SL: no vehicle state");
            tracing::error!(
                "no vehicle state from the autopilot ({}, {}) for {STREAM_MISSING_S} s, though requested at {} Hz (ODOMETRY; ArduPilot: LOCAL_POSITION_NED and ATTITUDE_QUATERNION): check its MAVLink link (PX4 MAV_x_MODE Onboard, ArduPilot SRx rates, EKF origin)",
                config.autopilot_system, config.autopilot_component, config.vehicle_odometry_hz
            );
        }
        if silent(w.load_s) && !w.load_missing_said {
            self.streams.load_missing_said = true;
            said.push("SL: no load ODOMETRY");
            tracing::error!(
                "no load ODOMETRY from component {} for {STREAM_MISSING_S} s: is the load tracker running, on this link or on load_link?",
                config.load_tracker_component
            );
        }
        said
    }
}

/// A message addressed to another system or component.
#[derive(Debug, Clone, Copy)]
pub(super) struct NotOurs;

/// A TIMESYNC request (`tc1 = 0`) to component `component` of system `system`.
fn timesync_request(ts1: i64, system: u8, component: u8) -> MavMessage {
    MavMessage::TIMESYNC(TIMESYNC_DATA {
        tc1: 0,
        ts1,
        target_system: system,
        target_component: component,
    })
}

/// Says what went wrong with a stream request, and makes the next one.
fn stream_request_step(
    trouble: Option<Trouble>,
    next: Option<Request>,
    config: &BridgeConfig,
) -> Option<MavMessage> {
    let name = |id: u32| MavMessage::default_message_from_id(id).map_or("?", |m| m.message_name());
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
    next.map(|r| {
        crate::wire::command_long(
            config.autopilot_system,
            config.autopilot_component,
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            [r.message_id as f32, r.interval_us, 0.0, 0.0, 0.0, 0.0, 0.0],
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup() -> (BridgeConfig, StateTracker, Link) {
        let config = BridgeConfig::built_in(false);
        let tracker = StateTracker::new(config.load_clock, config.autopilot_clock);
        (config, tracker, Link::default())
    }

    fn timesync(tc1: i64, ts1: i64, target_system: u8, target_component: u8) -> TIMESYNC_DATA {
        TIMESYNC_DATA {
            tc1,
            ts1,
            target_system,
            target_component,
        }
    }

    /// The bridge's request to the autopilot at `wall_s`: its `ts1`.
    fn request(
        link: &mut Link,
        tracker: &mut StateTracker,
        config: &BridgeConfig,
        wall_s: f64,
    ) -> i64 {
        let (Some(MavMessage::TIMESYNC(r)), None) =
            link.timesync_due(wall_s, true, tracker, config)
        else {
            panic!("a TIMESYNC request to the autopilot alone is due at {wall_s}");
        };
        assert_eq!(r.tc1, 0);
        assert_eq!(
            (r.target_system, r.target_component),
            (config.autopilot_system, config.autopilot_component)
        );
        r.ts1
    }

    #[test]
    fn a_timesync_request_is_answered_to_its_requester_and_only_if_it_is_to_the_bridge() {
        let (config, mut tracker, link) = setup();
        let gcs = crate::wire::header(255, 190, 0);
        let us = (config.autopilot_system, config.component_id);
        // Broadcast, to the bridge's system, or to the bridge: answered, to the ground station.
        for (system, component) in [(0, 0), (us.0, 0), us] {
            let t = timesync(0, 42, system, component);
            let Timesync::Answer(a) =
                link.timesync_received(&gcs, &t, None, &mut tracker, 1.5, &config)
            else {
                panic!("a request to ({system}, {component}) is answered");
            };
            assert_eq!((a.tc1, a.ts1), (1_500_000_000, 42));
            assert_eq!((a.target_system, a.target_component), (255, 190));
        }
        // To the autopilot, or to another system: not the bridge's to answer.
        for (system, component) in [(us.0, config.autopilot_component), (us.0 + 1, us.1)] {
            let t = timesync(0, 42, system, component);
            assert!(matches!(
                link.timesync_received(&gcs, &t, None, &mut tracker, 1.5, &config),
                Timesync::NotOurs
            ));
        }
    }

    #[test]
    fn a_timesync_answer_is_taken_only_addressed_to_the_bridge_or_broadcast() {
        let (config, mut tracker, mut link) = setup();
        let autopilot = crate::wire::header(config.autopilot_system, config.autopilot_component, 0);
        let exchanges = |tracker: &StateTracker| tracker.autopilot_clock().exchanges();
        let peer = Some(Peer::Autopilot);
        let us = (config.autopilot_system, config.component_id);

        let ts1 = request(&mut link, &mut tracker, &config, 1.0);
        // The autopilot's answer to another component's request with the same stamp: not taken.
        for (system, component) in [(us.0, 190), (us.0 + 1, us.1)] {
            let t = timesync(7_000_000_000, ts1, system, component);
            assert!(matches!(
                link.timesync_received(&autopilot, &t, peer, &mut tracker, 1.01, &config),
                Timesync::NotOurs
            ));
        }
        assert_eq!(exchanges(&tracker), 0);
        // To the bridge: taken.
        let t = timesync(7_000_000_000, ts1, us.0, us.1);
        assert!(matches!(
            link.timesync_received(&autopilot, &t, peer, &mut tracker, 1.01, &config),
            Timesync::Handled
        ));
        assert_eq!(exchanges(&tracker), 1);
        // A MAVLink 1 style answer, its targets zero: taken.
        let ts1 = request(&mut link, &mut tracker, &config, 1.2);
        let t = timesync(7_200_000_000, ts1, 0, 0);
        assert!(matches!(
            link.timesync_received(&autopilot, &t, peer, &mut tracker, 1.21, &config),
            Timesync::Handled
        ));
        assert_eq!(exchanges(&tracker), 2);
    }

    #[test]
    fn a_command_ack_to_another_system_or_component_is_not_the_bridges() {
        let (config, _, mut link) = setup();
        let first = link.request_streams(0.0, false, &config);
        assert!(first.is_some());
        let ack = |target_system, target_component| COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            result: MavResult::MAV_RESULT_ACCEPTED,
            target_system,
            target_component,
            ..Default::default()
        };
        let us = (config.autopilot_system, config.component_id);
        for (system, component) in [(us.0, 190), (us.0 + 1, us.1), (255, 0)] {
            assert!(link
                .command_ack(&ack(system, component), 0.01, &config)
                .is_err());
        }
        // Still waiting for the first answer; a broadcast one (MAVLink 1) is taken.
        assert_eq!(link.stream_requests.pending(), 4);
        let next = link.command_ack(&ack(0, 0), 0.02, &config).unwrap();
        assert!(matches!(next, Some(MavMessage::COMMAND_LONG(_))));
        assert_eq!(link.stream_requests.pending(), 3);
    }
}
