//! `slungload check FILE`: what follows from a bridge config for the airframe it describes, and
//! where its choices are unsafe. Pure: a config in, figures and warnings out.
//!
//! The rules are those of a cascade of loops, each slower than the one it commands through
//! (config/paper.toml says how the paper's gains were chosen by them):
//! autopilot attitude > cable direction > load position, and the cable loop above the pendulum's
//! own frequency, so that it damps the swing instead of riding on it.

use super::config::BridgeConfig;

/// The autopilot's attitude loop must be at least this many times faster than the cable loop. The
/// paper's airframe flies at 1.67 (10 rad/s over 6); at damping 0.6 instead of 1 the same cable loop
/// went unstable in the plant, its phase eaten by the autopilot's lag.
pub const ATTITUDE_OVER_CABLE: f64 = 1.5;
/// The cable loop must be at least this many times faster than the pendulum `sqrt(g/l)`.
pub const CABLE_OVER_PENDULUM: f64 = 1.5;
/// The cable loop must be at least this many times faster than the load's position loop.
pub const CABLE_OVER_POSITION: f64 = 2.0;
/// The cable loop's damping ratio must be at least this: it needs its full damping, the
/// autopilot's attitude lag eats its phase.
pub const MIN_CABLE_DAMPING: f64 = 0.8;
/// Hover above this normalized thrust leaves too little to tilt, climb and resist a push.
pub const MAX_HOVER_THRUST: f64 = 0.7;

/// The largest gain from the force estimate's noise to the vehicle's acceleration, `k_I l k_q /
/// (m_L g)`, 1/s^3 m per N (the estimate enters the cable's desired direction as `f_hat / (m_L g)`,
/// the cable loop turns a direction error into acceleration by `l k_q`, and the estimate's noise
/// grows with its gain `k_I`). Measured on the real PX4 and ArduCopter firmware on our plant
/// (docs/own-airframe.md, "The long cable on the real firmware"): 44 flew on both (the paper's
/// airframe at 10/s, the long cable at 3/s); 59 (the long cable at 4/s) was lost at push 2 in 3
/// PX4 flights of 3, 147 (at 10/s) on both firmwares.
pub const MAX_ESTIMATE_NOISE_GAIN: f64 = 50.0;

/// The steady wind of the wind figure, m/s: a fresh breeze that a small multirotor still flies in.
pub const WIND_FIGURE_SPEED_MPS: f64 = 5.0;
/// The drag areas `Cd A` the wind figure assumes, m^2: a bridge config has none. Those of the
/// paper's 2 kg quad and its 1 kg load, a box about 0.16 m a side (config/windy.toml says why).
pub const WIND_FIGURE_DRAG_AREA_M2: [f64; 2] = [0.05, 0.025];
/// Sea level's air density, kg/m^3.
pub const WIND_FIGURE_AIR_DENSITY_KGPM3: f64 = 1.225;

/// The drag of a steady wind of `speed_mps` on a still vehicle and load, N: `0.5 rho CdA v^2` on
/// each, in the wind's direction. The total-momentum estimator takes their sum for an external
/// force, as it takes a push.
pub fn steady_wind_drag_n(speed_mps: f64, drag_areas_m2: [f64; 2], air_density_kgpm3: f64) -> f64 {
    0.5 * air_density_kgpm3 * (drag_areas_m2[0] + drag_areas_m2[1]) * speed_mps * speed_mps
}

/// One figure: what it is, and its value with its unit.
#[derive(Debug, Clone, PartialEq)]
pub struct Figure {
    /// What it is.
    pub name: &'static str,
    /// Its value, with units, and what it is compared with.
    pub value: String,
}

/// What `check` finds.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Findings {
    /// What follows from the config.
    pub figures: Vec<Figure>,
    /// Each unsafe choice, with the reason.
    pub warnings: Vec<String>,
}

/// The loops' natural frequencies and damping ratios, rad/s and 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Loops {
    /// The pendulum `sqrt(g/l)`, rad/s.
    pub pendulum_radps: f64,
    /// The autopilot's attitude loop, `1 / prediction.attitude_time_constant_s`, rad/s.
    pub attitude_radps: f64,
    /// The cable-direction loop, `sqrt(gains.axis_angle)`, rad/s.
    pub cable_radps: f64,
    /// Its damping ratio, `axis_rate / (2 sqrt(axis_angle))`.
    pub cable_damping: f64,
    /// The load's position loop on its softest axis, `sqrt(min gains.position)`, rad/s.
    pub position_radps: f64,
    /// Its damping ratio on that axis.
    pub position_damping: f64,
}

impl Loops {
    /// The loops of `config`.
    pub fn of(config: &BridgeConfig) -> Self {
        let c = &config.controller;
        let g = c.system.gravity_mps2;
        let (axis, k_p, k_v) = (c.gains.axis_angle, &c.gains.position, &c.gains.velocity);
        let softest = (0..3)
            .min_by(|&a, &b| k_p[a].total_cmp(&k_p[b]))
            .unwrap_or(0);
        Self {
            pendulum_radps: (g / c.system.cable_length_m).sqrt(),
            attitude_radps: 1.0 / config.prediction.attitude_time_constant_s,
            cable_radps: axis.sqrt(),
            cable_damping: c.gains.axis_rate / (2.0 * axis.sqrt()),
            position_radps: k_p[softest].sqrt(),
            position_damping: k_v[softest] / (2.0 * k_p[softest].sqrt()),
        }
    }
}

/// The figures and warnings of `config`.
pub fn check(config: &BridgeConfig) -> Findings {
    let c = &config.controller;
    let s = c.system;
    let mut found = Findings::default();
    let mut figure = |name, value: String| found.figures.push(Figure { name, value });
    let weight_n = (s.vehicle_mass_kg + s.load_mass_kg) * s.gravity_mps2;
    let hover = config.thrust_curve.normalized(weight_n);
    figure(
        "hover thrust",
        format!(
            "{hover:.3} normalized ({weight_n:.2} N for {:.2} kg; compare MPC_THR_HOVER or MOT_THST_HOVER)",
            s.vehicle_mass_kg + s.load_mass_kg
        ),
    );
    let loops = Loops::of(config);
    figure(
        "pendulum sqrt(g/l)",
        format!(
            "{:.2} rad/s ({:.2} s period, cable {:.2} m)",
            loops.pendulum_radps,
            std::f64::consts::TAU / loops.pendulum_radps,
            s.cable_length_m
        ),
    );
    figure(
        "autopilot attitude loop",
        format!(
            "{:.2} rad/s (1 / prediction.attitude_time_constant_s)",
            loops.attitude_radps
        ),
    );
    figure(
        "cable loop",
        format!(
            "{:.2} rad/s, damping {:.2} ({:.2}x the pendulum, attitude {:.2}x it)",
            loops.cable_radps,
            loops.cable_damping,
            loops.cable_radps / loops.pendulum_radps,
            loops.attitude_radps / loops.cable_radps
        ),
    );
    figure(
        "load position loop",
        format!(
            "{:.2} rad/s, damping {:.2} (cable {:.2}x it)",
            loops.position_radps,
            loops.position_damping,
            loops.cable_radps / loops.position_radps
        ),
    );
    let estimator_gain = c.estimator.gain_per_s[0].max(c.estimator.gain_per_s[1]);
    let noise_gain =
        estimator_gain * s.cable_length_m * c.gains.axis_angle / (s.load_mass_kg * s.gravity_mps2);
    figure(
        "estimate's noise to the vehicle",
        format!(
            "{noise_gain:.1} m/s^3 per N (k_I {estimator_gain:.1}/s x l k_q / (m_L g)), at most {MAX_ESTIMATE_NOISE_GAIN:.0}"
        ),
    );
    let stiffness = c
        .admittance
        .stiffness_npm
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let push_n = config.failsafe.max_force_estimate_n;
    let push_tilt = (push_n / weight_n).atan();
    figure(
        "tilt for the largest push",
        format!(
            "{:.1} deg to hold {push_n:.1} N sideways (failsafe.max_force_estimate_n), limit {:.1} deg",
            push_tilt.to_degrees(),
            c.limits.max_tilt_rad.to_degrees()
        ),
    );
    let per_newton: Vec<String> = c
        .admittance
        .stiffness_npm
        .iter()
        .map(|k| format!("{:.3}", 1.0 / k))
        .collect();
    figure(
        "static displacement F/K",
        format!("{} m per N (N, E, D)", per_newton.join(", ")),
    );
    figure(
        "displacement at the largest push",
        format!(
            "{:.2} m, targets.max_distance_m {:.2} m",
            push_n / stiffness,
            config.targets.max_distance_m
        ),
    );
    // A steady wind is a steady force to the estimator: the admittance yields by F / K. Along the
    // softest horizontal axis, the wind's direction being anyone's.
    let horizontal_k = c.admittance.stiffness_npm[0].min(c.admittance.stiffness_npm[1]);
    let wind_n = steady_wind_drag_n(
        WIND_FIGURE_SPEED_MPS,
        WIND_FIGURE_DRAG_AREA_M2,
        WIND_FIGURE_AIR_DENSITY_KGPM3,
    );
    let vehicle_share_n = steady_wind_drag_n(
        WIND_FIGURE_SPEED_MPS,
        [WIND_FIGURE_DRAG_AREA_M2[0], 0.0],
        WIND_FIGURE_AIR_DENSITY_KGPM3,
    );
    // A gust changes the drag by rho CdA V per m/s; it is yielded to, as a push is.
    let gust_n_per_mps = 2.0 * wind_n / WIND_FIGURE_SPEED_MPS;
    let steady = c.steady_force;
    figure(
        // As long as the longest name before it: `check` aligns the values on the names.
        "5 m/s wind, CdA 0.05 + 0.025 m^2",
        if steady.enabled {
            format!(
                "{wind_n:.2} N of drag (vehicle {} m^2, load {} m^2, sea level), learnt as steady wind (steady_force, {:.0} s) and not yielded to: the load holds p_ref; a gust yields {:.3} m per m/s",
                WIND_FIGURE_DRAG_AREA_M2[0],
                WIND_FIGURE_DRAG_AREA_M2[1],
                steady.time_constant_s,
                gust_n_per_mps / horizontal_k,
            )
        } else {
            format!(
                "{wind_n:.2} N of drag (vehicle {} m^2, load {} m^2, sea level), p_des {:.2} m downwind ({:.3} m per N of steady wind force, K {horizontal_k:.2} N/m on the softest horizontal axis); the controller takes the vehicle's {vehicle_share_n:.2} N for a force on the load, and the load moves less (steady_force off)",
                WIND_FIGURE_DRAG_AREA_M2[0],
                WIND_FIGURE_DRAG_AREA_M2[1],
                wind_n / horizontal_k,
                1.0 / horizontal_k
            )
        },
    );

    let mut warn = |text: String| found.warnings.push(text);
    if loops.attitude_radps < ATTITUDE_OVER_CABLE * loops.cable_radps {
        warn(format!(
            "the cable loop ({:.2} rad/s) is within {ATTITUDE_OVER_CABLE}x of the autopilot's attitude loop ({:.2} rad/s): the autopilot's lag eats the cable loop's phase; lower controller.gains.axis_angle, or measure the autopilot's attitude time constant",
            loops.cable_radps, loops.attitude_radps
        ));
    }
    if loops.cable_radps < CABLE_OVER_PENDULUM * loops.pendulum_radps {
        warn(format!(
            "the cable loop ({:.2} rad/s) is not {CABLE_OVER_PENDULUM}x above the pendulum's sqrt(g/l) ({:.2} rad/s): it rides on the swing instead of damping it; raise controller.gains.axis_angle",
            loops.cable_radps, loops.pendulum_radps
        ));
    }
    if loops.cable_damping < MIN_CABLE_DAMPING {
        warn(format!(
            "the cable loop's damping ({:.2}) is below {MIN_CABLE_DAMPING}: the autopilot's attitude lag eats its phase; raise controller.gains.axis_rate to 2 sqrt(axis_angle)",
            loops.cable_damping
        ));
    }
    if loops.cable_radps < CABLE_OVER_POSITION * loops.position_radps {
        warn(format!(
            "the load's position loop ({:.2} rad/s) is not {CABLE_OVER_POSITION}x slower than the cable loop ({:.2} rad/s) it commands through; lower controller.gains.position",
            loops.position_radps, loops.cable_radps
        ));
    }
    if push_tilt > c.limits.max_tilt_rad {
        warn(format!(
            "holding the largest push ({push_n:.1} N) needs {:.1} deg of tilt, beyond controller.limits.max_tilt_rad ({:.1} deg): the load is pushed away from its compliant path",
            push_tilt.to_degrees(),
            c.limits.max_tilt_rad.to_degrees()
        ));
    }
    if push_n / stiffness > config.targets.max_distance_m {
        warn(format!(
            "the admittance is so soft that the largest push ({push_n:.1} N) moves the load {:.2} m, beyond targets.max_distance_m ({:.2} m); raise controller.admittance.stiffness_npm",
            push_n / stiffness,
            config.targets.max_distance_m
        ));
    }
    if noise_gain > MAX_ESTIMATE_NOISE_GAIN {
        warn(format!(
            "the force estimate's noise reaches the vehicle's acceleration with a gain of {noise_gain:.0} (k_I l k_q / (m_L g)), above {MAX_ESTIMATE_NOISE_GAIN:.0}: a light load on a long cable turns the estimate's noise into the vehicle's tilt, and the real firmware lost such an airframe; lower controller.estimator.gain_per_s to {:.1}/s or below",
            // Rounded down: the gain named must be enough.
            (10.0 * MAX_ESTIMATE_NOISE_GAIN * estimator_gain / noise_gain).floor() / 10.0
        ));
    }
    if hover > MAX_HOVER_THRUST {
        warn(format!(
            "hover takes {hover:.2} of full thrust, above {MAX_HOVER_THRUST}: too little is left to tilt, climb and resist a push; check thrust_curve or hover_calibration"
        ));
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_configs_pass_without_a_warning() {
        for ardupilot in [false, true] {
            let found = check(&BridgeConfig::built_in(ardupilot));
            assert!(found.warnings.is_empty(), "{:?}", found.warnings);
            let loops = Loops::of(&BridgeConfig::built_in(ardupilot));
            assert!((loops.cable_radps - 6.0).abs() < 1e-12);
            assert!((loops.cable_damping - 1.0).abs() < 1e-12);
            assert!((loops.pendulum_radps - (9.80665f64 / 1.2).sqrt()).abs() < 1e-12);
        }
    }

    #[test]
    fn each_unsafe_choice_is_warned_with_its_reason() {
        let warned = |edit: fn(&mut BridgeConfig), expect: &str| {
            let mut config = BridgeConfig::built_in(false);
            edit(&mut config);
            let found = check(&config);
            assert_eq!(found.warnings.len(), 1, "{:?}", found.warnings);
            assert!(found.warnings[0].contains(expect), "{:?}", found.warnings);
        };
        // The estimator at 12/s: 12 x 1.2 x 36 / 9.80665 = 52.9, over 50.
        warned(
            |c| c.controller.estimator.gain_per_s = [12.0; 3],
            "estimator.gain_per_s to 11.3/s",
        );
        // A cable loop at 2 rad/s, critically damped: below the 2.86 rad/s pendulum.
        warned(
            |c| {
                c.controller.gains.axis_angle = 4.0;
                c.controller.gains.axis_rate = 4.0;
                c.controller.gains.position = [0.25; 3];
                c.controller.gains.velocity = [1.0; 3];
            },
            "pendulum",
        );
        warned(
            |c| c.prediction.attitude_time_constant_s = 0.15,
            "attitude loop",
        );
        warned(|c| c.controller.gains.axis_rate = 7.2, "damping");
        warned(|c| c.controller.gains.position = [16.0; 3], "position loop");
        warned(|c| c.failsafe.max_force_estimate_n = 25.0, "tilt");
        warned(
            |c| c.controller.admittance.stiffness_npm = [0.5; 3],
            "so soft",
        );
        warned(|c| c.thrust_curve.max_thrust_n = 35.0, "hover takes");
    }

    #[test]
    fn a_steady_wind_yields_by_its_drag_over_the_stiffness() {
        // 5 m/s on 0.075 m^2 at 1.225 kg/m^3: 0.5 x 1.225 x 0.075 x 25 = 1.148 N.
        let drag = steady_wind_drag_n(5.0, [0.05, 0.025], 1.225);
        assert!((drag - 1.1484375).abs() < 1e-12);
        let figure = |config: &BridgeConfig| {
            check(config)
                .figures
                .into_iter()
                .find(|f| f.name.starts_with("5 m/s wind"))
                .unwrap()
                .value
        };
        let mut off = BridgeConfig::built_in(false);
        off.controller.steady_force.enabled = false;
        let f = figure(&off);
        // K = 4 N/m: 1.148 / 4 = 0.287 m. The name fits the alignment of the others.
        assert!(check(&BridgeConfig::built_in(false))
            .figures
            .iter()
            .all(|f| f.name.len() <= "displacement at the largest push".len()));
        assert!(
            f.starts_with("1.15 N of drag (vehicle 0.05 m^2, load 0.025 m^2, sea level), p_des 0.29 m downwind (0.250 m per N"),
            "{f}"
        );
        assert!(f.contains("vehicle's 0.77 N"), "{f}");
        // The softest horizontal axis counts; the vertical does not.
        let mut config = off.clone();
        config.controller.admittance.stiffness_npm = [8.0, 2.0, 1.0];
        assert!(
            figure(&config).contains("p_des 0.57 m downwind (0.500 m per N"),
            "{}",
            figure(&config)
        );
        // Learnt as wind, it is not yielded to; a gust of 1 m/s in 5 m/s changes the drag by
        // 2 x 1.148 / 5 = 0.459 N, 0.115 m on K = 4 N/m.
        let mut on = off;
        on.controller.steady_force.enabled = true;
        let learnt = figure(&on);
        assert!(
            learnt.contains("not yielded to: the load holds p_ref"),
            "{learnt}"
        );
        assert!(learnt.contains("a gust yields 0.115 m per m/s"), "{learnt}");
    }

    #[test]
    fn the_static_displacement_is_one_over_the_stiffness() {
        let found = check(&BridgeConfig::built_in(false));
        let f = found
            .figures
            .iter()
            .find(|f| f.name == "static displacement F/K")
            .unwrap();
        assert!(
            f.value.starts_with("0.250, 0.250, 0.250 m per N"),
            "{}",
            f.value
        );
    }
}
