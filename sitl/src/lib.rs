//! # slungload-sitl: the physical plant
//!
//! The bundled stand-in for a real airframe: a rigid-body multirotor whose rotors respond with a
//! first-order lag and saturate, flown by a model of a stock autopilot's attitude loop (attitude P,
//! then body-rate PID, as PX4's `mc_att_control` and `mc_rate_control`), carrying a point-mass load
//! on a cable that is a *unilateral* constraint: taut with tension >= 0, slack otherwise.
//!
//! This is the physical two-body system, not the controller's model (the paper's eq. 3): the
//! external force acts on the load and changes the tension and the cable's swing as physics says.
//! It shares no model code with the control core, so the two can check each other.
//!
//! The air moves too ([`wind`]): a mean wind with Dryden turbulence, whose drag acts on both bodies
//! through the plant's drag areas.
//!
//! Several vehicles can carry one load together ([`formation`]): each on its own cable, each
//! cable taut or slack on its own, with the same airframe, cable, ground and air code.
//!
//! Conventions: NED world, FRD body, quaternions rotate body to NED, SI units; the cable direction
//! `q` points from the vehicle to the load.

#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod autopilot;
mod cable;
pub mod disturbance;
pub mod formation;
pub mod plant;
pub mod quad;
pub mod stock;
pub mod vehicle;
pub mod wind;

pub use autopilot::{AttitudeGains, AttitudeTarget};
pub use disturbance::{DisturbanceConfig, Disturbances, ForceProfile, Push};
pub use formation::{Formation, FormationParams, FormationState};
pub use plant::{Plant, PlantParams, PlantState};
pub use quad::{QuadParams, QuadRotors};
pub use vehicle::{VehicleParams, VehicleState};
pub use wind::{Turbulence, Wind, WindConfig, WindError};

/// 3-vector, in the frame its name says.
pub type Vec3 = nalgebra::Vector3<f64>;
/// Unit quaternion, body FRD to NED.
pub type Quat = nalgebra::UnitQuaternion<f64>;
