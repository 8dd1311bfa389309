//! The whole control step, in the one direction data flows:
//! state in -> force estimator -> admittance filter -> transferred controller -> limits -> setpoint out.
//!
//! Its length past 600 lines is its unit tests' (about 170 lines): the whole step checked end to end.

use crate::admittance::{Admittance, AdmittanceFilter};
use crate::error::{check_finite, CoreError};
use crate::estimator::{EstimatorInput, ForceEstimator, MomentumKind};
use crate::flat::FlatReference;
use crate::flight_controller::{AnyFlightController, FlightControllerKind, Gains};
use crate::load_identification::{
    IdentificationInput, IdentificationPhase, LoadIdentification, LoadIdentificationConfig,
    LoadIdentificationStatus,
};
use crate::model::{LoadState, SystemParams};
use crate::setpoint::{limit, AttitudeSetpoint, Limits};
use crate::steady_force::{SteadyForce, SteadyForceConfig};
use crate::thrust::ThrustBelief;
use crate::transfer::{ForceCompensation, Transfer};
use crate::{Quat, Vec3, E3};
use serde::{Deserialize, Serialize};

/// Which controller runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Mode {
    /// The paper's method: estimator, admittance filter and the transferred controller.
    Transferred,
    /// The comparison case: the same transferred controller with no estimator and no admittance filter
    /// (`p_des = p_ref`), and integral action on the load position error so that it holds against a push.
    Baseline,
}

impl Mode {
    /// The name used in configs, CSV and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Transferred => "transferred",
            Mode::Baseline => "baseline",
        }
    }
}

/// The force estimator's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EstimatorConfig {
    /// Which momentum to balance.
    pub momentum: MomentumKind,
    /// `k_I` per NED axis, 1/s.
    pub gain_per_s: [f64; 3],
}

/// The baseline's integrator on the load position error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaselineIntegral {
    /// Integral gain, 1/s^3 (acceleration per metre-second of error).
    pub gain_per_s3: f64,
    /// Anti-windup: largest force the integrator may command, N.
    pub max_force_n: f64,
}

impl BaselineIntegral {
    /// One step of the baseline's integrator: the integrator is the disturbance estimate of a PID
    /// loop. It acts as a known force `m_L k_i int(p_L - p_des) dt` that the flight controller
    /// cancels, so a load pushed to +x gets an extra `-k_i int(...)` of commanded acceleration.
    /// `integral` (m s) is advanced by `position_error_m` (`p_L - p_des`, m) over `dt_s` and
    /// clamped (anti-windup); returns the force, N, NED.
    pub fn integrate(
        &self,
        integral: &mut Vec3,
        load_mass_kg: f64,
        position_error_m: &Vec3,
        dt_s: f64,
    ) -> Vec3 {
        *integral += position_error_m * dt_s;
        let force = *integral * (load_mass_kg * self.gain_per_s3);
        let max = self.max_force_n;
        if force.norm() > max {
            // Anti-windup: keep the integral where it produces exactly the largest force.
            let scaled = force * (max / force.norm());
            *integral = scaled / (load_mass_kg * self.gain_per_s3);
            scaled
        } else {
            force
        }
    }
}

/// Everything the control core needs, as it appears in a config file.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Masses and cable length the controller believes in. Not part of a config file's
    /// `[controller]` table: the files give them in `[vehicle]` and `[load]`, where the airframe is
    /// described once, and their loaders fill this in. Read alone, it is [`SystemParams::UNSET`],
    /// which [`ControllerConfig::validate`] refuses.
    #[serde(skip, default = "SystemParams::unset")]
    pub system: SystemParams,
    /// Transferred (compliant) or baseline.
    pub mode: Mode,
    /// The flight controller to transfer.
    pub flight_controller: FlightControllerKind,
    /// Its gains `K_2`, for the load.
    pub gains: Gains,
    /// How the force estimate enters eq. 16.
    pub compensation: ForceCompensation,
    /// The force estimator.
    pub estimator: EstimatorConfig,
    /// The admittance filter of eq. 13.
    pub admittance: Admittance,
    /// The baseline's integrator.
    pub baseline_integral: BaselineIntegral,
    /// Output limits.
    pub limits: Limits,
    /// Time constant of the rotors' thrust response, s, used to tell the estimator what thrust acts
    /// now from what was commanded (0: the command acts at once).
    pub rotor_time_constant_s: f64,
    /// Online identification of the load mass, the thrust scale and the cable length (on by
    /// default; `core/src/load_identification.rs`).
    #[serde(default)]
    pub load_identification: LoadIdentificationConfig,
    /// A steady horizontal force learnt as wind, which the admittance filter does not yield to
    /// (off by default; `core/src/steady_force.rs`).
    #[serde(default)]
    pub steady_force: SteadyForceConfig,
}

impl ControllerConfig {
    /// Checks every parameter's range.
    pub fn validate(&self) -> Result<(), CoreError> {
        self.system.validate()?;
        self.limits.validate()?;
        self.load_identification.validate()?;
        self.steady_force
            .validate()
            .map_err(|name| CoreError::InvalidParameter {
                name,
                reason: "must be positive and finite",
            })?;
        let positive = |name, values: &[f64]| {
            if values.iter().all(|x| x.is_finite() && *x > 0.0) {
                Ok(())
            } else {
                Err(CoreError::InvalidParameter {
                    name,
                    reason: "must be positive and finite",
                })
            }
        };
        let g = &self.gains;
        positive("gains.position", &g.position)?;
        positive("gains.velocity", &g.velocity)?;
        positive("gains.axis_angle / axis_rate", &[g.axis_angle, g.axis_rate])?;
        positive("estimator.gain_per_s", &self.estimator.gain_per_s)?;
        positive("admittance.mass_kg", &self.admittance.mass_kg)?;
        positive("admittance.damping_nspm", &self.admittance.damping_nspm)?;
        positive("admittance.stiffness_npm", &self.admittance.stiffness_npm)?;
        if !(self.baseline_integral.gain_per_s3 >= 0.0 && self.baseline_integral.max_force_n >= 0.0)
        {
            return Err(CoreError::InvalidParameter {
                name: "baseline_integral",
                reason: "must be non-negative",
            });
        }
        if !(self.rotor_time_constant_s >= 0.0 && self.rotor_time_constant_s.is_finite()) {
            return Err(CoreError::InvalidParameter {
                name: "rotor_time_constant_s",
                reason: "must be non-negative",
            });
        }
        Ok(())
    }
}

/// One measurement of both bodies, NED. On the wire this comes from the autopilot (vehicle) and the
/// load tracker (load); in simulation from the plant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    /// Vehicle position, m.
    pub vehicle_position_ned_m: Vec3,
    /// Vehicle velocity, m/s.
    pub vehicle_velocity_ned_mps: Vec3,
    /// Measured vehicle attitude, body FRD to NED.
    pub vehicle_attitude: Quat,
    /// Load position, m.
    pub load_position_ned_m: Vec3,
    /// Load velocity, m/s.
    pub load_velocity_ned_mps: Vec3,
}

/// The interval a new load sample closes, from the sample the estimator last took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadInterval {
    /// Its length, s.
    pub dt_s: f64,
    /// `int T r3 dt` over it in commanded newtons (s, NED), when the caller integrated the thrust
    /// it commanded along the attitudes the vehicle reported inside the interval; `None`: the
    /// estimator takes the trapezoid of the interval's two ends.
    pub commanded_thrust_impulse_ned_ns: Option<Vec3>,
}

impl LoadInterval {
    /// An interval of `dt_s` seconds, its thrust known at its ends only.
    pub fn of(dt_s: f64) -> Self {
        Self {
            dt_s,
            commanded_thrust_impulse_ned_ns: None,
        }
    }
}

/// What one step produced, for the autopilot and for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// The setpoint for the autopilot.
    pub setpoint: AttitudeSetpoint,
    /// The compliant desired trajectory `p_des` (the admittance filter's output), with derivatives.
    pub desired: FlatReference,
    /// The estimated interaction force on the load, N, NED: what the admittance filter responds to,
    /// without the weight the load identification is still learning (`None` when no estimator runs).
    pub force_estimate_ned_n: Option<Vec3>,
    /// The load state the step used.
    pub load: LoadState,
    /// The commanded cable direction `q_d`.
    pub cable_dir_desired_ned: Vec3,
    /// The thrust the controller believes acts now, N (the estimator's input).
    pub thrust_believed_n: f64,
    /// What the load identification knows now (`None` in the baseline, which runs no estimator).
    pub load_identification: Option<LoadIdentificationStatus>,
    /// The steady force learnt as wind, NED, N: the part of the estimate the admittance filter does
    /// not yield to (zero with `steady_force` off).
    pub steady_force_ned_n: Vec3,
}

/// The control core: owns the estimator, the admittance filter and the transferred controller.
#[derive(Debug, Clone)]
pub struct CompliantController {
    config: ControllerConfig,
    transfer: Transfer<AnyFlightController>,
    estimator: ForceEstimator,
    admittance: AdmittanceFilter,
    /// The load mass, thrust scale and cable length in use, identified online; `config.system` is
    /// where it starts.
    identification: LoadIdentification,
    /// Baseline: the integral of the load position error, m s.
    position_error_integral: Vec3,
    /// What the rotors make of the commands so far, in commanded newtons.
    thrust_belief: ThrustBelief,
    /// While set, the admittance filter holds its offset (the force estimate is not trusted).
    admittance_frozen: bool,
    /// The wind learnt from the estimate.
    steady_force: SteadyForce,
}

impl CompliantController {
    /// Builds the core from a validated config.
    pub fn new(config: ControllerConfig) -> Result<Self, CoreError> {
        config.validate()?;
        Ok(Self {
            transfer: Transfer::new(
                config.flight_controller.build(config.gains),
                config.system,
                config.compensation,
            ),
            estimator: ForceEstimator::new(
                config.estimator.momentum,
                Vec3::from(config.estimator.gain_per_s),
                config.system,
            ),
            admittance: AdmittanceFilter::new(config.admittance),
            identification: LoadIdentification::new(config.load_identification, config.system),
            position_error_integral: Vec3::zeros(),
            thrust_belief: ThrustBelief::default(),
            admittance_frozen: false,
            steady_force: SteadyForce::new(config.steady_force),
            config,
        })
    }

    /// The config it runs.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// Changes the gains, admittance, estimator gain and limits in flight. The new config is validated
    /// first and refused whole if any value is out of range; the estimate, the compliant offset and the
    /// integrator are kept, so the change is bumpless. The masses, the mode and the choice of flight
    /// controller and estimator cannot change in flight.
    pub fn retune(&mut self, config: ControllerConfig) -> Result<(), CoreError> {
        config.validate()?;
        let c = &self.config;
        if config.system != c.system
            || config.mode != c.mode
            || config.flight_controller != c.flight_controller
            || config.estimator.momentum != c.estimator.momentum
            || config.compensation != c.compensation
            || config.load_identification != c.load_identification
        {
            return Err(CoreError::InvalidParameter {
                name: "config",
                reason: "masses, mode and structure cannot change in flight",
            });
        }
        // The flight controllers keep no state of their own: swapping one is bumpless, and the
        // transfer keeps the masses identified so far.
        self.transfer.flight_controller = config.flight_controller.build(config.gains);
        self.estimator
            .set_gain(Vec3::from(config.estimator.gain_per_s));
        self.admittance.set_params(config.admittance);
        self.steady_force.set_config(config.steady_force);
        self.config = config;
        Ok(())
    }

    /// Flies with `gains` in place of the tuned ones (a gain schedule), until the next call or
    /// [`retune`](Self::retune); the config keeps the tuned gains. Refused if any gain is not positive.
    pub fn schedule_gains(&mut self, gains: Gains) -> Result<(), CoreError> {
        let mut candidate = self.config;
        candidate.gains = gains;
        candidate.validate()?;
        // As in `retune`: only the flight controller changes.
        self.transfer.flight_controller = self.config.flight_controller.build(gains);
        Ok(())
    }

    /// Freezes (or releases) the admittance filter: a frozen filter holds the desired position's
    /// offset still, whatever the force estimate says.
    pub fn set_admittance_frozen(&mut self, frozen: bool) {
        self.admittance_frozen = frozen;
    }

    /// Forgets all internal state (estimate, compliant offset, integrator, thrust history), so that a
    /// re-engagement starts bumpless from the state at that moment. What the load identification
    /// learnt is kept (the same load, the same airframe), and its settling phase starts again.
    pub fn reset(&mut self) {
        self.identification.restart();
        self.estimator.reset();
        self.admittance.reset();
        self.steady_force.reset();
        self.position_error_integral = Vec3::zeros();
        self.thrust_belief = ThrustBelief::default();
    }

    /// One control step of `dt_s` seconds: `reference` is the load's reference `p_ref` at this instant.
    ///
    /// Any non-finite input, a degenerate cable or a non-finite result is an error, and leaves the
    /// internal state as it was: nothing of a bad sample reaches the estimator or the autopilot.
    pub fn step(
        &mut self,
        measurement: &Measurement,
        reference: &FlatReference,
        dt_s: f64,
    ) -> Result<StepOutput, CoreError> {
        self.step_at_rate(measurement, reference, dt_s, Some(LoadInterval::of(dt_s)))
    }

    /// A step at a control rate of its own, faster or slower than the load's samples: the estimator
    /// integrates only over real samples, `fresh_load` being the interval since the sample it last
    /// took (`None`: no new sample since; the estimate is held). Its momentum balance would be wrong
    /// over a step whose load state was extrapolated. The rest (thrust belief, admittance filter,
    /// transfer) advances by `dt_s`.
    pub fn step_at_rate(
        &mut self,
        measurement: &Measurement,
        reference: &FlatReference,
        dt_s: f64,
        fresh_load: Option<LoadInterval>,
    ) -> Result<StepOutput, CoreError> {
        self.checked_step(measurement, None, reference, dt_s, fresh_load)
    }

    /// One control step in a loop with delay ([`crate::prediction`]): the controller acts on
    /// `predicted`, the state when this step's setpoint will act (and `reference` is for that
    /// instant), while the force estimator balances `sampled`, the state as it was measured, with
    /// `sampled_thrust_n`, the thrust (commanded newtons) that acted then. A prediction's error would
    /// otherwise enter the estimate at once, and through it the thrust; the estimate lags by the
    /// state's age instead. `fresh_load` is as in [`Self::step_at_rate`].
    pub fn step_ahead(
        &mut self,
        sampled: &Measurement,
        sampled_thrust_n: f64,
        predicted: &Measurement,
        reference: &FlatReference,
        dt_s: f64,
        fresh_load: Option<LoadInterval>,
    ) -> Result<StepOutput, CoreError> {
        check_finite("thrust at the sample", &[sampled_thrust_n])?;
        check_finite(
            "vehicle attitude",
            sampled.vehicle_attitude.coords.as_slice(),
        )?;
        let load = Self::load_state(sampled)?;
        self.checked_step(
            predicted,
            Some((sampled, &load, sampled_thrust_n)),
            reference,
            dt_s,
            fresh_load,
        )
    }

    fn load_state(m: &Measurement) -> Result<LoadState, CoreError> {
        LoadState::from_bodies(
            &m.vehicle_position_ned_m,
            &m.vehicle_velocity_ned_mps,
            &m.load_position_ned_m,
            &m.load_velocity_ned_mps,
        )
    }

    fn checked_step(
        &mut self,
        measurement: &Measurement,
        sampled: Option<(&Measurement, &LoadState, f64)>,
        reference: &FlatReference,
        dt_s: f64,
        fresh_load: Option<LoadInterval>,
    ) -> Result<StepOutput, CoreError> {
        for dt in core::iter::once(dt_s).chain(fresh_load.map(|f| f.dt_s)) {
            if !(dt.is_finite() && dt > 0.0) {
                return Err(CoreError::BadTimeStep(dt));
            }
        }
        if let Some(impulse) = fresh_load.and_then(|f| f.commanded_thrust_impulse_ned_ns) {
            check_finite("thrust impulse", impulse.as_slice())?;
        }
        check_finite(
            "vehicle attitude",
            measurement.vehicle_attitude.coords.as_slice(),
        )?;
        if !reference.is_finite() {
            return Err(CoreError::NonFinite("reference"));
        }
        let load = Self::load_state(measurement)?;
        // All or nothing: a step that fails leaves the controller as it was. It steps in place,
        // with the state before it kept to put back, rather than on a copy committed after: one
        // copy of the controller a step instead of two (they were a ninth of a step's instructions).
        let before = self.clone();
        let stepped = self.step_inner(measurement, &load, sampled, reference, dt_s, fresh_load);
        if stepped.is_err() {
            *self = before;
        }
        stepped
    }

    fn step_inner(
        &mut self,
        m: &Measurement,
        load: &LoadState,
        sampled: Option<(&Measurement, &LoadState, f64)>,
        reference: &FlatReference,
        dt_s: f64,
        fresh_load: Option<LoadInterval>,
    ) -> Result<StepOutput, CoreError> {
        // The two settings the step reads, not a copy of the whole config (448 bytes) a step.
        let (mode, limits) = (self.config.mode, self.config.limits);
        let commanded_n = self.advance_thrust_belief(dt_s);
        // What the rotors make of a command: its identified scale (1 until identified).
        let scale = self.identification.thrust_scale();
        let thrust_believed_n = commanded_n * scale;
        // The estimator (and the identification) balance one instant: the state and the thrust
        // vector acting then.
        let (estimated, estimated_load, estimated_thrust_n) = match sampled {
            Some((state, load, commanded_then_n)) => (state, load, commanded_then_n * scale),
            None => (m, load, thrust_believed_n),
        };
        let body_z = estimated.vehicle_attitude * E3;
        let thrust_command_vector = body_z * (estimated_thrust_n / scale);

        // The estimate of every force the model misses, made with the identified mass...
        let force_estimate = match (mode, fresh_load) {
            (Mode::Transferred, Some(interval)) => Some(
                self.estimator.update(
                    &EstimatorInput {
                        load: estimated_load,
                        vehicle_velocity_ned_mps: &estimated.vehicle_velocity_ned_mps,
                        thrust_vector_ned_n: &(body_z * estimated_thrust_n),
                        thrust_impulse_ned_ns: interval
                            .commanded_thrust_impulse_ned_ns
                            .map(|commanded| commanded * scale)
                            .as_ref(),
                    },
                    interval.dt_s,
                ),
            ),
            (Mode::Transferred, None) => Some(self.estimator.estimate()),
            (Mode::Baseline, _) => None,
        };
        // ...of which the admittance filter sees only the interaction, not weight still being learnt.
        let interaction = force_estimate.map(|f| self.identification.interaction_force(&f));
        // ...and of that, not the steady force learnt as wind.
        let frozen = self.admittance_frozen;
        let settling = self.identification.phase() == IdentificationPhase::Settling;
        let yielded_to = interaction.map(|f| self.steady_force.step(&f, dt_s, frozen, settling));
        let desired = match yielded_to {
            Some(_) if frozen => reference.shifted(&self.admittance.freeze()),
            Some(f) => reference.shifted(&self.admittance.step(&f, dt_s)),
            None => *reference,
        };
        let load_identification = match force_estimate {
            // Like the estimator, the identification learns from real samples only.
            Some(f) if fresh_load.is_some() => {
                // Less the wind learnt: a steady wind is no interaction, and the identification
                // adapts only while nothing interacts (with the raw estimate, a 5 m/s wind kept it
                // from ever adapting after settling, and a vertical residual of 0.6 N stayed).
                let without_wind = f - self.steady_force.bias_ned_n();
                self.identify_load(
                    &IdentificationInput {
                        force_estimate_ned_n: &without_wind,
                        admittance_offset_m: &(desired.position_ned_m - reference.position_ned_m),
                        admittance_frozen: self.admittance_frozen,
                        cable_ned_m: &(estimated.load_position_ned_m
                            - estimated.vehicle_position_ned_m),
                        vehicle_velocity_ned_mps: &estimated.vehicle_velocity_ned_mps,
                        thrust_command_vector_ned_n: &thrust_command_vector,
                        vehicle_known_force_ned_n: &self.steady_force.on_vehicle_ned_n(),
                    },
                    fresh_load.map_or(dt_s, |interval| interval.dt_s),
                );
                Some(self.identification.status())
            }
            Some(_) => Some(self.identification.status()),
            None => None,
        };
        let integral_force = match mode {
            Mode::Baseline => self.config.baseline_integral.integrate(
                &mut self.position_error_integral,
                self.config.system.load_mass_kg,
                &(load.position_ned_m - desired.position_ned_m),
                dt_s,
            ),
            Mode::Transferred => Vec3::zeros(),
        };
        // The wind's share on the vehicle is the vehicle's thrust's to meet, not the cable's.
        let on_vehicle = self.steady_force.on_vehicle_ned_n();
        let on_load = force_estimate.map(|f| f - on_vehicle);
        let out = self
            .transfer
            .step(load, &desired, on_load.as_ref(), &integral_force);
        let thrust_vector_ned_n = out.thrust_vector_ned_n + on_vehicle;
        // Commanded newtons are what the rotors make divided by their identified scale.
        let setpoint = limit(
            &(thrust_vector_ned_n / self.identification.thrust_scale()),
            desired.yaw_rad,
            &limits,
        )?;
        self.thrust_belief.commanded(setpoint.thrust_n);
        Ok(StepOutput {
            setpoint,
            desired,
            force_estimate_ned_n: interaction,
            load: *load,
            cable_dir_desired_ned: out.cable_dir_desired_ned,
            thrust_believed_n,
            load_identification,
            steady_force_ned_n: self.steady_force.bias_ned_n(),
        })
    }

    /// Advances the load identification and hands the mass it settles on to the estimator and the
    /// transfer. The transfer still cancels the whole estimate as a known force, so the load holds
    /// its height while the weight is learnt.
    fn identify_load(&mut self, input: &IdentificationInput<'_>, dt_s: f64) {
        self.identification.update(input, dt_s);
        let params = self.identification.params();
        self.estimator.set_params(params);
        self.transfer.set_params(params);
    }

    /// The thrust acting now, in commanded newtons. Before the first command the vehicle is taken
    /// to hover with its load (engagement happens in hover).
    fn advance_thrust_belief(&mut self, dt_s: f64) -> f64 {
        let p = self.identification.params();
        let hover = p.total_mass_kg() * p.gravity_mps2 / self.identification.thrust_scale();
        self.thrust_belief
            .advance(hover, self.config.rotor_time_constant_s, dt_s)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::admittance::Admittance;
    use crate::flight_controller::{FlightControllerKind, Gains};
    use crate::model::STANDARD_GRAVITY;

    fn config() -> ControllerConfig {
        ControllerConfig {
            system: SystemParams {
                vehicle_mass_kg: 2.0,
                load_mass_kg: 1.0,
                cable_length_m: 1.2,
                gravity_mps2: STANDARD_GRAVITY,
            },
            mode: Mode::Transferred,
            flight_controller: FlightControllerKind::SeedPd,
            gains: Gains {
                position: [4.0; 3],
                velocity: [3.6; 3],
                axis_angle: 36.0,
                axis_rate: 12.0,
            },
            compensation: ForceCompensation::Full,
            estimator: EstimatorConfig {
                momentum: MomentumKind::Total,
                gain_per_s: [10.0; 3],
            },
            admittance: Admittance {
                mass_kg: [1.0; 3],
                damping_nspm: [4.0; 3],
                stiffness_npm: [4.0; 3],
            },
            baseline_integral: BaselineIntegral {
                gain_per_s3: 3.0,
                max_force_n: 5.0,
            },
            limits: Limits {
                max_tilt_rad: 0.61,
                min_thrust_n: 5.0,
                max_thrust_n: 60.0,
            },
            rotor_time_constant_s: 0.02,
            load_identification: LoadIdentificationConfig::default(),
            steady_force: SteadyForceConfig::default(),
        }
    }

    fn hanging(vz: f64) -> Measurement {
        Measurement {
            vehicle_position_ned_m: Vec3::new(0.0, 0.0, -4.2),
            vehicle_velocity_ned_mps: Vec3::new(0.0, 0.0, vz),
            vehicle_attitude: Quat::identity(),
            load_position_ned_m: Vec3::new(0.0, 0.0, -3.0),
            load_velocity_ned_mps: Vec3::new(0.0, 0.0, vz),
        }
    }

    #[test]
    fn retune_keeps_the_estimate_and_refuses_bad_or_structural_changes() {
        // Without load identification, which would take this vertical push for weight at first.
        let mut untuned = config();
        untuned.load_identification.enabled = false;
        let mut c = CompliantController::new(untuned).unwrap();
        let reference = FlatReference::hold(Vec3::new(0.0, 0.0, -3.0), 0.0);
        // Both bodies gain downward speed faster than gravity explains: a downward push.
        for k in 0..50 {
            c.step(&hanging(0.01 * k as f64), &reference, 0.01).unwrap();
        }
        let before = c
            .step(&hanging(0.5), &reference, 0.01)
            .unwrap()
            .force_estimate_ned_n
            .unwrap();
        let mut tuned = untuned;
        tuned.admittance.stiffness_npm = [8.0; 3];
        c.retune(tuned).unwrap();
        let after = c
            .step(&hanging(0.51), &reference, 0.01)
            .unwrap()
            .force_estimate_ned_n
            .unwrap();
        assert!(
            before.norm() > 0.1 && (after - before).norm() < 0.2 * before.norm(),
            "bumpless: {before} -> {after}"
        );
        assert_eq!(c.config().admittance.stiffness_npm, [8.0; 3]);

        let mut bad = tuned;
        bad.gains.axis_rate = -1.0;
        assert!(c.retune(bad).is_err());
        let mut structural = tuned;
        structural.system.load_mass_kg = 2.0;
        assert!(c.retune(structural).is_err());
        assert_eq!(
            c.config().gains.axis_rate,
            12.0,
            "a refused change leaves the old config"
        );
    }

    /// A controller that has flown one good step on `reference`: two of them are twins, for a
    /// test that sends one something bad and compares the next good step.
    fn twin_after_a_step(reference: &FlatReference) -> CompliantController {
        let mut c = CompliantController::new(config()).unwrap();
        c.step(&hanging(0.1), reference, 0.01).unwrap();
        c
    }

    #[test]
    fn a_bad_sample_leaves_the_state_untouched() {
        let reference = FlatReference::hold(Vec3::new(0.0, 0.0, -3.0), 0.0);
        let (mut clean, mut hit) = (twin_after_a_step(&reference), twin_after_a_step(&reference));
        let mut bad = hanging(0.1);
        bad.load_velocity_ned_mps.x = f64::NAN;
        assert_eq!(
            hit.step(&bad, &reference, 0.01),
            Err(CoreError::NonFinite("load velocity"))
        );
        assert!(matches!(
            hit.step(&hanging(0.1), &reference, f64::NAN),
            Err(CoreError::BadTimeStep(_))
        ));
        // The next good step is exactly what it would have been without the bad ones.
        let a = clean.step(&hanging(0.2), &reference, 0.01).unwrap();
        let b = hit.step(&hanging(0.2), &reference, 0.01).unwrap();
        assert_eq!(a, b);
    }

    /// A step that fails only at its end (its setpoint not finite, after the estimator, the
    /// admittance and the identification have all stepped) is undone as wholly as one refused at the
    /// door: the next good step is exactly what it would have been without it.
    #[test]
    fn a_step_that_fails_at_its_end_is_undone() {
        let reference = FlatReference::hold(Vec3::new(0.0, 0.0, -3.0), 0.0);
        let (mut clean, mut hit) = (twin_after_a_step(&reference), twin_after_a_step(&reference));
        let mut overflowing = reference;
        overflowing.acceleration_ned_mps2 = Vec3::new(1e308, 0.0, 0.0);
        assert_eq!(
            hit.step(&hanging(0.1), &overflowing, 0.01),
            Err(CoreError::NonFiniteOutput)
        );
        let a = clean.step(&hanging(0.2), &reference, 0.01).unwrap();
        let b = hit.step(&hanging(0.2), &reference, 0.01).unwrap();
        assert_eq!(a, b);
    }

    /// At a control rate above the load's, the estimator takes each sample once: held steps keep its
    /// estimate, and the sample after them is integrated over its whole interval, so the estimate
    /// matches the one of a controller stepping on the samples alone.
    #[test]
    fn held_steps_do_not_integrate_the_estimator() {
        let reference = FlatReference::hold(Vec3::new(0.0, 0.0, -3.0), 0.0);
        // A tilted thrust on still bodies: the momentum balance sees a horizontal force.
        let m = Measurement {
            vehicle_attitude: Quat::from_euler_angles(0.1, 0.0, 0.0),
            ..hanging(0.0)
        };
        let mut on_samples = CompliantController::new(config()).unwrap();
        let mut at_rate = CompliantController::new(config()).unwrap();
        let mut estimates = (Vec3::zeros(), Vec3::zeros());
        for _ in 0..20 {
            estimates.0 = on_samples
                .step(&m, &reference, 0.01)
                .unwrap()
                .force_estimate_ned_n
                .unwrap();
            // Two 4 ms steps with no new sample, then the sample, 10 ms after the last one.
            for _ in 0..2 {
                let held = at_rate
                    .step_at_rate(&m, &reference, 0.004, None)
                    .unwrap()
                    .force_estimate_ned_n
                    .unwrap();
                assert_eq!(held, estimates.1, "a held step keeps the estimate");
            }
            estimates.1 = at_rate
                .step_at_rate(&m, &reference, 0.002, Some(LoadInterval::of(0.01)))
                .unwrap()
                .force_estimate_ned_n
                .unwrap();
        }
        assert!(estimates.0.norm() > 0.1, "the estimator saw something");
        // Only the thrust belief's time steps differ between the two.
        assert!(
            (estimates.0 - estimates.1).norm() < 0.05 * estimates.0.norm(),
            "{estimates:?}"
        );
        assert!(at_rate
            .step_at_rate(&m, &reference, 0.004, Some(LoadInterval::of(f64::NAN)))
            .is_err());
    }
}
