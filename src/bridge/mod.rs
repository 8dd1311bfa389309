//! `slungload bridge`: the companion service that flies a stock PX4 or ArduPilot autopilot with the
//! transferred controller.
//!
//! - `config`: the TOML config.
//! - `state`: vehicle and load state from the wire, on the autopilot's clock (pure).
//! - `supervisor`: engagement and failsafes (pure).
//! - `tuning`: the core's gains as MAVLink parameters of the bridge (pure).
//! - `service`: the MAVLink service, `run(config, shutdown)`.

pub mod config;
pub mod service;
pub mod state;
pub mod supervisor;
pub mod tuning;

pub use config::BridgeConfig;
pub use service::{run, BridgeError, BridgeReport};
