//! `slungload tuning`: the values tuned in flight that a bridge config's tuning file keeps, beside
//! the config's; with `--drop`, removes the file. Also what `check` needs of a tuning file: the
//! values saved over a config, and how they are printed.

use anyhow::Result;
use slungload::bridge::tuning::{self, TunedValue};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TuningArgs {
    /// The bridge config whose tuning file to read.
    file: PathBuf,
    /// Remove the tuning file.
    #[arg(long)]
    drop: bool,
}

/// The values `config`'s tuning file holds over it, and the controller config they make.
pub fn saved_tuning(
    config: &slungload::bridge::BridgeConfig,
) -> Result<Option<(Vec<TunedValue>, slungload_core::ControllerConfig)>> {
    let Some(path) = &config.tuning_file else {
        return Ok(None);
    };
    let tuned = tuning::read(path, &config.controller)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    Ok(tuned.map(|t| (tuning::differences(&config.controller, &t), t)))
}

pub fn print_tuned(path: &std::path::Path, values: &[TunedValue]) {
    println!(
        "{} tuned value(s) in {} fly instead of the config's:",
        values.len(),
        path.display()
    );
    for v in values {
        println!("  {} = {} (config: {})", v.name, v.tuned, v.configured);
    }
}

pub fn run(args: TuningArgs) -> Result<()> {
    let config = slungload::bridge::BridgeConfig::load(Some(&args.file))?;
    let Some(path) = config.tuning_file.clone() else {
        println!("{} keeps no tuning file", args.file.display());
        return Ok(());
    };
    match saved_tuning(&config) {
        Ok(None) => {
            println!("no tuned values ({} does not exist)", path.display());
            return Ok(());
        }
        Ok(Some((values, _))) => print_tuned(&path, &values),
        // Unreadable or refused, the bridge ignores it; it can still be dropped.
        Err(e) => println!("{e}: the bridge ignores this tuning file"),
    }
    if args.drop {
        std::fs::remove_file(&path)?;
        println!("dropped {}: the config flies as written", path.display());
    }
    Ok(())
}
