//! The figures of a flight (`summary.json`), computed from its rows.

use crate::record::Row;
use crate::scenario::Scenario;
use serde::{Deserialize, Serialize};
use slungload_core::Vec3;

/// How much of the end of a hold its figures average over, s: the estimate and the desired position
/// are noisy sample to sample (the estimator sees every disturbance draw), and a figure read off a
/// single sample would measure that noise, not how well the hold converged.
pub const HOLD_AVERAGE_S: f64 = 0.5;

/// Figures at the end of one constant-force hold, averaged over its last [`HOLD_AVERAGE_S`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HoldFigures {
    /// Time of the end of the hold, s.
    pub t_s: f64,
    /// True external force, N, NED.
    pub f_ext_n: [f64; 3],
    /// Estimated force, N, NED (absent without an estimator).
    pub f_hat_n: Option<[f64; 3]>,
    /// `|f_hat - f_ext|`, N.
    pub estimation_error_n: Option<f64>,
    /// `p_des - p_ref`, m: how far the admittance filter moved the desired position.
    pub compliant_offset_m: [f64; 3],
    /// `K^-1 f_ext`, m: the compliance asked for.
    pub expected_offset_m: [f64; 3],
    /// `|(p_des - p_ref) - K^-1 f_ext| / |K^-1 f_ext|`.
    pub compliance_error_ratio: f64,
    /// `|p_L - p_ref|`, m: how far the load actually yielded.
    pub load_displacement_m: f64,
    /// The force that the vehicle estimate's tilt error puts into the estimate, N, NED:
    /// `T (r3_est - r3_true)`, the thrust along the body axis the estimator is told less along the
    /// one it has. No estimator on that state can tell it from a push (an EKF's tilt error of 0.4
    /// degrees at 30 N is 0.2 N). Absent where the truth is not known.
    #[serde(default)]
    pub estimate_attitude_force_n: Option<[f64; 3]>,
    /// The compliance error with that force taken as one the admittance filter rightly yields to:
    /// `|(p_des - p_ref) - K^-1 (f_ext + f_att)| / |K^-1 f_ext|`.
    #[serde(default)]
    pub compliance_error_beyond_attitude: Option<f64>,
}

/// One control step as the hold figures read it, NED.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoldSample {
    /// Time, s.
    pub t_s: f64,
    /// The reference `p_ref`, m.
    pub reference: Vec3,
    /// The compliant desired position `p_des`, m.
    pub desired: Vec3,
    /// The true external force, N.
    pub force_true: Vec3,
    /// The estimated force, N (`None` without an estimator).
    pub force_estimate: Option<Vec3>,
    /// The load's true position, m.
    pub load_position: Vec3,
}

impl HoldFigures {
    /// The figures of the hold that ends at `release_s`, from `rows` (time-ordered, holding the
    /// true force, the reference and the desired position), each with the load's true position,
    /// and the admittance stiffness `K` per axis. `None` when no row falls in the window or a row
    /// lacks a field.
    pub fn over<'a>(
        rows: impl IntoIterator<Item = (&'a Row, Vec3)>,
        release_s: f64,
        stiffness: &Vec3,
    ) -> Option<Self> {
        let window = hold_window(release_s);
        let samples = rows
            .into_iter()
            .filter(|(r, _)| window.contains(&r.t))
            .map(|(row, load_position)| {
                Some(HoldSample {
                    t_s: row.t,
                    reference: row.reference()?,
                    desired: row.desired()?,
                    force_true: row.force_true()?,
                    force_estimate: row.force_estimate(),
                    load_position,
                })
            })
            .collect::<Option<Vec<_>>>()?;
        Self::of_samples(samples, release_s, stiffness)
    }

    /// As [`HoldFigures::over`], from the samples themselves (those outside the hold's last
    /// [`HOLD_AVERAGE_S`] are skipped).
    pub fn of_samples(
        samples: impl IntoIterator<Item = HoldSample>,
        release_s: f64,
        stiffness: &Vec3,
    ) -> Option<Self> {
        let window = hold_window(release_s);
        let mut n = 0.0;
        let (mut f, mut offset, mut displacement) = (Vec3::zeros(), Vec3::zeros(), Vec3::zeros());
        let mut f_hat = Some(Vec3::zeros());
        let mut t_s = None;
        for sample in samples.into_iter().filter(|s| window.contains(&s.t_s)) {
            f += sample.force_true;
            offset += sample.desired - sample.reference;
            displacement += sample.load_position - sample.reference;
            f_hat = f_hat.zip(sample.force_estimate).map(|(sum, e)| sum + e);
            n += 1.0;
            t_s = Some(sample.t_s);
        }
        let t_s = t_s?;
        let (f, offset, displacement) = (f / n, offset / n, displacement / n);
        let f_hat = f_hat.map(|sum| sum / n);
        let expected = f.component_div(stiffness);
        Some(HoldFigures {
            t_s,
            f_ext_n: arr(&f),
            f_hat_n: f_hat.as_ref().map(arr),
            estimation_error_n: f_hat.map(|e| (e - f).norm()),
            compliant_offset_m: arr(&offset),
            expected_offset_m: arr(&expected),
            compliance_error_ratio: (offset - expected).norm() / expected.norm().max(1e-12),
            load_displacement_m: displacement.norm(),
            estimate_attitude_force_n: None,
            compliance_error_beyond_attitude: None,
        })
    }

    /// These figures with `force` (N, NED) as [`Self::estimate_attitude_force_n`], for an
    /// admittance of stiffness `K` per axis.
    pub fn with_attitude_force(self, force: Vec3, stiffness: &Vec3) -> Self {
        let expected = Vec3::from(self.expected_offset_m);
        let yielded = Vec3::from(self.compliant_offset_m);
        let with_force = expected + force.component_div(stiffness);
        Self {
            estimate_attitude_force_n: Some(arr(&force)),
            compliance_error_beyond_attitude: Some(
                (yielded - with_force).norm() / expected.norm().max(1e-12),
            ),
            ..self
        }
    }

    /// `|f_hat - f_ext - f_att|`, N: the estimate's error beyond what the vehicle estimate's
    /// attitude error puts into it (`None` without an estimate or without that force).
    pub fn estimation_error_beyond_attitude_n(&self) -> Option<f64> {
        let f_att = Vec3::from(self.estimate_attitude_force_n?);
        Some((Vec3::from(self.f_hat_n?) - Vec3::from(self.f_ext_n) - f_att).norm())
    }

    /// Whether a row at `t_s` falls in the window these figures average over (the last
    /// [`HOLD_AVERAGE_S`] up to the hold's last sample).
    pub fn averages_over(&self, t_s: f64) -> bool {
        hold_window(self.t_s).contains(&t_s)
    }
}

/// The last [`HOLD_AVERAGE_S`] of a hold released at `release_s`.
fn hold_window(release_s: f64) -> std::ops::RangeInclusive<f64> {
    (release_s - HOLD_AVERAGE_S - 1e-9)..=(release_s + 1e-9)
}

/// The figures of a whole flight.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Scenario name.
    pub scenario: String,
    /// `transferred` or `baseline`.
    pub mode: String,
    /// The flight controller that was transferred.
    pub flight_controller: String,
    /// The estimator's momentum (`total` or `load`).
    pub estimator: String,
    /// How the estimate enters eq. 16 (`full` or `seed`).
    pub compensation: String,
    /// Disturbance seed.
    pub seed: u64,
    /// Whether `d1`, `d2` acted.
    pub disturbances: bool,
    /// Window of the tracking figure, s.
    pub tracking_window_s: [f64; 2],
    /// RMS of `|p_L - p_des|` over the window, m.
    pub tracking_rms_m: f64,
    /// Largest `|p_L - p_des|` over the window, m.
    pub tracking_max_m: f64,
    /// One entry per push.
    pub holds: Vec<HoldFigures>,
    /// Largest vehicle tilt, deg.
    pub max_tilt_deg: f64,
    /// Largest cable angle from vertical, deg.
    pub max_cable_angle_deg: f64,
    /// Smallest and largest cable tension, N.
    pub tension_range_n: [f64; 2],
    /// Share of control steps whose setpoint hit a limit.
    pub saturated_fraction: f64,
    /// Simulated seconds per wall-clock second (filled in by the command that timed the run).
    pub realtime_factor: Option<f64>,
    /// What the load identification ended with (absent in the baseline).
    pub identified: Option<Identified>,
}

/// What the load identification ended the flight with, against what the config said.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Identified {
    /// Identified load mass, kg.
    pub load_mass_kg: f64,
    /// Configured load mass, kg.
    pub configured_load_mass_kg: f64,
    /// Identified thrust made per newton commanded.
    pub thrust_scale: f64,
    /// Measured cable length, m.
    pub cable_length_m: f64,
    /// Configured cable length, m.
    pub configured_cable_length_m: f64,
}

fn arr(v: &Vec3) -> [f64; 3] {
    [v.x, v.y, v.z]
}

impl Summary {
    /// Computes the figures of `rows`, a flight of `scenario`.
    pub fn of(scenario: &Scenario, rows: &[Row], seed: u64, disturbances: bool) -> Self {
        let [w0, w1] = scenario.metrics.tracking_window_s;
        let errors: Vec<f64> = rows
            .iter()
            .filter(|r| r.t >= w0 - 1e-9 && r.t <= w1 + 1e-9)
            .filter_map(|r| Some((r.load_position() - r.desired()?).norm()))
            .collect();
        let tracking_rms_m = rms(&errors);
        let stiffness = Vec3::from(scenario.controller.admittance.stiffness_npm);
        let holds = scenario
            .external_force
            .pushes
            .iter()
            .filter_map(|push| {
                let rows = rows.iter().map(|r| (r, r.load_position()));
                HoldFigures::over(rows, push.release_s, &stiffness)
            })
            .collect();
        let max_tilt_deg = rows
            .iter()
            .map(|r| {
                (r.attitude() * Vec3::z())
                    .z
                    .clamp(-1.0, 1.0)
                    .acos()
                    .to_degrees()
            })
            .fold(0.0, f64::max);
        let max_cable_angle_deg = rows
            .iter()
            .map(|r| r.cable_dir().z.clamp(-1.0, 1.0).acos().to_degrees())
            .fold(0.0, f64::max);
        let tension_range_n = [
            rows.iter()
                .map(|r| r.tension_n)
                .fold(f64::INFINITY, f64::min),
            rows.iter().map(|r| r.tension_n).fold(0.0, f64::max),
        ];
        let c = &scenario.controller;
        Summary {
            scenario: scenario.name.clone(),
            mode: c.mode.name().to_string(),
            flight_controller: config_name(&c.flight_controller),
            estimator: config_name(&c.estimator.momentum),
            compensation: config_name(&c.compensation),
            seed,
            disturbances,
            tracking_window_s: [w0, w1],
            tracking_rms_m,
            tracking_max_m: errors.iter().copied().fold(0.0, f64::max),
            holds,
            max_tilt_deg,
            max_cable_angle_deg,
            tension_range_n,
            saturated_fraction: rows.iter().filter(|r| r.sp_saturated != 0).count() as f64
                / rows.len().max(1) as f64,
            realtime_factor: None,
            identified: rows.last().and_then(|r| {
                Some(Identified {
                    load_mass_kg: r.m_l_hat_kg?,
                    configured_load_mass_kg: c.system.load_mass_kg,
                    thrust_scale: r.thrust_scale_hat?,
                    cable_length_m: r.cable_length_meas_m?,
                    configured_cable_length_m: c.system.cable_length_m,
                })
            }),
        }
    }
}

/// The root mean square of `values` (0 for none).
pub fn rms(values: &[f64]) -> f64 {
    (values.iter().map(|e| e * e).sum::<f64>() / values.len().max(1) as f64).sqrt()
}

/// A config enum by the name it has in TOML (serde writes it as a bare string).
fn config_name<T: Serialize>(value: &T) -> String {
    serde_json::to_value(value)
        .ok()
        .and_then(|v| v.as_str().map(str::to_string))
        .unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hold whose estimate carries a push of 2 N north and 0.2 N east that the vehicle
    /// estimate's tilt error put there, on an admittance of 4 N/m that yielded to all of it.
    #[test]
    fn a_tilt_error_s_force_is_taken_out_of_the_estimate_and_the_compliance() {
        let stiffness = Vec3::new(4.0, 4.0, 4.0);
        let (push, tilt_force) = (Vec3::new(2.0, 0.0, 0.0), Vec3::new(0.0, 0.2, 0.0));
        let sample = |t_s| HoldSample {
            t_s,
            reference: Vec3::zeros(),
            desired: (push + tilt_force) / 4.0,
            force_true: push,
            force_estimate: Some(push + tilt_force),
            load_position: push / 4.0,
        };
        let hold = HoldFigures::of_samples(
            (0..50).map(|i| sample(9.5 + 0.01 * f64::from(i))),
            10.0,
            &stiffness,
        )
        .unwrap();
        assert!((hold.estimation_error_n.unwrap() - 0.2).abs() < 1e-9);
        assert!((hold.compliance_error_ratio - 0.1).abs() < 1e-9);
        assert_eq!(hold.estimation_error_beyond_attitude_n(), None);
        let hold = hold.with_attitude_force(tilt_force, &stiffness);
        assert!(hold.estimation_error_beyond_attitude_n().unwrap() < 1e-9);
        assert!(hold.compliance_error_beyond_attitude.unwrap() < 1e-9);
    }
}
