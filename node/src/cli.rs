//! Command-line options shared by the node binaries.

use crate::clock::NodeClock;
use crate::session::Endpoints;

/// Zenoh and clock options common to every node, as the binaries parse them.
#[derive(Debug, Clone, Default)]
pub struct NodeArgs {
    /// Zenoh configuration file.
    pub zenoh_config: Option<std::path::PathBuf>,
    /// Endpoints to listen on.
    pub listen: Vec<String>,
    /// Endpoints to connect to.
    pub connect: Vec<String>,
    /// Injected clock offset (ms).
    pub clock_offset_ms: f64,
    /// Injected clock drift (ppm).
    pub clock_drift_ppm: f64,
}

impl NodeArgs {
    /// The endpoints.
    pub fn endpoints(&self) -> Endpoints {
        Endpoints { listen: self.listen.clone(), connect: self.connect.clone() }
    }

    /// The node clock, after checking the injected values.
    pub fn clock(&self) -> Result<NodeClock, String> {
        if !self.clock_offset_ms.is_finite() || self.clock_offset_ms.abs() > 3_600_000.0 {
            return Err(format!("--clock-offset-ms {} must be finite and within an hour", self.clock_offset_ms));
        }
        if !self.clock_drift_ppm.is_finite() || self.clock_drift_ppm.abs() > 1000.0 {
            return Err(format!("--clock-drift-ppm {} must be within ±1000", self.clock_drift_ppm));
        }
        Ok(NodeClock::new(self.clock_offset_ms, self.clock_drift_ppm))
    }
}

/// Sets up logging to stderr (`RUST_LOG` selects the level; warnings by default).
pub fn init_logging() {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn,zenoh=error"));
    let _ = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).try_init();
}
