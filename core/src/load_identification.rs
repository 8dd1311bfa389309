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
//! A thrust-model error (the rotors make `s` times the commanded thrust) is, in hover, the same
//! force as a load-mass error of `(1/s - 1)(m_V + m_L)`, and is identified as one. For the vertical
//! loop that is exact (the commanded thrust then carries the true weight); the cable's swing model
//! keeps a slightly wrong `m_L`, which the measured figures show does not matter within +-15 %.
//!
//! ## Cable length
//! The length is measured directly as `|p_L - p_V|`, low-passed over `cable_filter_s`, and compared
//! with the configured one: [`LoadIdentificationStatus::cable_length_mismatch`] is set when they
//! differ by more than `cable_tolerance_m`. It is reported, not adopted: the cable direction is
//! already measured from the positions, and the length enters only the swing model's `m_V l`.

use crate::error::CoreError;
use crate::model::SystemParams;
use crate::{Vec3, E3};
use num_traits::Float;
use serde::{Deserialize, Serialize};

/// Settings of the load identification (`[controller.load_identification]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoadIdentificationConfig {
    /// Whether the mass is identified at all (the cable check always runs).
    pub enabled: bool,
    /// Seconds after engagement during which every vertical force is taken as weight, s.
    pub settle_s: f64,
    /// Adaptation gain while settling, 1/s (`dm/dt = gain * f_z / g`).
    pub settle_gain_per_s: f64,
    /// Adaptation gain afterwards, while nothing interacts, 1/s.
    pub track_gain_per_s: f64,
    /// `[low, high]`: the identified mass stays within these multiples of the configured one.
    pub mass_bounds_ratio: [f64; 2],
    /// Largest change per second, as a multiple of the configured mass, 1/s.
    pub max_rate_ratio_per_s: f64,
    /// After settling, the mass adapts only while `|f_hat|` is below this, N.
    pub quiet_force_n: f64,
    /// After settling, the mass adapts only while `|p_des - p_ref|` is below this, m.
    pub quiet_offset_m: f64,
    /// Time constant of the measured cable length's low-pass, s.
    pub cable_filter_s: f64,
    /// The measured and configured cable lengths may differ by this much, m.
    pub cable_tolerance_m: f64,
}

impl Default for LoadIdentificationConfig {
    /// On. Settling over the first 3 s (a hover before the job starts); its gain of 2/s is well
    /// under the force estimator's 10/s, so the two loops do not fight (closed-loop poles at
    /// -2.8 and -7.2/s with k_I = 10). Afterwards a 20-s time constant follows a slowly changing
    /// load. Mass within 0.5-2x the configured one, changing at most 0.5x of it per second. Quiet
    /// means under 0.3 N and 5 cm, above the force noise of the paper's disturbances (~0.1 N).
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
            cable_filter_s: 1.0,
            cable_tolerance_m: 0.05,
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
        let non_negative = |x: f64| x.is_finite() && x >= 0.0;
        let [low, high] = self.mass_bounds_ratio;
        if !(low.is_finite() && high.is_finite() && 0.0 < low && low <= 1.0 && 1.0 <= high) {
            return bad("load_identification.mass_bounds_ratio (need 0 < low <= 1 <= high)");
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
            ("load_identification.cable_filter_s", self.cable_filter_s),
            (
                "load_identification.cable_tolerance_m",
                self.cable_tolerance_m,
            ),
        ] {
            if !non_negative(x) {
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
    /// Whether the mass adapted at this step (false: frozen, or identification off).
    pub adapting: bool,
    /// Whether the mass sits at one of its bounds (the rest of the error then shows as a force).
    pub at_bound: bool,
    /// The phase.
    pub phase: IdentificationPhase,
    /// The cable length measured from the positions, low-passed, m.
    pub cable_length_measured_m: f64,
    /// Whether it differs from the configured length by more than the tolerance.
    pub cable_length_mismatch: bool,
}

/// The identification's state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadIdentification {
    config: LoadIdentificationConfig,
    configured: SystemParams,
    mass_kg: f64,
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
            mass_kg: configured.load_mass_kg,
            since_engaged_s: 0.0,
            cable_length_m: None,
            adapting: false,
        }
    }

    /// A new engagement: settling starts again. The mass learnt so far is kept (the load is the
    /// same one), and so is the cable length.
    pub fn restart(&mut self) {
        self.since_engaged_s = 0.0;
    }

    /// The system the controller should use now: the configured one with the identified load mass.
    pub fn params(&self) -> SystemParams {
        SystemParams {
            load_mass_kg: self.mass_kg,
            ..self.configured
        }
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

    /// One step of `dt_s`: `f_hat_ned_n` is the force estimate made with [`Self::params`], and
    /// `admittance_offset_m = p_des - p_ref`; `admittance_frozen` says the estimate is not trusted.
    /// `cable_m` is the measured `|p_L - p_V|`.
    pub fn update(
        &mut self,
        f_hat_ned_n: &Vec3,
        admittance_offset_m: &Vec3,
        admittance_frozen: bool,
        cable_m: f64,
        dt_s: f64,
    ) {
        let c = &self.config;
        let alpha = if c.cable_filter_s > 0.0 {
            1.0 - Float::exp(-dt_s / c.cable_filter_s)
        } else {
            1.0
        };
        self.cable_length_m = Some(match self.cable_length_m {
            Some(l) => l + alpha * (cable_m - l),
            None => cable_m,
        });

        let gain = match self.phase() {
            IdentificationPhase::Settling => Some(c.settle_gain_per_s),
            IdentificationPhase::Tracking => {
                let quiet = self.interaction_force(f_hat_ned_n).norm() < c.quiet_force_n
                    && admittance_offset_m.norm() < c.quiet_offset_m;
                (quiet && !admittance_frozen).then_some(c.track_gain_per_s)
            }
        };
        self.since_engaged_s += dt_s;
        self.adapting = c.enabled && !admittance_frozen && gain.is_some();
        if let (true, Some(gain)) = (self.adapting, gain) {
            // A downward residual (f_z > 0) means more weight than the model carries.
            let m0 = self.configured.load_mass_kg;
            let max_step = c.max_rate_ratio_per_s * m0 * dt_s;
            let step = (gain * f_hat_ned_n.z / self.configured.gravity_mps2 * dt_s)
                .clamp(-max_step, max_step);
            let [low, high] = c.mass_bounds_ratio;
            self.mass_kg = (self.mass_kg + step).clamp(low * m0, high * m0);
        }
    }

    /// The state, for the log.
    pub fn status(&self) -> LoadIdentificationStatus {
        let m0 = self.configured.load_mass_kg;
        let [low, high] = self.config.mass_bounds_ratio;
        let length = self
            .cable_length_m
            .unwrap_or(self.configured.cable_length_m);
        LoadIdentificationStatus {
            load_mass_kg: self.mass_kg,
            adapting: self.adapting,
            at_bound: self.config.enabled
                && (self.mass_kg <= low * m0 || self.mass_kg >= high * m0),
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
    use crate::model::STANDARD_GRAVITY;
    use proptest::prelude::*;

    const P: SystemParams = SystemParams {
        vehicle_mass_kg: 2.0,
        load_mass_kg: 1.0,
        cable_length_m: 1.2,
        gravity_mps2: STANDARD_GRAVITY,
    };
    const DT: f64 = 0.01;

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
                self.id.update(&self.f_hat, &offset, frozen, 1.2, DT);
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

    #[test]
    fn cable_length_is_measured_and_checked() {
        let mut id = LoadIdentification::new(LoadIdentificationConfig::default(), P);
        for _ in 0..500 {
            id.update(&Vec3::zeros(), &Vec3::zeros(), false, 1.44, DT);
        }
        let s = id.status();
        assert!((s.cable_length_measured_m - 1.44).abs() < 1e-6);
        assert!(s.cable_length_mismatch);
        let mut ok = LoadIdentification::new(LoadIdentificationConfig::default(), P);
        ok.update(&Vec3::zeros(), &Vec3::zeros(), false, 1.21, DT);
        assert!(!ok.status().cable_length_mismatch);
    }

    #[test]
    fn bad_settings_are_refused() {
        let mut c = LoadIdentificationConfig::default();
        c.mass_bounds_ratio = [1.2, 2.0];
        assert!(c.validate().is_err());
        let mut c = LoadIdentificationConfig::default();
        c.max_rate_ratio_per_s = f64::NAN;
        assert!(c.validate().is_err());
        assert!(LoadIdentificationConfig::default().validate().is_ok());
    }

    proptest! {
        /// Whatever the estimate does, the mass stays in its bounds and moves no faster than allowed.
        #[test]
        fn any_input_stays_bounded_and_rate_limited(
            forces in proptest::collection::vec((-50.0..50.0f64, -50.0..50.0f64, -50.0..50.0f64), 1..400),
            offset in 0.0..0.2f64,
        ) {
            let c = LoadIdentificationConfig::default();
            let mut id = LoadIdentification::new(c, P);
            let mut last = id.status().load_mass_kg;
            for (x, y, z) in forces {
                id.update(&Vec3::new(x, y, z), &Vec3::new(offset, 0.0, 0.0), false, 1.2, DT);
                let m = id.status().load_mass_kg;
                prop_assert!((0.5..=2.0).contains(&m));
                prop_assert!((m - last).abs() <= c.max_rate_ratio_per_s * DT + 1e-12);
                last = m;
            }
        }
    }
}
