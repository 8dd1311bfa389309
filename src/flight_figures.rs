//! Figures of a flight beyond tracking and compliance, read from its logs: how much the setpoints
//! move from one to the next ([`SetpointSteps`]), and how far the vehicle's state the bridge flew
//! on stood from the truth ([`EstimateErrors`]). A noisy state estimate shows in both; the second
//! is what `--vehicle-state outdoor-gps` is matched by (docs/own-airframe.md, "Outdoors").

use crate::record::Row;
use serde::{Deserialize, Serialize};
use slungload_sitl::{Quat, Vec3};

/// How far one setpoint is from the one before, over a flight's engaged setpoints.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct SetpointSteps {
    /// Engaged setpoints measured.
    pub setpoints: usize,
    /// RMS of the attitude's change from one setpoint to the next, deg.
    pub attitude_rms_deg: f64,
    /// Its 99th percentile, deg.
    pub attitude_p99_deg: f64,
    /// RMS of the thrust's change, N.
    pub thrust_rms_n: f64,
    /// Hold setpoints sent between the first engaged setpoint of the window and its last.
    pub holds_while_engaged: usize,
}

/// A row of the bridge's `setpoints.csv`, as read here.
#[derive(Debug, Deserialize)]
struct SetpointLine {
    autopilot_time_s: f64,
    q_w: f64,
    q_x: f64,
    q_y: f64,
    q_z: f64,
    thrust_n: f64,
    mode: String,
}

impl SetpointSteps {
    /// Over the engaged setpoints of `setpoints_csv` sent in `window` (autopilot time, s): each
    /// step between two consecutive engaged setpoints.
    pub fn read(setpoints_csv: &std::path::Path, window: (f64, f64)) -> Result<Self, csv::Error> {
        let rows: Vec<SetpointLine> = csv::Reader::from_path(setpoints_csv)?
            .deserialize()
            .collect::<Result<_, _>>()?;
        let inside: Vec<&SetpointLine> = rows
            .iter()
            .filter(|r| r.autopilot_time_s >= window.0 && r.autopilot_time_s <= window.1)
            .collect();
        let engaged: Vec<(Quat, f64)> = inside
            .iter()
            .filter(|r| r.mode == "engaged")
            .map(|r| {
                let q = nalgebra::Quaternion::new(r.q_w, r.q_x, r.q_y, r.q_z);
                (Quat::from_quaternion(q), r.thrust_n)
            })
            .collect();
        let first = inside.iter().position(|r| r.mode == "engaged");
        let last = inside.iter().rposition(|r| r.mode == "engaged");
        let holds_while_engaged = match (first, last) {
            (Some(a), Some(b)) => inside[a..=b]
                .iter()
                .filter(|r| r.mode.starts_with("hold"))
                .count(),
            _ => 0,
        };
        Ok(Self {
            holds_while_engaged,
            ..Self::of(&engaged)
        })
    }

    /// Over consecutive (attitude, thrust N) setpoints.
    pub fn of(setpoints: &[(Quat, f64)]) -> Self {
        let mut angles: Vec<f64> = setpoints
            .windows(2)
            .map(|w| w[0].0.angle_to(&w[1].0).to_degrees())
            .collect();
        let thrusts: Vec<f64> = setpoints.windows(2).map(|w| w[1].1 - w[0].1).collect();
        let attitude_rms_deg = crate::summary::rms(&angles);
        angles.sort_by(f64::total_cmp);
        let attitude_p99_deg = angles
            .get(((angles.len() as f64 * 0.99) as usize).min(angles.len().saturating_sub(1)))
            .copied()
            .unwrap_or(0.0);
        Self {
            setpoints: setpoints.len(),
            attitude_rms_deg,
            attitude_p99_deg,
            thrust_rms_n: crate::summary::rms(&thrusts),
            holds_while_engaged: 0,
        }
    }
}

/// The vehicle's state as the bridge flew on it, against the truth at the same instants.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct EstimateErrors {
    /// States compared.
    pub samples: usize,
    /// RMS of the position's error (all axes), m.
    pub position_rms_m: f64,
    /// RMS of its horizontal part, m.
    pub horizontal_position_rms_m: f64,
    /// RMS of the velocity's error, m/s.
    pub velocity_rms_mps: f64,
    /// RMS of the position error's change from one state to the next, m.
    pub position_step_rms_m: f64,
    /// RMS of the velocity error's change from one state to the next, m/s.
    pub velocity_step_rms_mps: f64,
    /// The lag at which the velocity error's autocorrelation (mean removed, per axis, averaged)
    /// falls below 1/e, s.
    pub velocity_correlation_s: f64,
    /// The same of the position error, s (at most the window: the slow part outlasts a flight).
    pub position_correlation_s: f64,
}

impl EstimateErrors {
    /// Over the bridge's `states` (its `state.csv` rows) in `window`, against `truth` (the
    /// plant's `state.csv`, sorted by time) at each state's instant.
    pub fn of<'a>(
        states: impl IntoIterator<Item = &'a Row>,
        truth: &[Row],
        window: (f64, f64),
    ) -> Self {
        let mut times = Vec::new();
        let mut position = Vec::new();
        let mut velocity = Vec::new();
        for r in states
            .into_iter()
            .filter(|r| r.t >= window.0 && r.t <= window.1)
        {
            let Some((p, v)) = truth_at(truth, r.t) else {
                continue;
            };
            times.push(r.t);
            position.push(r.vehicle_position() - p);
            velocity.push(Vec3::new(r.v_v_x, r.v_v_y, r.v_v_z) - v);
        }
        let norms = |e: &[Vec3]| e.iter().map(|x| x.norm()).collect::<Vec<_>>();
        let steps = |e: &[Vec3]| {
            e.windows(2)
                .map(|w| (w[1] - w[0]).norm())
                .collect::<Vec<_>>()
        };
        let horizontal: Vec<f64> = position.iter().map(|e| e.xy().norm()).collect();
        let period_s = match (times.first(), times.last()) {
            (Some(a), Some(b)) if times.len() > 1 => (b - a) / (times.len() - 1) as f64,
            _ => 0.0,
        };
        Self {
            samples: times.len(),
            position_rms_m: crate::summary::rms(&norms(&position)),
            horizontal_position_rms_m: crate::summary::rms(&horizontal),
            velocity_rms_mps: crate::summary::rms(&norms(&velocity)),
            position_step_rms_m: crate::summary::rms(&steps(&position)),
            velocity_step_rms_mps: crate::summary::rms(&steps(&velocity)),
            velocity_correlation_s: correlation_time(&velocity) * period_s,
            position_correlation_s: correlation_time(&position) * period_s,
        }
    }
}

/// The truth's vehicle position and velocity at `t`, interpolated between its rows.
fn truth_at(truth: &[Row], t: f64) -> Option<(Vec3, Vec3)> {
    let i = truth.partition_point(|r| r.t < t);
    let (a, b) = (truth.get(i.checked_sub(1)?)?, truth.get(i)?);
    let s = if b.t > a.t {
        (t - a.t) / (b.t - a.t)
    } else {
        0.0
    };
    let velocity = |r: &Row| Vec3::new(r.v_v_x, r.v_v_y, r.v_v_z);
    Some((
        a.vehicle_position().lerp(&b.vehicle_position(), s),
        velocity(a).lerp(&velocity(b), s),
    ))
}

/// The first lag, in samples, at which the autocorrelation of `e` (mean removed, averaged over the
/// axes) falls below 1/e; the series' length if it never does.
fn correlation_time(e: &[Vec3]) -> f64 {
    let n = e.len();
    if n < 3 {
        return 0.0;
    }
    let mean = e.iter().sum::<Vec3>() / n as f64;
    let centred: Vec<Vec3> = e.iter().map(|x| x - mean).collect();
    let at = |lag: usize| -> f64 {
        centred[..n - lag]
            .iter()
            .zip(&centred[lag..])
            .map(|(a, b)| a.dot(b))
            .sum::<f64>()
            / (n - lag) as f64
    };
    let zero = at(0);
    if zero <= 0.0 {
        return 0.0;
    }
    (1..n)
        .find(|&lag| at(lag) / zero < (-1.0f64).exp())
        .unwrap_or(n) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A steady setpoint does not move; one that turns by 1 deg and gains 0.1 N a step moves by that.
    #[test]
    fn setpoint_steps_measure_each_change() {
        let still = vec![(Quat::identity(), 30.0); 10];
        let s = SetpointSteps::of(&still);
        assert_eq!((s.attitude_rms_deg, s.thrust_rms_n), (0.0, 0.0));
        let turning: Vec<(Quat, f64)> = (0..10)
            .map(|i| {
                let angle = f64::from(i).to_radians();
                (
                    Quat::from_axis_angle(&Vec3::x_axis(), angle),
                    30.0 + 0.1 * f64::from(i),
                )
            })
            .collect();
        let s = SetpointSteps::of(&turning);
        assert!((s.attitude_rms_deg - 1.0).abs() < 1e-9, "{s:?}");
        assert!((s.attitude_p99_deg - 1.0).abs() < 1e-9, "{s:?}");
        assert!((s.thrust_rms_n - 0.1).abs() < 1e-9, "{s:?}");
    }

    /// A first-order Gauss-Markov error of correlation time tau reads about tau; white noise reads
    /// one sample.
    #[test]
    fn the_correlation_time_of_a_markov_process_is_its_time_constant() {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let (dt, tau) = (0.01f64, 0.5f64);
        let decay = (-dt / tau).exp();
        let mut x = Vec3::zeros();
        let mut markov = Vec::new();
        let mut white = Vec::new();
        for _ in 0..100_000 {
            let mut draw = || {
                let z: f64 = StandardNormal.sample(&mut rng);
                z
            };
            let kick = Vec3::new(draw(), draw(), draw());
            x = x * decay + kick * (1.0 - decay * decay).sqrt();
            markov.push(x);
            white.push(Vec3::new(draw(), draw(), draw()));
        }
        let measured = correlation_time(&markov) * dt;
        assert!((measured / tau - 1.0).abs() < 0.1, "{measured}");
        assert_eq!(correlation_time(&white), 1.0);
    }
}
