//! The simulated vehicle in simulated time: plant, stock autopilot, the scenario's forces and
//! disturbances, a person's pushes, and noisy sensors. No IO.

use super::cable_angle::{CableAngleSample, CableAngleSensor};
use super::config::{ForceStart, LoadTrackerKind, SensorNoise, SitlConfig};
use crate::record::{Row, RowParts};
use crate::scenario::Scenario;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use slungload_sitl::plant::ExternalInputs;
use slungload_sitl::stock::{LandedState, Mode, StockAutopilot};
use slungload_sitl::{
    AttitudeTarget, Disturbances, ForceProfile, Plant, PlantState, Quat, Vec3, Wind,
};

/// What a sensor reports about one body, NED.
#[derive(Debug, Clone, Copy)]
pub struct BodyEstimate {
    /// Position, m.
    pub position_ned_m: Vec3,
    /// Velocity, m/s.
    pub velocity_ned_mps: Vec3,
}

/// A push on the load by a person, commanded over MAVLink.
#[derive(Debug, Clone, Copy)]
struct ManualPush {
    force_ned_n: Vec3,
    until_s: f64,
}

/// The vehicle, its load and its world.
pub struct SimVehicle {
    /// The physics.
    pub plant: Plant,
    /// The simulated stock autopilot.
    pub autopilot: StockAutopilot,
    disturbances: Option<Disturbances>,
    /// The scenario's wind (none: still air).
    wind: Option<Wind>,
    profile: ForceProfile,
    force_start: ForceStart,
    profile_origin_s: Option<f64>,
    manual_push: Option<ManualPush>,
    noise: SensorNoise,
    rng: ChaCha8Rng,
    /// The encoder at the hook, when it senses the load.
    cable_angle: Option<CableAngleSensor>,
    /// How far the vehicle's position estimate has drifted from the truth, NED, m.
    drift_ned_m: Vec3,
    /// The position estimate's error: the drift as the estimator has followed it, NED, m.
    position_error_ned_m: Vec3,
    /// How far the vehicle's velocity estimate has drifted from the truth, NED, m/s.
    velocity_drift_ned_mps: Vec3,
    /// Motion capture's frame: its origin in the EKF's (NED, m) and its rotation from it.
    mocap_frame: (Vec3, Quat),
    time_s: f64,
    dt_s: f64,
    last_target: AttitudeTarget,
}

impl SimVehicle {
    /// The vehicle on the ground at the origin, disarmed, its load beside it on a slack cable.
    pub fn new(config: &SitlConfig, scenario: &Scenario) -> Self {
        let mut params = scenario.plant;
        params.ground_down_m = Some(0.0);
        let load = Vec3::from(config.load_start_offset_ned_m);
        let state = PlantState {
            vehicle_position_ned_m: Vec3::zeros(),
            vehicle_velocity_ned_mps: Vec3::zeros(),
            vehicle_attitude: Quat::identity(),
            vehicle_rate_frd_radps: Vec3::zeros(),
            load_position_ned_m: Vec3::new(load.x, load.y, 0.0),
            load_velocity_ned_mps: Vec3::zeros(),
        };
        let mut plant = Plant::new(params, state);
        // Rotors stopped on the ground.
        plant.step_mechanics(0.0, Vec3::zeros(), &ExternalInputs::default(), 1e-6);
        let autopilot = StockAutopilot::new(
            config.flavor,
            config.stock,
            config.thrust_curve,
            params.vehicle_mass_kg,
            params.gravity_mps2,
            0.0,
        );
        Self {
            plant,
            autopilot,
            disturbances: scenario
                .disturbance
                .map(|d| Disturbances::new(d, config.seed)),
            wind: scenario.wind.map(|w| Wind::new(w, config.seed)),
            profile: scenario.external_force.clone(),
            force_start: config.external_force_start,
            profile_origin_s: match config.external_force_start {
                ForceStart::Boot => Some(0.0),
                ForceStart::External | ForceStart::Never => None,
            },
            manual_push: None,
            noise: config.noise,
            rng: ChaCha8Rng::seed_from_u64(config.seed ^ 0x5eed),
            cable_angle: (config.load_tracker.kind == LoadTrackerKind::CableAngle).then(|| {
                // Its driver is told the cable's length, measured right.
                CableAngleSensor::new(config.load_tracker.cable_angle, params.cable_length_m)
            }),
            drift_ned_m: Vec3::zeros(),
            velocity_drift_ned_mps: Vec3::zeros(),
            position_error_ned_m: Vec3::zeros(),
            mocap_frame: (
                Vec3::from(config.load_tracker.mocap_origin_ned_m),
                Quat::from_axis_angle(
                    &Vec3::z_axis(),
                    config.load_tracker.mocap_yaw_deg.to_radians(),
                ),
            ),
            time_s: 0.0,
            dt_s: 1.0 / scenario.physics_rate_hz,
            last_target: AttitudeTarget {
                attitude: Quat::identity(),
                thrust_n: 0.0,
                body_rate_ff_radps: None,
            },
        }
    }

    /// Simulated time since boot, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The physics step, s.
    pub fn dt_s(&self) -> f64 {
        self.dt_s
    }

    /// The attitude target the attitude loop flew in the last step.
    pub fn last_target(&self) -> &AttitudeTarget {
        &self.last_target
    }

    /// A person pushes the load with `force_ned_n` for `duration_s`.
    pub fn push_load(&mut self, force_ned_n: Vec3, duration_s: f64) {
        self.manual_push = Some(ManualPush {
            force_ned_n,
            until_s: self.time_s + duration_s.max(0.0),
        });
    }

    /// The external force on the load now: the scenario's profile plus any manual push, N (no `d1`).
    pub fn external_force_ned_n(&self) -> Vec3 {
        let scheduled = self
            .profile_origin_s
            .map_or(Vec3::zeros(), |t0| self.profile.force_at(self.time_s - t0));
        let manual = self
            .manual_push
            .filter(|p| self.time_s < p.until_s)
            .map_or(Vec3::zeros(), |p| p.force_ned_n);
        scheduled + manual
    }

    /// One physics step, the stock autopilot model flying the vehicle.
    pub fn step(&mut self) {
        let t = self.time_s;
        if self.force_start == ForceStart::External
            && self.autopilot.mode() == Mode::External
            && self.autopilot.armed()
            && self.autopilot.landed_state() == LandedState::InAir
        {
            self.start_force_profile();
        }
        let target = self.autopilot.update(t, self.dt_s, &self.plant);
        let external = self.external_inputs();
        self.plant.step(&target, &external, self.dt_s);
        self.last_target = target;
        self.time_s += self.dt_s;
        self.read_sensors();
    }

    /// One physics step of `dt_s` with the rotors driven from outside (a real autopilot's motor
    /// outputs): the collective thrust (N) and body torque (FRD, N m) they make now.
    pub fn step_driven(&mut self, thrust_n: f64, torque_frd_nm: Vec3, dt_s: f64) {
        let external = self.external_inputs();
        self.plant
            .step_mechanics(thrust_n, torque_frd_nm, &external, dt_s);
        self.last_target.thrust_n = thrust_n;
        self.time_s += dt_s;
        self.read_sensors();
    }

    /// The sensors that read at the physics rate, and the estimate's drift.
    fn read_sensors(&mut self) {
        let n = self.noise;
        self.drift_ned_m = self.markov_step(
            self.drift_ned_m,
            n.vehicle_position_drift_m,
            n.vehicle_position_drift_time_s,
        );
        // The estimator follows the drift through its lag, exactly over the step.
        let lag = n.vehicle_position_drift_lag_s;
        let follow = if lag > 0.0 {
            1.0 - (-self.dt_s / lag).exp()
        } else {
            1.0
        };
        self.position_error_ned_m += (self.drift_ned_m - self.position_error_ned_m) * follow;
        self.velocity_drift_ned_mps = self.markov_step(
            self.velocity_drift_ned_mps,
            n.vehicle_velocity_drift_mps,
            n.vehicle_velocity_drift_time_s,
        );
        let Some(mut sensor) = self.cable_angle.take() else {
            return;
        };
        let s = *self.plant.state();
        let offset =
            s.vehicle_attitude.inverse() * (s.load_position_ned_m - s.vehicle_position_ned_m);
        let sigma = sensor.config().angle_noise_rad;
        let noise = [self.gaussian_scalar(sigma), self.gaussian_scalar(sigma)];
        sensor.read(self.time_s, &offset, noise);
        self.cable_angle = Some(sensor);
    }

    /// What the encoder at the hook publishes now (none without one, or before it has read a
    /// window).
    pub fn cable_angle_sample(&self) -> Option<CableAngleSample> {
        self.cable_angle.as_ref()?.sample(self.time_s)
    }

    /// Starts the scenario's scheduled pushes now (their t = 0), unless they have started already.
    pub fn start_force_profile(&mut self) {
        if self.profile_origin_s.is_none() && self.force_start != ForceStart::Never {
            self.profile_origin_s = Some(self.time_s);
        }
    }

    /// When the scheduled pushes started, s of sim time.
    pub fn force_profile_origin_s(&self) -> Option<f64> {
        self.profile_origin_s
    }

    /// The forces on the load this step: profile, manual push and `d1`, and `d2` (none on the
    /// ground); and the wind at the vehicle's altitude, which the plant turns into drag. On the
    /// ground the plant is given still air: its ground has no static friction, and a resting vehicle
    /// would creep downwind. The wind itself goes on (and [`SimVehicle::wind_ned_mps`] reports it).
    fn external_inputs(&mut self) -> ExternalInputs {
        let on_ground = self.plant.vehicle_on_ground();
        let (d1, d2) = match (&mut self.disturbances, on_ground) {
            (Some(d), false) => d.at(self.time_s),
            _ => (Vec3::zeros(), Vec3::zeros()),
        };
        let s = self.plant.state();
        // The ground is at z = 0 (`new`); the Dryden model floors the altitude at 10 ft.
        let altitude_m =
            self.plant.params().ground_down_m.unwrap_or(0.0) - s.vehicle_position_ned_m.z;
        let wind = self.wind.as_mut().map_or(Vec3::zeros(), |w| {
            w.at(self.time_s, altitude_m, &s.vehicle_velocity_ned_mps)
        });
        ExternalInputs {
            load_force_ned_n: self.external_force_ned_n() + d1,
            cable_accel_disturbance_radps2: d2,
            wind_ned_mps: if on_ground { Vec3::zeros() } else { wind },
        }
    }

    /// The air's velocity at the vehicle now (as of the last step), NED, m/s: zero in still air.
    pub fn wind_ned_mps(&self) -> Vec3 {
        self.wind
            .as_ref()
            .map_or(Vec3::zeros(), Wind::velocity_ned_mps)
    }

    /// The ground truth now, as a row of `state.csv` (controller-only columns empty), with `mode`.
    pub fn truth_row(&self, mode: &str) -> Row {
        let s = *self.plant.state();
        let target = self.last_target;
        let offset = s.load_position_ned_m - s.vehicle_position_ned_m;
        let distance = offset.norm().max(1e-9);
        let q = offset / distance;
        let q_dot = {
            let dv = s.load_velocity_ned_mps - s.vehicle_velocity_ned_mps;
            (dv - q * q.dot(&dv)) / distance
        };
        let cable_rate = q.cross(&q_dot);
        let mut row = Row::from(RowParts {
            t: self.time_s,
            load_position: &s.load_position_ned_m,
            load_velocity: &s.load_velocity_ned_mps,
            vehicle_position: &s.vehicle_position_ned_m,
            vehicle_velocity: &s.vehicle_velocity_ned_mps,
            cable_dir: &q,
            cable_rate: &cable_rate,
            attitude: &s.vehicle_attitude,
            reference: None,
            desired: None,
            force_true: Some(&self.external_force_ned_n()),
            force_estimate: None,
            thrust_n: self.plant.thrust_n(),
            setpoint_attitude: &target.attitude,
            setpoint_thrust_n: target.thrust_n,
            tension_n: self.plant.tension_n(),
            mode,
            cable_dir_desired: None,
            saturated: false,
        });
        row.set_wind(Some(&self.wind_ned_mps()));
        row
    }

    /// A first-order Gauss-Markov process per axis one physics step on, exact over the step: its
    /// stationary deviation is `sigma` (0: none), its correlation time `tau_s`.
    fn markov_step(&mut self, x: Vec3, sigma: f64, tau_s: f64) -> Vec3 {
        if sigma <= 0.0 {
            return x;
        }
        let decay = (-self.dt_s / tau_s).exp();
        let kick = sigma * (1.0 - decay * decay).sqrt();
        x * decay + self.gaussian(kick)
    }

    fn gaussian_scalar(&mut self, sigma: f64) -> f64 {
        if sigma <= 0.0 {
            return 0.0;
        }
        Normal::new(0.0, sigma)
            .expect("positive sigma")
            .sample(&mut self.rng)
    }

    fn gaussian(&mut self, sigma: f64) -> Vec3 {
        if sigma <= 0.0 {
            return Vec3::zeros();
        }
        let n = Normal::new(0.0, sigma).expect("positive sigma");
        Vec3::new(
            n.sample(&mut self.rng),
            n.sample(&mut self.rng),
            n.sample(&mut self.rng),
        )
    }

    /// The vehicle's state as its estimator reports it: truth plus configured noise.
    pub fn measured_vehicle(&mut self) -> (BodyEstimate, Quat, Vec3) {
        let s = *self.plant.state();
        let n = self.noise;
        let estimate = BodyEstimate {
            position_ned_m: s.vehicle_position_ned_m
                + self.position_error_ned_m
                + self.gaussian(n.vehicle_position_m),
            velocity_ned_mps: s.vehicle_velocity_ned_mps
                + self.velocity_drift_ned_mps
                + self.gaussian(n.vehicle_velocity_mps),
        };
        let tilt = self.gaussian(n.attitude_rad);
        (
            estimate,
            s.vehicle_attitude * Quat::from_scaled_axis(tilt),
            s.vehicle_rate_frd_radps,
        )
    }

    /// The load as a sensor on the vehicle measures it, with the tracker's noise: its offset from the
    /// vehicle's body origin, body FRD, m, and its velocity relative to the vehicle as the body sees
    /// it, body FRD, m/s: `R^T (v_L - v_V) - w x r`.
    pub fn measured_load_relative(&mut self) -> (Vec3, Vec3) {
        let s = *self.plant.state();
        let n = self.noise;
        let to_body = s.vehicle_attitude.inverse();
        let offset = to_body * (s.load_position_ned_m - s.vehicle_position_ned_m);
        let relative = to_body * (s.load_velocity_ned_mps - s.vehicle_velocity_ned_mps)
            - s.vehicle_rate_frd_radps.cross(&offset);
        (
            offset + self.gaussian(n.load_position_m),
            relative + self.gaussian(n.load_velocity_mps),
        )
    }

    /// The load as motion capture measures it, in its own frame.
    pub fn measured_load(&mut self) -> BodyEstimate {
        let s = *self.plant.state();
        let n = self.noise;
        let (origin, rotation) = self.mocap_frame;
        let to_mocap = rotation.inverse();
        BodyEstimate {
            position_ned_m: to_mocap * (s.load_position_ned_m - origin)
                + self.gaussian(n.load_position_m),
            velocity_ned_mps: to_mocap * s.load_velocity_ned_mps
                + self.gaussian(n.load_velocity_mps),
        }
    }
}
