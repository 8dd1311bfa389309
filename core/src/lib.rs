//! # slungload-core: the pure control core
//!
//! Everything between "state in" and "setpoint out": the load model (paper eq. 7-9),
//! the momentum-based force estimator (eq. 20-21), the admittance filter (eq. 13),
//! multirotor flight controllers (eq. 22-24 and Lee's geometric law), and the
//! transfer of any of them to the load (eq. 25-27).
//! For a load carried by 2 to 4 vehicles, [`formation`] shares the cable force the load needs
//! out among them, one cable direction and tension each, the vehicles apart by construction, and
//! [`formation_controller`] flies them: the load's law, then each vehicle's cable loop.
//!
//! The crate is `no_std` outside its own tests: it *cannot* open a file, a socket or
//! read a clock, so the same code runs unchanged in the in-process simulation, behind the
//! SITL and on the wire. Time comes in as `dt` (s) or as a timestamp.
//!
//! ## Conventions (one place, used everywhere)
//! - World frame: **NED**, `e3 = (0, 0, 1)` points *down*, gravity is `+g e3`.
//! - Body frame: **FRD**. A quaternion `q_bw` rotates body-FRD vectors into NED.
//! - Vehicle thrust: the rotors push along body `-z`, so the thrust *force* on the vehicle is
//!   `-T r3` with `r3 = R e3` (the body z axis in NED) and `T >= 0` in newtons. The "thrust
//!   vector" of the paper, `T r3`, therefore points *down* in hover.
//! - Cable: `q` is the unit vector **from the vehicle to the load**, `p_L = p_V + l q`; a
//!   hanging load has `q = e3`. The cable's angular velocity `w_L` satisfies
//!   `dq/dt = w_L x q` and `w_L . q = 0`.
//! - SI units throughout: m, s, kg, N, rad.
//!
//! See [`model`] for the first-principles derivation and where it departs from the paper.
#![cfg_attr(not(test), no_std)]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod admittance;
pub mod cable_filter;
pub mod controller;
pub mod error;
pub mod estimator;
pub mod flat;
pub mod flight_controller;
pub mod formation;
pub mod formation_controller;
pub mod jet;
pub mod load_identification;
pub mod math;
pub mod model;
pub mod prediction;
pub mod setpoint;
pub mod smooth_move;
pub mod steady_force;
pub mod thrust;
pub mod trajectory;
pub mod transfer;

pub use controller::{
    CompliantController, ControllerConfig, LoadInterval, Measurement, Mode, StepOutput,
};
pub use error::CoreError;
pub use model::SystemParams;

/// 3-vector of `f64`, always in the frame its field name or doc says (NED unless stated).
pub type Vec3 = nalgebra::Vector3<f64>;
/// 3x3 matrix of `f64`.
pub type Mat3 = nalgebra::Matrix3<f64>;
/// Unit quaternion, scalar first; in this crate it rotates body FRD into NED.
pub type Quat = nalgebra::UnitQuaternion<f64>;

/// `e3`, the NED down axis.
pub const E3: Vec3 = Vec3::new(0.0, 0.0, 1.0);
