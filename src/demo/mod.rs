//! `slungload demo`: the main job on the bundled SITL. The SITL and the bridge run as real MAVLink
//! peers over loopback UDP; a pilot on the GCS link arms, takes off in the stock mode, switches to
//! OFFBOARD, lets the bridge fly the paper scenario (the SITL applies its pushes), hands back and
//! lands. The figures are measured on the SITL's ground truth.
//!
//! The firmware demos (`px4_hil::demo`, `ardupilot_json::demo`) fly with the same parts:
//!
//! - `pilot`: the pilot on the GCS link (arms, switches modes, reads what the autopilot says);
//! - `flight`: what a flight flies (the configs of an airframe, the bridge in this process or as
//!   a process of its own, the live view) and what it is measured against;
//! - `measure`: the figures of a flight, from the logs.

use crate::bridge::{self, BridgeConfig, BridgeReport};
use crate::flight_figures::{EstimateErrors, SetpointSteps};
use crate::output;
use crate::sitl_server::{self, config::ForceStart, Counters, SitlConfig, SitlReport};
use crate::summary::HoldFigures;
use crate::wire::dialect::*;
use crate::wire::modes::{copter, px4};
use serde::Serialize;
use slungload_sitl::stock::Flavor;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use thiserror::Error;
use tokio::net::UdpSocket;

mod flight;
mod measure;
mod pilot;

use flight::own_tuning_file;
pub use flight::{airframe_configs, default_configs, shipped_bridge_config, BridgeProcess, Flight};
pub(crate) use flight::{firmware_bridge, flight_view, free_udp_port, RunningBridge, Yardstick};
pub(crate) use measure::measure_pushed_flight;
pub(crate) use pilot::{measure_clock_offset, measure_hover, Pilot, PilotLink};

/// How to run the demo.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// SITL speedup.
    pub speedup: f64,
    /// Output directory.
    pub out: PathBuf,
    /// Seconds of sim time the bridge flies the scenario.
    pub fly_s: f64,
    /// Which autopilot the SITL imitates.
    pub flavor: Flavor,
    /// Serve the flight live to Foxglove: the bridge's view and the SITL's ground truth.
    pub live: Option<crate::view::LiveConfig>,
}

/// Why the demo failed.
#[derive(Debug, Error)]
pub enum DemoError {
    /// The SITL failed.
    #[error("sitl: {0}")]
    Sitl(#[from] sitl_server::SitlError),
    /// The bridge failed.
    #[error("bridge: {0}")]
    Bridge(#[from] bridge::BridgeError),
    /// A config did not load.
    #[error("{0}")]
    Config(String),
    /// The firmware or its physics failed.
    #[error("firmware: {0}")]
    Firmware(#[from] crate::ardupilot_json::JsonError),
    /// The PX4 firmware or its physics failed.
    #[error("PX4: {0}")]
    Px4(#[from] crate::px4_hil::Px4Error),
    /// The physics of a firmware backend failed.
    #[error("physics: {0}")]
    Physics(#[from] crate::lockstep::PhysicsError),
    /// The flight did not go as planned.
    #[error("flight: {0}")]
    Flight(String),
    /// A log could not be read or written.
    #[error("{0}")]
    Output(#[from] output::OutputError),
    /// IO.
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// The demo's figures.
#[derive(Debug, Clone, Serialize)]
pub struct DemoSummary {
    /// Autopilot time at which OFFBOARD engaged, s.
    pub engaged_at_s: f64,
    /// RMS of |p_L (truth) - p_des (bridge)| over [engaged + 5, engaged + fly] s, m.
    pub tracking_rms_m: f64,
    /// The same with the bridge's own `p_L`, in the vehicle estimator's frame, m.
    pub estimate_tracking_rms_m: f64,
    /// RMS of |p_L (truth) - p_ref| over the same window, m.
    pub reference_offset_rms_m: f64,
    /// Per push: estimation and compliance at the end of its hold.
    pub holds: Vec<HoldFigures>,
    /// How much the engaged setpoints moved from one to the next.
    pub setpoint_steps: SetpointSteps,
    /// The vehicle's state the bridge flew on, against the truth.
    pub vehicle_estimate: EstimateErrors,
    /// The bridge's report.
    pub bridge: BridgeReport,
    /// The SITL's report.
    pub sitl: SitlReport,
}

/// Runs the demo flight with the default configs.
pub async fn run(options: DemoOptions) -> Result<DemoSummary, DemoError> {
    let (sitl, bridge) = default_configs(options.flavor)?;
    run_with(options, sitl, bridge).await
}

/// Runs the demo flight; writes `out/sitl/state.csv`, `out/bridge/{setpoints,state}.csv`, plots and
/// `out/summary.json`. The links, speedup and log folders of the configs are set here.
pub async fn run_with(
    options: DemoOptions,
    sitl_config: SitlConfig,
    bridge_config: BridgeConfig,
) -> Result<DemoSummary, DemoError> {
    let (flown, summary) = run_and_measure(options, sitl_config, bridge_config).await?;
    flown?;
    summary
}

/// As [`run_with`], but the figures are measured even when the flight went wrong after the bridge
/// flew (a sweep wants the figures of a flight whose landing failed): the flight's own result, and
/// the figures.
pub async fn run_and_measure(
    options: DemoOptions,
    sitl_config: SitlConfig,
    bridge_config: BridgeConfig,
) -> Result<(Result<(), DemoError>, Result<DemoSummary, DemoError>), DemoError> {
    run_and_measure_with(options, sitl_config, bridge_config, None).await
}

/// As [`run_with`], with the bridge in `process` instead of this one.
pub async fn run_with_bridge_process(
    options: DemoOptions,
    sitl_config: SitlConfig,
    bridge_config: BridgeConfig,
    process: BridgeProcess,
) -> Result<DemoSummary, DemoError> {
    let (flown, summary) =
        run_and_measure_with(options, sitl_config, bridge_config, Some(process)).await?;
    flown?;
    summary
}

async fn run_and_measure_with(
    options: DemoOptions,
    sitl_config: SitlConfig,
    mut bridge_config: BridgeConfig,
    process: Option<BridgeProcess>,
) -> Result<(Result<(), DemoError>, Result<DemoSummary, DemoError>), DemoError> {
    let yardstick = Yardstick::of(&sitl_config, &bridge_config)?;
    let mut sitl_config = sitl_config.on_loopback();
    sitl_config.speedup = options.speedup;
    sitl_config.external_force_start = ForceStart::External;
    sitl_config.log_dir = Some(options.out.join("sitl"));
    let home_altitude = sitl_config.home.altitude_m;
    let links = sitl_server::bind(&sitl_config).await?;
    let (gcs, offboard) = links.local_addrs();
    // One view of the flight: the SITL's truth and the in-process bridge's channels, recorded in
    // the bridge's flight.mcap, and served live with `live`.
    let view = foxglove::Context::new();
    let mut live_view = crate::view::Sinks::default();
    if let (Some(live), None) = (&options.live, &process) {
        live_view
            .add_live(&view, live)
            .await
            .map_err(|e| DemoError::Config(format!("live view at {}: {e}", live.address)))?;
    }
    let (stop_sitl, sitl_stopped) = tokio::sync::oneshot::channel::<()>();
    let sitl_task = tokio::spawn(sitl_server::run_in(
        sitl_config,
        links,
        Arc::new(Counters::default()),
        Some(view.clone()),
        async {
            let _ = sitl_stopped.await;
        },
    ));

    bridge_config.link = format!("udpout:{offboard}");
    bridge_config.log_dir = Some(options.out.join("bridge"));
    bridge_config.tuning_file = Some(own_tuning_file(&options.out)?);
    let mut pilot = Pilot::new(PilotLink::Udp(UdpSocket::bind("127.0.0.1:0").await?, gcs));
    // Started last: from here on nothing returns early, so the bridge is always stopped below
    // (a bridge process left running would outlive the demo).
    let bridge = RunningBridge::start(bridge_config, process, view, options.live.as_ref())?;
    let wall = |sim_s: f64| Duration::from_secs_f64(10.0 + 3.0 * sim_s / options.speedup);
    let flavor = options.flavor;
    let flight = async {
        pilot.hello().await?;
        pilot
            .until("the autopilot", wall(5.0), |p| p.time_ms > 500)
            .await?;
        match flavor {
            Flavor::Px4 => {
                tracing::info!("pilot: arm and take off to 5 m in the stock mode");
                pilot
                    .require(
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                        "arm",
                    )
                    .await?;
                pilot
                    .require(
                        MavCmd::MAV_CMD_NAV_TAKEOFF,
                        // Yaw, latitude and longitude NaN: here. PX4 takes 0, 0 as a place.
                        [
                            0.0,
                            0.0,
                            0.0,
                            f32::NAN,
                            f32::NAN,
                            f32::NAN,
                            (home_altitude + 5.0) as f32,
                        ],
                        "takeoff",
                    )
                    .await?;
                pilot
                    .until("5 m in AUTO.LOITER", wall(20.0), |p| {
                        p.altitude_m > 4.7 && p.custom_mode == px4::HOLD
                    })
                    .await?;
                pilot.wait_sim(5.0, wall(5.0)).await?; // let the load's swing from takeoff die down
                tracing::info!("pilot: OFFBOARD, the bridge flies the load");
                pilot
                    .require(
                        MavCmd::MAV_CMD_DO_SET_MODE,
                        px4::set_mode_params(px4::OFFBOARD),
                        "OFFBOARD",
                    )
                    .await?;
            }
            Flavor::Ardupilot => {
                tracing::info!(
                    "pilot: GUID_OPTIONS 8, ATC_ANGLE_BOOST 0, GUIDED, arm, take off to 5 m"
                );
                pilot.set_param("GUID_OPTIONS", 8.0).await?;
                pilot.set_param("ATC_ANGLE_BOOST", 0.0).await?;
                pilot
                    .require(
                        MavCmd::MAV_CMD_DO_SET_MODE,
                        copter::set_mode_params(copter::GUIDED),
                        "GUIDED",
                    )
                    .await?;
                pilot
                    .require(
                        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                        [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                        "arm",
                    )
                    .await?;
                pilot
                    .require(
                        MavCmd::MAV_CMD_NAV_TAKEOFF,
                        [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0],
                        "takeoff",
                    )
                    .await?;
                // In the air in GUIDED, the bridge's setpoints fly the vehicle.
                pilot
                    .until("5 m in GUIDED", wall(20.0), |p| p.altitude_m > 4.7)
                    .await?;
            }
        }
        pilot.wait_sim(options.fly_s, wall(options.fly_s)).await?;
        tracing::info!("pilot: hand back (AUTO.LOITER or LOITER) and land");
        let hold = match flavor {
            Flavor::Px4 => px4::set_mode_params(px4::HOLD),
            Flavor::Ardupilot => copter::set_mode_params(copter::LOITER),
        };
        pilot
            .require(MavCmd::MAV_CMD_DO_SET_MODE, hold, "hand back")
            .await?;
        pilot.wait_sim(3.0, wall(3.0)).await?;
        pilot
            .require(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7], "land")
            .await?;
        pilot
            .until("landed and disarmed", wall(40.0), |p| p.landed && !p.armed)
            .await?;
        Ok::<(), DemoError>(())
    };
    let flown = flight.await;
    let bridge_report = bridge.stop().await?;
    let _ = stop_sitl.send(());
    let sitl_report = sitl_task
        .await
        .map_err(|e| DemoError::Flight(e.to_string()))??;
    if let Err(e) = live_view.close() {
        tracing::warn!("live view: {e}");
    }
    Ok((
        flown,
        measure::measure(&options, &yardstick, bridge_report, sitl_report),
    ))
}

/// Where the demo's files are, for printing.
pub fn describe(out: &Path) -> String {
    format!("{0}/sitl/state.csv, {0}/bridge/setpoints.csv, {0}/bridge/state.csv, {0}/summary.json and plots in {0}", out.display())
}
