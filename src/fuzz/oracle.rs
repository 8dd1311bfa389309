//! What the bridge may send, whatever it was fed: the checks on every message in its outbox.

use crate::bridge::BridgeConfig;
use crate::wire::{dialect::*, MavMessage};

/// The rate bits the bridge sets: it commands attitude and thrust, never body rates.
const RATES_IGNORED: AttitudeTargetTypemask = AttitudeTargetTypemask::from_bits_truncate(
    AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE.bits()
        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE.bits()
        | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE.bits(),
);

/// Which rule an outgoing message broke.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Violation {
    /// A SET_ATTITUDE_TARGET that an autopilot must not get.
    Setpoint(String),
    /// Another message with a non-finite value in it.
    Other(String),
}

/// Checks one message the bridge sends under `config`.
pub fn check(message: &MavMessage, config: &BridgeConfig) -> Result<(), Violation> {
    match message {
        MavMessage::SET_ATTITUDE_TARGET(sp) => {
            let bad = |why: &str| Err(Violation::Setpoint(format!("{why}: {sp:?}")));
            let q = sp.q.map(f64::from);
            if !q.iter().all(|x| x.is_finite()) {
                return bad("non-finite quaternion");
            }
            let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
            if (norm - 1.0).abs() > 1e-6 {
                return bad("non-unit quaternion");
            }
            if !(sp.thrust.is_finite() && (0.0..=1.0).contains(&sp.thrust)) {
                return bad("thrust outside 0..1");
            }
            if sp
                .type_mask
                .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
            {
                return bad("THROTTLE_IGNORE");
            }
            if sp
                .type_mask
                .contains(AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
            {
                return bad("ATTITUDE_IGNORE");
            }
            if !sp.type_mask.contains(RATES_IGNORED) {
                return bad("body rates not ignored");
            }
            if (sp.target_system, sp.target_component)
                != (config.autopilot_system, config.autopilot_component)
            {
                return bad("addressed to someone else than the autopilot");
            }
            Ok(())
        }
        MavMessage::PARAM_VALUE(p) if !p.param_value.is_finite() => Err(Violation::Other(format!(
            "non-finite parameter value: {p:?}"
        ))),
        MavMessage::COMMAND_LONG(c)
            if ![
                c.param1, c.param2, c.param3, c.param4, c.param5, c.param6, c.param7,
            ]
            .iter()
            .all(|x| x.is_finite()) =>
        {
            Err(Violation::Other(format!("non-finite command: {c:?}")))
        }
        _ => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setpoint() -> SET_ATTITUDE_TARGET_DATA {
        SET_ATTITUDE_TARGET_DATA {
            q: [1.0, 0.0, 0.0, 0.0],
            thrust: 0.5,
            target_system: 1,
            target_component: 1,
            type_mask: RATES_IGNORED,
            ..Default::default()
        }
    }

    #[test]
    fn passes_a_good_setpoint_and_catches_each_bad_one() {
        let config = BridgeConfig::built_in(false);
        let ok = |sp: SET_ATTITUDE_TARGET_DATA| {
            check(&MavMessage::SET_ATTITUDE_TARGET(sp), &config).is_ok()
        };
        assert!(ok(setpoint()));
        let bad: [fn(&mut SET_ATTITUDE_TARGET_DATA); 8] = [
            |s| s.q[1] = f32::NAN,
            |s| s.q = [0.9, 0.0, 0.0, 0.0],
            |s| s.thrust = 1.01,
            |s| s.thrust = f32::NAN,
            |s| s.type_mask |= AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE,
            |s| s.type_mask |= AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
            |s| s.type_mask = AttitudeTargetTypemask::empty(),
            |s| s.target_component = 191,
        ];
        for (i, spoil) in bad.iter().enumerate() {
            let mut sp = setpoint();
            spoil(&mut sp);
            assert!(!ok(sp), "case {i} passed");
        }
    }
}
