//! What the bridge tells the operator: each change of what it does, once, as it happens, in a
//! STATUSTEXT short enough for a ground station's line (PX4 and ArduPilot keep theirs under 50
//! characters) and with a severity that fits it. Pure: the engine says what it is doing at every
//! step, and gets back the announcements that calls for, none while nothing changes.

use super::supervisor::HoldReason;
use crate::wire::dialect::MavSeverity;

/// What the bridge is doing, as the operator should know it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Activity {
    /// The autopilot flies a mode of its own; the bridge streams for it or waits.
    Passive,
    /// Not engaged, and holding for this reason, which is why the bridge will not fly (motion
    /// capture's frame is not the EKF's).
    Refusing(HoldReason),
    /// The autopilot flies the bridge's setpoints.
    Engaged,
    /// Engaged, and holding the vehicle, for this reason (the first of the hold).
    Holding(HoldReason),
    /// The hold ran out: the stream stopped, and the autopilot's failsafe flies.
    Stopped(HoldReason),
}

/// One line for the operator.
#[derive(Debug, Clone, PartialEq)]
pub struct Announcement {
    pub severity: MavSeverity,
    pub text: String,
}

/// Remembers what was last announced.
#[derive(Debug, Clone, Default)]
pub struct Announcer {
    activity: Option<Activity>,
    frozen: bool,
}

impl Announcer {
    /// The activity last announced.
    pub fn announced(&self) -> Option<Activity> {
        self.activity
    }

    /// The announcements that `activity`, and the admittance filter `frozen` or not, call for: one
    /// for each change since the last call, none otherwise. Engaging straight into a hold says
    /// both, the engagement first.
    pub fn update(&mut self, activity: Activity, frozen: bool) -> Vec<Announcement> {
        let mut said = Vec::new();
        let say = |severity, text: String| Announcement { severity, text };
        if self.activity != Some(activity) {
            let before = self.activity.replace(activity);
            let was_engaged = matches!(
                before,
                Some(Activity::Engaged | Activity::Holding(_) | Activity::Stopped(_))
            );
            if let (Activity::Holding(_), false) = (activity, was_engaged) {
                said.push(say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "SL: engaged, flying the load".into(),
                ));
            }
            said.push(match activity {
                Activity::Passive => say(MavSeverity::MAV_SEVERITY_NOTICE, "SL: passive".into()),
                Activity::Engaged if matches!(before, Some(Activity::Holding(_))) => say(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    "SL: hold over, flying the load".into(),
                ),
                Activity::Engaged => say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "SL: engaged, flying the load".into(),
                ),
                Activity::Holding(reason) | Activity::Refusing(reason) => say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    format!("SL: hold: {}", reason.text()),
                ),
                Activity::Stopped(reason) => say(
                    MavSeverity::MAV_SEVERITY_CRITICAL,
                    format!("SL: stream stopped: {}", reason.text()),
                ),
            });
            if let Activity::Stopped(_) = activity {
                said.push(say(
                    MavSeverity::MAV_SEVERITY_INFO,
                    "SL: MAV_CMD_USER_2 re-arms the bridge".into(),
                ));
            }
        }
        if frozen != self.frozen {
            self.frozen = frozen;
            said.push(if frozen {
                say(
                    MavSeverity::MAV_SEVERITY_WARNING,
                    "SL: admittance frozen (force bound)".into(),
                )
            } else {
                say(
                    MavSeverity::MAV_SEVERITY_NOTICE,
                    "SL: admittance released".into(),
                )
            });
        }
        said
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn texts(said: Vec<Announcement>) -> Vec<String> {
        said.into_iter().map(|a| a.text).collect()
    }

    #[test]
    fn each_change_is_said_once_and_nothing_else() {
        let mut a = Announcer::default();
        assert_eq!(texts(a.update(Activity::Passive, false)), ["SL: passive"]);
        assert!(a.update(Activity::Passive, false).is_empty());
        assert_eq!(
            texts(a.update(Activity::Engaged, false)),
            ["SL: engaged, flying the load"]
        );
        for _ in 0..100 {
            assert!(a.update(Activity::Engaged, false).is_empty());
        }
        let stale = Activity::Holding(HoldReason::StaleLoad);
        assert_eq!(
            texts(a.update(stale, false)),
            ["SL: hold: load state stale"]
        );
        assert!(a.update(stale, false).is_empty());
        assert_eq!(
            texts(a.update(Activity::Engaged, false)),
            ["SL: hold over, flying the load"]
        );
        assert_eq!(
            texts(a.update(Activity::Engaged, true)),
            ["SL: admittance frozen (force bound)"]
        );
        assert_eq!(
            texts(a.update(Activity::Engaged, false)),
            ["SL: admittance released"]
        );
        a.update(stale, false);
        let stopped = a.update(Activity::Stopped(HoldReason::StaleLoad), false);
        assert_eq!(stopped[0].severity, MavSeverity::MAV_SEVERITY_CRITICAL);
        assert_eq!(texts(a.update(Activity::Passive, false)), ["SL: passive"]);
    }

    #[test]
    fn every_text_fits_a_statustext_line() {
        let reasons = [
            HoldReason::StaleVehicle,
            HoldReason::StaleLoad,
            HoldReason::SlackCable,
            HoldReason::BadStep,
            HoldReason::ImplausibleCable,
            HoldReason::CableFarFromVertical,
        ];
        let mut a = Announcer::default();
        for reason in reasons {
            for activity in [
                Activity::Holding(reason),
                Activity::Stopped(reason),
                Activity::Engaged,
            ] {
                for said in a
                    .update(activity, true)
                    .into_iter()
                    .chain(a.update(activity, false))
                {
                    assert!(said.text.len() <= 50, "{} is too long", said.text);
                }
            }
        }
    }
}
