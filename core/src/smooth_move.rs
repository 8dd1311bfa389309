//! Smooth moves of the load's reference to a target, within velocity and acceleration limits.
//!
//! Flatness needs the reference up to snap, continuous. Each move is a rest-to-rest smooth step
//! ([`smooth_step`], flat to 4th order at both ends) of the displacement from the previous target to
//! the new one, and the reference is the sum of the moves under way. A new target in mid-move adds a
//! move that starts at rest, so the sum stays continuous to snap; it never needs to know how the
//! reference was moving. Each move's duration is the shortest, on a geometric grid, that keeps the
//! sum's speed and acceleration within the limits at instants at most 1/[`CHECKS_PER_MOVE`] of the
//! shortest move under way apart (a peak is never narrower than a move), within 0.5 %
//! ([`LIMIT_TOLERANCE`]), so within 1 % everywhere.

use crate::flat::FlatReference;
use crate::jet::{smooth_step, Jet};
use crate::Vec3;
use num_traits::Float;
use serde::{Deserialize, Serialize};

/// A candidate duration's speed and acceleration are checked at least this often per the shortest
/// move's duration, and at least [`MIN_CHECK_POINTS`] times in all.
const CHECKS_PER_MOVE: f64 = 64.0;
const MIN_CHECK_POINTS: usize = 128;
/// At most this many instants per check (a long span with a short move still under way).
const MAX_CHECK_POINTS: usize = 16_384;
/// The duration grows by this factor until the limits hold.
const DURATION_GROWTH: f64 = 1.1;
/// How far over a limit a sum of moves may go, as a ratio. A move that starts while another is at
/// its limit (decelerating at full acceleration, say) adds a little to it however long it is made:
/// a smooth step's acceleration grows from 0 as `t^3`, but it does grow. So the limits hold within
/// this, and the new move stays of finite length.
const LIMIT_TOLERANCE: f64 = 1.005;
/// The shortest move, s.
const MIN_DURATION_S: f64 = 0.2;
/// The longest tried, s.
const MAX_DURATION_S: f64 = 300.0;
/// Moves under way at once, at most (a target stream faster than the moves end is refused).
pub const MAX_MOVES: usize = 32;

/// The limits of a move.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionLimits {
    /// Largest speed of the load's reference, m/s.
    pub max_speed_mps: f64,
    /// Largest acceleration, m/s^2.
    pub max_acceleration_mps2: f64,
}

impl MotionLimits {
    /// Whether both are positive and finite.
    pub fn is_valid(&self) -> bool {
        [self.max_speed_mps, self.max_acceleration_mps2]
            .iter()
            .all(|x| x.is_finite() && *x > 0.0)
    }
}

/// One rest-to-rest move of `displacement_ned_m`, from `start_s` over `duration_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Move {
    start_s: f64,
    duration_s: f64,
    displacement_ned_m: Vec3,
}

impl Move {
    fn end_s(&self) -> f64 {
        self.start_s + self.duration_s
    }

    /// `[p, v, a, j, s]` of this move's displacement at `t_s`.
    fn jet(&self, t_s: f64) -> Jet {
        smooth_step(t_s, self.start_s, self.duration_s)
    }
}

/// The load's reference as a sum of smooth moves: at rest at a point, or on its way to one.
#[derive(Debug, Clone, PartialEq)]
pub struct TargetFollower {
    limits: MotionLimits,
    yaw_rad: f64,
    /// Where the reference rests once the moves under way have ended, less their displacements.
    base_ned_m: Vec3,
    /// The moves under way (or ended, until the next target folds them into the base).
    moves: [Option<Move>; MAX_MOVES],
    target_ned_m: Vec3,
}

/// Why a target was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetRefused {
    /// Not finite.
    NonFinite,
    /// [`MAX_MOVES`] moves are under way already.
    TooMany,
}

impl TargetFollower {
    /// At rest at `position_ned_m`.
    pub fn at_rest(position_ned_m: Vec3, yaw_rad: f64, limits: MotionLimits) -> Self {
        Self {
            limits,
            yaw_rad,
            base_ned_m: position_ned_m,
            moves: [None; MAX_MOVES],
            target_ned_m: position_ned_m,
        }
    }

    /// A new target at `now_s`, from wherever the reference is then: a move from the last target to
    /// this one is added. Returns when the reference will be at rest there, s.
    pub fn go_to(&mut self, now_s: f64, target_ned_m: Vec3) -> Result<f64, TargetRefused> {
        if !target_ned_m.iter().all(|x| x.is_finite()) || !now_s.is_finite() {
            return Err(TargetRefused::NonFinite);
        }
        // Moves that have ended are displacements done: fold them into the base.
        for slot in &mut self.moves {
            if let Some(m) = slot.filter(|m| m.end_s() <= now_s) {
                self.base_ned_m += m.displacement_ned_m;
                *slot = None;
            }
        }
        let Some(free) = self.moves.iter().position(Option::is_none) else {
            return Err(TargetRefused::TooMany);
        };
        let displacement = target_ned_m - self.target_ned_m;
        let distance = displacement.norm();
        // A smooth step alone peaks at 630/256 of its mean speed, and at 9.37 |d| / T^2 of acceleration.
        let alone = (distance * 2.461 / self.limits.max_speed_mps).max(Float::sqrt(
            distance * 9.372 / self.limits.max_acceleration_mps2,
        ));
        let mut duration = alone.max(MIN_DURATION_S);
        let mut best: Option<(f64, f64)> = None;
        while duration <= MAX_DURATION_S {
            self.moves[free] = Some(Move {
                start_s: now_s,
                duration_s: duration,
                displacement_ned_m: displacement,
            });
            let ratio = self.worst_ratio(now_s);
            if best.is_none_or(|(r, _)| ratio < r) {
                best = Some((ratio, duration));
            }
            if ratio <= LIMIT_TOLERANCE {
                break;
            }
            duration *= DURATION_GROWTH;
        }
        let duration = best.map_or(MIN_DURATION_S, |(_, d)| d);
        self.moves[free] = Some(Move {
            start_s: now_s,
            duration_s: duration,
            displacement_ned_m: displacement,
        });
        self.target_ned_m = target_ned_m;
        Ok(self.rest_s())
    }

    /// When every move under way has ended, s (`-inf` when at rest).
    fn rest_s(&self) -> f64 {
        self.moves
            .iter()
            .flatten()
            .map(Move::end_s)
            .fold(f64::NEG_INFINITY, f64::max)
    }

    /// The largest of speed / its limit and acceleration / its limit from `from_s` on (1: at a limit).
    fn worst_ratio(&self, from_s: f64) -> f64 {
        let span = self.rest_s() - from_s;
        if span <= 0.0 {
            return 0.0;
        }
        let shortest = self
            .moves
            .iter()
            .flatten()
            .filter(|m| m.end_s() > from_s)
            .map(|m| m.duration_s)
            .fold(f64::INFINITY, f64::min);
        let points = (Float::ceil(CHECKS_PER_MOVE * span / shortest) as usize)
            .clamp(MIN_CHECK_POINTS, MAX_CHECK_POINTS);
        (0..=points)
            .map(|i| {
                let r = self.sample(from_s + span * i as f64 / points as f64);
                (r.velocity_ned_mps.norm() / self.limits.max_speed_mps)
                    .max(r.acceleration_ned_mps2.norm() / self.limits.max_acceleration_mps2)
            })
            .fold(0.0, f64::max)
    }

    /// The reference at `t_s`.
    pub fn sample(&self, t_s: f64) -> FlatReference {
        let mut d = [Vec3::zeros(); 5];
        for m in self.moves.iter().flatten() {
            let s = m.jet(t_s);
            for (k, dk) in d.iter_mut().enumerate() {
                *dk += m.displacement_ned_m * s.0[k];
            }
        }
        FlatReference {
            position_ned_m: self.base_ned_m + d[0],
            velocity_ned_mps: d[1],
            acceleration_ned_mps2: d[2],
            jerk_ned_mps3: d[3],
            snap_ned_mps4: d[4],
            yaw_rad: self.yaw_rad,
        }
    }

    /// Where it goes (or rests), NED, m.
    pub fn target_ned_m(&self) -> Vec3 {
        self.target_ned_m
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const LIMITS: MotionLimits = MotionLimits {
        max_speed_mps: 1.0,
        max_acceleration_mps2: 0.8,
    };

    fn close(a: &FlatReference, b: &FlatReference, tolerance: f64) -> bool {
        [
            (a.position_ned_m - b.position_ned_m).norm(),
            (a.velocity_ned_mps - b.velocity_ned_mps).norm(),
            (a.acceleration_ned_mps2 - b.acceleration_ned_mps2).norm(),
            (a.jerk_ned_mps3 - b.jerk_ned_mps3).norm(),
            (a.snap_ned_mps4 - b.snap_ned_mps4).norm(),
        ]
        .iter()
        .all(|e| *e < tolerance)
    }

    proptest! {
        /// Any target, given in mid-move or at rest: bumpless to snap where it is given, within the
        /// limits on the way, at rest at the target at the end.
        #[test]
        fn moves_are_bumpless_limited_and_arrive(
            first in proptest::array::uniform3(-5.0f64..5.0),
            second in proptest::array::uniform3(-5.0f64..5.0),
            switch_fraction in 0.0f64..1.0,
        ) {
            let mut f = TargetFollower::at_rest(Vec3::zeros(), 0.0, LIMITS);
            let d1 = f.go_to(1.0, Vec3::from(first)).unwrap() - 1.0;
            for i in 0..=400 {
                let r = f.sample(1.0 + d1 * i as f64 / 400.0);
                prop_assert!(r.velocity_ned_mps.norm() <= LIMITS.max_speed_mps * 1.01);
                prop_assert!(r.acceleration_ned_mps2.norm() <= LIMITS.max_acceleration_mps2 * 1.01);
            }
            let switch = 1.0 + switch_fraction * d1;
            let before = f.sample(switch);
            let d2 = f.go_to(switch, Vec3::from(second)).unwrap() - switch;
            prop_assert!(close(&before, &f.sample(switch), 1e-6), "bump at the switch");
            prop_assert!(d2 < 60.0, "a move that never ends: {d2} s");
            let mut worst: f64 = 0.0;
            for i in 0..=400 {
                let r = f.sample(switch + d2 * i as f64 / 400.0);
                worst = worst.max(r.velocity_ned_mps.norm() / LIMITS.max_speed_mps)
                    .max(r.acceleration_ned_mps2.norm() / LIMITS.max_acceleration_mps2);
            }
            prop_assert!(worst <= 1.01, "a target in mid-move exceeds the limits {worst}x");
            let end = f.sample(switch + d2 + 1e-9);
            prop_assert!(close(&end, &FlatReference::hold(Vec3::from(second), 0.0), 1e-9));
            let almost = f.sample(switch + d2 * (1.0 - 1e-7));
            prop_assert!(close(&almost, &end, 1e-4), "continuous at arrival");
        }
    }

    #[test]
    fn derivatives_are_those_of_the_position() {
        let mut f = TargetFollower::at_rest(Vec3::new(0.0, 0.0, -3.0), 0.0, LIMITS);
        let d = f.go_to(0.0, Vec3::new(2.0, -1.0, -4.0)).unwrap();
        let h = 1e-5;
        for t in [0.1 * d, 0.5 * d, 0.9 * d] {
            let fd_v =
                (f.sample(t + h).position_ned_m - f.sample(t - h).position_ned_m) / (2.0 * h);
            let fd_s = (f.sample(t + h).jerk_ned_mps3 - f.sample(t - h).jerk_ned_mps3) / (2.0 * h);
            assert!((fd_v - f.sample(t).velocity_ned_mps).norm() < 1e-8);
            assert!((fd_s - f.sample(t).snap_ned_mps4).norm() < 1e-5);
        }
        // A 2.4 m move at 1 m/s and 0.8 m/s^2 takes a few seconds, not more.
        assert!(d > 2.4 && d < 8.0, "{d}");
    }

    #[test]
    fn a_stream_of_targets_is_bounded_and_bad_ones_refused() {
        let mut f = TargetFollower::at_rest(Vec3::zeros(), 0.0, LIMITS);
        assert_eq!(
            f.go_to(0.0, Vec3::new(f64::NAN, 0.0, 0.0)),
            Err(TargetRefused::NonFinite)
        );
        let mut refused = 0;
        for k in 0..100 {
            if f.go_to(0.01 * k as f64, Vec3::new(0.1 * k as f64, 0.0, 0.0))
                .is_err()
            {
                refused += 1;
            }
        }
        assert!(refused > 0, "a 100 Hz stream of targets fills the moves");
        // Later, the moves have ended and new targets are taken again.
        assert!(f.go_to(1000.0, Vec3::new(1.0, 1.0, 1.0)).is_ok());
        let end = f.sample(2000.0);
        assert_eq!(end.position_ned_m, Vec3::new(1.0, 1.0, 1.0));
    }
}
