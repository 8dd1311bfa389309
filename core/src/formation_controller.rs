//! One load carried by 2 to 4 vehicles (#25): the transferred controller of [`crate::controller`]
//! split into the load's law, the allocation, and one cable loop per vehicle.
//!
//! ## The load's law
//! As the single vehicle's: the force estimator gives `f^`, the admittance filter moves `p_des`
//! under it, and the translational loop (eq. 22, [`Gains::desired_thrust_vector`], on the load's
//! mass) asks for the cable thrust vector `T_L q_d = m_L (g e3 - a_c) + f^` that one cable would
//! pull with (`a_c`: the desired acceleration plus the PD feedback). The cables' force on the load
//! is its negative, `F = -T_L q_d`, which [`FormationAllocator`] shares out as one `(q_i, T_i)`
//! per vehicle. In the baseline mode, as the single vehicle's, there is no estimator and no
//! admittance (`p_des = p_ref`), and the integral of the position error is the known force.
//!
//! ## The estimator
//! The estimator's total-momentum form ([`MomentumKind::Total`]) with the vehicles lumped into one
//! body of mass `M_V = sum m_i`: its momentum `sum m_i v_i = M_V v_bar` with `v_bar` the
//! mass-weighted mean velocity, and its thrust `sum T_i r3_i`. Every cable's tension is internal to
//! the bodies and drops out, as the single cable's does.
//!
//! ## Each vehicle's loop
//! Vehicle `i` sees its cable as the single vehicle sees its one: a pendulum of length `l_i` from
//! a body of mass `m_i` to the load `m_L`, with every force on the load but its own cable's known:
//! `f^` and the other cables' shares, `F_i = f^ + F + T_i q_i`. Its cable-attitude loop (eq. 23,
//! or Lee's: [`FlightController::axis_accel`]) steers `q_i` onto its share's direction, and eq. 16
//! ([`CableMap::inverse`], with `m_i`, `m_L`, `l_i` and `F_i` in `B`) maps that and the share's
//! tension onto its thrust vector, which [`limit`] makes an attitude and thrust setpoint. Written
//! out, `u_i = T_i q_i - m_i (a_L - g e3) + m_i l_i (tau_i x q_i - |w_i|^2 q_i)`: with every
//! cable on its share and the load accelerating as commanded, the cables carry exactly their
//! shares (the proptest below solves the tensions apart and checks it).
//!
//! The cable loop's feed-forward is the demand direction's rate and acceleration from flatness
//! ([`axis_feed_forward`]): the shape of the formation turns with the demand, so each cable turns
//! at that rate, up to the shape's twist about the demand (second order in the tilt) and where the
//! tilt limit holds the shape back.
//!
//! ## What the step reports
//! A cable that is shorter than its length is slack: its vehicle still flies its share (its thrust
//! pulls it away from the load, which takes the cable up again) and the output says so. A share
//! that would need a negative tension is raised to the allocator's minimum, and the output says
//! which, and by how much the cables miss the demand. A demand the allocator refuses leaves the
//! last allocation it gave in force (at first, the hanging one), and the output carries the refusal.

use crate::admittance::{Admittance, AdmittanceFilter};
use crate::controller::{BaselineIntegral, ControllerConfig, EstimatorConfig, Mode};
use crate::error::{check_finite, CoreError};
use crate::estimator::{EstimatorInput, ForceEstimator, MomentumKind};
use crate::flat::{axis_feed_forward, FlatReference, ReducedState};
use crate::flight_controller::{
    AnyFlightController, Body, FlightController, FlightControllerKind, Gains,
};
use crate::formation::{
    Allocation, AllocationError, CableShare, FormationAllocator, FormationConfig, MAX_VEHICLES,
};
use crate::load_identification::LoadIdentificationConfig;
use crate::model::{CableMap, LoadState, SystemParams, VirtualInput};
use crate::setpoint::{limit, AttitudeSetpoint, Limits};
use crate::steady_force::SteadyForceConfig;
use crate::thrust::ThrustBelief;
use crate::transfer::ForceCompensation;
use crate::{Quat, Vec3, E3};
use serde::{Deserialize, Serialize};

/// A cable this much shorter than its length, m, is reported slack.
pub const SLACK_TOLERANCE_M: f64 = 0.01;

/// The force estimator of a formation: always the total momentum.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationEstimatorConfig {
    /// `k_I` per NED axis, 1/s.
    pub gain_per_s: [f64; 3],
}

/// The formation controller's settings, as a scenario's `[controller]` table gives them: the
/// single vehicle's ([`ControllerConfig`]) less what a formation does not have (the load momentum
/// estimator, the seed compensation, the load identification, the wind learning).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FormationControllerConfig {
    /// Transferred (compliant) or baseline.
    pub mode: Mode,
    /// The flight controller whose laws are transferred: its translational loop flies the load,
    /// its attitude loop each cable.
    pub flight_controller: FlightControllerKind,
    /// Its gains: position and velocity for the load, axis angle and rate for every cable.
    pub gains: Gains,
    /// The force estimator.
    pub estimator: FormationEstimatorConfig,
    /// The admittance filter of eq. 13.
    pub admittance: Admittance,
    /// The baseline's integrator.
    pub baseline_integral: BaselineIntegral,
    /// Every vehicle's output limits.
    pub limits: Limits,
    /// Time constant of every vehicle's rotors, s (what thrust acts now, for the estimator).
    pub rotor_time_constant_s: f64,
}

/// The bodies' masses as the controller models them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FormationBodies {
    /// Load mass, kg.
    pub load_mass_kg: f64,
    /// Each vehicle's mass, kg (those past the formation's count are ignored).
    pub vehicle_masses_kg: [f64; MAX_VEHICLES],
    /// Gravity, m/s^2.
    pub gravity_mps2: f64,
}

/// One vehicle's measured state, NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleMeasurement {
    /// Position, m.
    pub position_ned_m: Vec3,
    /// Velocity, m/s.
    pub velocity_ned_mps: Vec3,
    /// Attitude, body FRD to NED.
    pub attitude: Quat,
}

/// One measurement of the load and every vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FormationMeasurement<'a> {
    /// Load position, NED, m.
    pub load_position_ned_m: Vec3,
    /// Load velocity, NED, m/s.
    pub load_velocity_ned_mps: Vec3,
    /// The vehicles, in the formation's order.
    pub vehicles: &'a [VehicleMeasurement],
}

/// What one vehicle is to fly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleCommand {
    /// The setpoint for its autopilot.
    pub setpoint: AttitudeSetpoint,
    /// Its share: the cable direction and tension it is flying to (`clamped`: raised to the
    /// minimum from a negative or too small one).
    pub share: CableShare,
    /// Its cable's measured direction `q_i`, unit, NED.
    pub cable_dir_ned: Vec3,
    /// Whether its cable is shorter than its length by more than [`SLACK_TOLERANCE_M`].
    pub slack: bool,
    /// The thrust it is believed to make now, N (the estimator's input).
    pub thrust_believed_n: f64,
}

/// What one step produced.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FormationOutput {
    count: usize,
    vehicles: [VehicleCommand; MAX_VEHICLES],
    /// The compliant desired trajectory `p_des` of the load, with derivatives.
    pub desired: FlatReference,
    /// The estimated external force on the load, N, NED (`None` in the baseline).
    pub force_estimate_ned_n: Option<Vec3>,
    /// The load's law's demand: the force the cables are to put on the load, N, NED.
    pub cable_force_demand_ned_n: Vec3,
    /// The allocation flown (the last good one when this step's demand was refused).
    pub allocation: Allocation,
    /// Why this step's demand was refused, when it was.
    pub allocation_error: Option<AllocationError>,
}

impl FormationOutput {
    /// One command per vehicle.
    pub fn vehicles(&self) -> &[VehicleCommand] {
        &self.vehicles[..self.count]
    }
}

/// The formation's control core: the load's estimator, admittance filter and law, the allocator,
/// and every vehicle's cable loop.
#[derive(Debug, Clone)]
pub struct FormationController {
    config: FormationControllerConfig,
    bodies: FormationBodies,
    allocator: FormationAllocator,
    flight_controller: AnyFlightController,
    estimator: ForceEstimator,
    admittance: AdmittanceFilter,
    /// Baseline: the integral of the load position error, m s.
    position_error_integral: Vec3,
    thrust_beliefs: [ThrustBelief; MAX_VEHICLES],
    /// The allocation flown last; the hanging one before the first step.
    last_allocation: Allocation,
}

impl FormationController {
    /// The controller of the load and the vehicles of `bodies` in the shape of `formation`.
    pub fn new(
        config: FormationControllerConfig,
        bodies: FormationBodies,
        formation: FormationConfig,
    ) -> Result<Self, CoreError> {
        let allocator = FormationAllocator::new(formation)?;
        let n = formation.count;
        let lumped = SystemParams {
            vehicle_mass_kg: bodies.vehicle_masses_kg[..n].iter().sum(),
            load_mass_kg: bodies.load_mass_kg,
            // Not used by the total-momentum estimator; the first cable's, to pass the checks.
            cable_length_m: formation.cable_lengths_m[0],
            gravity_mps2: bodies.gravity_mps2,
        };
        if !bodies.vehicle_masses_kg[..n]
            .iter()
            .all(|m| m.is_finite() && *m > 0.0)
        {
            return Err(CoreError::InvalidParameter {
                name: "vehicle_masses_kg",
                reason: "must be positive and finite",
            });
        }
        // The single vehicle's checks, on the lumped bodies: the same gains, limits and filters.
        ControllerConfig {
            system: lumped,
            mode: config.mode,
            flight_controller: config.flight_controller,
            gains: config.gains,
            compensation: ForceCompensation::Full,
            estimator: EstimatorConfig {
                momentum: MomentumKind::Total,
                gain_per_s: config.estimator.gain_per_s,
            },
            admittance: config.admittance,
            baseline_integral: config.baseline_integral,
            limits: config.limits,
            rotor_time_constant_s: config.rotor_time_constant_s,
            load_identification: LoadIdentificationConfig {
                enabled: false,
                ..LoadIdentificationConfig::default()
            },
            steady_force: SteadyForceConfig::default(),
        }
        .validate()?;
        let hanging = allocator
            .allocate(&(-E3 * (bodies.load_mass_kg * bodies.gravity_mps2)))
            .map_err(|_| CoreError::InvalidParameter {
                name: "formation",
                reason: "cannot hold the load hanging",
            })?;
        Ok(Self {
            flight_controller: config.flight_controller.build(config.gains),
            estimator: ForceEstimator::new(
                MomentumKind::Total,
                Vec3::from(config.estimator.gain_per_s),
                lumped,
            ),
            admittance: AdmittanceFilter::new(config.admittance),
            position_error_integral: Vec3::zeros(),
            thrust_beliefs: [ThrustBelief::default(); MAX_VEHICLES],
            last_allocation: hanging,
            allocator,
            bodies,
            config,
        })
    }

    /// The number of vehicles.
    pub fn count(&self) -> usize {
        self.allocator.config().count
    }

    /// The formation's shape and limits.
    pub fn formation(&self) -> &FormationConfig {
        self.allocator.config()
    }

    /// One control step of `dt_s` seconds toward `reference` (the load's). A measurement that
    /// cannot be used (non-finite, the wrong number of vehicles, a vehicle on the load) is refused
    /// with the state left as it was.
    pub fn step(
        &mut self,
        measurement: &FormationMeasurement<'_>,
        reference: &FlatReference,
        dt_s: f64,
    ) -> Result<FormationOutput, CoreError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return Err(CoreError::BadTimeStep(dt_s));
        }
        if measurement.vehicles.len() != self.count() {
            return Err(CoreError::InvalidParameter {
                name: "vehicles",
                reason: "one measurement per vehicle of the formation",
            });
        }
        if !reference.is_finite() {
            return Err(CoreError::NonFinite("reference"));
        }
        // Each vehicle's cable as the single vehicle's load state (those past the count unused).
        let mut cables = [LoadState {
            position_ned_m: measurement.load_position_ned_m,
            velocity_ned_mps: measurement.load_velocity_ned_mps,
            cable_dir_ned: E3,
            cable_rate_ned_radps: Vec3::zeros(),
        }; MAX_VEHICLES];
        for (cable, v) in cables.iter_mut().zip(measurement.vehicles) {
            check_finite("vehicle attitude", v.attitude.coords.as_slice())?;
            *cable = LoadState::from_bodies(
                &v.position_ned_m,
                &v.velocity_ned_mps,
                &measurement.load_position_ned_m,
                &measurement.load_velocity_ned_mps,
            )?;
        }
        // Work on a copy and commit only if the whole step succeeds.
        let mut next = self.clone();
        let output = next.step_inner(measurement, &cables, reference, dt_s)?;
        *self = next;
        Ok(output)
    }

    fn step_inner(
        &mut self,
        m: &FormationMeasurement<'_>,
        cables: &[LoadState; MAX_VEHICLES],
        reference: &FlatReference,
        dt_s: f64,
    ) -> Result<FormationOutput, CoreError> {
        let cfg = self.config;
        let b = self.bodies;
        let n = self.count();
        let g = b.gravity_mps2;
        let masses = &b.vehicle_masses_kg[..n];

        // The thrust each vehicle makes now, believed from its commands; before the first, its
        // share of the hover.
        let mut believed = [0.0; MAX_VEHICLES];
        let mut total_thrust = Vec3::zeros();
        let mut momentum = Vec3::zeros();
        for (i, v) in m.vehicles.iter().enumerate() {
            let hover = (masses[i] + b.load_mass_kg / n as f64) * g;
            believed[i] = self.thrust_beliefs[i].advance(hover, cfg.rotor_time_constant_s, dt_s);
            total_thrust += v.attitude * E3 * believed[i];
            momentum += v.velocity_ned_mps * masses[i];
        }
        let force_estimate = match cfg.mode {
            Mode::Transferred => Some(self.estimator.update(
                &EstimatorInput {
                    load: &cables[0],
                    vehicle_velocity_ned_mps: &(momentum / masses.iter().sum::<f64>()),
                    thrust_vector_ned_n: &total_thrust,
                    thrust_impulse_ned_ns: None,
                },
                dt_s,
            )),
            Mode::Baseline => None,
        };
        let desired = match force_estimate {
            Some(f) => reference.shifted(&self.admittance.step(&f, dt_s)),
            None => *reference,
        };
        let integral_force = match cfg.mode {
            Mode::Baseline => cfg.baseline_integral.integrate(
                &mut self.position_error_integral,
                b.load_mass_kg,
                &(m.load_position_ned_m - desired.position_ned_m),
                dt_s,
            ),
            Mode::Transferred => Vec3::zeros(),
        };

        // The load's law: the single vehicle's translational loop on the load.
        let estimate = force_estimate.unwrap_or_else(Vec3::zeros);
        let known_force = estimate + integral_force;
        let load_body = Body {
            mass_kg: b.load_mass_kg,
            feedback_mass_kg: b.load_mass_kg,
            gravity_mps2: g,
        };
        let load = ReducedState {
            position_ned_m: m.load_position_ned_m,
            velocity_ned_mps: m.load_velocity_ned_mps,
            axis_ned: E3,
            axis_rate_ned_radps: Vec3::zeros(),
        };
        let demand = -cfg
            .gains
            .desired_thrust_vector(&load_body, &load, &desired, &known_force);
        let (allocation, allocation_error) = match self.allocator.allocate(&demand) {
            Ok(a) => {
                self.last_allocation = a;
                (a, None)
            }
            Err(e) => (self.last_allocation, Some(e)),
        };
        let ff = axis_feed_forward(&desired, b.load_mass_kg, g, &known_force);

        // Each vehicle's loop: the single vehicle's transfer on its own cable.
        let cable_force = allocation.cable_force_ned_n();
        let mut vehicles = [VehicleCommand {
            setpoint: AttitudeSetpoint::level(0.0, 0.0),
            share: allocation.shares()[0],
            cable_dir_ned: E3,
            slack: false,
            thrust_believed_n: 0.0,
        }; MAX_VEHICLES];
        for (i, (command, share)) in vehicles.iter_mut().zip(allocation.shares()).enumerate() {
            let cable = &cables[i];
            let length = self.allocator.config().cable_lengths_m[i];
            let tau = self.flight_controller.axis_accel(
                &cable.cable_dir_ned,
                &cable.cable_rate_ned_radps,
                &share.cable_dir_ned,
                &ff,
            );
            // Every force on the load but this cable's: the estimate and the other cables' shares.
            let others = estimate + cable_force + share.cable_dir_ned * share.tension_n;
            let own = SystemParams {
                vehicle_mass_kg: masses[i],
                load_mass_kg: b.load_mass_kg,
                cable_length_m: length,
                gravity_mps2: g,
            };
            let thrust_vector = CableMap::new(&own, cable, Some(&others)).inverse(&VirtualInput {
                tension_per_mass_mps2: share.tension_n / b.load_mass_kg,
                cable_accel_ned_radps2: tau,
            });
            let setpoint = limit(&thrust_vector, desired.yaw_rad, &cfg.limits)?;
            self.thrust_beliefs[i].commanded(setpoint.thrust_n);
            let distance = (m.load_position_ned_m - m.vehicles[i].position_ned_m).norm();
            *command = VehicleCommand {
                setpoint,
                share: *share,
                cable_dir_ned: cable.cable_dir_ned,
                slack: distance < length - SLACK_TOLERANCE_M,
                thrust_believed_n: believed[i],
            };
        }
        Ok(FormationOutput {
            count: n,
            vehicles,
            desired,
            force_estimate_ned_n: force_estimate,
            cable_force_demand_ned_n: demand,
            allocation,
            allocation_error,
        })
    }
}

#[cfg(test)]
mod tests;
