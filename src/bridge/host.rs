//! What the bridge asks of the host's kernel (Linux):
//! - which CPUs its threads run on: the control loop may be pinned to a core of its own
//!   (`control_cpu`), and the log writer is then kept off that core, so that the writer's bursts of
//!   formatting never stand between a state and its answer;
//! - how many datagrams the kernel dropped at its UDP socket, which is the bridge's only intake
//!   queue.

use nix::sched::{sched_getaffinity, sched_setaffinity, CpuSet};
use nix::unistd::Pid;

/// Whether this process may run on `cpu` (it is in the affinity mask it was started with).
pub fn may_run_on(cpu: usize) -> bool {
    sched_getaffinity(Pid::from_raw(0)).is_ok_and(|set| set.is_set(cpu).unwrap_or(false))
}

/// Pins the calling thread to `cpu` alone.
pub fn pin_to(cpu: usize) -> nix::Result<()> {
    let mut set = CpuSet::new();
    set.set(cpu)?;
    sched_setaffinity(Pid::from_raw(0), &set)
}

/// Keeps the calling thread off `cpu`, unless that would leave it no CPU at all (then it stays as
/// it is, and says so: on a one-core computer the writer has to share).
pub fn keep_off(cpu: usize) -> nix::Result<bool> {
    let mut set = sched_getaffinity(Pid::from_raw(0))?;
    set.unset(cpu)?;
    let left = (0..CpuSet::count()).any(|c| set.is_set(c).unwrap_or(false));
    if left {
        sched_setaffinity(Pid::from_raw(0), &set)?;
    }
    Ok(left)
}

/// Datagrams the kernel dropped at the UDP socket bound to `port` (its receive buffer was full),
/// from /proc/net/udp (Linux).
pub fn udp_drops(port: u16) -> Option<u64> {
    let table = std::fs::read_to_string("/proc/net/udp").ok()?;
    let wanted = format!(":{port:04X}");
    table.lines().skip(1).find_map(|line| {
        let fields: Vec<&str> = line.split_whitespace().collect();
        if fields.get(1)?.ends_with(&wanted) {
            fields.last()?.parse().ok()
        } else {
            None
        }
    })
}

/// The local port of a `udpin:HOST:PORT` link URL (the one the kernel counts drops for); none
/// for other links, or port 0 (bound where the kernel chose).
pub fn udpin_port(url: &str) -> Option<u16> {
    let port: u16 = url
        .strip_prefix("udpin:")?
        .rsplit(':')
        .next()?
        .parse()
        .ok()?;
    (port != 0).then_some(port)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask() -> Vec<usize> {
        let set = sched_getaffinity(Pid::from_raw(0)).unwrap();
        (0..CpuSet::count())
            .filter(|c| set.is_set(*c).unwrap())
            .collect()
    }

    #[test]
    fn a_thread_pinned_runs_on_that_cpu_alone_and_one_kept_off_runs_elsewhere() {
        let allowed = mask();
        assert!(!allowed.is_empty() && allowed.iter().all(|c| may_run_on(*c)));
        assert!(!may_run_on(CpuSet::count() + 1));
        let cpu = *allowed.last().unwrap();
        // On threads of their own: the test harness's thread keeps its mask.
        let pinned = std::thread::spawn(move || {
            pin_to(cpu).unwrap();
            mask()
        });
        assert_eq!(pinned.join().unwrap(), vec![cpu]);
        let kept_off = std::thread::spawn(move || (keep_off(cpu).unwrap(), mask()));
        let (moved, left) = kept_off.join().unwrap();
        if allowed.len() > 1 {
            assert!(moved);
            assert_eq!(
                left,
                allowed
                    .iter()
                    .copied()
                    .filter(|c| *c != cpu)
                    .collect::<Vec<_>>()
            );
        } else {
            assert!(!moved);
            assert_eq!(left, allowed);
        }
        assert!(pin_to(CpuSet::count() + 1).is_err());
    }

    #[test]
    fn counts_the_datagrams_the_kernel_dropped_at_a_full_socket() {
        let socket = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let port = socket.local_addr().unwrap().port();
        assert_eq!(udp_drops(port), Some(0));
        // Never read: a few thousand datagrams overflow any default receive buffer.
        let sender = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        for _ in 0..5000 {
            sender.send_to(&[0u8; 200], ("127.0.0.1", port)).unwrap();
        }
        let drops = udp_drops(port).unwrap();
        let mut buf = [0u8; 256];
        socket.set_nonblocking(true).unwrap();
        let mut queued = 0;
        while socket.recv_from(&mut buf).is_ok() {
            queued += 1;
        }
        assert!(drops > 0, "nothing dropped, {queued} queued");
        assert_eq!(drops + queued, 5000);
    }

    #[test]
    fn the_drops_are_counted_for_a_udpin_link_with_a_port() {
        assert_eq!(udpin_port("udpin:0.0.0.0:14540"), Some(14540));
        assert_eq!(udpin_port("udpin:127.0.0.1:0"), None);
        assert_eq!(udpin_port("udpout:127.0.0.1:14540"), None);
        assert_eq!(udpin_port("serial:/dev/ttyAMA0:921600"), None);
    }
}
