//! `slungload sitl`: the bundled plant as a MAVLink 2 autopilot that PX4 and ArduPilot tools accept.
//!
//! - `config`: `config/sitl.toml`.
//! - `vehicle`: the simulated vehicle in simulated time (no IO).
//! - `cable_angle`: an encoder at the hook that senses the load from the vehicle (no IO).
//! - `modes`: flight modes on the wire.
//! - `outdoor`: a GPS receiver's errors and the rotors' vibration, for a firmware's EKF (no IO).
//! - `tracker_odometry`: what the load tracker sends (no IO).
//! - `truth_log`: the ground truth's rows to `state.csv` and the live view, on a thread of their own.
//! - `server`: the UDP service: `bind`, then `run(links, counters, shutdown)`.

pub mod cable_angle;
pub mod config;
pub mod modes;
pub mod outdoor;
pub mod pacer;
pub mod server;
pub mod tracker_odometry;
pub mod truth_log;
pub mod vehicle;

pub use config::SitlConfig;
pub use server::{bind, run, run_in, BoundLinks, Counters, SitlError, SitlReport};
