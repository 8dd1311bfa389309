//! The bridge's intake under libFuzzer: bytes as datagrams (`Fuzzer::datagrams_of`) into a fresh
//! engine, every message out checked by the same oracle as `slungload fuzz`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use slungload::fuzz::corpus::{Datagram, Recording};
use slungload::fuzz::Fuzzer;
use std::sync::OnceLock;

fn fuzzer() -> &'static Fuzzer {
    static FUZZER: OnceLock<Fuzzer> = OnceLock::new();
    FUZZER.get_or_init(|| {
        let any = Recording {
            name: "seed".into(),
            datagrams: vec![Datagram {
                wall_us: 0,
                bytes: vec![0],
            }],
        };
        Fuzzer::new(vec![any]).expect("the built-in configs load")
    })
}

fuzz_target!(|data: &[u8]| {
    if let Err(violation) = fuzzer().check(&Fuzzer::datagrams_of(data)) {
        panic!("{violation:?}");
    }
});
