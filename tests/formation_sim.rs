//! Two and three vehicles fly the paper's flight and pushes with one load, in-process
//! (`slungload sim --scenario duo|trio`): the load tracks its compliant trajectory, the estimate
//! finds each push, the load yields to it as the admittance asks, and the vehicles stay apart.
//! Without the estimator and the admittance filter (the paper's comparison case) the load does not
//! yield.
//!
//! The bounds come from the physics, not from one run: the paper's Fig. 3 tracks its load to a few
//! centimetres under the same disturbances, so 0.1 m RMS; the estimate's noise from `d1`
//! (0.5 N a draw, through a 0.1-s filter, averaged over 0.5 s) is well under 0.3 N, 15 % of the
//! 2-N push; with it the admittance's offset is within 15 % of `K^-1 f`.

use slungload::formation_scenario::FormationScenario;
use slungload::formation_sim::{self, FormationRow, FormationSummary};
use slungload::sim::RunOptions;
use slungload_core::Mode;
use std::process::Command;

const OPTIONS: RunOptions = RunOptions {
    seed: 1,
    disturbances: true,
};

fn fly(name: &str, mode: Mode) -> (FormationScenario, Vec<FormationRow>, FormationSummary) {
    let mut scenario = FormationScenario::load(name).unwrap();
    scenario.controller.mode = mode;
    let rows = formation_sim::run(&scenario, OPTIONS).unwrap();
    let summary = FormationSummary::of(&scenario, &rows, OPTIONS);
    (scenario, rows, summary)
}

fn all_finite(rows: &[FormationRow]) -> bool {
    rows.iter().all(|r| {
        let load = [
            r.load_position,
            r.load_velocity,
            r.desired,
            r.cable_force_demand,
        ];
        load.iter()
            .chain(r.force_estimate.iter())
            .all(|v| v.iter().all(|x| x.is_finite()))
            && r.vehicles.iter().all(|v| {
                [v.position, v.velocity, v.cable_dir]
                    .iter()
                    .all(|x| x.iter().all(|x| x.is_finite()))
                    && v.attitude.coords.iter().all(|x| x.is_finite())
                    && v.setpoint_attitude.coords.iter().all(|x| x.is_finite())
                    && [v.setpoint_thrust_n, v.tension_n, v.share_tension_n]
                        .iter()
                        .all(|x| x.is_finite())
            })
    })
}

#[test]
fn duo_and_trio_fly_the_paper_pushes_compliantly() {
    for (name, vehicles) in [("duo", 2), ("trio", 3)] {
        let (scenario, rows, s) = fly(name, Mode::Transferred);
        assert_eq!(s.vehicles, vehicles);
        assert!(all_finite(&rows), "{name}: a non-finite value");
        assert!(
            s.tracking_rms_m < 0.1,
            "{name}: tracking RMS {} m",
            s.tracking_rms_m
        );
        assert!(
            s.tracking_max_m < 0.3,
            "{name}: tracking max {} m",
            s.tracking_max_m
        );
        assert_eq!(s.holds.len(), 2, "{name}: one figure per push");
        for (i, h) in s.holds.iter().enumerate() {
            let error = h.estimation_error_n.unwrap();
            assert!(
                error < 0.3,
                "{name}, push {}: estimate {error} N off",
                i + 1
            );
            assert!(
                h.compliance_error_ratio < 0.15,
                "{name}, push {}: p_des - p_ref {:.1} % off K^-1 f",
                i + 1,
                100.0 * h.compliance_error_ratio
            );
            // The load itself yields: within 20 % of the compliance asked.
            let asked = slungload_core::Vec3::from(h.expected_offset_m).norm();
            assert!(
                (h.load_displacement_m - asked).abs() < 0.2 * asked,
                "{name}, push {}: load displaced {} m, {asked} m asked",
                i + 1,
                h.load_displacement_m
            );
        }
        assert!(
            s.min_separation_m >= scenario.formation.min_separation_m,
            "{name}: vehicles {} m apart, {} m allowed",
            s.min_separation_m,
            scenario.formation.min_separation_m
        );
        assert_eq!(s.refused_steps, 0, "{name}");
    }
}

/// The paper's comparison case: no estimator, no admittance, integral action. The load holds its
/// reference against the push, displaced by less than half of what the compliant flight yields.
#[test]
fn without_the_admittance_and_the_estimator_the_load_does_not_comply() {
    for name in ["duo", "trio"] {
        let (_, rows, s) = fly(name, Mode::Baseline);
        assert!(all_finite(&rows), "{name}");
        assert!(rows.iter().all(|r| r.force_estimate.is_none()));
        for (i, h) in s.holds.iter().enumerate() {
            let asked = slungload_core::Vec3::from(h.expected_offset_m).norm();
            assert!(
                h.load_displacement_m < 0.5 * asked,
                "{name}, push {}: the baseline yielded {} m of {asked} m",
                i + 1,
                h.load_displacement_m
            );
            assert!(h.compliance_error_ratio > 0.99, "{name}: p_des moved");
        }
    }
}

/// `slungload sim --scenario trio` writes the single sim's files: state.csv with the load's
/// columns as the single vehicle's and every vehicle's numbered, summary.json, and the plots.
#[test]
fn the_cli_writes_state_csv_with_every_vehicle_s_columns_and_the_plots() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("trio");
    let o = Command::new(env!("CARGO_BIN_EXE_slungload"))
        .args(["sim", "--scenario", "trio", "--duration", "3", "--out"])
        .arg(&out)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("3 vehicles") && stdout.contains("apart"),
        "{stdout}"
    );
    let mut reader = csv::Reader::from_path(out.join("state.csv")).unwrap();
    let header: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
    let mut want: Vec<String> = ["t", "mode"].map(String::from).to_vec();
    for name in ["p_l", "v_l", "p_ref", "p_des", "f_ext", "f_hat"] {
        want.extend(["x", "y", "z"].map(|a| format!("{name}_{a}")));
    }
    for k in 1..=3 {
        want.extend(["x", "y", "z"].map(|a| format!("p_v{k}_{a}")));
        want.push(format!("tension{k}_n"));
    }
    for column in &want {
        assert!(
            header.contains(column),
            "state.csv lacks {column}: {header:?}"
        );
    }
    assert!(!header.iter().any(|c| c == "p_v4_x"));
    let records = reader.records().count();
    assert_eq!(records, 301, "one row per control step, 0 to 3 s at 100 Hz");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["vehicles"], 3);
    for png in [
        "load_position.png",
        "vehicle_positions.png",
        "top_view.png",
        "tensions.png",
    ] {
        assert!(out.join(png).is_file(), "{png} missing");
    }
}

#[test]
fn single_vehicle_options_without_a_formation_counterpart_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_slungload"))
        .args(["sim", "--scenario", "duo", "--estimator", "load", "--out"])
        .arg(dir.path())
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--estimator"));
}
