//! `slungload sweep`: many flights reduced to tables and plots (Monte Carlo over seeds, the
//! model-mismatch table, the fault matrix). Its arguments and its work are the library's
//! [`slungload::sweep`]; here its error meets the command line's.

use anyhow::Result;

pub fn run(args: slungload::sweep::SweepArgs) -> Result<()> {
    Ok(slungload::sweep::run(args)?)
}
