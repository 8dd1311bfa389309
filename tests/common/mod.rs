//! A MAVLink client on the `mavlink` crate, as a companion or a GCS would be, for the SITL tests.
#![allow(dead_code)]

use slungload::sitl_server::{self, Counters, SitlConfig, SitlReport};
use slungload::wire::{self, dialect::*, MavMessage};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::net::UdpSocket;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// A SITL running in this process on free loopback ports.
pub struct Sitl {
    pub gcs: SocketAddr,
    pub offboard: SocketAddr,
    pub counters: Arc<Counters>,
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<Result<SitlReport, sitl_server::SitlError>>,
}

impl Sitl {
    /// Starts the SITL with `edit` applied to the built-in config (loopback, port 0, no remotes).
    pub async fn start(edit: impl FnOnce(&mut SitlConfig)) -> Sitl {
        let mut config = SitlConfig::load(None).unwrap().on_loopback();
        config.speedup = 10.0;
        edit(&mut config);
        let links = sitl_server::bind(&config).await.unwrap();
        let (gcs, offboard) = links.local_addrs();
        let counters = Arc::new(Counters::default());
        let (tx, rx) = oneshot::channel::<()>();
        let c = counters.clone();
        let task = tokio::spawn(async move {
            sitl_server::run(config, links, c, async {
                let _ = rx.await;
            })
            .await
        });
        Sitl {
            gcs,
            offboard,
            counters,
            stop: Some(tx),
            task,
        }
    }

    /// Stops it and returns its report.
    pub async fn stop(mut self) -> SitlReport {
        let _ = self.stop.take().unwrap().send(());
        self.task.await.unwrap().unwrap()
    }
}

/// What the client has heard.
#[derive(Debug, Default, Clone)]
pub struct Heard {
    pub heartbeat: Option<HEARTBEAT_DATA>,
    /// The system id of the autopilot whose heartbeat was heard last.
    pub system_id: Option<u8>,
    pub acks: Vec<COMMAND_ACK_DATA>,
    pub texts: Vec<(u32, String)>,
    pub time_boot_ms: u32,
    pub position: Option<LOCAL_POSITION_NED_DATA>,
    pub landed: Option<MavLandedState>,
    pub load_odometry: Vec<(u8, ODOMETRY_DATA)>,
    pub params: Vec<PARAM_VALUE_DATA>,
    pub home: Option<HOME_POSITION_DATA>,
    pub timesync: Option<TIMESYNC_DATA>,
    pub attitude_times: Vec<u32>,
    pub roll_rad: f32,
}

pub struct Client {
    pub socket: UdpSocket,
    pub peer: SocketAddr,
    pub heard: Heard,
    sequence: u8,
    pub system_id: u8,
    pub component_id: u8,
}

impl Client {
    pub async fn connect(peer: SocketAddr) -> Client {
        let socket = UdpSocket::bind("127.0.0.1:0").await.unwrap();
        let mut c = Client {
            socket,
            peer,
            heard: Heard::default(),
            sequence: 0,
            system_id: 255,
            component_id: 190,
        };
        c.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            mavtype: MavType::MAV_TYPE_GCS,
            autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
            mavlink_version: 3,
            ..Default::default()
        }))
        .await;
        c
    }

    pub async fn send(&mut self, m: &MavMessage) {
        self.sequence = self.sequence.wrapping_add(1);
        let bytes = wire::encode(
            &wire::header(self.system_id, self.component_id, self.sequence),
            m,
        );
        self.socket.send_to(&bytes, self.peer).await.unwrap();
    }

    pub async fn send_raw(&mut self, bytes: &[u8]) {
        self.socket.send_to(bytes, self.peer).await.unwrap();
    }

    /// Reads whatever arrives for up to `wait`, updating `heard`.
    pub async fn pump(&mut self, wait: Duration) {
        let mut buf = vec![0u8; 65536];
        if let Ok(Ok((n, _))) = tokio::time::timeout(wait, self.socket.recv_from(&mut buf)).await {
            for frame in wire::decode(&buf[..n]).frames {
                let from = (frame.header.system_id as u8, frame.header.component_id);
                match frame.message {
                    MavMessage::HEARTBEAT(h) if from.1 == 1 => {
                        self.heard.heartbeat = Some(h);
                        self.heard.system_id = Some(from.0);
                    }
                    MavMessage::COMMAND_ACK(a) => self.heard.acks.push(a),
                    MavMessage::STATUSTEXT(t) => {
                        let text = slungload::wire::text(&t.text);
                        self.heard.texts.push((self.heard.time_boot_ms, text));
                    }
                    MavMessage::ATTITUDE(a) => {
                        self.heard.time_boot_ms = a.time_boot_ms;
                        self.heard.roll_rad = a.roll;
                        self.heard.attitude_times.push(a.time_boot_ms);
                    }
                    MavMessage::LOCAL_POSITION_NED(p) => self.heard.position = Some(p),
                    MavMessage::EXTENDED_SYS_STATE(s) => self.heard.landed = Some(s.landed_state),
                    MavMessage::ODOMETRY(o) if from.1 != 1 => {
                        self.heard.load_odometry.push((from.1, o))
                    }
                    MavMessage::PARAM_VALUE(p) => self.heard.params.push(p),
                    MavMessage::HOME_POSITION(h) => self.heard.home = Some(h),
                    MavMessage::TIMESYNC(t) => self.heard.timesync = Some(t),
                    _ => {}
                }
            }
        }
    }

    /// Pumps until `done(heard)` or `limit` of wall time; panics with `what` on time-out.
    pub async fn until(
        &mut self,
        what: &str,
        limit: Duration,
        mut done: impl FnMut(&Heard) -> bool,
    ) {
        let deadline = tokio::time::Instant::now() + limit;
        while !done(&self.heard) {
            assert!(
                tokio::time::Instant::now() < deadline,
                "timed out waiting for {what}; heard {:?}",
                self.summary()
            );
            self.pump(Duration::from_millis(20)).await;
        }
    }

    fn summary(&self) -> String {
        format!(
            "t={} ms, hb={:?}, last acks={:?}, texts={:?}, pos={:?}",
            self.heard.time_boot_ms,
            self.heard
                .heartbeat
                .as_ref()
                .map(|h| (h.custom_mode, h.base_mode)),
            self.heard
                .acks
                .iter()
                .rev()
                .take(3)
                .map(|a| (a.command, a.result))
                .collect::<Vec<_>>(),
            self.heard.texts.iter().rev().take(3).collect::<Vec<_>>(),
            self.heard.position.as_ref().map(|p| (p.x, p.y, p.z))
        )
    }

    /// Sends a COMMAND_LONG to (1, component) and waits for its ack.
    pub async fn command(&mut self, component: u8, command: MavCmd, params: [f32; 7]) -> MavResult {
        let before = self.heard.acks.len();
        self.send(&wire::command_long(1, component, command, params))
            .await;
        self.until(
            &format!("ack of {command:?}"),
            Duration::from_secs(5),
            |h| h.acks[before..].iter().any(|a| a.command == command),
        )
        .await;
        self.heard.acks[before..]
            .iter()
            .find(|a| a.command == command)
            .unwrap()
            .result
    }

    /// A level attitude setpoint at normalized `thrust`.
    pub fn level_setpoint(thrust: f32, time_boot_ms: u32) -> MavMessage {
        MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            time_boot_ms,
            q: [1.0, 0.0, 0.0, 0.0],
            thrust,
            target_system: 1,
            target_component: 1,
            type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
                | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
            ..Default::default()
        })
    }

    /// Streams level setpoints every `period_ms` of sim time until `done` (or `limit`).
    pub async fn stream_until(
        &mut self,
        thrust: f32,
        period_ms: u32,
        limit: Duration,
        mut done: impl FnMut(&Heard) -> bool,
    ) {
        let deadline = tokio::time::Instant::now() + limit;
        let mut last_sent = 0u32;
        while !done(&self.heard) {
            assert!(
                tokio::time::Instant::now() < deadline,
                "timed out while streaming; {}",
                self.summary()
            );
            if self.heard.time_boot_ms >= last_sent + period_ms {
                last_sent = self.heard.time_boot_ms;
                let m = Client::level_setpoint(thrust, last_sent);
                self.send(&m).await;
            }
            self.pump(Duration::from_millis(5)).await;
        }
    }

    pub fn altitude_m(&self) -> f32 {
        self.heard.position.as_ref().map_or(0.0, |p| -p.z)
    }

    pub fn armed(&self) -> bool {
        self.heard.heartbeat.as_ref().is_some_and(|h| {
            h.base_mode
                .contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED)
        })
    }

    pub fn custom_mode(&self) -> Option<u32> {
        self.heard.heartbeat.as_ref().map(|h| h.custom_mode)
    }
}

/// Hover thrust, normalized, for the paper's 2 kg vehicle with its 1 kg load on a 60 N linear curve.
pub const HOVER_THRUST: f32 = (3.0 * 9.80665 / 60.0) as f32;

/// Threads that spin on the CPU until dropped: a machine loaded as by a compile running beside.
pub struct BusyLoops {
    stop: Arc<std::sync::atomic::AtomicBool>,
    threads: Vec<std::thread::JoinHandle<u64>>,
}

impl BusyLoops {
    /// `n` busy loops.
    pub fn start(n: usize) -> Self {
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let threads = (0..n)
            .map(|_| {
                let stop = stop.clone();
                std::thread::spawn(move || {
                    let mut spins = 0u64;
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        spins = std::hint::black_box(spins.wrapping_add(1));
                    }
                    spins
                })
            })
            .collect();
        Self { stop, threads }
    }
}

impl Drop for BusyLoops {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// One line on a firmware flight, for the test's output: its figures and how the lockstep ran.
pub fn describe_firmware_flight(
    name: &str,
    tracking_rms_m: f64,
    holds: &[slungload::summary::HoldFigures],
    hover_thrust: f64,
    physics: &slungload::lockstep::PhysicsReport,
    wall_s: f64,
) {
    let holds: Vec<_> = holds
        .iter()
        .map(|h| (h.estimation_error_n, h.compliance_error_ratio))
        .collect();
    eprintln!(
        "{name}: tracking {tracking_rms_m:.4} m, holds {holds:?}, hover thrust {hover_thrust:.4}, RTF {:.1}, {} missed and {} unanswered of {} frames (slowest answer {:.1} ms), {} companion waits ({:.2} s), {wall_s:.1} s wall",
        physics.real_time_factor,
        physics.missed_frames,
        physics.unanswered_frames,
        physics.steps,
        physics.slowest_answer_s * 1e3,
        physics.companion_waits,
        physics.companion_wait_s,
    );
}

/// The paper's figures on a real firmware, with the bounds issue #5 gave the ArduCopter flight:
/// tracking within 2x the control core's bound (0.10 m), estimation (0.2 N) and compliance (10 %)
/// within 1.5x, and the load yielding to each push.
pub fn assert_firmware_paper_flight(
    tracking_rms_m: f64,
    holds: &[slungload::summary::HoldFigures],
) {
    assert!(
        tracking_rms_m <= 2.0 * 0.10,
        "tracking RMS {tracking_rms_m} m"
    );
    assert_eq!(holds.len(), 2);
    for h in holds {
        assert!(
            h.compliance_error_ratio <= 1.5 * 0.10,
            "compliance off by {}",
            h.compliance_error_ratio
        );
        let e = h.estimation_error_n.unwrap();
        assert!(e <= 1.5 * 0.2, "estimation error {e} N");
        assert!(h.load_displacement_m > 0.35, "the load yields");
    }
}

/// config/windy_hover.toml with a steady wind, no turbulence: a scenario file of its own.
pub fn steady_wind_scenario() -> tempfile::NamedTempFile {
    let text = std::fs::read_to_string("config/windy_hover.toml").unwrap();
    let steady = text.replace("turbulence = \"light\"", "turbulence = \"none\"");
    assert_ne!(steady, text, "windy_hover.toml has turbulence to take out");
    let mut file = tempfile::Builder::new().suffix(".toml").tempfile().unwrap();
    std::io::Write::write_all(&mut file, steady.as_bytes()).unwrap();
    file
}

/// The steady-wind flight's bounds on either firmware. Unlearnt, the admittance would yield to the
/// wind's drag as to a push, by drag over stiffness (`check`'s figure: 1.15 N / 4 N/m = 0.29 m);
/// learnt, the load's RMS offset from p_ref must be at most a third of that, and its tracking
/// within the paper's 0.10 m. `stiffness_npm` is the flight's horizontal admittance stiffness.
pub fn assert_holds_in_steady_wind(
    reference_offset_rms_m: f64,
    tracking_rms_m: f64,
    stiffness_npm: f64,
) {
    use slungload::bridge::check::{
        steady_wind_drag_n, WIND_FIGURE_AIR_DENSITY_KGPM3, WIND_FIGURE_DRAG_AREA_M2,
        WIND_FIGURE_SPEED_MPS,
    };
    let unlearnt_yield_m = steady_wind_drag_n(
        WIND_FIGURE_SPEED_MPS,
        WIND_FIGURE_DRAG_AREA_M2,
        WIND_FIGURE_AIR_DENSITY_KGPM3,
    ) / stiffness_npm;
    assert!(
        reference_offset_rms_m < unlearnt_yield_m / 3.0,
        "the load {reference_offset_rms_m} m RMS from p_ref, against {unlearnt_yield_m} m unlearnt"
    );
    assert!(tracking_rms_m < 0.10, "tracking {tracking_rms_m} m");
}

/// The outdoor flight's bounds, as docs/own-airframe.md states them: tracking in the EKF's frame
/// within 1.5 x 0.06 m, each push's estimate within 1.5 x 0.2 N and compliance within 1.5 x 10 %,
/// the setpoints' steps within `[attitude deg, thrust N]` (twice the motion-capture flight's on the
/// same firmware), and no hold while engaged.
///
/// The estimate is held to its bound less the force that the EKF's tilt error puts into it
/// (`T (r3_EKF - r3_true)`, from the truth; EKF2's tilt error of 0.3-0.4 degrees outdoors is
/// 0.15-0.21 N at push 2): that force is one no estimator on the EKF's state can tell from a push,
/// as the EKF's position error is one no controller can see.
pub fn assert_outdoor_flight(
    estimate_tracking_rms_m: f64,
    holds: &[slungload::summary::HoldFigures],
    steps: &slungload::flight_figures::SetpointSteps,
    most: [f64; 2],
) {
    assert!(
        estimate_tracking_rms_m <= 1.5 * 0.06,
        "tracking in the EKF's frame {estimate_tracking_rms_m} m"
    );
    assert_eq!(holds.len(), 2);
    for h in holds {
        let e = h.estimation_error_n.unwrap();
        let by_attitude = slungload_core::Vec3::from(h.estimate_attitude_force_n.unwrap()).norm();
        let beyond = h.estimation_error_beyond_attitude_n().unwrap();
        assert!(
            beyond <= 1.5 * 0.2,
            "estimation error {e} N, {beyond} N beyond the {by_attitude} N of the EKF's tilt error"
        );
        assert!(
            h.compliance_error_ratio <= 1.5 * 0.10,
            "compliance off by {}",
            h.compliance_error_ratio
        );
        assert!(h.load_displacement_m > 0.35, "the load yields");
    }
    assert!(steps.attitude_rms_deg <= most[0], "{steps:?}");
    assert!(steps.thrust_rms_n <= most[1], "{steps:?}");
    assert_eq!(steps.holds_while_engaged, 0, "{steps:?}");
}

/// A firmware flight's physics ran at most `speedup` times real time, by the test's own clock
/// (`wall_s`, the whole flight from before the firmware started): the firmware's `--speedup` paces
/// the lockstep, on any machine. How near it came is the machine's figure, printed as RTF, and not
/// a verdict (a loaded machine runs slower, and the lockstep waits for it).
pub fn assert_paced(physics: &slungload::lockstep::PhysicsReport, speedup: f64, wall_s: f64) {
    assert!(physics.sim_time_s > 0.0, "{physics:?}");
    assert!(
        physics.wall_time_s <= wall_s,
        "the physics counted {:.2} s of wall time in a {wall_s:.2} s flight",
        physics.wall_time_s
    );
    assert!(
        physics.sim_time_s <= speedup * wall_s,
        "{:.2} s of sim time in {wall_s:.2} s of wall time at speedup {speedup}",
        physics.sim_time_s
    );
}

/// The folder the firmware tests take the firmware from: `$SLUNGLOAD_SHARED_DIR` when set, else
/// `../shared` beside this repository (`px4/` and `ardupilot/arducopter` in it).
pub fn shared_dir() -> std::path::PathBuf {
    match std::env::var_os("SLUNGLOAD_SHARED_DIR") {
        Some(dir) => dir.into(),
        None => std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared"),
    }
}

/// A firmware test's firmware, `found` from [`shared_dir`], or a failure that says what is missing:
/// these tests are `#[ignore]`d, so one that runs (`--include-ignored`) needs its firmware.
pub fn required_firmware<E: std::fmt::Display>(
    test: &str,
    found: Result<std::path::PathBuf, E>,
) -> std::path::PathBuf {
    found.unwrap_or_else(|e| {
        panic!(
            "{test} needs the firmware: {e}. The firmware folder is {} (SLUNGLOAD_SHARED_DIR, else ../shared); without the firmware, run the tests without --include-ignored",
            shared_dir().display()
        )
    })
}
