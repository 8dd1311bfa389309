//! The bridge's intake under bad input: a short run of the mutation fuzzer (`slungload fuzz`) over
//! the recorded traffic in tests/corpus (recorded by `cargo run --release --example record_corpus`).
//!
//! The long run: `target/release/slungload fuzz --inputs 1000000 --seed 1` (docs/robustness-3-4.md).

use slungload::fuzz::corpus;
use slungload::fuzz::{Fuzzer, Options};
use slungload::wire::{self, MavMessage};
use std::path::Path;

fn corpus_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/corpus")
}

#[test]
fn ten_thousand_mutated_inputs_make_no_panic_and_no_bad_setpoint() {
    let fuzzer = Fuzzer::new(corpus::load_dir(&corpus_dir()).unwrap()).unwrap();
    let options = Options {
        inputs: 10_000,
        seed: 2026,
        first: 0,
        artifacts: None,
    };
    let report = fuzzer.run(&options, 0, |_| {});
    assert!(report.clean(), "findings: {:#?}", report.findings);
    assert_eq!(report.inputs, 10_000);
    // It reached what it is meant to test: the control step, on both flavours, and every handler.
    assert!(
        report.setpoints_checked > 10_000,
        "{} setpoints",
        report.setpoints_checked
    );
    assert!(report.engine.inputs_engaged > 1_000, "{:?}", report.engine);
    assert!(report.engine.rejected_states > 0 && report.engine.foreign_messages > 0);
    for kind in [
        "HEARTBEAT",
        "ODOMETRY",
        "EXTENDED_SYS_STATE",
        "PARAM_VALUE",
        "PARAM_SET",
        "PARAM_REQUEST_READ",
        "PARAM_REQUEST_LIST",
        "COMMAND_LONG",
        "SET_POSITION_TARGET_LOCAL_NED",
        "TIMESYNC",
    ] {
        assert!(
            report.reached_engine.get(kind).copied().unwrap_or(0) > 10,
            "{kind} barely reached the engine: {:?}",
            report.reached_engine
        );
    }
    assert!(report.malformed_frames > 0 && report.garbage_bytes > 0);
    assert!(
        report.setpoint_modes.keys().any(|m| m.starts_with("hold")),
        "{:?}",
        report.setpoint_modes
    );
    for config in ["px4.toml", "paper.toml", "sitl.toml"] {
        for outcome in ["used", "refused"] {
            let key = format!("{config} {outcome}");
            assert!(
                report.configs.get(&key).is_some_and(|&n| n > 0),
                "{key}: {:?}",
                report.configs
            );
        }
    }
}

#[test]
fn the_same_seed_replays_the_same_inputs() {
    let fuzzer = Fuzzer::new(corpus::load_dir(&corpus_dir()).unwrap()).unwrap();
    let run = |first| {
        let options = Options {
            inputs: 200,
            seed: 5,
            first,
            artifacts: None,
        };
        let r = fuzzer.run(&options, 0, |_| {});
        (r.datagrams, r.frames, r.setpoints_checked, r.mutations)
    };
    assert_eq!(run(100), run(100));
    assert_ne!(run(100), run(300));
}

#[test]
fn whole_recorded_flights_pass_and_raw_bytes_split_for_libfuzzer() {
    let recordings = corpus::load_dir(&corpus_dir()).unwrap();
    let fuzzer = Fuzzer::new(recordings.clone()).unwrap();
    for r in &recordings {
        assert!(fuzzer.check(&r.datagrams).is_ok(), "{}", r.name);
    }
    // cargo-fuzz's bytes: a gap in ms, a length, the datagram; a short tail is cut.
    let d = Fuzzer::datagrams_of(&[5, 2, 0xAA, 0xBB, 1, 9, 0xCC]);
    assert_eq!(d.len(), 2);
    assert_eq!(
        (d[0].wall_us, d[0].bytes.as_slice()),
        (5000, &[0xAA, 0xBB][..])
    );
    assert_eq!((d[1].wall_us, d[1].bytes.as_slice()), (6000, &[0xCC][..]));
}

#[test]
fn the_corpus_is_small_and_real() {
    let recordings = corpus::load_dir(&corpus_dir()).unwrap();
    let bytes: usize = recordings
        .iter()
        .flat_map(|r| &r.datagrams)
        .map(|d| d.bytes.len() + 6)
        .sum();
    assert!(bytes < 1 << 20, "{bytes} bytes");
    for r in &recordings {
        let setpoint_inputs = r
            .datagrams
            .iter()
            .flat_map(|d| wire::decode(&d.bytes).frames)
            .filter(|f| matches!(f.message, MavMessage::ODOMETRY(_)))
            .count();
        assert!(setpoint_inputs > 500, "{}: {setpoint_inputs}", r.name);
        assert!(r.datagrams.windows(2).all(|w| w[0].wall_us <= w[1].wall_us));
    }
}
