//! The in-process closed loop of a formation: the plant of 2 to 4 vehicles and one load ->
//! measurement -> the formation's control core -> one setpoint per vehicle -> the plant.
//!
//! No IO here: [`run`] returns the rows and [`FormationSummary::of`] their figures; the caller
//! writes them ([`crate::output::write_formation_state_csv`], [`crate::formation_plots`]).

use crate::formation_scenario::FormationScenario;
use crate::sim::RunOptions;
use crate::summary::{rms, HoldFigures, HoldSample};
use serde::Serialize;
use slungload_core::formation_controller::{FormationMeasurement, VehicleMeasurement};
use slungload_core::CoreError;
use slungload_sitl::plant::ExternalInputs;
use slungload_sitl::{AttitudeTarget, Disturbances, Formation, FormationState, Quat, Vec3};

/// One vehicle at one control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleRow {
    /// Position, NED, m.
    pub position: Vec3,
    /// Velocity, NED, m/s.
    pub velocity: Vec3,
    /// Attitude, body FRD to NED.
    pub attitude: Quat,
    /// Its cable's direction `q_i`, vehicle to load.
    pub cable_dir: Vec3,
    /// Its share's direction, the commanded `q_i`.
    pub cable_dir_desired: Vec3,
    /// The setpoint's attitude.
    pub setpoint_attitude: Quat,
    /// The setpoint's thrust, N.
    pub setpoint_thrust_n: f64,
    /// What its rotors make now, N.
    pub thrust_n: f64,
    /// Its cable's tension in the plant, N (0 when slack).
    pub tension_n: f64,
    /// Its share's tension, N.
    pub share_tension_n: f64,
    /// Whether its share was raised to the minimum tension.
    pub clamped: bool,
    /// Whether the controller saw its cable slack.
    pub slack: bool,
    /// Whether its setpoint hit a limit.
    pub saturated: bool,
}

/// The flight at one control step: the load's columns as the single vehicle's `state.csv`, and
/// every vehicle's.
#[derive(Debug, Clone, PartialEq)]
pub struct FormationRow {
    /// Time since the start, s.
    pub t: f64,
    /// Load position, NED, m.
    pub load_position: Vec3,
    /// Load velocity, NED, m/s.
    pub load_velocity: Vec3,
    /// The reference `p_ref`, m.
    pub reference: Vec3,
    /// The compliant desired position `p_des`, m.
    pub desired: Vec3,
    /// The true scheduled external force (without `d1`), N.
    pub force_true: Vec3,
    /// The estimated external force, N (`None` in the baseline).
    pub force_estimate: Option<Vec3>,
    /// The cables' force the load's law demands, N.
    pub cable_force_demand: Vec3,
    /// Whether the allocator refused this step's demand (the last allocation was flown).
    pub allocation_refused: bool,
    /// The vehicles, in the formation's order.
    pub vehicles: Vec<VehicleRow>,
}

fn xyz(name: &str) -> [String; 3] {
    ["x", "y", "z"].map(|a| format!("{name}_{a}"))
}

fn wxyz(name: &str) -> [String; 4] {
    ["w", "x", "y", "z"].map(|a| format!("{name}_{a}"))
}

impl FormationRow {
    /// The columns of `state.csv` for `count` vehicles: the load's as the single vehicle's file
    /// names them, then each vehicle's with its number from 1 (`p_v1_x`, `tension1_n`, ...).
    pub fn csv_header(count: usize) -> Vec<String> {
        let mut h = vec!["t".to_string()];
        for name in ["p_l", "v_l", "p_ref", "p_des", "f_ext", "f_hat", "f_cables"] {
            h.extend(xyz(name));
        }
        h.extend(["mode", "allocation_refused"].map(String::from));
        for k in 1..=count {
            for name in ["p_v", "v_v", "q", "q_d"] {
                h.extend(xyz(&format!("{name}{k}")));
            }
            h.extend(wxyz(&format!("att{k}")));
            h.extend(wxyz(&format!("sp{k}")));
            h.extend(
                [
                    "sp_thrust{k}_n",
                    "thrust{k}_n",
                    "tension{k}_n",
                    "share_tension{k}_n",
                    "clamped{k}",
                    "slack{k}",
                    "sp_saturated{k}",
                ]
                .map(|c| c.replace("{k}", &k.to_string())),
            );
        }
        h
    }

    /// This row's values in the order of [`FormationRow::csv_header`]; an absent value (no
    /// estimate in the baseline) is an empty cell, as in the single vehicle's file.
    pub fn csv_record(&self, mode: &str) -> Vec<String> {
        let v3 = |v: &Vec3| [v.x, v.y, v.z].map(|x| x.to_string());
        let q4 = |q: &Quat| {
            let q = q.quaternion();
            [q.w, q.i, q.j, q.k].map(|x| x.to_string())
        };
        let flag = |b: bool| (b as u8).to_string();
        let mut r = vec![self.t.to_string()];
        for v in [
            &self.load_position,
            &self.load_velocity,
            &self.reference,
            &self.desired,
            &self.force_true,
        ] {
            r.extend(v3(v));
        }
        match &self.force_estimate {
            Some(f) => r.extend(v3(f)),
            None => r.extend([String::new(), String::new(), String::new()]),
        }
        r.extend(v3(&self.cable_force_demand));
        r.push(mode.to_string());
        r.push(flag(self.allocation_refused));
        for v in &self.vehicles {
            for x in [&v.position, &v.velocity, &v.cable_dir, &v.cable_dir_desired] {
                r.extend(v3(x));
            }
            r.extend(q4(&v.attitude));
            r.extend(q4(&v.setpoint_attitude));
            for x in [
                v.setpoint_thrust_n,
                v.thrust_n,
                v.tension_n,
                v.share_tension_n,
            ] {
                r.push(x.to_string());
            }
            r.extend([flag(v.clamped), flag(v.slack), flag(v.saturated)]);
        }
        r
    }
}

/// Runs `scenario` to its end and returns one row per control step.
pub fn run(
    scenario: &FormationScenario,
    options: RunOptions,
) -> Result<Vec<FormationRow>, CoreError> {
    let mut controller = scenario.controller_core()?;
    let dt_control = 1.0 / scenario.control_rate_hz;
    let substeps = scenario.physics_steps_per_control();
    let dt_physics = dt_control / substeps as f64;
    let steps = (scenario.duration_s * scenario.control_rate_hz).round() as usize;

    let params = scenario.plant_params();
    let start = scenario.reference.sample(0.0).position_ned_m;
    let shape = &scenario.formation;
    let mut plant = Formation::new(
        params.clone(),
        FormationState::cone(&params, start, shape.cone_angle_rad, shape.heading_rad),
    );
    let mut disturbances = options
        .disturbances
        .then_some(scenario.disturbance)
        .flatten()
        .map(|cfg| Disturbances::new(cfg, options.seed));

    let mut rows = Vec::with_capacity(steps + 1);
    for k in 0..=steps {
        let t = k as f64 * dt_control;
        let s = plant.state().clone();
        let measured: Vec<VehicleMeasurement> = s
            .vehicles
            .iter()
            .map(|v| VehicleMeasurement {
                position_ned_m: v.position_ned_m,
                velocity_ned_mps: v.velocity_ned_mps,
                attitude: v.attitude,
            })
            .collect();
        let reference = scenario.reference.sample(t);
        let out = controller.step(
            &FormationMeasurement {
                load_position_ned_m: s.load_position_ned_m,
                load_velocity_ned_mps: s.load_velocity_ned_mps,
                vehicles: &measured,
            },
            &reference,
            dt_control,
        )?;
        let tensions = plant.tensions_n();
        rows.push(FormationRow {
            t,
            load_position: s.load_position_ned_m,
            load_velocity: s.load_velocity_ned_mps,
            reference: reference.position_ned_m,
            desired: out.desired.position_ned_m,
            force_true: scenario.external_force.force_at(t),
            force_estimate: out.force_estimate_ned_n,
            cable_force_demand: out.cable_force_demand_ned_n,
            allocation_refused: out.allocation_error.is_some(),
            vehicles: out
                .vehicles()
                .iter()
                .zip(&s.vehicles)
                .enumerate()
                .map(|(i, (c, v))| VehicleRow {
                    position: v.position_ned_m,
                    velocity: v.velocity_ned_mps,
                    attitude: v.attitude,
                    cable_dir: c.cable_dir_ned,
                    cable_dir_desired: c.share.cable_dir_ned,
                    setpoint_attitude: c.setpoint.attitude,
                    setpoint_thrust_n: c.setpoint.thrust_n,
                    thrust_n: plant.thrust_n(i),
                    tension_n: tensions[i],
                    share_tension_n: c.share.tension_n,
                    clamped: c.share.clamped,
                    slack: c.slack,
                    saturated: c.setpoint.saturated,
                })
                .collect(),
        });
        if k == steps {
            break;
        }
        let targets: Vec<AttitudeTarget> = out
            .vehicles()
            .iter()
            .map(|c| AttitudeTarget {
                attitude: c.setpoint.attitude,
                thrust_n: c.setpoint.thrust_n,
                body_rate_ff_radps: None,
            })
            .collect();
        for i in 0..substeps {
            let tp = t + i as f64 * dt_physics;
            let (d1, d2) = disturbances
                .as_mut()
                .map_or((Vec3::zeros(), Vec3::zeros()), |d| d.at(tp));
            let external = ExternalInputs {
                load_force_ned_n: scenario.external_force.force_at(tp) + d1,
                cable_accel_disturbance_radps2: d2,
                wind_ned_mps: Vec3::zeros(),
            };
            plant.step(&targets, &external, dt_physics);
        }
    }
    Ok(rows)
}

/// The figures of a formation's flight (`summary.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FormationSummary {
    /// Scenario name.
    pub scenario: String,
    /// `transferred` or `baseline`.
    pub mode: String,
    /// The number of vehicles.
    pub vehicles: usize,
    /// Disturbance seed.
    pub seed: u64,
    /// Whether `d1`, `d2` acted.
    pub disturbances: bool,
    /// Window of the tracking figure, s.
    pub tracking_window_s: [f64; 2],
    /// RMS of `|p_L - p_des|` over the window, m.
    pub tracking_rms_m: f64,
    /// Largest `|p_L - p_des|` over the window, m.
    pub tracking_max_m: f64,
    /// One entry per push, as the single vehicle's summary has them.
    pub holds: Vec<HoldFigures>,
    /// The least distance between two vehicles over the flight, m.
    pub min_separation_m: f64,
    /// The least the formation's config allows, m.
    pub configured_min_separation_m: f64,
    /// Each cable's smallest and largest tension, N.
    pub tension_range_n: Vec<[f64; 2]>,
    /// Largest vehicle tilt, deg.
    pub max_tilt_deg: f64,
    /// Share of control steps with a share raised to the minimum tension.
    pub clamped_fraction: f64,
    /// Control steps whose demand the allocator refused.
    pub refused_steps: usize,
    /// Control steps with a cable the controller saw slack.
    pub slack_steps: usize,
    /// Share of control steps with a vehicle's setpoint at a limit.
    pub saturated_fraction: f64,
    /// Simulated seconds per wall-clock second (filled in by the command that timed the run).
    pub realtime_factor: Option<f64>,
}

impl FormationSummary {
    /// Computes the figures of `rows`, a flight of `scenario`.
    pub fn of(scenario: &FormationScenario, rows: &[FormationRow], options: RunOptions) -> Self {
        let [w0, w1] = scenario.metrics.tracking_window_s;
        let errors: Vec<f64> = rows
            .iter()
            .filter(|r| r.t >= w0 - 1e-9 && r.t <= w1 + 1e-9)
            .map(|r| (r.load_position - r.desired).norm())
            .collect();
        let stiffness = Vec3::from(scenario.controller.admittance.stiffness_npm);
        let samples = || {
            rows.iter().map(|r| HoldSample {
                t_s: r.t,
                reference: r.reference,
                desired: r.desired,
                force_true: r.force_true,
                force_estimate: r.force_estimate,
                load_position: r.load_position,
            })
        };
        let holds = scenario
            .external_force
            .pushes
            .iter()
            .filter_map(|push| HoldFigures::of_samples(samples(), push.release_s, &stiffness))
            .collect();
        let n = scenario.vehicles.len();
        let min_separation_m = rows
            .iter()
            .flat_map(|r| {
                (0..n).flat_map(move |i| {
                    ((i + 1)..n)
                        .map(move |j| (r.vehicles[i].position - r.vehicles[j].position).norm())
                })
            })
            .fold(f64::INFINITY, f64::min);
        let tension_range_n = (0..n)
            .map(|i| {
                rows.iter()
                    .map(|r| r.vehicles[i].tension_n)
                    .fold([f64::INFINITY, 0.0], |[lo, hi], t| [lo.min(t), hi.max(t)])
            })
            .collect();
        let max_tilt_deg = rows
            .iter()
            .flat_map(|r| &r.vehicles)
            .map(|v| {
                (v.attitude * Vec3::z())
                    .z
                    .clamp(-1.0, 1.0)
                    .acos()
                    .to_degrees()
            })
            .fold(0.0, f64::max);
        let steps = rows.len().max(1) as f64;
        let count = |f: &dyn Fn(&FormationRow) -> bool| rows.iter().filter(|r| f(r)).count();
        FormationSummary {
            scenario: scenario.name.clone(),
            mode: scenario.controller.mode.name().to_string(),
            vehicles: n,
            seed: options.seed,
            disturbances: options.disturbances,
            tracking_window_s: [w0, w1],
            tracking_rms_m: rms(&errors),
            tracking_max_m: errors.iter().copied().fold(0.0, f64::max),
            holds,
            min_separation_m,
            configured_min_separation_m: scenario.formation.min_separation_m,
            tension_range_n,
            max_tilt_deg,
            clamped_fraction: count(&|r| r.vehicles.iter().any(|v| v.clamped)) as f64 / steps,
            refused_steps: count(&|r| r.allocation_refused),
            slack_steps: count(&|r| r.vehicles.iter().any(|v| v.slack)),
            saturated_fraction: count(&|r| r.vehicles.iter().any(|v| v.saturated)) as f64 / steps,
            realtime_factor: None,
        }
    }
}
