//! `slungload check`: reads a bridge config and prints what follows from it for its airframe, of
//! what will fly (the saved tuned values over the config's), and warns where a choice is unsafe.
//! Exits 1 if the config is refused, 2 if `--deny-warnings` and a warning was given.

use super::tuning::{print_tuned, saved_tuning};
use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CheckArgs {
    /// The bridge config (config/px4.toml, config/ardupilot.toml, or one's own).
    file: PathBuf,
    /// Exit 2 when a warning was given (for CI and scripts).
    #[arg(long)]
    deny_warnings: bool,
}

pub fn run(args: CheckArgs) -> Result<()> {
    use slungload::bridge::check;
    let mut config = slungload::bridge::BridgeConfig::load(Some(&args.file)).unwrap_or_else(|e| {
        eprintln!("error: {e}");
        std::process::exit(1)
    });
    // The figures are of what will fly: the saved tuned values over the config's. A tuning file
    // the bridge would ignore is said, and the config's own values are checked.
    match (saved_tuning(&config), config.tuning_file.clone()) {
        (Ok(Some((values, tuned))), Some(path)) => {
            if !values.is_empty() {
                print_tuned(&path, &values);
                println!(
                    "  (drop them with: slungload tuning {} --drop)",
                    args.file.display()
                );
            }
            config.controller = tuned;
        }
        (Err(e), _) => println!("warning: {e}: the bridge ignores this tuning file"),
        _ => {}
    }
    let found = check::check(&config);
    println!(
        "{}: vehicle {} kg, load {} kg, cable {} m",
        args.file.display(),
        config.vehicle.mass_kg,
        config.load.mass_kg,
        config.load.cable_length_m
    );
    let width = found
        .figures
        .iter()
        .map(|f| f.name.len())
        .max()
        .unwrap_or(0);
    for f in &found.figures {
        println!("  {:width$}  {}", f.name, f.value);
    }
    if found.warnings.is_empty() {
        println!("no warnings");
    }
    for w in &found.warnings {
        println!("warning: {w}");
    }
    if args.deny_warnings && !found.warnings.is_empty() {
        std::process::exit(2);
    }
    Ok(())
}
