//! # slungload
//!
//! Compliant interaction control of a load slung under a multirotor, by transferring any stable
//! multirotor flight controller to the load (Yu, Wang, Guo, Lippiello & Yi, 2021).
//!
//! The crates, in the direction data flows:
//! - [`slungload_core`]: the pure control core (`no_std`: model, estimator, admittance filter,
//!   flight controllers, transfer). No IO, no clock.
//! - [`slungload_sitl`]: the physical plant that stands in for the airframe.
//! - this crate: scenarios ([`scenario`]), the in-process closed loop ([`sim`]), and its outputs
//!   ([`record`], [`summary`], [`output`], [`plots`]); for a load carried by 2 to 4 vehicles,
//!   [`formation_scenario`], [`formation_sim`] and [`formation_plots`]. The `slungload` binary is
//!   its command line.

#![forbid(unsafe_code)]

pub mod airframe;
pub mod ardupilot_json;
pub mod bridge;
pub mod config_file;
pub mod demo;
pub mod faults;
pub mod flight_figures;
pub mod formation_plots;
pub mod formation_scenario;
pub mod formation_sim;
pub mod fuzz;
pub mod loadgen;
pub mod lockstep;
pub mod output;
pub mod plots;
pub mod px4_hil;
pub mod record;
pub mod scenario;
pub mod sim;
pub mod sitl_server;
pub mod summary;
pub mod sweep;
pub mod view;
pub mod wire;

pub use slungload_core as core;
pub use slungload_sitl as sitl;
