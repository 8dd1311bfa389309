//! Recorded traffic: the datagrams a bridge received in a real SITL flight, with their arrival times.
//!
//! The file format is small and needs no parser of its own beyond this one: the magic line
//! `slungload datagrams 1\n`, then for each datagram its arrival time in microseconds since the
//! recording began (u32, little-endian), its length (u16, little-endian) and its bytes.

use std::path::{Path, PathBuf};
use thiserror::Error;

const MAGIC: &[u8] = b"slungload datagrams 1\n";

/// The extension of recorded traffic under a corpus folder.
pub const EXTENSION: &str = "mavdg";

/// One datagram as it arrived.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Datagram {
    /// Arrival time since the recording began, microseconds.
    pub wall_us: u32,
    /// The bytes of the datagram.
    pub bytes: Vec<u8>,
}

/// A recording: datagrams in order of arrival.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Recording {
    /// Where it was read from (for reports).
    pub name: String,
    /// The datagrams.
    pub datagrams: Vec<Datagram>,
}

/// Why a corpus could not be read.
#[derive(Debug, Error)]
pub enum CorpusError {
    /// IO.
    #[error("{path}: {source}")]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not a recording, or cut short.
    #[error("{path}: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: &'static str,
    },
    /// The folder holds no recording.
    #[error("{0}: no *.{EXTENSION} recording in it")]
    Empty(PathBuf),
}

impl Recording {
    /// The file's bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = MAGIC.to_vec();
        for d in &self.datagrams {
            out.extend_from_slice(&d.wall_us.to_le_bytes());
            out.extend_from_slice(&(d.bytes.len() as u16).to_le_bytes());
            out.extend_from_slice(&d.bytes);
        }
        out
    }

    /// Parses a file's bytes; `path` names it in errors.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Self, CorpusError> {
        let format = |reason| CorpusError::Format {
            path: path.to_path_buf(),
            reason,
        };
        let mut rest = bytes
            .strip_prefix(MAGIC)
            .ok_or_else(|| format("not a slungload datagram recording"))?;
        let mut datagrams = Vec::new();
        while !rest.is_empty() {
            if rest.len() < 6 {
                return Err(format("truncated record header"));
            }
            let wall_us = u32::from_le_bytes([rest[0], rest[1], rest[2], rest[3]]);
            let len = usize::from(u16::from_le_bytes([rest[4], rest[5]]));
            let body = rest
                .get(6..6 + len)
                .ok_or_else(|| format("truncated datagram"))?;
            datagrams.push(Datagram {
                wall_us,
                bytes: body.to_vec(),
            });
            rest = &rest[6 + len..];
        }
        Ok(Recording {
            name: path.display().to_string(),
            datagrams,
        })
    }

    /// Writes the file.
    pub fn save(&self, path: &Path) -> Result<(), CorpusError> {
        std::fs::write(path, self.to_bytes()).map_err(|source| CorpusError::Io {
            path: path.to_path_buf(),
            source,
        })
    }

    /// Reads the file.
    pub fn load(path: &Path) -> Result<Self, CorpusError> {
        let bytes = std::fs::read(path).map_err(|source| CorpusError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_bytes(&bytes, path)
    }
}

/// Every `*.mavdg` recording in `dir`, in name order.
pub fn load_dir(dir: &Path) -> Result<Vec<Recording>, CorpusError> {
    let io = |source| CorpusError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == EXTENSION))
        .collect();
    paths.sort();
    let recordings = paths
        .iter()
        .map(|p| Recording::load(p))
        .collect::<Result<Vec<_>, _>>()?;
    if recordings.iter().all(|r| r.datagrams.is_empty()) {
        return Err(CorpusError::Empty(dir.to_path_buf()));
    }
    Ok(recordings)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_refuses_truncation() {
        let r = Recording {
            name: "x".into(),
            datagrams: vec![
                Datagram {
                    wall_us: 7,
                    bytes: vec![1, 2, 3],
                },
                Datagram {
                    wall_us: 9,
                    bytes: vec![],
                },
            ],
        };
        let bytes = r.to_bytes();
        let back = Recording::from_bytes(&bytes, Path::new("x")).unwrap();
        assert_eq!(back.datagrams, r.datagrams);
        for cut in MAGIC.len() + 1..bytes.len() {
            if cut != MAGIC.len() + 9 {
                assert!(Recording::from_bytes(&bytes[..cut], Path::new("x")).is_err());
            }
        }
        assert!(Recording::from_bytes(b"nope", Path::new("x")).is_err());
    }
}
