//! The bridge's picture of the two bodies, from the autopilot's and the load tracker's messages,
//! on the autopilot's clock. Pure: wall time comes in as an argument.

use super::clock::ClockSync;
use super::config::LoadClock;
use slungload_core::{Measurement, Quat, Vec3};

/// A sample this much older than the last one (s) means the sender's clock was reset (a reboot):
/// the old state is forgotten rather than the new one refused forever.
const CLOCK_RESET_S: f64 = 1.0;

/// Why a sample was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejected {
    /// NaN or infinity in it.
    NonFinite,
    /// Older than (or as old as) one already taken: a duplicate or a reordered datagram.
    OutOfOrder,
    /// Stamped on a clock not yet synchronized (TIMESYNC) with the autopilot's.
    Unsynced,
}

#[derive(Debug, Clone, Copy)]
struct VehicleSample {
    t_s: f64,
    position: Vec3,
    velocity: Vec3,
    attitude: Quat,
    /// Finite-difference acceleration from the previous sample, NED, m/s^2.
    acceleration: Vec3,
}

#[derive(Debug, Clone, Copy)]
struct LoadSample {
    t_s: f64,
    position: Vec3,
    velocity: Vec3,
}

/// How fresh the state is, on the autopilot's clock.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ages {
    /// Age of the vehicle state, s (`None`: never received).
    pub vehicle_s: Option<f64>,
    /// Age of the load state, s.
    pub load_s: Option<f64>,
}

/// The latest vehicle and load states.
#[derive(Debug, Clone, Default)]
pub struct StateTracker {
    vehicle: Option<VehicleSample>,
    load: Option<LoadSample>,
    /// Wall time of the last vehicle sample, and the autopilot clock's rate against the wall
    /// (1 on a real vehicle, the speedup in SITL), from the samples' stamps: the fallback until
    /// TIMESYNC has measured the clock.
    wall_at_vehicle_s: f64,
    clock_rate: Option<f64>,
    /// The autopilot's clock, by TIMESYNC.
    pub autopilot_clock: ClockSync,
    /// The load tracker's clock, by TIMESYNC, when it stamps with a clock of its own.
    pub load_tracker_clock: Option<ClockSync>,
}

fn finite(v: &Vec3) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl StateTracker {
    /// A tracker whose load samples are stamped on `load_clock`.
    pub fn new(load_clock: LoadClock) -> Self {
        Self {
            load_tracker_clock: (load_clock == LoadClock::Own).then(ClockSync::default),
            ..Self::default()
        }
    }

    /// A vehicle ODOMETRY (position NED, velocity in body FRD, attitude) stamped `t_s` on the
    /// autopilot's clock, received at `wall_s`.
    pub fn vehicle(
        &mut self,
        t_s: f64,
        position: Vec3,
        velocity_body: Vec3,
        attitude: Quat,
        wall_s: f64,
    ) -> Result<(), Rejected> {
        if !(t_s.is_finite()
            && finite(&position)
            && finite(&velocity_body)
            && attitude.coords.iter().all(|x| x.is_finite()))
        {
            return Err(Rejected::NonFinite);
        }
        let velocity = attitude * velocity_body;
        let mut acceleration = Vec3::zeros();
        if self
            .vehicle
            .is_some_and(|last| t_s < last.t_s - CLOCK_RESET_S)
        {
            // The autopilot rebooted: everything known on its old clock is void.
            *self = StateTracker {
                autopilot_clock: std::mem::take(&mut self.autopilot_clock),
                load_tracker_clock: self.load_tracker_clock.take(),
                ..StateTracker::default()
            };
        }
        if let Some(last) = self.vehicle {
            if t_s <= last.t_s {
                return Err(Rejected::OutOfOrder);
            }
            acceleration = (velocity - last.velocity) / (t_s - last.t_s);
            let wall = wall_s - self.wall_at_vehicle_s;
            if wall > 1e-4 {
                let rate = ((t_s - last.t_s) / wall).clamp(0.1, 10_000.0);
                self.clock_rate = Some(self.clock_rate.map_or(rate, |r| 0.9 * r + 0.1 * rate));
            }
        }
        self.wall_at_vehicle_s = wall_s;
        self.vehicle = Some(VehicleSample {
            t_s,
            position,
            velocity,
            attitude,
            acceleration,
        });
        Ok(())
    }

    /// A load ODOMETRY (position and velocity NED) stamped `stamp_s` on the load tracker's clock: the
    /// autopilot's, or its own, mapped to the autopilot's through both TIMESYNCs.
    pub fn load(&mut self, stamp_s: f64, position: Vec3, velocity: Vec3) -> Result<(), Rejected> {
        if !(stamp_s.is_finite() && finite(&position) && finite(&velocity)) {
            return Err(Rejected::NonFinite);
        }
        let t_s = match &self.load_tracker_clock {
            None => stamp_s,
            Some(clock) => {
                if !clock.is_synced() {
                    return Err(Rejected::Unsynced);
                }
                let wall = clock.wall_s(stamp_s).ok_or(Rejected::Unsynced)?;
                self.autopilot_time_at(wall).ok_or(Rejected::Unsynced)?
            }
        };
        if self.load.is_some_and(|l| t_s < l.t_s - CLOCK_RESET_S) {
            self.load = None;
        }
        if self.load.is_some_and(|l| t_s <= l.t_s) {
            return Err(Rejected::OutOfOrder);
        }
        self.load = Some(LoadSample {
            t_s,
            position,
            velocity,
        });
        Ok(())
    }

    /// The autopilot's time at wall time `wall_s`: by TIMESYNC once it has measured the clock, else
    /// extrapolated from the last vehicle sample by the rate its stamps show (which leaves out the
    /// link's latency).
    pub fn autopilot_time_at(&self, wall_s: f64) -> Option<f64> {
        if self.autopilot_clock.is_synced() {
            return self.autopilot_clock.remote_s(wall_s);
        }
        let v = self.vehicle?;
        Some(v.t_s + (wall_s - self.wall_at_vehicle_s) * self.clock_rate.unwrap_or(1.0))
    }

    /// The autopilot's time now; never before its newest sample.
    pub fn now_s(&self, wall_s: f64) -> Option<f64> {
        let newest = self.vehicle?.t_s;
        Some(self.autopilot_time_at(wall_s)?.max(newest))
    }

    /// Ages of both states at autopilot time `now_s`.
    pub fn ages(&self, now_s: f64) -> Ages {
        Ages {
            vehicle_s: self.vehicle.map(|v| now_s - v.t_s),
            load_s: self.load.map(|l| now_s - l.t_s),
        }
    }

    /// The time of the latest load sample.
    pub fn load_time_s(&self) -> Option<f64> {
        self.load.map(|l| l.t_s)
    }

    /// Both bodies as the control core takes them, at the time of the load sample.
    ///
    /// The two streams are not synchronized, and the momentum estimator needs both velocities at one
    /// instant (10 ms of skew at 1 m/s^2 is 0.2 N of estimate): the vehicle is brought to the load's
    /// time with its last finite-difference acceleration, over at most 50 ms.
    pub fn measurement(&self) -> Option<Measurement> {
        let (v, l) = (self.vehicle?, self.load?);
        let skew = (l.t_s - v.t_s).clamp(-0.05, 0.05);
        Some(Measurement {
            vehicle_position_ned_m: v.position
                + v.velocity * skew
                + v.acceleration * (0.5 * skew * skew),
            vehicle_velocity_ned_mps: v.velocity + v.acceleration * skew,
            vehicle_attitude: v.attitude,
            load_position_ned_m: l.position,
            load_velocity_ned_mps: l.velocity,
        })
    }

    /// The vehicle's heading, rad.
    pub fn yaw_rad(&self) -> f64 {
        self.vehicle.map_or(0.0, |v| v.attitude.euler_angles().2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_nan_and_stale_reorders_and_rotates_body_velocity() {
        let mut s = StateTracker::default();
        let yawed = Quat::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        assert_eq!(
            s.vehicle(
                1.0,
                Vec3::new(f64::NAN, 0.0, 0.0),
                Vec3::zeros(),
                yawed,
                0.0
            ),
            Err(Rejected::NonFinite)
        );
        s.vehicle(1.0, Vec3::zeros(), Vec3::new(1.0, 0.0, 0.0), yawed, 0.0)
            .unwrap();
        assert_eq!(
            s.vehicle(0.99, Vec3::zeros(), Vec3::zeros(), yawed, 0.01),
            Err(Rejected::OutOfOrder)
        );
        s.load(1.0, Vec3::new(0.0, 0.0, 1.2), Vec3::zeros())
            .unwrap();
        let m = s.measurement().unwrap();
        // Heading east, forward is east.
        assert!((m.vehicle_velocity_ned_mps - Vec3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn a_clock_reset_starts_over_instead_of_refusing_forever() {
        let mut s = StateTracker::default();
        s.vehicle(100.0, Vec3::zeros(), Vec3::zeros(), Quat::identity(), 0.0)
            .unwrap();
        s.load(100.0, Vec3::new(0.0, 0.0, 1.2), Vec3::zeros())
            .unwrap();
        // A small step back is a reordered datagram; a large one is a reboot.
        assert_eq!(
            s.vehicle(99.5, Vec3::zeros(), Vec3::zeros(), Quat::identity(), 0.1),
            Err(Rejected::OutOfOrder)
        );
        s.vehicle(0.5, Vec3::zeros(), Vec3::zeros(), Quat::identity(), 0.2)
            .unwrap();
        assert!(s.measurement().is_none(), "the old load state is void too");
        s.load(0.5, Vec3::new(0.0, 0.0, 1.2), Vec3::zeros())
            .unwrap();
        assert!(s.measurement().is_some());
    }

    #[test]
    fn clock_follows_the_autopilot_at_its_rate() {
        let mut s = StateTracker::default();
        for k in 0..20 {
            // The autopilot's clock runs 10x the wall (SITL at --speedup 10).
            s.vehicle(
                k as f64 * 0.1,
                Vec3::zeros(),
                Vec3::zeros(),
                Quat::identity(),
                k as f64 * 0.01,
            )
            .unwrap();
        }
        let now = s.now_s(0.19 + 0.005).unwrap();
        assert!((now - 1.95).abs() < 1e-6, "{now}");
        assert_eq!(s.ages(now).load_s, None);
    }

    #[test]
    fn an_own_clock_tracker_is_mapped_through_both_timesyncs() {
        let mut s = StateTracker::new(LoadClock::Own);
        assert_eq!(
            s.load(5.0, Vec3::zeros(), Vec3::zeros()),
            Err(Rejected::Unsynced)
        );
        // Autopilot clock = 10 x wall + 3; the tracker's = wall + 1000.
        for k in 0..10 {
            let wall = 0.1 * k as f64;
            let ts1 = s.autopilot_clock.request(wall);
            s.autopilot_clock
                .reply(((3.0 + 10.0 * wall) * 1e9) as i64, ts1, wall)
                .unwrap();
            let clock = s.load_tracker_clock.as_mut().unwrap();
            let ts1 = clock.request(wall);
            clock
                .reply(((1000.0 + wall) * 1e9) as i64, ts1, wall)
                .unwrap();
        }
        s.vehicle(12.0, Vec3::zeros(), Vec3::zeros(), Quat::identity(), 0.9)
            .unwrap();
        // Stamped 1000.9 on the tracker: wall 0.9, autopilot 12.0.
        s.load(1000.9, Vec3::new(0.0, 0.0, 1.2), Vec3::zeros())
            .unwrap();
        assert!((s.load_time_s().unwrap() - 12.0).abs() < 1e-6);
        assert!((s.now_s(1.0).unwrap() - 13.0).abs() < 1e-6);
    }
}
