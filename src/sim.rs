//! The in-process closed loop: plant -> measurement -> control core -> setpoint -> plant.
//!
//! No IO here: [`run`] returns the rows, and the caller decides what to write.

use crate::record::{Row, RowParts};
use crate::scenario::Scenario;
use slungload_core::prediction::{DelayCompensation, PredictionConfig};
use slungload_core::{CompliantController, CoreError, Measurement};
use slungload_sitl::plant::ExternalInputs;
use slungload_sitl::{AttitudeTarget, Disturbances, Plant, PlantState, Quat, Vec3, Wind};
use std::collections::VecDeque;

/// How to run a scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RunOptions {
    /// Seed of the disturbances.
    pub seed: u64,
    /// Whether `d1`, `d2` act.
    pub disturbances: bool,
}

/// A delay in the loop, to find the latency margin fast in-process (the margin the docs report is
/// measured through the SITL and the bridge, `slungload sweep faults`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LoopDelay {
    /// Age of the state when the controller gets it, s (the downlink).
    pub state_s: f64,
    /// From a control step to its setpoint acting on the plant, s (the uplink).
    pub actuation_s: f64,
    /// Delay compensation as the bridge runs it (none: the old state is used as it comes). Its
    /// `actuation_delay_s` is taken to be `actuation_s`: the sim knows its own uplink.
    pub prediction: Option<PredictionConfig>,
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
    observe: impl FnMut(&PhysicsStep),
) -> Result<Vec<Row>, CoreError> {
    run_delayed_observed(scenario, options, &LoopDelay::default(), observe)
}

/// As [`run`], with `delay` in the loop. Each row holds the plant's state at its time `t`, and the
/// reference and desired position the controller computed for `t`.
pub fn run_delayed(
    scenario: &Scenario,
    options: RunOptions,
    delay: &LoopDelay,
) -> Result<Vec<Row>, CoreError> {
    run_delayed_observed(scenario, options, delay, |_| {})
}

fn run_delayed_observed(
    scenario: &Scenario,
    options: RunOptions,
    delay: &LoopDelay,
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
    // The air: the scenario's wind, its gusts seeded with the run's seed (still air without one).
    let mut wind = scenario.wind.map(|cfg| Wind::new(cfg, options.seed));
    let ground_down_m = scenario.plant.ground_down_m.unwrap_or(0.0);
    // The wind at the vehicle at `t`, advanced to it: the altitude above the ground (z = 0 when the
    // plant has none) and the vehicle's velocity set the Dryden scales and the airspeed.
    let mut wind_at = |t: f64, s: &PlantState| {
        wind.as_mut().map_or(Vec3::zeros(), |w| {
            w.at(
                t,
                ground_down_m - s.vehicle_position_ned_m.z,
                &s.vehicle_velocity_ned_mps,
            )
        })
    };
    let actuation = scenario.actuation;
    let attitude_delay_steps = (actuation.attitude_delay_s / dt_physics).round() as usize;
    // The attitude targets of the last `attitude_delay_steps` physics steps, oldest first.
    let mut attitude_queue: VecDeque<Quat> = VecDeque::with_capacity(attitude_delay_steps + 1);

    let tuned_gains = scenario.controller.gains;
    let mut compensation = delay.prediction.map(|p| {
        DelayCompensation::new(
            PredictionConfig {
                actuation_delay_s: delay.actuation_s,
                ..p
            },
            scenario.controller.system,
            scenario.controller.rotor_time_constant_s,
        )
    });
    // The plant's past states (for the state delay), the setpoints on their way (for the actuation
    // delay), and what each step computed for the time it acts at (for the rows).
    let mut past = VecDeque::from([(0.0, *plant.state())]);
    let mut in_flight: VecDeque<(f64, AttitudeTarget)> = VecDeque::new();
    let mut computed: VecDeque<(f64, Vec3, Vec3)> = VecDeque::new();
    let mut acting = AttitudeTarget {
        attitude: plant.state().vehicle_attitude,
        thrust_n: scenario.plant.vehicle_mass_kg * scenario.plant.gravity_mps2
            + scenario.plant.load_mass_kg * scenario.plant.gravity_mps2,
        body_rate_ff_radps: None,
    };
    let mut last_force = None;

    let mut rows = Vec::with_capacity(steps + 1);
    for k in 0..=steps {
        let t = k as f64 * dt_control;
        let s = *plant.state();
        let sample_t = t - delay.state_s;
        while past.len() > 1 && past[1].0 <= sample_t + 1e-9 {
            past.pop_front();
        }
        let seen = past[0].1;
        let measured = Measurement {
            vehicle_position_ned_m: seen.vehicle_position_ned_m,
            vehicle_velocity_ned_mps: seen.vehicle_velocity_ned_mps,
            vehicle_attitude: seen.vehicle_attitude,
            load_position_ned_m: seen.load_position_ned_m,
            load_velocity_ned_mps: seen.load_velocity_ned_mps,
        };
        let (measurement, for_t) = match compensation.as_mut() {
            Some(c) => {
                let h = c.horizon_s(delay.state_s);
                controller.schedule_gains(c.gains(&tuned_gains))?;
                (
                    c.predict(&measured, sample_t, h, last_force.as_ref()),
                    sample_t + h,
                )
            }
            None => (measured, t),
        };
        let reference = scenario.reference.sample(for_t);
        let out = match compensation.as_ref() {
            Some(c) => controller.step_ahead(
                &measured,
                c.sampled_thrust_n(sample_t),
                &measurement,
                &reference,
                dt_control,
                Some(slungload_core::LoadInterval::of(dt_control)),
            )?,
            None => controller.step(&measurement, &reference, dt_control)?,
        };
        last_force = out.force_estimate_ned_n;
        if let Some(c) = compensation.as_mut() {
            c.commanded(t, &out.setpoint.thrust_vector_ned_n);
        }
        computed.push_back((for_t, reference.position_ned_m, out.desired.position_ned_m));
        while computed.len() > 1 && computed[1].0 <= t + 1e-9 {
            computed.pop_front();
        }
        let (_, reference_at_t, desired_at_t) = computed[0];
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
            reference: Some(&reference_at_t),
            desired: Some(&desired_at_t),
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
        row.set_wind(Some(&wind_at(t, &s)));
        rows.push(row);
        if k == steps {
            break;
        }
        in_flight.push_back((
            t + delay.actuation_s,
            AttitudeTarget {
                attitude: out.setpoint.attitude,
                thrust_n: out.setpoint.thrust_n,
                body_rate_ff_radps: None,
            },
        ));
        for i in 0..substeps {
            let tp = t + i as f64 * dt_physics;
            while in_flight.front().is_some_and(|(at, _)| *at <= tp + 1e-9) {
                acting = in_flight.pop_front().map_or(acting, |(_, target)| target);
            }
            // What the airframe makes of it, beyond the plant's own loops (`[actuation]`).
            attitude_queue.push_back(acting.attitude);
            if attitude_queue.len() > attitude_delay_steps + 1 {
                attitude_queue.pop_front();
            }
            let target = AttitudeTarget {
                attitude: attitude_queue[0],
                thrust_n: acting.thrust_n * actuation.thrust_scale,
                body_rate_ff_radps: None,
            };
            let (d1, d2) = disturbances
                .as_mut()
                .map_or((Vec3::zeros(), Vec3::zeros()), |d| d.at(tp));
            let external = ExternalInputs {
                load_force_ned_n: scenario.external_force.force_at(tp) + d1,
                cable_accel_disturbance_radps2: d2,
                wind_ned_mps: wind_at(tp, plant.state()),
            };
            let before = *plant.state();
            plant.step(&target, &external, dt_physics);
            past.push_back((tp + dt_physics, *plant.state()));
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
    use crate::scenario::Actuation;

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

    /// The mean of `f` over the rows in `[from_s, to_s]`.
    fn average(rows: &[Row], from_s: f64, to_s: f64, f: impl Fn(&Row) -> Vec3) -> Vec3 {
        let window: Vec<&Row> = rows
            .iter()
            .filter(|r| r.t >= from_s && r.t <= to_s)
            .collect();
        window.iter().map(|r| f(r)).sum::<Vec3>() / window.len() as f64
    }

    /// `config/windy_hover.toml` for `seconds`, its turbulence `turbulence`, its steady force learnt
    /// as wind or not.
    fn windy_hover(
        turbulence: slungload_sitl::Turbulence,
        seconds: f64,
        steady_force: bool,
    ) -> (Scenario, Vec<Row>) {
        let mut scenario = Scenario::load("config/windy_hover.toml").unwrap();
        scenario.duration_s = seconds;
        scenario.controller.steady_force.enabled = steady_force;
        if let Some(w) = scenario.wind.as_mut() {
            w.turbulence = turbulence;
        }
        let rows = run(
            &scenario,
            RunOptions {
                seed: 1,
                disturbances: true,
            },
        )
        .unwrap();
        (scenario, rows)
    }

    /// A steady 5 m/s wind from the west pushes both bodies east with their drag, 1.15 N in all
    /// (0.77 N on the vehicle, 0.38 N on the load); the total-momentum estimator sees their sum as
    /// the external force.
    ///
    /// Not told from a push (steady_force off), the admittance moves `p_des` by F / K = 0.29 m
    /// downwind, and the load itself less, 0.16 m: the controller's model then puts the whole force
    /// on the load, and tilts the cable to hold the load against the vehicle's share too. Measured
    /// with the drags apart: the load's drag alone moves load and `p_des` alike (0.096 m =
    /// 0.38 N / K); the vehicle's alone moves `p_des` 0.17 m and the load 0.04 m.
    ///
    /// Learnt as wind (steady_force on, the shipped windy configs), it is compensated, a third on
    /// the load and the rest by the vehicle's thrust, and not yielded to: the load holds `p_ref`.
    #[test]
    fn a_steady_wind_is_yielded_to_unless_it_is_learnt() {
        let (scenario, rows) = windy_hover(slungload_sitl::Turbulence::None, 20.0, false);
        let p = scenario.plant;
        let drag_n =
            0.5 * p.air_density_kgpm3 * (p.vehicle_drag_area_m2 + p.load_drag_area_m2) * 25.0;
        let k = scenario.controller.admittance.stiffness_npm[1];
        let offset = average(&rows, 15.0, 20.0, |r| {
            r.desired().unwrap() - r.reference().unwrap()
        });
        let estimate = average(&rows, 15.0, 20.0, |r| r.force_estimate().unwrap());
        let moved = average(&rows, 15.0, 20.0, |r| {
            r.load_position() - r.reference().unwrap()
        });
        assert!((estimate.y - drag_n).abs() < 0.02 * drag_n, "{estimate}");
        assert!(
            (offset.y - drag_n / k).abs() < 0.02 * drag_n / k,
            "{offset}"
        );
        assert!(offset.x.abs() < 0.01 && offset.z.abs() < 0.01, "{offset}");
        assert!(
            moved.y > 0.4 * drag_n / k && moved.y < 0.7 * drag_n / k,
            "{moved}"
        );
        // The rows carry the wind; a flight in still air logs zeros.
        assert!(rows
            .iter()
            .all(|r| (r.wind().unwrap() - Vec3::new(0.0, 5.0, 0.0)).norm() < 1e-12));
        assert!(fly(Actuation::default(), 1.0)
            .iter()
            .all(|r| r.wind() == Some(Vec3::zeros())));

        let (_, learnt) = windy_hover(slungload_sitl::Turbulence::None, 20.0, true);
        let offset = average(&learnt, 10.0, 20.0, |r| {
            r.desired().unwrap() - r.reference().unwrap()
        });
        let moved = average(&learnt, 10.0, 20.0, |r| {
            r.load_position() - r.reference().unwrap()
        });
        let estimate = average(&learnt, 10.0, 20.0, |r| r.force_estimate().unwrap());
        assert!((estimate.y - drag_n).abs() < 0.02 * drag_n, "{estimate}");
        assert!(offset.norm() < 0.01, "p_des still yields: {offset}");
        assert!(moved.norm() < 0.01, "the load does not hold p_ref: {moved}");
    }

    /// Light turbulence on top (sigma 1.5 m/s along and across, 0.77 m/s vertical): the load yields
    /// to the gusts, as to pushes, about `p_ref` once the steady wind is learnt. With seed 1 over t in
    /// [10, 60] s its RMS offset from `p_ref` is 0.11 m learnt; not learnt, 0.21 m about a downwind
    /// offset of 0.16 m (seeds 2 and 3: 0.13, 0.21 m).
    #[test]
    fn the_gusts_move_the_load_about_its_reference() {
        let offsets = |steady_force: bool| {
            let (_, rows) = windy_hover(slungload_sitl::Turbulence::Light, 60.0, steady_force);
            let window: Vec<Row> = rows.into_iter().filter(|r| r.t >= 10.0).collect();
            let n = window.len() as f64;
            let offset = |r: &Row| r.load_position() - r.reference().unwrap();
            let rms = (window.iter().map(|r| offset(r).norm_squared()).sum::<f64>() / n).sqrt();
            let mean = window.iter().map(offset).sum::<Vec3>() / n;
            (rms, mean, window)
        };
        let (rms, mean, window) = offsets(false);
        assert!(rms > 0.1 && rms < 0.3, "RMS offset {rms} m");
        assert!(mean.y > 0.1, "downwind: {mean}");
        let n = window.len() as f64;
        let wind = window.iter().map(|r| r.wind().unwrap()).collect::<Vec<_>>();
        let wind_mean = wind.iter().sum::<Vec3>() / n;
        let wind_sd = (wind
            .iter()
            .map(|w| (w - wind_mean).norm_squared())
            .sum::<f64>()
            / n)
            .sqrt();
        assert!(wind_sd > 1.0 && wind_sd < 3.5, "gusts {wind_sd} m/s");
        let (learnt_rms, learnt_mean, _) = offsets(true);
        assert!(
            learnt_rms < 0.7 * rms,
            "learnt {learnt_rms} m against {rms} m"
        );
        assert!(learnt_mean.y.abs() < 0.06, "{learnt_mean}");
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
