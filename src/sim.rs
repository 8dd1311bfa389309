//! The in-process closed loop: plant -> measurement -> control core -> setpoint -> plant.
//!
//! No IO here: [`run`] returns the rows, and the caller decides what to write.

use crate::record::{Row, RowParts};
use crate::scenario::Scenario;
use serde::{Deserialize, Serialize};
use slungload_core::{CompliantController, CoreError, Measurement};
use slungload_sitl::plant::ExternalInputs;
use slungload_sitl::{AttitudeTarget, Disturbances, Plant, PlantState, Quat, Vec3};
use std::collections::VecDeque;

/// How the vehicle carries out a setpoint beyond what the plant's own loops model: truths about the
/// airframe that the controller's config does not know (`[actuation]` in a scenario; default: none).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Actuation {
    /// Thrust the rotors make per newton the controller commands (1: the controller's thrust model
    /// is right; 0.85: the airframe makes 15 % less than it is asked for).
    pub thrust_scale: f64,
    /// Delay before the autopilot's attitude loop sees a new attitude target, s (the thrust goes
    /// through at once). Rounded to whole physics steps.
    pub attitude_delay_s: f64,
}

impl Default for Actuation {
    fn default() -> Self {
        Self {
            thrust_scale: 1.0,
            attitude_delay_s: 0.0,
        }
    }
}

impl Actuation {
    /// Checks the ranges; returns what is wrong.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.thrust_scale.is_finite() && self.thrust_scale > 0.0) {
            return Err(format!(
                "actuation.thrust_scale must be positive, got {}",
                self.thrust_scale
            ));
        }
        if !(self.attitude_delay_s.is_finite() && self.attitude_delay_s >= 0.0) {
            return Err(format!(
                "actuation.attitude_delay_s must be non-negative, got {}",
                self.attitude_delay_s
            ));
        }
        Ok(())
    }
}

/// How to run a scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunOptions {
    /// Seed of the disturbances.
    pub seed: u64,
    /// Whether `d1`, `d2` act.
    pub disturbances: bool,
}

/// One physics step, as the plant took it: for checking the plant against an independent model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PhysicsStep {
    /// Time at the start of the step, s.
    pub t_s: f64,
    /// Step length, s.
    pub dt_s: f64,
    /// State at the start.
    pub before: PlantState,
    /// State at the end.
    pub after: PlantState,
    /// Collective thrust over the step, N (along the body z axis as it turns during the step).
    pub thrust_n: f64,
    /// Forces from outside the rotors over the step.
    pub external: ExternalInputs,
    /// Cable tension at the end, N.
    pub tension_n: f64,
}

/// Runs `scenario` to its end and returns one row per control step.
pub fn run(scenario: &Scenario, options: RunOptions) -> Result<Vec<Row>, CoreError> {
    run_observed(scenario, options, |_| {})
}

/// As [`run`], calling `observe` after every physics step.
pub fn run_observed(
    scenario: &Scenario,
    options: RunOptions,
    mut observe: impl FnMut(&PhysicsStep),
) -> Result<Vec<Row>, CoreError> {
    let mut controller = CompliantController::new(scenario.controller)?;
    let mode = scenario.controller.mode.name();
    let dt_control = 1.0 / scenario.control_rate_hz;
    let substeps = scenario.physics_steps_per_control();
    let dt_physics = dt_control / substeps as f64;
    let steps = (scenario.duration_s * scenario.control_rate_hz).round() as usize;

    let start = scenario.reference.sample(0.0).position_ned_m;
    let mut plant = Plant::new(
        scenario.plant,
        PlantState::hanging(start, scenario.plant.cable_length_m),
    );
    let mut disturbances = options
        .disturbances
        .then_some(scenario.disturbance)
        .flatten()
        .map(|cfg| Disturbances::new(cfg, options.seed));

    let actuation = scenario.actuation;
    let delay_steps = (actuation.attitude_delay_s / dt_physics).round() as usize;
    // The attitude targets of the last `delay_steps` physics steps, oldest first.
    let mut attitude_queue: VecDeque<Quat> = VecDeque::with_capacity(delay_steps + 1);

    let mut rows = Vec::with_capacity(steps + 1);
    for k in 0..=steps {
        let t = k as f64 * dt_control;
        let s = *plant.state();
        let measurement = Measurement {
            vehicle_position_ned_m: s.vehicle_position_ned_m,
            vehicle_velocity_ned_mps: s.vehicle_velocity_ned_mps,
            vehicle_attitude: s.vehicle_attitude,
            load_position_ned_m: s.load_position_ned_m,
            load_velocity_ned_mps: s.load_velocity_ned_mps,
        };
        let reference = scenario.reference.sample(t);
        let out = controller.step(&measurement, &reference, dt_control)?;
        let force_true = scenario.external_force.force_at(t);
        let mut row = Row::from(RowParts {
            t,
            load_position: &s.load_position_ned_m,
            load_velocity: &s.load_velocity_ned_mps,
            vehicle_position: &s.vehicle_position_ned_m,
            vehicle_velocity: &s.vehicle_velocity_ned_mps,
            cable_dir: &out.load.cable_dir_ned,
            cable_rate: &out.load.cable_rate_ned_radps,
            attitude: &s.vehicle_attitude,
            reference: Some(&reference.position_ned_m),
            desired: Some(&out.desired.position_ned_m),
            force_true: Some(&force_true),
            force_estimate: out.force_estimate_ned_n.as_ref(),
            thrust_n: plant.thrust_n(),
            setpoint_attitude: &out.setpoint.attitude,
            setpoint_thrust_n: out.setpoint.thrust_n,
            tension_n: plant.tension_n(),
            mode,
            cable_dir_desired: Some(&out.cable_dir_desired_ned),
            saturated: out.setpoint.saturated,
        });
        row.set_load_identification(out.load_identification.as_ref());
        rows.push(row);
        if k == steps {
            break;
        }
        for i in 0..substeps {
            attitude_queue.push_back(out.setpoint.attitude);
            if attitude_queue.len() > delay_steps + 1 {
                attitude_queue.pop_front();
            }
            let target = AttitudeTarget {
                attitude: attitude_queue[0],
                thrust_n: out.setpoint.thrust_n * actuation.thrust_scale,
                body_rate_ff_radps: None,
            };
            let tp = t + i as f64 * dt_physics;
            let (d1, d2) = disturbances
                .as_mut()
                .map_or((Vec3::zeros(), Vec3::zeros()), |d| d.at(tp));
            let external = ExternalInputs {
                load_force_ned_n: scenario.external_force.force_at(tp) + d1,
                cable_accel_disturbance_radps2: d2,
            };
            let before = *plant.state();
            plant.step(&target, &external, dt_physics);
            observe(&PhysicsStep {
                t_s: tp,
                dt_s: dt_physics,
                before,
                after: *plant.state(),
                thrust_n: plant.thrust_n(),
                external,
                tension_n: plant.tension_n(),
            });
        }
    }
    Ok(rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fly(actuation: Actuation, seconds: f64) -> Vec<Row> {
        let mut scenario = Scenario::load("paper").unwrap();
        scenario.duration_s = seconds;
        scenario.actuation = actuation;
        scenario.validate().unwrap();
        run(
            &scenario,
            RunOptions {
                seed: 1,
                disturbances: false,
            },
        )
        .unwrap()
    }

    #[test]
    fn the_rotors_make_the_scaled_thrust() {
        let rows = fly(
            Actuation {
                thrust_scale: 0.85,
                ..Actuation::default()
            },
            2.0,
        );
        // In the hover at the end, the rotor lag (20 ms) has long settled.
        let r = rows.last().unwrap();
        assert!(
            (r.thrust_n - 0.85 * r.sp_thrust_n).abs() < 0.01 * r.thrust_n,
            "{} vs 0.85 x {}",
            r.thrust_n,
            r.sp_thrust_n
        );
    }

    #[test]
    fn no_delay_is_the_default_and_a_delay_changes_the_flight() {
        let default = fly(Actuation::default(), 5.0);
        let zero = fly(
            Actuation {
                attitude_delay_s: 0.0,
                thrust_scale: 1.0,
            },
            5.0,
        );
        assert_eq!(default, zero);
        let delayed = fly(
            Actuation {
                attitude_delay_s: 0.04,
                ..Actuation::default()
            },
            5.0,
        );
        assert_ne!(default.last(), delayed.last());
    }

    #[test]
    fn bad_actuation_is_refused() {
        for bad in [
            Actuation {
                thrust_scale: 0.0,
                ..Actuation::default()
            },
            Actuation {
                attitude_delay_s: -0.01,
                ..Actuation::default()
            },
            Actuation {
                attitude_delay_s: f64::NAN,
                ..Actuation::default()
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }
}
