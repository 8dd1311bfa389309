//! Where a view's messages go: a Foxglove WebSocket server (live) and an MCAP file (recorded).
//!
//! The server queues each client's messages and drops when a client is slow, so publishing never
//! waits on the network. The MCAP writer writes in the thread that publishes: the bridge publishes
//! from its log thread, never from the control loop. Its chunks are finished every
//! [`Sinks::flush`] (the bridge: every 0.5 s), so after a `kill -9` the file reads up to its last
//! chunk; [`Sinks::close`] writes the summary.

use foxglove::{Context, FoxgloveError, McapWriterHandle, WebSocketServerHandle};
use serde::{Deserialize, Serialize};
use std::fs::File;
use std::io::BufWriter;
use std::net::SocketAddr;
use std::path::Path;
use std::sync::Arc;

/// The default address of the live view: Foxglove's own default port, on loopback only.
pub const DEFAULT_ADDRESS: &str = "127.0.0.1:8765";

/// `[live]`: a Foxglove WebSocket server. Absent, no server.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LiveConfig {
    /// Where to listen (host:port). Loopback by default; `0.0.0.0:8765` serves the network, and
    /// port 0 takes a free port (the log says which).
    #[serde(default = "default_address")]
    pub address: SocketAddr,
}

fn default_address() -> SocketAddr {
    DEFAULT_ADDRESS.parse().expect("a valid address")
}

impl Default for LiveConfig {
    fn default() -> Self {
        LiveConfig {
            address: default_address(),
        }
    }
}

/// A flight's sinks.
#[derive(Default)]
pub struct Sinks {
    live: Option<WebSocketServerHandle>,
    mcap: Option<McapWriterHandle<BufWriter<File>>>,
}

/// MCAP chunks gather this much before they are written, unless a flush comes first.
const CHUNK_BYTES: u64 = 1 << 20;

fn server(context: &Arc<Context>, live: &LiveConfig) -> foxglove::WebSocketServer {
    context
        .websocket_server()
        .name(format!("slungload {}", env!("CARGO_PKG_VERSION")))
        .bind(live.address.ip().to_string(), live.address.port())
}

impl Sinks {
    /// An MCAP file at `path` for `context`'s channels (uncompressed chunks).
    pub fn record(context: &Arc<Context>, path: &Path) -> Result<Self, FoxgloveError> {
        let mut sinks = Sinks::default();
        sinks.add_record(context, path)?;
        Ok(sinks)
    }

    /// Adds an MCAP file at `path`.
    pub fn add_record(&mut self, context: &Arc<Context>, path: &Path) -> Result<(), FoxgloveError> {
        let options = foxglove::McapWriteOptions::new()
            .compression(None)
            .chunk_size(Some(CHUNK_BYTES));
        self.mcap = Some(
            context
                .mcap_writer_with_options(options)
                .create(BufWriter::new(File::create(path)?))?,
        );
        Ok(())
    }

    /// Adds a live server, from a thread outside any async runtime (the SDK runs it on a runtime
    /// of its own). Returns the address it listens on.
    pub fn add_live_blocking(
        &mut self,
        context: &Arc<Context>,
        live: &LiveConfig,
    ) -> Result<SocketAddr, FoxgloveError> {
        let handle = server(context, live).start_blocking()?;
        Ok(self.keep_live(handle, live))
    }

    /// Adds a live server on the current async runtime. Returns the address it listens on.
    pub async fn add_live(
        &mut self,
        context: &Arc<Context>,
        live: &LiveConfig,
    ) -> Result<SocketAddr, FoxgloveError> {
        let handle = server(context, live)
            .tokio_runtime(&tokio::runtime::Handle::current())
            .start()
            .await?;
        Ok(self.keep_live(handle, live))
    }

    fn keep_live(&mut self, handle: WebSocketServerHandle, live: &LiveConfig) -> SocketAddr {
        let address = SocketAddr::new(live.address.ip(), handle.port());
        tracing::info!("live view: Foxglove, Open connection, ws://{address}");
        self.live = Some(handle);
        address
    }

    /// Blocks until a client is connected to the live server (at once without one).
    pub fn wait_for_client(&self) {
        while self.live.as_ref().is_some_and(|l| l.client_count() == 0) {
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }

    /// Finishes the MCAP's open chunk and writes it out.
    pub fn flush(&self) -> Result<(), FoxgloveError> {
        match &self.mcap {
            Some(m) => m.flush(),
            None => Ok(()),
        }
    }

    /// Stops the server and finishes the MCAP file (its summary and index).
    pub fn close(self) -> Result<(), FoxgloveError> {
        if let Some(live) = self.live {
            drop(live.stop());
        }
        if let Some(mcap) = self.mcap {
            mcap.close()?;
        }
        Ok(())
    }
}
