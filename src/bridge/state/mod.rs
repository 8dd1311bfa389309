//! The bridge's picture of the two bodies, from the autopilot's and the load tracker's messages,
//! on the autopilot's clock. Pure: wall time comes in as an argument.
//!
//! Its length is its unit tests' (about 500 lines): the clocks, reorders, resets and the relative
//! form's cases read best beside the tracker they check. The relative samples' alignment and the
//! vehicle's samples brought to an instant are the modules `alignment` and `vehicle_sample`.

use super::arrival_clock::ArrivalClock;
use super::clock::ClockSync;
use super::config::{AutopilotClock, LoadClock};
use slungload_core::{Measurement, Quat, Vec3};
use std::collections::VecDeque;

mod alignment;
mod vehicle_sample;

use alignment::Alignment;
use vehicle_sample::{VehicleAt, VehicleSample, MAX_EXTRAPOLATION_S};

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
    /// Relative to the vehicle, before any vehicle state has come to make it absolute.
    NoVehicle,
    /// In a frame the bridge does not take.
    UnknownFrame,
}

/// The longest a relative load sample waits for the vehicle's attitudes around its instant (the
/// vehicle samples up to two interval middles past it, [`StateTracker::turn_at`]), counted from
/// the latest load sample, s: three vehicle samples lost in a row at 100 Hz, and the link's jitter.
/// Beyond, it is made absolute with
/// the latest vehicle state brought forward. Brought forward, a vehicle's body rates are off by
/// their angular acceleration's error: in the fault grid's cell of 20 % loss, 20 ms and dropouts
/// (motion capture in the relative form, so the sensor adds nothing), a fifth of the load samples
/// were brought forward with a wait of 25 ms, and their velocity was 0.08-0.10 m/s off (RMS),
/// against 0.007 m/s for those between two vehicle samples, 0.036-0.045 m/s for all; with 50 ms
/// and the samples queued, 0-5 of 3300 a flight were, and all were 0.012-0.028 m/s off (4 flights
/// each).
const RELATIVE_WAIT_S: f64 = 0.05;

/// At most this many relative load samples wait at once (50 ms at 250 Hz, and more): beyond, the
/// oldest is made absolute with what there is.
const RELATIVE_QUEUE: usize = 16;

/// How many vehicle samples are kept before the latest: 256 ms at 250 Hz, 640 ms at 100 Hz. A
/// load sample's instant lags the vehicle's by 10-20 ms, but the thrust over a gap in the load's
/// samples is integrated along the vehicle's attitudes back to the gap's start, and a gap may last
/// up to `load_stale_s` (200 ms) before the bridge holds.
const VEHICLE_HISTORY: usize = 64;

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
    /// The vehicle samples before the latest, oldest first, [`VEHICLE_HISTORY`] at most: a load
    /// sample's instant, and the start of a gap in the load's samples, lie between two of them.
    earlier_vehicle: VecDeque<VehicleSample>,
    /// The relative load samples newer than every vehicle sample, oldest first, waiting for the
    /// vehicle's state at their instants: (time on the autopilot's clock, offset, relative
    /// velocity, body FRD).
    waiting_relative: VecDeque<(f64, Vec3, Vec3)>,
    /// Where the relative samples' instants lie on the vehicle's attitude.
    alignment: Alignment,
    load: Option<LoadSample>,
    /// The autopilot's time now, and its clock's rate against the wall (1 on a real vehicle, the
    /// speedup in SITL), from the vehicle samples' stamps and arrivals.
    arrival_clock: ArrivalClock,
    /// The autopilot's clock, by TIMESYNC.
    autopilot_clock: ClockSync,
    /// The load tracker's clock, by TIMESYNC, when it stamps with a clock of its own ...
    load_tracker_clock: Option<ClockSync>,
    /// ... and the autopilot's time minus the tracker's, smoothed, s ...
    load_clock_offset_s: Option<f64>,
    /// ... measured last from the round of TIMESYNC requests with this `ts1`, ns.
    load_clock_round_ns: Option<i64>,
    /// How old the last vehicle sample was when it arrived, by TIMESYNC, s (the downlink's latency).
    vehicle_latency_s: Option<f64>,
    /// Whether the autopilot's clock is a lockstep simulation's, which does not move by itself.
    lockstep: bool,
    /// The vehicle's body rates, FRD, rad/s, from its latest attitude message: they go with the
    /// next vehicle sample.
    body_rates_frd: Vec3,
}

/// Which peer a TIMESYNC reply came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Peer {
    /// The autopilot.
    Autopilot,
    /// The load tracker.
    LoadTracker,
}

/// The weight of a new measurement of the tracker-to-autopilot clock offset.
const LOAD_OFFSET_GAIN: f64 = 0.1;

fn finite(v: &Vec3) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl StateTracker {
    /// A tracker whose load samples are stamped on `load_clock`, of an autopilot whose clock moves
    /// as `autopilot_clock` says.
    pub fn new(load_clock: LoadClock, autopilot_clock: AutopilotClock) -> Self {
        Self {
            load_tracker_clock: (load_clock == LoadClock::Own).then(ClockSync::default),
            lockstep: autopilot_clock == AutopilotClock::Lockstep,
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
        let mut angular_acceleration_frd = Vec3::zeros();
        if self
            .vehicle
            .is_some_and(|last| t_s < last.t_s - CLOCK_RESET_S)
        {
            // The autopilot rebooted: everything known on its old clock is void.
            *self = StateTracker {
                load_tracker_clock: self.load_tracker_clock.take().map(|_| ClockSync::default()),
                lockstep: self.lockstep,
                ..StateTracker::default()
            };
        }
        if let Some(last) = self.vehicle {
            if t_s <= last.t_s {
                return Err(Rejected::OutOfOrder);
            }
            acceleration = (velocity - last.velocity) / (t_s - last.t_s);
            angular_acceleration_frd = (self.body_rates_frd - last.rates_frd) / (t_s - last.t_s);
        }
        if let Some(now) = self.autopilot_clock.remote_s(wall_s) {
            self.vehicle_latency_s = Some(now - t_s);
        }
        self.arrival_clock.arrived(t_s, wall_s);
        if let Some(last) = self.vehicle {
            if self.earlier_vehicle.len() == VEHICLE_HISTORY {
                self.earlier_vehicle.pop_front();
            }
            self.earlier_vehicle.push_back(last);
        }
        self.vehicle = Some(VehicleSample {
            t_s,
            position,
            velocity,
            attitude,
            acceleration,
            rates_frd: self.body_rates_frd,
            angular_acceleration_frd,
        });
        // Those whose instants the vehicle's attitude now covers. Refused only if a newer load came
        // meanwhile.
        self.release_waiting(|tracker, t, _| tracker.turn_known_at(t));
        Ok(())
    }

    /// A load ODOMETRY (position and velocity NED) stamped `stamp_s` on the load tracker's clock: the
    /// autopilot's, or its own, mapped to the autopilot's through both TIMESYNCs.
    pub fn load(&mut self, stamp_s: f64, position: Vec3, velocity: Vec3) -> Result<(), Rejected> {
        if !(stamp_s.is_finite() && finite(&position) && finite(&velocity)) {
            return Err(Rejected::NonFinite);
        }
        let t_s = self.load_time_on_autopilot_clock(stamp_s)?;
        self.take_load(t_s, position, velocity)
    }

    /// A load sample relative to the vehicle, from a sensor on it (an encoder at the hook, a camera
    /// looking down): `offset_body_m` from the vehicle's body origin to the load and
    /// `velocity_rel_body_mps` the load's velocity relative to the vehicle, both in body FRD,
    /// stamped as [`Self::load`]'s. Made absolute with the vehicle's state at the sample's instant
    /// ([`Self::make_absolute`]); a sample whose instant the vehicle's attitudes do not cover yet
    /// (two interval middles past it, [`Self::turn_at`]: 10-30 ms of PX4's ODOMETRY) waits, in
    /// turn, for the vehicle samples that do (at most [`RELATIVE_WAIT_S`]), and is taken when they
    /// come.
    pub fn load_relative(
        &mut self,
        stamp_s: f64,
        offset_body_m: Vec3,
        velocity_rel_body_mps: Vec3,
    ) -> Result<(), Rejected> {
        if !(stamp_s.is_finite() && finite(&offset_body_m) && finite(&velocity_rel_body_mps)) {
            return Err(Rejected::NonFinite);
        }
        let t_s = self.load_time_on_autopilot_clock(stamp_s)?;
        let latest = self.vehicle.ok_or(Rejected::NoVehicle)?;
        if self.waiting_relative.back().is_some_and(|w| t_s <= w.0) {
            return Err(Rejected::OutOfOrder);
        }
        // Those whose vehicle samples never came go with what there is.
        self.release_waiting(|_, t, waiting| {
            t_s - t > RELATIVE_WAIT_S || waiting >= RELATIVE_QUEUE
        });
        let sample = (t_s, offset_body_m, velocity_rel_body_mps);
        let waits = !self.waiting_relative.is_empty() || !self.turn_known_at(t_s);
        if waits && t_s - latest.t_s <= RELATIVE_WAIT_S {
            // Not yet covered by the vehicle's attitudes (its samples are still to come, were lost,
            // or are late): it waits for them rather than being made absolute with an attitude and
            // rates extrapolated over the gap. At 1.2 m below a vehicle turning at 5 rad/s, `w x r` is
            // 6 m/s, and an extrapolated rate a tenth off put the load's velocity 0.5 m/s off
            // (measured, 20 % loss). Later samples queue behind it, so a vehicle stream that
            // always comes later than the load's delays the load's samples and loses none.
            self.waiting_relative.push_back(sample);
            return Ok(());
        }
        self.release_waiting(|_, _, _| true);
        self.make_absolute(sample)
    }

    /// Makes the waiting relative samples absolute, oldest first, while `due(self, its time, how
    /// many wait)` holds.
    fn release_waiting(&mut self, due: impl Fn(&Self, f64, usize) -> bool) {
        while let Some(&waiting) = self
            .waiting_relative
            .front()
            .filter(|w| due(self, w.0, self.waiting_relative.len()))
        {
            self.waiting_relative.pop_front();
            let _ = self.make_absolute(waiting);
        }
    }

    /// A relative load sample made absolute with the vehicle's state at its instant:
    /// `p_L = p_V + R r`, `v_L = v_V + R (v_rel + w x r)`, with `w` the body rates. The vehicle's
    /// turn (`R`, `w`) is taken where its attitude shows the sample's instant ([`Alignment`]),
    /// and from the attitude alone ([`Self::turn_at`]); its position and velocity, which change
    /// slowly, at the stamp.
    fn make_absolute(
        &mut self,
        (t_s, offset_body_m, velocity_rel_body_mps): (f64, Vec3, Vec3),
    ) -> Result<(), Rejected> {
        let latest = self.vehicle.ok_or(Rejected::NoVehicle)?;
        let at = self.vehicle_at(t_s).ok_or(Rejected::NoVehicle)?;
        let shift_s = self.alignment.shift_s;
        let turn_s = t_s + shift_s;
        let (attitude, rates_frd, measured) = match self.turn_at(turn_s) {
            Some((attitude, rates)) => (attitude, rates, true),
            // Past the attitudes kept (their samples were lost): the latest attitude turned
            // forward, at the rates the vehicle reported.
            None => {
                let turned = self.vehicle_at(turn_s).ok_or(Rejected::NoVehicle)?;
                let attitude = if turn_s > latest.t_s {
                    latest.turned_to(turn_s)
                } else {
                    turned.attitude
                };
                (attitude, turned.rates_frd, false)
            }
        };
        let cable = attitude * offset_body_m;
        let position = at.position + cable;
        let relative = velocity_rel_body_mps + rates_frd.cross(&offset_body_m);
        let taken = self.take_load(t_s, position, at.velocity + attitude * relative);
        if taken.is_ok() && measured {
            let turning = attitude * rates_frd.cross(&offset_body_m);
            self.alignment.take(t_s, cable, turning, shift_s);
        }
        taken
    }

    /// Whether the vehicle's attitude is known well enough around `t_s` (a relative sample's stamp,
    /// shifted by the alignment) to turn the sample with: [`Self::turn_at`] has its samples.
    fn turn_known_at(&self, t_s: f64) -> bool {
        self.turn_at(t_s + self.alignment.shift_s).is_some()
    }

    /// The estimated shift between the relative load samples' stamps and the vehicle's attitude, s:
    /// the attitude the vehicle reported at `t + shift` is the one at the sample stamped `t`.
    pub fn relative_alignment_s(&self) -> f64 {
        self.alignment.shift_s
    }

    /// The vehicle's body rates, FRD, rad/s, as its attitude message gives them: they go with the
    /// vehicle sample that comes next (PX4's ODOMETRY carries both; ArduPilot's
    /// ATTITUDE_QUATERNION comes before its LOCAL_POSITION_NED).
    pub fn body_rates(&mut self, rates_frd: Vec3) {
        if finite(&rates_frd) {
            self.body_rates_frd = rates_frd;
        }
    }

    fn load_time_on_autopilot_clock(&self, stamp_s: f64) -> Result<f64, Rejected> {
        match (&self.load_tracker_clock, self.load_clock_offset_s) {
            (None, _) => Ok(stamp_s),
            (Some(_), Some(offset)) => Ok(stamp_s + offset),
            (Some(_), None) => Err(Rejected::Unsynced),
        }
    }

    fn take_load(&mut self, t_s: f64, position: Vec3, velocity: Vec3) -> Result<(), Rejected> {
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

    /// A TIMESYNC request to send to `peer` now: its `ts1` (`None`: that peer's clock is not needed).
    pub fn timesync_request(&mut self, peer: Peer, wall_s: f64) -> Option<i64> {
        match peer {
            Peer::Autopilot => Some(self.autopilot_clock.request(wall_s)),
            Peer::LoadTracker => self.load_tracker_clock.as_mut().map(|c| c.request(wall_s)),
        }
    }

    /// A TIMESYNC reply `(tc1, ts1)` from `peer` at `wall_s`. Returns whether that peer's clock has
    /// just become known.
    pub fn timesync_reply(&mut self, peer: Peer, tc1_ns: i64, ts1_ns: i64, wall_s: f64) -> bool {
        let clock = match peer {
            Peer::Autopilot => &mut self.autopilot_clock,
            Peer::LoadTracker => match &mut self.load_tracker_clock {
                Some(c) => c,
                None => return false,
            },
        };
        let was_synced = clock.is_synced();
        let taken = clock.reply(tc1_ns, ts1_ns, wall_s).is_ok();
        let became_synced = !was_synced && clock.is_synced();
        if taken {
            self.measure_load_clock_offset();
        }
        became_synced
    }

    /// The tracker's clock against the autopilot's, from the two raw exchanges of one round of
    /// requests (sent at the same instant, answered within a round trip of each other). What they
    /// share (a SITL's clock that slipped behind the wall, the link's jitter) cancels in their
    /// difference. The two smoothed clocks would not do: once one of them refuses a round that
    /// the other takes, they disagree for seconds about a step both peers made.
    fn measure_load_clock_offset(&mut self) {
        let Some(tracker) = &self.load_tracker_clock else {
            return;
        };
        let (Some(a), Some(t), Some(rate)) = (
            self.autopilot_clock.last_taken(),
            tracker.last_taken(),
            self.autopilot_clock.rate(),
        ) else {
            return;
        };
        if a.ts1_ns != t.ts1_ns || self.load_clock_round_ns == Some(a.ts1_ns) {
            return;
        }
        self.load_clock_round_ns = Some(a.ts1_ns);
        // The autopilot's time at the tracker's midpoint, a few microseconds away.
        let sample = a.peer_s + rate * (t.mid_wall_s - a.mid_wall_s) - t.peer_s;
        self.load_clock_offset_s = Some(match self.load_clock_offset_s {
            Some(o) if (sample - o).abs() < CLOCK_RESET_S => o + LOAD_OFFSET_GAIN * (sample - o),
            _ => sample,
        });
    }

    /// The autopilot's clock by TIMESYNC, for the log.
    pub fn autopilot_clock(&self) -> &ClockSync {
        &self.autopilot_clock
    }

    /// How old the last vehicle sample was when it arrived, s (once TIMESYNC knows the clock).
    pub fn vehicle_latency_s(&self) -> Option<f64> {
        self.vehicle_latency_s
    }

    /// The autopilot clock's rate against the wall: from the samples' stamps, else by TIMESYNC, else 1.
    pub fn clock_rate(&self) -> f64 {
        self.arrival_clock
            .rate()
            .or(self.autopilot_clock.rate())
            .unwrap_or(1.0)
    }

    /// The autopilot's time now, extrapolated at the rate its stamps show from the vehicle samples
    /// that arrived with the least delay ([`ArrivalClock`]), so that it carries the downlink's least
    /// latency and not each sample's jitter.
    ///
    /// Not by TIMESYNC: a SITL that stalls stops its clock, which no wall-clock model foresees, and
    /// the staleness failsafes must not fire on the model's error. The latency this leaves out is
    /// measured by TIMESYNC and reported apart ([`Self::vehicle_latency_s`]).
    ///
    /// Under [`AutopilotClock::Lockstep`], the newest stamp heard: the simulation waits for the
    /// bridge, so its clock is where its last sample left it, however long the bridge took.
    pub fn now_s(&self, wall_s: f64) -> Option<f64> {
        let v = self.vehicle?;
        if self.lockstep {
            return Some(self.load.map_or(v.t_s, |l| l.t_s.max(v.t_s)));
        }
        // Fed every vehicle sample taken, the clock is never behind the latest one's stamp.
        self.arrival_clock.now_s(wall_s)
    }

    /// Ages of both states at autopilot time `now_s`.
    pub fn ages(&self, now_s: f64) -> Ages {
        Ages {
            vehicle_s: self.vehicle.map(|v| now_s - v.t_s),
            load_s: self.load.map(|l| now_s - l.t_s),
        }
    }

    /// Puts the latest load sample, taken at `t_s`, at `position` and `velocity` (NED): the
    /// sample as filtered. Nothing changes unless the latest sample is of `t_s`, or if a value is
    /// not finite.
    pub fn refine_load(&mut self, t_s: f64, position: Vec3, velocity: Vec3) {
        if let Some(load) = self.load.as_mut().filter(|l| l.t_s == t_s) {
            if finite(&position) && finite(&velocity) {
                load.position = position;
                load.velocity = velocity;
            }
        }
    }

    /// The time of the latest load sample.
    pub fn load_time_s(&self) -> Option<f64> {
        self.load.map(|l| l.t_s)
    }

    /// Both bodies as the control core takes them, at the time of the load sample.
    pub fn measurement(&self) -> Option<Measurement> {
        self.measurement_at(self.load?.t_s)
    }

    /// Both bodies at autopilot time `t_s`.
    ///
    /// The two streams are not synchronized, and the momentum estimator needs both velocities at one
    /// instant (10 ms of skew at 1 m/s^2 is 0.2 N of estimate): the vehicle is taken between its
    /// samples around `t_s`, or brought from its latest with its finite-difference accelerations,
    /// and the load from its last sample at constant velocity, over at most
    /// [`MAX_EXTRAPOLATION_S`] (beyond that, the staleness failsafes act).
    pub fn measurement_at(&self, t_s: f64) -> Option<Measurement> {
        let l = self.load?;
        let vehicle = self.vehicle_at(t_s)?;
        let dl = (t_s - l.t_s).clamp(-MAX_EXTRAPOLATION_S, MAX_EXTRAPOLATION_S);
        Some(Measurement {
            vehicle_position_ned_m: vehicle.position,
            vehicle_velocity_ned_mps: vehicle.velocity,
            vehicle_attitude: vehicle.attitude,
            load_position_ned_m: l.position + l.velocity * dl,
            load_velocity_ned_mps: l.velocity,
        })
    }

    /// The vehicle at autopilot time `t_s`: between the two samples around it when it is older than
    /// the latest, else brought from the nearest sample ([`VehicleSample::at`]).
    fn vehicle_at(&self, t_s: f64) -> Option<VehicleAt> {
        let latest = self.vehicle?;
        let mut later = latest;
        if t_s < latest.t_s {
            for earlier in self.earlier_vehicle.iter().rev() {
                if earlier.t_s <= t_s {
                    return Some(VehicleAt::between(earlier, &later, t_s));
                }
                later = *earlier;
            }
        }
        Some(later.at(t_s))
    }

    /// The `i`-th vehicle sample kept, oldest first; the latest is the last.
    fn kept(&self, i: usize) -> Option<&VehicleSample> {
        match i.cmp(&self.earlier_vehicle.len()) {
            std::cmp::Ordering::Less => self.earlier_vehicle.get(i),
            std::cmp::Ordering::Equal => self.vehicle.as_ref(),
            std::cmp::Ordering::Greater => None,
        }
    }

    /// The vehicle's mean body rates (FRD) over the `i`-th interval between the samples kept, from
    /// their two attitudes, and the interval's middle.
    fn interval_turn(&self, i: usize) -> Option<(f64, Vec3)> {
        let (a, b) = (self.kept(i)?, self.kept(i + 1)?);
        let h = b.t_s - a.t_s;
        (h > 0.0).then(|| {
            (
                0.5 * (a.t_s + b.t_s),
                (a.attitude.inverse() * b.attitude).scaled_axis() / h,
            )
        })
    }

    /// The vehicle's attitude and body rates (FRD) at `t_s`, from its attitudes alone: `None`
    /// unless the middles of two intervals between samples lie on either side of it.
    ///
    /// The rates are the attitude's: the mean rate over each interval, at its middle, and a cubic
    /// through them (slopes by central differences); the attitude is the nearer sample's, turned
    /// at the rate half-way. Not the rates the autopilot reports: how far they lag its attitude is
    /// the firmware's (PX4 SITL's ODOMETRY rates were 4 ms later than its attitude, against the
    /// truth, as if the mean of its last integration interval); the attitude is what the position `R r` is made with, and the rates must be its own. At the
    /// load's instants on PX4 SITL (the 5-10 Hz of its attitude loop, samples 8-16 ms apart) these
    /// were 0.010 rad/s off the truth (RMS, of 0.65); a straight line through the middles 0.018;
    /// the reported rates, through the same cubic, 0.010 only when shifted by their own lag.
    fn turn_at(&self, t_s: f64) -> Option<(Quat, Vec3)> {
        let kept = self.earlier_vehicle.len() + usize::from(self.vehicle.is_some());
        // Intervals 0..kept-1; the one whose middle is the last at or before t_s needs one
        // interval before it and two after.
        let j = (1..kept.checked_sub(3)?).rev().find(|&j| {
            self.interval_turn(j)
                .is_some_and(|(middle, _)| middle <= t_s)
        })?;
        let (m0, w0) = self.interval_turn(j - 1)?;
        let (m1, w1) = self.interval_turn(j)?;
        let (m2, w2) = self.interval_turn(j + 1)?;
        let (m3, w3) = self.interval_turn(j + 2)?;
        if t_s > m2 {
            return None;
        }
        let (d1, d2) = ((w2 - w0) / (m2 - m0), (w3 - w1) / (m3 - m1));
        let h = m2 - m1;
        let rate = |t: f64| {
            let s = ((t - m1) / h).clamp(0.0, 1.0);
            let (s2, s3) = (s * s, s * s * s);
            w1 * (2.0 * s3 - 3.0 * s2 + 1.0)
                + d1 * (h * (s3 - 2.0 * s2 + s))
                + w2 * (-2.0 * s3 + 3.0 * s2)
                + d2 * (h * (s3 - s2))
        };
        let (a, b) = (self.kept(j)?, self.kept(j + 1)?);
        let near = if t_s - a.t_s <= b.t_s - t_s { a } else { b };
        let attitude =
            near.attitude * Quat::from_scaled_axis(rate(0.5 * (near.t_s + t_s)) * (t_s - near.t_s));
        Some((attitude, rate(t_s)))
    }

    /// `int T(t) r3(t) dt` from `from_s` to `to_s`, NED, in the units of `thrust` (times s): the
    /// thrust `thrust(t)` along the body z axis the vehicle reported, by the trapezoid over its
    /// samples between the two instants. `None` where the thrust or the vehicle is unknown.
    pub fn thrust_impulse(
        &self,
        from_s: f64,
        to_s: f64,
        thrust: impl Fn(f64) -> Option<f64>,
    ) -> Option<Vec3> {
        let thrust_vector =
            |t_s: f64| Some(self.vehicle_at(t_s)?.attitude * (Vec3::z() * thrust(t_s)?));
        let inside = self
            .earlier_vehicle
            .iter()
            .chain(self.vehicle.iter())
            .map(|v| v.t_s)
            .filter(|&t_s| from_s < t_s && t_s < to_s);
        let mut last = (from_s, thrust_vector(from_s)?);
        let mut impulse = Vec3::zeros();
        for t_s in inside.chain(std::iter::once(to_s)) {
            let here = thrust_vector(t_s)?;
            impulse += (last.1 + here) * (0.5 * (t_s - last.0));
            last = (t_s, here);
        }
        Some(impulse)
    }

    /// The vehicle's velocity at its last sample, NED, m/s.
    pub fn vehicle_velocity_ned_mps(&self) -> Option<Vec3> {
        self.vehicle.map(|v| v.velocity)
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
    fn a_refined_load_is_the_latest_sample_only_and_never_a_non_finite_one() {
        let mut s = StateTracker::default();
        s.vehicle(1.0, Vec3::zeros(), Vec3::zeros(), Quat::identity(), 0.0)
            .unwrap();
        s.load(1.0, Vec3::new(0.0, 0.0, 1.2), Vec3::zeros())
            .unwrap();
        let filtered = (Vec3::new(0.01, 0.0, 1.2), Vec3::new(0.02, 0.0, 0.0));
        // Of another instant, or not finite: nothing changes.
        s.refine_load(0.99, filtered.0, filtered.1);
        s.refine_load(1.0, filtered.0, Vec3::new(f64::NAN, 0.0, 0.0));
        let m = s.measurement().unwrap();
        assert_eq!(m.load_position_ned_m, Vec3::new(0.0, 0.0, 1.2));
        assert_eq!(m.load_velocity_ned_mps, Vec3::zeros());
        s.refine_load(1.0, filtered.0, filtered.1);
        let m = s.measurement().unwrap();
        assert_eq!((m.load_position_ned_m, m.load_velocity_ned_mps), filtered);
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

    /// 20 vehicle samples whose stamps run 10x the wall (a SITL at --speedup 10): 0.1 s apart on
    /// the autopilot's clock, 10 ms apart on the wall.
    fn at_ten_times_the_wall(s: &mut StateTracker) {
        for k in 0..20 {
            s.vehicle(
                k as f64 * 0.1,
                Vec3::zeros(),
                Vec3::zeros(),
                Quat::identity(),
                k as f64 * 0.01,
            )
            .unwrap();
        }
    }

    #[test]
    fn a_load_relative_to_the_turning_vehicle_is_made_absolute() {
        let mut s = StateTracker::default();
        // Heading east (90° yaw) at t = 1 s, turning at 1 rad/s, moving north at 2 m/s, at 100 Hz.
        let attitude =
            |t: f64| Quat::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2 + t - 1.0);
        let vehicle = |s: &mut StateTracker, t: f64| {
            s.body_rates(Vec3::new(0.0, 0.0, 1.0));
            let position = Vec3::new(1.0 + 2.0 * (t - 1.0), 2.0, -5.0);
            let body_velocity = attitude(t).inverse() * Vec3::new(2.0, 0.0, 0.0);
            s.vehicle(t, position, body_velocity, attitude(t), t)
                .unwrap();
        };
        for k in 90..=100 {
            vehicle(&mut s, f64::from(k) * 0.01);
        }
        // The load 0.5 m ahead of the vehicle and 1.1 m below, still relative to it, of the
        // latest vehicle sample's instant: it waits for the attitudes after it.
        s.load_relative(1.0, Vec3::new(0.5, 0.0, 1.1), Vec3::zeros())
            .unwrap();
        vehicle(&mut s, 1.01);
        assert_eq!(s.load_time_s(), None, "waiting for the attitude after 1.01");
        vehicle(&mut s, 1.02);
        assert_eq!(s.load_time_s(), Some(1.0));
        let m = s.measurement().unwrap();
        // Ahead is east; the turn carries the load toward the north-west: w x r = (0, 0.5, 0)
        // in body, which is (-0.5, 0, 0) in NED.
        assert!((m.load_position_ned_m - Vec3::new(1.0, 2.5, -3.9)).norm() < 1e-9);
        assert!((m.load_velocity_ned_mps - Vec3::new(1.5, 0.0, 0.0)).norm() < 1e-9);
        // Straight below the turning vehicle, it moves with it. Newer than the vehicle's state,
        // the sample waits for the vehicle samples after it, and is taken then.
        s.load_relative(1.027, Vec3::new(0.0, 0.0, 1.2), Vec3::zeros())
            .unwrap();
        for t in [1.03, 1.04] {
            vehicle(&mut s, t);
            assert_eq!(s.load_time_s(), Some(1.0), "waiting at {t}");
        }
        vehicle(&mut s, 1.05);
        assert_eq!(s.load_time_s(), Some(1.027));
        assert!(
            (s.measurement_at(1.027).unwrap().load_velocity_ned_mps - Vec3::new(2.0, 0.0, 0.0))
                .norm()
                < 1e-9
        );
        // Far newer than the vehicle's state (its stream stalled): taken at once, extrapolated.
        s.load_relative(
            1.05 + 2.0 * RELATIVE_WAIT_S,
            Vec3::new(0.0, 0.0, 1.2),
            Vec3::zeros(),
        )
        .unwrap();
        assert_eq!(s.load_time_s(), Some(1.05 + 2.0 * RELATIVE_WAIT_S));
    }

    /// A load tracker faster than the autopilot's telemetry: each relative sample comes 15 ms
    /// before the vehicle sample of its instant. Each waits for the vehicle's attitudes around
    /// its instant (two samples after it), behind the others, and is taken when they come: none
    /// is lost, none is brought forward.
    #[test]
    fn relative_samples_queue_for_a_vehicle_stream_that_comes_later() {
        let mut s = StateTracker::default();
        let vehicle = |s: &mut StateTracker, k: u32| {
            let t = f64::from(k) * 0.01;
            // Moving north at t m/s, rolling at 1 rad/s.
            s.body_rates(Vec3::new(1.0, 0.0, 0.0));
            let attitude = Quat::from_euler_angles(t, 0.0, 0.0);
            let body_velocity = attitude.inverse() * Vec3::new(t, 0.0, 0.0);
            s.vehicle(t, Vec3::zeros(), body_velocity, attitude, t)
                .unwrap();
        };
        // w x r: (1, 0, 0) x (0, 0, 1.2) = (0, -1.2, 0) in body, rolled; and the vehicle's own
        // velocity.
        let expected = |t: f64| Vec3::new(t, -1.2 * t.cos(), -1.2 * t.sin());
        let below = Vec3::new(0.0, 0.0, 1.2);
        for k in 0..5 {
            vehicle(&mut s, k);
        }
        for k in 6..50 {
            s.load_relative(f64::from(k) * 0.01, below, Vec3::zeros())
                .unwrap();
            vehicle(&mut s, k - 1);
            if k >= 9 {
                let taken = s.load_time_s().unwrap();
                assert!(
                    (taken - f64::from(k - 3) * 0.01).abs() < 1e-12,
                    "{k}: {taken}"
                );
                let m = s.measurement_at(taken).unwrap();
                assert!(
                    (m.load_velocity_ned_mps - expected(taken)).norm() < 1e-9,
                    "{k}: {}",
                    m.load_velocity_ned_mps
                );
            }
        }
        // Two vehicle samples lost (0.49, 0.50): the load samples wait for the attitudes after
        // them, and are taken, in turn, when those come.
        s.load_relative(0.50, below, Vec3::zeros()).unwrap();
        s.load_relative(0.51, below, Vec3::zeros()).unwrap();
        vehicle(&mut s, 51);
        assert!((s.load_time_s().unwrap() - 0.47).abs() < 1e-12);
        vehicle(&mut s, 52);
        assert!((s.load_time_s().unwrap() - 0.49).abs() < 1e-12);
        vehicle(&mut s, 53);
        let taken = s.load_time_s().unwrap();
        assert!((taken - 0.51).abs() < 1e-12, "{taken}");
        let m = s.measurement_at(taken).unwrap();
        assert!((m.load_velocity_ned_mps - expected(taken)).norm() < 1e-9);
        // One that comes out of order behind a waiting one is refused.
        s.load_relative(0.53, below, Vec3::zeros()).unwrap();
        assert_eq!(
            s.load_relative(0.52, below, Vec3::zeros()),
            Err(Rejected::OutOfOrder)
        );
    }

    /// The vehicle's turn between its samples, from its attitudes alone: rolling at 5 Hz, as an
    /// attitude loop does, sampled as PX4 SITL's ODOMETRY came (8, 8, 8 and 16 ms apart), with the
    /// rates it reports a sample late. Between two samples the attitude and the rates are the
    /// truth's within what a cubic through the samples allows; the reported rates would be far
    /// off.
    #[test]
    fn the_turn_between_samples_comes_from_the_attitudes() {
        let mut s = StateTracker::default();
        let omega = std::f64::consts::TAU * 5.0;
        let roll = |t: f64| 0.02 * (omega * t).sin();
        let rate = |t: f64| 0.02 * omega * (omega * t).cos();
        let mut t = 0.0;
        let mut before = 0.0;
        for k in 0..60 {
            s.body_rates(Vec3::new(rate(before), 0.0, 0.0));
            s.vehicle(
                t,
                Vec3::zeros(),
                Vec3::zeros(),
                Quat::from_euler_angles(roll(t), 0.0, 0.0),
                t,
            )
            .unwrap();
            before = t;
            t += if k % 4 == 3 { 0.016 } else { 0.008 };
        }
        let (mut turned, mut reported) = (0.0f64, 0.0f64);
        for i in 0..200 {
            let t = 0.2 + 0.001 * f64::from(i);
            let (attitude, rates) = s.turn_at(t).unwrap();
            let (r, p, y) = attitude.euler_angles();
            assert!((r - roll(t)).abs() < 5e-5, "{t}: roll {r} vs {}", roll(t));
            assert!(p.abs() < 1e-12 && y.abs() < 1e-12);
            assert!(
                (rates.x - rate(t)).abs() < 0.02 * 0.02 * omega,
                "{t}: {} vs {}",
                rates.x,
                rate(t)
            );
            turned = turned.max((rates.x - rate(t)).abs());
            reported = reported.max((s.vehicle_at(t).unwrap().rates_frd.x - rate(t)).abs());
        }
        assert!(reported > 10.0 * turned, "{reported} vs {turned}");
        // Not yet known past the latest samples' middles, nor before the oldest.
        assert!(s.turn_at(before - 0.004).is_none());
        assert!(s.turn_at(0.0).is_none());
    }

    /// The load hangs still while the vehicle rocks at 6 Hz under it, as PX4's attitude loop
    /// rocks it, and an encoder on the vehicle reads the cable at the true instants. The
    /// autopilot's attitude is 3 ms late on its stamps (a lockstep clock read to its frame), and
    /// the rates it reports 4 ms later still. Made absolute with the vehicle's state at the
    /// stamps, the still load moved at 0.2 m/s (`w x r` a few ms off, at 1.2 m); turned where the
    /// vehicle's attitude shows the sample's instant, it stays still.
    #[test]
    fn a_relative_sample_is_turned_where_the_vehicle_s_attitude_shows_its_instant() {
        let mut s = StateTracker::default();
        let omega = std::f64::consts::TAU * 6.0;
        let attitude = |t: f64| {
            Quat::from_euler_angles(
                0.02 * (omega * t).sin(),
                0.015 * (0.8 * omega * t + 1.0).sin(),
                0.3,
            )
        };
        // Body rates: the attitude's derivative, by a central difference.
        let rates =
            |t: f64| (attitude(t - 1e-6).inverse() * attitude(t + 1e-6)).scaled_axis() / 2e-6;
        let cable = Vec3::new(0.1, -0.05, 1.19);
        let (late_s, rates_late_s) = (0.003, 0.004);
        // Vehicle samples every 8, 8, 8 and 16 ms; load samples every 10 ms; each sent at its
        // instant, in order.
        let mut vehicle_t = 0.0;
        let mut load_t = 0.005;
        let mut k = 0;
        let mut worst = (0.0f64, 0.0f64);
        let mut sum = (0.0f64, 0u32);
        while load_t < 4.0 {
            if vehicle_t <= load_t {
                let truth_t = vehicle_t - late_s;
                s.body_rates(rates(truth_t - rates_late_s));
                s.vehicle(
                    vehicle_t,
                    Vec3::zeros(),
                    Vec3::zeros(),
                    attitude(truth_t),
                    vehicle_t,
                )
                .unwrap();
                vehicle_t += if k % 4 == 3 { 0.016 } else { 0.008 };
                k += 1;
            } else {
                let r = attitude(load_t).inverse() * cable;
                let v_rel = -rates(load_t).cross(&r);
                s.load_relative(load_t, r, v_rel).unwrap();
                if let (Some(m), true) = (s.measurement(), load_t > 3.0) {
                    worst.0 = worst.0.max(m.load_velocity_ned_mps.norm());
                    sum = (sum.0 + m.load_velocity_ned_mps.norm_squared(), sum.1 + 1);
                    worst.1 = worst.1.max((m.load_position_ned_m - cable).norm());
                }
                load_t += 0.01;
            }
        }
        assert!(
            (s.relative_alignment_s() - late_s).abs() < 3e-4,
            "{}",
            s.relative_alignment_s()
        );
        // The rest is the cubic's, between samples up to 16 ms apart at 6 Hz.
        let rms = (sum.0 / f64::from(sum.1)).sqrt();
        assert!(rms < 0.008, "the still load moves at {rms} m/s (RMS)");
        assert!(worst.0 < 0.025, "the still load moves at {} m/s", worst.0);
        assert!(worst.1 < 5e-4, "the still load is {} m off", worst.1);
    }

    /// A vehicle rolling at a rate that grows (an attitude loop at work) and accelerating north,
    /// sampled at 100 Hz: at an instant between two samples it is where it was, within what the
    /// samples' spacing allows.
    #[test]
    fn the_vehicle_between_two_samples_is_interpolated() {
        let mut s = StateTracker::default();
        // Roll angle 20 t^2 rad/s^2 ... (rate 40 t), position 0.5 a t^2 north with a = 3 m/s^2.
        let attitude = |t: f64| Quat::from_euler_angles(20.0 * t * t, 0.0, 0.0);
        for k in 0..=20 {
            let t = 0.01 * k as f64;
            let velocity_ned = Vec3::new(3.0 * t, 0.0, 0.0);
            s.body_rates(Vec3::new(40.0 * t, 0.0, 0.0));
            s.vehicle(
                t,
                Vec3::new(1.5 * t * t, 0.0, 0.0),
                attitude(t).inverse() * velocity_ned,
                attitude(t),
                t,
            )
            .unwrap();
        }
        for t in [0.125, 0.155, 0.1951] {
            let v = s.vehicle_at(t).unwrap();
            assert!(
                (v.position.x - 1.5 * t * t).abs() < 1e-12,
                "{t}: {}",
                v.position
            );
            assert!(
                (v.velocity.x - 3.0 * t).abs() < 1e-12,
                "{t}: {}",
                v.velocity
            );
            assert!((v.rates_frd.x - 40.0 * t).abs() < 1e-12);
            // Slerp turns at the mean rate between the samples: 20 (dt/2)^2 rad off at most.
            assert!(v.attitude.angle_to(&attitude(t)) < 20.0 * 0.005 * 0.005 + 1e-9);
        }
        // Older than every sample kept: brought back from the oldest.
        assert!(s.vehicle_at(0.0).is_some());
    }

    /// The thrust over an interval, along the attitudes the vehicle reported inside it: a vehicle
    /// rolling at 2 rad/s under a constant 30 N, sampled at 100 Hz, over 0.15 s from between two
    /// samples to between two others, against the integral in closed form.
    #[test]
    fn the_thrust_impulse_follows_the_attitude_between_the_interval_s_ends() {
        let mut s = StateTracker::default();
        let roll = |t: f64| 2.0 * t;
        for k in 0..=30 {
            let t = 0.01 * k as f64;
            s.body_rates(Vec3::new(2.0, 0.0, 0.0));
            let q = Quat::from_euler_angles(roll(t), 0.0, 0.0);
            s.vehicle(t, Vec3::zeros(), Vec3::zeros(), q, t).unwrap();
        }
        let (from, to, thrust) = (0.055, 0.205, 30.0);
        let impulse = s.thrust_impulse(from, to, |_| Some(thrust)).unwrap();
        // r3 = (0, -sin(roll), cos(roll)) for a roll about north; integrated exactly.
        let exact = Vec3::new(
            0.0,
            (roll(to).cos() - roll(from).cos()) / 2.0,
            (roll(to).sin() - roll(from).sin()) / 2.0,
        ) * thrust;
        assert!((impulse - exact).norm() < 1e-3, "{impulse} vs {exact}");
        // Its two ends alone miss the curve: the chord is off by more.
        let ends = (s.vehicle_at(from).unwrap().attitude * Vec3::z()
            + s.vehicle_at(to).unwrap().attitude * Vec3::z())
            * (0.5 * thrust * (to - from));
        assert!((ends - exact).norm() > 10.0 * (impulse - exact).norm());
        // Where the thrust is not known, nothing is made up.
        assert_eq!(
            s.thrust_impulse(from, to, |t| (t > 0.1).then_some(thrust)),
            None
        );
    }

    #[test]
    fn a_relative_load_needs_a_vehicle_state() {
        let mut s = StateTracker::default();
        assert_eq!(
            s.load_relative(1.0, Vec3::new(0.0, 0.0, 1.2), Vec3::zeros()),
            Err(Rejected::NoVehicle)
        );
    }

    #[test]
    fn clock_follows_the_autopilot_at_its_rate() {
        let mut s = StateTracker::default();
        at_ten_times_the_wall(&mut s);
        let now = s.now_s(0.19 + 0.005).unwrap();
        assert!((now - 1.95).abs() < 1e-6, "{now}");
        assert_eq!(s.ages(now).load_s, None);
    }

    #[test]
    fn a_sample_that_came_late_is_as_old_as_its_lateness() {
        let mut s = StateTracker::default();
        // At 100 Hz, every other sample 8 ms later than the rest (a jitter), for 2 s.
        let arrival = |k: u32| 0.01 * f64::from(k) + if k % 2 == 1 { 0.008 } else { 0.0 };
        for k in 0..200 {
            s.vehicle(
                0.01 * f64::from(k),
                Vec3::zeros(),
                Vec3::zeros(),
                Quat::identity(),
                arrival(k),
            )
            .unwrap();
            let age = s.ages(s.now_s(arrival(k)).unwrap()).vehicle_s.unwrap();
            if k > 100 {
                // Anchored on the last sample alone, every age at arrival would be 0.
                let late = if k % 2 == 1 { 0.008 } else { 0.0 };
                assert!((age - late).abs() < 1e-3, "sample {k}: age {age}");
            }
        }
    }

    #[test]
    fn a_lockstep_clock_stands_while_the_bridge_is_preempted() {
        let mut s = StateTracker::new(LoadClock::Autopilot, AutopilotClock::Lockstep);
        at_ten_times_the_wall(&mut s);
        s.load(1.92, Vec3::new(0.0, 0.0, 1.0), Vec3::zeros())
            .unwrap();
        // The bridge then sleeps 50 ms of wall time (5 s at the stamps' rate): the simulation
        // waited for it, so its clock is the newest stamp still.
        let now = s.now_s(0.19 + 0.05).unwrap();
        assert_eq!(now, 1.92);
        assert_eq!(s.ages(now).load_s, Some(0.0));
    }

    #[test]
    fn an_own_clock_tracker_is_mapped_through_both_timesyncs() {
        let mut s = StateTracker::new(LoadClock::Own, AutopilotClock::Wall);
        assert!(s.timesync_request(Peer::LoadTracker, 0.0).is_some());
        assert_eq!(
            s.load(5.0, Vec3::zeros(), Vec3::zeros()),
            Err(Rejected::Unsynced)
        );
        // Autopilot clock = 10 x wall + 3; the tracker's = wall + 1000.
        // Both run 10x the wall (a SITL at speedup 10); the tracker's clock is 1000 s ahead.
        for k in 0..10 {
            let wall = 0.1 * k as f64;
            let ts1 = s.timesync_request(Peer::Autopilot, wall).unwrap();
            s.timesync_reply(
                Peer::Autopilot,
                ((3.0 + 10.0 * wall) * 1e9) as i64,
                ts1,
                wall,
            );
            let ts1 = s.timesync_request(Peer::LoadTracker, wall).unwrap();
            s.timesync_reply(
                Peer::LoadTracker,
                ((1003.0 + 10.0 * wall) * 1e9) as i64,
                ts1,
                wall,
            );
        }
        s.vehicle(12.0, Vec3::zeros(), Vec3::zeros(), Quat::identity(), 0.9)
            .unwrap();
        assert!(s.vehicle_latency_s().unwrap().abs() < 1e-6);
        s.load(1012.0, Vec3::new(0.0, 0.0, 1.2), Vec3::zeros())
            .unwrap();
        assert!((s.load_time_s().unwrap() - 12.0).abs() < 1e-6);
    }

    /// A SITL's clock slips 0.5 s behind the wall (the machine stalled), for the autopilot and the
    /// tracker alike, in a round whose autopilot exchange is refused for its slow round trip: the
    /// tracker's stamps still map onto the autopilot's clock within a microsecond, every round.
    #[test]
    fn a_clock_slip_that_one_exchange_missed_does_not_move_the_load_s_instant() {
        let mut s = StateTracker::new(LoadClock::Own, AutopilotClock::Wall);
        // Both clocks run at 10x the wall; the tracker's is 1000 s ahead; both slip at round 10.
        let sitl = |wall: f64| 10.0 * wall - if wall >= 1.0 { 0.5 } else { 0.0 };
        for k in 0..30 {
            let wall = 0.1 * k as f64;
            let autopilot_rtt = if k == 10 { 0.1 } else { 0.0 };
            let ts1 = s.timesync_request(Peer::Autopilot, wall).unwrap();
            let ts1_tracker = s.timesync_request(Peer::LoadTracker, wall).unwrap();
            s.timesync_reply(
                Peer::LoadTracker,
                ((1000.0 + sitl(wall)) * 1e9) as i64,
                ts1_tracker,
                wall,
            );
            s.timesync_reply(
                Peer::Autopilot,
                (sitl(wall) * 1e9) as i64,
                ts1,
                wall + autopilot_rtt,
            );
            if k >= 3 {
                let offset = s.load_time_on_autopilot_clock(1000.0).unwrap();
                assert!(offset.abs() < 1e-6, "round {k}: off by {offset} s");
            }
        }
    }
}
