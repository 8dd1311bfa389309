//! `slungload sweep` as a user runs it: shards partition the seeds, and merging them gives what an
//! unsharded run writes.

use std::path::Path;
use std::process::{Command, Output};

fn slungload(args: &[&str]) -> Output {
    let o = Command::new(env!("CARGO_BIN_EXE_slungload"))
        .args(args)
        .output()
        .expect("the binary runs");
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn seeds_of(dir: &Path) -> Vec<u64> {
    std::fs::read_to_string(dir.join("runs.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().parse().unwrap())
        .collect()
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap()
}

#[test]
fn shards_partition_the_seeds_and_merge_equals_the_unsharded_run() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = |name: &str| tmp.path().join(name);
    let all = dir("all");
    slungload(&[
        "sweep",
        "seeds",
        "--scenario",
        "paper",
        "--seeds",
        "1..7",
        "--jobs",
        "2",
        "--out",
        all.to_str().unwrap(),
    ]);
    let shards: Vec<_> = (1..=3).map(|i| dir(&format!("shard{i}"))).collect();
    for (i, d) in shards.iter().enumerate() {
        let shard = format!("{}/3", i + 1);
        slungload(&[
            "sweep",
            "seeds",
            "--seeds",
            "1..7",
            "--shard",
            &shard,
            "--no-plots",
            "--out",
            d.to_str().unwrap(),
        ]);
    }

    let mut union: Vec<u64> = shards.iter().flat_map(|d| seeds_of(d)).collect();
    let count = union.len();
    union.sort_unstable();
    union.dedup();
    assert_eq!(union.len(), count, "no seed in two shards");
    assert_eq!(union, (1..=7).collect::<Vec<_>>(), "no seed left out");

    let merged = dir("merged");
    let mut args = vec!["sweep", "merge"];
    let names: Vec<String> = shards
        .iter()
        .map(|d| d.to_str().unwrap().to_string())
        .collect();
    args.extend(names.iter().map(String::as_str));
    args.extend(["--out", merged.to_str().unwrap()]);
    slungload(&args);
    for file in ["runs.csv", "summary.json", "summary.csv"] {
        assert_eq!(read(&merged.join(file)), read(&all.join(file)), "{file}");
    }
    assert!(
        std::fs::metadata(merged.join("histogram.png"))
            .unwrap()
            .len()
            > 1000
    );

    let summary: serde_json::Value =
        serde_json::from_str(&read(&all.join("summary.json"))).unwrap();
    assert_eq!(summary["runs"], 7);
    let rms = summary["distributions"]
        .as_array()
        .unwrap()
        .iter()
        .find(|d| d["figure"] == "tracking_rms_m")
        .unwrap();
    assert!(rms["p50"].as_f64().unwrap() <= rms["p95"].as_f64().unwrap());
    assert!(rms["p95"].as_f64().unwrap() <= rms["max"].as_f64().unwrap());
    assert!(
        rms["max"].as_f64().unwrap() <= 0.10,
        "every seed tracks within #2's bound"
    );
}

#[test]
fn merging_a_shard_twice_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("s");
    slungload(&[
        "sweep",
        "seeds",
        "--seeds",
        "1..2",
        "--no-plots",
        "--out",
        d.to_str().unwrap(),
    ]);
    let o = Command::new(env!("CARGO_BIN_EXE_slungload"))
        .args([
            "sweep",
            "merge",
            d.to_str().unwrap(),
            d.to_str().unwrap(),
            "--out",
        ])
        .arg(tmp.path().join("m"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("more than one shard"));
}

#[test]
fn mismatch_writes_the_table() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path().join("m");
    slungload(&["sweep", "mismatch", "--out", d.to_str().unwrap()]);
    let csv = read(&d.join("mismatch.csv"));
    // Every case, identification off and on, plus the header.
    assert_eq!(
        csv.lines().count(),
        2 * slungload::sweep::mismatch::CASES.len() + 1
    );
    assert!(read(&d.join("mismatch.md")).contains("| load mass +30 % | on |"));
}

#[test]
fn bad_seed_ranges_and_shards_are_clear_errors() {
    for args in [
        vec!["sweep", "seeds", "--seeds", "9..1"],
        vec!["sweep", "seeds", "--seeds", "1..9", "--shard", "4/3"],
        vec!["sweep", "seeds", "--seeds", "1..9", "--shard", "0/3"],
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_slungload"))
            .args(&args)
            .args(["--out", "x"])
            .output()
            .unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("--seeds") || err.contains("--shard"), "{err}");
    }
}
