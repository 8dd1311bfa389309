//! Where the bundled SITL's sim clock should be, given the wall clock.
//!
//! The sim follows `elapsed_wall × speedup`. When the machine falls behind by more than a small
//! lag, the sim clock *slips* by the excess instead of racing to catch up: a burst of sim time in
//! which no companion could answer would be a flight no real vehicle flies. What slipped is
//! counted, so a report can say how far behind real time the machine left the sim.
//!
//! Pure: the wall clock comes in as seconds since the start, so the rule is tested without one.

/// Paces a sim clock against the wall clock, letting it slip rather than burst.
#[derive(Debug, Clone)]
pub struct Pacer {
    speedup: f64,
    /// Largest lag of the sim behind `elapsed × speedup` that is caught up, s of sim time.
    max_lag_s: f64,
    /// Wall time given up so far, s.
    slipped_wall_s: f64,
    /// The wall time of the last [`Pacer::target_s`], s since the start.
    last_wall_s: f64,
}

impl Pacer {
    /// A pacer at `speedup` (positive) that catches up at most `max_lag_s` of sim time.
    #[must_use]
    pub fn new(speedup: f64, max_lag_s: f64) -> Self {
        Self {
            speedup,
            max_lag_s,
            slipped_wall_s: 0.0,
            last_wall_s: 0.0,
        }
    }

    /// The sim time to run up to, s, at `wall_s` seconds of wall time since the start, for a sim
    /// now at `sim_s`. Never more than `max_lag_s` ahead of `sim_s`; what is more is slipped.
    pub fn target_s(&mut self, wall_s: f64, sim_s: f64) -> f64 {
        self.last_wall_s = wall_s;
        let target = (wall_s - self.slipped_wall_s) * self.speedup;
        let lag = target - sim_s;
        if lag > self.max_lag_s {
            self.slipped_wall_s += (lag - self.max_lag_s) / self.speedup;
            return sim_s + self.max_lag_s;
        }
        target
    }

    /// Wall time given up to a machine that could not keep up, s.
    #[must_use]
    pub fn slipped_wall_s(&self) -> f64 {
        self.slipped_wall_s
    }

    /// The wall time of the last look at the clock, s since the start.
    #[must_use]
    pub fn last_wall_s(&self) -> f64 {
        self.last_wall_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs the pacer as the server does: look at the clock, run the sim to the target.
    fn run(pacer: &mut Pacer, sim_s: &mut f64, wall_s: f64) {
        *sim_s = pacer.target_s(wall_s, *sim_s);
    }

    #[test]
    fn a_machine_that_keeps_up_gives_real_time_times_speedup() {
        for speedup in [1.0, 4.0] {
            let mut pacer = Pacer::new(speedup, 0.01);
            let mut sim = 0.0;
            for ms in 1..=3000 {
                run(&mut pacer, &mut sim, f64::from(ms) * 1e-3);
            }
            assert!((sim - 3.0 * speedup).abs() < 1e-9, "sim {sim} s");
            assert_eq!(pacer.slipped_wall_s(), 0.0);
        }
    }

    #[test]
    fn a_stall_is_slipped_not_burst() {
        let mut pacer = Pacer::new(1.0, 0.01);
        let mut sim = 0.0;
        for ms in 1..=1000 {
            run(&mut pacer, &mut sim, f64::from(ms) * 1e-3);
        }
        assert_eq!(pacer.slipped_wall_s(), 0.0);
        // Then the machine stalls for 0.5 s: the sim advances by at most the lag it may catch up.
        let before = sim;
        run(&mut pacer, &mut sim, 1.5);
        assert!(
            (sim - before - 0.01).abs() < 1e-12,
            "advanced {}",
            sim - before
        );
        assert!((pacer.slipped_wall_s() - 0.49).abs() < 1e-12);
        // And it goes on at real time from there, behind the wall clock by what slipped.
        run(&mut pacer, &mut sim, 2.5);
        assert!((sim - (2.5 - pacer.slipped_wall_s())).abs() < 1e-12);
    }

    #[test]
    fn sim_plus_slip_accounts_for_the_wall_clock() {
        // Whatever the stalls, sim time = (wall - slipped) × speedup, to within the lag that may
        // still be caught up.
        let speedup = 3.0;
        let mut pacer = Pacer::new(speedup, 0.03);
        let mut sim = 0.0;
        let mut wall = 0.0;
        for i in 0..5000u32 {
            wall += if i % 97 == 0 { 0.2 } else { 0.001 };
            // A machine that runs only part of each target.
            let target = pacer.target_s(wall, sim);
            sim += 0.5 * (target - sim);
            let accounted = (pacer.last_wall_s() - pacer.slipped_wall_s()) * speedup;
            assert!(accounted >= sim - 1e-9 && accounted - sim <= 0.03 + 1e-9);
        }
    }
}
