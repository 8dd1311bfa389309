//! The ground truth's log: rows to `state.csv` and to the live view's `/truth/...` channels, written
//! on a thread of their own so that no disk ever waits inside the sim's loop.

use super::SitlError;
use crate::record::Row;
use std::path::PathBuf;
use std::sync::Arc;

/// The truth log's queue and its writer thread.
pub(crate) type TruthLog = (
    std::sync::mpsc::SyncSender<Row>,
    std::thread::JoinHandle<Result<(), String>>,
);

/// A thread that writes the truth rows to `dir/state.csv` and publishes them on `view`'s context
/// as `/truth/...` (the live view and the demo's MCAP), whichever is given.
pub(crate) fn spawn_truth_writer(
    dir: Option<PathBuf>,
    view: Option<Arc<foxglove::Context>>,
) -> Result<TruthLog, SitlError> {
    let log_err = |path: &std::path::Path, e: &dyn std::fmt::Display| SitlError::Log {
        path: path.display().to_string(),
        message: e.to_string(),
    };
    let mut writer = match &dir {
        Some(dir) => {
            std::fs::create_dir_all(dir).map_err(|e| log_err(dir, &e))?;
            let path = dir.join("state.csv");
            Some(csv::Writer::from_path(&path).map_err(|e| log_err(&path, &e))?)
        }
        None => None,
    };
    let mut view = match view {
        Some(context) => Some(
            crate::view::RowView::new(
                &context,
                "/truth",
                "/truth/tf",
                crate::view::scene::TRUTH_BODY_FRAME,
            )
            .map_err(|e| log_err(std::path::Path::new("/truth"), &e))?,
        ),
        None => None,
    };
    let (tx, rx) = std::sync::mpsc::sync_channel::<Row>(8192);
    let handle = std::thread::spawn(move || {
        let mut since_flush = 0;
        for row in rx {
            if let Some(view) = view.as_mut() {
                view.row(&row, crate::view::tap::unix_ns());
            }
            let Some(writer) = writer.as_mut() else {
                continue;
            };
            writer.serialize(&row).map_err(|e| e.to_string())?;
            since_flush += 1;
            // Flush about once a second of rows, so that a killed SITL loses at most that.
            if since_flush >= 100 {
                writer.flush().map_err(|e| e.to_string())?;
                since_flush = 0;
            }
        }
        match writer.as_mut() {
            Some(w) => w.flush().map_err(|e| e.to_string()),
            None => Ok(()),
        }
    });
    Ok((tx, handle))
}
