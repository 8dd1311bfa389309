//! The subcommands of the `slungload` command line, one module each: its arguments and the code
//! that runs it. What several share is here: the autopilot flavour argument and the shutdown
//! signal.

pub mod bridge;
pub mod check;
pub mod demo;
pub mod fuzz;
pub mod push;
pub mod sim;
pub mod sitl;
pub mod sweep;
pub mod tuning;

use clap::ValueEnum;

#[derive(Clone, Copy, ValueEnum)]
pub enum FlavorArg {
    /// PX4: OFFBOARD, COM_OF_LOSS_T.
    Px4,
    /// ArduPilot Copter: GUIDED, GUID_OPTIONS, GUID_TIMEOUT.
    Ardupilot,
}

/// Resolves on Ctrl-C or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate())
            .expect("SIGTERM handler");
        tokio::select! {
            _ = ctrl_c => {},
            _ = term.recv() => {},
        }
    }
    #[cfg(not(unix))]
    let _ = ctrl_c.await;
}
