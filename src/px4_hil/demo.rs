//! `slungload demo --autopilot px4-sitl`: the bridge flies the real PX4 SITL firmware, which flies
//! our plant through MAVLink HIL in lockstep.
//!
//! Links, as on a vehicle: the pilot (a GCS) on PX4's GCS link (it listens on UDP 18570 and answers
//! whoever sent), the bridge on PX4's onboard link (PX4 sends to UDP 14540, where the bridge
//! listens, as MAVSDK does), and the load tracker on a UDP link of its own to the bridge's
//! `load_link`. Ports move by the instance; the demo takes the first instance whose ports are free.
//!
//! The flight: arm (PX4 refuses until its EKF has settled), take off in PX4's own AUTO.TAKEOFF to
//! 5 m, hover in AUTO.LOITER while the hover thrust is measured from PX4's own command
//! (ATTITUDE_TARGET thrust), start the bridge with its thrust curve calibrated from that, let it
//! stream, switch to OFFBOARD, start the pushes, fly the paper scenario; then the [`Ending`].

use super::shoves::{shove_the_load, ShoveEvents, Shoved};
use super::tracker_loss::{spoil_the_load_state, LossEvents};
pub use super::tracker_loss::{LoadFault, TrackerLost};
use super::{firmware, Px4Error, GCS_PORT, ONBOARD_PORT, ONBOARD_REMOTE_PORT, SIMULATOR_PORT};
use crate::bridge::BridgeReport;
use crate::demo::{
    free_udp_port, measure_clock_offset, measure_hover, measure_pushed_flight, DemoError, Pilot,
    PilotLink, Yardstick,
};
use crate::lockstep::{Airframe, PhysicsReport};
use crate::sitl_server::config::ForceStart;
use crate::summary::HoldFigures;
use crate::wire::modes::px4 as modes;
use crate::wire::{dialect::*, MavMessage};
use serde::Serialize;
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// How to run the PX4 demo.
#[derive(Debug, Clone)]
pub struct Px4DemoOptions {
    /// The firmware folder (bin/px4, etc/).
    pub firmware: PathBuf,
    /// The most sim seconds per wall second; lockstep runs as fast as all sides go below it.
    pub speedup: f64,
    /// Output directory.
    pub out: PathBuf,
    /// Seconds of sim time the bridge flies the scenario after the pushes start.
    pub fly_s: f64,
    /// How the bridge's flight ends.
    pub ending: Ending,
    /// MAVLink 2 signing for the bridge: it signs its setpoints to PX4, and the pilot's tuning
    /// through PX4's forwarding is sent unsigned first (the bridge must refuse it), then signed
    /// with the bridge's key (PX4 forwards the signed flag without the signature, so the bridge
    /// drops that too: docs/px4.md, "Signing through PX4").
    pub signing: Option<crate::bridge::config::Signing>,
    /// The load tracker stamps on a clock of its own, this far ahead of PX4's, s (a motion-capture
    /// PC): it answers TIMESYNC on it, and the bridge runs with `load_clock = "own"`. `None`: it
    /// stamps on PX4's clock.
    pub tracker_own_clock_s: Option<f64>,
    /// What flies: the airframe and its sensors, the bridge's config, where it runs, the live view.
    pub flight: crate::demo::Flight,
}

/// How the bridge's flight ends.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Ending {
    /// The pilot hands back (AUTO.LOITER: the bridge goes passive at once) and lands.
    HandBack,
    /// The load's state goes bad in OFFBOARD: the bridge holds, then stops streaming, and PX4's own
    /// failsafe takes over. The state comes back; the bridge must not fly again until the operator
    /// re-arms it (MAV_CMD_USER_2). Then the pilot lands.
    LoadFault(LoadFault),
    /// The load is lifted until its cable goes slack, then shoved beyond the force estimate's
    /// bound, in OFFBOARD ([`super::shoves`]); then the pilot hands back and lands.
    Shoved,
}

/// The figures of the flight on PX4.
#[derive(Debug, Clone, Serialize)]
pub struct Px4DemoSummary {
    /// When the bridge first flew engaged (PX4's clock), s.
    pub engaged_at_s: f64,
    /// When the scenario's pushes started (physics time), s.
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
    /// The hover thrust PX4 commanded in AUTO.LOITER with the load: mean ATTITUDE_TARGET thrust.
    pub hover_thrust: f64,
    /// PX4's MPC_THR_HOVER then.
    pub mpc_thr_hover: f64,
    /// The bridge's thrust curve from it: (m_V + m_L) g / hover, N at full thrust.
    pub calibrated_max_thrust_n: f64,
    /// PX4's clock minus the physics time, s (zero: PX4's clock is the HIL_SENSOR time).
    pub clock_offset_s: f64,
    /// SL_ADM_K as the bridge reported it to the pilot through PX4's forwarding of the GCS link,
    /// after the pilot set it there (signed, with signing on).
    pub tuned_over_px4: Option<f32>,
    /// With signing on: what the bridge answered to the pilot's unsigned PARAM_SET through PX4
    /// (`Some(None)`: nothing, as it must).
    pub unsigned_tuning_answered: Option<Option<f32>>,
    /// ATTITUDE_TARGETs PX4 reported to the pilot, and those with a non-finite or non-unit
    /// quaternion or a thrust outside 0..1.
    pub attitude_targets: u64,
    pub bad_attitude_targets: u64,
    /// PX4's mode changes, (PX4's clock s, mode).
    pub px4_modes: Vec<(f64, String)>,
    /// Every STATUSTEXT the pilot saw on PX4's GCS link, PX4's and the bridge's (forwarded by
    /// PX4): (PX4's clock when it came, s; text).
    pub statustexts: Vec<(f64, String)>,
    /// Wall time of the whole run, s.
    pub wall_time_s: f64,
    /// Attitude tracking of PX4 against our SITL's autopilot model, same setpoints.
    pub attitude: Option<crate::ardupilot_json::attitude::AttitudeComparison>,
    /// The bridge's report.
    pub bridge: BridgeReport,
    /// The physics' report (steps, real-time factor, companion waits).
    pub physics: PhysicsReport,
    /// With [`Ending::LoadFault`]: what happened.
    pub tracker_lost: Option<TrackerLost>,
    /// With [`Ending::Shoved`]: what happened.
    pub shoved: Option<Shoved>,
}

/// The first instance whose PX4 ports (TCP 4560, UDP 18570, 14580 and 14540, + i) are free.
fn free_instance() -> Result<u16, DemoError> {
    (0..10u16)
        .find(|i| {
            TcpListener::bind(("127.0.0.1", SIMULATOR_PORT + i)).is_ok()
                && [GCS_PORT, ONBOARD_PORT, ONBOARD_REMOTE_PORT]
                    .iter()
                    .all(|p| UdpSocket::bind(("127.0.0.1", p + i)).is_ok())
        })
        .ok_or_else(|| DemoError::Flight("no free PX4 instance (ports 4560+i, 18570+i)".into()))
}

/// Runs the demo flight on PX4; writes `out/sitl/state.csv` (truth), `out/bridge/*.csv`,
/// `out/px4.log` (PX4's console), the plots and `out/summary.json`.
pub async fn run(options: Px4DemoOptions) -> Result<Px4DemoSummary, DemoError> {
    let started = Instant::now();
    let (mut sitl, mut bridge_config) =
        (options.flight.sitl.clone(), options.flight.bridge.clone());
    if options.ending == Ending::Shoved {
        bridge_config.failsafe.max_force_estimate_n = super::shoves::FREEZE_BOUND_N;
    }
    let max_force_estimate_n = bridge_config.failsafe.max_force_estimate_n;
    sitl.instance = free_instance()?;
    sitl.external_force_start = ForceStart::External;
    sitl.log_dir = Some(options.out.join("sitl"));
    sitl.speedup = options.speedup;
    let instance = sitl.instance;
    let system = sitl.system_id();
    let home_altitude_m = sitl.home.altitude_m;
    let yardstick = Yardstick::of(&sitl, &bridge_config)?;
    let scenario = &yardstick.scenario;
    let tracker_port = free_udp_port()?;
    let mut physics_options = super::physics_options(sitl.clone(), scenario);
    physics_options.tracker_to = SocketAddr::from(([127, 0, 0, 1], tracker_port));
    physics_options.tracker_bind = SocketAddr::from(([127, 0, 0, 1], 0));
    let (view, live_view) = crate::demo::flight_view(&options.flight).await?;
    physics_options.view = live_view.is_some().then(|| view.clone());
    let firmware_options = firmware::FirmwareOptions {
        folder: options.firmware.clone(),
        instance,
        parameters: firmware::parameters(&Airframe::of(&physics_options, scenario), false),
        console_log: Some(options.out.join("px4.log")),
        keep_folder: None,
    };
    let physics = super::start_physics(physics_options)?;
    let fw = firmware::start(&firmware_options).map_err(Px4Error::from)?;
    let wall = |sim_s: f64| Duration::from_secs_f64(20.0 + 2.0 * sim_s);

    let flight = async {
        let socket = tokio::net::UdpSocket::bind("127.0.0.1:0").await?;
        let gcs = SocketAddr::from(([127, 0, 0, 1], GCS_PORT + instance));
        let mut pilot = Pilot::new(PilotLink::Udp(socket, gcs));
        pilot.target_system = system;
        // PX4 opens its links once its startup script has run: say hello until it answers.
        let deadline = Instant::now() + wall(10.0);
        while pilot.heartbeats == 0 {
            if Instant::now() > deadline {
                return Err(DemoError::Flight("PX4 never sent a heartbeat".into()));
            }
            pilot.hello().await?;
            let _ = pilot
                .until("PX4's heartbeat", Duration::from_millis(500), |p| {
                    p.heartbeats > 0
                })
                .await;
        }
        pilot
            .until("PX4's clock", wall(5.0), |p| p.time_ms > 1000)
            .await?;
        let clock_offset_s = measure_clock_offset(&mut pilot, &physics, wall(1.0)).await?;
        physics.set_clock_offset_s(clock_offset_s + options.tracker_own_clock_s.unwrap_or(0.0));
        tracing::info!(
            clock_offset_s,
            "pilot: PX4's clock minus the physics time (TIMESYNC)"
        );
        pilot.arm_when_ready(wall(60.0)).await?;
        tracing::info!(
            t = pilot.time_ms as f64 * 1e-3,
            "pilot: armed; AUTO.TAKEOFF to 5 m"
        );
        // Latitude, longitude and yaw NaN: here, as it is. (0 would be a place: 0 N, 0 E.)
        let nan = f32::NAN;
        let takeoff = [0.0, 0.0, 0.0, nan, nan, nan, (home_altitude_m + 5.0) as f32];
        pilot
            .require(MavCmd::MAV_CMD_NAV_TAKEOFF, takeoff, "takeoff")
            .await?;
        pilot
            .until("5 m in AUTO.LOITER", wall(30.0), |p| {
                p.altitude_m > 4.5 && p.custom_mode == modes::HOLD
            })
            .await?;
        tracing::info!(
            t = pilot.time_ms as f64 * 1e-3,
            "pilot: hovering in AUTO.LOITER to measure the hover thrust"
        );
        let (hover_thrust, mpc_thr_hover) =
            measure_hover(&mut pilot, "MPC_THR_HOVER", wall(15.0)).await?;
        let system_params = scenario.controller.system;
        let max_thrust_n =
            system_params.total_mass_kg() * system_params.gravity_mps2 / hover_thrust;
        tracing::info!(
            hover_thrust,
            mpc_thr_hover,
            max_thrust_n,
            "pilot: the bridge's thrust curve from PX4's hover thrust"
        );

        let bridge_component = bridge_config.component_id;
        let mut bridge_config = crate::demo::firmware_bridge(
            bridge_config,
            format!("udpin:127.0.0.1:{}", ONBOARD_REMOTE_PORT + instance),
            tracker_port,
            &options.out,
            max_thrust_n,
        );
        bridge_config.autopilot_system = system;
        bridge_config.signing = options.signing.clone();
        if options.tracker_own_clock_s.is_some() {
            bridge_config.load_clock = crate::bridge::config::LoadClock::Own;
        }
        let bridge = options
            .flight
            .start_bridge(bridge_config, view.clone(), &options.out)?;
        let flown = async {
            // PX4 takes OFFBOARD only once the stream has run (more than 1 s at 2 Hz or faster).
            pilot.wait_sim(3.0, wall(3.0)).await?;
            tracing::info!(t = pilot.time_ms as f64 * 1e-3, "pilot: OFFBOARD");
            enter_offboard(&mut pilot, &wall).await?;
            physics.start_force_profile();
            tracing::info!(t = pilot.time_ms as f64 * 1e-3, "pilot: the pushes start");
            // Tuning through PX4: the pilot sets a bridge parameter on PX4's GCS link, PX4 forwards
            // it to its onboard link, and the bridge's answer comes back the same way.
            pilot.params.remove("SL_ADM_K");
            let stiffness = scenario.controller.admittance.stiffness_npm[0] as f32;
            let set_stiffness = |value: f32| {
                MavMessage::PARAM_SET(PARAM_SET_DATA {
                    param_value: value,
                    target_system: system,
                    target_component: bridge_component,
                    param_id: "SL_ADM_K".into(),
                    param_type: MavParamType::MAV_PARAM_TYPE_REAL32,
                })
            };
            let mut unsigned_answered = None;
            if let Some(key) = &options.signing {
                // Unsigned, with signing on: the bridge must refuse it, and say nothing.
                pilot.send(&set_stiffness(stiffness + 1.0)).await?;
                pilot.wait_sim(1.0, wall(1.0)).await?;
                unsigned_answered = Some(pilot.params.remove("SL_ADM_K"));
                // Then signed with the bridge's key; PX4 itself has none, and the pilot's other
                // messages to it stay unsigned.
                let key = key.key().map_err(DemoError::Config)?;
                let link_id = 7;
                pilot.signing = Some(mavlink::SigningData::from_config(
                    mavlink::SigningConfig::new(key, link_id, true, false),
                ));
            }
            pilot.send(&set_stiffness(stiffness)).await?;
            pilot.signing = None;
            // 2 s of sim time for the answer: a refused or lost one must not hold the flight.
            let asked_ms = pilot.time_ms;
            let _ = pilot
                .until("SL_ADM_K through PX4", wall(2.0), |p| {
                    p.params.contains_key("SL_ADM_K") || p.time_ms > asked_ms + 2000
                })
                .await;
            let tuned = pilot.params.get("SL_ADM_K").copied();
            // A position target for the load through PX4's forwarding: this flight's reference is
            // the scenario, so the bridge must refuse it (and count it), and fly on.
            pilot
                .send(&MavMessage::SET_POSITION_TARGET_LOCAL_NED(
                    SET_POSITION_TARGET_LOCAL_NED_DATA {
                        target_system: system,
                        target_component: bridge_component,
                        coordinate_frame: MavFrame::MAV_FRAME_LOCAL_OFFSET_NED,
                        x: 0.5,
                        type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                            | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
                        ..Default::default()
                    },
                ))
                .await?;
            // A faulty tracker's NaN sample: the bridge must drop it; PX4 must never see it.
            pilot.wait_sim(8.0, wall(8.0)).await?;
            physics.send_nan_load_sample();
            pilot
                .wait_sim(options.fly_s - 8.0, wall(options.fly_s))
                .await?;
            let (mut lost, mut shoves) = (None, None);
            match options.ending {
                Ending::HandBack => {}
                Ending::LoadFault(fault) => {
                    lost = Some(
                        spoil_the_load_state(&mut pilot, &physics, fault, bridge_component, wall)
                            .await?,
                    )
                }
                Ending::Shoved => shoves = Some(shove_the_load(&mut pilot, &physics, wall).await?),
            }
            if pilot.custom_mode == modes::OFFBOARD {
                tracing::info!("pilot: hand back (AUTO.LOITER: the bridge goes passive)");
                pilot
                    .require(
                        MavCmd::MAV_CMD_DO_SET_MODE,
                        modes::set_mode_params(modes::HOLD),
                        "hand back",
                    )
                    .await?;
                pilot.wait_sim(2.0, wall(2.0)).await?;
            }
            tracing::info!("pilot: land");
            pilot
                .require(
                    MavCmd::MAV_CMD_NAV_LAND,
                    [0.0, 0.0, 0.0, nan, nan, nan, nan],
                    "land",
                )
                .await?;
            pilot
                .until("landed and disarmed", wall(60.0), |p| p.landed && !p.armed)
                .await?;
            Ok::<_, DemoError>((tuned, lost, shoves, unsigned_answered))
        }
        .await;
        let bridge_report = bridge.stop().await?;
        let (tuned, lost, shoves, unsigned_answered) = flown?;
        let px4_modes = pilot
            .mode_changes
            .iter()
            .map(|&(t, m)| (f64::from(t) * 1e-3, modes::name(m)))
            .collect();
        Ok::<_, DemoError>(FlightOutcome {
            hover_thrust,
            mpc_thr_hover,
            max_thrust_n,
            clock_offset_s,
            bridge: bridge_report,
            tuned,
            unsigned_answered,
            lost,
            shoves,
            px4_modes,
            statustexts: pilot
                .statustexts
                .iter()
                .map(|(ms, text)| (f64::from(*ms) * 1e-3, text.clone()))
                .collect(),
            attitude_targets: pilot.attitude_targets,
            bad_attitude_targets: pilot.bad_attitude_targets,
        })
    }
    .await;
    // PX4 stops on its lockstep clock: the physics answers until it has gone.
    physics.firmware_stopping();
    tokio::task::block_in_place(|| fw.stop(Duration::from_secs(5)));
    let physics_report = physics.stop()?;
    if let Some(live) = live_view {
        if let Err(e) = live.close() {
            tracing::warn!("live view: {e}");
        }
    }
    let flight = flight?;
    let (force_origin_s, figures) = measure_pushed_flight(
        &options.out,
        options.fly_s,
        physics_report.force_profile_origin_s,
        &yardstick,
    )?;
    let attitude =
        match crate::ardupilot_json::attitude::compare(&options.out, flight.clock_offset_s, None) {
            Ok(c) => Some(c),
            Err(e) => {
                tracing::warn!("attitude comparison: {e}");
                None
            }
        };
    let tracker_lost = match flight.lost {
        Some(events) => Some(events.measure(&options.out)?),
        None => None,
    };
    let shoved = match flight.shoves {
        Some(events) => {
            Some(events.measure(&options.out, max_force_estimate_n, flight.clock_offset_s)?)
        }
        None => None,
    };
    let summary = Px4DemoSummary {
        engaged_at_s: figures.engaged_at_s,
        force_origin_s,
        tracking_rms_m: figures.tracking_rms_m,
        estimate_tracking_rms_m: figures.estimate_tracking_rms_m,
        reference_offset_rms_m: figures.reference_offset_rms_m,
        setpoint_steps: figures.setpoint_steps,
        vehicle_estimate: figures.vehicle_estimate,
        holds: figures.holds,
        hover_thrust: flight.hover_thrust,
        mpc_thr_hover: flight.mpc_thr_hover,
        calibrated_max_thrust_n: flight.max_thrust_n,
        clock_offset_s: flight.clock_offset_s,
        tuned_over_px4: flight.tuned,
        unsigned_tuning_answered: flight.unsigned_answered,
        attitude_targets: flight.attitude_targets,
        bad_attitude_targets: flight.bad_attitude_targets,
        px4_modes: flight.px4_modes,
        statustexts: flight.statustexts,
        wall_time_s: started.elapsed().as_secs_f64(),
        attitude,
        bridge: flight.bridge,
        physics: physics_report,
        tracker_lost,
        shoved,
    };
    std::fs::write(
        options.out.join("summary.json"),
        serde_json::to_string_pretty(&summary).unwrap_or_default(),
    )?;
    Ok(summary)
}

/// What the flight gave, before it is measured.
struct FlightOutcome {
    hover_thrust: f64,
    mpc_thr_hover: f64,
    max_thrust_n: f64,
    clock_offset_s: f64,
    bridge: BridgeReport,
    tuned: Option<f32>,
    unsigned_answered: Option<Option<f32>>,
    lost: Option<LossEvents>,
    shoves: Option<ShoveEvents>,
    px4_modes: Vec<(f64, String)>,
    statustexts: Vec<(f64, String)>,
    attitude_targets: u64,
    bad_attitude_targets: u64,
}

/// Asks PX4 for OFFBOARD, and again each second of sim time while it stays out, for at most 10 s:
/// PX4 accepts the command but stays out of OFFBOARD until the bridge's stream has run for a while,
/// and a bridge still synchronizing a load tracker's clock sends no setpoints yet.
async fn enter_offboard(
    pilot: &mut Pilot,
    wall: &impl Fn(f64) -> Duration,
) -> Result<(), DemoError> {
    let give_up_ms = pilot.time_ms + 10_000;
    while pilot.custom_mode != modes::OFFBOARD {
        if pilot.time_ms > give_up_ms {
            return Err(DemoError::Flight("PX4 never took OFFBOARD".into()));
        }
        let _ = pilot
            .command(
                MavCmd::MAV_CMD_DO_SET_MODE,
                modes::set_mode_params(modes::OFFBOARD),
            )
            .await?;
        let asked_ms = pilot.time_ms;
        let _ = pilot
            .until("OFFBOARD", wall(1.0), |p| {
                p.custom_mode == modes::OFFBOARD || p.time_ms > asked_ms + 1000
            })
            .await;
    }
    Ok(())
}
