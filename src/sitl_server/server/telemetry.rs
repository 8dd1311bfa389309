//! What the SITL streams: the autopilot's telemetry at each message's interval (from the vehicle's
//! noisy estimate), the load tracker's HEARTBEAT and ODOMETRY, and the truth log's rows.

use super::*;
use crate::sitl_server::tracker_odometry::load_tracker_odometry;

/// The message streams and their intervals (PX4's onboard-link defaults).
pub(super) fn default_streams() -> Vec<(u32, f64)> {
    vec![
        (0, 1.0),    // HEARTBEAT
        (1, 5.0),    // SYS_STATUS
        (30, 100.0), // ATTITUDE
        (31, 50.0),  // ATTITUDE_QUATERNION
        (32, 30.0),  // LOCAL_POSITION_NED
        (33, 50.0),  // GLOBAL_POSITION_INT
        (242, 0.5),  // HOME_POSITION
        (245, 5.0),  // EXTENDED_SYS_STATE
        (331, 30.0), // ODOMETRY
        (436, 2.0),  // CURRENT_MODE (PX4 flavour only; and at once on each change)
    ]
}

/// PX4 streams CURRENT_MODE every 0.5 s and sends it at once when its mode changes; a request for
/// 100 Hz was accepted and left it at 0.5 s (measured, docs/px4.md). ArduPilot's flavour has none.
pub(super) const CURRENT_MODE: u32 = 436;

pub(super) struct Stream {
    pub(super) interval_s: Option<f64>,
    pub(super) next_s: f64,
}

impl Sitl {
    /// The load tracker's clock at sim time `now`: the sim's, or one of its own ahead of it.
    pub(super) fn tracker_time_s(&self, now: f64) -> f64 {
        now + self.config.load_tracker_clock_offset_s
    }

    pub(super) fn load_tracker(&mut self, now: f64) {
        let component = self.config.load_tracker_component;
        if now + 1e-9 >= self.tracker_heartbeat_next_s {
            self.tracker_heartbeat_next_s += 1.0;
            let hb = HEARTBEAT_DATA {
                custom_mode: 0,
                mavtype: MavType::MAV_TYPE_GENERIC,
                autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
                base_mode: MavModeFlag::empty(),
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            };
            self.send(None, component, &MavMessage::HEARTBEAT(hb));
        }
        if now + 1e-9 < self.tracker_next_s {
            return;
        }
        self.tracker_next_s += 1.0 / self.config.load_tracker_rate_hz;
        if self
            .config
            .load_tracker_dropouts
            .iter()
            .any(|d| now >= d.start_s && now < d.end_s)
        {
            return;
        }
        let offset_s = self.config.load_tracker_clock_offset_s;
        let Some(odometry) = load_tracker_odometry(&mut self.vehicle, &self.config, now, offset_s)
        else {
            return;
        };
        self.send(None, component, &MavMessage::ODOMETRY(odometry));
    }

    pub(super) fn log_truth(&mut self) {
        let Some(tx) = &self.log else { return };
        let mode = format!("{:?}", self.vehicle.autopilot.mode()).to_lowercase();
        // A full queue means the disk cannot keep up; the row is dropped rather than stall the sim.
        let _ = tx.try_send(self.vehicle.truth_row(&mode));
    }

    /// A telemetry message by id, from the vehicle's (noisy) estimate.
    pub(super) fn telemetry(&mut self, id: u32) -> Option<MavMessage> {
        let now = self.vehicle.time_s();
        let time_boot_ms = (now * 1e3) as u32;
        let (est, attitude, rates) = self.vehicle.measured_vehicle();
        let (roll, pitch, yaw) = attitude.euler_angles();
        let ap = &self.vehicle.autopilot;
        let (p, v) = (est.position_ned_m, est.velocity_ned_mps);
        Some(match id {
            CURRENT_MODE => {
                let custom_mode = modes::custom_mode(self.config.flavor, ap.mode());
                MavMessage::CURRENT_MODE(CURRENT_MODE_DATA {
                    standard_mode: MavStandardMode::MAV_STANDARD_MODE_NON_STANDARD,
                    custom_mode,
                    intended_custom_mode: custom_mode,
                })
            }
            0 => {
                let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                    | MavModeFlag::MAV_MODE_FLAG_STABILIZE_ENABLED;
                if ap.armed() {
                    base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
                }
                let auto = matches!(
                    ap.mode(),
                    Mode::Hold | Mode::Takeoff | Mode::Land | Mode::Return
                );
                match self.config.flavor {
                    // PX4 (HEARTBEAT.hpp) sets AUTO and GUIDED in its auto modes, neither in OFFBOARD.
                    Flavor::Px4 if auto => {
                        base |= MavModeFlag::MAV_MODE_FLAG_AUTO_ENABLED
                            | MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
                    }
                    Flavor::Ardupilot if ap.mode() == Mode::External => {
                        base |= MavModeFlag::MAV_MODE_FLAG_GUIDED_ENABLED
                    }
                    _ => {}
                }
                MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                    custom_mode: modes::custom_mode(self.config.flavor, ap.mode()),
                    mavtype: MavType::MAV_TYPE_QUADROTOR,
                    autopilot: match self.config.flavor {
                        Flavor::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
                        Flavor::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
                    },
                    base_mode: base,
                    system_status: if ap.failsafe() {
                        MavState::MAV_STATE_CRITICAL
                    } else if ap.armed() {
                        MavState::MAV_STATE_ACTIVE
                    } else {
                        MavState::MAV_STATE_STANDBY
                    },
                    mavlink_version: 3,
                })
            }
            1 => {
                let sensors = MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_GYRO
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_ACCEL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_3D_MAG
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_GPS
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
                    | MavSysStatusSensor::MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS;
                MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                    onboard_control_sensors_present: sensors,
                    onboard_control_sensors_enabled: sensors,
                    onboard_control_sensors_health: sensors,
                    voltage_battery: 16_200,
                    current_battery: -1,
                    battery_remaining: 100,
                    ..Default::default()
                })
            }
            30 => MavMessage::ATTITUDE(ATTITUDE_DATA {
                time_boot_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                rollspeed: rates.x as f32,
                pitchspeed: rates.y as f32,
                yawspeed: rates.z as f32,
            }),
            31 => {
                let q = attitude.quaternion();
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms,
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: rates.x as f32,
                    pitchspeed: rates.y as f32,
                    yawspeed: rates.z as f32,
                    ..Default::default()
                })
            }
            32 => MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                vx: v.x as f32,
                vy: v.y as f32,
                vz: v.z as f32,
            }),
            33 => {
                let (lat, lon, alt_mm) = self.global(&p);
                MavMessage::GLOBAL_POSITION_INT(GLOBAL_POSITION_INT_DATA {
                    time_boot_ms,
                    lat,
                    lon,
                    alt: alt_mm,
                    relative_alt: (-p.z * 1e3) as i32,
                    vx: (v.x * 100.0) as i16,
                    vy: (v.y * 100.0) as i16,
                    vz: (v.z * 100.0) as i16,
                    hdg: ((yaw.to_degrees().rem_euclid(360.0)) * 100.0) as u16,
                })
            }
            242 => {
                let (lat, lon, alt) = self.global(&Vec3::zeros());
                MavMessage::HOME_POSITION(HOME_POSITION_DATA {
                    latitude: lat,
                    longitude: lon,
                    altitude: alt,
                    q: [1.0, 0.0, 0.0, 0.0],
                    time_usec: (now * 1e6) as u64,
                    ..Default::default()
                })
            }
            245 => MavMessage::EXTENDED_SYS_STATE(EXTENDED_SYS_STATE_DATA {
                vtol_state: MavVtolState::MAV_VTOL_STATE_MC,
                landed_state: match ap.landed_state() {
                    LandedState::OnGround => MavLandedState::MAV_LANDED_STATE_ON_GROUND,
                    LandedState::InAir => MavLandedState::MAV_LANDED_STATE_IN_AIR,
                    LandedState::Takeoff => MavLandedState::MAV_LANDED_STATE_TAKEOFF,
                    LandedState::Landing => MavLandedState::MAV_LANDED_STATE_LANDING,
                },
            }),
            331 => {
                // As PX4's ODOMETRY stream: velocity in the local NED frame, rates in the body's.
                let q = attitude.quaternion();
                MavMessage::ODOMETRY(ODOMETRY_DATA {
                    time_usec: (now * 1e6) as u64,
                    x: p.x as f32,
                    y: p.y as f32,
                    z: p.z as f32,
                    q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
                    vx: v.x as f32,
                    vy: v.y as f32,
                    vz: v.z as f32,
                    rollspeed: rates.x as f32,
                    pitchspeed: rates.y as f32,
                    yawspeed: rates.z as f32,
                    frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    child_frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
                    estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_AUTOPILOT,
                    quality: 100,
                    ..Default::default()
                })
            }
            _ => return None,
        })
    }

    /// Latitude, longitude (1e-7 deg) and altitude AMSL (mm) of a local NED point, flat-earth about home.
    pub(super) fn global(&self, p: &Vec3) -> (i32, i32, i32) {
        const EARTH_RADIUS_M: f64 = 6_371_000.0;
        let h = self.config.home;
        let lat = h.latitude_deg + (p.x / EARTH_RADIUS_M).to_degrees();
        let lon = h.longitude_deg
            + (p.y / (EARTH_RADIUS_M * h.latitude_deg.to_radians().cos())).to_degrees();
        (
            (lat * 1e7) as i32,
            (lon * 1e7) as i32,
            ((h.altitude_m - p.z) * 1e3) as i32,
        )
    }
}
