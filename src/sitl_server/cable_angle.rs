//! A two-axis encoder at the hook: the load sensed from the vehicle, as a real one senses it.
//!
//! The encoder reads the cable's two swing angles, in counts, with noise, at the physics rate. Its
//! driver turns them into the load's offset from the hook on a taut cable of the length it is told,
//! and fits a line to the offsets over a window for the relative velocity. It publishes the offset
//! and the velocity of the window's middle, stamped with that instant, `latency_s` after the
//! window's last read. No IO.
//!
//! Position and velocity must be of one instant: the relative velocity holds `-w x r`, which moves
//! with the vehicle's angular acceleration, and the bridge adds back `w x r` of the stamp's instant.
//! Stamped at the window's end instead, a 10 ms window took the paper flight from 0.034 m of
//! tracking to 0.31 m.
//!
//! The angles are those of the worked example in docs/own-airframe.md: `a` the swing forward (positive when the load
//! is ahead of the hook, `tan a = x / z`), `b` the swing right (`tan b = y / z`), both in body FRD,
//! so the offset is `r = l (tan a, tan b, 1) / sqrt(1 + tan²a + tan²b)`. The hook sits at the body
//! origin.

use serde::{Deserialize, Serialize};
use slungload_sitl::Vec3;
use std::collections::VecDeque;

/// `[load_tracker]`'s encoder, for `kind = "cable-angle"`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CableAngleConfig {
    /// Counts per turn of each axis (a 14-bit magnetic encoder: 16384, 0.38 mrad a count).
    pub counts_per_turn: u32,
    /// Noise of each angle read, before it is counted, rad (standard deviation).
    pub angle_noise_rad: f64,
    /// From the read to the ODOMETRY leaving the sensor, s.
    pub latency_s: f64,
    /// The driver fits a line to the offsets of this window, s; the sample is of its middle. In the
    /// paper flight (commit `3a402d0`), 10 ms left 0.057 m/s of noise in the velocity and tracked
    /// 0.09 m; 30 ms smoothed over the vehicle's rotation, which the bridge adds back at the
    /// window's middle, and tracked 0.20 m; 20 ms tracked 0.040 m.
    pub rate_window_s: f64,
    /// The gimbal's mechanical range on each axis, deg: a cable beyond it reads as at it.
    pub max_angle_deg: f64,
}

impl Default for CableAngleConfig {
    fn default() -> Self {
        Self {
            counts_per_turn: 16384,
            angle_noise_rad: 0.0005,
            latency_s: 0.005,
            rate_window_s: 0.02,
            max_angle_deg: 80.0,
        }
    }
}

impl CableAngleConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), String> {
        let ok = self.counts_per_turn >= 4
            && self.angle_noise_rad.is_finite()
            && self.angle_noise_rad >= 0.0
            && self.latency_s.is_finite()
            && self.latency_s >= 0.0
            && self.rate_window_s.is_finite()
            && self.rate_window_s > 0.0
            && self.max_angle_deg > 0.0
            && self.max_angle_deg < 90.0;
        if ok {
            Ok(())
        } else {
            Err("load_tracker: counts_per_turn >= 4, angle_noise_rad and latency_s >= 0, rate_window_s > 0, max_angle_deg in (0, 90)".into())
        }
    }
}

/// One published sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CableAngleSample {
    /// The instant the sample is of, s of sim time: the middle of its window.
    pub read_at_s: f64,
    /// The load's offset from the hook, body FRD, m.
    pub offset_frd_m: Vec3,
    /// Its rate of change in the body frame, body FRD, m/s.
    pub velocity_frd_mps: Vec3,
}

/// The encoder and its driver.
#[derive(Debug, Clone)]
pub struct CableAngleSensor {
    config: CableAngleConfig,
    cable_length_m: f64,
    /// The reads, oldest first: (sim time, counted angles `[a, b]`).
    reads: VecDeque<(f64, [f64; 2])>,
}

impl CableAngleSensor {
    /// An encoder whose driver takes the cable as `cable_length_m` long.
    pub fn new(config: CableAngleConfig, cable_length_m: f64) -> Self {
        Self {
            config,
            cable_length_m,
            reads: VecDeque::new(),
        }
    }

    /// Its config.
    pub fn config(&self) -> &CableAngleConfig {
        &self.config
    }

    /// The angle of one count, rad.
    pub fn count_rad(&self) -> f64 {
        std::f64::consts::TAU / f64::from(self.config.counts_per_turn)
    }

    /// Reads the encoder at `t_s`, the load at `offset_frd_m` from the hook, with `noise_rad` added
    /// to the two angles before they are counted.
    pub fn read(&mut self, t_s: f64, offset_frd_m: &Vec3, noise_rad: [f64; 2]) {
        let limit = self.config.max_angle_deg.to_radians();
        let count = self.count_rad();
        let angle = |along: f64, noise: f64| {
            let a = (along.atan2(offset_frd_m.z) + noise).clamp(-limit, limit);
            (a / count).round() * count
        };
        let angles = [
            angle(offset_frd_m.x, noise_rad[0]),
            angle(offset_frd_m.y, noise_rad[1]),
        ];
        self.reads.push_back((t_s, angles));
        // Keep what the latency and the window reach back to, and a little more.
        let keep_s = self.config.latency_s + self.config.rate_window_s + 0.05;
        while self.reads.front().is_some_and(|(t, _)| *t < t_s - keep_s) {
            self.reads.pop_front();
        }
    }

    /// What the sensor publishes at `now_s`: the window ending at the newest read at least
    /// `latency_s` old. None until it has read for a window.
    pub fn sample(&self, now_s: f64) -> Option<CableAngleSample> {
        let due = now_s - self.config.latency_s + 1e-9;
        let last = self.reads.iter().rposition(|(t, _)| *t <= due)?;
        let start = self.reads[last].0 - self.config.rate_window_s + 1e-9;
        let first = self
            .reads
            .iter()
            .take(last)
            .rposition(|(t, _)| *t <= start)?;
        // A least-squares line through the window's offsets (a first-order Savitzky-Golay filter):
        // at the window's middle it is exact for a quadratic motion, and each read's noise counts
        // in it once.
        let window: Vec<(f64, Vec3)> = self
            .reads
            .range(first..=last)
            .map(|(t, a)| (*t, self.offset(*a)))
            .collect();
        let n = window.len() as f64;
        let middle = window.iter().map(|(t, _)| t).sum::<f64>() / n;
        let mean = window.iter().map(|(_, r)| r).sum::<Vec3>() / n;
        let spread: f64 = window.iter().map(|(t, _)| (t - middle).powi(2)).sum();
        let slope = window
            .iter()
            .map(|(t, r)| (r - mean) * (t - middle))
            .sum::<Vec3>()
            / spread;
        Some(CableAngleSample {
            read_at_s: middle,
            offset_frd_m: mean,
            velocity_frd_mps: slope,
        })
    }

    /// The offset of a taut cable at angles `[a, b]`.
    pub fn offset(&self, [a, b]: [f64; 2]) -> Vec3 {
        let direction = Vec3::new(a.tan(), b.tan(), 1.0);
        direction * (self.cable_length_m / direction.norm())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A noiseless encoder of 2^24 counts, no latency, a 10 ms window.
    fn exact() -> CableAngleConfig {
        CableAngleConfig {
            counts_per_turn: 1 << 24,
            angle_noise_rad: 0.0,
            latency_s: 0.0,
            rate_window_s: 0.01,
            ..CableAngleConfig::default()
        }
    }

    #[test]
    fn the_readme_s_worked_example() {
        let sensor = CableAngleSensor::new(exact(), 1.2);
        let r = sensor.offset([10f64.to_radians(), (-5f64).to_radians()]);
        assert!(
            (r - Vec3::new(0.2076, -0.1030, 1.1774)).norm() < 1e-4,
            "{r}"
        );
    }

    proptest! {
        /// On a taut cable within the gimbal's range, the reading is the offset within the error a
        /// count makes at the cable's end.
        #[test]
        fn a_taut_cable_reads_within_a_count(
            a in -1.2f64..1.2, b in -1.2f64..1.2, length in 0.5f64..3.0, counts in 1024u32..65536,
        ) {
            let direction = Vec3::new(a.tan(), b.tan(), 1.0).normalize();
            let truth = direction * length;
            let config = CableAngleConfig { counts_per_turn: counts, angle_noise_rad: 0.0, ..exact() };
            let mut sensor = CableAngleSensor::new(config, length);
            for i in 0..20 {
                sensor.read(i as f64 * 0.001, &truth, [0.0; 2]);
            }
            let s = sensor.sample(0.019).unwrap();
            // Each angle is off by at most half a count; the offset moves by l / cos² per radian.
            let bound = 2.0 * length * sensor.count_rad() / (a.cos().powi(2).min(b.cos().powi(2)));
            prop_assert!((s.offset_frd_m - truth).norm() <= bound);
            prop_assert!(s.velocity_frd_mps.norm() < 1e-9, "still: {}", s.velocity_frd_mps);
        }
    }

    #[test]
    fn a_swing_s_velocity_and_offset_are_of_the_window_s_middle_and_come_late() {
        let config = CableAngleConfig {
            latency_s: 0.01,
            ..exact()
        };
        let mut sensor = CableAngleSensor::new(config, 1.2);
        // A swing forward at 0.5 rad/s.
        let offset_at = |t: f64| Vec3::new((0.5 * t).sin(), 0.0, (0.5 * t).cos()) * 1.2;
        for i in 0..=100 {
            let t = i as f64 * 0.001;
            sensor.read(t, &offset_at(t), [0.0; 2]);
        }
        let s = sensor.sample(0.1).unwrap();
        // The window of reads 0.08..0.09 s, published at 0.1 s, is of its middle.
        assert!((s.read_at_s - 0.085).abs() < 1e-9, "read {} s", s.read_at_s);
        // The line's value and slope at the middle: the offset and its rate there, to the
        // window's curvature and the counts (2^24 a turn: 0.45 um at 1.2 m, 1e-5 m/s of slope).
        assert!((s.offset_frd_m - offset_at(0.085)).norm() < 1e-5);
        let expected = Vec3::new((0.5f64 * 0.085).cos(), 0.0, -(0.5f64 * 0.085).sin()) * 0.6;
        assert!(
            (s.velocity_frd_mps - expected).norm() < 1e-4,
            "{}",
            s.velocity_frd_mps
        );
        assert!((s.velocity_frd_mps.norm() - 0.6).abs() < 1e-3);
        assert!(sensor.sample(0.005).is_none(), "nothing read a latency ago");
    }

    #[test]
    fn a_cable_beyond_the_gimbal_reads_at_its_stop() {
        let mut sensor = CableAngleSensor::new(exact(), 1.2);
        // The load beside the hook, on the ground: 90 degrees, read at 80.
        for i in 0..20 {
            sensor.read(i as f64 * 0.001, &Vec3::new(0.3, 0.0, 0.0), [0.0; 2]);
        }
        let r = sensor.sample(0.019).unwrap().offset_frd_m;
        assert!((r.x.atan2(r.z).to_degrees() - 80.0).abs() < 1e-3, "{r}");
        assert!((r.norm() - 1.2).abs() < 1e-9);
    }
}
