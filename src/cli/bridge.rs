//! `slungload bridge`: the companion service. Loads the bridge config, lays the command line's
//! overrides over it (link, logs, live view, tuning file, state directory, a scenario's reference)
//! and flies the autopilot until Ctrl-C or SIGTERM; then prints the bridge's report as JSON.

use super::shutdown_signal;
use anyhow::Result;
use slungload::scenario::Scenario;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct BridgeArgs {
    /// Bridge config (default: config/px4.toml, else the built-in one).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The autopilot link: udpin:ADDR:PORT, udpout:ADDR:PORT, tcpout:ADDR:PORT, serial:PORT:BAUD.
    #[arg(long)]
    link: Option<String>,
    /// Where setpoints.csv, state.csv, events.csv and flight.mcap go.
    #[arg(long)]
    log: Option<PathBuf>,
    /// Serve the live view to Foxglove (WebSocket) at this address, instead of the config's
    /// `[live]` (default 127.0.0.1:8765; port 0: a free port, which the log says).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = slungload::view::sinks::DEFAULT_ADDRESS)]
    live: Option<std::net::SocketAddr>,
    /// The file of values tuned over MAVLink, instead of the config's `tuning_file`.
    #[arg(long)]
    tuning_file: Option<PathBuf>,
    /// The directory of what the bridge keeps between runs, instead of the config's `state_dir`
    /// (the packaged service: /var/lib/slungload).
    #[arg(long)]
    state_dir: Option<PathBuf>,
    /// Fly this sim scenario's reference (a name under config/ or a path) instead of the config's
    /// `reference`: against the bundled SITL flying the same scenario.
    #[arg(long)]
    fly_scenario: Option<String>,
}

pub fn run(args: BridgeArgs) -> Result<()> {
    let mut config = slungload::bridge::BridgeConfig::load_with_state_dir(
        args.config.as_deref(),
        args.state_dir.as_deref(),
    )?;
    if let Some(link) = args.link {
        config.link = link;
    }
    if let Some(log) = args.log {
        config.log_dir = Some(log);
    }
    if let Some(address) = args.live {
        config.live = Some(slungload::view::LiveConfig { address });
    }
    if let Some(tuning_file) = args.tuning_file {
        config.tuning_file = Some(tuning_file);
    }
    if let Some(name) = args.fly_scenario {
        config.fly_scenario_reference(&Scenario::load(&name)?);
    }
    // One thread: the receive-to-send path never crosses threads, which keeps its latency low.
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let report = runtime.block_on(slungload::bridge::run(config, shutdown_signal()))?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
