//! `slungload demo --autopilot ardupilot-sitl`: the bridge flies the real ArduCopter SITL firmware,
//! which flies our plant through its JSON interface.
//!
//! Links, as on a real vehicle: the pilot (a GCS) on SERIAL0 (TCP 5760, which the firmware waits for
//! before it boots), the bridge on SERIAL2 (TCP 5763, TELEM2 where a companion sits), and the load
//! tracker on a UDP link of its own to the bridge's `load_link`. Each port moves by 10 per instance;
//! the demo takes the first instance whose ports are free.
//!
//! The flight: wait for the EKF (arming is refused until it uses GPS), GUIDED, arm, take off to 5 m,
//! hover while the hover thrust is measured from the firmware's own command (ATTITUDE_TARGET
//! thrust), start the bridge with its thrust curve calibrated from that, let it engage, start the pushes, fly the paper scenario, LAND.

use super::firmware::{self, Firmware, FirmwareOptions};
use super::{JSON_PORT, MAVLINK_TCP_PORT};
use crate::bridge::BridgeReport;
use crate::demo::{
    free_udp_port, measure_clock_offset, measure_hover, measure_pushed_flight, DemoError, Pilot,
    PilotLink, Yardstick,
};
use crate::lockstep::{Airframe, PhysicsReport};
use crate::sitl_server::config::ForceStart;
use crate::summary::HoldFigures;
use crate::wire::dialect::*;
use crate::wire::modes::copter::{GUIDED, LAND};
use serde::Serialize;
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How to run the firmware demo.
#[derive(Debug, Clone)]
pub struct FirmwareDemoOptions {
    /// The firmware executable.
    pub firmware: PathBuf,
    /// The firmware's `--speedup` cap; lockstep runs as fast as both sides go below it.
    pub speedup: f64,
    /// Output directory.
    pub out: PathBuf,
    /// Seconds of sim time the bridge flies the scenario after the pushes start.
    pub fly_s: f64,
    /// How the bridge's flight ends.
    pub ending: Ending,
    /// What flies: the airframe and its sensors, the bridge's config, where it runs, the live view.
    pub flight: crate::demo::Flight,
}

/// How the bridge's flight ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// The pilot switches to LAND; the bridge goes passive at once.
    Land,
    /// The bridge stops (the companion is lost) in GUIDED: the firmware's GUID_TIMEOUT must level
    /// the vehicle and hold its height. The pilot watches for 8 s, then lands.
    CompanionLost,
}

/// What the firmware did after the companion was lost in GUIDED.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct CompanionLost {
    /// When the bridge stopped (firmware clock), s.
    pub stopped_at_s: f64,
    /// Largest height change before the firmware levels (the first 3.5 s: GUID_TIMEOUT, in which
    /// it still flies the last setpoint, whose thrust was for the load's state then), m.
    pub drift_before_level_m: f64,
    /// Largest height change after it levelled (from 4 s to 8 s, against the height at 4 s): its
    /// height hold, m.
    pub height_change_after_level_m: f64,
    /// Whether it stayed armed in GUIDED throughout.
    pub stayed_in_guided: bool,
    /// The vehicle's tilt 8 s after, from the ground truth, deg.
    pub tilt_after_deg: f64,
}

/// The figures of the flight on the firmware.
#[derive(Debug, Clone, Serialize)]
pub struct FirmwareDemoSummary {
    /// When the bridge first flew engaged (firmware clock), s.
    pub engaged_at_s: f64,
    /// When the scenario's pushes started (physics time), s; the scenario's times count from here.
    pub force_origin_s: f64,
    /// RMS of |p_L (truth) - p_des (bridge)| over [origin + 5, origin + fly] s, m.
    pub tracking_rms_m: f64,
    /// Per push: estimation and compliance at the end of its hold.
    pub holds: Vec<HoldFigures>,
    /// The same with the bridge's own `p_L`: tracking in the EKF's frame, m.
    pub estimate_tracking_rms_m: f64,
    /// RMS of |p_L (truth) - p_ref| over the same window, m.
    pub reference_offset_rms_m: f64,
    /// How much the engaged setpoints moved from one to the next.
    pub setpoint_steps: crate::flight_figures::SetpointSteps,
    /// The vehicle's state the bridge flew on (the EKF's), against the truth.
    pub vehicle_estimate: crate::flight_figures::EstimateErrors,
    /// The hover thrust the firmware commanded, with the load, before the bridge started: the mean
    /// of its ATTITUDE_TARGET thrust over 10 s of steady hover.
    pub hover_thrust: f64,
    /// The firmware's MOT_THST_HOVER then (it does not learn in GUIDED here: see docs/ardupilot.md, "`demo --autopilot ardupilot-sitl`").
    pub mot_thst_hover: f64,
    /// The bridge's thrust curve from it: (m_V + m_L) g / MOT_THST_HOVER, N at full thrust.
    pub calibrated_max_thrust_n: f64,
    /// The firmware's clock minus the physics time, s (zero: one clock).
    pub clock_offset_s: f64,
    /// Wall time of the whole run, s.
    pub wall_time_s: f64,
    /// Attitude tracking of the firmware against our SITL's autopilot model, same setpoints.
    pub attitude: Option<super::attitude::AttitudeComparison>,
    /// The bridge's report.
    pub bridge: BridgeReport,
    /// The physics' report (steps, real-time factor).
    pub physics: PhysicsReport,
    /// With [`Ending::CompanionLost`]: what the firmware did then.
    pub companion_lost: Option<CompanionLost>,
}

/// The first instance whose firmware ports (TCP 5760/5762/5763, UDP 9002, + 10 i) are free.
fn free_instance() -> Result<u16, DemoError> {
    (0..30u16)
        .find(|i| {
            let tcp = MAVLINK_TCP_PORT + 10 * i;
            [tcp, tcp + 2, tcp + 3]
                .iter()
                .all(|p| TcpListener::bind(("127.0.0.1", *p)).is_ok())
                && UdpSocket::bind(("127.0.0.1", JSON_PORT + 10 * i)).is_ok()
        })
        .ok_or_else(|| DemoError::Flight("no free firmware instance (ports 5760+10i)".into()))
}

/// Runs the demo flight on the firmware; writes `out/sitl/state.csv` (truth), `out/bridge/*.csv`,
/// `out/firmware.log`, the plots and `out/summary.json`.
pub async fn run(options: FirmwareDemoOptions) -> Result<FirmwareDemoSummary, DemoError> {
    let started = Instant::now();
    let (mut sitl, bridge_config) = (options.flight.sitl.clone(), options.flight.bridge.clone());
    sitl.instance = free_instance()?;
    sitl.external_force_start = ForceStart::External;
    sitl.log_dir = Some(options.out.join("sitl"));
    sitl.speedup = options.speedup;
    let yardstick = Yardstick::of(&sitl, &bridge_config)?;
    let scenario_system = yardstick.scenario.controller.system;
    let tracker_port = free_udp_port()?;
    let mut physics_options = super::physics_options(sitl.clone(), &yardstick.scenario);
    physics_options.tracker_to = SocketAddr::from(([127, 0, 0, 1], tracker_port));
    physics_options.tracker_bind = SocketAddr::from(([127, 0, 0, 1], 0));
    let (view, live_view) = crate::demo::flight_view(&options.flight).await?;
    physics_options.view = live_view.is_some().then(|| view.clone());
    let firmware_options = FirmwareOptions {
        path: options.firmware.clone(),
        instance: sitl.instance,
        speedup: options.speedup,
        home: sitl.home,
        parameters: firmware::parameters(
            &Airframe::of(&physics_options, &yardstick.scenario),
            &sitl,
        ),
        log: Some(options.out.join("firmware.log")),
    };
    let physics = super::start_physics(physics_options).map_err(super::JsonError::from)?;
    let fw = Firmware::start(&firmware_options).map_err(super::JsonError::from)?;
    let base = MAVLINK_TCP_PORT + 10 * sitl.instance;
    let wall = |sim_s: f64| Duration::from_secs_f64(20.0 + 2.0 * sim_s);

    let flight = async {
        // The firmware listens once it has started: try for a while.
        let deadline = Instant::now() + Duration::from_secs(20);
        let link = loop {
            match PilotLink::connect(&format!("tcpout:127.0.0.1:{base}")).await {
                Ok(link) => break link,
                Err(e) if Instant::now() > deadline => return Err(e),
                Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
            }
        };
        let mut pilot = Pilot::new(link);
        pilot.hello().await?;
        // The firmware answers commands only once it has booted: after its first heartbeat.
        pilot
            .until("the firmware's heartbeat", wall(5.0), |p| p.heartbeats > 0)
            .await?;
        for (id, hz) in [(32.0, 20.0), (245.0, 5.0), (83.0, 20.0)] {
            let interval = [id, 1e6 / hz, 0.0, 0.0, 0.0, 0.0, 0.0];
            pilot
                .require(MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL, interval, "a stream")
                .await?;
        }
        pilot
            .until("the firmware's clock", wall(5.0), |p| p.time_ms > 1000)
            .await?;
        let clock_offset_s = measure_clock_offset(&mut pilot, &physics, wall(1.0)).await?;
        physics.set_clock_offset_s(clock_offset_s);
        tracing::info!(clock_offset_s, "pilot: the firmware's clock minus the physics time (TIMESYNC); the load tracker stamps on the firmware's clock");
        tracing::info!("pilot: GUIDED; arm once the EKF has a position (it refuses until then)");
        pilot.set_mode(GUIDED, "GUIDED").await?;
        pilot.arm_when_ready(wall(120.0)).await?;
        tracing::info!(t = pilot.time_ms as f64 * 1e-3, "pilot: armed; take off to 5 m");
        pilot
            .require(
                MavCmd::MAV_CMD_NAV_TAKEOFF,
                [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 5.0],
                "takeoff",
            )
            .await?;
        pilot
            .until("the takeoff to 5 m", wall(30.0), |p| {
                p.in_air && p.altitude_m > 4.7
            })
            .await?;
        tracing::info!(
            t = pilot.time_ms as f64 * 1e-3,
            "pilot: hovering in GUIDED to measure the hover thrust"
        );
        let (hover_thrust, mot_thst_hover) =
            measure_hover(&mut pilot, "MOT_THST_HOVER", wall(15.0)).await?;
        let max_thrust_n = scenario_system.total_mass_kg() * scenario_system.gravity_mps2 / hover_thrust;
        tracing::info!(
            hover_thrust,
            mot_thst_hover,
            max_thrust_n,
            "pilot: the bridge's thrust curve from the firmware's hover thrust"
        );

        let bridge_config = crate::demo::firmware_bridge(
            bridge_config,
            format!("tcpout:127.0.0.1:{}", base + 3),
            tracker_port,
            &options.out,
            max_thrust_n,
        );
        let mut bridge = Some(
            options
                .flight
                .start_bridge(bridge_config, view.clone(), &options.out)?,
        );
        let mut stopped_report = None;
        // The bridge finds the firmware, reads GUID_OPTIONS, sees GUIDED in the air and engages.
        pilot.wait_sim(3.0, wall(3.0)).await?;
        physics.start_force_profile();
        tracing::info!(t = pilot.time_ms as f64 * 1e-3, "pilot: the pushes start");
        let flown = async {
            pilot.wait_sim(options.fly_s, wall(options.fly_s)).await?;
            let lost = match options.ending {
                Ending::Land => None,
                Ending::CompanionLost => {
                    tracing::info!("the companion stops in GUIDED: GUID_TIMEOUT's turn");
                    if let Some(running) = bridge.take() {
                        stopped_report = Some(running.stop().await);
                    }
                    let (stopped_at_s, height) = (pilot.time_ms as f64 * 1e-3, pilot.altitude_m);
                    let (mut drift, mut hold, mut guided) = (0.0f32, 0.0f32, true);
                    let mut levelled_height = height;
                    for half_second in 1..=16 {
                        pilot.wait_sim(0.5, wall(0.5)).await?;
                        let h = pilot.altitude_m;
                        match half_second {
                            ..=7 => drift = drift.max((h - height).abs()),
                            8 => levelled_height = h,
                            _ => hold = hold.max((h - levelled_height).abs()),
                        }
                        guided &= pilot.armed && pilot.custom_mode == GUIDED;
                    }
                    Some((stopped_at_s, f64::from(drift), f64::from(hold), guided))
                }
            };
            tracing::info!("pilot: LAND (the bridge goes passive)");
            pilot.set_mode(LAND, "LAND").await?;
            pilot
                .until("landed and disarmed", wall(60.0), |p| p.landed && !p.armed)
                .await?;
            Ok::<_, DemoError>(lost)
        }
        .await;
        let bridge_report = match (bridge, stopped_report) {
            (Some(running), _) => running.stop().await?,
            (None, Some(report)) => report?,
            (None, None) => unreachable!("the bridge is stopped once, and its report kept"),
        };
        let lost = flown?;
        Ok::<_, DemoError>((
            hover_thrust,
            mot_thst_hover,
            max_thrust_n,
            clock_offset_s,
            bridge_report,
            lost,
        ))
    }
    .await;
    // The firmware acts on SIGTERM in its main loop, which waits on the physics: stop it first.
    tokio::task::block_in_place(|| fw.stop(Duration::from_secs(3)));
    let physics_report = physics.stop()?;
    if let Some(live) = live_view {
        if let Err(e) = live.close() {
            tracing::warn!("live view: {e}");
        }
    }
    let (hover_thrust, mot_thst_hover, calibrated_max_thrust_n, clock_offset_s, bridge, lost) =
        flight?;
    let (force_origin_s, figures) = measure_pushed_flight(
        &options.out,
        options.fly_s,
        physics_report.force_profile_origin_s,
        &yardstick,
    )?;
    if figures.engaged_at_s > force_origin_s {
        return Err(DemoError::Flight(format!(
            "the bridge engaged at {:.2} s, after the pushes started at {force_origin_s:.2} s",
            figures.engaged_at_s
        )));
    }
    let attitude = match super::attitude::compare(&options.out, clock_offset_s, None) {
        Ok(c) => Some(c),
        Err(e) => {
            tracing::warn!("attitude comparison: {e}");
            None
        }
    };
    let companion_lost = match lost {
        Some((
            stopped_at_s,
            drift_before_level_m,
            height_change_after_level_m,
            stayed_in_guided,
        )) => {
            let truth = crate::output::read_state_csv(&options.out.join("sitl/state.csv"))?;
            let after = stopped_at_s - clock_offset_s + 8.0;
            let row = truth
                .iter()
                .find(|r| r.t >= after)
                .ok_or_else(|| DemoError::Flight("no truth after the companion was lost".into()))?;
            let tilt =
                (row.attitude() * slungload_sitl::Vec3::z()).angle(&slungload_sitl::Vec3::z());
            Some(CompanionLost {
                stopped_at_s,
                drift_before_level_m,
                height_change_after_level_m,
                stayed_in_guided,
                tilt_after_deg: tilt.to_degrees(),
            })
        }
        None => None,
    };
    let summary = FirmwareDemoSummary {
        companion_lost,
        attitude,
        engaged_at_s: figures.engaged_at_s,
        force_origin_s,
        tracking_rms_m: figures.tracking_rms_m,
        estimate_tracking_rms_m: figures.estimate_tracking_rms_m,
        reference_offset_rms_m: figures.reference_offset_rms_m,
        setpoint_steps: figures.setpoint_steps,
        vehicle_estimate: figures.vehicle_estimate,
        holds: figures.holds,
        hover_thrust,
        mot_thst_hover,
        calibrated_max_thrust_n,
        clock_offset_s,
        wall_time_s: started.elapsed().as_secs_f64(),
        bridge,
        physics: physics_report,
    };
    std::fs::write(
        options.out.join("summary.json"),
        serde_json::to_string_pretty(&summary).unwrap_or_default(),
    )?;
    Ok(summary)
}
