//! Multirotor flight controllers on the reduced model of [`crate::flat`].
//!
//! A [`FlightController`] maps a reduced state and a flat reference to a thrust and an axis
//! angular acceleration. It knows nothing of cables: [`crate::transfer`] is what lets it fly a load.

use crate::flat::{axis_feed_forward, AxisFeedForward, FlatReference, ReducedState};
use crate::math::{reject, rotation_vector_between, so3_exp, thrust_axis};
use crate::{Vec3, E3};
use serde::{Deserialize, Serialize};

/// What a flight controller commands on the reduced model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AxisCommand {
    /// Thrust magnitude `T`, N (the force is `-T r`).
    pub thrust_n: f64,
    /// Angular acceleration of the axis, NED, rad/s^2, orthogonal to the current axis.
    pub axis_accel_ned_radps2: Vec3,
    /// The desired axis `r_d` the attitude loop is steering to (unit, NED).
    pub axis_desired_ned: Vec3,
}

/// The body a controller flies: its mass and the gravity it hangs in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Body {
    /// Mass, kg: what the weight, the reference's acceleration and the known force are scaled by.
    pub mass_kg: f64,
    /// The mass the position and velocity gains were tuned for, kg: the feedback force is
    /// `feedback_mass_kg (k_p e + k_v e')`, so the loop keeps its tuned stiffness (N/m) and damping
    /// (N s/m) when the mass in use is an identified one that differs. A force the estimator has
    /// not caught up with yet (the release of a push) then moves a light load no further than the
    /// tuned one. Equal to `mass_kg` for a body whose mass is known.
    pub feedback_mass_kg: f64,
    /// Gravity, m/s^2.
    pub gravity_mps2: f64,
}

/// A stable multirotor flight controller on the reduced model (eq. 5-6).
pub trait FlightController {
    /// One control step. `known_force_ned_n` is a force known to act on the body (an estimate of the
    /// external force, an integrator's output): the controller cancels it in its translational loop.
    fn command(
        &mut self,
        body: &Body,
        state: &ReducedState,
        reference: &FlatReference,
        known_force_ned_n: &Vec3,
    ) -> AxisCommand;

    /// The attitude part alone: the angular acceleration that steers the axis `r`, turning at
    /// `W` (`axis_rate_ned_radps`), onto `axis_desired_ned` with the feed-forward `ff`, orthogonal
    /// to `r`. [`FlightController::command`] is the translational loop followed by this; a
    /// formation ([`crate::formation_controller`]) flies each vehicle's cable with it alone.
    fn axis_accel(
        &self,
        axis_ned: &Vec3,
        axis_rate_ned_radps: &Vec3,
        axis_desired_ned: &Vec3,
        ff: &AxisFeedForward,
    ) -> Vec3;
}

/// Gains shared by both controllers: a PD position loop and a PD loop of the thrust axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// Position gain per axis (NED), 1/s^2.
    pub position: [f64; 3],
    /// Velocity gain per axis (NED), 1/s.
    pub velocity: [f64; 3],
    /// Axis angle gain, 1/s^2.
    pub axis_angle: f64,
    /// Axis rate gain, 1/s.
    pub axis_rate: f64,
}

impl Gains {
    /// The thrust vector `T r_d` the translational loop wants (both controllers share it): eq. 22,
    /// `F_d = m(-k_T (p~, v~) + a_d)`, then `T r_d = m g e3 - F_d + F_known`. The state's axis is
    /// not used.
    pub fn desired_thrust_vector(
        &self,
        body: &Body,
        state: &ReducedState,
        reference: &FlatReference,
        known_force_ned_n: &Vec3,
    ) -> Vec3 {
        let ep = state.position_ned_m - reference.position_ned_m;
        let ev = state.velocity_ned_mps - reference.velocity_ned_mps;
        let pd = -Vec3::from(self.position).component_mul(&ep)
            - Vec3::from(self.velocity).component_mul(&ev);
        let force_d = pd * body.feedback_mass_kg + reference.acceleration_ned_mps2 * body.mass_kg;
        E3 * (body.mass_kg * body.gravity_mps2) - force_d + known_force_ned_n
    }
}

/// The paper's controller, eq. 22-24: a PD position loop, `T = |m g e3 - F_d|`, and the
/// exponential-coordinates attitude law restricted to the thrust axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeedPd {
    /// Gains `K = (k_T, k_xi, k_omega)`.
    pub gains: Gains,
}

impl FlightController for SeedPd {
    fn command(
        &mut self,
        body: &Body,
        state: &ReducedState,
        reference: &FlatReference,
        known_force_ned_n: &Vec3,
    ) -> AxisCommand {
        let m = body.mass_kg;
        // Eq. 22, with T = |m g e3 - F_d| (the known force included).
        let thrust_vector =
            self.gains
                .desired_thrust_vector(body, state, reference, known_force_ned_n);
        let thrust_n = thrust_vector.norm();
        let axis_d = thrust_axis(&thrust_vector);
        let ff = axis_feed_forward(reference, m, body.gravity_mps2, known_force_ned_n);
        AxisCommand {
            thrust_n,
            axis_accel_ned_radps2: self.axis_accel(
                &state.axis_ned,
                &state.axis_rate_ned_radps,
                &axis_d,
                &ff,
            ),
            axis_desired_ned: axis_d,
        }
    }

    fn axis_accel(
        &self,
        r: &Vec3,
        axis_rate_ned_radps: &Vec3,
        axis_d: &Vec3,
        ff: &AxisFeedForward,
    ) -> Vec3 {
        // Eq. 23 on the sphere: xi_e is the rotation vector taking r_d onto r, exp(xi_e) carries the
        // desired rate and acceleration into the actual axis' tangent plane.
        let xi_e = rotation_vector_between(axis_d, r);
        let transport = so3_exp(&xi_e);
        let omega_e = axis_rate_ned_radps - transport * ff.rate_ned_radps;
        let tau = -xi_e * self.gains.axis_angle - omega_e * self.gains.axis_rate
            + transport * ff.accel_ned_radps2;
        // Eq. 24: project onto the plane orthogonal to the axis.
        reject(&tau, r)
    }
}

/// Lee's geometric tracking controller (Lee, Leok & McClamroch 2010; on S^2 as in Lee, Sreenath &
/// Kumar 2013): thrust is the desired force *projected on the current axis*, and the axis error is
/// `e_r = r_d x r` with the rate error `e_W = W + r^2 W_d`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LeeGeometric {
    /// Gains `(k_x, k_v, k_r, k_W)`.
    pub gains: Gains,
}

impl FlightController for LeeGeometric {
    fn command(
        &mut self,
        body: &Body,
        state: &ReducedState,
        reference: &FlatReference,
        known_force_ned_n: &Vec3,
    ) -> AxisCommand {
        let m = body.mass_kg;
        let r = state.axis_ned;
        let desired = self
            .gains
            .desired_thrust_vector(body, state, reference, known_force_ned_n);
        let thrust_n = desired.dot(&r).max(0.0);
        let axis_d = thrust_axis(&desired);
        let ff = axis_feed_forward(reference, m, body.gravity_mps2, known_force_ned_n);
        AxisCommand {
            thrust_n,
            axis_accel_ned_radps2: self.axis_accel(&r, &state.axis_rate_ned_radps, &axis_d, &ff),
            axis_desired_ned: axis_d,
        }
    }

    fn axis_accel(&self, r: &Vec3, w: &Vec3, axis_d: &Vec3, ff: &AxisFeedForward) -> Vec3 {
        let e_r = axis_d.cross(r);
        let w_d_perp = reject(&ff.rate_ned_radps, r);
        let e_w = w - w_d_perp;
        // tau = -k_r e_r - k_W e_W - (r . W_d) dr/dt - r^2 dW_d/dt, with r^2 x = -(x)_perp.
        let r_dot = w.cross(r);
        let tau = -e_r * self.gains.axis_angle
            - e_w * self.gains.axis_rate
            - r_dot * r.dot(&ff.rate_ned_radps)
            + reject(&ff.accel_ned_radps2, r);
        reject(&tau, r)
    }
}

/// The flight controllers that can be chosen by name in a config or on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FlightControllerKind {
    /// [`SeedPd`], the paper's eq. 22-24.
    SeedPd,
    /// [`LeeGeometric`].
    LeeGeometric,
}

impl FlightControllerKind {
    /// Every kind, with its config name.
    pub const ALL: [(FlightControllerKind, &'static str); 2] = [
        (FlightControllerKind::SeedPd, "seed-pd"),
        (FlightControllerKind::LeeGeometric, "lee-geometric"),
    ];

    /// Builds the controller.
    pub fn build(self, gains: Gains) -> AnyFlightController {
        match self {
            FlightControllerKind::SeedPd => AnyFlightController::SeedPd(SeedPd { gains }),
            FlightControllerKind::LeeGeometric => {
                AnyFlightController::LeeGeometric(LeeGeometric { gains })
            }
        }
    }
}

/// A flight controller chosen at run time; static dispatch inside.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum AnyFlightController {
    /// See [`SeedPd`].
    SeedPd(SeedPd),
    /// See [`LeeGeometric`].
    LeeGeometric(LeeGeometric),
}

impl FlightController for AnyFlightController {
    fn command(
        &mut self,
        body: &Body,
        state: &ReducedState,
        reference: &FlatReference,
        known_force_ned_n: &Vec3,
    ) -> AxisCommand {
        match self {
            AnyFlightController::SeedPd(c) => c.command(body, state, reference, known_force_ned_n),
            AnyFlightController::LeeGeometric(c) => {
                c.command(body, state, reference, known_force_ned_n)
            }
        }
    }

    fn axis_accel(&self, r: &Vec3, w: &Vec3, axis_d: &Vec3, ff: &AxisFeedForward) -> Vec3 {
        match self {
            AnyFlightController::SeedPd(c) => c.axis_accel(r, w, axis_d, ff),
            AnyFlightController::LeeGeometric(c) => c.axis_accel(r, w, axis_d, ff),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::HoverThenCircle;

    const GAINS: Gains = Gains {
        position: [4.0; 3],
        velocity: [4.0; 3],
        axis_angle: 100.0,
        axis_rate: 20.0,
    };

    /// Integrates the reduced model exactly as written in [`crate::flat`] under `controller`.
    fn fly(mut controller: impl FlightController, force: Vec3, known: Vec3) -> f64 {
        let body = Body {
            mass_kg: 1.5,
            feedback_mass_kg: 1.5,
            gravity_mps2: 9.81,
        };
        let reference = HoverThenCircle {
            center_ned_m: [0.0, 0.0, -2.0],
            radius_m: 1.0,
            period_s: 8.0,
            hover_s: 0.5,
            blend_s: 2.0,
            yaw_rad: 0.0,
        };
        let mut s = ReducedState {
            position_ned_m: Vec3::new(0.3, -0.2, -1.8),
            velocity_ned_mps: Vec3::zeros(),
            axis_ned: E3,
            axis_rate_ned_radps: Vec3::zeros(),
        };
        let dt = 1e-3;
        let mut worst_late = 0.0f64;
        for k in 0..15_000 {
            let t = k as f64 * dt;
            let r = reference.sample(t);
            let cmd = controller.command(&body, &s, &r, &known);
            let acc = E3 * body.gravity_mps2 - s.axis_ned * (cmd.thrust_n / body.mass_kg)
                + force / body.mass_kg;
            s.velocity_ned_mps += acc * dt;
            s.position_ned_m += s.velocity_ned_mps * dt;
            s.axis_rate_ned_radps += cmd.axis_accel_ned_radps2 * dt;
            s.axis_ned = (so3_exp(&(s.axis_rate_ned_radps * dt)) * s.axis_ned).normalize();
            s.axis_rate_ned_radps = reject(&s.axis_rate_ned_radps, &s.axis_ned);
            if t > 10.0 {
                worst_late = worst_late.max((s.position_ned_m - r.position_ned_m).norm());
            }
        }
        worst_late
    }

    #[test]
    fn seed_pd_tracks_a_circle_on_the_reduced_model() {
        let err = fly(SeedPd { gains: GAINS }, Vec3::zeros(), Vec3::zeros());
        assert!(err < 0.01, "worst error {err} m");
    }

    #[test]
    fn lee_geometric_tracks_a_circle_on_the_reduced_model() {
        let err = fly(LeeGeometric { gains: GAINS }, Vec3::zeros(), Vec3::zeros());
        assert!(err < 0.01, "worst error {err} m");
    }

    #[test]
    fn a_known_force_is_cancelled_and_an_unknown_one_is_not() {
        let f = Vec3::new(2.0, -1.0, 0.5);
        for kind in [
            FlightControllerKind::SeedPd,
            FlightControllerKind::LeeGeometric,
        ] {
            let known = fly(kind.build(GAINS), f, f);
            let unknown = fly(kind.build(GAINS), f, Vec3::zeros());
            assert!(known < 0.01, "{kind:?}: {known}");
            // A PD loop without integral leaves F/(m k_p) of steady error.
            assert!(
                unknown > 0.5 * f.norm() / (1.5 * 4.0),
                "{kind:?}: {unknown}"
            );
        }
    }
}
