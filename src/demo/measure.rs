//! The figures of a flight, from its logs: tracking, each push's estimate and compliance, the
//! setpoints' steps and the vehicle estimate's errors against the ground truth, and the plots.

use super::{DemoError, DemoOptions, DemoSummary, Yardstick};
use crate::bridge::BridgeReport;
use crate::flight_figures::{EstimateErrors, SetpointSteps};
use crate::output;
use crate::record::Row;
use crate::sitl_server::SitlReport;
use crate::summary::HoldFigures;
use slungload_core::Vec3;
use std::path::Path;

/// The truth row nearest in time to `t`.
fn truth_at(truth: &[Row], t: f64) -> Option<&Row> {
    let i = truth.partition_point(|r| r.t < t);
    [i.checked_sub(1), Some(i)]
        .into_iter()
        .flatten()
        .filter_map(|i| truth.get(i))
        .min_by(|a, b| (a.t - t).abs().total_cmp(&(b.t - t).abs()))
}

/// The mean over `rows` of the force that the vehicle estimate's tilt error puts into the force
/// estimate ([`HoldFigures::estimate_attitude_force_n`]): the thrust the bridge knew (`thrust_n`)
/// along the body axis it was told, less along the true one.
fn attitude_force<'a>(rows: impl Iterator<Item = &'a Row>, truth: &[Row]) -> Option<Vec3> {
    let body_down = |r: &Row| r.attitude() * Vec3::z();
    let (sum, n) = rows
        .filter_map(|r| Some(r.thrust_n * (body_down(r) - body_down(truth_at(truth, r.t)?))))
        .fold((Vec3::zeros(), 0.0), |(sum, n), f| (sum + f, n + 1.0));
    (n > 0.0).then(|| sum / n)
}

pub(super) fn measure(
    options: &DemoOptions,
    yardstick: &Yardstick,
    bridge: BridgeReport,
    sitl: SitlReport,
) -> Result<DemoSummary, DemoError> {
    let flight = measure_flight(&options.out, options.fly_s, None, yardstick)?;
    let summary = DemoSummary {
        engaged_at_s: flight.engaged_at_s,
        tracking_rms_m: flight.tracking_rms_m,
        estimate_tracking_rms_m: flight.estimate_tracking_rms_m,
        reference_offset_rms_m: flight.reference_offset_rms_m,
        holds: flight.holds,
        setpoint_steps: flight.setpoint_steps,
        vehicle_estimate: flight.vehicle_estimate,
        bridge,
        sitl,
    };
    std::fs::write(
        options.out.join("summary.json"),
        serde_json::to_string_pretty(&summary).unwrap_or_default(),
    )?;
    Ok(summary)
}

/// The figures of a flight, from `out/sitl/state.csv` (truth) and `out/bridge/state.csv`.
pub(crate) struct FlightFigures {
    /// When the bridge first flew engaged, s (autopilot clock).
    pub engaged_at_s: f64,
    /// RMS of |p_L (truth) - p_des (bridge)| over [origin + 5, origin + fly] s, m.
    pub tracking_rms_m: f64,
    /// The same with the bridge's own `p_L`: tracking in the vehicle estimator's frame, m.
    pub estimate_tracking_rms_m: f64,
    /// RMS of |p_L (truth) - p_ref| over the same window: how far the load strays from its
    /// reference, pushes, compliance and wind together, m.
    pub reference_offset_rms_m: f64,
    /// Per push: estimation and compliance at the end of its hold.
    pub holds: Vec<HoldFigures>,
    /// How much the engaged setpoints moved from one to the next over the same window.
    pub setpoint_steps: SetpointSteps,
    /// The vehicle's state the bridge flew on, against the truth, over the same window.
    pub vehicle_estimate: EstimateErrors,
}

/// Measures a firmware flight, whose physics started the scenario's pushes at `pushes_started_s`
/// (none: they never started, and the flight is not measured): that instant, and the figures.
pub(crate) fn measure_pushed_flight(
    out: &Path,
    fly_s: f64,
    pushes_started_s: Option<f64>,
    yardstick: &Yardstick,
) -> Result<(f64, FlightFigures), DemoError> {
    let origin_s =
        pushes_started_s.ok_or_else(|| DemoError::Flight("the pushes never started".into()))?;
    Ok((
        origin_s,
        measure_flight(out, fly_s, Some(origin_s), yardstick)?,
    ))
}

/// Measures the flight and writes the plots. The scenario's times count from `origin_s`, the start of
/// its pushes (`None`: the bridge's engagement, where the SITL starts them).
pub(crate) fn measure_flight(
    out: &Path,
    fly_s: f64,
    origin_s: Option<f64>,
    yardstick: &Yardstick,
) -> Result<FlightFigures, DemoError> {
    let truth = output::read_state_csv(&out.join("sitl/state.csv"))?;
    let mut rows = output::read_state_csv(&out.join("bridge/state.csv"))?;
    let bridge_engaged_s = rows
        .iter()
        .find(|r| r.mode == "engaged")
        .map(|r| r.t)
        .ok_or_else(|| DemoError::Flight("the bridge never flew engaged".into()))?;
    let scenario = &yardstick.scenario;
    // The figures run on the SITL's push clock, which starts when it first flies OFFBOARD or GUIDED.
    // On a lossy or slow link the bridge logs its first engaged step later (up to 1 s at 20 % loss),
    // so the clock is read off the truth: the first push begins `start_s` after it.
    let pushes_clock_s = scenario
        .external_force
        .pushes
        .first()
        .and_then(|push| {
            let pushed = truth
                .iter()
                .find(|r| r.force_true().is_some_and(|f| f.norm() > 0.0))?;
            Some(pushed.t - push.start_s)
        })
        .unwrap_or(bridge_engaged_s);
    let origin = origin_s.unwrap_or(pushes_clock_s);
    // The bridge does not know the true force: take it, and the true load position, from the SITL.
    for r in &mut rows {
        if let Some(t) = truth_at(&truth, r.t) {
            (r.f_ext_x, r.f_ext_y, r.f_ext_z) = (t.f_ext_x, t.f_ext_y, t.f_ext_z);
        }
    }
    let window = (origin + 5.0, origin + fly_s);
    // RMS of `error` over the engaged rows in the window.
    let rms_engaged = |error: &dyn Fn(&Row) -> Option<f64>| {
        let errors: Vec<f64> = rows
            .iter()
            .filter(|r| r.mode == "engaged" && r.t >= window.0 && r.t <= window.1)
            .filter_map(error)
            .collect();
        crate::summary::rms(&errors)
    };
    let tracking_rms_m =
        rms_engaged(&|r| Some((truth_at(&truth, r.t)?.load_position() - r.desired()?).norm()));
    // In the frame the vehicle's estimator keeps: the load where the bridge had it. Apart from the
    // truth by that estimator's own error (a GPS/EKF's drift), which no controller can see.
    let estimate_tracking_rms_m = rms_engaged(&|r| Some((r.load_position() - r.desired()?).norm()));
    let reference_offset_rms_m =
        rms_engaged(&|r| Some((truth_at(&truth, r.t)?.load_position() - r.reference()?).norm()));
    let stiffness = Vec3::from(yardstick.stiffness_npm);
    let holds = scenario
        .external_force
        .pushes
        .iter()
        .filter(|p| p.release_s < fly_s)
        .filter_map(|push| {
            let engaged = rows.iter().filter(|r| r.mode == "engaged");
            let with_truth =
                engaged.filter_map(|r| Some((r, truth_at(&truth, r.t)?.load_position())));
            let hold = HoldFigures::over(with_truth, origin + push.release_s, &stiffness)?;
            let in_hold = rows
                .iter()
                .filter(|r| r.mode == "engaged" && hold.averages_over(r.t));
            Some(match attitude_force(in_hold, &truth) {
                Some(force) => hold.with_attitude_force(force, &stiffness),
                None => hold,
            })
        })
        .collect();
    let engaged: Vec<Row> = rows
        .into_iter()
        .filter(|r| r.t >= bridge_engaged_s - 2.0 && r.t <= origin + fly_s + 2.0)
        .collect();
    let setpoint_steps = SetpointSteps::read(&out.join("bridge/setpoints.csv"), window)
        .map_err(|e| DemoError::Flight(format!("bridge/setpoints.csv: {e}")))?;
    let engaged_states = engaged.iter().filter(|r| r.mode == "engaged");
    let vehicle_estimate = EstimateErrors::of(engaged_states, &truth, window);
    crate::plots::write_all(out, &engaged).map_err(|e| DemoError::Flight(e.to_string()))?;
    Ok(FlightFigures {
        engaged_at_s: bridge_engaged_s,
        tracking_rms_m,
        estimate_tracking_rms_m,
        reference_offset_rms_m,
        holds,
        setpoint_steps,
        vehicle_estimate,
    })
}
