//! Flight modes on the wire: PX4's `main << 16 | sub << 24` custom modes and ArduPilot Copter's
//! mode numbers, to and from the SITL's [`Mode`].

use slungload_sitl::stock::{Flavor, Mode};

/// PX4 main modes (px4_custom_mode.h).
mod px4 {
    pub const MAIN_POSCTL: u32 = 3;
    pub const MAIN_AUTO: u32 = 4;
    pub const MAIN_OFFBOARD: u32 = 6;
    pub const SUB_AUTO_TAKEOFF: u32 = 2;
    pub const SUB_AUTO_LOITER: u32 = 3;
    pub const SUB_AUTO_RTL: u32 = 5;
    pub const SUB_AUTO_LAND: u32 = 6;
}

/// ArduPilot Copter mode numbers.
mod copter {
    pub const STABILIZE: u32 = 0;
    pub const GUIDED: u32 = 4;
    pub const LOITER: u32 = 5;
    pub const LAND: u32 = 9;
    pub const RTL: u32 = 6;
}

/// PX4's custom mode word for a main and sub mode.
pub fn px4_custom_mode(main: u32, sub: u32) -> u32 {
    (main << 16) | (sub << 24)
}

/// The HEARTBEAT `custom_mode` of `mode` in `flavor`.
pub fn custom_mode(flavor: Flavor, mode: Mode) -> u32 {
    match flavor {
        Flavor::Px4 => match mode {
            Mode::Manual => px4_custom_mode(px4::MAIN_POSCTL, 0),
            Mode::Hold => px4_custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_LOITER),
            Mode::Takeoff => px4_custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_TAKEOFF),
            Mode::Land => px4_custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_LAND),
            Mode::External => px4_custom_mode(px4::MAIN_OFFBOARD, 0),
            Mode::Return => px4_custom_mode(px4::MAIN_AUTO, px4::SUB_AUTO_RTL),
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

/// Splits a PX4 custom mode word into (main, sub).
pub fn px4_split(custom_mode: u32) -> (u32, u32) {
    ((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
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
            let (main, sub) = px4_split(custom_mode(Flavor::Px4, mode));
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
        // PX4 OFFBOARD is 6 << 16, AUTO.LOITER 4 << 16 | 3 << 24, as QGroundControl decodes them.
        assert_eq!(custom_mode(Flavor::Px4, Mode::External), 393_216);
        assert_eq!(custom_mode(Flavor::Px4, Mode::Hold), 50_593_792);
    }
}
