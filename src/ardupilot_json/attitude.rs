//! How closely our SITL's autopilot model (`slungload_sitl::autopilot`) tracks attitude like the real
//! firmware: the bridge's attitude setpoints of a flight on the firmware, replayed into our plant
//! flown by the model, and the tracking of both measured the same way.
//!
//! - **Error**: RMS of the tilt error, the angle between the setpoint's and the body's thrust axes.
//! - **Lag**: the delay that best maps the setpoint's roll and pitch onto the body's (least squares
//!   over 0-300 ms, in 1 ms steps).

use crate::output::{read_state_csv, OutputError};
use crate::record::Row;
use crate::scenario::Scenario;
use serde::Serialize;
use slungload_sitl::plant::ExternalInputs;
use slungload_sitl::{AttitudeGains, AttitudeTarget, Plant, PlantState, Quat, Vec3};
use std::path::Path;
use thiserror::Error;

/// Why the comparison could not be made.
#[derive(Debug, Error)]
pub enum CompareError {
    /// A log.
    #[error(transparent)]
    Output(#[from] OutputError),
    /// The scenario.
    #[error(transparent)]
    Scenario(#[from] crate::scenario::ScenarioError),
    /// The logs hold no engaged flight.
    #[error("no engaged flight in the logs")]
    NoFlight,
}

/// One autopilot's attitude tracking of the setpoints.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Tracking {
    /// RMS tilt error, rad.
    pub tilt_error_rms_rad: f64,
    /// Delay of roll and pitch behind the setpoint, s.
    pub lag_s: f64,
}

/// The firmware against our model under the same setpoints.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct AttitudeComparison {
    /// Setpoints compared.
    pub samples: usize,
    /// The ArduCopter firmware, in the flight.
    pub firmware: Tracking,
    /// Our model (`gains`), the same setpoints replayed into our plant.
    pub model: Tracking,
}

/// Tilt error and lag of `actual` (body attitudes) against `setpoints`, both sampled every `dt_s`.
fn tracking(setpoints: &[Quat], actual: &[Quat], dt_s: f64) -> Tracking {
    let axis = |q: &Quat| *q * Vec3::z();
    let tilt: Vec<f64> = setpoints
        .iter()
        .zip(actual)
        .map(|(s, a)| axis(s).angle(&axis(a)))
        .collect();
    let rp = |q: &Quat| {
        let (r, p, _) = q.euler_angles();
        (r, p)
    };
    let (sp, ac): (Vec<_>, Vec<_>) = (
        setpoints.iter().map(rp).collect(),
        actual.iter().map(rp).collect(),
    );
    let max_shift = ((0.3 / dt_s).round() as usize).min(sp.len() / 2);
    let cost = |shift: usize| {
        (shift..sp.len())
            .map(|k| {
                let (s, a) = (sp[k - shift], ac[k]);
                (a.0 - s.0).powi(2) + (a.1 - s.1).powi(2)
            })
            .sum::<f64>()
            / (sp.len() - shift) as f64
    };
    let best = (0..=max_shift)
        .min_by(|a, b| cost(*a).total_cmp(&cost(*b)))
        .unwrap_or(0);
    Tracking {
        tilt_error_rms_rad: crate::summary::rms(&tilt),
        lag_s: best as f64 * dt_s,
    }
}

/// The row in force at `t`: the last one at or before it (a setpoint holds until the next).
fn at(rows: &[Row], t: f64) -> Option<&Row> {
    let i = rows.partition_point(|r| r.t <= t);
    i.checked_sub(1).and_then(|i| rows.get(i))
}

/// Compares, over the engaged part of a firmware flight in `out` (bridge/state.csv, sitl/state.csv),
/// the firmware with our model flying `gains` (the scenario's when `None`). `clock_offset_s` is the
/// firmware's clock minus the physics time (the bridge logs on the firmware's clock).
pub fn compare(
    out: &Path,
    clock_offset_s: f64,
    gains: Option<AttitudeGains>,
) -> Result<AttitudeComparison, CompareError> {
    let truth = read_state_csv(&out.join("sitl/state.csv"))?;
    let bridge: Vec<Row> = read_state_csv(&out.join("bridge/state.csv"))?
        .into_iter()
        .filter(|r| r.mode == "engaged")
        .collect();
    let scenario = Scenario::load("paper")?;
    let dt = 0.01;
    let (Some(first), Some(last)) = (bridge.first(), bridge.last()) else {
        return Err(CompareError::NoFlight);
    };
    let (t0, t1) = (first.t - clock_offset_s, last.t - clock_offset_s);
    let times: Vec<f64> = (0..)
        .map(|k| t0 + 0.5 + f64::from(k) * dt)
        .take_while(|t| *t < t1)
        .collect();
    // Setpoints on the physics clock; the firmware's attitude from the truth log.
    let setpoint_at = |t: f64| at(&bridge, t + clock_offset_s);
    let mut setpoints = Vec::new();
    let mut firmware = Vec::new();
    for &t in &times {
        if let (Some(s), Some(a)) = (setpoint_at(t), at(&truth, t)) {
            setpoints.push(s.setpoint_attitude());
            firmware.push(a.attitude());
        }
    }
    // The model: our plant from the truth at the start, its autopilot flying the same setpoints.
    let mut params = scenario.plant;
    if let Some(g) = gains {
        params.autopilot = g;
    }
    let start = times
        .first()
        .and_then(|t| at(&truth, *t))
        .ok_or(CompareError::NoFlight)?;
    let state = PlantState {
        vehicle_position_ned_m: start.vehicle_position(),
        vehicle_velocity_ned_mps: Vec3::new(start.v_v_x, start.v_v_y, start.v_v_z),
        vehicle_attitude: start.attitude(),
        vehicle_rate_frd_radps: Vec3::zeros(),
        load_position_ned_m: start.load_position(),
        load_velocity_ned_mps: Vec3::new(start.v_l_x, start.v_l_y, start.v_l_z),
    };
    let mut plant = Plant::new(params, state);
    let physics_dt = 1.0 / scenario.physics_rate_hz;
    let mut model = Vec::new();
    let mut t = times.first().copied().unwrap_or(t0);
    for &sample in &times {
        while t < sample - 1e-9 {
            if let Some(s) = setpoint_at(t) {
                let target = AttitudeTarget {
                    attitude: s.setpoint_attitude(),
                    thrust_n: s.sp_thrust_n,
                    body_rate_ff_radps: None,
                };
                plant.step(&target, &ExternalInputs::default(), physics_dt);
            }
            t += physics_dt;
        }
        model.push(plant.state().vehicle_attitude);
    }
    let n = setpoints.len().min(model.len());
    Ok(AttitudeComparison {
        samples: n,
        firmware: tracking(&setpoints[..n], &firmware[..n], dt),
        model: tracking(&setpoints[..n], &model[..n], dt),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A copy of the setpoints delayed by 70 ms has that lag and a matching error.
    #[test]
    fn a_delayed_copy_has_that_lag() {
        let dt = 0.01;
        let sp: Vec<Quat> = (0..500)
            .map(|k| {
                Quat::from_euler_angles(
                    0.2 * (f64::from(k) * dt * 3.0).sin(),
                    0.1 * (f64::from(k) * dt * 2.0).cos(),
                    0.0,
                )
            })
            .collect();
        let mut delayed = vec![sp[0]; 7];
        delayed.extend_from_slice(&sp[..sp.len() - 7]);
        let t = tracking(&sp, &delayed, dt);
        assert!((t.lag_s - 0.07).abs() < 1e-9, "{t:?}");
        assert!(t.tilt_error_rms_rad > 0.01);
        assert_eq!(tracking(&sp, &sp, dt).lag_s, 0.0);
    }
}
