//! Writing a flight's files: `state.csv` and `summary.json`, of one vehicle or a formation.

use crate::formation_sim::FormationRow;
use crate::record::Row;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use thiserror::Error;

/// A file could not be written.
#[derive(Debug, Error)]
pub enum OutputError {
    /// IO failed on `path`.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// The CSV writer failed on `path`.
    #[error("{path}: {source}")]
    Csv {
        /// The file.
        path: String,
        /// Why.
        source: csv::Error,
    },
}

/// Writes `rows` as CSV with a header line.
pub fn write_state_csv(path: &Path, rows: &[Row]) -> Result<(), OutputError> {
    let csv_err = |source| OutputError::Csv {
        path: path.display().to_string(),
        source,
    };
    let mut w = csv::Writer::from_path(path).map_err(csv_err)?;
    for row in rows {
        w.serialize(row).map_err(csv_err)?;
    }
    w.flush().map_err(|source| OutputError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Writes a formation's `rows` as CSV with a header line ([`FormationRow::csv_header`]).
pub fn write_formation_state_csv(
    path: &Path,
    rows: &[FormationRow],
    mode: &str,
) -> Result<(), OutputError> {
    let csv_err = |source| OutputError::Csv {
        path: path.display().to_string(),
        source,
    };
    let mut w = csv::Writer::from_path(path).map_err(csv_err)?;
    let count = rows.first().map_or(0, |r| r.vehicles.len());
    w.write_record(FormationRow::csv_header(count))
        .map_err(csv_err)?;
    for row in rows {
        w.write_record(row.csv_record(mode)).map_err(csv_err)?;
    }
    w.flush().map_err(|source| OutputError::Io {
        path: path.display().to_string(),
        source,
    })
}

/// Reads a `state.csv` back.
pub fn read_state_csv(path: &Path) -> Result<Vec<Row>, OutputError> {
    let csv_err = |source| OutputError::Csv {
        path: path.display().to_string(),
        source,
    };
    let mut r = csv::Reader::from_path(path).map_err(csv_err)?;
    r.deserialize()
        .collect::<Result<Vec<Row>, _>>()
        .map_err(csv_err)
}

/// Writes the summary (a [`crate::summary::Summary`], or a formation's) as pretty JSON.
pub fn write_summary(path: &Path, summary: &impl serde::Serialize) -> Result<(), OutputError> {
    let io_err = |source| OutputError::Io {
        path: path.display().to_string(),
        source,
    };
    let mut w = BufWriter::new(File::create(path).map_err(io_err)?);
    serde_json::to_writer_pretty(&mut w, summary).map_err(|e| io_err(e.into()))?;
    writeln!(w).map_err(io_err)?;
    w.flush().map_err(io_err)
}
