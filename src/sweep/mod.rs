//! `slungload sweep`: many flights, one table. Each sweep is a module of its own.
//!
//! - [`faults`]: the paper flight through the SITL and the bridge on a grid of link faults, and the
//!   latency margin with and without forward prediction.

pub mod faults;
