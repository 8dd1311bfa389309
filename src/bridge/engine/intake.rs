//! The engine's intake of the two bodies' states from the wire: the vehicle's from PX4's ODOMETRY,
//! or from ArduPilot's ATTITUDE_QUATERNION joined to its LOCAL_POSITION_NED (ArduPilot has no
//! ODOMETRY stream); the load's from the tracker's ODOMETRY, absolute in the EKF's local frame
//! (motion capture, whose frame is checked against the EKF's before engagement) or relative to the
//! vehicle in its body frame (a sensor on the vehicle). The samples go to the [`StateTracker`].
//!
//! It owns what the join and the log need between samples, and the check of the tracker's frame
//! ([`FrameCheck`]).

use super::super::frames::FrameCheck;
use super::super::state::{Rejected, StateTracker};
use crate::wire::dialect::*;
use slungload_core::{Quat, Vec3};

/// A change of the relative load samples' alignment with the vehicle's attitude this large (s) is
/// logged.
const ALIGNMENT_LOGGED_S: f64 = 0.001;

/// A vehicle state sample on the autopilot's clock.
#[derive(Debug, Clone, Copy)]
pub(super) struct VehicleSample {
    /// The autopilot's time, s.
    pub t_s: f64,
    /// Position, m, NED.
    pub position_ned_m: Vec3,
    /// Velocity, m/s, body FRD.
    pub velocity_body_mps: Vec3,
    /// Attitude, body FRD to NED.
    pub attitude: Quat,
}

/// What the intake keeps between samples.
#[derive(Debug)]
pub(super) struct Intake {
    /// Whether a motion-capture tracker's frame is the EKF's, judged before engagement.
    frames: FrameCheck,
    /// ArduPilot's latest ATTITUDE_QUATERNION (it has no ODOMETRY): joined to LOCAL_POSITION_NED.
    attitude: Option<Quat>,
    /// Whether the log has said once that the load came in a frame the bridge does not take.
    said_unknown_load_frame: bool,
    /// The relative load samples' alignment with the vehicle's attitude last logged, s.
    logged_alignment_s: f64,
}

impl Intake {
    /// For a load on a cable `cable_length_m` long, taut within `taut_tolerance_m`.
    pub fn new(cable_length_m: f64, taut_tolerance_m: f64) -> Self {
        Self {
            frames: FrameCheck::new(cable_length_m, taut_tolerance_m),
            attitude: None,
            said_unknown_load_frame: false,
            logged_alignment_s: 0.0,
        }
    }

    /// How far the load hangs still off straight below the vehicle, NED, m, once the tracker's
    /// frame has been judged not the EKF's.
    pub fn frames_disagreement(&self) -> Option<Vec3> {
        self.frames.disagreement()
    }

    /// PX4's ODOMETRY of the vehicle: its body rates go to `tracker`, and the sample is returned.
    pub fn px4_odometry(&self, o: &ODOMETRY_DATA, tracker: &mut StateTracker) -> VehicleSample {
        let q = Quat::from_quaternion(nalgebra::Quaternion::new(
            o.q[0].into(),
            o.q[1].into(),
            o.q[2].into(),
            o.q[3].into(),
        ));
        let v = Vec3::new(o.vx.into(), o.vy.into(), o.vz.into());
        let velocity_body = if o.child_frame_id == MavFrame::MAV_FRAME_BODY_FRD {
            v
        } else {
            q.inverse() * v
        };
        let p = Vec3::new(o.x.into(), o.y.into(), o.z.into());
        let rates = Vec3::new(o.rollspeed.into(), o.pitchspeed.into(), o.yawspeed.into());
        tracker.body_rates(rates);
        VehicleSample {
            t_s: o.time_usec as f64 * 1e-6,
            position_ned_m: p,
            velocity_body_mps: velocity_body,
            attitude: q,
        }
    }

    /// ArduPilot's ATTITUDE_QUATERNION: its body rates go to `tracker`, its attitude waits for the
    /// next LOCAL_POSITION_NED.
    pub fn ardupilot_attitude(&mut self, a: &ATTITUDE_QUATERNION_DATA, tracker: &mut StateTracker) {
        let rates = Vec3::new(a.rollspeed.into(), a.pitchspeed.into(), a.yawspeed.into());
        tracker.body_rates(rates);
        self.attitude = Some(Quat::from_quaternion(nalgebra::Quaternion::new(
            a.q1.into(),
            a.q2.into(),
            a.q3.into(),
            a.q4.into(),
        )));
    }

    /// ArduPilot's LOCAL_POSITION_NED, with the latest attitude: a sample (none before an
    /// attitude has come).
    pub fn ardupilot_position(&self, l: &LOCAL_POSITION_NED_DATA) -> Option<VehicleSample> {
        let q = self.attitude?;
        let p = Vec3::new(l.x.into(), l.y.into(), l.z.into());
        let v = Vec3::new(l.vx.into(), l.vy.into(), l.vz.into());
        Some(VehicleSample {
            t_s: f64::from(l.time_boot_ms) * 1e-3,
            position_ned_m: p,
            velocity_body_mps: q.inverse() * v,
            attitude: q,
        })
    }

    /// The load tracker's ODOMETRY into `tracker`. Absolute in the EKF's local frame (motion
    /// capture), or relative to the vehicle in its body frame (a sensor on the vehicle). Any other
    /// frame is not understood. Before engagement (`engaged` false), an absolute sample also goes
    /// to the [`FrameCheck`], which judges whether the tracker's frame is the EKF's.
    pub fn load(
        &mut self,
        o: &ODOMETRY_DATA,
        tracker: &mut StateTracker,
        engaged: bool,
    ) -> Result<(), Rejected> {
        let p = Vec3::new(o.x.into(), o.y.into(), o.z.into());
        let v = Vec3::new(o.vx.into(), o.vy.into(), o.vz.into());
        let stamp_s = o.time_usec as f64 * 1e-6;
        match o.frame_id {
            MavFrame::MAV_FRAME_LOCAL_NED => {
                let taken = tracker.load(stamp_s, p, v);
                if let (Ok(()), false, Some(m)) = (&taken, engaged, tracker.measurement()) {
                    self.frames.sample(
                        stamp_s,
                        &m.vehicle_position_ned_m,
                        &m.vehicle_velocity_ned_mps,
                        &m.load_position_ned_m,
                        &m.load_velocity_ned_mps,
                    );
                }
                taken
            }
            MavFrame::MAV_FRAME_BODY_FRD => tracker.load_relative(stamp_s, p, v),
            other => {
                if !std::mem::replace(&mut self.said_unknown_load_frame, true) {
                    tracing::warn!(
                        frame = ?other,
                        "load ODOMETRY in a frame the bridge does not take: only LOCAL_NED (absolute) or BODY_FRD (relative to the vehicle)"
                    );
                }
                Err(Rejected::UnknownFrame)
            }
        }
    }

    /// Logs the relative load samples' alignment with the vehicle's attitude, when it has moved.
    pub fn log_alignment(&mut self, tracker: &StateTracker) {
        let alignment_s = tracker.relative_alignment_s();
        if (alignment_s - self.logged_alignment_s).abs() >= ALIGNMENT_LOGGED_S {
            self.logged_alignment_s = alignment_s;
            tracing::info!(
                alignment_ms = alignment_s * 1e3,
                "relative load samples: the vehicle's attitude shows their instants this much after their stamps"
            );
        }
    }
}
