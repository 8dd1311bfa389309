//! The autopilot's time now, from when its samples arrive. Pure: wall time comes in as an argument.
//!
//! Each vehicle sample reaches the bridge late by the downlink's latency plus a jitter. Anchored on
//! the last sample alone, "now" would carry that sample's jitter: with a jitter of U(0, 10 ms) it
//! moves by up to 10 ms from one sample to the next. Every setpoint is then timed by it (when it
//! acts, for the prediction and for the force estimator's thrust), and the estimator reads a
//! setpoint timed one control period wrong as a force. With the encoder unfiltered (no cable filter),
//! whose setpoints then differ by about 0.8 N from one to the next, 3 of 6 flights of the fault
//! grid's two worst cells at 50 ms one-way left the compliance bound; on this clock, none of 6 did
//! (docs/robustness.md).
//!
//! So the clock follows the lower envelope of the arrivals: the line, at the clock's rate, through
//! the samples that came with the least delay. A sample earlier than the line moves it up at once;
//! a later one pulls it down by a small fraction of its lateness, so that a latency that grows
//! slowly is followed. A sample later than the line by more than [`STEP_S`] means that the
//! autopilot's clock stood still (a SITL that stalls) or that the link's latency stepped up: the
//! line starts again from it, so the staleness failsafes never fire on the line's error.

use std::collections::VecDeque;

/// A sample later than the envelope by more than this (autopilot s) starts it again.
const STEP_S: f64 = 0.03;
/// The fraction of a late sample's lateness the envelope gives up to it: at 100 Hz, a time
/// constant of 0.5 s.
const LEAK: f64 = 0.02;
/// The rate is measured over the samples of up to this much of the autopilot's time, s ...
const RATE_WINDOW_S: f64 = 1.0;
/// ... between the least delayed of the first and of the last this many of them (with a jitter of
/// U(0, J), the least of ten is J/11 late on average: with 10 ms of jitter, about 0.1 %) ...
const RATE_GROUP: usize = 10;
/// ... once they span this much of it, s, and this much of the wall's.
const RATE_MIN_SPAN_S: f64 = 0.1;
const RATE_MIN_WALL_S: f64 = 1e-3;

/// The autopilot's clock, seen through the arrival of its samples.
#[derive(Debug, Clone, Default)]
pub struct ArrivalClock {
    /// (wall s, autopilot s): the envelope at the last sample.
    anchor: Option<(f64, f64)>,
    /// (wall s, stamp s) of the samples of the last [`RATE_WINDOW_S`], oldest first, one per wall
    /// instant: the rate's baseline. Kept through a restart of the envelope, so that a rate
    /// measured wrong is measured again.
    history: VecDeque<(f64, f64)>,
    /// Autopilot seconds per wall second.
    rate: Option<f64>,
}

impl ArrivalClock {
    /// A sample stamped `t_s` on the autopilot's clock arrived at `wall_s`.
    pub fn arrived(&mut self, t_s: f64, wall_s: f64) {
        let envelope = match self.now_s(wall_s) {
            // Earlier than the envelope: it is the envelope now.
            Some(on_line) if t_s >= on_line => t_s,
            Some(on_line) if on_line - t_s <= STEP_S => on_line - LEAK * (on_line - t_s),
            // The clock stood still or the link changed (or the first sample).
            _ => t_s,
        };
        self.anchor = Some((wall_s, envelope));
        // Datagrams read in a burst (queued while the bridge was away, as at its start) arrive at
        // one wall instant: only the newest of them came with the least delay.
        if self.history.back().is_some_and(|&(w, _)| wall_s - w < 1e-6) {
            self.history.pop_back();
        }
        self.history.push_back((wall_s, t_s));
        while self.history.len() > 2 * RATE_GROUP
            && self
                .history
                .front()
                .is_some_and(|&(_, t)| t < t_s - RATE_WINDOW_S)
        {
            self.history.pop_front();
        }
        if let Some(rate) = self.measured_rate() {
            self.rate = Some(rate);
        }
    }

    /// The slope between the least delayed sample of the window's first [`RATE_GROUP`] and that of
    /// its last, delay judged against the chord from the first sample to the last.
    fn measured_rate(&self) -> Option<f64> {
        let n = self.history.len();
        let (&(w0, t0), &(w1, t1)) = (self.history.front()?, self.history.back()?);
        if n < 2 * RATE_GROUP || t1 - t0 < RATE_MIN_SPAN_S || w1 - w0 < RATE_MIN_WALL_S {
            return None;
        }
        let chord = (t1 - t0) / (w1 - w0);
        let least_late = |range: std::ops::Range<usize>| {
            range.map(|i| self.history[i]).max_by(|a, b| {
                let ahead = |(w, t): (f64, f64)| (t - t0) - chord * (w - w0);
                ahead(*a).total_cmp(&ahead(*b))
            })
        };
        let (wa, ta) = least_late(0..RATE_GROUP)?;
        let (wb, tb) = least_late(n - RATE_GROUP..n)?;
        (wb - wa >= RATE_MIN_WALL_S && tb > ta)
            .then(|| ((tb - ta) / (wb - wa)).clamp(0.1, 10_000.0))
    }

    /// The autopilot's time at wall time `wall_s`, on the envelope (none before a sample). Never
    /// before the newest stamp heard.
    pub fn now_s(&self, wall_s: f64) -> Option<f64> {
        let (w, t) = self.anchor?;
        Some(t + (wall_s - w).max(0.0) * self.rate.unwrap_or(1.0))
    }

    /// Autopilot seconds per wall second, once [`RATE_GROUP`] samples and more have spanned
    /// [`RATE_MIN_SPAN_S`].
    pub fn rate(&self) -> Option<f64> {
        self.rate
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Samples every 10 ms of autopilot time at `speedup`, each arriving `latency_s` plus U(0,
    /// `jitter_s`) late (autopilot s); returns the error of `now_s` (against the autopilot's time
    /// less `latency_s`) just after each arrival, from the second second on.
    fn errors(speedup: f64, latency_s: f64, jitter_s: f64) -> Vec<f64> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut clock = ArrivalClock::default();
        let mut errors = Vec::new();
        for k in 0..500 {
            let t = 0.01 * k as f64;
            let arrival = t + latency_s + rng.gen_range(0.0..=jitter_s);
            clock.arrived(t, arrival / speedup);
            let now = clock.now_s(arrival / speedup).unwrap();
            if t > 1.0 {
                errors.push(now - (arrival - latency_s));
            }
        }
        errors
    }

    #[test]
    fn follows_the_least_delayed_arrivals_not_the_last() {
        for speedup in [1.0, 10.0] {
            let e = errors(speedup, 0.05, 0.01);
            // On the last sample alone the error would be -U(0, 10 ms): 5 ms on average, 2.9 ms
            // of spread.
            let mean = e.iter().sum::<f64>() / e.len() as f64;
            let spread =
                (e.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / e.len() as f64).sqrt();
            assert!(mean.abs() < 0.0015, "speedup {speedup}: mean {mean}");
            assert!(spread < 0.001, "speedup {speedup}: spread {spread}");
            // The envelope never runs ahead of the least-delayed sample by much.
            assert!(e.iter().all(|x| *x < 0.003), "speedup {speedup}");
        }
    }

    #[test]
    fn measures_the_rate_through_the_jitter() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut clock = ArrivalClock::default();
        for k in 0..300 {
            let t = 0.01 * k as f64;
            clock.arrived(t, (t + rng.gen_range(0.0..=0.01)) / 10.0);
        }
        let rate = clock.rate().unwrap();
        assert!((rate - 10.0).abs() < 0.03, "{rate}");
    }

    #[test]
    fn a_burst_read_at_one_instant_does_not_make_a_rate() {
        let mut clock = ArrivalClock::default();
        // Twenty samples queued in the socket, read at one wall instant, then the stream at 10x.
        for k in 0..20 {
            clock.arrived(0.01 * k as f64, 1.0);
        }
        assert_eq!(clock.rate(), None);
        for k in 20..100 {
            let t = 0.01 * k as f64;
            clock.arrived(t, 1.0 + (t - 0.19) / 10.0);
        }
        let rate = clock.rate().unwrap();
        assert!((rate - 10.0).abs() < 0.01, "{rate}");
    }

    #[test]
    fn a_clock_that_slows_down_is_measured_again() {
        let mut clock = ArrivalClock::default();
        let mut wall = 0.0;
        // 10x for 2 s, then 5x: the envelope runs ahead and restarts, and the rate follows.
        for k in 0..600 {
            let t = 0.01 * k as f64;
            wall += if k < 200 { 0.001 } else { 0.002 };
            clock.arrived(t, wall);
        }
        let rate = clock.rate().unwrap();
        assert!((rate - 5.0).abs() < 0.01, "{rate}");
        assert!((clock.now_s(wall).unwrap() - 5.99).abs() < 1e-3);
    }

    #[test]
    fn a_clock_that_stood_still_is_taken_up_at_once() {
        let mut clock = ArrivalClock::default();
        for k in 0..100 {
            let t = 0.01 * k as f64;
            clock.arrived(t, t);
        }
        // The autopilot stalls for 2 s of wall time, then goes on from where it stood.
        clock.arrived(1.0, 3.0);
        assert_eq!(clock.now_s(3.0), Some(1.0));
        clock.arrived(1.01, 3.01);
        assert!((clock.now_s(3.01).unwrap() - 1.01).abs() < 1e-9);
    }

    #[test]
    fn a_latency_that_grows_is_followed() {
        let mut clock = ArrivalClock::default();
        // 300 samples on time, then the link's latency steps up by 20 ms (under STEP_S): the
        // envelope comes down to it within a few of its time constants.
        for k in 0..600 {
            let t = 0.01 * k as f64;
            let late = if k < 300 { 0.0 } else { 0.02 };
            clock.arrived(t, t + late);
        }
        let t = 5.99;
        let lag = clock.now_s(t + 0.02).unwrap() - t;
        assert!(lag.abs() < 0.002, "{lag}");
        // A step beyond STEP_S is taken at once.
        clock.arrived(6.0, 6.0 + 0.02 + 2.0 * STEP_S);
        assert_eq!(clock.now_s(6.0 + 0.02 + 2.0 * STEP_S), Some(6.0));
    }
}
