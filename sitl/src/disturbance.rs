//! What pushes the load: a scheduled external force (a person, an obstacle), and seeded random
//! disturbances `d1` and `d2` (paper eq. 3 and 35).

use crate::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// One push on the load: a smooth ramp from zero to `force_ned_n` between `start_s` and `full_s`,
/// held until `release_s`, and a smooth ramp back to zero by `end_s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Push {
    /// Ramp up starts, s.
    pub start_s: f64,
    /// Full force reached, s.
    pub full_s: f64,
    /// Ramp down starts (end of the hold), s.
    pub release_s: f64,
    /// Force back to zero, s.
    pub end_s: f64,
    /// The force at full strength, NED, N.
    pub force_ned_n: [f64; 3],
}

/// The scheduled external force: a sum of pushes.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceProfile {
    /// The pushes, in any order.
    #[serde(default)]
    pub pushes: Vec<Push>,
}

/// `6x^5 - 15x^4 + 10x^3` on [0, 1]: zero slope and curvature at both ends.
fn smooth_ramp(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * x * (x * (x * 6.0 - 15.0) + 10.0)
}

impl Push {
    /// Checks that the times are ordered.
    pub fn is_valid(&self) -> bool {
        self.start_s <= self.full_s
            && self.full_s <= self.release_s
            && self.release_s <= self.end_s
            && self
                .force_ned_n
                .iter()
                .chain([self.start_s, self.end_s].iter())
                .all(|x| x.is_finite())
    }

    /// The push's force at `t_s`, N, NED.
    pub fn force_at(&self, t_s: f64) -> Vec3 {
        let ramp = |a: f64, b: f64| {
            if b > a {
                smooth_ramp((t_s - a) / (b - a))
            } else if t_s >= a {
                1.0
            } else {
                0.0
            }
        };
        let scale = ramp(self.start_s, self.full_s) - ramp(self.release_s, self.end_s);
        Vec3::from(self.force_ned_n) * scale
    }
}

impl ForceProfile {
    /// The total scheduled force at `t_s`, N, NED.
    pub fn force_at(&self, t_s: f64) -> Vec3 {
        self.pushes.iter().map(|p| p.force_at(t_s)).sum()
    }
}

/// Settings of the random disturbances.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisturbanceConfig {
    /// `d1`: each axis of a force on the load drawn from U(-a, a), N.
    pub load_force_amplitude_n: f64,
    /// `d2`: each axis of an angular acceleration of the cable drawn from U(-a, a), rad/s^2. It acts as
    /// the seed puts it, on the cable's swing only: an internal force pair on load and vehicle
    /// `+/- mu l (d2 x q)` (`mu` the reduced mass), which moves neither the centre of mass nor the
    /// total momentum (an un-modelled cable dynamics, not an external push).
    pub cable_accel_amplitude_radps2: f64,
    /// How long each draw is held, s.
    pub hold_s: f64,
}

/// The seeded disturbance process: the same seed gives the same sequence, bit for bit.
#[derive(Debug, Clone)]
pub struct Disturbances {
    config: DisturbanceConfig,
    rng: ChaCha8Rng,
    next_draw_s: f64,
    load_force_n: Vec3,
    cable_accel_radps2: Vec3,
}

impl Disturbances {
    /// A process seeded with `seed`; `None` config means no disturbance at all.
    pub fn new(config: DisturbanceConfig, seed: u64) -> Self {
        Self {
            config,
            rng: ChaCha8Rng::seed_from_u64(seed),
            next_draw_s: 0.0,
            load_force_n: Vec3::zeros(),
            cable_accel_radps2: Vec3::zeros(),
        }
    }

    /// `(d1, d2)` at `t_s`: `d1` a force on the load (N, NED), `d2` a cable angular acceleration (rad/s^2, NED).
    /// Must be called with non-decreasing times.
    pub fn at(&mut self, t_s: f64) -> (Vec3, Vec3) {
        while t_s >= self.next_draw_s {
            let a = self.config.load_force_amplitude_n;
            let b = self.config.cable_accel_amplitude_radps2;
            let mut draw = |amp: f64| {
                if amp > 0.0 {
                    Vec3::new(
                        self.rng.gen_range(-amp..amp),
                        self.rng.gen_range(-amp..amp),
                        self.rng.gen_range(-amp..amp),
                    )
                } else {
                    Vec3::zeros()
                }
            };
            self.load_force_n = draw(a);
            self.cable_accel_radps2 = draw(b);
            self.next_draw_s += self.config.hold_s.max(1e-6);
        }
        (self.load_force_n, self.cable_accel_radps2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_pushes() -> ForceProfile {
        ForceProfile {
            pushes: vec![
                Push {
                    start_s: 5.0,
                    full_s: 6.0,
                    release_s: 12.0,
                    end_s: 13.0,
                    force_ned_n: [2.0, 0.0, 0.0],
                },
                Push {
                    start_s: 17.0,
                    full_s: 18.0,
                    release_s: 24.0,
                    end_s: 25.0,
                    force_ned_n: [0.0, -1.5, -1.0],
                },
            ],
        }
    }

    #[test]
    fn profile_is_zero_ramps_and_holds() {
        let p = paper_pushes();
        assert_eq!(p.force_at(4.9), Vec3::zeros());
        assert!((p.force_at(5.5).x - 1.0).abs() < 1e-12);
        assert_eq!(p.force_at(9.0), Vec3::new(2.0, 0.0, 0.0));
        assert_eq!(p.force_at(14.0), Vec3::zeros());
        assert_eq!(p.force_at(20.0), Vec3::new(0.0, -1.5, -1.0));
        assert_eq!(p.force_at(26.0), Vec3::zeros());
    }

    #[test]
    fn same_seed_same_sequence_and_bounded() {
        let cfg = DisturbanceConfig {
            load_force_amplitude_n: 0.5,
            cable_accel_amplitude_radps2: 0.5,
            hold_s: 0.01,
        };
        let (mut a, mut b, mut c) = (
            Disturbances::new(cfg, 1),
            Disturbances::new(cfg, 1),
            Disturbances::new(cfg, 2),
        );
        let mut differs = false;
        for k in 0..1000 {
            let t = k as f64 * 0.001;
            let (x, y, z) = (a.at(t), b.at(t), c.at(t));
            assert_eq!(x, y);
            differs |= x != z;
            assert!(x.0.amax() <= 0.5 && x.1.amax() <= 0.5);
        }
        assert!(differs);
    }

    #[test]
    fn draws_are_held_for_the_hold_time() {
        let cfg = DisturbanceConfig {
            load_force_amplitude_n: 0.5,
            cable_accel_amplitude_radps2: 0.0,
            hold_s: 0.01,
        };
        let mut d = Disturbances::new(cfg, 7);
        let first = d.at(0.0).0;
        assert_eq!(d.at(0.009).0, first);
        assert_ne!(d.at(0.010).0, first);
    }
}
