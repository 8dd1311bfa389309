//! One row of `state.csv`: the flight at one control step. Column names are a public interface
//! (pandas, PlotJuggler and our own tests read them): SI units, NED, quaternions scalar first
//! rotating body FRD to NED. A value that does not exist (no estimator in the baseline) is an empty
//! cell, which pandas reads as NaN and PlotJuggler skips.

use serde::{Deserialize, Serialize};
use slungload_core::load_identification::LoadIdentificationStatus;
use slungload_core::{Quat, Vec3};

/// A row of `state.csv`. Columns only a controller knows (`p_ref`, `p_des`, `f_hat`, `q_d`) are
/// empty in the SITL's ground truth, and the true force `f_ext` is empty in the bridge's log.
#[allow(missing_docs)]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// Time since the start, s.
    pub t: f64,
    pub p_l_x: f64,
    pub p_l_y: f64,
    pub p_l_z: f64,
    pub v_l_x: f64,
    pub v_l_y: f64,
    pub v_l_z: f64,
    pub p_v_x: f64,
    pub p_v_y: f64,
    pub p_v_z: f64,
    pub v_v_x: f64,
    pub v_v_y: f64,
    pub v_v_z: f64,
    /// Cable direction, vehicle to load.
    pub q_x: f64,
    pub q_y: f64,
    pub q_z: f64,
    /// Cable angular velocity, rad/s.
    pub w_l_x: f64,
    pub w_l_y: f64,
    pub w_l_z: f64,
    pub att_w: f64,
    pub att_x: f64,
    pub att_y: f64,
    pub att_z: f64,
    pub p_ref_x: Option<f64>,
    pub p_ref_y: Option<f64>,
    pub p_ref_z: Option<f64>,
    pub p_des_x: Option<f64>,
    pub p_des_y: Option<f64>,
    pub p_des_z: Option<f64>,
    /// True scheduled external force on the load, N (without the random `d1`).
    pub f_ext_x: Option<f64>,
    pub f_ext_y: Option<f64>,
    pub f_ext_z: Option<f64>,
    /// Estimated external force, N (empty when no estimator runs).
    pub f_hat_x: Option<f64>,
    pub f_hat_y: Option<f64>,
    pub f_hat_z: Option<f64>,
    /// Thrust the plant's rotors make now, N.
    pub thrust_n: f64,
    pub sp_w: f64,
    pub sp_x: f64,
    pub sp_y: f64,
    pub sp_z: f64,
    /// Setpoint thrust, N.
    pub sp_thrust_n: f64,
    /// Cable tension, N.
    pub tension_n: f64,
    /// `transferred` or `baseline`.
    pub mode: String,
    /// Commanded cable direction `q_d`.
    pub q_d_x: Option<f64>,
    pub q_d_y: Option<f64>,
    pub q_d_z: Option<f64>,
    /// 1 when the tilt or thrust limit cut the request.
    pub sp_saturated: u8,
    /// Load mass the controller uses, identified online, kg (empty without an estimator).
    #[serde(default)]
    pub m_l_hat_kg: Option<f64>,
    /// 1 when the load mass adapted at this step, 0 when frozen.
    #[serde(default)]
    pub m_l_adapting: Option<u8>,
    /// Cable length measured from the positions, low-passed, m.
    #[serde(default)]
    pub cable_length_meas_m: Option<f64>,
    /// Thrust the rotors make per newton commanded, as identified online.
    #[serde(default)]
    pub thrust_scale_hat: Option<f64>,
    /// The air's velocity at the vehicle, NED, m/s: the wind whose drag acts on both bodies (0 in
    /// still air; empty where the writer does not know it, as in the bridge's log).
    #[serde(default)]
    pub wind_n_mps: Option<f64>,
    #[serde(default)]
    pub wind_e_mps: Option<f64>,
    #[serde(default)]
    pub wind_d_mps: Option<f64>,
}

/// The parts of a row, named for what they are.
pub struct RowParts<'a> {
    pub t: f64,
    pub load_position: &'a Vec3,
    pub load_velocity: &'a Vec3,
    pub vehicle_position: &'a Vec3,
    pub vehicle_velocity: &'a Vec3,
    pub cable_dir: &'a Vec3,
    pub cable_rate: &'a Vec3,
    pub attitude: &'a Quat,
    pub reference: Option<&'a Vec3>,
    pub desired: Option<&'a Vec3>,
    pub force_true: Option<&'a Vec3>,
    pub force_estimate: Option<&'a Vec3>,
    pub thrust_n: f64,
    pub setpoint_attitude: &'a Quat,
    pub setpoint_thrust_n: f64,
    pub tension_n: f64,
    pub mode: &'a str,
    pub cable_dir_desired: Option<&'a Vec3>,
    pub saturated: bool,
}

impl From<RowParts<'_>> for Row {
    fn from(p: RowParts<'_>) -> Self {
        let a = p.attitude.quaternion();
        let s = p.setpoint_attitude.quaternion();
        Row {
            t: p.t,
            p_l_x: p.load_position.x,
            p_l_y: p.load_position.y,
            p_l_z: p.load_position.z,
            v_l_x: p.load_velocity.x,
            v_l_y: p.load_velocity.y,
            v_l_z: p.load_velocity.z,
            p_v_x: p.vehicle_position.x,
            p_v_y: p.vehicle_position.y,
            p_v_z: p.vehicle_position.z,
            v_v_x: p.vehicle_velocity.x,
            v_v_y: p.vehicle_velocity.y,
            v_v_z: p.vehicle_velocity.z,
            q_x: p.cable_dir.x,
            q_y: p.cable_dir.y,
            q_z: p.cable_dir.z,
            w_l_x: p.cable_rate.x,
            w_l_y: p.cable_rate.y,
            w_l_z: p.cable_rate.z,
            att_w: a.w,
            att_x: a.i,
            att_y: a.j,
            att_z: a.k,
            p_ref_x: p.reference.map(|v| v.x),
            p_ref_y: p.reference.map(|v| v.y),
            p_ref_z: p.reference.map(|v| v.z),
            p_des_x: p.desired.map(|v| v.x),
            p_des_y: p.desired.map(|v| v.y),
            p_des_z: p.desired.map(|v| v.z),
            f_ext_x: p.force_true.map(|f| f.x),
            f_ext_y: p.force_true.map(|f| f.y),
            f_ext_z: p.force_true.map(|f| f.z),
            f_hat_x: p.force_estimate.map(|f| f.x),
            f_hat_y: p.force_estimate.map(|f| f.y),
            f_hat_z: p.force_estimate.map(|f| f.z),
            thrust_n: p.thrust_n,
            sp_w: s.w,
            sp_x: s.i,
            sp_y: s.j,
            sp_z: s.k,
            sp_thrust_n: p.setpoint_thrust_n,
            tension_n: p.tension_n,
            mode: p.mode.to_string(),
            q_d_x: p.cable_dir_desired.map(|v| v.x),
            q_d_y: p.cable_dir_desired.map(|v| v.y),
            q_d_z: p.cable_dir_desired.map(|v| v.z),
            sp_saturated: p.saturated as u8,
            m_l_hat_kg: None,
            m_l_adapting: None,
            cable_length_meas_m: None,
            thrust_scale_hat: None,
            wind_n_mps: None,
            wind_e_mps: None,
            wind_d_mps: None,
        }
    }
}

impl Row {
    /// Fills the load identification's columns from the controller's output.
    pub fn set_load_identification(&mut self, status: Option<&LoadIdentificationStatus>) {
        self.m_l_hat_kg = status.map(|s| s.load_mass_kg);
        self.m_l_adapting = status.map(|s| s.adapting as u8);
        self.cable_length_meas_m = status.map(|s| s.cable_length_measured_m);
        self.thrust_scale_hat = status.map(|s| s.thrust_scale);
    }
    /// Fills the wind's columns (the simulator and the SITL know the air; the bridge does not).
    pub fn set_wind(&mut self, wind_ned_mps: Option<&Vec3>) {
        self.wind_n_mps = wind_ned_mps.map(|w| w.x);
        self.wind_e_mps = wind_ned_mps.map(|w| w.y);
        self.wind_d_mps = wind_ned_mps.map(|w| w.z);
    }
    /// The wind at the vehicle, where the writer knew it.
    pub fn wind(&self) -> Option<Vec3> {
        Some(Vec3::new(
            self.wind_n_mps?,
            self.wind_e_mps?,
            self.wind_d_mps?,
        ))
    }
    /// Load position.
    pub fn load_position(&self) -> Vec3 {
        Vec3::new(self.p_l_x, self.p_l_y, self.p_l_z)
    }
    /// Vehicle position.
    pub fn vehicle_position(&self) -> Vec3 {
        Vec3::new(self.p_v_x, self.p_v_y, self.p_v_z)
    }
    /// Reference `p_ref`, where a controller logged one.
    pub fn reference(&self) -> Option<Vec3> {
        Some(Vec3::new(self.p_ref_x?, self.p_ref_y?, self.p_ref_z?))
    }
    /// Compliant desired position `p_des`, where a controller logged one.
    pub fn desired(&self) -> Option<Vec3> {
        Some(Vec3::new(self.p_des_x?, self.p_des_y?, self.p_des_z?))
    }
    /// True external force, where the writer knew it (the simulator, the SITL; not the bridge).
    pub fn force_true(&self) -> Option<Vec3> {
        Some(Vec3::new(self.f_ext_x?, self.f_ext_y?, self.f_ext_z?))
    }
    /// Estimated external force, if an estimator ran.
    pub fn force_estimate(&self) -> Option<Vec3> {
        Some(Vec3::new(self.f_hat_x?, self.f_hat_y?, self.f_hat_z?))
    }
    /// Vehicle attitude.
    pub fn attitude(&self) -> Quat {
        Quat::from_quaternion(nalgebra::Quaternion::new(
            self.att_w, self.att_x, self.att_y, self.att_z,
        ))
    }
    /// Setpoint attitude.
    pub fn setpoint_attitude(&self) -> Quat {
        Quat::from_quaternion(nalgebra::Quaternion::new(
            self.sp_w, self.sp_x, self.sp_y, self.sp_z,
        ))
    }
    /// Cable direction.
    pub fn cable_dir(&self) -> Vec3 {
        Vec3::new(self.q_x, self.q_y, self.q_z)
    }
    /// Commanded cable direction, where a controller logged one.
    pub fn cable_dir_desired(&self) -> Option<Vec3> {
        Some(Vec3::new(self.q_d_x?, self.q_d_y?, self.q_d_z?))
    }
}
