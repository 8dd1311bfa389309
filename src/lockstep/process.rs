//! A firmware as a child process, in a temporary folder of its own, stopped as gently as its
//! lockstep allows.

use std::time::{Duration, Instant};

/// What failed when a firmware was started: its folder (with the path) or the executable.
#[derive(Debug)]
pub enum Spawned {
    /// The temporary folder or the log file.
    Folder(String),
    /// The executable.
    Executable,
}

/// A firmware as a child process, in a temporary folder of its own that goes with it.
///
/// Both firmwares wait on their physics: ArduCopter acts on SIGTERM in its main loop, and PX4's
/// modules stop on its lockstep clock. So [`Self::stop`] asks first (SIGTERM) while the physics still
/// answers, and kills only after a grace period.
pub struct FirmwareProcess {
    child: std::process::Child,
    folder: std::path::PathBuf,
    name: &'static str,
    keep_folder: bool,
}

impl FirmwareProcess {
    /// A new, empty folder under the system's temporary folder, named for `what`, this process and
    /// the time. On failure, its path and the error.
    pub fn fresh_folder(what: &str) -> Result<std::path::PathBuf, (String, std::io::Error)> {
        let stamp = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos())
            .unwrap_or(0);
        let folder =
            std::env::temp_dir().join(format!("slungload-{what}-{}-{stamp}", std::process::id()));
        std::fs::create_dir_all(&folder).map_err(|e| (folder.display().to_string(), e))?;
        Ok(folder)
    }

    /// Runs `command` in `folder`, its console output (stdout and stderr) to `log` (none: a file in
    /// the folder), stdin closed.
    pub fn spawn(
        name: &'static str,
        mut command: std::process::Command,
        folder: std::path::PathBuf,
        log: Option<std::path::PathBuf>,
    ) -> Result<Self, (Spawned, std::io::Error)> {
        let log_path = log.unwrap_or_else(|| folder.join("firmware.log"));
        let folder_error = |e| (Spawned::Folder(log_path.display().to_string()), e);
        if let Some(dir) = log_path.parent() {
            std::fs::create_dir_all(dir).map_err(folder_error)?;
        }
        let log = std::fs::File::create(&log_path).map_err(folder_error)?;
        let err_log = log.try_clone().map_err(folder_error)?;
        let child = command
            .current_dir(&folder)
            .stdin(std::process::Stdio::null())
            .stdout(log)
            .stderr(err_log)
            .spawn()
            .map_err(|e| (Spawned::Executable, e))?;
        tracing::info!(pid = child.id(), folder = %folder.display(), log = %log_path.display(), "{name} started");
        Ok(Self {
            child,
            folder,
            name,
            keep_folder: false,
        })
    }

    /// Leaves its folder when it stops (its logs are there).
    pub fn keep_folder(mut self) -> Self {
        self.keep_folder = true;
        self
    }

    /// The process id.
    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Its folder.
    pub fn folder(&self) -> &std::path::Path {
        &self.folder
    }

    /// Whether it has exited (and how).
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Asks it to stop (SIGTERM) and waits up to `grace`; kills it after that. Keep its physics
    /// answering meanwhile.
    pub fn stop(mut self, grace: Duration) {
        self.terminate(grace);
    }

    fn terminate(&mut self, grace: Duration) {
        if self.exited().is_none() {
            let _ = std::process::Command::new("kill")
                .args(["-TERM", &self.child.id().to_string()])
                .status();
            let deadline = Instant::now() + grace;
            while self.exited().is_none() && Instant::now() < deadline {
                std::thread::sleep(Duration::from_millis(20));
            }
            if self.exited().is_none() {
                tracing::warn!(
                    pid = self.child.id(),
                    "{} did not stop on SIGTERM; killing it",
                    self.name
                );
                let _ = self.child.kill();
                let _ = self.child.wait();
            }
        }
        if !self.keep_folder {
            let _ = std::fs::remove_dir_all(&self.folder);
        }
    }
}

impl Drop for FirmwareProcess {
    fn drop(&mut self) {
        self.terminate(Duration::from_millis(500));
    }
}
