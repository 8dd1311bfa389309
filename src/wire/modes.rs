//! Flight modes as the wire carries them, for every part that reads or asks for one: the bridge,
//! the bundled SITL, the firmware flights, the load generator and the tests.
//!
//! - **PX4** packs a main mode and a sub mode into HEARTBEAT's and CURRENT_MODE's `custom_mode`
//!   as `main << 16 | sub << 24` (PX4's `px4_custom_mode.h`); MAV_CMD_DO_SET_MODE asks for one
//!   with `param2` = main and `param3` = sub.
//! - **ArduCopter** sends its mode number as `custom_mode` and takes it as `param2`.
//!
//! In both, `param1` is MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (1).

/// MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MAV_CMD_DO_SET_MODE's `param1` for a custom mode.
const CUSTOM_MODE_ENABLED: f32 = 1.0;

/// PX4's custom modes.
pub mod px4 {
    pub const MAIN_MANUAL: u32 = 1;
    pub const MAIN_ALTCTL: u32 = 2;
    pub const MAIN_POSCTL: u32 = 3;
    pub const MAIN_AUTO: u32 = 4;
    pub const MAIN_ACRO: u32 = 5;
    pub const MAIN_OFFBOARD: u32 = 6;
    pub const MAIN_STABILIZED: u32 = 7;

    pub const SUB_AUTO_READY: u32 = 1;
    pub const SUB_AUTO_TAKEOFF: u32 = 2;
    pub const SUB_AUTO_LOITER: u32 = 3;
    pub const SUB_AUTO_MISSION: u32 = 4;
    pub const SUB_AUTO_RTL: u32 = 5;
    pub const SUB_AUTO_LAND: u32 = 6;
    pub const SUB_AUTO_FOLLOW_TARGET: u32 = 8;
    pub const SUB_AUTO_PRECLAND: u32 = 9;

    /// The `custom_mode` word of a main and sub mode.
    pub const fn custom_mode(main: u32, sub: u32) -> u32 {
        (main << 16) | (sub << 24)
    }

    /// A `custom_mode` word's (main, sub).
    pub const fn split(custom_mode: u32) -> (u32, u32) {
        ((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
    }

    /// POSCTL, Position.
    pub const POSCTL: u32 = custom_mode(MAIN_POSCTL, 0);
    /// OFFBOARD.
    pub const OFFBOARD: u32 = custom_mode(MAIN_OFFBOARD, 0);
    /// AUTO.TAKEOFF.
    pub const TAKEOFF: u32 = custom_mode(MAIN_AUTO, SUB_AUTO_TAKEOFF);
    /// AUTO.LOITER, Hold.
    pub const HOLD: u32 = custom_mode(MAIN_AUTO, SUB_AUTO_LOITER);
    /// AUTO.RTL, Return.
    pub const RTL: u32 = custom_mode(MAIN_AUTO, SUB_AUTO_RTL);
    /// AUTO.LAND.
    pub const LAND: u32 = custom_mode(MAIN_AUTO, SUB_AUTO_LAND);

    /// Whether `custom_mode` is OFFBOARD, whatever its sub mode.
    pub const fn is_offboard(custom_mode: u32) -> bool {
        split(custom_mode).0 == MAIN_OFFBOARD
    }

    /// MAV_CMD_DO_SET_MODE's parameters asking for `custom_mode`.
    pub fn set_mode_params(custom_mode: u32) -> [f32; 7] {
        let (main, sub) = split(custom_mode);
        [
            super::CUSTOM_MODE_ENABLED,
            main as f32,
            sub as f32,
            0.0,
            0.0,
            0.0,
            0.0,
        ]
    }

    /// A mode's name as QGroundControl writes it, e.g. `AUTO.LOITER`; `?` for a main mode PX4
    /// does not have.
    pub fn name(custom_mode: u32) -> String {
        let (main, sub) = split(custom_mode);
        let main_name = match main {
            MAIN_MANUAL => "MANUAL",
            MAIN_ALTCTL => "ALTCTL",
            MAIN_POSCTL => "POSCTL",
            MAIN_AUTO => "AUTO",
            MAIN_ACRO => "ACRO",
            MAIN_OFFBOARD => "OFFBOARD",
            MAIN_STABILIZED => "STABILIZED",
            _ => "?",
        };
        let sub_name = match (main, sub) {
            (MAIN_AUTO, SUB_AUTO_READY) => ".READY",
            (MAIN_AUTO, SUB_AUTO_TAKEOFF) => ".TAKEOFF",
            (MAIN_AUTO, SUB_AUTO_LOITER) => ".LOITER",
            (MAIN_AUTO, SUB_AUTO_MISSION) => ".MISSION",
            (MAIN_AUTO, SUB_AUTO_RTL) => ".RTL",
            (MAIN_AUTO, SUB_AUTO_LAND) => ".LAND",
            (MAIN_AUTO, SUB_AUTO_FOLLOW_TARGET) => ".FOLLOW_TARGET",
            (MAIN_AUTO, SUB_AUTO_PRECLAND) => ".PRECLAND",
            _ => "",
        };
        format!("{main_name}{sub_name}")
    }
}

/// ArduCopter's mode numbers (ArduCopter's `mode.h`).
pub mod copter {
    pub const STABILIZE: u32 = 0;
    pub const ALT_HOLD: u32 = 2;
    pub const GUIDED: u32 = 4;
    pub const LOITER: u32 = 5;
    pub const RTL: u32 = 6;
    pub const LAND: u32 = 9;

    /// MAV_CMD_DO_SET_MODE's parameters asking for mode `number`.
    pub fn set_mode_params(number: u32) -> [f32; 7] {
        [
            super::CUSTOM_MODE_ENABLED,
            number as f32,
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn px4_words_are_the_ones_qgroundcontrol_decodes() {
        // Worked by hand from px4_custom_mode.h: OFFBOARD is 6 << 16 = 393216, AUTO.LOITER is
        // 4 << 16 | 3 << 24 = 262144 + 50331648.
        assert_eq!(px4::OFFBOARD, 393_216);
        assert_eq!(px4::HOLD, 50_593_792);
        assert_eq!(px4::name(px4::HOLD), "AUTO.LOITER");
        assert_eq!(px4::name(px4::OFFBOARD), "OFFBOARD");
        assert_eq!(px4::name(px4::custom_mode(42, 0)), "?");
    }

    #[test]
    fn every_px4_main_and_sub_round_trips_and_only_main_6_is_offboard() {
        for main in 0..=0xFF {
            for sub in [0, 1, 3, 9, 0xFF] {
                let word = px4::custom_mode(main, sub);
                assert_eq!(px4::split(word), (main, sub));
                assert_eq!(px4::is_offboard(word), main == 6);
                let p = px4::set_mode_params(word);
                assert_eq!((p[0], p[1], p[2]), (1.0, main as f32, sub as f32));
            }
        }
    }

    #[test]
    fn copter_asks_for_its_number_in_param2() {
        assert_eq!(
            copter::set_mode_params(copter::GUIDED)[..3],
            [1.0, 4.0, 0.0]
        );
    }
}
