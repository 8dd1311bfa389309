//! The `slungload` command line: the parser and the dispatch to the subcommands, each of which is
//! a module of [`cli`].

mod cli;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "slungload",
    version,
    about = "Compliant control of a drone's slung load: the transferred flight controller, its plant and its tools"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scenario in-process (plant and control core in one loop) and write state.csv,
    /// summary.json and the plots.
    Sim(cli::sim::SimArgs),
    /// Run the bundled SITL vehicle: the plant as a PX4 (default) or ArduPilot autopilot on MAVLink 2
    /// over UDP, with a load tracker. Ctrl-C or SIGTERM stops it.
    Sitl(cli::sitl::SitlArgs),
    /// Push the load of a running SITL, as a person would: sends MAV_CMD_USER_1 (force N, E, D in
    /// newtons, duration in seconds) to its load tracker component and waits for the ack.
    Push(cli::push::PushArgs),
    /// The bridge: the companion service that flies a stock PX4 or ArduPilot autopilot with the
    /// transferred controller, over MAVLink.
    Bridge(cli::bridge::BridgeArgs),
    /// Read a bridge config and print what follows from it for its airframe: the hover thrust, the
    /// pendulum beside the loops' bandwidths, the tilt of the largest push, the displacement per
    /// newton. Warns where a choice is unsafe, and why. Exits 1 if the config is refused, 2 if
    /// `--deny-warnings` and a warning was given.
    Check(cli::check::CheckArgs),
    /// The values tuned in flight (PARAM_SET to component 191) that a bridge config's tuning file
    /// keeps, beside the config's; with `--drop`, removes them, so that the config flies as written.
    Tuning(cli::tuning::TuningArgs),
    /// The main job on the bundled SITL: SITL and bridge as MAVLink peers over loopback; arm, take
    /// off, OFFBOARD, the paper scenario with its pushes, hand back, land. Prints the figures.
    Demo(cli::demo::DemoArgs),
    /// Many flights, reduced to tables and plots: Monte Carlo over seeds (shardable, with merge), the
    /// model-mismatch table, and the fault matrix with the latency margin.
    Sweep(slungload::sweep::SweepArgs),
    /// Fuzz the bridge's intake (bytes, frames, state, control step) and the config parsers with
    /// mutations of recorded real traffic; every setpoint out is checked. Exits non-zero on a finding.
    Fuzz(cli::fuzz::FuzzArgs),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    // A sweep flies dozens of flights: their info lines would bury its progress.
    let level = match cli.command {
        Command::Sweep(_) => "warn",
        _ => "info",
    };
    {
        use tracing_subscriber::prelude::*;
        tracing_subscriber::registry()
            .with(
                tracing_subscriber::EnvFilter::try_from_default_env()
                    .unwrap_or_else(|_| level.into()),
            )
            .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
            // The live view's and the MCAP's `/log`, when a view takes the lines.
            .with(slungload::view::tap::layer())
            .init();
    }
    match run(cli) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Sim(args) => cli::sim::run(args),
        Command::Sitl(args) => cli::sitl::run(args),
        Command::Push(args) => cli::push::run(args),
        Command::Bridge(args) => cli::bridge::run(args),
        Command::Demo(args) => cli::demo::run(args),
        Command::Check(args) => cli::check::run(args),
        Command::Tuning(args) => cli::tuning::run(args),
        Command::Sweep(args) => cli::sweep::run(args),
        Command::Fuzz(args) => cli::fuzz::run(args),
    }
}
