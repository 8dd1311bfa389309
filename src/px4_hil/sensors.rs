//! What our plant's sensors tell PX4's `simulator_mavlink`: HIL_SENSOR, HIL_GPS and
//! HIL_STATE_QUATERNION, in the units, frames and field bits that it decodes
//! (`SimulatorMavlink.cpp`, see `../shared/px4/README.md`). Pure: state and noise in, messages out.
//!
//! PX4 marks a sensor stale after 100 identical values (its DataValidator), so every sensor is
//! noisy, with a MEMS IMU's figures by default.

use crate::sitl_server::config::{GpsReceiver, Home, ImuModel};
use crate::sitl_server::outdoor::{GpsErrors, ImuErrors, RotorVibration};
use crate::wire::dialect::*;
use rand::Rng;
use rand_distr::{Distribution, Normal};
use slungload_sitl::{Quat, Vec3};
use std::collections::VecDeque;

/// HIL_SENSOR's `fields_updated` for an IMU: accelerometer (0x7) and gyroscope (0x38).
pub const IMU_FIELDS: u32 = 0x3F;
/// The magnetometer's bits (0x1C0).
pub const MAG_FIELDS: u32 = 0x1C0;
/// The barometer's: PX4 takes it only with abs_pressure (0x200), pressure_alt (0x800) and
/// temperature (0x1000) all set.
pub const BARO_FIELDS: u32 = 0x1A00;

/// One standard deviation of each sensor's noise.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    /// Accelerometer, m/s^2 per axis.
    pub accel_mps2: f64,
    /// Gyroscope, rad/s per axis.
    pub gyro_radps: f64,
    /// Magnetometer, gauss per axis.
    pub mag_gauss: f64,
    /// Barometer, as altitude, m.
    pub baro_m: f64,
    /// GPS horizontal position, white, m (a receiver's error is mostly slow; PX4's preflight check
    /// of the position's drift refuses white noise much above this).
    pub gps_horizontal_m: f64,
    /// GPS altitude, white, m.
    pub gps_vertical_m: f64,
    /// GPS velocity, m/s per axis.
    pub gps_velocity_mps: f64,
}

impl Default for SensorNoise {
    /// An ICM-42688-class IMU sampled at 250 Hz (accelerometer 0.02 m/s^2, gyroscope 0.002 rad/s),
    /// a magnetometer at 1 mG, a barometer at 5 cm, and a position fix that jitters by 5 mm (1 cm
    /// vertically, 5 mm/s): the load tracker is motion capture in the EKF's frame, and a vehicle
    /// flown in such a room has its own fix from it at the millimetre level. (With 2 cm of GPS jitter
    /// the bridge's force estimate, which rests on the EKF's velocity, was off by 0.15-0.41 N at the
    /// end of a push over three flights, against 0.07-0.19 N with these.) PX4 is told eph 0.3 m and
    /// epv 0.4 m, as a u-blox M8 reports.
    fn default() -> Self {
        Self {
            accel_mps2: 0.02,
            gyro_radps: 0.002,
            mag_gauss: 0.001,
            baro_m: 0.05,
            gps_horizontal_m: 0.005,
            gps_vertical_m: 0.01,
            gps_velocity_mps: 0.005,
        }
    }
}

/// The earth's magnetic field at PX4 SITL's default home (47.397742 N, 8.545594 E), from PX4's own
/// world magnetic model tables: declination 3.4056 deg, inclination 63.1572 deg, 0.48239 G. PX4's
/// EKF checks the field against these tables at the GPS position, so a home far from it gets a
/// field PX4 does not expect: [`magnetic_field_ned_gauss`] warns.
const WMM_HOME: (f64, f64) = (47.397742, 8.545594);
const WMM_DECLINATION_DEG: f64 = 3.4056;
const WMM_INCLINATION_DEG: f64 = 63.1572;
const WMM_STRENGTH_GAUSS: f64 = 0.48239;

/// The field at `home`, NED, gauss (the model's value near PX4's default home).
pub fn magnetic_field_ned_gauss(home: &Home) -> Vec3 {
    let (lat, lon) = WMM_HOME;
    if (home.latitude_deg - lat).abs() > 0.5 || (home.longitude_deg - lon).abs() > 0.5 {
        tracing::warn!(
            "home is far from PX4 SITL's default home: the simulated magnetic field is that of {lat} N {lon} E, and PX4's EKF may reject it"
        );
    }
    let (decl, incl) = (
        WMM_DECLINATION_DEG.to_radians(),
        WMM_INCLINATION_DEG.to_radians(),
    );
    WMM_STRENGTH_GAUSS * Vec3::new(incl.cos() * decl.cos(), incl.cos() * decl.sin(), incl.sin())
}

/// Static pressure at `altitude_amsl_m` in the standard atmosphere, hPa.
pub fn pressure_hpa(altitude_amsl_m: f64) -> f64 {
    1013.25 * (1.0 - 2.25577e-5 * altitude_amsl_m).powf(5.25588)
}

/// Latitude and longitude (deg) of a point `north_m`, `east_m` from `home` (a flat earth around it:
/// the error is well under a millimetre over a flight's few hundred metres).
pub fn geodetic(home: &Home, north_m: f64, east_m: f64) -> (f64, f64) {
    const EARTH_RADIUS_M: f64 = 6_378_137.0;
    let lat = home.latitude_deg + (north_m / EARTH_RADIUS_M).to_degrees();
    let lon = home.longitude_deg
        + (east_m / (EARTH_RADIUS_M * home.latitude_deg.to_radians().cos())).to_degrees();
    (lat, lon)
}

/// What the sensors see of the vehicle at one instant.
#[derive(Debug, Clone, Copy)]
pub struct Truth {
    /// Sim time, µs (PX4's clock, from HIL_SENSOR id 0).
    pub time_us: u64,
    /// Specific force, body FRD, m/s^2 (at rest and level: (0, 0, -g)).
    pub specific_force_frd_mps2: Vec3,
    /// Body rates, FRD, rad/s.
    pub rate_frd_radps: Vec3,
    /// Attitude, body FRD to NED.
    pub attitude: Quat,
    /// Position from home, NED, m.
    pub position_ned_m: Vec3,
    /// Velocity, NED, m/s.
    pub velocity_ned_mps: Vec3,
}

/// The sensor suite: noise, the field and home, the GPS's fixes in flight to PX4, and outdoors the
/// receiver's errors and the rotors' vibration.
pub struct Sensors<R> {
    home: Home,
    field_ned_gauss: Vec3,
    noise: SensorNoise,
    rng: R,
    /// Fixes per second and how late each reaches PX4.
    gps_period_us: u64,
    gps_latency_us: u64,
    /// When the next fix is taken, µs.
    next_fix_us: u64,
    /// Fixes taken, waiting out the latency: (due, fix).
    in_flight: VecDeque<(u64, HIL_GPS_DATA)>,
    /// The accuracy the fixes report, cm.
    reported_cm: (u16, u16),
    outdoor: Option<Outdoor>,
    /// The rotors' shaking in this IMU period, shared by the three IMUs.
    shake: ImuErrors,
}

/// Outdoors: the receiver's errors and the rotors' vibration.
struct Outdoor {
    gps: GpsErrors,
    vibration: RotorVibration,
}

/// Indoors: a fix every 100 ms, at once (the fix is motion capture's).
const INDOOR_GPS_PERIOD_US: u64 = 100_000;

impl<R: Rng> Sensors<R> {
    /// Sensors at `home` with `noise`, drawing from `rng`: indoors, a fix at 10 Hz with no latency
    /// and `noise`'s white GPS noise.
    pub fn new(home: Home, noise: SensorNoise, rng: R) -> Self {
        Self {
            field_ned_gauss: magnetic_field_ned_gauss(&home),
            home,
            noise,
            rng,
            gps_period_us: INDOOR_GPS_PERIOD_US,
            gps_latency_us: 0,
            next_fix_us: 0,
            in_flight: VecDeque::new(),
            reported_cm: (GPS_EPH_CM, GPS_EPV_CM),
            outdoor: None,
            shake: ImuErrors {
                accel_frd_mps2: Vec3::zeros(),
                gyro_frd_radps: Vec3::zeros(),
            },
        }
    }

    /// Sensors outdoors: `receiver`'s fixes at its rate and latency with its errors, and `imu`'s
    /// noise and vibration on rotors that make `hover_fraction` of their thrust in hover. The
    /// magnetometer and the barometer keep `noise`'s figures.
    pub fn outdoors(
        home: Home,
        noise: SensorNoise,
        receiver: GpsReceiver,
        imu: ImuModel,
        hover_fraction: f64,
        seed: u64,
        rng: R,
    ) -> Self {
        let noise = SensorNoise {
            accel_mps2: imu.accel_noise_mps2,
            gyro_radps: imu.gyro_noise_radps,
            gps_horizontal_m: 0.0,
            gps_vertical_m: 0.0,
            gps_velocity_mps: 0.0,
            ..noise
        };
        let cm = |m: f64| (m * 100.0).round().clamp(1.0, 65534.0) as u16;
        Self {
            gps_period_us: (1e6 / receiver.rate_hz).round() as u64,
            gps_latency_us: (receiver.latency_s * 1e6).round() as u64,
            reported_cm: (
                cm(receiver.reported_horizontal_m),
                cm(receiver.reported_vertical_m),
            ),
            outdoor: Some(Outdoor {
                gps: GpsErrors::new(receiver, seed),
                vibration: RotorVibration::new(imu, hover_fraction, seed),
            }),
            ..Self::new(home, noise, rng)
        }
    }

    /// Moves the sensors on by one IMU period of `period_s`, with the rotors at `thrust_fraction`
    /// of full thrust: the receiver's slow error drifts, the frame shakes.
    pub fn advance(&mut self, thrust_fraction: &[f64; 4], period_s: f64) {
        if let Some(o) = &mut self.outdoor {
            o.gps.advance(period_s);
            self.shake = o.vibration.shake(thrust_fraction, period_s);
        }
    }

    /// The HIL_GPS that reaches PX4 at `truth`'s instant, if one does: a fix is taken at the
    /// receiver's rate, of the truth then, and arrives its latency later.
    pub fn hil_gps_due(&mut self, truth: &Truth) -> Option<HIL_GPS_DATA> {
        if truth.time_us >= self.next_fix_us {
            self.next_fix_us += self.gps_period_us;
            let fix = self.hil_gps(truth);
            self.in_flight
                .push_back((truth.time_us + self.gps_latency_us, fix));
        }
        match self.in_flight.front() {
            Some(&(due_us, _)) if due_us <= truth.time_us => {
                self.in_flight.pop_front().map(|(_, fix)| fix)
            }
            _ => None,
        }
    }

    fn gauss(&mut self, sigma: f64) -> f64 {
        Normal::new(0.0, sigma.max(0.0))
            .map(|n| n.sample(&mut self.rng))
            .unwrap_or(0.0)
    }

    fn noisy(&mut self, v: Vec3, sigma: f64) -> Vec3 {
        v + Vec3::new(self.gauss(sigma), self.gauss(sigma), self.gauss(sigma))
    }

    /// HIL_SENSOR of IMU `id` (0 is PX4's clock and primary IMU): accelerometer and gyroscope,
    /// with the magnetometer on ids 0 and 1 and the barometer on id 0. Each IMU draws its own noise.
    pub fn hil_sensor(&mut self, truth: &Truth, id: u8) -> HIL_SENSOR_DATA {
        let accel = self.noisy(
            truth.specific_force_frd_mps2 + self.shake.accel_frd_mps2,
            self.noise.accel_mps2,
        );
        let gyro = self.noisy(
            truth.rate_frd_radps + self.shake.gyro_frd_radps,
            self.noise.gyro_radps,
        );
        let mut fields = IMU_FIELDS;
        let mut sensor = HIL_SENSOR_DATA {
            time_usec: truth.time_us,
            xacc: accel.x as f32,
            yacc: accel.y as f32,
            zacc: accel.z as f32,
            xgyro: gyro.x as f32,
            ygyro: gyro.y as f32,
            zgyro: gyro.z as f32,
            id,
            ..Default::default()
        };
        if id <= 1 {
            let field = truth.attitude.inverse() * self.field_ned_gauss;
            let mag = self.noisy(field, self.noise.mag_gauss);
            (sensor.xmag, sensor.ymag, sensor.zmag) = (mag.x as f32, mag.y as f32, mag.z as f32);
            fields |= MAG_FIELDS;
        }
        if id == 0 {
            let altitude =
                self.home.altitude_m - truth.position_ned_m.z + self.gauss(self.noise.baro_m);
            sensor.abs_pressure = pressure_hpa(altitude) as f32;
            sensor.pressure_alt = altitude as f32;
            sensor.temperature = 25.0;
            fields |= BARO_FIELDS;
        }
        sensor.fields_updated = HilSensorUpdatedFlags::from_bits_truncate(fields);
        sensor
    }

    /// HIL_GPS of `truth` now: a 3D fix with 12 satellites, with the receiver's errors outdoors;
    /// `eph`/`epv` are in cm (PX4 reads them as metres times 100, not as DOP). HIL_GPS carries no
    /// speed accuracy: PX4 takes 0.25 m/s for every fix.
    pub fn hil_gps(&mut self, truth: &Truth) -> HIL_GPS_DATA {
        let (position_error, velocity_error) = match &mut self.outdoor {
            Some(o) => o.gps.fix(),
            None => (Vec3::zeros(), Vec3::zeros()),
        };
        let p = truth.position_ned_m + position_error;
        let north = p.x + self.gauss(self.noise.gps_horizontal_m);
        let east = p.y + self.gauss(self.noise.gps_horizontal_m);
        let (lat, lon) = geodetic(&self.home, north, east);
        let altitude = self.home.altitude_m - p.z + self.gauss(self.noise.gps_vertical_m);
        let v = self.noisy(
            truth.velocity_ned_mps + velocity_error,
            self.noise.gps_velocity_mps,
        );
        let ground_speed = v.x.hypot(v.y);
        let course = if ground_speed > 0.1 {
            (v.y.atan2(v.x).to_degrees().rem_euclid(360.0) * 100.0) as u16
        } else {
            u16::MAX // unknown
        };
        let cm = |x: f64| (x * 100.0).round().clamp(-32767.0, 32767.0) as i16;
        HIL_GPS_DATA {
            // PX4 copies this into time_utc_usec: a fixed epoch plus the sim time, so runs repeat.
            time_usec: GPS_EPOCH_US + truth.time_us,
            fix_type: 3,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: (altitude * 1e3).round() as i32,
            eph: self.reported_cm.0,
            epv: self.reported_cm.1,
            vel: (ground_speed * 100.0).round().min(65534.0) as u16,
            vn: cm(v.x),
            ve: cm(v.y),
            vd: cm(v.z),
            cog: course,
            satellites_visible: 12,
            id: 0,
            yaw: 0, // no heading from GPS
        }
    }

    /// HIL_STATE_QUATERNION: the truth, for PX4's ground-truth topics (its EKF does not read it).
    pub fn hil_state(&self, truth: &Truth) -> HIL_STATE_QUATERNION_DATA {
        let q = truth.attitude.quaternion();
        let p = truth.position_ned_m;
        let (lat, lon) = geodetic(&self.home, p.x, p.y);
        let v = truth.velocity_ned_mps;
        let cm = |x: f64| (x * 100.0).round().clamp(-32767.0, 32767.0) as i16;
        let milli_g = |x: f64| (x / 9.80665 * 1e3).round().clamp(-32767.0, 32767.0) as i16;
        let a = truth.specific_force_frd_mps2;
        HIL_STATE_QUATERNION_DATA {
            time_usec: truth.time_us,
            attitude_quaternion: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            rollspeed: truth.rate_frd_radps.x as f32,
            pitchspeed: truth.rate_frd_radps.y as f32,
            yawspeed: truth.rate_frd_radps.z as f32,
            lat: (lat * 1e7).round() as i32,
            lon: (lon * 1e7).round() as i32,
            alt: ((self.home.altitude_m - p.z) * 1e3).round() as i32,
            vx: cm(v.x),
            vy: cm(v.y),
            vz: cm(v.z),
            ind_airspeed: 0,
            true_airspeed: 0,
            xacc: milli_g(a.x),
            yacc: milli_g(a.y),
            zacc: milli_g(a.z),
        }
    }
}

/// The accuracy the GPS reports indoors, cm: 0.3 m horizontal and 0.4 m vertical.
const GPS_EPH_CM: u16 = 30;
const GPS_EPV_CM: u16 = 40;

/// 2026-01-01T00:00:00Z, µs since the Unix epoch: the GPS clock at sim time zero.
const GPS_EPOCH_US: u64 = 1_767_225_600_000_000;

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn home() -> Home {
        Home {
            latitude_deg: 47.397742,
            longitude_deg: 8.545594,
            altitude_m: 488.0,
        }
    }

    fn at_rest(yaw_rad: f64) -> Truth {
        Truth {
            time_us: 4000,
            specific_force_frd_mps2: Vec3::new(0.0, 0.0, -9.80665),
            rate_frd_radps: Vec3::zeros(),
            attitude: Quat::from_euler_angles(0.0, 0.0, yaw_rad),
            position_ned_m: Vec3::new(0.0, 0.0, -10.0),
            velocity_ned_mps: Vec3::zeros(),
        }
    }

    fn sensors() -> Sensors<rand_chacha::ChaCha8Rng> {
        Sensors::new(
            home(),
            SensorNoise::default(),
            rand_chacha::ChaCha8Rng::seed_from_u64(1),
        )
    }

    /// The field points north and down at this latitude, and a vehicle turned east sees its north
    /// component on its left (negative body y).
    #[test]
    fn the_magnetometer_sees_the_field_in_the_body_frame() {
        let mut s = sensors();
        let north = s.hil_sensor(&at_rest(0.0), 0);
        assert!(north.xmag > 0.2 && north.zmag > 0.4 && north.ymag.abs() < 0.05);
        let east = s.hil_sensor(&at_rest(std::f64::consts::FRAC_PI_2), 0);
        assert!(east.ymag < -0.15 && east.xmag.abs() < 0.05, "{east:?}");
        let strength = (east.xmag.powi(2) + east.ymag.powi(2) + east.zmag.powi(2)).sqrt();
        assert!((f64::from(strength) - WMM_STRENGTH_GAUSS).abs() < 0.005);
    }

    /// The barometer's pressure falls with height as the standard atmosphere's does (12 Pa per
    /// metre near sea level), and it carries the bits PX4 needs; id 2 carries only the IMU.
    #[test]
    fn the_barometer_reads_the_height_and_sets_the_bits_px4_requires() {
        let mut s = Sensors::new(
            home(),
            SensorNoise {
                baro_m: 0.0,
                ..SensorNoise::default()
            },
            rand_chacha::ChaCha8Rng::seed_from_u64(2),
        );
        let low = s.hil_sensor(&at_rest(0.0), 0);
        let mut high_truth = at_rest(0.0);
        high_truth.position_ned_m.z -= 10.0;
        let high = s.hil_sensor(&high_truth, 0);
        let pa_per_m = f64::from(low.abs_pressure - high.abs_pressure) * 100.0 / 10.0;
        assert!((pa_per_m - 11.3).abs() < 0.5, "{pa_per_m} Pa/m at 500 m");
        assert!((f64::from(low.pressure_alt) - 498.0).abs() < 1e-3);
        assert_eq!(low.fields_updated.bits(), 0x1BFF);
        assert_eq!(
            s.hil_sensor(&at_rest(0.0), 2).fields_updated.bits(),
            IMU_FIELDS
        );
    }

    /// Noise on every sample, so that PX4's validator never sees 100 identical values.
    #[test]
    fn no_two_samples_are_equal() {
        let mut s = sensors();
        let a = s.hil_sensor(&at_rest(0.0), 0);
        let b = s.hil_sensor(&at_rest(0.0), 0);
        assert!(a.xacc != b.xacc && a.xgyro != b.xgyro && a.xmag != b.xmag);
        assert!(a.abs_pressure != b.abs_pressure);
        assert!((f64::from(a.zacc) + 9.80665).abs() < 0.1);
    }

    /// GPS: degE7 at home, mm of altitude, cm/s of velocity, and the course over ground in cdeg.
    #[test]
    fn gps_is_in_px4s_units() {
        let mut s = Sensors::new(
            home(),
            SensorNoise {
                gps_horizontal_m: 0.0,
                gps_vertical_m: 0.0,
                gps_velocity_mps: 0.0,
                ..SensorNoise::default()
            },
            rand_chacha::ChaCha8Rng::seed_from_u64(3),
        );
        let mut truth = at_rest(0.0);
        truth.velocity_ned_mps = Vec3::new(0.0, 2.0, -0.5);
        truth.position_ned_m = Vec3::new(111.32, 0.0, -10.0);
        let g = s.hil_gps(&truth);
        assert_eq!(g.lat, 473_987_420); // 111.32 m north: 1e-3 deg
        assert_eq!(g.lon, 85_455_940);
        assert_eq!(g.alt, 498_000);
        assert_eq!((g.vn, g.ve, g.vd, g.vel), (0, 200, -50, 200));
        assert_eq!(g.cog, 9000); // east
        assert_eq!((g.eph, g.epv, g.fix_type), (30, 40, 3));
    }

    /// Outdoors a fix is taken at the receiver's rate and reaches PX4 its latency later, with the
    /// receiver's slow error in it and its accuracy reported; indoors, at 10 Hz at once.
    #[test]
    fn outdoor_fixes_come_at_the_receivers_rate_and_latency() {
        let receiver = GpsReceiver {
            rate_hz: 5.0,
            latency_s: 0.12,
            white_horizontal_m: 0.0,
            white_vertical_m: 0.0,
            velocity_mps: 0.0,
            ..GpsReceiver::default()
        };
        let mut s = Sensors::outdoors(
            home(),
            SensorNoise::default(),
            receiver,
            ImuModel::default(),
            0.5,
            9,
            rand_chacha::ChaCha8Rng::seed_from_u64(4),
        );
        let mut indoor = sensors();
        let (mut arrivals, mut indoor_arrivals) = (Vec::new(), 0);
        let mut north_errors = Vec::new();
        for frame in 0..250u64 {
            let mut truth = at_rest(0.0);
            truth.time_us = frame * 4000;
            s.advance(&[0.5; 4], 0.004);
            if let Some(fix) = s.hil_gps_due(&truth) {
                arrivals.push(truth.time_us);
                // Taken latency earlier, with the slow error then (which drifts by mm in 0.12 s).
                assert_eq!(fix.time_usec - GPS_EPOCH_US, truth.time_us - 120_000);
                assert_eq!((fix.eph, fix.epv), (80, 120));
                north_errors.push(
                    (f64::from(fix.lat) * 1e-7 - home().latitude_deg).to_radians() * 6_378_137.0,
                );
            }
            indoor_arrivals += usize::from(indoor.hil_gps_due(&truth).is_some());
        }
        assert_eq!(arrivals.first(), Some(&120_000));
        assert!(
            arrivals.windows(2).all(|w| w[1] - w[0] == 200_000),
            "{arrivals:?}"
        );
        assert_eq!(indoor_arrivals, 10);
        // The slow error is there, and moves by centimetres from one fix to the next: a
        // Gauss-Markov process of 0.5 m and 100 s steps by 0.5 sqrt(2 0.2 / 100) = 3.2 cm RMS.
        assert!(
            north_errors.iter().any(|e| e.abs() > 0.02),
            "{north_errors:?}"
        );
        let steps: Vec<f64> = north_errors.windows(2).map(|w| w[1] - w[0]).collect();
        let step_rms = (steps.iter().map(|d| d * d).sum::<f64>() / steps.len() as f64).sqrt();
        assert!(step_rms > 0.01 && step_rms < 0.06, "{step_rms}");
    }

    /// Outdoors the IMU shakes with the rotors: stopped, only its white noise is left.
    #[test]
    fn outdoors_the_imu_shakes_with_the_rotors() {
        let spread = |fraction: f64| {
            let mut s = Sensors::outdoors(
                home(),
                SensorNoise::default(),
                GpsReceiver::default(),
                ImuModel::default(),
                0.5,
                1,
                rand_chacha::ChaCha8Rng::seed_from_u64(5),
            );
            let n = 2000;
            let sum: f64 = (0..n)
                .map(|_| {
                    s.advance(&[fraction; 4], 0.004);
                    let a = s.hil_sensor(&at_rest(0.0), 0);
                    f64::from(a.xacc).powi(2)
                })
                .sum();
            (sum / f64::from(n)).sqrt()
        };
        let stopped = spread(0.0);
        assert!(
            (stopped / ImuModel::default().accel_noise_mps2 - 1.0).abs() < 0.1,
            "{stopped}"
        );
        assert!(spread(0.5) > 3.0 * stopped);
    }
}
