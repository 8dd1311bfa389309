//! ArduPilot's JSON SITL protocol, both directions, as pure functions.
//!
//! - The firmware sends a binary servo packet to UDP 9002 (+ 10 per instance): `uint16 magic =
//!   18458`, `uint16 frame_rate` (Hz), `uint32 frame_count`, `uint16 pwm[16]` (µs), little-endian.
//! - The physics answers each packet, to the address it came from, with one line of JSON that starts
//!   and ends with a newline: `timestamp` (s), `imu.gyro` (rad/s, body FRD), `imu.accel_body` (m/s^2,
//!   specific force, body FRD), `position` and `velocity` (NED), `quaternion` (w, x, y, z).
//!
//! The firmware's parser is not a general JSON parser: it finds each key and reads `[a,b,c]` right
//! after its `":`, so the line must be compact (no space after a colon).

use slungload_sitl::{Quat, Vec3};
use thiserror::Error;

/// The magic number of a 16-channel servo packet.
pub const MAGIC_16: u16 = 18458;
/// Its length, bytes.
pub const PACKET_LEN: usize = 8 + 2 * 16;

/// One servo packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ServoPacket {
    /// The physics step the firmware asks for, Hz (SIM_RATE_HZ).
    pub frame_rate_hz: u16,
    /// Increments by one per packet; restarts at 0 when the firmware restarts.
    pub frame_count: u32,
    /// Servo outputs 1-16, µs.
    pub pwm_us: [u16; 16],
}

/// A datagram that is not a servo packet.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum PacketError {
    /// Wrong length.
    #[error("servo packet of {0} bytes, expected {PACKET_LEN}")]
    Length(usize),
    /// Wrong magic (another protocol version, e.g. 32 channels).
    #[error("servo packet magic {0}, expected {MAGIC_16}")]
    Magic(u16),
    /// A frame rate of zero.
    #[error("servo packet with frame rate 0")]
    FrameRate,
}

impl ServoPacket {
    /// Parses a datagram.
    pub fn parse(datagram: &[u8]) -> Result<Self, PacketError> {
        if datagram.len() != PACKET_LEN {
            return Err(PacketError::Length(datagram.len()));
        }
        let u16_at = |i: usize| u16::from_le_bytes([datagram[i], datagram[i + 1]]);
        let magic = u16_at(0);
        if magic != MAGIC_16 {
            return Err(PacketError::Magic(magic));
        }
        let frame_rate_hz = u16_at(2);
        if frame_rate_hz == 0 {
            return Err(PacketError::FrameRate);
        }
        let frame_count = u32::from_le_bytes([datagram[4], datagram[5], datagram[6], datagram[7]]);
        let mut pwm_us = [0u16; 16];
        for (k, pwm) in pwm_us.iter_mut().enumerate() {
            *pwm = u16_at(8 + 2 * k);
        }
        Ok(Self {
            frame_rate_hz,
            frame_count,
            pwm_us,
        })
    }

    /// The packet's bytes (what the firmware sends; for tests).
    pub fn encode(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(PACKET_LEN);
        out.extend_from_slice(&MAGIC_16.to_le_bytes());
        out.extend_from_slice(&self.frame_rate_hz.to_le_bytes());
        out.extend_from_slice(&self.frame_count.to_le_bytes());
        for pwm in self.pwm_us {
            out.extend_from_slice(&pwm.to_le_bytes());
        }
        out
    }
}

/// What the physics reports for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorFrame {
    /// Physics time, s.
    pub timestamp_s: f64,
    /// Body rates, FRD, rad/s.
    pub gyro_frd_radps: Vec3,
    /// Specific force (acceleration minus gravity), body FRD, m/s^2: (0, 0, -g) at rest.
    pub accel_frd_mps2: Vec3,
    /// Position, NED, m.
    pub position_ned_m: Vec3,
    /// Velocity, NED, m/s.
    pub velocity_ned_mps: Vec3,
    /// Attitude, body FRD to NED.
    pub attitude: Quat,
}

impl SensorFrame {
    /// The JSON line the firmware reads, newline before and after, compact.
    pub fn to_json_line(&self) -> String {
        let v = |v: &Vec3| format!("[{:.9},{:.9},{:.9}]", v.x, v.y, v.z);
        let q = self.attitude.quaternion();
        format!(
            "\n{{\"timestamp\":{:.9},\"imu\":{{\"gyro\":{},\"accel_body\":{}}},\"position\":{},\"velocity\":{},\"quaternion\":[{:.9},{:.9},{:.9},{:.9}]}}\n",
            self.timestamp_s,
            v(&self.gyro_frd_radps),
            v(&self.accel_frd_mps2),
            v(&self.position_ned_m),
            v(&self.velocity_ned_mps),
            q.w,
            q.i,
            q.j,
            q.k
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn servo_packet_round_trips_and_bad_ones_are_named() {
        let mut pwm_us = [1000u16; 16];
        pwm_us[0] = 1523;
        pwm_us[3] = 1987;
        let p = ServoPacket {
            frame_rate_hz: 1200,
            frame_count: 77_000,
            pwm_us,
        };
        assert_eq!(ServoPacket::parse(&p.encode()), Ok(p));
        assert_eq!(
            ServoPacket::parse(&p.encode()[..20]),
            Err(PacketError::Length(20))
        );
        let mut bad = p.encode();
        bad[0] = 0x81;
        bad[1] = 0x73; // 29569: the 32-channel packet
        assert_eq!(ServoPacket::parse(&bad), Err(PacketError::Magic(29569)));
    }

    /// The line is valid JSON with the fields the firmware needs, and compact, as its parser wants.
    #[test]
    fn sensor_line_is_compact_json_with_every_field() {
        let f = SensorFrame {
            timestamp_s: 12.5,
            gyro_frd_radps: Vec3::new(0.1, -0.2, 0.3),
            accel_frd_mps2: Vec3::new(0.0, 0.0, -9.80665),
            position_ned_m: Vec3::new(1.0, 2.0, -3.0),
            velocity_ned_mps: Vec3::new(0.5, 0.0, 0.0),
            attitude: Quat::from_euler_angles(0.1, 0.0, 0.0),
        };
        let line = f.to_json_line();
        assert!(line.starts_with('\n') && line.ends_with('\n'));
        assert!(!line.contains(": ") && !line.contains(", "), "{line}");
        let v: serde_json::Value = serde_json::from_str(line.trim()).unwrap();
        assert_eq!(v["timestamp"], 12.5);
        assert_eq!(v["imu"]["accel_body"][2], -9.80665);
        assert_eq!(v["position"][2], -3.0);
        let w = v["quaternion"][0].as_f64().unwrap();
        let x = v["quaternion"][1].as_f64().unwrap();
        assert!((w - 0.05f64.cos()).abs() < 1e-9 && (x - 0.05f64.sin()).abs() < 1e-9);
    }
}
