//! The flavour's parameters that the SITL's vehicle reads (PX4's or ArduPilot's names and types):
//! listed, read and set over the parameter protocol.

use super::*;

impl Sitl {
    /// The parameters of the flavor: (name, value, type).
    pub(super) fn params(&self) -> Vec<(&'static str, f32, MavParamType)> {
        let s = &self.vehicle.autopilot.params;
        let c = self.vehicle.autopilot.thrust_curve();
        let hover = (self.vehicle.plant.params().vehicle_mass_kg
            * self.vehicle.plant.params().gravity_mps2
            / c.max_thrust_n) as f32;
        match self.config.flavor {
            Flavor::Px4 => vec![
                (
                    "COM_OF_LOSS_T",
                    s.com_of_loss_t_s as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                ),
                (
                    "MIS_TAKEOFF_ALT",
                    s.takeoff_altitude_m as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                ),
                (
                    "MPC_LAND_SPEED",
                    s.land_speed_mps as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                ),
                ("MPC_THR_HOVER", hover, MavParamType::MAV_PARAM_TYPE_REAL32),
                (
                    "THR_MDL_FAC",
                    c.model_factor as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                ),
            ],
            Flavor::Ardupilot => vec![
                (
                    "ATC_ANGLE_BOOST",
                    if s.angle_boost { 1.0 } else { 0.0 },
                    MavParamType::MAV_PARAM_TYPE_INT8,
                ),
                (
                    "GUID_OPTIONS",
                    s.guid_options as f32,
                    MavParamType::MAV_PARAM_TYPE_INT32,
                ),
                (
                    "GUID_TIMEOUT",
                    s.guid_timeout_s as f32,
                    MavParamType::MAV_PARAM_TYPE_REAL32,
                ),
                (
                    "LAND_SPEED",
                    (s.land_speed_mps * 100.0) as f32,
                    MavParamType::MAV_PARAM_TYPE_INT16,
                ),
                ("MOT_THST_HOVER", hover, MavParamType::MAV_PARAM_TYPE_REAL32),
                (
                    "PILOT_SPEED_UP",
                    (s.climb_speed_mps * 100.0) as f32,
                    MavParamType::MAV_PARAM_TYPE_INT16,
                ),
            ],
        }
    }

    pub(super) fn set_param(&mut self, id: &str, value: f32) -> bool {
        if !value.is_finite() {
            return false;
        }
        let v = f64::from(value);
        let s = &mut self.vehicle.autopilot.params;
        match (self.config.flavor, id) {
            (Flavor::Px4, "COM_OF_LOSS_T") if v >= 0.0 => s.com_of_loss_t_s = v,
            (Flavor::Px4, "MIS_TAKEOFF_ALT") if v > 0.0 => s.takeoff_altitude_m = v,
            (Flavor::Px4, "MPC_LAND_SPEED") if v > 0.0 => s.land_speed_mps = v,
            (Flavor::Ardupilot, "ATC_ANGLE_BOOST") => s.angle_boost = v != 0.0,
            (Flavor::Ardupilot, "GUID_OPTIONS") if v >= 0.0 => s.guid_options = v as u32,
            (Flavor::Ardupilot, "GUID_TIMEOUT") if v >= 0.0 => s.guid_timeout_s = v,
            (Flavor::Ardupilot, "LAND_SPEED") if v > 0.0 => s.land_speed_mps = v / 100.0,
            (Flavor::Ardupilot, "PILOT_SPEED_UP") if v > 0.0 => s.climb_speed_mps = v / 100.0,
            _ => return false,
        }
        true
    }

    pub(super) fn param_value(&self, index: usize) -> Option<MavMessage> {
        let all = self.params();
        let (name, value, kind) = *all.get(index)?;
        Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
            param_value: value,
            param_count: all.len() as u16,
            param_index: index as u16,
            param_id: name.into(),
            param_type: kind,
        }))
    }

    pub(super) fn send_all_params(&mut self, link: usize) {
        for i in 0..self.params().len() {
            if let Some(m) = self.param_value(i) {
                self.send(Some(link), AUTOPILOT_COMPONENT, &m);
            }
        }
    }

    pub(super) fn send_param(&mut self, link: Option<usize>, index: Option<usize>, id: &str) {
        let index = index.or_else(|| self.params().iter().position(|(n, _, _)| *n == id));
        match index.and_then(|i| self.param_value(i)) {
            Some(m) => self.send(link, AUTOPILOT_COMPONENT, &m),
            None => self.notice(true, &format!("Unknown parameter {id}")),
        }
    }
}
