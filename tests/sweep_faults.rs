//! `slungload sweep faults --quick` as a user runs it: two cells through the SITL and the bridge over
//! loopback, a CSV with a row per cell and the heat map.

use std::process::Command;

#[test]
fn quick_sweep_writes_its_table_and_heat_map() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sweep");
    let o = Command::new(env!("CARGO_BIN_EXE_slungload"))
        .args(["sweep", "faults", "--quick", "--speedup", "10", "--out"])
        .arg(&out)
        .output()
        .expect("the binary runs");
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("[2/2]"), "progress: {stdout}");

    let mut csv = csv::Reader::from_path(out.join("faults.csv")).unwrap();
    let header = csv.headers().unwrap().clone();
    for column in [
        "loss",
        "latency_ms",
        "tracking_rms_m",
        "max_swing_deg",
        "estimation_error_n",
        "failsafe_setpoints",
        "inside_bounds",
    ] {
        assert!(header.iter().any(|h| h == column), "{column} in {header:?}");
    }
    let rows: Vec<csv::StringRecord> = csv.records().map(Result::unwrap).collect();
    assert_eq!(rows.len(), 2);
    let field = |r: &csv::StringRecord, name: &str| {
        r.get(header.iter().position(|h| h == name).unwrap())
            .unwrap()
            .to_string()
    };
    // The clean cell flew the scenario, and its figures are there.
    assert_eq!(field(&rows[0], "loss"), "0.0");
    let rms: f64 = field(&rows[0], "tracking_rms_m").parse().unwrap();
    assert!(rms > 0.0 && rms < 0.15, "clean cell tracking {rms}");
    // Whether each cell stayed inside is a figure of the machine's load too (the SITL runs at 10x);
    // tests/bridge_e2e.rs holds the clean flight to its bounds. Here: each cell's verdict agrees with
    // its own figures against the published bounds: a cell called inside has every figure there and
    // within its bound (so one with a figure missing or beyond its bound is called outside).
    use slungload::sweep::faults::BOUNDS;
    for r in &rows {
        let figure = |name: &str| field(r, name).parse::<f64>().ok();
        let within = |name: &str, bound: f64| figure(name).is_some_and(|x| x <= bound);
        let figures_within = within("tracking_rms_m", BOUNDS.tracking_rms_m)
            && within("estimation_error_n", BOUNDS.estimation_error_n)
            && within("compliance_error", BOUNDS.compliance_error);
        match field(r, "inside_bounds").as_str() {
            "true" => assert!(figures_within, "called inside: {r:?}"),
            "false" => {}
            other => panic!("inside_bounds is {other:?}"),
        }
    }

    let png = std::fs::read(out.join("faults_heatmap.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert!(out.join("faults.json").exists());
}
