//! `slungload bridge`: the companion service that flies a stock PX4 or ArduPilot autopilot with the
//! transferred controller.
//!
//! - `config`: the TOML config.
//! - `check`: what follows from a config for its airframe, and its unsafe choices (pure).
//! - `clock`: TIMESYNC, a peer's clock against the bridge's (pure).
//! - `state`: vehicle and load state from the wire, on the autopilot's clock (pure).
//! - `engagement`: whether the bridge flies: engagement, holds, the stream stop and what the
//!   operator is told, as one state machine (pure).
//! - `engagement_table`: its transition table, walked from it, for docs/safety.md (pure).
//! - `supervisor`: the state's health and the hold's timers, for `engagement` (pure).
//! - `announce`: the operator's lines for each change of activity (pure).
//! - `frames`: whether a motion-capture tracker's frame is the EKF's (pure).
//! - `tuning`: the core's gains as MAVLink parameters of the bridge (pure).
//! - `engine`: frames in, setpoints and log rows out, with wall time as an argument (pure).
//! - `host`: what it asks of the host's kernel: CPU affinity, and drops at its UDP socket.
//! - `log_writer`: the log thread: the CSVs, the MCAP record and the live view.
//! - `service`: the MAVLink service around the engine, `run(config, shutdown)`.
//! - `error`: why the service could not run, which its log writer says too.

pub mod announce;
pub mod arrival_clock;
pub mod check;
pub mod clock;
pub mod config;
pub mod engagement;
pub mod engagement_table;
pub mod engine;
pub mod error;
pub mod frames;
pub mod host;
pub mod log_writer;
pub mod service;
pub mod state;
pub mod stream_requests;
pub mod supervisor;
pub mod tuning;

pub use config::BridgeConfig;
pub use engine::{BridgeReport, Engine, REARM_AUTO_ENGAGE};
pub use error::BridgeError;
pub use service::{run, run_in, tuned_controller};
