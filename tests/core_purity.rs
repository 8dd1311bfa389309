//! The control core has no IO, no async and no clock. Three guards, none of which a change to the
//! core can get past unnoticed:
//! 1. it is its own crate, `no_std` outside its unit tests, so `std::fs`, `std::net` and `std::time`
//!    do not exist for it;
//! 2. its dependencies are an allow-list (a `no_std` crate could still pull in `tokio` or `mavlink`);
//! 3. its source never names `std` (which `extern crate std` would bring back) nor an IO or clock API.

use std::path::Path;

const ALLOWED_DEPENDENCIES: [&str; 4] = ["nalgebra", "num-traits", "serde", "thiserror"];
const FORBIDDEN: [&str; 9] = [
    "extern crate std",
    "std::",
    "tokio",
    "mavlink",
    "Instant",
    "SystemTime",
    "async ",
    ".await",
    "println!",
];

fn core_dir() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("core")
}

#[test]
fn core_dependencies_are_pure() {
    let manifest: toml::Table = std::fs::read_to_string(core_dir().join("Cargo.toml"))
        .unwrap()
        .parse()
        .unwrap();
    let deps = manifest["dependencies"].as_table().unwrap();
    for name in deps.keys() {
        assert!(
            ALLOWED_DEPENDENCIES.contains(&name.as_str()),
            "slungload-core must not depend on {name}"
        );
    }
}

#[test]
fn core_is_no_std_and_names_no_io() {
    let lib = std::fs::read_to_string(core_dir().join("src/lib.rs")).unwrap();
    assert!(
        lib.contains("#![cfg_attr(not(test), no_std)]"),
        "slungload-core must stay no_std"
    );
    let mut files = 0;
    for entry in std::fs::read_dir(core_dir().join("src")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "rs") {
            files += 1;
            let text = std::fs::read_to_string(&path).unwrap();
            for (n, line) in text.lines().enumerate() {
                let code = line.split("//").next().unwrap();
                for word in FORBIDDEN {
                    assert!(
                        !code.contains(word),
                        "{}:{}: the core must not use `{word}`: {line}",
                        path.display(),
                        n + 1
                    );
                }
            }
        }
    }
    assert!(
        files >= 10,
        "scanned {files} files: the core's layout changed, update this guard"
    );
}
