//! Link faults for testing: latency with jitter, loss, duplication and reordering, in simulated time.
//! A [`DelayLine`] sits between a socket and the code that reads or writes it.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::cmp::Ordering;
use std::collections::BinaryHeap;

/// Faults of one direction of one link.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LinkFaults {
    /// Fixed one-way latency, ms.
    pub latency_ms: f64,
    /// Extra latency drawn from U(0, jitter), ms.
    pub jitter_ms: f64,
    /// Probability that a datagram is lost, 0..1.
    pub loss: f64,
    /// Probability that a datagram arrives twice, 0..1.
    pub duplicate: f64,
    /// Probability that a datagram is held back behind later ones, 0..1.
    pub reorder: f64,
}

impl LinkFaults {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), String> {
        let p = |name: &str, x: f64| {
            if (0.0..=1.0).contains(&x) {
                Ok(())
            } else {
                Err(format!("{name} must be in 0..1, got {x}"))
            }
        };
        p("loss", self.loss)?;
        p("duplicate", self.duplicate)?;
        p("reorder", self.reorder)?;
        if !(self.latency_ms >= 0.0
            && self.jitter_ms >= 0.0
            && self.latency_ms.is_finite()
            && self.jitter_ms.is_finite())
        {
            return Err("latency_ms and jitter_ms must be non-negative".into());
        }
        Ok(())
    }

    /// True when the link is perfect.
    pub fn is_clean(&self) -> bool {
        *self == LinkFaults::default()
    }
}

/// What a delay line did, for the logs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct FaultCounts {
    /// Datagrams dropped on purpose.
    pub lost: u64,
    /// Extra copies delivered.
    pub duplicated: u64,
    /// Datagrams held back behind later ones.
    pub reordered: u64,
}

struct Due<T> {
    at_s: f64,
    seq: u64,
    item: T,
}

impl<T> PartialEq for Due<T> {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == Ordering::Equal
    }
}
impl<T> Eq for Due<T> {}
impl<T> PartialOrd for Due<T> {
    fn partial_cmp(&self, o: &Self) -> Option<Ordering> {
        Some(self.cmp(o))
    }
}
impl<T> Ord for Due<T> {
    /// Reversed, so that the heap pops the earliest first; ties in arrival order.
    fn cmp(&self, o: &Self) -> Ordering {
        o.at_s.total_cmp(&self.at_s).then(o.seq.cmp(&self.seq))
    }
}

/// A queue that delivers each item when its (faulty) transit time has passed.
pub struct DelayLine<T> {
    faults: LinkFaults,
    rng: ChaCha8Rng,
    queue: BinaryHeap<Due<T>>,
    seq: u64,
    /// What was done to the traffic.
    pub counts: FaultCounts,
}

impl<T: Clone> DelayLine<T> {
    /// A line with `faults`, its randomness seeded with `seed`.
    pub fn new(faults: LinkFaults, seed: u64) -> Self {
        Self {
            faults,
            rng: ChaCha8Rng::seed_from_u64(seed),
            queue: BinaryHeap::new(),
            seq: 0,
            counts: FaultCounts::default(),
        }
    }

    /// Sends `item` at `now_s`.
    pub fn push(&mut self, now_s: f64, item: T) {
        let f = self.faults;
        if f.is_clean() {
            self.enqueue(now_s, item);
            return;
        }
        if f.loss > 0.0 && self.rng.gen_bool(f.loss) {
            self.counts.lost += 1;
            return;
        }
        let copies = if f.duplicate > 0.0 && self.rng.gen_bool(f.duplicate) {
            self.counts.duplicated += 1;
            2
        } else {
            1
        };
        for _ in 0..copies {
            let mut delay_ms = f.latency_ms
                + if f.jitter_ms > 0.0 {
                    self.rng.gen_range(0.0..f.jitter_ms)
                } else {
                    0.0
                };
            if f.reorder > 0.0 && self.rng.gen_bool(f.reorder) {
                self.counts.reordered += 1;
                delay_ms += 2.0 * f.latency_ms + 20.0;
            }
            self.enqueue(now_s + delay_ms * 1e-3, item.clone());
        }
    }

    fn enqueue(&mut self, at_s: f64, item: T) {
        self.seq += 1;
        self.queue.push(Due {
            at_s,
            seq: self.seq,
            item,
        });
    }

    /// The next item whose time has come by `now_s`.
    pub fn pop_due(&mut self, now_s: f64) -> Option<T> {
        if self.queue.peek().is_some_and(|d| d.at_s <= now_s) {
            self.queue.pop().map(|d| d.item)
        } else {
            None
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clean_line_delivers_in_order_at_once() {
        let mut line = DelayLine::new(LinkFaults::default(), 1);
        for i in 0..5 {
            line.push(1.0, i);
        }
        let got: Vec<_> = std::iter::from_fn(|| line.pop_due(1.0)).collect();
        assert_eq!(got, vec![0, 1, 2, 3, 4]);
    }

    #[test]
    fn latency_holds_items_and_loss_drops_about_the_share() {
        let faults = LinkFaults {
            latency_ms: 20.0,
            loss: 0.2,
            ..Default::default()
        };
        let mut line = DelayLine::new(faults, 3);
        for i in 0..10_000 {
            line.push(0.0, i);
        }
        assert!(line.pop_due(0.019).is_none());
        let delivered = std::iter::from_fn(|| line.pop_due(0.021)).count();
        assert_eq!(delivered as u64 + line.counts.lost, 10_000);
        assert!(
            (1800..2200).contains(&line.counts.lost),
            "{}",
            line.counts.lost
        );
    }

    #[test]
    fn duplication_and_reordering_happen() {
        let faults = LinkFaults {
            latency_ms: 5.0,
            duplicate: 0.1,
            reorder: 0.1,
            ..Default::default()
        };
        let mut line = DelayLine::new(faults, 4);
        for i in 0..1000 {
            line.push(i as f64 * 1e-3, i);
        }
        let got: Vec<i32> = std::iter::from_fn(|| line.pop_due(10.0)).collect();
        // Counted from what came out, not from the line's own counter: every item arrives, once or
        // twice, and about a tenth twice (1000 draws at 0.1: 100, 3 sigma 28).
        let mut copies = vec![0u32; 1000];
        for &i in &got {
            copies[i as usize] += 1;
        }
        assert!(copies.iter().all(|&n| n == 1 || n == 2), "{copies:?}");
        let twice = copies.iter().filter(|&&n| n == 2).count();
        assert!((72..=128).contains(&twice), "{twice} duplicated");
        assert_eq!(twice as u64, line.counts.duplicated);
        assert!(
            got.windows(2).any(|w| w[1] < w[0]),
            "some items must arrive out of order"
        );
    }
}
