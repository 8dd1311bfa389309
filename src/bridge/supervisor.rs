//! When the bridge may fly, holds, or falls silent: engagement and the failsafes, as pure logic.

use super::config::Failsafe;

/// Why the vehicle is held.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HoldReason {
    /// No fresh vehicle state.
    StaleVehicle,
    /// No fresh load state.
    StaleLoad,
    /// The cable carries (almost) nothing.
    SlackCable,
    /// The control core rejected its step (non-finite or out of range).
    BadStep,
    /// Vehicle and load are not a cable length apart: one of the two states is wrong.
    ImplausibleCable,
    /// The cable is too far from straight down for the transferred controller's model.
    CableFarFromVertical,
    /// The load tracker's frame is not the EKF's (`frames`): its load is where no load hangs.
    FramesDisagree,
}

impl HoldReason {
    /// For STATUSTEXT and logs.
    pub fn text(self) -> &'static str {
        match self {
            HoldReason::StaleVehicle => "vehicle state stale",
            HoldReason::StaleLoad => "load state stale",
            HoldReason::SlackCable => "cable slack",
            HoldReason::BadStep => "control step rejected",
            HoldReason::ImplausibleCable => "load not a cable length away",
            HoldReason::CableFarFromVertical => "cable far from vertical",
            HoldReason::FramesDisagree => "load frame is not the EKF's",
        }
    }
}

/// What goes out this control period.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// The transferred controller's setpoint.
    Fly,
    /// Level at the current heading, hover thrust for vehicle and load.
    Hold(HoldReason),
    /// Nothing: the autopilot's own setpoint-loss failsafe takes over.
    Silent(HoldReason),
}

/// A hold ends only once the state has stayed good this long, s. A state that flickers between good
/// and bad (a tracker losing its marker now and then, a load swinging in and out of a plausible
/// distance) would otherwise restart the hold at every good step and never let it run out.
pub const RECOVERY_S: f64 = 0.5;

/// The failsafe state.
#[derive(Debug, Clone)]
pub struct Supervisor {
    thresholds: Failsafe,
    hold_since_s: Option<(f64, HoldReason)>,
    /// Since when the state has been good while a hold was still on.
    good_since_s: Option<f64>,
    slack_since_s: Option<f64>,
}

/// What the supervisor sees this period.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Health {
    /// Vehicle state age, s.
    pub vehicle_age_s: Option<f64>,
    /// Load state age, s.
    pub load_age_s: Option<f64>,
    /// Estimated cable tension, N (`None` if unknown).
    pub tension_n: Option<f64>,
    /// The core's step succeeded.
    pub step_ok: bool,
    /// `|p_L - p_V|` is within tolerance of the cable length.
    pub cable_plausible: bool,
    /// The cable's angle from straight down, rad (`None` if unknown).
    pub cable_angle_rad: Option<f64>,
    /// The load tracker's frame and the EKF's disagree.
    pub frames_disagree: bool,
}

impl Supervisor {
    /// A supervisor with these thresholds.
    pub fn new(thresholds: Failsafe) -> Self {
        Self {
            thresholds,
            hold_since_s: None,
            good_since_s: None,
            slack_since_s: None,
        }
    }

    /// The hold under way, by the reason it began with: from the first bad state until the state
    /// has stayed good for [`RECOVERY_S`] (the bridge may fly again before then).
    pub fn hold(&self) -> Option<HoldReason> {
        self.hold_since_s.map(|(_, reason)| reason)
    }

    /// The decision for autopilot time `now_s`.
    pub fn decide(&mut self, now_s: f64, health: &Health) -> Decision {
        let t = &self.thresholds;
        let stale = |age: Option<f64>, limit: f64| age.is_none_or(|a| a > limit);
        let slack = match health.tension_n {
            Some(tension) if tension < t.slack_tension_n => {
                let since = *self.slack_since_s.get_or_insert(now_s);
                now_s - since >= t.slack_s
            }
            _ => {
                self.slack_since_s = None;
                false
            }
        };
        let problem = if stale(health.vehicle_age_s, t.vehicle_stale_s) {
            Some(HoldReason::StaleVehicle)
        } else if stale(health.load_age_s, t.load_stale_s) {
            Some(HoldReason::StaleLoad)
        } else if slack {
            Some(HoldReason::SlackCable)
        } else if !health.cable_plausible {
            Some(HoldReason::ImplausibleCable)
        } else if health.frames_disagree {
            Some(HoldReason::FramesDisagree)
        } else if health
            .cable_angle_rad
            .is_some_and(|a| a > t.max_cable_angle_deg.to_radians())
        {
            Some(HoldReason::CableFarFromVertical)
        } else if !health.step_ok {
            Some(HoldReason::BadStep)
        } else {
            None
        };
        match problem {
            None => {
                // The hold is over once the state has stayed good for RECOVERY_S.
                let good_since = *self.good_since_s.get_or_insert(now_s);
                if now_s - good_since >= RECOVERY_S {
                    self.hold_since_s = None;
                }
                Decision::Fly
            }
            Some(reason) => {
                self.good_since_s = None;
                let (since, _) = *self.hold_since_s.get_or_insert((now_s, reason));
                if now_s - since < t.hold_s {
                    Decision::Hold(reason)
                } else {
                    Decision::Silent(reason)
                }
            }
        }
    }
}

impl Health {
    /// A period with nothing wrong: both states fresh (10 ms), the 1 kg load's weight on a taut
    /// cable 0.1 rad from straight down, the step made, the frames agreeing. The engagement table
    /// and the tests start from it.
    pub(crate) fn good() -> Self {
        Health {
            vehicle_age_s: Some(0.01),
            load_age_s: Some(0.01),
            tension_n: Some(9.8),
            step_ok: true,
            cable_plausible: true,
            cable_angle_rad: Some(0.1),
            frames_disagree: false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const F: Failsafe = crate::bridge::config::PX4_FAILSAFE;

    #[test]
    fn a_cable_swung_out_holds_at_once_and_flies_again_once_it_hangs() {
        let mut s = Supervisor::new(F);
        let swung = |deg: f64| Health {
            cable_angle_rad: Some(deg.to_radians()),
            ..Health::good()
        };
        assert_eq!(s.decide(0.0, &swung(59.0)), Decision::Fly);
        assert_eq!(
            s.decide(0.01, &swung(61.0)),
            Decision::Hold(HoldReason::CableFarFromVertical)
        );
        // Over the top of the vehicle: still held.
        assert_eq!(
            s.decide(0.5, &swung(120.0)),
            Decision::Hold(HoldReason::CableFarFromVertical)
        );
        assert_eq!(s.decide(0.6, &swung(20.0)), Decision::Fly);
        // A swing that keeps coming back runs the same hold out: the stream stops.
        assert_eq!(
            s.decide(0.9, &swung(70.0)),
            Decision::Hold(HoldReason::CableFarFromVertical)
        );
        assert_eq!(
            s.decide(2.1, &swung(70.0)),
            Decision::Silent(HoldReason::CableFarFromVertical)
        );
    }

    #[test]
    fn stale_load_holds_then_falls_silent_then_recovers() {
        let mut s = Supervisor::new(F);
        assert_eq!(s.decide(0.0, &Health::good()), Decision::Fly);
        let stale = Health {
            load_age_s: Some(0.25),
            ..Health::good()
        };
        assert_eq!(s.decide(1.0, &stale), Decision::Hold(HoldReason::StaleLoad));
        assert_eq!(s.decide(2.9, &stale), Decision::Hold(HoldReason::StaleLoad));
        assert_eq!(
            s.decide(3.0, &stale),
            Decision::Silent(HoldReason::StaleLoad)
        );
        assert_eq!(s.decide(3.5, &Health::good()), Decision::Fly);
    }

    #[test]
    fn slack_cable_must_last_before_it_holds() {
        let mut s = Supervisor::new(F);
        let slack = Health {
            tension_n: Some(0.5),
            ..Health::good()
        };
        assert_eq!(s.decide(0.0, &slack), Decision::Fly);
        assert_eq!(s.decide(0.2, &slack), Decision::Fly);
        assert_eq!(
            s.decide(0.31, &slack),
            Decision::Hold(HoldReason::SlackCable)
        );
        assert_eq!(s.decide(0.4, &Health::good()), Decision::Fly);
    }

    #[test]
    fn never_received_is_stale_and_a_bad_step_holds() {
        let mut s = Supervisor::new(F);
        let none = Health {
            vehicle_age_s: None,
            ..Health::good()
        };
        assert_eq!(
            s.decide(0.0, &none),
            Decision::Hold(HoldReason::StaleVehicle)
        );
        let mut s = Supervisor::new(F);
        assert_eq!(
            s.decide(
                0.0,
                &Health {
                    step_ok: false,
                    ..Health::good()
                }
            ),
            Decision::Hold(HoldReason::BadStep)
        );
    }

    /// A state bad for 0.3 s, good for 0.1 s, over and over, is a bad state: the hold runs out
    /// `hold_s` after it began. A state good for longer than RECOVERY_S ends the hold, and the next
    /// problem starts a hold of its own.
    #[test]
    fn a_flickering_state_does_not_restart_the_hold() {
        let mut s = Supervisor::new(F);
        let stale = Health {
            load_age_s: Some(0.25),
            ..Health::good()
        };
        let mut silent_at = None;
        for k in 0..40 {
            let t = f64::from(k) * 0.1;
            let health = if k % 4 == 3 { Health::good() } else { stale };
            if matches!(s.decide(t, &health), Decision::Silent(_)) {
                silent_at.get_or_insert(t);
            }
        }
        let silent_at = silent_at.expect("a flickering state must run the hold out");
        assert!((silent_at - 2.0).abs() < 0.15, "silent at {silent_at} s");

        let mut s = Supervisor::new(F);
        assert_eq!(s.decide(0.0, &stale), Decision::Hold(HoldReason::StaleLoad));
        for k in 1..=10 {
            assert_eq!(
                s.decide(1.0 + f64::from(k) * 0.1, &Health::good()),
                Decision::Fly
            );
        }
        // Good for 1 s: the next problem holds afresh, 2 s from now.
        assert_eq!(s.decide(2.5, &stale), Decision::Hold(HoldReason::StaleLoad));
        assert_eq!(s.decide(4.4, &stale), Decision::Hold(HoldReason::StaleLoad));
        assert_eq!(
            s.decide(4.5, &stale),
            Decision::Silent(HoldReason::StaleLoad)
        );
    }
}
