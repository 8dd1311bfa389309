//! The engine's control step: the state on the autopilot's clock in, the load's sample filtered on
//! the model ([`CableFilter`]), the state brought forward over the loop's delay
//! ([`DelayCompensation`]), the reference for the instant the setpoint will act, the transferred
//! controller (estimator, admittance, attitude and thrust) stepped on it, and the setpoint out,
//! with the figures the engagement machine judges the step by (tension, cable angle, whether the
//! load hangs a cable length away). It also makes the hold's setpoint and guards every setpoint
//! that leaves.
//!
//! It owns the controller and everything that integrates over steps; the engine decides, with the
//! engagement machine, what of the step is sent.

use super::super::announce::{Activity, Announcement};
use super::super::config::BridgeConfig;
use super::super::engagement::Send;
use super::super::state::{Ages, StateTracker};
use super::super::supervisor::{Health, HoldReason};
use super::report::BridgeReport;
use super::targets::Reference;
use crate::wire::{dialect::*, MavMessage};
use slungload_core::cable_filter::CableFilter;
use slungload_core::model::CableMap;
use slungload_core::prediction::DelayCompensation;
use slungload_core::setpoint::AttitudeSetpoint;
use slungload_core::{CompliantController, CoreError, LoadInterval, Measurement, StepOutput, Vec3};

/// How late the load's sample may be before the loop goes on without it, on the model, s: two
/// and a half periods of a 100 Hz tracker.
const COAST_AFTER_S: f64 = 0.025;

/// The hold's vertical damping, (m/s^2) per (m/s) of the vehicle's vertical speed.
const HOLD_DAMPING_PER_S: f64 = 2.0;

/// The hold's thrust, N: the hover thrust of vehicle and load (`total_mass_kg`), plus a damping of
/// the vehicle's vertical speed `down_mps` (NED, `None` when its state is not fresh), bounded to
/// half a g either way. A hold flies attitude and thrust only, and open-loop hover thrust would let
/// a vehicle that was sinking when it began go on sinking: measured on PX4, a load lifted by hand
/// had the engaged controller pull the vehicle down after it, and the plain hover hold that
/// followed lost another 0.6 m before the descent stopped.
fn hold_thrust_n(total_mass_kg: f64, gravity_mps2: f64, down_mps: Option<f64>) -> f64 {
    let bound = 0.5 * gravity_mps2;
    let damping = down_mps.map_or(0.0, |v| (HOLD_DAMPING_PER_S * v).clamp(-bound, bound));
    total_mass_kg * (gravity_mps2 + damping)
}

/// What one control step made, for the engagement machine and the log.
pub(super) struct Stepped {
    /// The vehicle's and the load's ages at the step.
    pub ages: Ages,
    /// The core's output, if it stepped.
    pub step: Option<StepOutput>,
    /// The cable's tension by the step, N.
    pub tension_n: Option<f64>,
    /// Whether the load was a cable length from the vehicle.
    pub cable_plausible: bool,
    /// The cable's angle from straight down, rad.
    pub cable_angle_rad: Option<f64>,
    /// The state the core acted on, and the autopilot time it was for.
    pub acted_on: Option<(Measurement, f64)>,
    /// The reference position at that time.
    pub reference_position: Option<Vec3>,
    /// The admittance filter was just frozen (`true`) or released (`false`) by the force bound.
    pub frozen_changed: Option<bool>,
}

impl Stepped {
    /// The step's figures for the supervisor, with whether the tracker's frame and the EKF's
    /// disagree.
    pub fn health(&self, frames_disagree: bool) -> Health {
        Health {
            vehicle_age_s: self.ages.vehicle_s,
            load_age_s: self.ages.load_s,
            tension_n: self.tension_n,
            step_ok: self.step.is_some(),
            cable_plausible: self.cable_plausible,
            cable_angle_rad: self.cable_angle_rad,
            frames_disagree,
        }
    }
}

/// The supervisor's figures between steps, when the load has gone quiet: only the states' ages,
/// and whether the tracker's frame and the EKF's disagree.
pub(super) fn quiet_health(ages: Ages, frames_disagree: bool) -> Health {
    Health {
        vehicle_age_s: ages.vehicle_s,
        load_age_s: ages.load_s,
        tension_n: None,
        step_ok: true,
        cable_plausible: true,
        cable_angle_rad: None,
        frames_disagree,
    }
}

/// The control loop's state.
pub(super) struct Control {
    controller: CompliantController,
    last_step_s: Option<f64>,
    /// Stamp of the last load sample the estimator took.
    last_load_taken_s: Option<f64>,
    last_safe: Option<AttitudeSetpoint>,
    /// The force bound has frozen the admittance filter.
    frozen: bool,
    /// At the last step: vehicle to load, m, NED (what the cable-length check measured).
    cable_vector_ned_m: Option<Vec3>,
    /// The loop's delay, and the state brought forward over it.
    delay: DelayCompensation,
    /// The load's samples, filtered on the model.
    cable_filter: CableFilter,
    /// The latest force estimate, for the prediction, N, NED.
    last_force: Option<Vec3>,
}

impl Control {
    /// The loop of `config`, flying `controller`.
    pub fn new(config: &BridgeConfig, controller: CompliantController) -> Self {
        let core = &config.controller;
        Self {
            controller,
            last_step_s: None,
            last_load_taken_s: None,
            last_safe: None,
            frozen: false,
            cable_vector_ned_m: None,
            delay: DelayCompensation::new(
                config.prediction,
                core.system,
                core.rotor_time_constant_s,
            ),
            cable_filter: CableFilter::new(config.cable_filter),
            last_force: None,
        }
    }

    /// The controller, to be tuned.
    pub fn controller_mut(&mut self) -> &mut CompliantController {
        &mut self.controller
    }

    /// Passive: the controller starts from scratch, so that engagement is bumpless.
    pub fn restart(&mut self) {
        self.controller.reset();
    }

    /// The autopilot time of the last step.
    pub fn last_step_s(&self) -> Option<f64> {
        self.last_step_s
    }

    /// The measured figures that name why a hold began, said with it: a tracker whose frame is
    /// not the EKF's (an origin moved, a yaw between them; `frames_off`, the load's offset from
    /// straight below the vehicle, judged before engagement) puts the load off where it hangs.
    pub fn hold_detail(
        &self,
        activity: Activity,
        frames_off: Option<Vec3>,
        config: &BridgeConfig,
    ) -> Option<Announcement> {
        match activity {
            Activity::Holding(HoldReason::ImplausibleCable) => {
                let cable = self.cable_vector_ned_m?;
                let length = config.controller.system.cable_length_m;
                let off = cable - Vec3::new(0.0, 0.0, length);
                tracing::error!(
                    distance_m = cable.norm(),
                    cable_length_m = length,
                    "the load is {:.2} m N, {:.2} m E, {:.2} m D of where it would hang: the load tracker's frame and the EKF's may disagree",
                    off.x,
                    off.y,
                    off.z
                );
                Some(Announcement {
                    severity: MavSeverity::MAV_SEVERITY_WARNING,
                    text: format!("SL: load {:.2} m away, cable {length:.2} m", cable.norm()),
                })
            }
            Activity::Holding(HoldReason::FramesDisagree)
            | Activity::Refusing(HoldReason::FramesDisagree) => {
                let off = frames_off?;
                tracing::error!(
                    "the load hangs still {:.2} m N, {:.2} m E, {:.2} m D of straight below the vehicle: the load tracker's frame is offset from the EKF's by that much (a shifted origin, or a yaw about an origin away from the vehicle); the bridge will not fly",
                    off.x,
                    off.y,
                    off.z
                );
                Some(Announcement {
                    severity: MavSeverity::MAV_SEVERITY_ERROR,
                    text: format!(
                        "SL: load frame off N{:.2} E{:.2} D{:.2} m",
                        off.x, off.y, off.z
                    ),
                })
            }
            _ => None,
        }
    }

    /// With the control loop run on each load sample, while the load's samples are late (a
    /// tracker's dropout, lost datagrams) but not yet stale: whether to step at the vehicle sample
    /// at `vehicle_s`, on the last load sample (at `load_s`) brought forward by the two-body model
    /// over its age. Silent, the autopilot would hold the last setpoint for the whole gap: a tilt
    /// held 150 ms under a swinging load (0.2-0.5 m of tracking with a cable-angle sensor,
    /// measured).
    pub fn coasts(&self, vehicle_s: f64, load_s: f64, config: &BridgeConfig) -> bool {
        let late_s = vehicle_s - load_s;
        config.control_rate_hz.is_none()
            && config.prediction.enabled
            && late_s > COAST_AFTER_S
            && late_s <= config.failsafe.load_stale_s
            && self.last_step_s.is_some_and(|last| vehicle_s > last)
    }

    /// One control step at autopilot time `now`, on both bodies as they were at `sample_s`: on a
    /// fresh load sample, at its stamp (event-driven, so dt is the tracker's period, not the
    /// link's jitter); at the fixed rate's tick, at the tick; coasting, at the last load sample.
    /// `None` before the first load sample.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &mut self,
        now: f64,
        sample_s: f64,
        engaged: bool,
        wall_s: f64,
        tracker: &mut StateTracker,
        reference: &mut Reference,
        config: &BridgeConfig,
        report: &mut BridgeReport,
    ) -> Option<Stepped> {
        let load_s = tracker.load_time_s()?;
        let dt = self
            .last_step_s
            .map_or(0.01, |last| (now - last).clamp(1e-4, 0.1));
        self.last_step_s = Some(now);
        // The estimator integrates each load sample once, over the whole time since the one
        // before: a tracker's dropout (150 ms, more with a lost sample beside it) counted short
        // would put the momentum of the whole gap into part of it (2 N of estimate off, measured).
        // Its step is a filter's exact response, stable over any interval; beyond a second the
        // load has long been stale and the vehicle held.
        let fresh_load = match self.last_load_taken_s {
            Some(last) if load_s <= last => None,
            Some(last) if load_s - last > 1.0 => Some(LoadInterval::of(1.0)),
            Some(last) => Some(LoadInterval {
                dt_s: (load_s - last).max(1e-4),
                // Across a gap the vehicle swings on its last setpoint: the thrust is integrated
                // along the attitudes it reported in between, not taken at the two ends.
                commanded_thrust_impulse_ned_ns: tracker
                    .thrust_impulse(last, load_s, |t_s| self.delay.commanded_thrust_at_n(t_s)),
            }),
            None => Some(LoadInterval::of(dt)),
        };
        self.last_load_taken_s = Some(load_s);
        if fresh_load.is_some() {
            self.filter_load(load_s, tracker, config);
        }
        report.control_steps += 1;
        let ages = tracker.ages(now);
        if !engaged {
            // Passive: start from scratch every step.
            self.restart();
            reference.restart();
        }
        let measurement = tracker.measurement_at(sample_s);
        let params = config.controller.system;
        let mut stepped = Stepped {
            ages,
            step: None,
            tension_n: None,
            cable_plausible: true,
            cable_angle_rad: None,
            acted_on: None,
            reference_position: None,
            frozen_changed: None,
        };
        if let Some(m) = &measurement {
            let cable = m.load_position_ned_m - m.vehicle_position_ned_m;
            self.cable_vector_ned_m = Some(cable);
            let distance = cable.norm();
            stepped.cable_plausible = a_cable_length_away(distance, config);
            // q, vehicle to load, NED: straight down is +z.
            let q = (m.load_position_ned_m - m.vehicle_position_ned_m) / distance.max(1e-6);
            stepped.cable_angle_rad = Some(q.z.clamp(-1.0, 1.0).acos());
            let ahead = StepAhead {
                sample_s,
                coast_s: now - sample_s,
                dt,
                fresh_load,
                engaged,
                wall_s,
            };
            let (result, ahead_m, for_s, reference_position) =
                self.step_ahead(m, ahead, tracker, reference, config);
            stepped.reference_position = Some(reference_position);
            stepped.acted_on = Some((ahead_m, for_s));
            match result {
                Ok(out) => {
                    self.last_force = out.force_estimate_ned_n;
                    let body_z = ahead_m.vehicle_attitude * Vec3::z();
                    let force = out.force_estimate_ned_n;
                    stepped.tension_n = Some(
                        CableMap::new(&params, &out.load, force.as_ref())
                            .tension_n(&(body_z * out.thrust_believed_n)),
                    );
                    let too_big =
                        force.is_some_and(|f| f.norm() > config.failsafe.max_force_estimate_n);
                    if too_big != self.frozen {
                        self.frozen = too_big;
                        report.admittance_freezes += u64::from(too_big);
                        self.controller.set_admittance_frozen(too_big);
                        stepped.frozen_changed = Some(too_big);
                    }
                    stepped.step = Some(out);
                }
                Err(e) => {
                    report.rejected_steps += 1;
                    tracing::warn!("control step rejected: {e}");
                }
            }
        }
        Some(stepped)
    }

    /// What to send, as the engagement machine answered `send` to step `step` at autopilot time
    /// `now`: the setpoint and its mode (`engaged`, `passive`, `hold: <reason>`), or nothing.
    pub fn setpoint_for(
        &mut self,
        send: Send,
        step: Option<&StepOutput>,
        now: f64,
        tracker: &StateTracker,
        config: &BridgeConfig,
        report: &mut BridgeReport,
    ) -> Option<(AttitudeSetpoint, String)> {
        match (send, step) {
            (Send::Nothing, _) => None,
            (Send::Setpoint { engaged }, Some(out)) => {
                self.last_safe = Some(out.setpoint);
                let mode = if engaged { "engaged" } else { "passive" };
                Some((out.setpoint, mode.to_string()))
            }
            (Send::Setpoint { .. }, None) => None,
            (Send::Hold { reason, last_safe }, _) => {
                report.hold_setpoints += 1;
                let sp = match (last_safe, self.last_safe) {
                    (true, Some(sp)) => sp,
                    _ => hold_setpoint(now, tracker, config),
                };
                Some((sp, format!("hold: {}", reason.text())))
            }
        }
    }

    /// SET_ATTITUDE_TARGET of setpoint `sp` for autopilot time `now`, with its normalized thrust;
    /// `None` for one that must not leave. Sent `engaged` at autopilot time `sent_s`, its thrust is
    /// what the vehicle flies next, for the delay's prediction.
    pub fn setpoint_message(
        &mut self,
        now: f64,
        sp: &AttitudeSetpoint,
        engaged: bool,
        sent_s: Option<f64>,
        config: &BridgeConfig,
    ) -> Option<(MavMessage, f64)> {
        let q = sp.attitude.quaternion();
        let thrust = config.thrust_curve.normalized(sp.thrust_n);
        // The last guard: nothing non-finite, non-unit or out of range ever leaves.
        let values = [q.w, q.i, q.j, q.k, thrust];
        if !values.iter().all(|x| x.is_finite())
            || (q.norm() - 1.0).abs() > 1e-6
            || !(0.0..=1.0).contains(&thrust)
        {
            return None;
        }
        let message = MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            time_boot_ms: (now * 1e3) as u32,
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            thrust: thrust as f32,
            target_system: config.autopilot_system,
            target_component: config.autopilot_component,
            type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
            ..Default::default()
        });
        if let (true, Some(sent_s)) = (engaged, sent_s) {
            self.delay.commanded(sent_s, &sp.thrust_vector_ned_n);
        }
        Some((message, thrust))
    }

    /// The load's new sample, taken at `load_s`, with its cable filtered on the model
    /// ([`CableFilter`]): the commands the vehicle flew since the sample before, and the latest
    /// force estimate. Every later use of the sample takes it as filtered.
    fn filter_load(&mut self, load_s: f64, tracker: &mut StateTracker, config: &BridgeConfig) {
        let Some(measured) = tracker.measurement_at(load_s) else {
            return;
        };
        // The model is of a taut cable. A load that is not a cable length away (on the ground
        // beside a landed vehicle, in a hand) is taken as it comes, and the filter starts again
        // once it is: a prior that flies a vehicle on the ground had a load 8 mm from it filtered
        // to under 1 mm, where the cable has no direction.
        let cable_m = (measured.load_position_ned_m - measured.vehicle_position_ned_m).norm();
        if !a_cable_length_away(cable_m, config) {
            self.cable_filter.reset();
            return;
        }
        // The commands are kept by when they were sent, on the bridge's clock; the vehicle flies
        // each of them the actuation delay later (the link both ways), so the prior, which must
        // fly what the vehicle flew, looks them up that much earlier.
        let lead_s = self.delay.config().actuation_delay_s;
        let (delay, force) = (&self.delay, self.last_force);
        let filtered = self
            .cable_filter
            .update(load_s, &measured, |state, from_s, dt_s| {
                delay.predict(state, from_s - lead_s, dt_s, force.as_ref())
            });
        tracker.refine_load(
            load_s,
            filtered.load_position_ned_m,
            filtered.load_velocity_ned_mps,
        );
    }

    /// The core's step on measurement `m`, brought forward over the loop's delay: the state's age
    /// on the autopilot's clock (now, from the tracker) plus the actuation delay. The reference is
    /// for the instant the setpoint will act. Returns the step, the state it acted on, that
    /// instant, and the reference position there. With prediction off (or nothing to predict
    /// over), the plain step on the sample.
    fn step_ahead(
        &mut self,
        m: &Measurement,
        at: StepAhead,
        tracker: &StateTracker,
        reference: &mut Reference,
        config: &BridgeConfig,
    ) -> (Result<StepOutput, CoreError>, Measurement, f64, Vec3) {
        let StepAhead {
            sample_s,
            coast_s,
            dt,
            fresh_load,
            engaged,
            wall_s,
        } = at;
        if !engaged {
            // Passive: the autopilot flies its own mode, so no command sent is in the pipeline.
            self.delay.reset();
            self.last_force = None;
        }
        let age_s = tracker.now_s(wall_s).map_or(0.0, |now| now - sample_s);
        // Coasting, the sample's age beyond the link's is not the link's delay: it is predicted
        // over, but kept out of the delay's estimate (and the gain schedule on it).
        let horizon_s = match self.delay.horizon_s(age_s - coast_s) {
            h if h > 0.0 => h + coast_s,
            h => h,
        };
        let yaw = tracker.yaw_rad();
        if horizon_s <= 0.0 {
            let reference = reference.at(sample_s, m.load_position_ned_m, yaw, config);
            let result = self.controller.step_at_rate(m, &reference, dt, fresh_load);
            return (result, *m, sample_s, reference.position_ned_m);
        }
        let ahead = self
            .delay
            .predict(m, sample_s, horizon_s, self.last_force.as_ref());
        let for_s = sample_s + horizon_s;
        let reference = reference.at(for_s, ahead.load_position_ned_m, yaw, config);
        let scheduled = self.delay.gains(&self.controller.config().gains);
        let result = self.controller.schedule_gains(scheduled).and_then(|()| {
            let thrust_n = self.delay.sampled_thrust_n(sample_s);
            self.controller
                .step_ahead(m, thrust_n, &ahead, &reference, dt, fresh_load)
        });
        (result, ahead, for_s, reference.position_ned_m)
    }
}

/// When and over what one step acts.
#[derive(Debug, Clone, Copy)]
struct StepAhead {
    /// When both bodies were sampled, autopilot s.
    sample_s: f64,
    /// How long the load's sample is brought forward beyond the link's delay (coasting), s.
    coast_s: f64,
    /// Since the step before, s.
    dt: f64,
    /// The load's sample, where it is new to the estimator.
    fresh_load: Option<LoadInterval>,
    /// Whether the autopilot flies the setpoints.
    engaged: bool,
    /// The wall time of the call, s.
    wall_s: f64,
}

/// Whether a load `distance_m` from the vehicle hangs on the cable as configured, within
/// `failsafe.cable_length_tolerance_m`.
fn a_cable_length_away(distance_m: f64, config: &BridgeConfig) -> bool {
    (distance_m - config.controller.system.cable_length_m).abs()
        <= config.failsafe.cable_length_tolerance_m
}

/// Level at the current heading, hover thrust for vehicle and load, damped by the vehicle's
/// vertical speed while its state is fresh at `now` (autopilot time, s).
pub(super) fn hold_setpoint(
    now: f64,
    tracker: &StateTracker,
    config: &BridgeConfig,
) -> AttitudeSetpoint {
    let p = config.controller.system;
    let fresh = tracker
        .ages(now)
        .vehicle_s
        .is_some_and(|age| age <= config.failsafe.vehicle_stale_s);
    let down_mps = tracker
        .vehicle_velocity_ned_mps()
        .filter(|_| fresh)
        .map(|v| v.z);
    let thrust = hold_thrust_n(p.total_mass_kg(), p.gravity_mps2, down_mps);
    AttitudeSetpoint::level(tracker.yaw_rad(), thrust)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hold_damps_a_vertical_speed_and_is_plain_hover_without_a_fresh_state() {
        let hover = hold_thrust_n(3.0, 9.81, None);
        assert!((hover - 3.0 * 9.81).abs() < 1e-12);
        assert!((hold_thrust_n(3.0, 9.81, Some(0.0)) - hover).abs() < 1e-12);
        // Sinking at 1 m/s: 2 m/s^2 more; climbing: less; never beyond half a g.
        assert!((hold_thrust_n(3.0, 9.81, Some(1.0)) - 3.0 * 11.81).abs() < 1e-9);
        assert!((hold_thrust_n(3.0, 9.81, Some(-1.0)) - 3.0 * 7.81).abs() < 1e-9);
        assert!((hold_thrust_n(3.0, 9.81, Some(10.0)) - 3.0 * 1.5 * 9.81).abs() < 1e-9);
    }
}
