//! MAVLink 2 on the wire, through the `mavlink` crate: datagrams to frames and back. No framing is
//! written here; this module only keeps parsing apart from sockets, and counts what it cannot parse.

pub mod modes;

use mavlink::error::MessageReadError;
use mavlink::{MAVLinkMessageRaw, MavHeader, MavlinkReader, MavlinkVersion, Message};

/// The common dialect's types, by their MAVLink names.
pub use mavlink::dialects::ardupilotmega as dialect;
pub use mavlink::dialects::ardupilotmega::MavMessage;

/// One parsed frame.
#[derive(Debug, Clone)]
pub struct Frame {
    /// Sender and sequence.
    pub header: MavHeader,
    /// The message.
    pub message: MavMessage,
    /// Whether it carried a MAVLink 2 signature. A connection set up with a key has checked it; a
    /// frame whose signature did not verify never gets this far.
    pub signed: bool,
}

impl Frame {
    /// An unsigned frame.
    pub fn unsigned(header: MavHeader, message: MavMessage) -> Self {
        Self {
            header,
            message,
            signed: false,
        }
    }

    /// Parses a raw frame whose CRC (and signature, if any) the reader has checked.
    pub fn from_raw(raw: &MAVLinkMessageRaw) -> Result<Self, mavlink::error::ParserError> {
        let message = MavMessage::parse(raw.version(), raw.message_id(), raw.payload())?;
        let signed = match raw {
            MAVLinkMessageRaw::V1(_) => false,
            MAVLinkMessageRaw::V2(m) => m.incompatibility_flags() & MAVLINK_IFLAG_SIGNED != 0,
        };
        Ok(Self {
            header: MavHeader {
                system_id: raw.system_id(),
                component_id: raw.component_id(),
                sequence: raw.sequence(),
            },
            message,
            signed,
        })
    }
}

/// MAVLink 2's incompatibility flag of a signed frame.
const MAVLINK_IFLAG_SIGNED: u8 = 0x01;

/// What a datagram held.
#[derive(Debug, Default)]
pub struct Decoded {
    /// Frames that parsed.
    pub frames: Vec<Frame>,
    /// Frames with a valid CRC but a payload that does not parse (a bad enum value, say).
    pub malformed: usize,
    /// Datagrams or tails with no valid frame at all (noise, a truncated or corrupted frame, or a
    /// message id this dialect does not know, whose CRC cannot be checked).
    pub garbage_bytes: usize,
}

/// Parses every MAVLink 1 or 2 frame in a datagram.
pub fn decode(datagram: &[u8]) -> Decoded {
    let mut out = Decoded::default();
    let mut reader = MavlinkReader::new(datagram);
    let mut used = 0;
    loop {
        // A raw frame first: its CRC is checked, and its length tells how much was not garbage.
        let raw = match reader.read_any_raw_message::<MavMessage>() {
            Ok(raw) => raw,
            Err(MessageReadError::Parse(_)) => {
                // Not expected of a raw read; stop rather than risk reading the same bytes again.
                out.malformed += 1;
                break;
            }
            Err(_) => break, // end of the datagram
        };
        used += match &raw {
            MAVLinkMessageRaw::V1(m) => m.raw_bytes().len(),
            MAVLinkMessageRaw::V2(m) => m.raw_bytes().len(),
        };
        match Frame::from_raw(&raw) {
            Ok(frame) => out.frames.push(frame),
            Err(_) => out.malformed += 1,
        }
    }
    out.garbage_bytes = datagram.len().saturating_sub(used);
    out
}

/// Frames out of a byte stream (a TCP link), whose reads may cut a frame anywhere.
#[derive(Debug, Default)]
pub struct StreamDecoder {
    pending: Vec<u8>,
    /// Bytes skipped that began no valid frame.
    pub garbage_bytes: usize,
}

impl StreamDecoder {
    /// Takes `bytes` read from the stream; returns the frames now complete, in order. A frame cut
    /// at the end waits for the next read.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Frame> {
        self.pending.extend_from_slice(bytes);
        let mut frames = Vec::new();
        let mut start = 0;
        while start < self.pending.len() {
            let rest = &self.pending[start..];
            // MAVLink 2: magic, length, incompat flags, ..., 10-byte header, payload, CRC, signature.
            // MAVLink 1: magic, length, 6-byte header, payload, CRC.
            let frame_len = match rest[0] {
                0xFD if rest.len() >= 3 => {
                    let signed = rest[2] & MAVLINK_IFLAG_SIGNED != 0;
                    12 + usize::from(rest[1]) + if signed { 13 } else { 0 }
                }
                0xFE if rest.len() >= 2 => 8 + usize::from(rest[1]),
                0xFD | 0xFE => break, // the length is not here yet
                _ => {
                    start += 1;
                    self.garbage_bytes += 1;
                    continue;
                }
            };
            if rest.len() < frame_len {
                break;
            }
            let decoded = decode(&rest[..frame_len]);
            // One whole frame from the first byte, or this was not its start.
            let whole = decoded.garbage_bytes == 0 && decoded.frames.len() + decoded.malformed == 1;
            if !whole {
                // Not a frame after all (a bad CRC, a magic byte in noise): resynchronise.
                start += 1;
                self.garbage_bytes += 1;
            } else {
                frames.extend(decoded.frames);
                start += frame_len;
            }
        }
        self.pending.drain(..start);
        frames
    }
}

/// Serializes one MAVLink 2 frame.
pub fn encode(header: &MavHeader, message: &MavMessage) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(64);
    // Writing into a Vec cannot fail for a message of the dialect.
    let _ = mavlink::write_versioned_msg(&mut bytes, MavlinkVersion::V2, *header, message);
    bytes
}

/// Serializes one MAVLink 2 frame, signed with `signing`'s key (as a GCS that shares the key would).
pub fn encode_signed(
    header: &MavHeader,
    message: &MavMessage,
    signing: &mavlink::SigningData,
) -> Vec<u8> {
    let mut bytes = Vec::with_capacity(80);
    let _ = mavlink::write_versioned_msg_signed(
        &mut bytes,
        MavlinkVersion::V2,
        *header,
        message,
        Some(signing),
    );
    bytes
}

/// The text of a MAVLink char array (a parameter id, a STATUSTEXT), without its NUL padding; invalid
/// UTF-8 reads as empty.
pub fn text<const N: usize>(chars: &mavlink::types::CharArray<N>) -> String {
    chars
        .to_str()
        .unwrap_or("")
        .trim_end_matches('\0')
        .to_string()
}

/// A COMMAND_LONG of `command` with `params` (param1..param7) to `target_system`/`target_component`,
/// first transmission (`confirmation` 0).
pub fn command_long(
    target_system: u8,
    target_component: u8,
    command: dialect::MavCmd,
    params: [f32; 7],
) -> MavMessage {
    let [param1, param2, param3, param4, param5, param6, param7] = params;
    MavMessage::COMMAND_LONG(dialect::COMMAND_LONG_DATA {
        param1,
        param2,
        param3,
        param4,
        param5,
        param6,
        param7,
        command,
        target_system,
        target_component,
        confirmation: 0,
    })
}

/// A header from `system_id`/`component_id` with sequence `sequence`.
pub fn header(system_id: u8, component_id: u8, sequence: u8) -> MavHeader {
    MavHeader {
        system_id: system_id.into(),
        component_id,
        sequence,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dialect::*;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: 0,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
            base_mode: MavModeFlag::empty(),
            system_status: MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    #[test]
    fn round_trips_and_counts_garbage() {
        let h = header(1, 1, 7);
        let mut datagram = encode(&h, &heartbeat());
        datagram.extend_from_slice(&[0xFD, 0x09, 0x00, 0x00]); // a truncated frame
        let d = decode(&datagram);
        assert_eq!(d.frames.len(), 1);
        assert_eq!(d.frames[0].header.system_id, 1);
        assert_eq!(d.frames[0].header.sequence, 7);
        assert!(matches!(d.frames[0].message, MavMessage::HEARTBEAT(_)));
        assert_eq!(d.garbage_bytes, 4);
    }

    #[test]
    fn corrupted_crc_is_not_a_frame() {
        let mut datagram = encode(&header(1, 1, 0), &heartbeat());
        let last = datagram.len() - 1;
        datagram[last] ^= 0xFF;
        let d = decode(&datagram);
        assert!(d.frames.is_empty());
        assert_eq!(d.garbage_bytes, datagram.len());
    }

    #[test]
    fn noise_yields_nothing() {
        let d = decode(&[0u8, 1, 2, 3, 0xFD, 0xFE, 0xFF]);
        assert!(d.frames.is_empty());
        assert_eq!(d.garbage_bytes, 7);
    }

    /// A stream cut anywhere, with noise between frames: every frame comes out once, in order.
    #[test]
    fn a_stream_decoder_reassembles_frames_cut_anywhere() {
        let mut stream = vec![0x00, 0xFD, 0x42];
        for sequence in 0..5 {
            stream.extend(encode(&header(1, 1, sequence), &heartbeat()));
            stream.push(0x17);
        }
        for cut in 1..stream.len() {
            let mut decoder = StreamDecoder::default();
            let mut frames = decoder.push(&stream[..cut]);
            frames.extend(decoder.push(&stream[cut..]));
            let sequences: Vec<u8> = frames.iter().map(|f| f.header.sequence).collect();
            assert_eq!(sequences, vec![0, 1, 2, 3, 4], "cut at {cut}");
            assert_eq!(decoder.garbage_bytes, 3 + 5, "cut at {cut}");
        }
    }
}
