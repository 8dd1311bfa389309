//! Load for the bridge, for its benchmark and its soak, flood and durability tests: a synthetic
//! PX4 (HEARTBEAT in OFFBOARD, armed; the vehicle's ODOMETRY) and load tracker (the load's
//! ODOMETRY, hanging a cable length below) over loopback UDP, which times every setpoint back; and
//! the memory of a process, sampled. It is a blocking socket, and it times each setpoint by the
//! kernel's stamp of when it reached that socket, so that its own wake-up is in no figure (an async
//! runtime, before, added two or three: the reactor's, then the task's).
//!
//! A setpoint answers the load state whose time it carries: the autopilot's clock advances by a
//! whole number of milliseconds per cycle, offset by half a millisecond, so `time_boot_ms` names the
//! cycle exactly.

use crate::wire::{self, dialect::*, MavMessage};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The bridge's normal input: one cycle of state every 4 ms (250 Hz).
pub const PERIOD: Duration = Duration::from_millis(4);

/// A synthetic autopilot and load tracker, talking to one bridge.
pub struct SyntheticAutopilot {
    socket: UdpSocket,
    bridge: SocketAddr,
    /// The autopilot's clock, µs.
    t_us: u64,
    /// How far the clock advances per cycle, µs (a multiple of 1000).
    clock_step_us: u64,
    sequence: u8,
    buf: Vec<u8>,
    /// Room for the kernel's receive timestamp that comes with each datagram.
    cmsg: Vec<u8>,
}

/// One instant read on both clocks: the monotonic one that every figure is on, and the wall clock
/// (CLOCK_REALTIME) that the kernel stamps datagrams with. The two advance at one rate (an NTP
/// slew moves both), so the wall clock's lead is constant, except across a step of the wall clock
/// (NTP's or a hypervisor's correction, common just after a VM boots).
#[derive(Clone, Copy, Debug)]
pub struct Moment {
    pub monotonic: Instant,
    /// The wall clock's lead on the monotonic clock, ns (any sign).
    wall_lead_ns: i128,
}

impl Moment {
    /// Now. The wall clock is read between two reads of the monotonic one, and the tightest of a
    /// few tries is kept: a thread preempted between two reads (a stolen vCPU) would otherwise
    /// put the lead off by as long as it waited.
    pub fn now() -> Self {
        let mut best: Option<(Duration, Moment)> = None;
        for _ in 0..4 {
            let before = Instant::now();
            let wall = std::time::SystemTime::now();
            let after = Instant::now();
            let gap = after - before;
            let midpoint = before + gap / 2;
            let moment = Moment {
                monotonic: after,
                wall_lead_ns: wall_ns(wall) - monotonic_ns(midpoint),
            };
            if best.is_none_or(|(tightest, _)| gap < tightest) {
                best = Some((gap, moment));
            }
            if gap < Duration::from_micros(20) {
                break;
            }
        }
        best.map(|(_, m)| m).expect("at least one try")
    }
}

/// How far before its request an answer's mapped stamp may fall and still be taken (as at the
/// request): the error of reading the two clocks' offset, far below any step of the wall clock.
const LEAD_TOLERANCE: Duration = Duration::from_millis(1);

/// Nanoseconds since the Unix epoch (negative before it).
fn wall_ns(wall: std::time::SystemTime) -> i128 {
    match wall.duration_since(std::time::UNIX_EPOCH) {
        Ok(after) => after.as_nanos() as i128,
        Err(before) => -(before.duration().as_nanos() as i128),
    }
}

/// Nanoseconds on the monotonic clock, from a fixed origin of this process.
fn monotonic_ns(t: Instant) -> i128 {
    static ORIGIN: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    let origin = *ORIGIN.get_or_init(Instant::now);
    match t.checked_duration_since(origin) {
        Some(after) => after.as_nanos() as i128,
        None => -(origin.duration_since(t).as_nanos() as i128),
    }
}

/// When a datagram that the kernel stamped `stamp_wall_ns` (the wall clock, ns since the epoch)
/// came, on the monotonic clock. It came after `asked` (it answers a request sent then) and before
/// `read`. The stamp is brought over with the wall clock's lead at each end: without a step the
/// two agree; with one between them, the one that falls inside the window is right, and where
/// both do, the later is taken (a latency over-, never under-stated; a lead read late is too
/// large, and maps early). Each lead is read to within a few µs, so a candidate up to
/// [`LEAD_TOLERANCE`] before `asked` counts as at `asked`. Where neither fits, or the kernel gave no
/// stamp, it is the time it was read.
fn arrival(stamp_wall_ns: Option<i128>, asked: Moment, read: Moment) -> Instant {
    let Some(stamp) = stamp_wall_ns else {
        return read.monotonic;
    };
    let read_ns = monotonic_ns(read.monotonic);
    let inside = |lead: i128| {
        let ago = read_ns - (stamp - lead);
        let at = u64::try_from(ago)
            .ok()
            .and_then(|ago| read.monotonic.checked_sub(Duration::from_nanos(ago)))?;
        (at + LEAD_TOLERANCE >= asked.monotonic).then(|| at.max(asked.monotonic))
    };
    match (inside(asked.wall_lead_ns), inside(read.wall_lead_ns)) {
        (Some(a), Some(b)) => a.max(b),
        (a, b) => a.or(b).unwrap_or(read.monotonic),
    }
}

/// The HEARTBEAT of a PX4 armed in OFFBOARD: what a fake autopilot sends to engage the bridge.
pub fn px4_offboard_heartbeat() -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_QUADROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED,
        custom_mode: crate::wire::modes::px4::OFFBOARD,
        mavlink_version: 3,
        ..Default::default()
    })
}

/// The resident memory of process `pid` (`None`: this one), KiB, from /proc (Linux).
pub fn rss_kib(pid: Option<u32>) -> Option<u64> {
    let path = match pid {
        Some(pid) => format!("/proc/{pid}/status"),
        None => "/proc/self/status".to_string(),
    };
    let status = std::fs::read_to_string(path).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

pub use crate::bridge::host::udp_drops;

/// Time this machine's hypervisor has taken from each of its CPUs since boot (the `steal` column of
/// /proc/stat's `cpuN` lines, at its 10 ms resolution; Linux, none elsewhere). On a VM, a vCPU
/// stolen for a few ms stalls whatever thread it was running: a missed deadline that no program on
/// it could have kept.
pub fn steal_per_cpu() -> Option<Vec<Duration>> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let per_cpu: Option<Vec<Duration>> = stat
        .lines()
        .filter(|l| l.starts_with("cpu") && l.as_bytes().get(3).is_some_and(u8::is_ascii_digit))
        .map(|l| {
            let ticks: u64 = l.split_whitespace().nth(8)?.parse().ok()?;
            // USER_HZ is 100 on every Linux this runs on.
            Some(Duration::from_millis(ticks * 10))
        })
        .collect();
    per_cpu.filter(|v| !v.is_empty())
}

/// The `p` quantile (0..1) of `sorted`.
pub fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

impl SyntheticAutopilot {
    /// An autopilot whose clock starts at `t_us` and advances `clock_step_ms` per cycle, sending to
    /// `bridge` from a free loopback port.
    pub fn new(bridge: SocketAddr, t_us: u64, clock_step_ms: u64) -> std::io::Result<Self> {
        let socket = UdpSocket::bind("127.0.0.1:0")?;
        // Each datagram stamped with when the kernel received it (Linux).
        let _ = nix::sys::socket::setsockopt(
            &socket,
            nix::sys::socket::sockopt::ReceiveTimestampns,
            &true,
        );
        Ok(SyntheticAutopilot {
            socket,
            cmsg: nix::cmsg_space!(nix::sys::time::TimeSpec),
            bridge,
            t_us: t_us / 1000 * 1000 + 500,
            clock_step_us: clock_step_ms.max(1) * 1000,
            sequence: 0,
            buf: vec![0u8; 65536],
        })
    }

    /// The local UDP port it sends from (and where setpoints come back).
    pub fn local_port(&self) -> u16 {
        self.socket.local_addr().map_or(0, |a| a.port())
    }

    /// The autopilot's clock, µs.
    pub fn time_us(&self) -> u64 {
        self.t_us
    }

    fn send(&mut self, component: u8, m: &MavMessage) -> std::io::Result<()> {
        self.sequence = self.sequence.wrapping_add(1);
        let bytes = wire::encode(&wire::header(1, component, self.sequence), m);
        self.socket.send_to(&bytes, self.bridge).map(|_| ())
    }

    fn odometry(&self, z: f32, load: bool) -> MavMessage {
        MavMessage::ODOMETRY(ODOMETRY_DATA {
            time_usec: self.t_us,
            z,
            q: [1.0, 0.0, 0.0, 0.0],
            frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
            child_frame_id: if load {
                MavFrame::MAV_FRAME_LOCAL_NED
            } else {
                MavFrame::MAV_FRAME_BODY_FRD
            },
            ..Default::default()
        })
    }

    /// One cycle: HEARTBEAT (OFFBOARD, armed), the vehicle's state, then the load's. Returns the
    /// `time_boot_ms` the setpoint answering it will carry, and when the load's state was sent (the
    /// latency is measured from it: the setpoint answers the load's state, and the two datagrams
    /// before it would add the peer's wake-ups for them).
    pub fn send_cycle(&mut self) -> std::io::Result<(u32, Moment)> {
        self.t_us += self.clock_step_us;
        self.send(1, &px4_offboard_heartbeat())?;
        self.send(1, &self.odometry(-5.0, false))?;
        // The paper's cable is 1.2 m.
        let load_sent = Moment::now();
        self.send(25, &self.odometry(-3.8, true))?;
        Ok(((self.t_us / 1000) as u32, load_sent))
    }

    /// Waits until `deadline` for the SET_ATTITUDE_TARGET answering `key` (`None`: any), asked for
    /// at `asked`; others are skipped. Returns when it came: when the kernel put it in this
    /// socket's queue, so that a harness thread that wakes late (its vCPU taken, say) does not
    /// charge its own lateness to the peer. Past the deadline, what is already queued is still
    /// looked at, for the same reason.
    pub fn answer(
        &mut self,
        key: Option<u32>,
        asked: Moment,
        deadline: Instant,
    ) -> Option<Instant> {
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            // A zero timeout would block forever.
            self.socket
                .set_read_timeout(Some(left.max(Duration::from_micros(1))))
                .ok()?;
            let (n, arrived) = self.receive_stamped(asked).ok()?;
            let answered = wire::decode(&self.buf[..n]).frames.iter().any(|f| {
                matches!(&f.message, MavMessage::SET_ATTITUDE_TARGET(sp)
                    if key.is_none_or(|k| sp.time_boot_ms == k))
            });
            if answered {
                return (arrived <= deadline).then_some(arrived);
            }
        }
    }

    /// One datagram into `buf`, asked for at `asked`: its length, and when the kernel received it
    /// (SO_TIMESTAMPNS, on CLOCK_REALTIME, brought onto the monotonic clock by [`arrival`]).
    fn receive_stamped(&mut self, asked: Moment) -> std::io::Result<(usize, Instant)> {
        use nix::sys::socket::{recvmsg, ControlMessageOwned, MsgFlags, SockaddrStorage};
        use std::os::fd::AsRawFd;
        let mut iov = [std::io::IoSliceMut::new(&mut self.buf)];
        let (n, stamp) = {
            let msg = recvmsg::<SockaddrStorage>(
                self.socket.as_raw_fd(),
                &mut iov,
                Some(&mut self.cmsg),
                MsgFlags::empty(),
            )
            .map_err(std::io::Error::from)?;
            let stamp = msg.cmsgs().ok().and_then(|mut c| {
                c.find_map(|c| match c {
                    ControlMessageOwned::ScmTimestampns(ts) => {
                        Some(Duration::from(ts).as_nanos() as i128)
                    }
                    _ => None,
                })
            });
            (msg.bytes, stamp)
        };
        Ok((n, arrival(stamp, asked, Moment::now())))
    }

    /// Cycles until a setpoint comes back (the bridge is up), for at most `limit`.
    pub fn wait_for_bridge(&mut self, limit: Duration) -> bool {
        let give_up = Instant::now() + limit;
        while Instant::now() < give_up {
            let Ok((_, asked)) = self.send_cycle() else {
                std::thread::sleep(Duration::from_millis(50));
                continue;
            };
            if self
                .answer(None, asked, Instant::now() + Duration::from_millis(50))
                .is_some()
            {
                return true;
            }
        }
        false
    }

    /// `cycles` cycles, one per `period`: each waits for its own setpoint (the peer stamps it with
    /// the state's time, as the bridge does) until the next is due. `rss_of`: whose memory to
    /// sample every second (`Some(None)`: this process).
    pub fn hold_rate(
        &mut self,
        period: Duration,
        cycles: u64,
        rss_of: Option<Option<u32>>,
    ) -> RateFigures {
        let mut figures = RateFigures::default();
        // Written through now, so that the memory sampled during the run does not grow by this
        // buffer's pages as it fills (16 bytes a cycle: 2.4 MB in 10 minutes).
        let mut latencies = vec![Duration::MAX; cycles as usize];
        let mut answered = 0;
        let started = Instant::now();
        let mut next_rss = started;
        let mut next = started;
        for _ in 0..cycles {
            if let Some(pid) = rss_of {
                if Instant::now() >= next_rss {
                    next_rss += Duration::from_secs(1);
                    if let Some(kib) = rss_kib(pid) {
                        figures.rss_kib.push((started.elapsed().as_secs_f64(), kib));
                    }
                }
            }
            next += period;
            figures.states += 1;
            match self.send_cycle() {
                Ok((key, sent)) => match self.answer(Some(key), sent, sent.monotonic + period) {
                    Some(at) => {
                        latencies[answered] = at - sent.monotonic;
                        answered += 1;
                    }
                    None => {
                        figures.missed += 1;
                        figures.missed_at.push(sent.monotonic);
                    }
                },
                Err(_) => {
                    figures.missed += 1;
                    figures.missed_at.push(Instant::now());
                }
            }
            sleep_until(next);
        }
        latencies.truncate(answered);
        latencies.sort();
        figures.latencies = latencies;
        figures
    }

    /// A flood: cycles at `rate_hz` (10x the normal 250 Hz, say) for `duration`, sent on a timer
    /// without waiting for answers, while a thread collects the setpoints. Every setpoint is
    /// matched to the state it answers. `rss_of`: whose memory to sample every second.
    pub fn flood(
        &mut self,
        rate_hz: f64,
        duration: Duration,
        rss_of: Option<Option<u32>>,
    ) -> std::io::Result<FloodFigures> {
        let stop = Arc::new(AtomicBool::new(false));
        let collector = {
            let (socket, stop) = (self.socket.try_clone()?, stop.clone());
            socket.set_read_timeout(Some(Duration::from_millis(20)))?;
            std::thread::spawn(move || {
                let mut answers = Vec::<(u32, Instant)>::new();
                let mut buf = vec![0u8; 65536];
                while !stop.load(Ordering::Relaxed) {
                    let Ok((n, _)) = socket.recv_from(&mut buf) else {
                        continue;
                    };
                    let now = Instant::now();
                    for f in wire::decode(&buf[..n]).frames {
                        if let MavMessage::SET_ATTITUDE_TARGET(sp) = f.message {
                            answers.push((sp.time_boot_ms, now));
                        }
                    }
                }
                answers
            })
        };
        let mut sent: Vec<(u32, Instant)> = Vec::new();
        let mut rss = Vec::new();
        let started = Instant::now();
        let mut next_rss = started;
        let mut next = started;
        while started.elapsed() < duration {
            next += Duration::from_millis(1);
            sleep_until(next);
            let due = (started.elapsed().as_secs_f64() * rate_hz) as usize;
            while sent.len() < due {
                match self.send_cycle() {
                    Ok((key, at)) => sent.push((key, at.monotonic)),
                    Err(_) => break, // the socket's buffer is full: this is a flood
                }
            }
            if let Some(pid) = rss_of {
                if Instant::now() >= next_rss {
                    next_rss += Duration::from_secs(1);
                    if let Some(kib) = rss_kib(pid) {
                        rss.push((started.elapsed().as_secs_f64(), kib));
                    }
                }
            }
        }
        // Let the last answers come, then match.
        std::thread::sleep(Duration::from_millis(200));
        stop.store(true, Ordering::Relaxed);
        let answers = collector.join().unwrap_or_default();
        // Each state is answered once: the first setpoint with its time.
        let mut sent_at: std::collections::HashMap<u32, Instant> = sent.iter().copied().collect();
        let mut latencies: Vec<Duration> = answers
            .iter()
            .filter_map(|(key, at)| Some(*at - sent_at.remove(key)?))
            .collect();
        latencies.sort();
        Ok(FloodFigures {
            states: sent.len() as u64,
            answered: latencies.len() as u64,
            unmatched: answers.len() as u64 - latencies.len() as u64,
            latencies,
            elapsed: started.elapsed(),
            rss_kib: rss,
        })
    }
}

/// Sleeps until `when` (at once if it has passed).
fn sleep_until(when: Instant) {
    if let Some(left) = when.checked_duration_since(Instant::now()) {
        std::thread::sleep(left);
    }
}

/// What a fixed-rate stream measured.
#[derive(Debug, Clone, Default)]
pub struct RateFigures {
    /// Cycles of state sent.
    pub states: u64,
    /// Latency from the load state out to its setpoint back, of those answered, sorted.
    pub latencies: Vec<Duration>,
    /// States whose setpoint did not come back within one period (4 ms at 250 Hz): missed
    /// deadlines.
    pub missed: u64,
    /// When each missed state was sent, so that misses of two streams run side by side can be
    /// matched in time.
    pub missed_at: Vec<Instant>,
    /// Resident memory, (s since the start, KiB), every second.
    pub rss_kib: Vec<(f64, u64)>,
}

/// What a flood measured.
#[derive(Debug, Clone, Default)]
pub struct FloodFigures {
    /// Cycles of state sent.
    pub states: u64,
    /// Setpoints matched to their state.
    pub answered: u64,
    /// Setpoints that matched no state sent, or one already answered: the bridge's watchdog
    /// holds, when a lost or late load state left a gap.
    pub unmatched: u64,
    /// Their latencies, sorted.
    pub latencies: Vec<Duration>,
    /// How long it ran.
    pub elapsed: Duration,
    /// Resident memory, (s since the start, KiB), every second.
    pub rss_kib: Vec<(f64, u64)>,
}

/// How much the memory grew after the warm-up: the largest sample after `warmup_s` minus the first
/// sample at or after it, KiB.
pub fn rss_growth_kib(samples: &[(f64, u64)], warmup_s: f64) -> Option<i64> {
    let after: Vec<u64> = samples
        .iter()
        .filter(|(t, _)| *t >= warmup_s)
        .map(|(_, kib)| *kib)
        .collect();
    Some(*after.iter().max()? as i64 - *after.first()? as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_each_cpus_steal_time_as_a_clock_that_never_goes_back() {
        let (a, b) = (steal_per_cpu().unwrap(), steal_per_cpu().unwrap());
        let cpus = std::thread::available_parallelism().unwrap().get();
        assert!(
            a.len() >= cpus,
            "{} CPUs in /proc/stat, {cpus} available",
            a.len()
        );
        assert_eq!(a.len(), b.len());
        assert!(a.iter().zip(&b).all(|(a, b)| b >= a));
    }

    #[test]
    fn an_answer_is_timed_by_its_arrival_not_by_when_the_harness_reads_it() {
        let peer = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut ap = SyntheticAutopilot::new(peer.local_addr().unwrap(), 0, 4).unwrap();
        let to = ("127.0.0.1", ap.local_port());
        // The kernel turns receive timestamps on a moment after the first socket asks (until then
        // a datagram is stamped when it is read).
        std::thread::sleep(Duration::from_millis(100));
        let setpoint = |key: u32| {
            let m = MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
                time_boot_ms: key,
                ..Default::default()
            });
            wire::encode(&wire::header(1, 191, 0), &m)
        };
        let sent = Moment::now();
        peer.send_to(&setpoint(7), to).unwrap();
        peer.send_to(&setpoint(8), to).unwrap();
        // The harness reads them 20 ms late, after a 4 ms deadline: both came in time.
        std::thread::sleep(Duration::from_millis(20));
        let arrived = ap
            .answer(Some(8), sent, sent.monotonic + PERIOD)
            .expect("queued in time");
        let took = arrived - sent.monotonic;
        assert!(took < Duration::from_millis(10), "{took:?}");
        // One that comes after the deadline is late, whenever it is read.
        let asked = Moment::now();
        let deadline = asked.monotonic;
        std::thread::sleep(Duration::from_millis(5));
        peer.send_to(&setpoint(9), to).unwrap();
        std::thread::sleep(Duration::from_millis(5));
        assert_eq!(ap.answer(Some(9), asked, deadline), None);
        // And nothing at all: none, at the deadline.
        let started = Moment::now();
        let none = ap.answer(Some(10), started, started.monotonic + PERIOD);
        assert_eq!(none, None);
        assert!(started.monotonic.elapsed() >= PERIOD);
    }

    #[test]
    fn a_stamp_is_brought_onto_the_monotonic_clock_across_a_step_of_the_wall_clock() {
        let t0 = Instant::now();
        let lead = 1_765_000_000_000_000_000i128;
        let ms = |n: u64| Duration::from_millis(n);
        let asked = Moment {
            monotonic: t0,
            wall_lead_ns: lead,
        };
        let came = t0 + ms(1);
        let stamp = Some(monotonic_ns(came) + lead);
        let read = |step_ns: i128| Moment {
            monotonic: t0 + ms(20),
            wall_lead_ns: lead + step_ns,
        };
        // No step: the stamp, exactly.
        assert_eq!(arrival(stamp, asked, read(0)), came);
        // The wall clock stepped 5 s on, or back, between the stamp and the read: still the stamp.
        assert_eq!(arrival(stamp, asked, read(5_000_000_000)), came);
        assert_eq!(arrival(stamp, asked, read(-5_000_000_000)), came);
        // A step of 10 ms between request and stamp leaves two candidates inside: the later.
        let stepped = Some(monotonic_ns(came) + lead + 10_000_000);
        assert_eq!(arrival(stepped, asked, read(10_000_000)), came + ms(10));
        // No stamp, or one that fits nowhere in the window: the time it was read.
        assert_eq!(arrival(None, asked, read(0)), t0 + ms(20));
        let before_asking = Some(monotonic_ns(t0) - 5_000_000 + lead);
        assert_eq!(arrival(before_asking, asked, read(0)), t0 + ms(20));
        // One a few µs before the request, within the offset's reading error: at the request.
        let just_before = Some(monotonic_ns(t0) - 5_000 + lead);
        assert_eq!(arrival(just_before, asked, read(0)), t0);
    }

    #[test]
    fn reads_this_process_memory_and_growth() {
        assert!(rss_kib(None).is_some_and(|kib| kib > 100));
        let samples = [(0.0, 100), (1.0, 500), (2.0, 520), (3.0, 510)];
        assert_eq!(rss_growth_kib(&samples, 1.0), Some(20));
        assert_eq!(rss_growth_kib(&samples, 9.0), None);
    }
}
