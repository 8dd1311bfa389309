//! Mutations: of datagrams (bytes, frames re-checksummed, fields, sequences) and of config texts.
//!
//! A mutation that changes a frame's content re-computes its CRC, so that it gets past the parser
//! and reaches the bridge's logic; the byte-level ones test the parser itself.
//!
//! It runs past 600 lines because every mutation is a small function beside its siblings, one list
//! that the fuzzer draws from; split, the list would be read across files.

use crate::bridge::tuning;
use crate::wire::modes::{copter, px4};
use crate::wire::{self, dialect::*, MavMessage};
use mavlink::{MavHeader, MavlinkVersion, Message};
use rand::seq::SliceRandom;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Every kind of mutation, for the report's counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Mutation {
    /// Flipped bits anywhere in the datagram.
    BitFlip,
    /// Random bytes inserted.
    ByteInsert,
    /// Bytes deleted.
    ByteDelete,
    /// The datagram cut short (a truncated frame).
    Truncate,
    /// The head of one datagram joined to the tail of another.
    Splice,
    /// Two datagrams in one.
    Concat,
    /// A datagram of random bytes.
    Noise,
    /// A 4-byte payload field overwritten with NaN, infinity, a huge or tiny float; re-CRC'd.
    FloatField,
    /// Payload bytes overwritten with extreme integers or random enum values; re-CRC'd.
    IntField,
    /// The sender's system or component id changed; re-CRC'd.
    Ids,
    /// The payload sent under another message id; re-CRC'd.
    MessageId,
    /// The payload lengthened or shortened; re-CRC'd.
    PayloadLength,
    /// The frame re-sent as MAVLink 1.
    MavlinkV1,
    /// An ODOMETRY's time stamp repeated, stepped back, zeroed or made huge.
    Timestamp,
    /// An ODOMETRY's attitude or a state field made non-unit, zero or non-finite.
    State,
    /// A HEARTBEAT's flavour, mode, arming or status changed.
    Heartbeat,
    /// A frame addressed to the bridge: parameters, commands, position targets, time sync, or any
    /// message with a random payload.
    Inject,
    /// A datagram delivered twice.
    Duplicate,
    /// Two datagrams swapped.
    Reorder,
    /// An older datagram from elsewhere in the recording delivered again.
    Replay,
    /// A datagram lost.
    Drop,
    /// The wall clock jumps forward (a stalled companion).
    WallJump,
}

impl Mutation {
    /// Its name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Mutation::BitFlip => "bit_flip",
            Mutation::ByteInsert => "byte_insert",
            Mutation::ByteDelete => "byte_delete",
            Mutation::Truncate => "truncate",
            Mutation::Splice => "splice",
            Mutation::Concat => "concat",
            Mutation::Noise => "noise",
            Mutation::FloatField => "float_field",
            Mutation::IntField => "int_field",
            Mutation::Ids => "ids",
            Mutation::MessageId => "message_id",
            Mutation::PayloadLength => "payload_length",
            Mutation::MavlinkV1 => "mavlink_v1",
            Mutation::Timestamp => "timestamp",
            Mutation::State => "state",
            Mutation::Heartbeat => "heartbeat",
            Mutation::Inject => "inject",
            Mutation::Duplicate => "duplicate",
            Mutation::Reorder => "reorder",
            Mutation::Replay => "replay",
            Mutation::Drop => "drop",
            Mutation::WallJump => "wall_jump",
        }
    }
}

/// Floats that break arithmetic: NaN (two payloads), infinities, extremes, subnormals, signed zero.
const NASTY_F32: [f32; 14] = [
    f32::NAN,
    -f32::NAN,
    f32::INFINITY,
    f32::NEG_INFINITY,
    f32::MAX,
    f32::MIN,
    1e30,
    -1e30,
    1e-40,
    -0.0,
    0.0,
    1.0,
    -1.0,
    1e6,
];

fn nasty_f32(rng: &mut ChaCha8Rng) -> f32 {
    if rng.gen_bool(0.2) {
        f32::from_bits(rng.gen())
    } else {
        *NASTY_F32.choose(rng).expect("not empty")
    }
}

/// One frame in a form whose bytes can be changed and re-checksummed.
#[derive(Debug, Clone)]
struct RawFrame {
    v1: bool,
    sequence: u8,
    system_id: u8,
    component_id: u8,
    message_id: u32,
    payload: Vec<u8>,
}

impl RawFrame {
    fn of(header: &MavHeader, message: &MavMessage, v1: bool) -> Self {
        let mut payload = [0u8; 255];
        let version = if v1 {
            MavlinkVersion::V1
        } else {
            MavlinkVersion::V2
        };
        let n = message.ser(version, &mut payload);
        RawFrame {
            v1,
            sequence: header.sequence,
            system_id: header.system_id as u8,
            component_id: header.component_id,
            message_id: message.message_id(),
            payload: payload[..n].to_vec(),
        }
    }

    /// The frame's bytes with a valid CRC for its message id.
    fn bytes(&self) -> Vec<u8> {
        let len = self.payload.len().min(255);
        let mut out = if self.v1 {
            vec![
                0xFE,
                len as u8,
                self.sequence,
                self.system_id,
                self.component_id,
                self.message_id as u8,
            ]
        } else {
            let id = self.message_id.to_le_bytes();
            vec![
                0xFD,
                len as u8,
                0,
                0,
                self.sequence,
                self.system_id,
                self.component_id,
                id[0],
                id[1],
                id[2],
            ]
        };
        out.extend_from_slice(&self.payload[..len]);
        let id = if self.v1 {
            self.message_id & 0xFF
        } else {
            self.message_id
        };
        let crc = mavlink::calculate_crc(&out[1..], MavMessage::extra_crc(id));
        out.extend_from_slice(&crc.to_le_bytes());
        out
    }
}

/// Message ids worth sending to the bridge with a random payload: those it reads, and a few it
/// should ignore.
const INTERESTING_IDS: [u32; 14] = [
    0,   // HEARTBEAT
    4,   // PING
    20,  // PARAM_REQUEST_READ
    21,  // PARAM_REQUEST_LIST
    22,  // PARAM_VALUE
    23,  // PARAM_SET
    76,  // COMMAND_LONG
    84,  // SET_POSITION_TARGET_LOCAL_NED
    82,  // SET_ATTITUDE_TARGET
    111, // TIMESYNC
    245, // EXTENDED_SYS_STATE
    253, // STATUSTEXT
    331, // ODOMETRY
    32,  // LOCAL_POSITION_NED
];

/// Frames addressed to the bridge at (system 1, `component`), as a GCS or an attacker would send.
fn injected(rng: &mut ChaCha8Rng, component: u8) -> MavMessage {
    let param = tuning::PARAMS[rng.gen_range(0..tuning::PARAMS.len())].0;
    let target_system = if rng.gen_bool(0.9) { 1 } else { rng.gen() };
    match rng.gen_range(0..7) {
        0 => MavMessage::PARAM_SET(PARAM_SET_DATA {
            param_value: if rng.gen_bool(0.5) {
                nasty_f32(rng)
            } else {
                rng.gen_range(-10.0..100.0)
            },
            target_system,
            target_component: component,
            param_id: param.into(),
            param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
        }),
        1 => MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
            param_index: rng.gen(),
            target_system,
            target_component: component,
            param_id: param.into(),
        }),
        2 => MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system,
            target_component: component,
        }),
        3 => MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
            param1: nasty_f32(rng),
            param2: nasty_f32(rng),
            command: *[
                crate::bridge::REARM_AUTO_ENGAGE,
                MavCmd::MAV_CMD_DO_SET_MODE,
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL,
            ]
            .choose(rng)
            .expect("not empty"),
            target_system,
            target_component: component,
            ..Default::default()
        }),
        4 => MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            time_boot_ms: rng.gen(),
            x: nasty_f32(rng),
            y: rng.gen_range(-5.0..5.0),
            z: nasty_f32(rng),
            vx: nasty_f32(rng),
            target_system,
            target_component: component,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            type_mask: PositionTargetTypemask::from_bits_truncate(rng.gen()),
            ..Default::default()
        }),
        5 => MavMessage::TIMESYNC(TIMESYNC_DATA {
            tc1: rng.gen(),
            ts1: rng.gen(),
            ..Default::default()
        }),
        _ => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
            vtol_state: MavVtolState::MAV_VTOL_STATE_UNDEFINED,
            landed_state: *[
                MavLandedState::MAV_LANDED_STATE_IN_AIR,
                MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                MavLandedState::MAV_LANDED_STATE_LANDING,
            ]
            .choose(rng)
            .expect("not empty"),
        }),
    }
}

/// A frame of a random interesting id with random payload bytes and a valid CRC.
fn random_frame(rng: &mut ChaCha8Rng) -> Vec<u8> {
    let len = rng.gen_range(0..=255usize);
    RawFrame {
        v1: false,
        sequence: rng.gen(),
        system_id: *[1u8, 1, 255, rng.gen()].choose(rng).expect("not empty"),
        component_id: *[1u8, 25, 191, 190, rng.gen()]
            .choose(rng)
            .expect("not empty"),
        message_id: *INTERESTING_IDS.choose(rng).expect("not empty"),
        payload: (0..len).map(|_| rng.gen()).collect(),
    }
    .bytes()
}

/// A mutated copy of one frame of `datagram`, keeping the others, or `None` if nothing parsed.
fn mutate_frame(
    datagram: &[u8],
    rng: &mut ChaCha8Rng,
    what: Mutation,
    own_component: u8,
) -> Option<Vec<u8>> {
    let frames = wire::decode(datagram).frames;
    if frames.is_empty() {
        return None;
    }
    let pick = rng.gen_range(0..frames.len());
    let mut out = Vec::new();
    for (i, f) in frames.iter().enumerate() {
        if i != pick {
            out.extend(wire::encode(&f.header, &f.message));
            continue;
        }
        let mut raw = RawFrame::of(&f.header, &f.message, false);
        match what {
            Mutation::FloatField => {
                let offset = 4 * rng.gen_range(0..=raw.payload.len().max(4) / 4);
                if raw.payload.len() < offset + 4 {
                    raw.payload.resize(offset + 4, 0);
                }
                raw.payload[offset..offset + 4].copy_from_slice(&nasty_f32(rng).to_le_bytes());
            }
            Mutation::IntField => {
                let n = raw.payload.len().max(1);
                let at = rng.gen_range(0..n);
                if raw.payload.len() <= at {
                    raw.payload.resize(at + 1, 0);
                }
                let width = (*[1usize, 2, 4, 8].choose(rng).expect("not empty"))
                    .min(raw.payload.len() - at);
                let value: u64 = *[0, u64::MAX, 1 << 63, rng.gen(), rng.gen_range(0..300)]
                    .choose(rng)
                    .expect("not empty");
                raw.payload[at..at + width].copy_from_slice(&value.to_le_bytes()[..width]);
            }
            Mutation::Ids => match rng.gen_range(0..3) {
                0 => raw.system_id = rng.gen(),
                1 => {
                    raw.component_id = *[1u8, 25, own_component, 0, 190, rng.gen()]
                        .choose(rng)
                        .expect("not empty")
                }
                _ => raw.sequence = rng.gen(),
            },
            Mutation::MessageId => {
                raw.message_id = if rng.gen_bool(0.7) {
                    *INTERESTING_IDS.choose(rng).expect("not empty")
                } else {
                    rng.gen_range(0..1 << 24)
                }
            }
            Mutation::PayloadLength => {
                let len = rng.gen_range(0..=255usize);
                raw.payload.resize(len, rng.gen());
            }
            Mutation::MavlinkV1 => raw = RawFrame::of(&f.header, &f.message, true),
            Mutation::Timestamp | Mutation::State | Mutation::Heartbeat => {
                let mut message = f.message.clone();
                typed(&mut message, rng, what);
                raw = RawFrame::of(&f.header, &message, false);
            }
            _ => {}
        }
        out.extend(raw.bytes());
    }
    Some(out)
}

/// Field changes with meaning: clocks that repeat or go back, attitudes that are not rotations,
/// modes that flip.
fn typed(message: &mut MavMessage, rng: &mut ChaCha8Rng, what: Mutation) {
    match (message, what) {
        (MavMessage::ODOMETRY(o), Mutation::Timestamp) => {
            o.time_usec = match rng.gen_range(0..6) {
                0 => 0,
                1 => u64::MAX,
                2 => o.time_usec.saturating_sub(rng.gen_range(1..20_000)),
                3 => o
                    .time_usec
                    .saturating_sub(rng.gen_range(1_000_000..100_000_000)),
                4 => o.time_usec.saturating_add(rng.gen_range(1..1u64 << 50)),
                _ => rng.gen(),
            }
        }
        (MavMessage::ODOMETRY(o), Mutation::State) => match rng.gen_range(0..6) {
            0 => o.q = [0.0; 4],
            1 => o.q.iter_mut().for_each(|x| *x *= 2.0),
            2 => o.q[rng.gen_range(0..4)] = nasty_f32(rng),
            3 => [&mut o.x, &mut o.y, &mut o.z][rng.gen_range(0..3)].clone_from(&nasty_f32(rng)),
            4 => [&mut o.vx, &mut o.vy, &mut o.vz][rng.gen_range(0..3)].clone_from(&nasty_f32(rng)),
            _ => {
                o.child_frame_id = *[
                    MavFrame::MAV_FRAME_BODY_FRD,
                    MavFrame::MAV_FRAME_LOCAL_NED,
                    MavFrame::MAV_FRAME_LOCAL_FRD,
                ]
                .choose(rng)
                .expect("not empty")
            }
        },
        (MavMessage::HEARTBEAT(h), _) => match rng.gen_range(0..4) {
            0 => {
                h.autopilot = *[
                    MavAutopilot::MAV_AUTOPILOT_PX4,
                    MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    MavAutopilot::MAV_AUTOPILOT_INVALID,
                ]
                .choose(rng)
                .expect("not empty")
            }
            1 => {
                h.custom_mode = *[
                    px4::OFFBOARD,
                    copter::GUIDED,
                    copter::STABILIZE,
                    px4::HOLD,
                    rng.gen(),
                ]
                .choose(rng)
                .expect("not empty")
            }
            2 => h.base_mode = MavModeFlag::from_bits_truncate(rng.gen()),
            _ => h.base_mode ^= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        },
        (MavMessage::PARAM_VALUE(p), _) => p.param_value = nasty_f32(rng),
        (MavMessage::EXTENDED_SYS_STATE(s), _) => {
            s.landed_state = MavLandedState::MAV_LANDED_STATE_IN_AIR
        }
        _ => {}
    }
}

/// Byte-level and frame-level mutations of one datagram, in place; `other` is a datagram from
/// elsewhere (for splices). Returns what was done.
pub fn mutate_datagram(
    bytes: &mut Vec<u8>,
    other: &[u8],
    rng: &mut ChaCha8Rng,
    own_component: u8,
) -> Mutation {
    use Mutation::*;
    const KINDS: [Mutation; 17] = [
        BitFlip,
        ByteInsert,
        ByteDelete,
        Truncate,
        Splice,
        Concat,
        Noise,
        FloatField,
        FloatField,
        IntField,
        Ids,
        MessageId,
        PayloadLength,
        MavlinkV1,
        Timestamp,
        State,
        Heartbeat,
    ];
    let what = *KINDS.choose(rng).expect("not empty");
    match what {
        BitFlip => {
            if !bytes.is_empty() {
                for _ in 0..rng.gen_range(1..=8) {
                    let i = rng.gen_range(0..bytes.len());
                    bytes[i] ^= 1 << rng.gen_range(0..8);
                }
            }
        }
        ByteInsert => {
            let at = rng.gen_range(0..=bytes.len());
            let n = rng.gen_range(1..=16);
            let new: Vec<u8> = (0..n).map(|_| rng.gen()).collect();
            bytes.splice(at..at, new);
        }
        ByteDelete => {
            if !bytes.is_empty() {
                let at = rng.gen_range(0..bytes.len());
                let n = rng.gen_range(1..=16).min(bytes.len() - at);
                bytes.drain(at..at + n);
            }
        }
        Truncate => {
            let n = rng.gen_range(0..=bytes.len());
            bytes.truncate(n);
        }
        Splice => {
            let a = rng.gen_range(0..=bytes.len());
            let b = rng.gen_range(0..=other.len());
            bytes.truncate(a);
            bytes.extend_from_slice(&other[b..]);
        }
        Concat => bytes.extend_from_slice(other),
        Noise => {
            let n = rng.gen_range(0..300);
            *bytes = (0..n).map(|_| rng.gen()).collect();
            // Sometimes behind a start marker, so that the parser tries to read a frame.
            if rng.gen_bool(0.5) && !bytes.is_empty() {
                bytes[0] = if rng.gen_bool(0.5) { 0xFD } else { 0xFE };
            }
        }
        _ => {
            if let Some(b) = mutate_frame(bytes, rng, what, own_component) {
                *bytes = b;
            } else {
                // Nothing parsed to change the fields of: send a random valid frame instead.
                *bytes = random_frame(rng);
                return Inject;
            }
        }
    }
    what
}

/// A frame for the bridge at component `own_component`: a structured message (parameters, commands,
/// targets, time sync) or any interesting message id with random payload, from a likely sender.
pub fn injected_datagram(rng: &mut ChaCha8Rng, own_component: u8) -> Vec<u8> {
    if rng.gen_bool(0.3) {
        return random_frame(rng);
    }
    let message = injected(rng, own_component);
    let header = wire::header(
        *[1u8, 255, rng.gen()].choose(rng).expect("not empty"),
        *[1u8, 25, 190, rng.gen()].choose(rng).expect("not empty"),
        rng.gen(),
    );
    wire::encode(&header, &message)
}

/// Values that break a config: NaN, infinities, extremes, wrong types.
const NASTY_VALUES: [&str; 22] = [
    "nan",
    "inf",
    "-inf",
    "1e308",
    "-1e308",
    "0",
    "-0.0",
    "1e-320",
    "-1",
    "99999999999999999999",
    "18446744073709551616",
    "255",
    "256",
    "-128",
    "true",
    "\"x\"",
    "\"\"",
    "[]",
    "{}",
    "[1, 2]",
    "0.5",
    "\"udpin:0.0.0.0:99999\"",
];

/// One to four changes to a TOML text: its bytes, its lines, its values.
pub fn mutate_config(text: &str, rng: &mut ChaCha8Rng) -> String {
    let mut text = text.to_string();
    for _ in 0..rng.gen_range(1..=4) {
        text = match rng.gen_range(0..7) {
            0 => {
                let mut bytes = text.into_bytes();
                if !bytes.is_empty() {
                    let i = rng.gen_range(0..bytes.len());
                    bytes[i] ^= 1 << rng.gen_range(0..8);
                }
                String::from_utf8_lossy(&bytes).into_owned()
            }
            1 | 2 => {
                // A value: the text after an `=` on some line, up to a comment.
                let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
                let candidates: Vec<usize> = (0..lines.len())
                    .filter(|&i| lines[i].contains('='))
                    .collect();
                if let Some(&i) = candidates.choose(rng) {
                    let key = lines[i].split('=').next().unwrap_or("").to_string();
                    let value = if rng.gen_bool(0.8) {
                        NASTY_VALUES.choose(rng).expect("not empty").to_string()
                    } else {
                        format!("{}", rng.gen::<f64>() * 10f64.powi(rng.gen_range(-5..6)))
                    };
                    lines[i] = format!("{key}= {value}");
                }
                lines.join("\n")
            }
            3 => {
                let mut lines: Vec<&str> = text.lines().collect();
                if !lines.is_empty() {
                    lines.remove(rng.gen_range(0..lines.len()));
                }
                lines.join("\n")
            }
            4 => {
                let mut lines: Vec<&str> = text.lines().collect();
                if !lines.is_empty() {
                    let i = rng.gen_range(0..lines.len());
                    lines.insert(rng.gen_range(0..=lines.len()), lines[i]);
                }
                lines.join("\n")
            }
            5 => {
                let cut = rng.gen_range(0..=text.len());
                let cut = (0..=cut)
                    .rev()
                    .find(|&c| text.is_char_boundary(c))
                    .unwrap_or(0);
                text[..cut].to_string()
            }
            _ => {
                let mut lines: Vec<&str> = text.lines().collect();
                if lines.len() > 1 {
                    let (a, b) = (rng.gen_range(0..lines.len()), rng.gen_range(0..lines.len()));
                    lines.swap(a, b);
                }
                lines.join("\n")
            }
        };
    }
    text
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn re_checksummed_frames_parse_and_bad_ones_do_not() {
        let header = wire::header(1, 1, 3);
        let message = MavMessage::HEARTBEAT(HEARTBEAT_DATA::default());
        for v1 in [false, true] {
            let raw = RawFrame::of(&header, &message, v1);
            let d = wire::decode(&raw.bytes());
            assert_eq!(d.frames.len(), 1, "v1 = {v1}");
            assert_eq!(d.frames[0].header.sequence, 3);
        }
        // A field mutation keeps the frame valid; a flipped CRC does not.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let odometry = wire::encode(&header, &MavMessage::ODOMETRY(ODOMETRY_DATA::default()));
        let mutated = mutate_frame(&odometry, &mut rng, Mutation::FloatField, 191).unwrap();
        let d = wire::decode(&mutated);
        assert_eq!(d.frames.len() + d.malformed, 1, "{d:?}");
        let mut broken = mutated.clone();
        *broken.last_mut().unwrap() ^= 0xFF;
        assert!(wire::decode(&broken).frames.is_empty());
    }

    #[test]
    fn mutations_are_deterministic_for_a_seed() {
        let datagram = wire::encode(
            &wire::header(1, 25, 0),
            &MavMessage::ODOMETRY(ODOMETRY_DATA::default()),
        );
        let run = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..50)
                .map(|_| {
                    let mut d = datagram.clone();
                    mutate_datagram(&mut d, &datagram, &mut rng, 191);
                    d
                })
                .collect::<Vec<_>>()
        };
        assert_eq!(run(7), run(7));
        assert_ne!(run(7), run(8));
    }
}
