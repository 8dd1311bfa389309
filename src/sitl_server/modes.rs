//! The SITL's [`Mode`]s as each flavour's wire mode ([`crate::wire::modes`]): which PX4 custom
//! mode or ArduCopter mode number the stock autopilot model reports, and which it takes.

use crate::wire::modes::{copter, px4};
use slungload_sitl::stock::{Flavor, Mode};

/// The HEARTBEAT `custom_mode` of `mode` in `flavor`.
pub fn custom_mode(flavor: Flavor, mode: Mode) -> u32 {
    match flavor {
        Flavor::Px4 => match mode {
            Mode::Manual => px4::POSCTL,
            Mode::Hold => px4::HOLD,
            Mode::Takeoff => px4::TAKEOFF,
            Mode::Land => px4::LAND,
            Mode::External => px4::OFFBOARD,
            Mode::Return => px4::RTL,
        },
        Flavor::Ardupilot => match mode {
            Mode::Manual => copter::STABILIZE,
            Mode::Hold => copter::LOITER,
            Mode::Takeoff | Mode::External => copter::GUIDED,
            Mode::Land => copter::LAND,
            Mode::Return => copter::RTL,
        },
    }
}

/// The mode a MAV_CMD_DO_SET_MODE (`param2`, `param3`) or SET_MODE (`custom_mode`) asks for, if the
/// flavor has it. PX4's sub mode is only read for AUTO.
pub fn mode_from_request(flavor: Flavor, main_or_number: u32, sub: u32) -> Option<Mode> {
    match flavor {
        Flavor::Px4 => match (main_or_number, sub) {
            (px4::MAIN_POSCTL, _) => Some(Mode::Manual),
            (px4::MAIN_OFFBOARD, _) => Some(Mode::External),
            (px4::MAIN_AUTO, px4::SUB_AUTO_LOITER) => Some(Mode::Hold),
            (px4::MAIN_AUTO, px4::SUB_AUTO_TAKEOFF) => Some(Mode::Takeoff),
            (px4::MAIN_AUTO, px4::SUB_AUTO_LAND) => Some(Mode::Land),
            (px4::MAIN_AUTO, px4::SUB_AUTO_RTL) => Some(Mode::Return),
            _ => None,
        },
        Flavor::Ardupilot => match main_or_number {
            copter::STABILIZE => Some(Mode::Manual),
            copter::GUIDED => Some(Mode::External),
            copter::LOITER => Some(Mode::Hold),
            copter::LAND => Some(Mode::Land),
            copter::RTL => Some(Mode::Return),
            _ => None,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_mode_round_trips_through_its_encoding() {
        for mode in [
            Mode::Manual,
            Mode::Hold,
            Mode::Takeoff,
            Mode::Land,
            Mode::External,
            Mode::Return,
        ] {
            let (main, sub) = px4::split(custom_mode(Flavor::Px4, mode));
            assert_eq!(mode_from_request(Flavor::Px4, main, sub), Some(mode));
        }
        for mode in [
            Mode::Manual,
            Mode::Hold,
            Mode::Land,
            Mode::External,
            Mode::Return,
        ] {
            assert_eq!(
                mode_from_request(Flavor::Ardupilot, custom_mode(Flavor::Ardupilot, mode), 0),
                Some(mode)
            );
        }
        assert_eq!(custom_mode(Flavor::Px4, Mode::External), px4::OFFBOARD);
        assert_eq!(custom_mode(Flavor::Px4, Mode::Hold), px4::HOLD);
    }
}
