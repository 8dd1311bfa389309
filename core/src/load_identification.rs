//! Online identification of the load's mass, and a check of the cable length.
//!
//! ## Why
//! The total-momentum estimator balances `d/dt(m_V v_V + m_L v_L) = -T r3 + (m_V+m_L) g e3 + F_e`
//! with the *configured* `m_L`. A load heavier than configured by `dm` shows up as a constant
//! downward "push" `dm g e3`, and the admittance filter would then move the load by `dm g / K`
//! (0.74 m for 30 % of 1 kg at K = 4 N/m). Real rigs cannot weigh every load.
//!
//! ## What can and cannot be told apart
//! In steady state a constant vertical push and a mass error are the same force: no measurement of
//! positions and thrust separates them. So the mass is identified when no interaction is expected,
//! and the two are told apart by *when* they appear:
//! - **Settling** (the first `settle_s` after engagement, which happens in hover): every vertical
//!   force is taken as weight. The mass adapts fast (`settle_gain_per_s`), and the vertical part of
//!   the estimate is kept out of the admittance filter, so the load does not sag while the weight is
//!   learnt. A person who pushes vertically during these seconds is taken for weight (bounded).
//! - **Tracking** (afterwards): the mass adapts slowly (`track_gain_per_s`) and only while nothing
//!   interacts: the interaction force is small (`|f_hat| < quiet_force_n`), the admittance is not
//!   deflected (`|p_des - p_ref| < quiet_offset_m`) and not frozen. A push freezes it at once. A
//!   steady vertical push below `quiet_force_n` is, over `1/track_gain_per_s`, taken for weight:
//!   that is the limit of what the measurement can tell.
//!
//! Every change is bounded: the mass stays within `mass_bounds_ratio` times the configured one and
//! moves at most `max_rate_ratio_per_s` of it per second.
//!
//! ## Thrust scale, and why the mass needs it
//! A thrust-model error (the rotors make `s` times the commanded thrust) is, in hover, the same
//! force as a load-mass error: hover measures only `(m_V + m_L)/s`, the *hover mass* `rho`. Taking
//! it all as load mass is not enough: the estimator then reads `(1 - s) T r3` as an external force,
//! which turns with the vehicle's tilt, and fed back through the admittance and the force
//! compensation it destabilises the cable loop (3 % of thrust error already doubles the tracking
//! error; 15 % saturates the tilt). So `s` is identified on its own, from the one equation that has
//! neither the load's mass nor the external force in it: the vehicle's motion across the cable,
//! `m_V (I - q q^T)(a_V - g e3) = -s (I - q q^T) T r3` (the tension acts along `q`, the push acts on
//! the load). It is a least-squares fit over a sliding window, both sides through the same low-pass
//! (so that no acceleration is differentiated raw), and it adapts only while the vehicle tilts
//! against the cable enough to tell (`thrust_min_excitation_n`): in a still hover it holds. Then
//! `m_L = s rho - m_V`. A push does not bias it, so it may run during engagement.
//!
//! ## Cable length
//! The length is measured directly as `|p_L - p_V|`, low-passed over `cable_filter_s` while nothing
//! interacts (a push from below could slacken the cable), and compared with the configured one:
//! [`LoadIdentificationStatus::cable_length_mismatch`] is set when they differ by more than
//! `cable_tolerance_m`. With `adopt_cable_length` the model then uses the measured length (within
//! `cable_bounds_ratio` of the configured one).
//!
//! Its length past 600 lines is its unit tests' (about 260 lines).

use crate::error::CoreError;
use crate::model::SystemParams;
use crate::{Vec3, E3};
use num_traits::Float;
use serde::{Deserialize, Serialize};

/// Settings of the load identification (`[controller.load_identification]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoadIdentificationConfig {
    /// Whether the mass and thrust scale are identified at all (the cable check always runs).
    pub enabled: bool,
    /// Seconds after engagement during which every vertical force is taken as weight, s.
    pub settle_s: f64,
    /// Adaptation gain of the hover mass while settling, 1/s (`d rho/dt = gain * f_z / (s g)`).
    pub settle_gain_per_s: f64,
    /// Adaptation gain afterwards, while nothing interacts, 1/s.
    pub track_gain_per_s: f64,
    /// `[low, high]`: the identified load mass stays within these multiples of the configured one.
    pub mass_bounds_ratio: [f64; 2],
    /// Largest change of the hover mass per second, as a multiple of the configured load mass, 1/s.
    pub max_rate_ratio_per_s: f64,
    /// After settling, the mass adapts only while `|f_hat|` is below this, N.
    pub quiet_force_n: f64,
    /// After settling, the mass adapts only while `|p_des - p_ref|` is below this, m.
    pub quiet_offset_m: f64,
    /// Whether the thrust scale is identified (off: taken as 1).
    pub identify_thrust_scale: bool,
    /// `[low, high]` of the thrust scale (thrust made per newton commanded).
    pub thrust_scale_bounds: [f64; 2],
    /// Largest change of the thrust scale per second, 1/s.
    pub thrust_scale_rate_per_s: f64,
    /// Bandwidth of the low-pass through which the vehicle's acceleration and thrust are compared,
    /// 1/s.
    pub thrust_filter_per_s: f64,
    /// Memory of the thrust-scale fit, s.
    pub thrust_window_s: f64,
    /// The thrust scale adapts only while the thrust across the cable, RMS over the window, is
    /// above this, N.
    pub thrust_min_excitation_n: f64,
    /// Time constant of the measured cable length's low-pass, s.
    pub cable_filter_s: f64,
    /// The measured and configured cable lengths may differ by this much, m.
    pub cable_tolerance_m: f64,
    /// Whether the model uses the measured cable length (only with `enabled`).
    pub adopt_cable_length: bool,
    /// `[low, high]`: an adopted length stays within these multiples of the configured one.
    pub cable_bounds_ratio: [f64; 2],
}

impl Default for LoadIdentificationConfig {
    /// On. Settling over the first 3 s (a hover before the job starts); its gain of 2/s is well
    /// under the force estimator's 10/s, so the two loops do not fight (closed-loop poles at
    /// -2.8 and -7.2/s with k_I = 10). Afterwards a 20-s time constant follows a slowly changing
    /// load. Load mass within 0.5-2x the configured one, hover mass changing at most 0.5x of it per
    /// second. Quiet means under 0.3 N and 5 cm, above the force noise of the paper's disturbances
    /// (~0.1 N). Thrust scale within 0.7-1.3, at most 0.5/s, fitted over 3 s through a 20-ms
    /// low-pass once 0.5 N of thrust acts across the cable (a 1-degree tilt against the cable
    /// carries 0.5 N at 30 N); over 1 s the paper's random disturbances moved it by up to 2 %, over
    /// 3 s by under 1 %. Cable length adopted within 0.5-2x.
    fn default() -> Self {
        Self {
            enabled: true,
            settle_s: 3.0,
            settle_gain_per_s: 2.0,
            track_gain_per_s: 0.05,
            mass_bounds_ratio: [0.5, 2.0],
            max_rate_ratio_per_s: 0.5,
            quiet_force_n: 0.3,
            quiet_offset_m: 0.05,
            identify_thrust_scale: true,
            thrust_scale_bounds: [0.7, 1.3],
            thrust_scale_rate_per_s: 0.5,
            thrust_filter_per_s: 50.0,
            thrust_window_s: 3.0,
            thrust_min_excitation_n: 0.5,
            cable_filter_s: 1.0,
            cable_tolerance_m: 0.05,
            adopt_cable_length: true,
            cable_bounds_ratio: [0.5, 2.0],
        }
    }
}

impl LoadIdentificationConfig {
    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), CoreError> {
        let bad = |name| {
            Err(CoreError::InvalidParameter {
                name,
                reason: "out of range",
            })
        };
        let around_one = |[low, high]: [f64; 2]| {
            low.is_finite() && high.is_finite() && 0.0 < low && low <= 1.0 && 1.0 <= high
        };
        if !around_one(self.mass_bounds_ratio) {
            return bad("load_identification.mass_bounds_ratio (need 0 < low <= 1 <= high)");
        }
        if !around_one(self.thrust_scale_bounds) {
            return bad("load_identification.thrust_scale_bounds (need 0 < low <= 1 <= high)");
        }
        if !around_one(self.cable_bounds_ratio) {
            return bad("load_identification.cable_bounds_ratio (need 0 < low <= 1 <= high)");
        }
        for (name, x) in [
            ("load_identification.settle_s", self.settle_s),
            (
                "load_identification.settle_gain_per_s",
                self.settle_gain_per_s,
            ),
            (
                "load_identification.track_gain_per_s",
                self.track_gain_per_s,
            ),
            (
                "load_identification.max_rate_ratio_per_s",
                self.max_rate_ratio_per_s,
            ),
            ("load_identification.quiet_force_n", self.quiet_force_n),
            ("load_identification.quiet_offset_m", self.quiet_offset_m),
            (
                "load_identification.thrust_scale_rate_per_s",
                self.thrust_scale_rate_per_s,
            ),
            (
                "load_identification.thrust_filter_per_s",
                self.thrust_filter_per_s,
            ),
            ("load_identification.thrust_window_s", self.thrust_window_s),
            (
                "load_identification.thrust_min_excitation_n",
                self.thrust_min_excitation_n,
            ),
            ("load_identification.cable_filter_s", self.cable_filter_s),
            (
                "load_identification.cable_tolerance_m",
                self.cable_tolerance_m,
            ),
        ] {
            if !(x.is_finite() && x >= 0.0) {
                return bad(name);
            }
        }
        Ok(())
    }
}

/// Where the identification is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum IdentificationPhase {
    /// The first seconds after engagement: every vertical force is weight.
    Settling,
    /// Afterwards: slow adaptation while nothing interacts.
    Tracking,
}

/// What the identification knows now, for the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadIdentificationStatus {
    /// The load mass the controller now uses, kg.
    pub load_mass_kg: f64,
    /// The thrust made per newton commanded, as identified (1 when not identified).
    pub thrust_scale: f64,
    /// Whether the hover mass adapted at this step (false: frozen, or identification off).
    pub adapting: bool,
    /// Whether the load mass sits at one of its bounds (the rest of the error then shows as a force).
    pub at_bound: bool,
    /// The phase.
    pub phase: IdentificationPhase,
    /// The cable length measured from the positions, low-passed, m.
    pub cable_length_measured_m: f64,
    /// Whether it differs from the configured length by more than the tolerance.
    pub cable_length_mismatch: bool,
}

/// What one identification step needs, NED.
#[derive(Debug, Clone, Copy)]
pub struct IdentificationInput<'a> {
    /// The force estimate, made with [`LoadIdentification::params`] and
    /// [`LoadIdentification::thrust_scale`], N.
    pub force_estimate_ned_n: &'a Vec3,
    /// `p_des - p_ref`, m.
    pub admittance_offset_m: &'a Vec3,
    /// Whether the admittance is frozen (the estimate is not trusted).
    pub admittance_frozen: bool,
    /// `p_L - p_V`, m.
    pub cable_ned_m: &'a Vec3,
    /// Vehicle velocity, m/s.
    pub vehicle_velocity_ned_mps: &'a Vec3,
    /// The thrust vector acting now in *commanded* newtons: the rotor-lagged command along the
    /// measured body z axis (`T r3`, down in hover), N.
    pub thrust_command_vector_ned_n: &'a Vec3,
    /// A force on the vehicle known besides the thrust and the cable, N: the wind's share on it
    /// (`steady_force`), which the thrust-scale fit would otherwise take for thrust.
    pub vehicle_known_force_ned_n: &'a Vec3,
}

/// The least-squares fit of the thrust scale on the vehicle's motion across the cable.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct ThrustFit {
    /// Low-passed vehicle velocity, m/s (`None` before the first step).
    velocity: Option<Vec3>,
    /// Low-passed commanded thrust vector, N, and the last unfiltered one.
    thrust: Vec3,
    last_thrust: Vec3,
    /// Windowed sums of `phi . phi`, `phi . y` and time.
    phi_phi: f64,
    phi_y: f64,
    time_s: f64,
}

/// The identification's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadIdentification {
    config: LoadIdentificationConfig,
    configured: SystemParams,
    /// `(m_V + m_L)/s`: the mass the commanded thrust carries in hover, kg.
    hover_mass_kg: f64,
    thrust_scale: f64,
    fit: ThrustFit,
    since_engaged_s: f64,
    cable_length_m: Option<f64>,
    adapting: bool,
}

impl LoadIdentification {
    /// Starts from the configured system, in the settling phase.
    pub fn new(config: LoadIdentificationConfig, configured: SystemParams) -> Self {
        Self {
            config,
            configured,
            hover_mass_kg: configured.total_mass_kg(),
            thrust_scale: 1.0,
            fit: ThrustFit::default(),
            since_engaged_s: 0.0,
            cable_length_m: None,
            adapting: false,
        }
    }

    /// A new engagement: settling starts again. What was learnt so far is kept (the load and the
    /// airframe are the same).
    pub fn restart(&mut self) {
        self.since_engaged_s = 0.0;
        self.fit = ThrustFit {
            phi_phi: self.fit.phi_phi,
            phi_y: self.fit.phi_y,
            time_s: self.fit.time_s,
            ..ThrustFit::default()
        };
    }

    /// The system the controller should use now: the configured one with the identified load mass
    /// (and the measured cable length, if adopted).
    pub fn params(&self) -> SystemParams {
        let c = &self.config;
        let cable_length_m = match (c.enabled && c.adopt_cable_length, self.cable_length_m) {
            (true, Some(l)) => {
                let [low, high] = c.cable_bounds_ratio;
                let l0 = self.configured.cable_length_m;
                l.clamp(low * l0, high * l0)
            }
            _ => self.configured.cable_length_m,
        };
        SystemParams {
            load_mass_kg: self.load_mass_kg(),
            cable_length_m,
            ..self.configured
        }
    }

    /// Thrust made per newton commanded, as identified (1 while not identified).
    pub fn thrust_scale(&self) -> f64 {
        self.thrust_scale
    }

    fn load_mass_kg(&self) -> f64 {
        let m0 = self.configured.load_mass_kg;
        let [low, high] = self.config.mass_bounds_ratio;
        (self.thrust_scale * self.hover_mass_kg - self.configured.vehicle_mass_kg)
            .clamp(low * m0, high * m0)
    }

    /// The phase.
    pub fn phase(&self) -> IdentificationPhase {
        // (The tolerance keeps a sum of steps that should reach `settle_s` from falling just short.)
        if self.config.enabled && self.since_engaged_s < self.config.settle_s - 1e-9 {
            IdentificationPhase::Settling
        } else {
            IdentificationPhase::Tracking
        }
    }

    /// The interaction force out of the estimate `f_hat_ned_n` (N, NED): what the admittance filter
    /// may respond to. While settling, the vertical part is weight being learnt, not interaction.
    pub fn interaction_force(&self, f_hat_ned_n: &Vec3) -> Vec3 {
        match self.phase() {
            IdentificationPhase::Settling => f_hat_ned_n - E3 * f_hat_ned_n.z,
            IdentificationPhase::Tracking => *f_hat_ned_n,
        }
    }

    /// One step of `dt_s`.
    pub fn update(&mut self, input: &IdentificationInput<'_>, dt_s: f64) {
        let c = self.config;
        let f = input.force_estimate_ned_n;
        let phase = self.phase();
        let quiet = self.interaction_force(f).norm() < c.quiet_force_n
            && input.admittance_offset_m.norm() < c.quiet_offset_m
            && !input.admittance_frozen;
        if quiet || phase == IdentificationPhase::Settling {
            self.measure_cable(input.cable_ned_m.norm(), dt_s);
        }
        if c.enabled && c.identify_thrust_scale && !input.admittance_frozen {
            self.fit_thrust_scale(input, dt_s);
        }

        let gain = match phase {
            IdentificationPhase::Settling => c.settle_gain_per_s,
            IdentificationPhase::Tracking => c.track_gain_per_s,
        };
        self.since_engaged_s += dt_s;
        self.adapting = c.enabled
            && !input.admittance_frozen
            && (quiet || phase == IdentificationPhase::Settling);
        if self.adapting {
            // A downward residual (f_z > 0) means the commanded thrust carries more than modelled.
            let g = self.configured.gravity_mps2;
            let max_step = c.max_rate_ratio_per_s * self.configured.load_mass_kg * dt_s;
            let step = (gain * f.z / (self.thrust_scale * g) * dt_s).clamp(-max_step, max_step);
            self.hover_mass_kg += step;
        }
        self.keep_mass_in_bounds();
    }

    /// Keeps `s rho - m_V` within the mass bounds, so that what the bound leaves over is not hidden
    /// in the hover mass.
    fn keep_mass_in_bounds(&mut self) {
        let m0 = self.configured.load_mass_kg;
        let [low, high] = self.config.mass_bounds_ratio;
        let m_v = self.configured.vehicle_mass_kg;
        self.hover_mass_kg = self.hover_mass_kg.clamp(
            (m_v + low * m0) / self.thrust_scale,
            (m_v + high * m0) / self.thrust_scale,
        );
    }

    fn measure_cable(&mut self, cable_m: f64, dt_s: f64) {
        let tau = self.config.cable_filter_s;
        let alpha = if tau > 0.0 {
            1.0 - Float::exp(-dt_s / tau)
        } else {
            1.0
        };
        self.cable_length_m = Some(match self.cable_length_m {
            Some(l) => l + alpha * (cable_m - l),
            None => cable_m,
        });
    }

    /// One step of the fit `y = s phi` with `y = m_V P (a_V - g e3)`, `phi = -P T r3`, both
    /// low-passed alike, `P` the projection across the cable.
    fn fit_thrust_scale(&mut self, input: &IdentificationInput<'_>, dt_s: f64) {
        let c = &self.config;
        let p = &self.configured;
        let fit = &mut self.fit;
        let alpha = 1.0 - Float::exp(-c.thrust_filter_per_s * dt_s);
        let v = *input.vehicle_velocity_ned_mps;
        let u = *input.thrust_command_vector_ned_n;
        let Some(v_f) = fit.velocity else {
            fit.velocity = Some(v);
            fit.thrust = u;
            fit.last_thrust = u;
            return;
        };
        // The velocity's change over the step came from the thrust over the step: its mean.
        let dv_f = (v - v_f) * alpha;
        fit.velocity = Some(v_f + dv_f);
        fit.thrust += ((u + fit.last_thrust) * 0.5 - fit.thrust) * alpha;
        fit.last_thrust = u;
        let accel = dv_f / dt_s;

        let q = input.cable_ned_m.normalize();
        let across = |x: Vec3| x - q * q.dot(&x);
        let y = across(
            (accel - E3 * p.gravity_mps2) * p.vehicle_mass_kg - input.vehicle_known_force_ned_n,
        );
        let phi = -across(fit.thrust);
        let forget = Float::exp(-dt_s / c.thrust_window_s.max(dt_s));
        fit.phi_phi = forget * fit.phi_phi + phi.dot(&phi) * dt_s;
        fit.phi_y = forget * fit.phi_y + phi.dot(&y) * dt_s;
        fit.time_s = forget * fit.time_s + dt_s;

        let excitation = (fit.phi_phi / fit.time_s.max(1e-9)).sqrt();
        if excitation > c.thrust_min_excitation_n {
            let [low, high] = c.thrust_scale_bounds;
            let target = (fit.phi_y / fit.phi_phi).clamp(low, high);
            let max_step = c.thrust_scale_rate_per_s * dt_s;
            self.thrust_scale += (target - self.thrust_scale).clamp(-max_step, max_step);
        }
    }

    /// The state, for the log.
    pub fn status(&self) -> LoadIdentificationStatus {
        let m0 = self.configured.load_mass_kg;
        let [low, high] = self.config.mass_bounds_ratio;
        let length = self
            .cable_length_m
            .unwrap_or(self.configured.cable_length_m);
        let m = self.load_mass_kg();
        LoadIdentificationStatus {
            load_mass_kg: m,
            thrust_scale: self.thrust_scale,
            adapting: self.adapting,
            at_bound: self.config.enabled && (m <= low * m0 || m >= high * m0),
            phase: self.phase(),
            cable_length_measured_m: length,
            cable_length_mismatch: (length - self.configured.cable_length_m).abs()
                > self.config.cable_tolerance_m,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    use crate::model::tests::PAPER as P;
    const DT: f64 = 0.01;

    /// One step in a still hover: vehicle at rest, thrust and cable vertical.
    fn hover_step(
        id: &mut LoadIdentification,
        f: &Vec3,
        offset: &Vec3,
        frozen: bool,
        cable_m: f64,
    ) {
        id.update(
            &IdentificationInput {
                force_estimate_ned_n: f,
                admittance_offset_m: offset,
                admittance_frozen: frozen,
                cable_ned_m: &(E3 * cable_m),
                vehicle_velocity_ned_mps: &Vec3::zeros(),
                thrust_command_vector_ned_n: &(E3 * 29.4),
                vehicle_known_force_ned_n: &Vec3::zeros(),
            },
            DT,
        );
    }

    /// The force estimator seen from the identification: a first-order filter (k_I = 10/s) of the
    /// weight the model misses, `(m_true - m_hat) g`, plus any external force.
    struct Loop {
        id: LoadIdentification,
        f_hat: Vec3,
        true_mass_kg: f64,
    }

    impl Loop {
        fn new(config: LoadIdentificationConfig, true_mass_kg: f64) -> Self {
            Self {
                id: LoadIdentification::new(config, P),
                f_hat: Vec3::zeros(),
                true_mass_kg,
            }
        }

        fn run(&mut self, seconds: f64, push: Vec3, offset: Vec3, frozen: bool) {
            for _ in 0..(seconds / DT).round() as usize {
                let missing =
                    E3 * (self.true_mass_kg - self.id.params().load_mass_kg) * P.gravity_mps2;
                self.f_hat += (missing + push - self.f_hat) * (10.0 * DT);
                let f = self.f_hat;
                hover_step(&mut self.id, &f, &offset, frozen, 1.2);
            }
        }

        fn mass(&self) -> f64 {
            self.id.status().load_mass_kg
        }
    }

    #[test]
    fn converges_while_settling_and_keeps_the_weight_out_of_the_interaction_force() {
        for true_mass in [0.7, 1.3] {
            let mut l = Loop::new(LoadIdentificationConfig::default(), true_mass);
            l.run(0.2, Vec3::zeros(), Vec3::zeros(), false);
            assert!(
                l.f_hat.z.abs() > 0.5,
                "the estimate sees the weight error first"
            );
            assert_eq!(l.id.interaction_force(&l.f_hat).z, 0.0);
            l.run(2.8, Vec3::zeros(), Vec3::zeros(), false);
            assert!(
                (l.mass() - true_mass).abs() < 0.005,
                "{} vs {true_mass}",
                l.mass()
            );
            assert_eq!(l.id.phase(), IdentificationPhase::Tracking);
            assert!(l.id.interaction_force(&l.f_hat).norm() < 0.05);
            assert_eq!(l.id.thrust_scale(), 1.0, "a still hover cannot tell thrust");
        }
    }

    #[test]
    fn is_rate_limited_and_bounded() {
        let config = LoadIdentificationConfig::default();
        // 3x the configured mass: beyond the upper bound of 2x.
        let mut l = Loop::new(config, 3.0);
        let mut last = l.mass();
        for _ in 0..300 {
            l.run(DT, Vec3::zeros(), Vec3::zeros(), false);
            let rate = (l.mass() - last) / DT;
            assert!(rate <= 0.5 * 1.0 + 1e-9, "rate {rate} kg/s");
            last = l.mass();
        }
        assert_eq!(l.mass(), 2.0);
        assert!(l.id.status().at_bound);
        // What the bound leaves over is not hidden: it shows as a force once settled.
        l.run(1.0, Vec3::zeros(), Vec3::zeros(), false);
        assert!(l.id.interaction_force(&l.f_hat).z > 9.0);
    }

    #[test]
    fn a_push_after_settling_freezes_it() {
        let mut l = Loop::new(LoadIdentificationConfig::default(), 1.3);
        l.run(3.0, Vec3::zeros(), Vec3::zeros(), false);
        let settled = l.mass();
        // A person pushes up and sideways; the admittance yields.
        l.run(
            10.0,
            Vec3::new(1.5, 0.0, -1.0),
            Vec3::new(0.4, 0.0, -0.25),
            false,
        );
        assert!(!l.id.status().adapting);
        assert_eq!(l.mass(), settled);
        // A frozen admittance (a failsafe) freezes it too, even when quiet.
        l.run(5.0, Vec3::zeros(), Vec3::zeros(), true);
        assert_eq!(l.mass(), settled);
    }

    #[test]
    fn adapts_slowly_when_quiet_after_settling() {
        let mut l = Loop::new(LoadIdentificationConfig::default(), 1.0);
        l.run(3.0, Vec3::zeros(), Vec3::zeros(), false);
        // The load takes on 0.02 kg (0.2 N, under the quiet threshold): followed over ~20 s.
        l.true_mass_kg = 1.02;
        l.run(1.0, Vec3::zeros(), Vec3::zeros(), false);
        assert!(l.id.status().adapting);
        assert!(l.mass() - 1.0 < 0.005, "slow: {}", l.mass());
        l.run(80.0, Vec3::zeros(), Vec3::zeros(), false);
        assert!((l.mass() - 1.02).abs() < 0.001, "{}", l.mass());
    }

    #[test]
    fn disabled_keeps_the_configured_mass_and_passes_the_force_through() {
        let config = LoadIdentificationConfig {
            enabled: false,
            ..Default::default()
        };
        let mut l = Loop::new(config, 1.3);
        l.run(5.0, Vec3::zeros(), Vec3::zeros(), false);
        assert_eq!(l.mass(), 1.0);
        assert!((l.id.interaction_force(&l.f_hat).z - 0.3 * P.gravity_mps2).abs() < 0.01);
    }

    /// A vehicle that rocks against a tilted cable, its rotors making `s` times the command: the
    /// fit finds `s`, whatever the tension, while a still one leaves it alone.
    #[test]
    fn thrust_scale_is_found_from_the_motion_across_the_cable() {
        for s in [0.85, 1.15] {
            let mut id = LoadIdentification::new(LoadIdentificationConfig::default(), P);
            let q = Vec3::new(0.2, 0.0, 1.0).normalize();
            let mut v = Vec3::zeros();
            for k in 0..600 {
                let t = k as f64 * DT;
                let tilt = 0.08 * (2.0 * core::f64::consts::PI * t).sin();
                let r3 = Vec3::new(-tilt.sin(), 0.0, tilt.cos());
                let command = r3 * 30.0;
                let tension = 10.0 + 3.0 * (5.0 * t).cos();
                id.update(
                    &IdentificationInput {
                        force_estimate_ned_n: &Vec3::new(2.0, 0.0, 0.0),
                        admittance_offset_m: &Vec3::new(0.5, 0.0, 0.0),
                        admittance_frozen: false,
                        cable_ned_m: &(q * 1.2),
                        vehicle_velocity_ned_mps: &v,
                        thrust_command_vector_ned_n: &command,
                        vehicle_known_force_ned_n: &Vec3::zeros(),
                    },
                    DT,
                );
                let accel = (-command * s + E3 * P.vehicle_mass_kg * P.gravity_mps2 + q * tension)
                    / P.vehicle_mass_kg;
                v += accel * DT;
            }
            assert!(
                (id.thrust_scale() - s).abs() < 0.02,
                "{} vs {s}",
                id.thrust_scale()
            );
        }
    }

    #[test]
    fn cable_length_is_measured_checked_and_adopted() {
        let mut id = LoadIdentification::new(LoadIdentificationConfig::default(), P);
        for _ in 0..500 {
            hover_step(&mut id, &Vec3::zeros(), &Vec3::zeros(), false, 1.44);
        }
        let s = id.status();
        assert!((s.cable_length_measured_m - 1.44).abs() < 1e-6);
        assert!(s.cable_length_mismatch);
        assert!((id.params().cable_length_m - 1.44).abs() < 1e-6);
        let mut ok = LoadIdentification::new(LoadIdentificationConfig::default(), P);
        hover_step(&mut ok, &Vec3::zeros(), &Vec3::zeros(), false, 1.21);
        assert!(!ok.status().cable_length_mismatch);
    }

    #[test]
    fn bad_settings_are_refused() {
        let d = LoadIdentificationConfig::default();
        for bad in [
            LoadIdentificationConfig {
                mass_bounds_ratio: [1.2, 2.0],
                ..d
            },
            LoadIdentificationConfig {
                max_rate_ratio_per_s: f64::NAN,
                ..d
            },
            LoadIdentificationConfig {
                thrust_scale_bounds: [0.9, 0.95],
                ..d
            },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
        assert!(d.validate().is_ok());
    }

    proptest! {
        /// Whatever the inputs do, mass and thrust scale stay in their bounds, and move no faster
        /// than their rates allow (the mass is `s rho - m_V`: both rates add).
        #[test]
        fn any_input_stays_bounded_and_rate_limited(
            steps in proptest::collection::vec(
                ((-50.0..50.0f64, -50.0..50.0f64, -50.0..50.0f64), (-3.0..3.0f64, -3.0..3.0f64), -0.3..0.3f64),
                1..300,
            ),
            offset in 0.0..0.2f64,
        ) {
            let c = LoadIdentificationConfig::default();
            let mut id = LoadIdentification::new(c, P);
            let (mut last_m, mut last_s) = (id.status().load_mass_kg, id.thrust_scale());
            for ((x, y, z), (vx, vy), tilt) in steps {
                let r3 = Vec3::new(tilt.sin(), 0.0, tilt.cos());
                id.update(
                    &IdentificationInput {
                        force_estimate_ned_n: &Vec3::new(x, y, z),
                        admittance_offset_m: &Vec3::new(offset, 0.0, 0.0),
                        admittance_frozen: false,
                        cable_ned_m: &Vec3::new(0.1, 0.0, 1.2),
                        vehicle_velocity_ned_mps: &Vec3::new(vx, vy, 0.0),
                        thrust_command_vector_ned_n: &(r3 * 30.0),
                        vehicle_known_force_ned_n: &Vec3::zeros(),
                    },
                    DT,
                );
                let (m, s) = (id.status().load_mass_kg, id.thrust_scale());
                prop_assert!((0.5..=2.0).contains(&m));
                prop_assert!((0.7..=1.3).contains(&s));
                prop_assert!((s - last_s).abs() <= c.thrust_scale_rate_per_s * DT + 1e-12);
                let hover_mass_max = (P.vehicle_mass_kg + 2.0) / 0.7;
                let m_rate = c.thrust_scale_rate_per_s * hover_mass_max + 1.3 * c.max_rate_ratio_per_s;
                prop_assert!((m - last_m).abs() <= m_rate * DT + 1e-9);
                last_m = m;
                last_s = s;
            }
        }
    }
}
