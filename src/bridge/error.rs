//! Why the bridge could not run: the error of the service and of its log writer.

use thiserror::Error;

/// Why the bridge could not run.
#[derive(Debug, Error)]
pub enum BridgeError {
    /// The link URL could not be opened.
    #[error("cannot open link {url}: {source}")]
    Link {
        /// The URL.
        url: String,
        /// Why.
        source: std::io::Error,
    },
    /// The scenario did not load.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    /// The control core refused its config.
    #[error("control core: {0}")]
    Core(#[from] slungload_core::CoreError),
    /// A log could not be written.
    #[error("log: {0}")]
    Log(String),
    /// The signing key in the config is not usable.
    #[error("signing: {0}")]
    Signing(String),
    /// The control loop could not be pinned to its CPU.
    #[error("control_cpu = {cpu}: {source}")]
    Affinity {
        /// The CPU asked for.
        cpu: usize,
        /// Why.
        source: nix::Error,
    },
    /// The controller's values cannot be served as MAVLink parameters.
    #[error("tuning: {0}")]
    Tuning(String),
}
