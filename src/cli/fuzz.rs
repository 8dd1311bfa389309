//! `slungload fuzz`: mutations of recorded real traffic into the bridge's intake and the config
//! parsers, with every setpoint out checked. Prints progress and the report (JSON); fails on a
//! finding, saying how to replay it.

use anyhow::{Context, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct FuzzArgs {
    /// Inputs to run.
    #[arg(long, default_value_t = 100_000)]
    inputs: u64,
    /// Folder of recorded traffic (*.mavdg).
    #[arg(long, default_value = "tests/corpus")]
    corpus: PathBuf,
    /// Seed of the run; input i of a seed is the same on every run.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Index of the first input (with --inputs 1, replays a finding).
    #[arg(long, default_value_t = 0)]
    first: u64,
    /// Where to write the inputs of findings.
    #[arg(long)]
    artifacts: Option<PathBuf>,
    /// Where to write the report (JSON); it is printed too.
    #[arg(long)]
    report: Option<PathBuf>,
}

pub fn run(args: FuzzArgs) -> Result<()> {
    use slungload::fuzz::{corpus, Fuzzer, Options};
    let fuzzer = Fuzzer::new(corpus::load_dir(&args.corpus)?)?;
    let options = Options {
        inputs: args.inputs,
        seed: args.seed,
        first: args.first,
        artifacts: args.artifacts,
    };
    let every = (args.inputs / 20).clamp(1, 50_000);
    let report = fuzzer.run(&options, every, |r| {
        eprintln!(
            "fuzz: {}/{} inputs, {:.0} s, {} panics, {} bad setpoints ({} checked), {} bad other",
            r.inputs,
            args.inputs,
            r.elapsed_s,
            r.panics,
            r.bad_setpoints,
            r.setpoints_checked,
            r.bad_other_messages
        )
    });
    let json = serde_json::to_string_pretty(&report)?;
    if let Some(path) = &args.report {
        std::fs::write(path, &json).with_context(|| format!("cannot write {}", path.display()))?;
    }
    println!("{json}");
    if !report.clean() {
        anyhow::bail!(
            "{} panics, {} bad setpoints, {} bad other messages; replay one with --seed {} --first INDEX --inputs 1",
            report.panics,
            report.bad_setpoints,
            report.bad_other_messages,
            args.seed
        );
    }
    Ok(())
}
