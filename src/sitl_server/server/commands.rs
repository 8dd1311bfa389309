//! The commands the SITL answers (COMMAND_LONG/INT with their COMMAND_ACK, to the sender), its
//! modes, message intervals and requested messages, and the attitude setpoints it flies or refuses.

use super::*;

impl Sitl {
    pub(super) fn ack(
        &mut self,
        link: usize,
        command: MavCmd,
        result: MavResult,
        sender: (u8, u8),
        component: u8,
    ) {
        bump(&self.counters.commands, 1);
        let from = if component == self.config.load_tracker_component {
            component
        } else {
            AUTOPILOT_COMPONENT
        };
        let ack = COMMAND_ACK_DATA {
            command,
            result,
            target_system: sender.0,
            target_component: sender.1,
            ..Default::default()
        };
        self.send(Some(link), from, &MavMessage::COMMAND_ACK(ack));
    }

    pub(super) fn refused(&mut self, why: &str) -> MavResult {
        self.notice(true, why);
        MavResult::MAV_RESULT_DENIED
    }

    #[allow(deprecated)]
    pub(super) fn command(&mut self, command: MavCmd, p: [f32; 7], component: u8) -> MavResult {
        let now = self.vehicle.time_s();
        let plant = &self.vehicle.plant;
        let result = match command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                let force = (p[1] - FORCE_MAGIC).abs() < 0.5;
                self.vehicle.autopilot.arm(p[0] > 0.5, force, now, plant)
            }
            MavCmd::MAV_CMD_DO_SET_MODE => return self.set_mode(p[1] as u32, p[2] as u32),
            MavCmd::MAV_CMD_NAV_TAKEOFF => {
                // PX4 takes an AMSL altitude in param7, ArduPilot a relative one; NaN means the default.
                let altitude = match self.config.flavor {
                    Flavor::Px4 => p[6]
                        .is_finite()
                        .then(|| f64::from(p[6]) - self.config.home.altitude_m),
                    Flavor::Ardupilot => p[6].is_finite().then_some(f64::from(p[6])),
                };
                self.vehicle.autopilot.takeoff(altitude, now, plant)
            }
            MavCmd::MAV_CMD_NAV_LAND => self.vehicle.autopilot.land(now, plant),
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => return self.set_interval(p[0] as u32, p[1]),
            MavCmd::MAV_CMD_REQUEST_MESSAGE => return self.request_message(p[0] as u32),
            MavCmd::MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES => return self.request_message(148),
            c if c == PUSH_COMMAND => {
                let force = Vec3::new(p[0].into(), p[1].into(), p[2].into());
                let duration = f64::from(p[3]);
                if !(force.iter().all(|x| x.is_finite())
                    && duration.is_finite()
                    && duration >= 0.0
                    && force.norm() < 50.0)
                {
                    return MavResult::MAV_RESULT_DENIED;
                }
                self.vehicle.push_load(force, duration);
                tracing::info!(?force, duration, component, "push on the load");
                Ok(())
            }
            _ => return MavResult::MAV_RESULT_UNSUPPORTED,
        };
        match result {
            Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
            Err(why) => self.refused(why),
        }
    }

    pub(super) fn set_mode(&mut self, main_or_number: u32, sub: u32) -> MavResult {
        let Some(mode) = modes::mode_from_request(self.config.flavor, main_or_number, sub) else {
            return self.refused("Mode not available");
        };
        let now = self.vehicle.time_s();
        match self
            .vehicle
            .autopilot
            .set_mode(mode, now, &self.vehicle.plant)
        {
            Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
            Err(why) => self.refused(why),
        }
    }

    pub(super) fn set_interval(&mut self, id: u32, interval_us: f32) -> MavResult {
        if id == CURRENT_MODE && self.streams.contains_key(&id) {
            return MavResult::MAV_RESULT_ACCEPTED; // and left at 0.5 s, as PX4 does
        }
        if id == 0 && self.config.flavor == Flavor::Px4 {
            // PX4's HEARTBEAT goes at its own constant 1 Hz: the real firmware answers a request
            // for another interval with MAV_RESULT_FAILED (measured, docs/px4.md).
            return MavResult::MAV_RESULT_FAILED;
        }
        let Some(stream) = self.streams.get_mut(&id) else {
            return MavResult::MAV_RESULT_DENIED;
        };
        stream.interval_s = match interval_us {
            x if x < 0.0 => None,
            0.0 => self.defaults.get(&id).copied(),
            x => Some(f64::from(x) * 1e-6),
        };
        stream.next_s = self.vehicle.time_s();
        MavResult::MAV_RESULT_ACCEPTED
    }

    pub(super) fn request_message(&mut self, id: u32) -> MavResult {
        if id == 148 {
            let version = AUTOPILOT_VERSION_DATA {
                capabilities: MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_MAVLINK2
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                    | MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                    | match self.config.flavor {
                        Flavor::Px4 => {
                            MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                        }
                        Flavor::Ardupilot => {
                            MavProtocolCapability::MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                        }
                    },
                flight_sw_version: 0x010f_0000,
                uid: 0x51_0000 + u64::from(self.system_id()),
                ..Default::default()
            };
            self.send(
                None,
                AUTOPILOT_COMPONENT,
                &MavMessage::AUTOPILOT_VERSION(version),
            );
            return MavResult::MAV_RESULT_ACCEPTED;
        }
        match self.telemetry(id) {
            Some(m) => {
                self.send(None, AUTOPILOT_COMPONENT, &m);
                MavResult::MAV_RESULT_ACCEPTED
            }
            None => MavResult::MAV_RESULT_DENIED,
        }
    }

    pub(super) fn attitude_target(&mut self, sp: &SET_ATTITUDE_TARGET_DATA) {
        let mask = sp.type_mask;
        let q = sp.q.map(f64::from);
        let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        let attitude = (!mask
            .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE))
        .then(|| Quat::from_quaternion(nalgebra::Quaternion::new(q[0], q[1], q[2], q[3])));
        let rate_bits = [
            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
            AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        ];
        let ignored = rate_bits.iter().filter(|b| mask.contains(**b)).count();
        let rates = Vec3::new(
            sp.body_roll_rate.into(),
            sp.body_pitch_rate.into(),
            sp.body_yaw_rate.into(),
        );
        let rates = rates.zip_map(&Vec3::new(0.0, 1.0, 2.0), |r, i| {
            if mask.contains(rate_bits[i as usize]) {
                0.0
            } else {
                r
            }
        });
        let target = ExternalTarget {
            attitude,
            body_rates_frd_radps: (ignored < 3).then_some(rates),
            thrust: (!mask
                .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE))
            .then_some(f64::from(sp.thrust)),
            partial_rates: ignored == 1 || ignored == 2,
            quaternion_norm: if attitude.is_some() { norm } else { 1.0 },
        };
        let now = self.vehicle.time_s();
        match self.vehicle.autopilot.external_target(target, now) {
            Ok(()) => bump(&self.counters.accepted_setpoints, 1),
            Err(why) => {
                bump(&self.counters.rejected_setpoints, 1);
                // At most one explanation a second, so a bad stream cannot flood the GCS.
                if now - self.rejected_notice_s > 1.0 {
                    self.rejected_notice_s = now;
                    let text = match why {
                        TargetRejection::NonFinite => "Setpoint rejected: NaN or infinite",
                        TargetRejection::QuaternionNotUnit => {
                            "Setpoint rejected: quaternion not unit"
                        }
                        TargetRejection::ThrottleIgnored => "Setpoint rejected: thrust ignored",
                        TargetRejection::PartialRates => "Setpoint rejected: partial body rates",
                        TargetRejection::ThrustOutOfRange => {
                            "Setpoint rejected: thrust outside 0..1"
                        }
                    };
                    self.notice(true, text);
                }
            }
        }
    }
}
