//! Forward prediction over the loop delay, and the gain schedule on it.
//!
//! A setpoint computed from a state sampled at `t_s` acts on the vehicle only at `t_s + h`: the
//! state is `h_down` old when it reaches the controller (the downlink), and the setpoint takes
//! `h_up` more to reach the autopilot (the uplink). Remark 1 of the paper names this latency as the
//! main threat to the method on a real vehicle. A loop that feeds back a state `h` old loses `w h` of
//! phase at each frequency `w`; the cable loop (6 rad/s) has little to give.
//!
//! [`Predictor`] brings the measured state forward to `t_s + h`, the instant the next setpoint will
//! act, with the reduced two-body model (two point masses on a rigid cable, as [`crate::model`]
//! derives it), driven by the thrust vectors already commanded but not yet acting. Over the horizon,
//! the thrust the vehicle makes follows the commands as they arrive: its direction through the
//! autopilot's attitude loop (a first-order lag) and its magnitude through the rotors' lag. The
//! external force on the load is taken as the latest estimate, held.
//!
//! What prediction cannot remove (the model's error grows with the horizon, and a delay beyond
//! `max_horizon_s` is not predicted at all), [`GainSchedule`] makes room for: it lowers the load's
//! position-loop bandwidth as the delay grows, at constant damping ratio.
//!
//! Its length past 600 lines is its unit tests' (about 160 lines).

use crate::controller::Measurement;
use crate::flight_controller::Gains;
use crate::math::rotation_vector_between;
use crate::model::{CableMap, LoadState, SystemParams};
use crate::{Quat, Vec3, E3};
use num_traits::Float;
use serde::{Deserialize, Serialize};

/// Commands remembered: enough for the longest horizon at the fastest control rate (0.25 s at 250 Hz).
const HISTORY: usize = 64;
/// A command this much earlier than the last one (s) belongs to a new clock: the history is void.
const CLOCK_RESET_S: f64 = 1.0;

/// How the vehicle answers a command, for the prediction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Response {
    /// Time constant of the autopilot's attitude loop, s: the thrust direction follows the commanded
    /// one with this first-order lag (about `1/MC_ROLL_P` plus the rate loop's lag).
    pub attitude_time_constant_s: f64,
    /// Time constant of the rotors' thrust, s.
    pub rotor_time_constant_s: f64,
    /// Longest integration step over the horizon, s.
    pub max_step_s: f64,
}

impl Response {
    /// Whether every value is positive and finite (the rotor lag may be 0).
    pub fn is_valid(&self) -> bool {
        self.attitude_time_constant_s.is_finite()
            && self.attitude_time_constant_s > 0.0
            && self.rotor_time_constant_s.is_finite()
            && self.rotor_time_constant_s >= 0.0
            && self.max_step_s.is_finite()
            && self.max_step_s > 0.0
    }
}

/// A command the vehicle acts on from `acts_at_s` (autopilot clock), until the next one.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Command {
    acts_at_s: f64,
    /// `T r3_d`, NED, N.
    thrust_vector_ned_n: Vec3,
}

/// The state brought forward over the loop delay.
#[derive(Debug, Clone, Copy)]
pub struct Predictor {
    params: SystemParams,
    response: Response,
    /// A ring of the latest commands, in the order they act.
    history: [Option<Command>; HISTORY],
    next: usize,
}

/// Both bodies and the thrust they are under, during the integration.
#[derive(Debug, Clone, Copy)]
struct Bodies {
    vehicle_position: Vec3,
    vehicle_velocity: Vec3,
    load_position: Vec3,
    load_velocity: Vec3,
    /// The body z axis `r3`, NED, unit.
    thrust_axis: Vec3,
    /// `T`, N.
    thrust_n: f64,
}

impl Predictor {
    /// A predictor for the bodies of `params`, whose vehicle answers commands as `response` says.
    pub fn new(params: SystemParams, response: Response) -> Self {
        Self {
            params,
            response,
            history: [None; HISTORY],
            next: 0,
        }
    }

    /// Forgets the commands (when they no longer fly the vehicle: passive, or a new engagement).
    pub fn reset(&mut self) {
        self.history = [None; HISTORY];
        self.next = 0;
    }

    /// Remembers that the vehicle acts on `setpoint_thrust_vector_ned_n` (`T r3_d`, N) from
    /// `acts_at_s` on: the time it was computed for plus the uplink's delay.
    pub fn commanded(&mut self, acts_at_s: f64, setpoint_thrust_vector_ned_n: &Vec3) {
        if !(acts_at_s.is_finite() && setpoint_thrust_vector_ned_n.iter().all(|x| x.is_finite())) {
            return;
        }
        // The ring stays in time order. A small step back is the jitter of an estimated clock (this
        // command acts with the last one); a large one is a new clock (a reboot): start over.
        let mut acts_at_s = acts_at_s;
        if let Some(latest) = self.latest() {
            if acts_at_s < latest.acts_at_s - CLOCK_RESET_S {
                self.reset();
            } else {
                acts_at_s = acts_at_s.max(latest.acts_at_s);
            }
        }
        self.history[self.next] = Some(Command {
            acts_at_s,
            thrust_vector_ned_n: *setpoint_thrust_vector_ned_n,
        });
        self.next = (self.next + 1) % HISTORY;
    }

    fn latest(&self) -> Option<Command> {
        self.history[(self.next + HISTORY - 1) % HISTORY]
    }

    /// The command acting at `t_s`, if one is known.
    fn acting_at(&self, t_s: f64) -> Option<Command> {
        (1..=HISTORY)
            .map(|back| self.history[(self.next + HISTORY - back) % HISTORY])
            .take_while(Option::is_some)
            .flatten()
            .find(|c| c.acts_at_s <= t_s)
    }

    /// The thrust the rotors make at `t_s`, N: the commands known up to then through the rotors' lag
    /// (`None` before the first command acts).
    pub fn thrust_at(&self, t_s: f64) -> Option<f64> {
        let tau = self.response.rotor_time_constant_s;
        let mut known = (1..=HISTORY)
            .rev()
            .filter_map(|back| self.history[(self.next + HISTORY - back) % HISTORY])
            .take_while(|c| c.acts_at_s <= t_s)
            .peekable();
        let mut thrust = known.peek()?.thrust_vector_ned_n.norm();
        while let Some(c) = known.next() {
            let until = known.peek().map_or(t_s, |n| n.acts_at_s);
            let target = c.thrust_vector_ned_n.norm();
            let decay = if tau > 0.0 {
                Float::exp(-(until - c.acts_at_s) / tau)
            } else {
                0.0
            };
            thrust = target + (thrust - target) * decay;
        }
        Some(thrust)
    }

    /// The first time after `t_s` at which a new command starts to act.
    fn next_change_after(&self, t_s: f64) -> Option<f64> {
        (1..=HISTORY)
            .map(|back| self.history[(self.next + HISTORY - back) % HISTORY])
            .take_while(Option::is_some)
            .flatten()
            .take_while(|c| c.acts_at_s > t_s)
            .last()
            .map(|c| c.acts_at_s)
    }

    /// `measurement`, sampled at `sample_time_s`, brought forward by `horizon_s` with the load under
    /// the external force `force_on_load_ned_n` (the latest estimate). A horizon of 0 (or less) returns
    /// the measurement unchanged. Where no command is known, the thrust is the hover thrust of both
    /// bodies along the measured body axis.
    pub fn predict(
        &self,
        measurement: &Measurement,
        sample_time_s: f64,
        horizon_s: f64,
        force_on_load_ned_n: &Vec3,
    ) -> Measurement {
        if !(horizon_s > 0.0 && horizon_s.is_finite() && sample_time_s.is_finite()) {
            return *measurement;
        }
        let p = &self.params;
        let hover = p.total_mass_kg() * p.gravity_mps2;
        let axis = measurement.vehicle_attitude * E3;
        let mut bodies = Bodies {
            vehicle_position: measurement.vehicle_position_ned_m,
            vehicle_velocity: measurement.vehicle_velocity_ned_mps,
            load_position: measurement.load_position_ned_m,
            load_velocity: measurement.load_velocity_ned_mps,
            thrust_axis: axis,
            thrust_n: self.thrust_at(sample_time_s).unwrap_or(hover),
        };
        let cable_m = (bodies.load_position - bodies.vehicle_position).norm();
        let mut t = sample_time_s;
        let end = sample_time_s + horizon_s;
        while t < end - 1e-12 {
            // Step to the next command change, at most max_step_s.
            let mut dt = (end - t).min(self.response.max_step_s);
            if let Some(change) = self.next_change_after(t) {
                if change < t + dt && change > t + 1e-9 {
                    dt = change - t;
                }
            }
            let command = self
                .acting_at(t)
                .map_or(axis * hover, |c| c.thrust_vector_ned_n);
            bodies = self.step(&bodies, &command, force_on_load_ned_n, cable_m, dt);
            t += dt;
        }
        // The attitude: the measured one, turned so that its body z axis is the predicted one.
        let turn = Quat::from_scaled_axis(rotation_vector_between(&axis, &bodies.thrust_axis));
        Measurement {
            vehicle_position_ned_m: bodies.vehicle_position,
            vehicle_velocity_ned_mps: bodies.vehicle_velocity,
            vehicle_attitude: turn * measurement.vehicle_attitude,
            load_position_ned_m: bodies.load_position,
            load_velocity_ned_mps: bodies.load_velocity,
        }
    }

    /// One step of `dt_s` under `command` (`T r3_d`): semi-implicit Euler on the two bodies, the cable
    /// kept at `cable_m` by projection (so its length does not drift over the horizon).
    fn step(&self, b: &Bodies, command: &Vec3, force: &Vec3, cable_m: f64, dt_s: f64) -> Bodies {
        let p = &self.params;
        let lag = |tau: f64| {
            if tau > 0.0 {
                1.0 - Float::exp(-dt_s / tau)
            } else {
                1.0
            }
        };
        let commanded_n = command.norm();
        let commanded_axis = if commanded_n > 1e-9 {
            command / commanded_n
        } else {
            b.thrust_axis
        };
        let blended = b.thrust_axis
            + (commanded_axis - b.thrust_axis) * lag(self.response.attitude_time_constant_s);
        let thrust_axis = if blended.norm() > 1e-9 {
            blended.normalize()
        } else {
            b.thrust_axis
        };
        let thrust_n =
            b.thrust_n + (commanded_n - b.thrust_n) * lag(self.response.rotor_time_constant_s);
        let thrust = thrust_axis * thrust_n;
        let gravity = E3 * p.gravity_mps2;
        // The cable's tension from the constraint, as the model derives it; a slack cable pulls nothing.
        let (tension, q) = match LoadState::from_bodies(
            &b.vehicle_position,
            &b.vehicle_velocity,
            &b.load_position,
            &b.load_velocity,
        ) {
            Ok(load) => (
                CableMap::new(p, &load, Some(force))
                    .tension_n(&thrust)
                    .max(0.0),
                load.cable_dir_ned,
            ),
            Err(_) => (0.0, E3),
        };
        let vehicle_accel = (q * tension - thrust) / p.vehicle_mass_kg + gravity;
        let load_accel = (force - q * tension) / p.load_mass_kg + gravity;
        let mut vehicle_velocity = b.vehicle_velocity + vehicle_accel * dt_s;
        let mut load_velocity = b.load_velocity + load_accel * dt_s;
        let mut vehicle_position = b.vehicle_position + vehicle_velocity * dt_s;
        let mut load_position = b.load_position + load_velocity * dt_s;
        let offset = load_position - vehicle_position;
        if tension > 0.0 || offset.norm() > cable_m {
            // Taut: back onto the sphere, and no speed along the cable; the correction is shared by
            // mass, so the total momentum (which the cable cannot change) is kept.
            let dir = offset / offset.norm().max(1e-9);
            let share_v = p.load_mass_kg / p.total_mass_kg();
            let stretch = offset.norm() - cable_m;
            vehicle_position += dir * (stretch * share_v);
            load_position -= dir * (stretch * (1.0 - share_v));
            let along = dir.dot(&(load_velocity - vehicle_velocity));
            vehicle_velocity += dir * (along * share_v);
            load_velocity -= dir * (along * (1.0 - share_v));
        }
        Bodies {
            vehicle_position,
            vehicle_velocity,
            load_position,
            load_velocity,
            thrust_axis,
            thrust_n,
        }
    }
}

/// The load's position loop as the delay grows: above `from_s`, its natural frequency falls as
/// `1 / (1 + (h - from_s) / scale_s)`, down to `min_ratio` of the tuned one, with its damping ratio
/// kept. The cable loop is left alone: it needs all its damping against the autopilot's attitude
/// lag (config/paper.toml), and softening it was measured to lose margin, not gain it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GainSchedule {
    /// Delay up to which the tuned gains are kept, s.
    pub from_s: f64,
    /// Delay over which the bandwidth halves, beyond `from_s`, s.
    pub scale_s: f64,
    /// Smallest share of the tuned natural frequency, 0..1.
    pub min_ratio: f64,
}

impl GainSchedule {
    /// Whether the values are in range.
    pub fn is_valid(&self) -> bool {
        self.from_s.is_finite()
            && self.from_s >= 0.0
            && self.scale_s.is_finite()
            && self.scale_s > 0.0
            && self.min_ratio > 0.0
            && self.min_ratio <= 1.0
    }

    /// The share of the tuned cable-loop natural frequency at delay `delay_s`, in `min_ratio..=1`.
    pub fn ratio(&self, delay_s: f64) -> f64 {
        let excess = (delay_s - self.from_s).max(0.0);
        (1.0 / (1.0 + excess / self.scale_s)).max(self.min_ratio)
    }

    /// `tuned` with the position loop scheduled for `delay_s`: `k_p` by the ratio squared, `k_v` by
    /// the ratio (the same damping ratio at the lower frequency).
    pub fn gains(&self, tuned: &Gains, delay_s: f64) -> Gains {
        let r = self.ratio(delay_s);
        Gains {
            position: tuned.position.map(|k| k * r * r),
            velocity: tuned.velocity.map(|k| k * r),
            ..*tuned
        }
    }
}

/// Prediction and gain schedule, as a config file sets them (the bridge's `[prediction]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PredictionConfig {
    /// Whether the state is brought forward and the gains scheduled (off: the state is used as it
    /// comes, however old).
    pub enabled: bool,
    /// Longest horizon predicted over, s: a longer delay is predicted over this much only (the model's
    /// error grows with the horizon), and the stale-state failsafe deals with the rest.
    pub max_horizon_s: f64,
    /// The part of the loop's delay the timestamps cannot see, s: the link's latency both ways
    /// (the uplink's transit, and the downlink's, since the bridge's clock runs on the vehicle
    /// samples' arrivals; TIMESYNC measures it, `downlink_latency_ms` in the health log) and the
    /// autopilot's setpoint handling. The load tracker's lag behind the vehicle's stream is in the
    /// state's age.
    pub actuation_delay_s: f64,
    /// The autopilot attitude loop's time constant, s (about `1/MC_ROLL_P` plus the rate loop's lag).
    pub attitude_time_constant_s: f64,
    /// Weight of a new delay measurement in the running estimate, 0..1 (it smooths the jitter out).
    pub delay_smoothing: f64,
    /// The cable loop's gains against the delay.
    pub schedule: GainSchedule,
}

impl Default for PredictionConfig {
    /// On; up to 0.25 s; 5 ms of uplink; PX4's attitude loop; the schedule beyond the horizon.
    fn default() -> Self {
        Self {
            enabled: true,
            max_horizon_s: 0.25,
            actuation_delay_s: 0.005,
            attitude_time_constant_s: 0.1,
            delay_smoothing: 0.1,
            schedule: GainSchedule {
                from_s: 0.25,
                scale_s: 0.3,
                min_ratio: 0.5,
            },
        }
    }
}

impl PredictionConfig {
    /// Whether every value is in range.
    pub fn is_valid(&self) -> bool {
        let non_negative = |x: f64| x.is_finite() && x >= 0.0;
        non_negative(self.max_horizon_s)
            && non_negative(self.actuation_delay_s)
            && self.attitude_time_constant_s.is_finite()
            && self.attitude_time_constant_s > 0.0
            && self.delay_smoothing > 0.0
            && self.delay_smoothing <= 1.0
            && self.schedule.is_valid()
    }
}

/// The loop's delay compensation: the delay estimate, the predictor and the gain schedule, for one
/// control loop. The caller measures the state's age; this adds the actuation delay, smooths and
/// bounds the sum, predicts over it, and schedules the gains on it.
#[derive(Debug, Clone, Copy)]
pub struct DelayCompensation {
    config: PredictionConfig,
    predictor: Predictor,
    delay_s: Option<f64>,
}

impl DelayCompensation {
    /// Compensation for the bodies of `params`, whose rotors lag by `rotor_time_constant_s`.
    pub fn new(config: PredictionConfig, params: SystemParams, rotor_time_constant_s: f64) -> Self {
        let response = Response {
            attitude_time_constant_s: config.attitude_time_constant_s,
            rotor_time_constant_s,
            max_step_s: 0.002,
        };
        Self {
            config,
            predictor: Predictor::new(params, response),
            delay_s: None,
        }
    }

    /// Its config.
    pub fn config(&self) -> &PredictionConfig {
        &self.config
    }

    /// The horizon to predict over, s, for a state `state_age_s` old when the step runs: the age plus
    /// the actuation delay, smoothed, within `0..=max_horizon_s`. 0 when prediction is off.
    pub fn horizon_s(&mut self, state_age_s: f64) -> f64 {
        if !self.config.enabled || !state_age_s.is_finite() {
            return 0.0;
        }
        let delay = state_age_s.max(0.0) + self.config.actuation_delay_s;
        let a = self.config.delay_smoothing;
        let smoothed = self.delay_s.map_or(delay, |d| d + a * (delay - d));
        self.delay_s = Some(smoothed);
        smoothed.min(self.config.max_horizon_s)
    }

    /// `measurement`, sampled at `sample_time_s`, brought forward by `horizon_s` under the estimated
    /// force on the load (none: no force).
    pub fn predict(
        &self,
        measurement: &Measurement,
        sample_time_s: f64,
        horizon_s: f64,
        force_on_load_ned_n: Option<&Vec3>,
    ) -> Measurement {
        let force = force_on_load_ned_n.copied().unwrap_or_else(Vec3::zeros);
        self.predictor
            .predict(measurement, sample_time_s, horizon_s, &force)
    }

    /// The thrust that acted at `sample_time_s`, N, for the force estimator (hover with the load
    /// before any command is known).
    pub fn sampled_thrust_n(&self, sample_time_s: f64) -> f64 {
        let p = &self.predictor.params;
        self.commanded_thrust_at_n(sample_time_s)
            .unwrap_or(p.total_mass_kg() * p.gravity_mps2)
    }

    /// The thrust the rotors make at `t_s`, commanded N, from the commands known (`None` before
    /// the first acts).
    pub fn commanded_thrust_at_n(&self, t_s: f64) -> Option<f64> {
        self.predictor.thrust_at(t_s)
    }

    /// The loop delay as estimated (smoothed), s; 0 before the first step or when off.
    pub fn delay_s(&self) -> f64 {
        self.delay_s.unwrap_or(0.0)
    }

    /// The gains to fly with: the tuned ones, scheduled on the estimated loop delay (unchanged when
    /// off).
    pub fn gains(&self, tuned: &Gains) -> Gains {
        if self.config.enabled {
            self.config.schedule.gains(tuned, self.delay_s())
        } else {
            *tuned
        }
    }

    /// A setpoint with thrust vector `thrust_vector_ned_n` left at autopilot time `sent_s`: it acts
    /// from `sent_s` plus the actuation delay on.
    pub fn commanded(&mut self, sent_s: f64, thrust_vector_ned_n: &Vec3) {
        self.predictor
            .commanded(sent_s + self.config.actuation_delay_s, thrust_vector_ned_n);
    }

    /// Forgets the commands and the delay estimate.
    pub fn reset(&mut self) {
        self.predictor.reset();
        self.delay_s = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::tests::PAPER;
    use proptest::prelude::*;

    const RESPONSE: Response = Response {
        attitude_time_constant_s: 0.15,
        rotor_time_constant_s: 0.02,
        max_step_s: 0.002,
    };

    fn hanging(velocity: Vec3) -> Measurement {
        Measurement {
            vehicle_position_ned_m: Vec3::new(0.3, -0.2, -4.2),
            vehicle_velocity_ned_mps: velocity,
            vehicle_attitude: Quat::from_euler_angles(0.0, 0.0, 0.7),
            load_position_ned_m: Vec3::new(0.3, -0.2, -3.0),
            load_velocity_ned_mps: velocity,
        }
    }

    fn close(a: &Measurement, b: &Measurement, tol: f64) -> bool {
        (a.vehicle_position_ned_m - b.vehicle_position_ned_m).norm() < tol
            && (a.vehicle_velocity_ned_mps - b.vehicle_velocity_ned_mps).norm() < tol
            && (a.load_position_ned_m - b.load_position_ned_m).norm() < tol
            && (a.load_velocity_ned_mps - b.load_velocity_ned_mps).norm() < tol
            && a.vehicle_attitude.angle_to(&b.vehicle_attitude) < tol
    }

    #[test]
    fn a_command_in_the_pipeline_moves_the_prediction() {
        let mut p = Predictor::new(PAPER, RESPONSE);
        let hover = PAPER.total_mass_kg() * PAPER.gravity_mps2;
        // A command tilted to accelerate north (r3 has a -x part) starts acting 20 ms into the horizon.
        let tilted = Vec3::new(-0.2, 0.0, 1.0).normalize() * hover;
        p.commanded(0.0, &(E3 * hover));
        p.commanded(0.02, &tilted);
        let m = hanging(Vec3::zeros());
        let ahead = p.predict(&m, 0.0, 0.2, &Vec3::zeros());
        assert!(ahead.vehicle_velocity_ned_mps.x > 0.05, "{ahead:?}");
        assert!(ahead.load_velocity_ned_mps.x.abs() < ahead.vehicle_velocity_ned_mps.x);
        // It turned towards the command, and not past it.
        let axis = ahead.vehicle_attitude * E3;
        assert!(axis.x < -0.05 && axis.x > tilted.normalize().x, "{axis}");
        // The cable keeps its length.
        let d = (ahead.load_position_ned_m - ahead.vehicle_position_ned_m).norm();
        assert!((d - 1.2).abs() < 1e-9, "{d}");
    }

    #[test]
    fn a_jittery_clock_keeps_the_history_and_a_reboot_clears_it() {
        let mut p = Predictor::new(PAPER, RESPONSE);
        p.commanded(10.0, &(E3 * 20.0));
        // 3 ms back: clock jitter; the command acts with the last one, and both are kept.
        p.commanded(9.997, &(E3 * 40.0));
        assert_eq!(p.thrust_at(9.999), None);
        assert!(p.thrust_at(10.5).unwrap() > 39.0);
        // Far back: a new clock; what was known is void.
        p.commanded(2.0, &(E3 * 30.0));
        assert_eq!(p.thrust_at(9.0), Some(30.0));
        assert_eq!(p.thrust_at(1.9), None);
    }

    #[test]
    fn schedule_keeps_the_tuned_gains_at_small_delays_and_the_damping_ratio_always() {
        let s = GainSchedule {
            from_s: 0.02,
            scale_s: 0.1,
            min_ratio: 0.5,
        };
        let tuned = Gains {
            position: [4.0; 3],
            velocity: [3.6; 3],
            axis_angle: 36.0,
            axis_rate: 12.0,
        };
        assert_eq!(s.gains(&tuned, 0.0), tuned);
        assert_eq!(s.gains(&tuned, 0.02), tuned);
        let later = s.gains(&tuned, 0.12);
        assert!((later.position[0] - 1.0).abs() < 1e-12 && (later.velocity[2] - 1.8).abs() < 1e-12);
        assert_eq!((later.axis_angle, later.axis_rate), (36.0, 12.0));
        assert_eq!(s.ratio(10.0), 0.5);
        let zeta = |g: &Gains| g.velocity[1] / (2.0 * g.position[1].sqrt());
        assert!((zeta(&later) - zeta(&tuned)).abs() < 1e-12);
    }

    fn vec(scale: f64) -> impl Strategy<Value = Vec3> {
        (-scale..scale, -scale..scale, -scale..scale).prop_map(|(x, y, z)| Vec3::new(x, y, z))
    }

    proptest! {
        #[test]
        fn zero_horizon_is_the_identity(
            v in vec(3.0), f in vec(5.0), yaw in -3.0..3.0f64, t in -10.0..10.0f64,
            command in vec(30.0),
        ) {
            let mut p = Predictor::new(PAPER, RESPONSE);
            p.commanded(t - 0.05, &command);
            let mut m = hanging(v);
            m.vehicle_attitude = Quat::from_euler_angles(0.1, -0.2, yaw);
            prop_assert_eq!(p.predict(&m, t, 0.0, &f), m);
        }

        /// Hanging at rest in a steady hover, both bodies moving together: the motion is uniform, and
        /// the prediction exact, whatever the horizon and velocity.
        #[test]
        fn constant_velocity_is_exact(v in vec(3.0), h in 0.0..0.25f64, t in -10.0..10.0f64) {
            let mut p = Predictor::new(PAPER, RESPONSE);
            let hover = PAPER.total_mass_kg() * PAPER.gravity_mps2;
            p.commanded(t - 0.1, &(E3 * hover));
            let m = hanging(v);
            let ahead = p.predict(&m, t, h, &Vec3::zeros());
            let mut expected = m;
            expected.vehicle_position_ned_m += v * h;
            expected.load_position_ned_m += v * h;
            prop_assert!(close(&ahead, &expected, 1e-9), "{:?} vs {:?}", ahead, expected);
        }

        /// A steady push on the load, balanced by a steady tilt, keeps the bodies at rest: the
        /// prediction stays put (the force estimate enters as the model says).
        #[test]
        fn a_balanced_push_stays_balanced(fx in -3.0..3.0f64, fy in -3.0..3.0f64, h in 0.0..0.25f64) {
            let mut p = Predictor::new(PAPER, RESPONSE);
            let g = PAPER.gravity_mps2;
            let force = Vec3::new(fx, fy, 0.0);
            // Load: m_L g e3 - t q + F = 0; vehicle: -u + m_V g e3 + t q = 0.
            let pull = E3 * (PAPER.load_mass_kg * g) + force; // t q
            let q = pull.normalize();
            let thrust = E3 * (PAPER.vehicle_mass_kg * g) + pull;
            let vehicle = Vec3::new(0.0, 0.0, -4.2);
            let m = Measurement {
                vehicle_position_ned_m: vehicle,
                vehicle_velocity_ned_mps: Vec3::zeros(),
                vehicle_attitude: Quat::from_scaled_axis(rotation_vector_between(&E3, &thrust.normalize())),
                load_position_ned_m: vehicle + q * PAPER.cable_length_m,
                load_velocity_ned_mps: Vec3::zeros(),
            };
            p.commanded(-0.1, &thrust);
            let ahead = p.predict(&m, 0.0, h, &force);
            prop_assert!(close(&ahead, &m, 1e-9), "{:?}", ahead);
        }

        /// Any state and command: finite out, the cable's length kept.
        #[test]
        fn stays_finite_and_on_the_cable(
            v in vec(3.0), w in vec(2.0), f in vec(5.0), command in vec(40.0), h in 0.0..0.25f64,
        ) {
            let mut p = Predictor::new(PAPER, RESPONSE);
            p.commanded(0.01, &command);
            let mut m = hanging(v);
            m.load_velocity_ned_mps += w.cross(&E3) * 1.2;
            let ahead = p.predict(&m, 0.0, h, &f);
            let values = [ahead.vehicle_position_ned_m, ahead.vehicle_velocity_ned_mps,
                ahead.load_position_ned_m, ahead.load_velocity_ned_mps];
            prop_assert!(values.iter().all(|x| x.iter().all(|c| c.is_finite())));
            let d = (ahead.load_position_ned_m - ahead.vehicle_position_ned_m).norm();
            prop_assert!(d <= 1.2 + 1e-9, "{}", d);
        }
    }
}
