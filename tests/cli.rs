//! The `slungload` binary as a user runs it.

use std::path::Path;
use std::process::{Command, Output};

fn slungload(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_slungload"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

const COLUMNS: &str = "t,p_l_x,p_l_y,p_l_z,v_l_x,v_l_y,v_l_z,p_v_x,p_v_y,p_v_z,v_v_x,v_v_y,v_v_z,q_x,q_y,q_z,w_l_x,w_l_y,w_l_z,att_w,att_x,att_y,att_z,p_ref_x,p_ref_y,p_ref_z,p_des_x,p_des_y,p_des_z,f_ext_x,f_ext_y,f_ext_z,f_hat_x,f_hat_y,f_hat_z,thrust_n,sp_w,sp_x,sp_y,sp_z,sp_thrust_n,tension_n,mode";

#[test]
fn sim_writes_csv_summary_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("paper");
    let o = slungload(&[
        "sim",
        "--scenario",
        "paper",
        "--duration",
        "6",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("real-time factor"), "{stdout}");

    let csv = std::fs::read_to_string(out.join("state.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    assert!(header.starts_with(COLUMNS), "header: {header}");
    // One row per control step at 100 Hz over 6 s, plus the header.
    assert_eq!(csv.lines().count(), 602);
    let width = header.split(',').count();
    assert!(
        csv.lines().all(|l| l.split(',').count() == width),
        "every row has every column"
    );

    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert!(summary["tracking_rms_m"].as_f64().unwrap() > 0.0);
    assert!(summary["realtime_factor"].as_f64().unwrap() > 1.0);
    assert_eq!(summary["mode"], "transferred");

    for png in [
        "force.png",
        "load_position.png",
        "cable_direction.png",
        "path_3d.png",
        "attitude.png",
        "cable_thrust.png",
        "vehicle_thrust.png",
    ] {
        let bytes = std::fs::read(out.join(png)).unwrap_or_else(|_| panic!("{png} missing"));
        assert!(
            bytes.len() > 10_000 && bytes.starts_with(b"\x89PNG"),
            "{png} is not a real plot"
        );
    }
}

#[test]
fn baseline_leaves_the_estimate_columns_empty() {
    let dir = tempfile::tempdir().unwrap();
    let o = slungload(&[
        "sim",
        "--controller",
        "baseline",
        "--duration",
        "1",
        "--no-plots",
        "--out",
        dir.path().to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = slungload::output::read_state_csv(&dir.path().join("state.csv")).unwrap();
    assert!(rows
        .iter()
        .all(|r| r.force_estimate().is_none() && r.mode == "baseline"));
}

#[test]
fn bad_arguments_are_a_clear_error_not_a_panic() {
    for args in [
        vec!["sim"],
        vec!["sim", "--out", "x", "--controller", "bogus"],
        vec!["sim", "--out", "x", "--flight-controller", "nope"],
        vec!["sim", "--out", "x", "--seed", "-3"],
        vec!["fly"],
    ] {
        let o = slungload(&args);
        assert!(!o.status.success(), "{args:?} must fail");
        let e = stderr(&o);
        assert!(!e.contains("panicked"), "{args:?}: {e}");
        assert!(e.contains("error"), "{args:?}: {e}");
    }
}

#[test]
fn bad_scenarios_are_a_clear_error_not_a_panic() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: &str| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let paper =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("config/paper.toml"))
            .unwrap();
    let cases = [
        (
            write("garbage.toml", "this is = = not toml"),
            "garbage.toml",
        ),
        (
            write(
                "nan.toml",
                &paper.replace("duration_s = 30.0", "duration_s = nan"),
            ),
            "duration_s must be positive",
        ),
        (
            write(
                "mass.toml",
                &paper.replace("vehicle_mass_kg = 2.0", "vehicle_mass_kg = 0.0"),
            ),
            "vehicle_mass_kg",
        ),
        (
            write(
                "typo.toml",
                &paper.replace("[controller.gains]", "[controller.gain]"),
            ),
            "unknown field",
        ),
    ];
    for (path, expect) in cases {
        let o = slungload(&[
            "sim",
            "--scenario",
            path.to_str().unwrap(),
            "--out",
            dir.path().join("o").to_str().unwrap(),
        ]);
        let e = stderr(&o);
        assert_eq!(o.status.code(), Some(1), "{}: {e}", path.display());
        assert!(
            e.contains(expect) && !e.contains("panicked"),
            "{}: {e}",
            path.display()
        );
    }
    let o = slungload(&["sim", "--scenario", "no-such", "--out", "x"]);
    assert!(
        !o.status.success() && stderr(&o).contains("built-in"),
        "{}",
        stderr(&o)
    );
    let o = slungload(&[
        "sim",
        "--duration=-1",
        "--out",
        dir.path().join("o").to_str().unwrap(),
    ]);
    assert!(
        !o.status.success() && stderr(&o).contains("duration_s"),
        "{}",
        stderr(&o)
    );
}

/// `--help` lists every subcommand with what it does, each subcommand has a `--help` of its own
/// that names its usage, and `sim --help` names its flags.
#[test]
fn help_documents_the_subcommands() {
    let o = slungload(&["--help"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    let listed: Vec<(&str, &str)> = text
        .lines()
        .skip_while(|l| l.trim() != "Commands:")
        .skip(1)
        .take_while(|l| !l.trim().is_empty())
        .filter_map(|l| l.trim().split_once(char::is_whitespace))
        .map(|(name, about)| (name, about.trim()))
        .collect();
    let names: Vec<&str> = listed.iter().map(|(n, _)| *n).collect();
    assert_eq!(
        names,
        ["sim", "sitl", "push", "bridge", "check", "tuning", "demo", "sweep", "fuzz", "help"],
        "{text}"
    );
    for (name, about) in listed.iter().filter(|(n, _)| *n != "help") {
        assert!(about.len() > 20, "{name}: {about:?}");
        let o = slungload(&[name, "--help"]);
        assert!(o.status.success(), "{name} --help: {}", stderr(&o));
        let help = String::from_utf8_lossy(&o.stdout);
        assert!(
            help.contains(&format!("Usage: slungload {name}")),
            "{name} --help:\n{help}"
        );
    }
    let o = slungload(&["sim", "--help"]);
    let text = String::from_utf8_lossy(&o.stdout);
    for flag in [
        "--scenario",
        "--controller",
        "--flight-controller",
        "--seed",
        "--no-disturbance",
        "--duration",
        "--out",
    ] {
        assert!(text.contains(flag), "sim --help lacks {flag}");
    }
}

/// `slungload check` on a config of an airframe of one's own: its figures, and the one warning it
/// earns (a light load on a long cable: the estimate's noise reaches the vehicle 3.3 times as
/// strongly as on the paper's airframe), gone at the estimator gain it names; the same config with
/// its cable loop tuned below the pendulum gets the pendulum's warning instead; a bad value is
/// refused with the file, the line and the field.
#[test]
fn check_prints_an_airframe_s_figures_and_warns_of_a_soft_cable_loop() {
    let o = slungload(&["check", "config/px4_long_cable.toml"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    // 2.0 kg on 32 N of full thrust; sqrt(9.80665 / 2.0) = 2.214 rad/s; K = 4 N/m.
    for expected in [
        "hover thrust                      0.613",
        "pendulum sqrt(g/l)                2.21 rad/s",
        "cable loop                        6.00 rad/s, damping 1.00",
        "tilt for the largest push         22.2 deg",
        "0.250, 0.250, 0.250 m per N",
        // 10/s x 2.0 m x 36/s^2 / (0.5 kg x 9.80665 m/s^2) = 146.8, over 50: 50 / 146.8 x 10/s.
        "estimate's noise to the vehicle   146.8 m/s^3 per N",
        "warning: the force estimate's noise reaches the vehicle's acceleration with a gain of 147",
        "lower controller.estimator.gain_per_s to 3.4/s or below",
    ] {
        assert!(stdout.contains(expected), "{expected:?} not in:\n{stdout}");
    }
    assert_eq!(stdout.matches("warning:").count(), 1, "{stdout}");

    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string("config/px4_long_cable.toml").unwrap();
    let calm_path = dir.path().join("calm.toml");
    std::fs::write(
        &calm_path,
        text.replace(
            "gain_per_s = [10.0, 10.0, 10.0]",
            "gain_per_s = [3.0, 3.0, 3.0]",
        ),
    )
    .unwrap();
    let o = slungload(&["check", calm_path.to_str().unwrap(), "--deny-warnings"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    assert!(String::from_utf8_lossy(&o.stdout).contains("no warnings"));
    // A cable loop of 2 rad/s, below the 2.21 rad/s pendulum (and the position loop slowed with it).
    let soft = text
        .replace("axis_angle = 36.0", "axis_angle = 4.0")
        .replace("axis_rate = 12.0", "axis_rate = 4.0")
        .replace(
            "position = [4.0, 4.0, 4.0]",
            "position = [0.25, 0.25, 0.25]",
        )
        .replace("velocity = [3.6, 3.6, 3.6]", "velocity = [1.0, 1.0, 1.0]");
    let soft_path = dir.path().join("soft.toml");
    std::fs::write(&soft_path, soft).unwrap();
    let o = slungload(&["check", soft_path.to_str().unwrap(), "--deny-warnings"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let warnings: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("warning:"))
        .collect();
    assert_eq!(warnings.len(), 1, "{stdout}");
    assert!(
        warnings[0].contains("2.00 rad/s") && warnings[0].contains("pendulum"),
        "{stdout}"
    );

    let bad_line = text
        .lines()
        .position(|l| l.starts_with("load_stale_s"))
        .unwrap()
        + 1;
    let bad = text.replace("load_stale_s = 0.2", "load_stale_s = -0.2");
    let bad_path = dir.path().join("bad.toml");
    std::fs::write(&bad_path, bad).unwrap();
    let o = slungload(&["check", bad_path.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1));
    let expected = format!(
        "{}:{bad_line}: failsafe.load_stale_s: must be a positive number of seconds, got -0.2",
        bad_path.display()
    );
    assert!(stderr(&o).contains(&expected), "{}", stderr(&o));
    // A field of the wrong type: named, with its line.
    let typo = text.replace("mass_kg = 1.5 ", "mass_kg = \"1.5\" ");
    std::fs::write(&bad_path, typo).unwrap();
    let o = slungload(&["check", bad_path.to_str().unwrap()]);
    let e = stderr(&o);
    assert!(e.contains(": vehicle.mass_kg: invalid type"), "{e}");
}

/// A firmware flight takes the bundled SITL's options and reads them, before any firmware starts:
/// a scenario or a bridge config that is not there is named.
#[test]
fn a_firmware_flight_reads_the_bundled_sitl_s_options() {
    for autopilot in ["px4-sitl", "ardupilot-sitl"] {
        let o = slungload(&[
            "demo",
            "--autopilot",
            autopilot,
            "--load-sensor",
            "cable-angle",
            "--vehicle-state",
            "outdoor-gps",
            "--scenario",
            "no_such_airframe",
        ]);
        assert!(!o.status.success());
        assert!(stderr(&o).contains("no_such_airframe"), "{}", stderr(&o));
        let o = slungload(&[
            "demo",
            "--autopilot",
            autopilot,
            "--config",
            "/nonexistent/bridge.toml",
        ]);
        assert!(!o.status.success());
        assert!(
            stderr(&o).contains("/nonexistent/bridge.toml"),
            "{}",
            stderr(&o)
        );
    }
}
