//! The air the vehicle and its load fly in: a steady mean wind plus Dryden turbulence
//! (MIL-F-8785C, the low-altitude model), seeded and deterministic. No IO.
//!
//! The turbulence is three independent Gaussian processes in the mean wind's frame: `u` along the
//! mean wind (horizontal, the way it blows), `v` across it (horizontal, 90 deg clockwise of `u` seen
//! from above) and `w` vertical (down). Each is white noise through the Dryden shaping filter of
//! its component, with the standard's intensities and length scales at the vehicle's altitude and
//! the airspeed `V` through which the vehicle carries the frozen gust field past itself:
//!
//! - `u`: `sigma_u sqrt(2 L_u / (pi V)) / (1 + (L_u / V) s)`, autocorrelation `sigma^2 exp(-x / L)`;
//! - `v`, `w`: `sigma sqrt(L / (pi V)) (1 + sqrt(3) (L / V) s) / (1 + (L / V) s)^2`, autocorrelation
//!   `sigma^2 (1 - x / (2 L)) exp(-x / L)`,
//!
//! with `x = V tau` the distance flown through the air in a lag `tau`. Each filter runs on a state
//! normalized to unit stationary variance, and is discretized exactly: over a step `dt` it moves by
//! its transition matrix over `x = V dt` and takes the noise of covariance `I - Phi Phi^T`. So the
//! samples have the standard's variance and correlation at any `dt`, from a millisecond physics
//! step to seconds (no Euler step that would go unstable or scale the variance with `dt`), and a
//! change of altitude or airspeed changes the scales and not the state's variance.
//!
//! The wind is one point model, the same air at both bodies: the shortest length scale (`L_w`, 3 m
//! near the ground) is longer than the cable. The mean wind does not change with height.
//!
//! Its length past 600 lines is its unit tests' (about 280 lines): the scales, variances and
//! correlations checked against MIL-F-8785C's.

use crate::Vec3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Metres per foot: the standard's altitude and length scales are in feet.
const FT_M: f64 = 0.3048;
/// Metres per second per knot: W20 is in knots.
const KNOT_MPS: f64 = 1852.0 / 3600.0;
/// The low-altitude model holds from 10 ft (below, its length scales shrink to nothing and its
/// horizontal intensities grow without bound) to 1000 ft (where it meets the medium-altitude
/// model's isotropic turbulence); altitudes outside are clamped into it.
pub const ALTITUDE_RANGE_FT: [f64; 2] = [10.0, 1000.0];
/// The airspeed the filters use never falls below this, m/s: in still air the frozen field would
/// stop and the correlation time `L / V` grow without bound. A hover in calm air still sees gusts.
pub const MIN_AIRSPEED_MPS: f64 = 1.0;
/// Mixed into the seed, so that a wind and a [`crate::Disturbances`] made from the same seed draw
/// unrelated numbers.
const SEED_SALT: u64 = 0x9e37_79b9_7f4a_7c15;

/// How strong the turbulence is: MIL-F-8785C's low-altitude intensities, by the wind speed at
/// 20 ft (W20) they go with, `sigma_w = 0.1 W20`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Turbulence {
    /// No turbulence: the mean wind alone.
    #[default]
    None,
    /// W20 = 15 knots.
    Light,
    /// W20 = 30 knots.
    Moderate,
    /// W20 = 45 knots.
    Severe,
}

/// The standard deviations (m/s) and length scales (m) of the three components at one altitude.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrydenScales {
    /// `sigma_u`, `sigma_v`, `sigma_w`, m/s.
    pub sigma_mps: [f64; 3],
    /// `L_u`, `L_v`, `L_w`, m.
    pub length_m: [f64; 3],
}

impl Turbulence {
    /// W20, the wind speed 20 ft above the ground that the intensity goes with, m/s.
    pub fn w20_mps(self) -> f64 {
        let knots = match self {
            Turbulence::None => 0.0,
            Turbulence::Light => 15.0,
            Turbulence::Moderate => 30.0,
            Turbulence::Severe => 45.0,
        };
        knots * KNOT_MPS
    }

    /// The low-altitude scales at `altitude_m` above the ground (clamped into
    /// [`ALTITUDE_RANGE_FT`]; a non-finite altitude counts as the lowest):
    /// `L_w = h`, `L_u = L_v = h / (0.177 + 0.000823 h)^1.2`, `sigma_w = 0.1 W20`,
    /// `sigma_u = sigma_v = sigma_w / (0.177 + 0.000823 h)^0.4`, `h` in feet.
    pub fn scales(self, altitude_m: f64) -> DrydenScales {
        let [low, high] = ALTITUDE_RANGE_FT;
        let h_ft = if altitude_m.is_finite() {
            (altitude_m / FT_M).clamp(low, high)
        } else {
            low
        };
        let base = 0.177 + 0.000823 * h_ft;
        let sigma_w = 0.1 * self.w20_mps();
        let sigma_uv = sigma_w / base.powf(0.4);
        let length_uv = h_ft / base.powf(1.2) * FT_M;
        DrydenScales {
            sigma_mps: [sigma_uv, sigma_uv, sigma_w],
            length_m: [length_uv, length_uv, h_ft * FT_M],
        }
    }
}

/// `[wind]`: the mean wind and its turbulence. The default is still air.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WindConfig {
    /// Speed of the mean wind, m/s (horizontal).
    pub mean_speed_mps: f64,
    /// Where the mean wind blows from, deg clockwise from north, as a weather report gives it:
    /// 270 is a west wind, which blows towards the east.
    pub from_deg: f64,
    /// The turbulence on top of the mean wind.
    pub turbulence: Turbulence,
    /// Seed of the turbulence (absent: the run's seed, so a sweep over seeds varies the gusts too).
    pub seed: Option<u64>,
}

/// Why a wind config is refused.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum WindError {
    /// A value out of its range.
    #[error("wind.{field} must be {expected}, got {value}")]
    OutOfRange {
        /// The field.
        field: &'static str,
        /// Its range, in words.
        expected: &'static str,
        /// What it was.
        value: f64,
    },
}

impl WindConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), WindError> {
        if !(self.mean_speed_mps.is_finite() && self.mean_speed_mps >= 0.0) {
            return Err(WindError::OutOfRange {
                field: "mean_speed_mps",
                expected: "a non-negative number",
                value: self.mean_speed_mps,
            });
        }
        if !self.from_deg.is_finite() {
            return Err(WindError::OutOfRange {
                field: "from_deg",
                expected: "a finite number of degrees",
                value: self.from_deg,
            });
        }
        Ok(())
    }

    /// The mean wind's velocity, NED, m/s.
    pub fn mean_ned_mps(&self) -> Vec3 {
        self.along() * self.mean_speed_mps
    }

    /// The horizontal unit vector the mean wind blows along (towards), NED. Defined in still air
    /// too, so that the turbulence's frame is.
    fn along(&self) -> Vec3 {
        let to = (self.from_deg + 180.0).to_radians();
        Vec3::new(to.cos(), to.sin(), 0.0)
    }
}

/// The wind process: the same config and seed give the same wind, bit for bit, for the same
/// sequence of steps.
#[derive(Debug, Clone)]
pub struct Wind {
    config: WindConfig,
    mean_ned_mps: Vec3,
    /// `u`'s, `v`'s and `w`'s directions, NED.
    axes: [Vec3; 3],
    rng: ChaCha8Rng,
    /// The `u` filter's state, unit stationary variance.
    u: f64,
    /// The `v` and `w` filters' states, each of identity stationary covariance.
    vw: [[f64; 2]; 2],
    /// The time of the last [`Wind::at`], s.
    last_t_s: Option<f64>,
    velocity_ned_mps: Vec3,
}

impl Wind {
    /// The wind of `config`, its turbulence seeded with `config.seed`, or else `seed`. The filters
    /// start in their stationary distribution, so the gusts are there from the first sample.
    pub fn new(config: WindConfig, seed: u64) -> Self {
        let mean_ned_mps = config.mean_ned_mps();
        let along = config.along();
        let across = Vec3::new(-along.y, along.x, 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed.unwrap_or(seed) ^ SEED_SALT);
        let (u, vw) = if config.turbulence == Turbulence::None {
            (0.0, [[0.0; 2]; 2])
        } else {
            let mut n = || standard_normal(&mut rng);
            (n(), [[n(), n()], [n(), n()]])
        };
        let mut wind = Self {
            config,
            mean_ned_mps,
            axes: [along, across, Vec3::z()],
            rng,
            u,
            vw,
            last_t_s: None,
            velocity_ned_mps: mean_ned_mps,
        };
        // The output at the lowest altitude until the first step says where the vehicle is.
        wind.velocity_ned_mps = wind.output(0.0);
        wind
    }

    /// The config.
    pub fn config(&self) -> &WindConfig {
        &self.config
    }

    /// The mean wind, NED, m/s.
    pub fn mean_ned_mps(&self) -> Vec3 {
        self.mean_ned_mps
    }

    /// The wind of the last step (or the start), NED, m/s.
    pub fn velocity_ned_mps(&self) -> Vec3 {
        self.velocity_ned_mps
    }

    /// The wind at time `t_s`: advances from the time of the last call by their difference (no step
    /// on the first call, nor if `t_s` is not later). For callers that know the time, not the step.
    pub fn at(&mut self, t_s: f64, altitude_m: f64, vehicle_velocity_ned_mps: &Vec3) -> Vec3 {
        let dt_s = match self.last_t_s {
            Some(last) if t_s > last => t_s - last,
            _ => 0.0,
        };
        if t_s.is_finite() && self.last_t_s.is_none_or(|last| t_s > last) {
            self.last_t_s = Some(t_s);
        }
        self.step(dt_s, altitude_m, vehicle_velocity_ned_mps)
    }

    /// Advances the turbulence by `dt_s` (a non-finite or negative step counts as 0) with the scales
    /// at `altitude_m` above the ground and the airspeed of a vehicle flying at
    /// `vehicle_velocity_ned_mps` through the mean wind, and returns the wind, NED, m/s.
    pub fn step(&mut self, dt_s: f64, altitude_m: f64, vehicle_velocity_ned_mps: &Vec3) -> Vec3 {
        if self.config.turbulence != Turbulence::None {
            let dt_s = if dt_s.is_finite() { dt_s.max(0.0) } else { 0.0 };
            let airspeed = (self.mean_ned_mps - vehicle_velocity_ned_mps)
                .norm()
                .max(MIN_AIRSPEED_MPS);
            let scales = self.config.turbulence.scales(altitude_m);
            // The distance flown through the frozen field, in each component's length scale.
            let travel = |i: usize| airspeed * dt_s / scales.length_m[i];
            if dt_s > 0.0 {
                let (a, kick) = first_order(travel(0));
                self.u = a * self.u + kick * standard_normal(&mut self.rng);
                for (k, i) in [1, 2].into_iter().enumerate() {
                    let (phi, chol) = second_order(travel(i));
                    let x = self.vw[k];
                    let n = [
                        standard_normal(&mut self.rng),
                        standard_normal(&mut self.rng),
                    ];
                    self.vw[k] = [
                        phi[0][0] * x[0] + phi[0][1] * x[1] + chol[0][0] * n[0],
                        phi[1][0] * x[0] + phi[1][1] * x[1] + chol[1][0] * n[0] + chol[1][1] * n[1],
                    ];
                }
            }
        }
        self.velocity_ned_mps = self.output(altitude_m);
        self.velocity_ned_mps
    }

    /// The mean wind plus the filters' outputs at the intensities of `altitude_m`.
    fn output(&self, altitude_m: f64) -> Vec3 {
        if self.config.turbulence == Turbulence::None {
            return self.mean_ned_mps;
        }
        let sigma = self.config.turbulence.scales(altitude_m).sigma_mps;
        // The output row of the normalized second-order filter: (1/2, sqrt(3)/2) gives unit
        // variance and the Dryden autocorrelation (1 - x/2L) exp(-x/L).
        let lateral = |x: [f64; 2]| 0.5 * x[0] + 0.75f64.sqrt() * x[1];
        let [along, across, down] = self.axes;
        self.mean_ned_mps
            + along * (sigma[0] * self.u)
            + across * (sigma[1] * lateral(self.vw[0]))
            + down * (sigma[2] * lateral(self.vw[1]))
    }
}

/// The `u` filter over a travel of `s` length scales: `z' = -z + n`, exactly: decay `exp(-s)` and a
/// kick of standard deviation `sqrt(1 - exp(-2 s))`, which keeps the variance at 1.
fn first_order(s: f64) -> (f64, f64) {
    let a = (-s).exp();
    (a, (1.0 - a * a).max(0.0).sqrt())
}

/// The `v` and `w` filters over a travel of `s` length scales: `z' = M z + n`, `M = [[0, 1],
/// [-1, -2]]` (a double pole at -1, identity stationary covariance). `M + I` is nilpotent, so
/// `exp(M s) = exp(-s) (I + (M + I) s)` exactly; the noise's covariance is `I - Phi Phi^T`, and its
/// lower Cholesky factor is returned with `Phi`. The smaller of its eigenvalues is `O(s^3)`: for
/// tiny steps rounding can make it slightly negative, and it is clamped to 0.
fn second_order(s: f64) -> ([[f64; 2]; 2], [[f64; 2]; 2]) {
    let e = (-s).exp();
    let phi = [[e * (1.0 + s), e * s], [-e * s, e * (1.0 - s)]];
    let q11 = 1.0 - (phi[0][0] * phi[0][0] + phi[0][1] * phi[0][1]);
    let q21 = -(phi[1][0] * phi[0][0] + phi[1][1] * phi[0][1]);
    let q22 = 1.0 - (phi[1][0] * phi[1][0] + phi[1][1] * phi[1][1]);
    let l11 = q11.max(0.0).sqrt();
    let l21 = if l11 > 0.0 { q21 / l11 } else { 0.0 };
    let l22 = (q22 - l21 * l21).max(0.0).sqrt();
    (phi, [[l11, 0.0], [l21, l22]])
}

/// One draw of N(0, 1) (Box-Muller; the crate has no normal distribution of its own).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    // 1 - [0, 1) is (0, 1]: the logarithm is finite.
    let r = (-2.0 * (1.0 - rng.gen::<f64>()).ln()).sqrt();
    r * (std::f64::consts::TAU * rng.gen::<f64>()).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn windy(turbulence: Turbulence) -> WindConfig {
        WindConfig {
            mean_speed_mps: 5.0,
            from_deg: 270.0,
            turbulence,
            seed: None,
        }
    }

    /// Samples of the wind minus its mean, in the mean wind's frame (u, v, w), for a vehicle
    /// hovering at `altitude_m`.
    fn gusts(config: WindConfig, seed: u64, dt_s: f64, n: usize, altitude_m: f64) -> Vec<Vec3> {
        let mut wind = Wind::new(config, seed);
        let axes = wind.axes;
        (0..n)
            .map(|_| {
                let g = wind.step(dt_s, altitude_m, &Vec3::zeros()) - wind.mean_ned_mps();
                Vec3::new(g.dot(&axes[0]), g.dot(&axes[1]), g.dot(&axes[2]))
            })
            .collect()
    }

    fn mean(x: &[f64]) -> f64 {
        x.iter().sum::<f64>() / x.len() as f64
    }

    /// The autocorrelation of `x` at `lag` samples, normalized by its variance.
    fn autocorrelation(x: &[f64], lag: usize) -> f64 {
        let m = mean(x);
        let var: f64 = x.iter().map(|a| (a - m).powi(2)).sum::<f64>();
        let cov: f64 = x
            .iter()
            .zip(&x[lag..])
            .map(|(a, b)| (a - m) * (b - m))
            .sum::<f64>();
        cov / var
    }

    fn component(g: &[Vec3], i: usize) -> Vec<f64> {
        g.iter().map(|v| v[i]).collect()
    }

    #[test]
    fn the_default_is_still_air_and_the_mean_blows_from_where_it_says() {
        let mut calm = Wind::new(WindConfig::default(), 1);
        assert_eq!(calm.step(0.01, 10.0, &Vec3::zeros()), Vec3::zeros());
        let mut west = Wind::new(windy(Turbulence::None), 1);
        let v = west.step(0.01, 10.0, &Vec3::new(3.0, 0.0, 0.0));
        assert!((v - Vec3::new(0.0, 5.0, 0.0)).norm() < 1e-12, "{v}");
        let north = WindConfig {
            from_deg: 0.0,
            ..windy(Turbulence::None)
        };
        assert!((north.mean_ned_mps() - Vec3::new(-5.0, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn the_scales_are_the_standard_s() {
        // At 10 ft, light: sigma_w = 0.1 x 15 kt; L_w = 10 ft.
        let s = Turbulence::Light.scales(10.0 * FT_M);
        assert!((s.sigma_mps[2] - 1.5 * KNOT_MPS).abs() < 1e-12);
        assert!((s.length_m[2] - 3.048).abs() < 1e-12);
        let base: f64 = 0.177 + 0.00823;
        assert!((s.sigma_mps[0] - 1.5 * KNOT_MPS / base.powf(0.4)).abs() < 1e-12);
        assert!((s.length_m[0] - 10.0 / base.powf(1.2) * FT_M).abs() < 1e-9);
        // Below 10 ft and at the ground: clamped.
        assert_eq!(Turbulence::Light.scales(0.0), s);
        assert_eq!(Turbulence::Light.scales(f64::NAN), s);
        // At 1000 ft the horizontal and vertical meet: isotropic, L = 1000 ft.
        let top = Turbulence::Moderate.scales(1e5);
        assert!((top.sigma_mps[0] - top.sigma_mps[2]).abs() < 1e-12);
        assert!((top.length_m[0] - 304.8).abs() < 1e-9);
        assert!((top.length_m[2] - 304.8).abs() < 1e-9);
        assert_eq!(Turbulence::None.scales(10.0).sigma_mps, [0.0; 3]);
    }

    /// Streaming statistics of one component: mean, variance and the correlation at `lag` and
    /// `2 lag` samples (a long run does not fit in memory as samples).
    struct Stats {
        lag: usize,
        ring: std::collections::VecDeque<f64>,
        n: f64,
        sum: f64,
        sum_sq: f64,
        sum_lag: f64,
        sum_lag2: f64,
    }

    impl Stats {
        fn new(lag: usize) -> Self {
            Self {
                lag,
                ring: std::collections::VecDeque::with_capacity(2 * lag + 1),
                n: 0.0,
                sum: 0.0,
                sum_sq: 0.0,
                sum_lag: 0.0,
                sum_lag2: 0.0,
            }
        }

        fn add(&mut self, x: f64) {
            self.n += 1.0;
            self.sum += x;
            self.sum_sq += x * x;
            self.ring.push_back(x);
            if self.ring.len() > 2 * self.lag + 1 {
                self.ring.pop_front();
            }
            let len = self.ring.len();
            if len > self.lag {
                self.sum_lag += x * self.ring[len - 1 - self.lag];
            }
            if len > 2 * self.lag {
                self.sum_lag2 += x * self.ring[len - 1 - 2 * self.lag];
            }
        }

        fn mean(&self) -> f64 {
            self.sum / self.n
        }

        fn variance(&self) -> f64 {
            self.sum_sq / self.n - self.mean().powi(2)
        }

        /// Normalized autocorrelation at `lag` (1) or `2 lag` (2).
        fn correlation(&self, times: usize) -> f64 {
            let s = if times == 1 {
                self.sum_lag
            } else {
                self.sum_lag2
            };
            (s / (self.n - (times * self.lag) as f64) - self.mean().powi(2)) / self.variance()
        }
    }

    /// Over a long hover: each component's mean is zero, its variance the standard's within 15 %,
    /// and its correlation at a lag of `L / V` that of its Dryden spectrum (u: exp(-1); v and w:
    /// exp(-1) / 2); at a lag of `2 L / V` the lateral correlation crosses zero. Checked at the
    /// physics' 1 ms step, at 20 ms and at 1 s, which the exact discretization must give alike.
    #[test]
    fn the_gusts_have_the_standard_s_variance_and_correlation() {
        let altitude = 3.0; // clamped to 10 ft: L_u = 23 m, L_w = 3.05 m
        let scales = Turbulence::Light.scales(altitude);
        let airspeed = 5.0;
        for (dt, n) in [(0.001, 10_000_000), (0.02, 1_000_000), (1.0, 200_000)] {
            let lags: Vec<usize> = (0..3)
                .map(|i| (scales.length_m[i] / airspeed / dt).round() as usize)
                .collect();
            let mut stats: Vec<Stats> = lags.iter().map(|&l| Stats::new(l.max(1))).collect();
            let mut wind = Wind::new(windy(Turbulence::Light), 7);
            let axes = wind.axes;
            for _ in 0..n {
                let g = wind.step(dt, altitude, &Vec3::zeros()) - wind.mean_ned_mps();
                for (i, s) in stats.iter_mut().enumerate() {
                    s.add(g.dot(&axes[i]));
                }
            }
            for (i, s) in stats.iter().enumerate() {
                let sigma = scales.sigma_mps[i];
                let m = s.mean();
                assert!(m.abs() < 0.1 * sigma, "dt {dt}, component {i}: mean {m}");
                let sd = s.variance().sqrt();
                assert!(
                    (sd / sigma - 1.0).abs() < 0.15,
                    "dt {dt}, component {i}: sigma {sd} against {sigma}"
                );
                if lags[i] < 1 {
                    continue;
                }
                let x = lags[i] as f64 * dt / (scales.length_m[i] / airspeed);
                let expected = if i == 0 {
                    (-x).exp()
                } else {
                    (1.0 - x / 2.0) * (-x).exp()
                };
                let r = s.correlation(1);
                assert!(
                    (r - expected).abs() < 0.05,
                    "dt {dt}, component {i}: correlation {r} at {x} L/V, expected {expected}"
                );
                if i > 0 {
                    let zero = s.correlation(2);
                    assert!(zero.abs() < 0.05, "dt {dt}, component {i}: {zero} at 2 L/V");
                }
            }
        }
    }

    /// The frame: for a west wind, `u` (the long, first-order gusts) is east and `w` is down.
    #[test]
    fn the_gusts_are_in_the_mean_wind_s_frame() {
        let mut wind = Wind::new(windy(Turbulence::Moderate), 3);
        let (dt, n) = (0.05, 400_000);
        let samples: Vec<Vec3> = (0..n)
            .map(|_| wind.step(dt, 3.0, &Vec3::zeros()) - wind.mean_ned_mps())
            .collect();
        let scales = Turbulence::Moderate.scales(3.0);
        let lag = (scales.length_m[0] / 5.0 / dt).round() as usize;
        let east = autocorrelation(&component(&samples, 1), lag);
        let north = autocorrelation(&component(&samples, 0), lag);
        assert!((east - (-1f64).exp()).abs() < 0.05, "east {east}");
        assert!((north - 0.5 * (-1f64).exp()).abs() < 0.05, "north {north}");
        let down = component(&samples, 2);
        let sd = (down.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
        assert!((sd / scales.sigma_mps[2] - 1.0).abs() < 0.15, "down {sd}");
    }

    #[test]
    fn the_same_seed_gives_the_same_wind_and_another_another() {
        let run = |config: WindConfig, seed| gusts(config, seed, 0.001, 2000, 5.0);
        let a = run(windy(Turbulence::Light), 1);
        assert_eq!(a, run(windy(Turbulence::Light), 1));
        assert_ne!(a, run(windy(Turbulence::Light), 2));
        // A seed of the wind's own overrides the run's.
        let own = WindConfig {
            seed: Some(9),
            ..windy(Turbulence::Light)
        };
        assert_eq!(run(own, 1), run(own, 2));
    }

    #[test]
    fn at_steps_by_the_time_between_calls() {
        let mut by_time = Wind::new(windy(Turbulence::Light), 4);
        let mut by_step = Wind::new(windy(Turbulence::Light), 4);
        let first = by_time.at(2.0, 5.0, &Vec3::zeros());
        assert_eq!(first, by_step.step(0.0, 5.0, &Vec3::zeros()));
        for k in 1..100 {
            let a = by_time.at(2.0 + k as f64 * 0.01, 5.0, &Vec3::zeros());
            let b = by_step.step(0.01, 5.0, &Vec3::zeros());
            assert!((a - b).norm() < 1e-9, "{a} vs {b}");
        }
        // Time standing still, or going back, does not step.
        let now = by_time.velocity_ned_mps();
        assert_eq!(by_time.at(0.5, 5.0, &Vec3::zeros()), now);
    }

    #[test]
    fn a_bad_config_is_refused_by_its_field() {
        let bad = WindConfig {
            mean_speed_mps: -1.0,
            ..WindConfig::default()
        };
        assert!(bad
            .validate()
            .unwrap_err()
            .to_string()
            .contains("mean_speed_mps"));
        let bad = WindConfig {
            from_deg: f64::INFINITY,
            ..WindConfig::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("from_deg"));
        assert!(windy(Turbulence::Severe).validate().is_ok());
    }

    proptest! {
        /// Any step, from microseconds to minutes, any altitude and any vehicle velocity (even
        /// non-finite ones) give a finite wind.
        #[test]
        fn the_wind_is_finite_for_any_step(
            seed in any::<u64>(),
            steps in proptest::collection::vec(
                (1e-6f64..100.0, -1e3f64..1e5, -100.0f64..100.0, -100.0f64..100.0), 1..50),
            severe in any::<bool>(),
        ) {
            let turbulence = if severe { Turbulence::Severe } else { Turbulence::Light };
            let mut wind = Wind::new(windy(turbulence), seed);
            for (dt, altitude, vn, vd) in steps {
                let v = wind.step(dt, altitude, &Vec3::new(vn, 0.0, vd));
                prop_assert!(v.iter().all(|x| x.is_finite()), "{v}");
            }
            let v = wind.step(f64::NAN, f64::NAN, &Vec3::new(f64::NAN, 0.0, 0.0));
            prop_assert!(v.iter().all(|x| x.is_finite()), "{v}");
        }
    }
}
