//! PX4's custom modes (main << 16 | sub << 24), as HEARTBEAT carries them.

/// AUTO.LOITER (Hold).
pub const HOLD: u32 = 4 << 16 | 3 << 24;
/// OFFBOARD.
pub const OFFBOARD: u32 = 6 << 16;
/// AUTO.RTL.
pub const RTL: u32 = 4 << 16 | 5 << 24;
/// AUTO.LAND.
pub const LAND: u32 = 4 << 16 | 6 << 24;

/// A mode's name, for reports.
pub fn name(custom_mode: u32) -> String {
    let main = (custom_mode >> 16) & 0xFF;
    let sub = custom_mode >> 24;
    let main_name = match main {
        1 => "MANUAL",
        2 => "ALTCTL",
        3 => "POSCTL",
        4 => "AUTO",
        5 => "ACRO",
        6 => "OFFBOARD",
        7 => "STABILIZED",
        _ => "?",
    };
    let sub_name = match (main, sub) {
        (4, 1) => ".READY",
        (4, 2) => ".TAKEOFF",
        (4, 3) => ".LOITER",
        (4, 4) => ".MISSION",
        (4, 5) => ".RTL",
        (4, 6) => ".LAND",
        (4, 8) => ".FOLLOW_TARGET",
        (4, 9) => ".PRECLAND",
        _ => "",
    };
    format!("{main_name}{sub_name}")
}
