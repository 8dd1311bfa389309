//! The sensors a firmware's EKF fuses outdoors, as errors on the truth: a GPS receiver's slow and
//! white errors ([`GpsErrors`]) and the rotors' vibration on the IMU ([`RotorVibration`]). Pure and
//! deterministic for a seed; the PX4 backend puts them into HIL_GPS and HIL_SENSOR, the ArduCopter
//! backend into its JSON frame (docs/sitl.md, "Outdoors on the real firmware").

use super::config::{GpsReceiver, ImuModel};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use slungload_sitl::Vec3;
use std::f64::consts::TAU;

/// One standard-normal draw per axis, scaled by `sigma`.
fn gaussian(rng: &mut ChaCha8Rng, sigma: Vec3) -> Vec3 {
    sigma.map(|s| {
        let z: f64 = StandardNormal.sample(rng);
        s * z
    })
}

/// A GPS receiver's errors: per axis a first-order Gauss-Markov process (the slow error of the
/// satellites' geometry, the atmosphere and multipath), white position noise on top, and white
/// Doppler velocity noise.
#[derive(Debug, Clone)]
pub struct GpsErrors {
    receiver: GpsReceiver,
    /// The slow error now, NED, m. It starts from a draw of its stationary distribution: a receiver
    /// that has had its fix for a while.
    drift_ned_m: Vec3,
    rng: ChaCha8Rng,
}

impl GpsErrors {
    /// The errors of `receiver`, drawn from `seed`.
    pub fn new(receiver: GpsReceiver, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x6e55);
        let drift_ned_m = gaussian(&mut rng, Self::drift_sigma(&receiver));
        Self {
            receiver,
            drift_ned_m,
            rng,
        }
    }

    fn drift_sigma(r: &GpsReceiver) -> Vec3 {
        Vec3::new(
            r.drift_horizontal_m,
            r.drift_horizontal_m,
            r.drift_vertical_m,
        )
    }

    /// The receiver.
    pub fn receiver(&self) -> &GpsReceiver {
        &self.receiver
    }

    /// Brings the slow error forward by `dt_s`, exactly: its stationary deviation stays the
    /// configured one whatever the step.
    pub fn advance(&mut self, dt_s: f64) {
        let decay = (-dt_s.max(0.0) / self.receiver.drift_time_s).exp();
        let kick = Self::drift_sigma(&self.receiver) * (1.0 - decay * decay).sqrt();
        self.drift_ned_m = self.drift_ned_m * decay + gaussian(&mut self.rng, kick);
    }

    /// The slow error now, NED, m.
    pub fn drift_ned_m(&self) -> Vec3 {
        self.drift_ned_m
    }

    /// One fix's errors: position (slow plus white), NED, m, and velocity, NED, m/s.
    pub fn fix(&mut self) -> (Vec3, Vec3) {
        let r = self.receiver;
        let white = Vec3::new(
            r.white_horizontal_m,
            r.white_horizontal_m,
            r.white_vertical_m,
        );
        let position = self.drift_ned_m + gaussian(&mut self.rng, white);
        let velocity = gaussian(&mut self.rng, Vec3::repeat(r.velocity_mps));
        (position, velocity)
    }
}

/// The rotors' vibration as one IMU sample sees it (the mean over the sample's period of each
/// rotor's shaking, at its own speed, along a direction of its own), and the IMU's white noise.
#[derive(Debug, Clone)]
pub struct RotorVibration {
    imu: ImuModel,
    /// The fraction of full thrust a rotor makes in hover: the vibration's reference.
    hover_fraction: f64,
    /// Each rotor's phase now, rad.
    phase_rad: [f64; 4],
    /// Each rotor's direction of shaking, body FRD, unit: mostly in the rotor's plane, some along
    /// its axis.
    direction: [Vec3; 4],
    rng: ChaCha8Rng,
}

/// One IMU sample's errors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImuErrors {
    /// Accelerometer, body FRD, m/s^2.
    pub accel_frd_mps2: Vec3,
    /// Gyroscope, body FRD, rad/s.
    pub gyro_frd_radps: Vec3,
}

impl RotorVibration {
    /// The IMU of `imu` on rotors that make `hover_fraction` of their thrust in hover, from `seed`.
    pub fn new(imu: ImuModel, hover_fraction: f64, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x71b);
        let mut direction = [Vec3::zeros(); 4];
        let mut phase_rad = [0.0; 4];
        for (d, p) in direction.iter_mut().zip(&mut phase_rad) {
            let v = gaussian(&mut rng, Vec3::new(1.0, 1.0, 0.5));
            *d = v.try_normalize(1e-9).unwrap_or_else(Vec3::x);
            *p = rng.gen_range(0.0..TAU);
        }
        Self {
            imu,
            hover_fraction: hover_fraction.clamp(0.05, 1.0),
            phase_rad,
            direction,
            rng,
        }
    }

    /// The rotors' shaking in the sample that ends now, after `period_s` with the rotors at
    /// `thrust_fraction` of their full thrust (output order): each rotor's frequency grows with the
    /// root of its thrust, its amplitude with its thrust. The IMUs of one board share it.
    pub fn shake(&mut self, thrust_fraction: &[f64; 4], period_s: f64) -> ImuErrors {
        let imu = self.imu;
        let mut accel = Vec3::zeros();
        let mut rate = Vec3::zeros();
        for (i, fraction) in thrust_fraction.iter().enumerate() {
            let u = fraction.clamp(0.0, 1.0);
            let omega = TAU * imu.rotor_max_hz * u.sqrt();
            let start = self.phase_rad[i];
            let end = start + omega * period_s;
            self.phase_rad[i] = end.rem_euclid(TAU);
            // The mean of sin over [start, end]: what an IMU that integrates at kHz reports.
            let mean = if omega * period_s > 1e-9 {
                (start.cos() - end.cos()) / (omega * period_s)
            } else {
                start.sin()
            };
            let strength = u / self.hover_fraction * mean;
            accel += self.direction[i] * (imu.vibration_accel_mps2 * strength);
            rate += self.direction[(i + 1) % 4] * (imu.vibration_gyro_radps * strength);
        }
        ImuErrors {
            accel_frd_mps2: accel,
            gyro_frd_radps: rate,
        }
    }

    /// One IMU's white noise for one sample.
    pub fn white(&mut self) -> ImuErrors {
        ImuErrors {
            accel_frd_mps2: gaussian(&mut self.rng, Vec3::repeat(self.imu.accel_noise_mps2)),
            gyro_frd_radps: gaussian(&mut self.rng, Vec3::repeat(self.imu.gyro_noise_radps)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn receiver() -> GpsReceiver {
        GpsReceiver::default()
    }

    /// The slow error keeps its configured deviation, and decorrelates over its correlation time:
    /// the sample autocorrelation at lag tau is e^-1.
    #[test]
    fn the_slow_error_has_its_deviation_and_correlation_time() {
        let r = receiver();
        let dt = 0.2;
        let (mut sum2, mut lagged, mut n) = (0.0, 0.0, 0.0);
        let lag = (r.drift_time_s / dt) as usize;
        // Many independent receivers, each watched for two correlation times.
        for seed in 0..400 {
            let mut e = GpsErrors::new(r, seed);
            let first = e.drift_ned_m().x;
            for _ in 0..lag {
                e.advance(dt);
            }
            let later = e.drift_ned_m().x;
            sum2 += first * first;
            lagged += first * later;
            n += 1.0;
        }
        let sigma = (sum2 / n).sqrt();
        assert!(
            (sigma / r.drift_horizontal_m - 1.0).abs() < 0.12,
            "sigma {sigma}"
        );
        let rho = lagged / sum2;
        assert!(
            (rho - (-1.0f64).exp()).abs() < 0.12,
            "autocorrelation at tau {rho}"
        );
    }

    /// A fix's white parts have the configured deviations about the slow error.
    #[test]
    fn a_fix_is_the_slow_error_plus_white_noise() {
        let r = receiver();
        let mut e = GpsErrors::new(r, 7);
        let drift = e.drift_ned_m();
        let n = 4000;
        let (mut p2, mut v2) = (Vec3::zeros(), Vec3::zeros());
        for _ in 0..n {
            let (p, v) = e.fix();
            p2 += (p - drift).component_mul(&(p - drift));
            v2 += v.component_mul(&v);
        }
        let p = (p2 / n as f64).map(f64::sqrt);
        let v = (v2 / n as f64).map(f64::sqrt);
        assert!((p.x / r.white_horizontal_m - 1.0).abs() < 0.06, "{p}");
        assert!((p.z / r.white_vertical_m - 1.0).abs() < 0.06, "{p}");
        assert!((v.y / r.velocity_mps - 1.0).abs() < 0.06, "{v}");
    }

    /// Seeded: the same seed gives the same errors, another seed others.
    #[test]
    fn errors_repeat_for_a_seed() {
        let (mut a, mut b, mut c) = (
            GpsErrors::new(receiver(), 3),
            GpsErrors::new(receiver(), 3),
            GpsErrors::new(receiver(), 4),
        );
        assert_eq!(a.fix(), b.fix());
        assert_ne!(a.fix(), c.fix());
    }

    /// Stopped rotors do not shake; rotors at hover shake by about the configured amplitude, and
    /// harder at more thrust. An IMU period over whole cycles averages a rotor's shaking out.
    #[test]
    fn vibration_follows_the_rotors() {
        let imu = ImuModel::default();
        let rms = |fraction: f64, period_s: f64| {
            let mut v = RotorVibration::new(imu, 0.5, 1);
            let n = 5000;
            let sum: f64 = (0..n)
                .map(|_| {
                    v.shake(&[fraction; 4], period_s)
                        .accel_frd_mps2
                        .norm_squared()
                })
                .sum();
            (sum / f64::from(n)).sqrt()
        };
        assert_eq!(rms(0.0, 0.004), 0.0);
        // Four rotors of amplitude a along different directions: about a sqrt(4 / 2) RMS, less the
        // mean over a 0.1-ms sample (a near-instant one).
        let hover = rms(0.5, 1e-4);
        let expected = imu.vibration_accel_mps2 * 2f64.sqrt();
        assert!(
            (hover / expected - 1.0).abs() < 0.35,
            "{hover} against {expected}"
        );
        assert!(rms(1.0, 1e-4) > 1.6 * hover);
        // At full thrust a rotor turns 140 times a second: a period of 1/140 s averages it out.
        assert!(rms(1.0, 1.0 / imu.rotor_max_hz) < 1e-6);
    }

    /// The white noise has its deviation.
    #[test]
    fn imu_noise_has_its_deviation() {
        let imu = ImuModel::default();
        let mut v = RotorVibration::new(imu, 0.5, 2);
        let n = 4000;
        let sum: f64 = (0..n).map(|_| v.white().accel_frd_mps2.x.powi(2)).sum();
        let sigma = (sum / f64::from(n)).sqrt();
        assert!((sigma / imu.accel_noise_mps2 - 1.0).abs() < 0.06, "{sigma}");
    }
}
