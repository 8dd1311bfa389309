//! What the load tracker sends: motion capture's ODOMETRY of the load (absolute in the EKF's local
//! frame, or relative to the vehicle in its body frame) or the hook encoder's. The bundled SITL and
//! the firmware backends send the same (no IO).

use super::config::{LoadTrackerFrame, LoadTrackerKind, SensorNoise, SitlConfig};
use super::vehicle::{BodyEstimate, SimVehicle};
use crate::wire::dialect::*;
use slungload_sitl::Vec3;

/// What the load tracker sends at sim time `now_s`, stamped on a clock `clock_offset_s` ahead of
/// the sim's: the encoder at the hook's latest sample (the cable's offset and rate, body FRD,
/// stamped when it was read), or motion capture's, absolute in its frame or relative to the vehicle
/// in the vehicle's body frame. `None` while the encoder has not read a window yet. The bundled
/// SITL and the firmware backends send the same.
pub(crate) fn load_tracker_odometry(
    vehicle: &mut SimVehicle,
    config: &SitlConfig,
    now_s: f64,
    clock_offset_s: f64,
) -> Option<ODOMETRY_DATA> {
    let noise = &config.noise;
    let body = MavFrame::MAV_FRAME_BODY_FRD;
    Some(
        match (config.load_tracker.kind, config.load_tracker_frame) {
            (LoadTrackerKind::CableAngle, _) => {
                let s = vehicle.cable_angle_sample()?;
                let stamp_s = s.read_at_s + clock_offset_s;
                odometry_of_a_point(stamp_s, &s.offset_frd_m, &s.velocity_frd_mps, body, noise)
            }
            (LoadTrackerKind::Mocap, LoadTrackerFrame::LocalNed) => {
                load_odometry(now_s + clock_offset_s, &vehicle.measured_load(), noise)
            }
            (LoadTrackerKind::Mocap, LoadTrackerFrame::BodyFrd) => {
                let (offset, velocity) = vehicle.measured_load_relative();
                odometry_of_a_point(now_s + clock_offset_s, &offset, &velocity, body, noise)
            }
        },
    )
}

/// The load tracker's ODOMETRY of `load` at sim time `now_s`, absolute in the EKF's local frame
/// (NED), with the variances of `noise`; the attitude of a point mass is not measured.
pub(crate) fn load_odometry(now_s: f64, load: &BodyEstimate, noise: &SensorNoise) -> ODOMETRY_DATA {
    let frame = MavFrame::MAV_FRAME_LOCAL_NED;
    odometry_of_a_point(
        now_s,
        &load.position_ned_m,
        &load.velocity_ned_mps,
        frame,
        noise,
    )
}

/// A point mass's ODOMETRY: `position_m` and `velocity_mps` in `frame`, with the tracker's noise as
/// their covariance and the attitude unmeasured.
fn odometry_of_a_point(
    now_s: f64,
    position_m: &Vec3,
    velocity_mps: &Vec3,
    frame: MavFrame,
    noise: &SensorNoise,
) -> ODOMETRY_DATA {
    let mut pose_covariance = [0.0f32; 21];
    // Upper triangle of the 6x6 pose covariance, row-major: x, y, z variances; the attitude of a
    // point mass is not measured (a very large variance).
    let pv = (noise.load_position_m * noise.load_position_m) as f32;
    let vv = (noise.load_velocity_mps * noise.load_velocity_mps) as f32;
    for (i, v) in [(0, pv), (6, pv), (11, pv), (15, 1e6), (18, 1e6), (20, 1e6)] {
        pose_covariance[i] = v;
    }
    let mut velocity_covariance = [0.0f32; 21];
    for (i, v) in [(0, vv), (6, vv), (11, vv), (15, 1e6), (18, 1e6), (20, 1e6)] {
        velocity_covariance[i] = v;
    }
    ODOMETRY_DATA {
        time_usec: (now_s * 1e6) as u64,
        x: position_m.x as f32,
        y: position_m.y as f32,
        z: position_m.z as f32,
        q: [1.0, 0.0, 0.0, 0.0],
        vx: velocity_mps.x as f32,
        vy: velocity_mps.y as f32,
        vz: velocity_mps.z as f32,
        pose_covariance,
        velocity_covariance,
        frame_id: frame,
        child_frame_id: frame,
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_MOCAP,
        quality: 100,
        ..Default::default()
    }
}
