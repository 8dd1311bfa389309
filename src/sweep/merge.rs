//! `slungload sweep merge`: joins the shards of a seed sweep into the outputs one unsharded run
//! would have written (the same runs.csv, summary.json, summary.csv and histogram.png).

use super::seeds::{print_summary, read_runs, write_outputs, SweepSummary};
use super::SweepError;
use std::collections::BTreeSet;
use std::path::PathBuf;

/// `slungload sweep merge`.
#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// Output directories of `sweep seeds --shard` runs.
    #[arg(required = true)]
    pub shards: Vec<PathBuf>,
    /// Skip histogram.png.
    #[arg(long)]
    pub no_plots: bool,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

/// Reads the shards, checks that they belong together, writes the merged outputs.
pub fn run(args: MergeArgs) -> Result<(), SweepError> {
    let mut scenario: Option<String> = None;
    let mut runs = Vec::new();
    let mut seen = BTreeSet::new();
    for dir in &args.shards {
        let path = dir.join("summary.json");
        let text = std::fs::read_to_string(&path).map_err(|e| SweepError::file(&path, e))?;
        let shard: SweepSummary =
            serde_json::from_str(&text).map_err(|e| SweepError::file(&path, e))?;
        match &scenario {
            Some(s) if *s != shard.scenario => {
                return Err(SweepError::Merge(format!(
                    "{} flew scenario '{}', the others '{s}'",
                    dir.display(),
                    shard.scenario
                )))
            }
            _ => scenario = Some(shard.scenario),
        }
        for run in read_runs(&dir.join("runs.csv"))? {
            if !seen.insert(run.seed) {
                return Err(SweepError::Merge(format!(
                    "seed {} is in more than one shard (again in {})",
                    run.seed,
                    dir.display()
                )));
            }
            runs.push(run);
        }
    }
    let scenario = scenario.unwrap_or_default();
    let summary = write_outputs(&args.out, &scenario, runs, !args.no_plots)?;
    println!(
        "merged {} shards: {} runs of {}; wrote {}",
        args.shards.len(),
        summary.runs,
        scenario,
        args.out.display()
    );
    print_summary(&summary);
    Ok(())
}
