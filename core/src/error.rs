//! Typed errors of the core.

use thiserror::Error;

/// What can go wrong in a control step or when building the core from a config.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum CoreError {
    /// An input held a NaN or an infinity; nothing was computed from it.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
    /// The vehicle and the load are (almost) at the same point: the cable direction is undefined.
    #[error("vehicle and load are {distance_m} m apart: the cable direction is undefined")]
    DegenerateCable {
        /// Measured vehicle-load distance, m.
        distance_m: f64,
    },
    /// The time step is not a positive finite number of seconds.
    #[error("time step {0} s is not positive and finite")]
    BadTimeStep(f64),
    /// A parameter is outside its physical range.
    #[error("invalid parameter {name}: {reason}")]
    InvalidParameter {
        /// Parameter name, as in the config.
        name: &'static str,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// The controller produced a non-finite output (a bug or an impossible state); the step is rejected.
    #[error("controller output is non-finite: step rejected")]
    NonFiniteOutput,
}

/// Returns `Err(NonFinite(what))` unless every component of `v` is finite.
pub(crate) fn check_finite(what: &'static str, values: &[f64]) -> Result<(), CoreError> {
    if values.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(CoreError::NonFinite(what))
    }
}
