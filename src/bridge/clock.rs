//! MAVLink TIMESYNC (https://mavlink.io/en/services/timesync.html): a peer's clock as a linear
//! function of the bridge's wall clock, `remote = offset + rate * wall`. Pure: times come in as
//! arguments.
//!
//! The rate is 1 on a real vehicle; it is the speedup against a SITL, which is why it is estimated
//! rather than assumed. The offset is the midpoint estimate of every exchange, smoothed; exchanges
//! whose round trip is far above the best one seen are refused, since their midpoint is uncertain
//! by half the round trip.

/// Offset smoothing: the weight of a new exchange.
const OFFSET_GAIN: f64 = 0.3;
/// A round trip above this multiple of the best one (plus [`RTT_SLACK_S`]) is refused.
const RTT_FACTOR: f64 = 3.0;
/// Wall-clock slack on the round-trip filter, s (loopback round trips are microseconds).
const RTT_SLACK_S: f64 = 0.002;
/// An exchange this far (peer's seconds) from the prediction means the peer rebooted: start over.
const RESET_S: f64 = 1.0;
/// The rate is measured over at least this much wall time, s ...
const RATE_BASELINE_S: f64 = 0.2;
/// ... and at most about this much, so that it follows a SITL's changing speed.
const RATE_WINDOW_S: f64 = 2.0;

/// Why an exchange was not taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refused {
    /// The reply does not answer a request of ours still in flight (a stray or very late reply).
    Unknown,
    /// Its round trip was too long to trust.
    SlowRoundTrip,
}

/// One exchange as it was taken, unsmoothed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Exchange {
    /// The `ts1` stamp of the request it answered, ns of the bridge's wall clock: the same for
    /// requests sent to two peers at one instant.
    pub ts1_ns: i64,
    /// The midpoint of its round trip, wall s.
    pub mid_wall_s: f64,
    /// The peer's time stamped in its reply, s.
    pub peer_s: f64,
}

/// One peer's clock.
#[derive(Debug, Clone, Default)]
pub struct ClockSync {
    /// Our requests in flight, as the `ts1` stamp each carried, ns.
    pending_ns: Vec<i64>,
    /// (wall s, peer s) of the first exchange since the last reset: the rate's baseline.
    base: Option<(f64, f64)>,
    /// (wall s, peer s) of the smoothed latest exchange.
    anchor: Option<(f64, f64)>,
    rate: Option<f64>,
    best_rtt_s: Option<f64>,
    last_rtt_s: Option<f64>,
    last_taken: Option<Exchange>,
    exchanges: u64,
}

impl ClockSync {
    /// A request to send now: the TIMESYNC `ts1` stamp (ns of the bridge's wall clock), with `tc1 = 0`.
    pub fn request(&mut self, wall_s: f64) -> i64 {
        let ts1 = (wall_s * 1e9) as i64;
        // Only the last few can still be answered usefully.
        if self.pending_ns.len() >= 8 {
            self.pending_ns.remove(0);
        }
        self.pending_ns.push(ts1);
        ts1
    }

    /// A reply `(tc1, ts1)` received at `wall_s`: `tc1` is the peer's time in ns, `ts1` ours echoed.
    pub fn reply(&mut self, tc1_ns: i64, ts1_ns: i64, wall_s: f64) -> Result<(), Refused> {
        let Some(i) = self.pending_ns.iter().position(|&t| t == ts1_ns) else {
            return Err(Refused::Unknown);
        };
        self.pending_ns.drain(..=i);
        let sent_s = ts1_ns as f64 * 1e-9;
        let rtt = (wall_s - sent_s).max(0.0);
        self.last_rtt_s = Some(rtt);
        let best = self.best_rtt_s.map_or(rtt, |b| b.min(rtt));
        self.best_rtt_s = Some(best);
        if rtt > RTT_FACTOR * best + RTT_SLACK_S {
            return Err(Refused::SlowRoundTrip);
        }
        let mid = 0.5 * (sent_s + wall_s);
        let peer = tc1_ns as f64 * 1e-9;
        if self.is_synced()
            && self.remote_s(mid).is_some_and(|predicted| {
                (peer - predicted).abs() > RESET_S * self.rate.unwrap_or(1.0)
            })
        {
            // A reboot or a clock step: everything learned is void.
            *self = ClockSync {
                best_rtt_s: Some(rtt),
                last_rtt_s: Some(rtt),
                ..ClockSync::default()
            };
        }
        self.exchanges += 1;
        let smoothed = match (self.is_synced(), self.remote_s(mid)) {
            (true, Some(predicted)) => predicted + OFFSET_GAIN * (peer - predicted),
            _ => peer,
        };
        let (base_wall, base_peer) = *self.base.get_or_insert((mid, peer));
        let span = mid - base_wall;
        if span >= RATE_BASELINE_S {
            self.rate = Some((smoothed - base_peer) / span);
            if span >= RATE_WINDOW_S {
                // The rate follows a SITL that slows down or speeds up, over a few seconds.
                self.base = Some((mid, smoothed));
            }
        }
        self.anchor = Some((mid, smoothed));
        self.last_taken = Some(Exchange {
            ts1_ns,
            mid_wall_s: mid,
            peer_s: peer,
        });
        Ok(())
    }

    /// The peer's time at our wall time `wall_s` (`None` before the first exchange).
    pub fn remote_s(&self, wall_s: f64) -> Option<f64> {
        let (w, p) = self.anchor?;
        Some(p + self.rate.unwrap_or(1.0) * (wall_s - w))
    }

    /// Our wall time at the peer's time `remote_s`.
    pub fn wall_s(&self, remote_s: f64) -> Option<f64> {
        let (w, p) = self.anchor?;
        Some(w + (remote_s - p) / self.rate.unwrap_or(1.0))
    }

    /// Whether the rate is known too, so that times can be mapped over long spans.
    pub fn is_synced(&self) -> bool {
        self.rate.is_some()
    }

    /// The peer's seconds per wall second, once measured.
    pub fn rate(&self) -> Option<f64> {
        self.rate
    }

    /// The last round trip, wall s.
    pub fn last_rtt_s(&self) -> Option<f64> {
        self.last_rtt_s
    }

    /// The last exchange taken since the last reset, as measured.
    pub fn last_taken(&self) -> Option<Exchange> {
        self.last_taken
    }

    /// Exchanges taken since the last reset.
    pub fn exchanges(&self) -> u64 {
        self.exchanges
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A peer whose clock reads `offset + rate * wall`, answering after `out_s` and `back_s`.
    fn exchange(sync: &mut ClockSync, wall: f64, offset: f64, rate: f64, out_s: f64, back_s: f64) {
        let ts1 = sync.request(wall);
        let tc1 = ((offset + rate * (wall + out_s)) * 1e9) as i64;
        let _ = sync.reply(tc1, ts1, wall + out_s + back_s);
    }

    proptest! {
        /// With symmetric delays, any offset and rate are recovered.
        #[test]
        fn recovers_offset_and_rate(offset in -1e4f64..1e4, rate in 0.5f64..300.0, delay in 0.0f64..0.01) {
            let mut sync = ClockSync::default();
            for k in 0..20 {
                exchange(&mut sync, 1.0 + 0.1 * k as f64, offset, rate, delay, delay);
            }
            prop_assert!(sync.is_synced());
            let wall = 5.0;
            let truth = offset + rate * wall;
            prop_assert!((sync.remote_s(wall).unwrap() - truth).abs() < 1e-6 * rate.max(1.0) + 1e-6 * offset.abs(),
                "{} vs {truth}", sync.remote_s(wall).unwrap());
            prop_assert!((sync.wall_s(truth).unwrap() - wall).abs() < 1e-6);
        }
    }

    #[test]
    fn slow_round_trips_are_refused_and_stray_replies_ignored() {
        let mut sync = ClockSync::default();
        for k in 0..5 {
            exchange(&mut sync, 0.1 * k as f64, 100.0, 1.0, 0.0005, 0.0005);
        }
        let before = sync.remote_s(2.0).unwrap();
        // Out in 1 ms, back in 80 ms: the midpoint would be 40 ms off.
        let ts1 = sync.request(1.0);
        let tc1 = ((100.0 + 1.001) * 1e9) as i64;
        assert_eq!(sync.reply(tc1, ts1, 1.081), Err(Refused::SlowRoundTrip));
        assert_eq!(sync.remote_s(2.0).unwrap(), before);
        assert_eq!(sync.reply(tc1, 12345, 1.2), Err(Refused::Unknown));
    }

    #[test]
    fn a_peer_reboot_starts_over() {
        let mut sync = ClockSync::default();
        for k in 0..10 {
            exchange(&mut sync, 0.1 * k as f64, 500.0, 1.0, 0.0, 0.0);
        }
        assert!((sync.remote_s(1.0).unwrap() - 501.0).abs() < 1e-9);
        // The peer rebooted: its clock now reads wall - 2.
        for k in 10..20 {
            exchange(&mut sync, 0.1 * k as f64, -2.0, 1.0, 0.0, 0.0);
        }
        assert!((sync.remote_s(3.0).unwrap() - 1.0).abs() < 1e-6);
    }
}
