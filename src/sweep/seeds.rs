//! `slungload sweep seeds`: Monte Carlo over the disturbance seed.
//!
//! Every seed is one in-process flight of the scenario with its disturbances on. The runs are
//! independent, so they go to a rayon pool, and a large sweep can be cut into shards
//! (`--shard i/n`) that machines fly separately and `sweep merge` joins.

use super::FIGURE_COLUMNS;
use super::{cell, create_dir, fly, thread_pool, write_text, Progress, SweepError};
use crate::plots::{self, HistogramPanel};
use crate::scenario::Scenario;
use crate::sim::RunOptions;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::str::FromStr;

/// `slungload sweep seeds`.
#[derive(Debug, clap::Args)]
pub struct SeedsArgs {
    /// Scenario: a name under config/ (paper) or a path to a TOML file.
    #[arg(long, default_value = "paper")]
    pub scenario: String,
    /// Seeds to fly, `A..B` with both ends included (`1..1000` is 1000 seeds).
    #[arg(long)]
    pub seeds: SeedRange,
    /// Fly only shard `i` of `n` (1 <= i <= n): every n-th seed of the range, starting at the
    /// i-th. The shards of one range partition it.
    #[arg(long)]
    pub shard: Option<Shard>,
    /// Worker threads (default: one per core, or RAYON_NUM_THREADS).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Skip histogram.png.
    #[arg(long)]
    pub no_plots: bool,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
}

/// An inclusive range of seeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SeedRange {
    /// First seed.
    pub first: u64,
    /// Last seed (included).
    pub last: u64,
}

impl FromStr for SeedRange {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (a, b) = s
            .split_once("..")
            .ok_or_else(|| format!("'{s}': expected A..B, e.g. 1..1000"))?;
        let b = b.strip_prefix('=').unwrap_or(b);
        let parse = |x: &str| {
            x.trim()
                .parse::<u64>()
                .map_err(|e| format!("'{s}': '{x}' is not a seed: {e}"))
        };
        let (first, last) = (parse(a)?, parse(b)?);
        if first > last {
            return Err(format!("'{s}': the first seed is after the last"));
        }
        Ok(SeedRange { first, last })
    }
}

/// Shard `index` of `count`, 1-based.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// Which shard, 1..=count.
    pub index: u64,
    /// How many shards.
    pub count: u64,
}

impl FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        let (i, n) = s
            .split_once('/')
            .ok_or_else(|| format!("'{s}': expected i/n, e.g. 2/8"))?;
        let parse = |x: &str| {
            x.trim()
                .parse::<u64>()
                .map_err(|e| format!("'{s}': '{x}': {e}"))
        };
        let (index, count) = (parse(i)?, parse(n)?);
        if !(1..=count).contains(&index) {
            return Err(format!("'{s}': need 1 <= i <= n"));
        }
        Ok(Shard { index, count })
    }
}

impl SeedRange {
    /// The seeds of `shard` (all of them for none): round robin, so that every shard gets an equal
    /// share and the shards of one range partition it.
    pub fn seeds(&self, shard: Option<Shard>) -> Vec<u64> {
        let Shard { index, count } = shard.unwrap_or(Shard { index: 1, count: 1 });
        (self.first..=self.last)
            .filter(|seed| (seed - self.first) % count == index - 1)
            .collect()
    }
}

/// One row of runs.csv.
#[derive(Debug, Clone, PartialEq)]
pub struct Run {
    /// The disturbance seed.
    pub seed: u64,
    /// The figures, in [`FIGURE_COLUMNS`] order.
    pub values: Vec<Option<f64>>,
}

/// The distribution of one figure over the runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Distribution {
    /// The figure (a column of runs.csv).
    pub figure: String,
    /// Runs that have it.
    pub count: usize,
    /// Smallest.
    pub min: f64,
    /// Median (nearest rank).
    pub p50: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
    /// Largest.
    pub max: f64,
    /// Mean.
    pub mean: f64,
}

/// How many runs met one of the control core's bounds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BoundCount {
    /// The figure.
    pub figure: String,
    /// Its bound (the figure must be at most this).
    pub limit: f64,
    /// Runs within it.
    pub met: usize,
    /// Runs in all.
    pub runs: usize,
}

/// summary.json of a seed sweep.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepSummary {
    /// Scenario name.
    pub scenario: String,
    /// Number of runs.
    pub runs: usize,
    /// Smallest and largest seed flown.
    pub seed_range: [u64; 2],
    /// Per figure.
    pub distributions: Vec<Distribution>,
    /// The bounds of the control core's issue that hold with disturbances.
    pub bounds: Vec<BoundCount>,
}

/// The bounds that apply with disturbances on: tracking RMS <= 0.10 m and compliance within 10 %.
const BOUNDS: [(&str, f64); 2] = [("tracking_rms_m", 0.10), ("compliance_error_max", 0.10)];

/// Flies the seeds, writes the outputs.
pub fn run(args: SeedsArgs) -> Result<(), SweepError> {
    let scenario = Scenario::load(&args.scenario)?;
    let seeds = args.seeds.seeds(args.shard);
    let pool = thread_pool(args.jobs)?;
    tracing::info!(
        scenario = %scenario.name,
        threads = pool.current_num_threads(),
        "flying {} seeds{}",
        seeds.len(),
        args.shard.map_or(String::new(), |s| format!(" (shard {}/{})", s.index, s.count))
    );
    let progress = Progress::new("sweep seeds", seeds.len());
    let runs = pool.install(|| fly_seeds(&scenario, &seeds, &progress))?;
    let elapsed = progress.elapsed_s();
    let summary = write_outputs(&args.out, &scenario.name, runs, !args.no_plots)?;
    println!(
        "{} runs of {} in {:.1} s ({:.1} ms per run, {} threads); wrote {}",
        summary.runs,
        scenario.name,
        elapsed,
        1e3 * elapsed / summary.runs.max(1) as f64,
        pool.current_num_threads(),
        args.out.display()
    );
    print_summary(&summary);
    Ok(())
}

/// Flies `scenario` once per seed, with disturbances, in the current rayon pool.
pub fn fly_seeds(
    scenario: &Scenario,
    seeds: &[u64],
    progress: &Progress,
) -> Result<Vec<Run>, SweepError> {
    seeds
        .par_iter()
        .map(|&seed| {
            let figures = fly(
                scenario,
                RunOptions {
                    seed,
                    disturbances: true,
                },
            )?;
            progress.tick();
            Ok(Run {
                seed,
                values: figures.values(),
            })
        })
        .collect()
}

/// Writes runs.csv (sorted by seed), summary.json, summary.csv and (if `plot`) histogram.png into
/// `dir`; returns the summary.
pub fn write_outputs(
    dir: &Path,
    scenario: &str,
    mut runs: Vec<Run>,
    plot: bool,
) -> Result<SweepSummary, SweepError> {
    create_dir(dir)?;
    runs.sort_by_key(|r| r.seed);
    write_runs(&dir.join("runs.csv"), &runs)?;
    let summary = summarize(scenario, &runs);
    let json = serde_json::to_string_pretty(&summary)
        .map_err(|e| SweepError::file(&dir.join("summary.json"), e))?;
    write_text(&dir.join("summary.json"), &(json + "\n"))?;
    let mut table = String::from("figure,count,min,p50,p95,max,mean\n");
    for d in &summary.distributions {
        table += &format!(
            "{},{},{},{},{},{},{}\n",
            d.figure, d.count, d.min, d.p50, d.p95, d.max, d.mean
        );
    }
    write_text(&dir.join("summary.csv"), &table)?;
    if plot {
        write_histogram(&dir.join("histogram.png"), scenario, &runs)?;
    }
    Ok(summary)
}

/// The header of runs.csv.
pub fn runs_header() -> String {
    std::iter::once("seed")
        .chain(FIGURE_COLUMNS.iter().map(|(name, _)| *name))
        .collect::<Vec<_>>()
        .join(",")
}

fn write_runs(path: &Path, runs: &[Run]) -> Result<(), SweepError> {
    let mut text = runs_header() + "\n";
    for r in runs {
        text += &r.seed.to_string();
        for v in &r.values {
            text.push(',');
            text += &cell(*v);
        }
        text.push('\n');
    }
    write_text(path, &text)
}

/// Reads a runs.csv back.
pub fn read_runs(path: &Path) -> Result<Vec<Run>, SweepError> {
    let text = std::fs::read_to_string(path).map_err(|e| SweepError::file(path, e))?;
    let mut lines = text.lines();
    if lines.next() != Some(runs_header().as_str()) {
        return Err(SweepError::file(
            path,
            format!(
                "not a runs.csv of this version (header must be {})",
                runs_header()
            ),
        ));
    }
    lines
        .enumerate()
        .map(|(i, line)| {
            let bad = |what: &str| SweepError::file(path, format!("line {}: {what}", i + 2));
            let mut cells = line.split(',');
            let seed = cells
                .next()
                .and_then(|s| s.parse().ok())
                .ok_or_else(|| bad("no seed"))?;
            let values = cells
                .map(|c| match c {
                    "" => Ok(None),
                    c => c.parse::<f64>().map(Some).map_err(|_| bad("not a number")),
                })
                .collect::<Result<Vec<_>, _>>()?;
            if values.len() != FIGURE_COLUMNS.len() {
                return Err(bad("wrong number of cells"));
            }
            Ok(Run { seed, values })
        })
        .collect()
}

/// The distributions and bound counts of `runs`.
pub fn summarize(scenario: &str, runs: &[Run]) -> SweepSummary {
    let column = |i: usize| -> Vec<f64> {
        let mut v: Vec<f64> = runs.iter().filter_map(|r| r.values[i]).collect();
        v.sort_by(f64::total_cmp);
        v
    };
    let distributions = FIGURE_COLUMNS
        .iter()
        .enumerate()
        .filter_map(|(i, (name, _))| {
            let v = column(i);
            let rank = |p: f64| v[((p * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
            (!v.is_empty()).then(|| Distribution {
                figure: name.to_string(),
                count: v.len(),
                min: v[0],
                p50: rank(0.50),
                p95: rank(0.95),
                max: v[v.len() - 1],
                mean: v.iter().sum::<f64>() / v.len() as f64,
            })
        })
        .collect();
    let bounds = BOUNDS
        .iter()
        .map(|&(figure, limit)| {
            let i = FIGURE_COLUMNS
                .iter()
                .position(|(n, _)| *n == figure)
                .expect("a bound names a figure column");
            BoundCount {
                figure: figure.to_string(),
                limit,
                met: runs
                    .iter()
                    .filter(|r| r.values[i].is_some_and(|v| v <= limit))
                    .count(),
                runs: runs.len(),
            }
        })
        .collect();
    SweepSummary {
        scenario: scenario.to_string(),
        runs: runs.len(),
        seed_range: [
            runs.first().map_or(0, |r| r.seed),
            runs.last().map_or(0, |r| r.seed),
        ],
        distributions,
        bounds,
    }
}

/// Prints the distributions as a table.
pub fn print_summary(summary: &SweepSummary) {
    println!(
        "  {:<24} {:>10} {:>10} {:>10}",
        "figure", "p50", "p95", "max"
    );
    for d in &summary.distributions {
        println!(
            "  {:<24} {:>10.4} {:>10.4} {:>10.4}",
            d.figure, d.p50, d.p95, d.max
        );
    }
    for b in &summary.bounds {
        println!(
            "  {} <= {}: {} of {} runs",
            b.figure, b.limit, b.met, b.runs
        );
    }
}

/// The figures the histogram shows, with the bound drawn on each where there is one.
const HISTOGRAMS: [(&str, &str, Option<f64>); 6] = [
    (
        "tracking_rms_m",
        "tracking RMS |p_L - p_des| [m]",
        Some(0.10),
    ),
    (
        "estimation_error_max_n",
        "max |f_hat - f_ext| at hold ends [N]",
        None,
    ),
    (
        "compliance_error_max",
        "max compliance error [-]",
        Some(0.10),
    ),
    ("max_tilt_deg", "max vehicle tilt [deg]", None),
    ("max_cable_angle_deg", "max cable angle [deg]", None),
    ("min_tension_n", "min cable tension [N]", None),
];

fn write_histogram(path: &Path, scenario: &str, runs: &[Run]) -> Result<(), SweepError> {
    let panels: Vec<HistogramPanel<'_>> = HISTOGRAMS
        .iter()
        .filter_map(|&(figure, label, bound)| {
            let i = FIGURE_COLUMNS.iter().position(|(n, _)| *n == figure)?;
            Some(HistogramPanel {
                x_label: label,
                values: runs.iter().filter_map(|r| r.values[i]).collect(),
                bound,
            })
        })
        .collect();
    let title = format!("{scenario}: {} seeds, disturbances on", runs.len());
    plots::write_histograms(path, &title, &panels)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn ranges_and_shards_parse_and_refuse_nonsense() {
        assert_eq!(
            "1..1000".parse::<SeedRange>(),
            Ok(SeedRange {
                first: 1,
                last: 1000
            })
        );
        assert_eq!("3..=5".parse::<SeedRange>().unwrap().seeds(None), [3, 4, 5]);
        assert!("5..3".parse::<SeedRange>().is_err());
        assert!("10".parse::<SeedRange>().is_err());
        assert_eq!("2/8".parse::<Shard>(), Ok(Shard { index: 2, count: 8 }));
        assert!("0/8".parse::<Shard>().is_err());
        assert!("9/8".parse::<Shard>().is_err());
        assert!("x/8".parse::<Shard>().is_err());
    }

    proptest! {
        /// The shards of a range partition it: every seed in exactly one shard, none left out, and
        /// their sizes differ by at most one.
        #[test]
        fn shards_partition_the_seeds(first in 0u64..1000, len in 0u64..500, count in 1u64..20) {
            let range = SeedRange { first, last: first + len };
            let shards: Vec<Vec<u64>> = (1..=count)
                .map(|index| range.seeds(Some(Shard { index, count })))
                .collect();
            let mut all: Vec<u64> = shards.concat();
            all.sort_unstable();
            prop_assert_eq!(all, range.seeds(None));
            let sizes: Vec<usize> = shards.iter().map(Vec::len).collect();
            prop_assert!(sizes.iter().max().unwrap() - sizes.iter().min().unwrap() <= 1);
        }
    }

    #[test]
    fn percentiles_are_nearest_rank() {
        let runs: Vec<Run> = (1..=100)
            .map(|seed| Run {
                seed,
                values: FIGURE_COLUMNS.iter().map(|_| Some(seed as f64)).collect(),
            })
            .collect();
        let s = summarize("t", &runs);
        let d = &s.distributions[0];
        assert_eq!((d.min, d.p50, d.p95, d.max), (1.0, 50.0, 95.0, 100.0));
        assert_eq!(d.mean, 50.5);
        assert_eq!(s.seed_range, [1, 100]);
    }

    #[test]
    fn runs_csv_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let runs = vec![Run {
            seed: 7,
            values: FIGURE_COLUMNS
                .iter()
                .enumerate()
                .map(|(i, _)| (i != 2).then_some(0.1 + i as f64 / 3.0))
                .collect(),
        }];
        let path = dir.path().join("runs.csv");
        write_runs(&path, &runs).unwrap();
        assert_eq!(read_runs(&path).unwrap(), runs);
    }
}
