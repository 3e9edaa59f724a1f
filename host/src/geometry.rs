//! `mprd-host geometry`: runs the cell agents of SPEC §4 on a robot's contact tables, in memory
//! or over Zenoh (or the aggregating wave, in memory), and reports every cell's view, the wheel
//! coordinates and the message counts.

use anyhow::{anyhow, Result};
use mprd_common::geometry::agent::{CellAgent, GeometryOutcome};
use mprd_common::geometry::table::CellsFile;
use mprd_common::geometry::wave::WaveAgent;
use mprd_node::cells::{run_in_memory, ZenohCells};
use mprd_node::session::{self, Endpoints};
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::Path;
use std::time::Duration;

/// One cell in the JSON report.
#[derive(Serialize)]
pub struct CellJson {
    id: u32,
    kind: &'static str,
    p0_local: [f64; 2],
    positions: BTreeMap<String, [f64; 2]>,
}

/// One wheel in the JSON report (robot frame).
#[derive(Serialize)]
pub struct WheelJson {
    id: u32,
    x: f64,
    y: f64,
    l: f64,
    alpha: f64,
    offset: f64,
}

/// Which protocol runs on which transport.
#[derive(Debug, Clone, Copy)]
pub enum Transport<'a> {
    /// SPEC §4's flood, one task per cell, in-memory channels.
    Memory,
    /// SPEC §4's flood over Zenoh (one session in this process), with this configuration file.
    Zenoh(Option<&'a Path>),
    /// The aggregating echo wave (`geometry::wave`), one task per cell, in-memory channels.
    Wave,
}

impl Transport<'_> {
    fn name(self) -> &'static str {
        match self {
            Transport::Memory | Transport::Wave => "memory",
            Transport::Zenoh(_) => "zenoh",
        }
    }

    fn protocol(self) -> &'static str {
        match self {
            Transport::Wave => "wave",
            _ => "flood",
        }
    }
}

/// The JSON report.
#[derive(Serialize)]
pub struct GeometryJson {
    robot: String,
    transport: &'static str,
    /// `flood` (SPEC §4: every cell lists every position) or `wave` (only the master does).
    protocol: &'static str,
    cells: Vec<CellJson>,
    wheels: Vec<WheelJson>,
    messages: u64,
    rounds: u32,
}

/// Runs the agents of the protocol on the transport `transport` names.
pub fn run(file: &CellsFile, transport: Transport) -> Result<GeometryOutcome> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        match transport {
            Transport::Zenoh(zenoh_config) => {
                let session = session::open(zenoh_config, &Endpoints::default()).await?;
                let cells = ZenohCells::spawn(&session, "geometry", file, None).await?;
                cells.settle(Duration::from_secs(60)).await?;
                let outcome = cells.outcome().await;
                cells.stop().await;
                let _ = session.close().await;
                outcome.map_err(|e| anyhow!(e))
            }
            Transport::Wave => run_in_memory::<WaveAgent>(file, None).await.map_err(|e| anyhow!(e)),
            Transport::Memory => run_in_memory::<CellAgent>(file, None).await.map_err(|e| anyhow!(e)),
        }
    })
}

/// The JSON report of an outcome.
pub fn json(out: &GeometryOutcome, file: &CellsFile, transport: Transport) -> GeometryJson {
    GeometryJson {
        robot: file.name.clone(),
        transport: transport.name(),
        protocol: transport.protocol(),
        cells: out
            .cells
            .iter()
            .map(|c| CellJson {
                id: c.id,
                kind: c.kind.name(),
                p0_local: [c.p0_local.0, c.p0_local.1],
                positions: c.positions.iter().map(|(id, p)| (id.to_string(), [p.0, p.1])).collect(),
            })
            .collect(),
        wheels: out
            .wheels
            .iter()
            .map(|w| WheelJson { id: w.id, x: w.x, y: w.y, l: w.l, alpha: w.alpha, offset: w.offset })
            .collect(),
        messages: out.messages,
        rounds: out.rounds,
    }
}

/// The readable report.
pub fn text(out: &GeometryOutcome, file: &CellsFile, transport: Transport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "robot '{}': {} cells, {} messages of the {} over {}, {} rounds",
        file.name,
        out.cells.len(),
        out.messages,
        transport.protocol(),
        if let Transport::Zenoh(_) = transport { "Zenoh" } else { "in-memory channels" },
        out.rounds
    );
    for c in &out.cells {
        let _ = writeln!(
            s,
            "  cell {:>4} ({:<10}) sees p0 at ({:+.4}, {:+.4}) m; sits at ({:+.4}, {:+.4}) m in Σ_R, rotated {:+.1}°",
            c.id,
            c.kind.name(),
            c.p0_local.0 + 0.0,
            c.p0_local.1 + 0.0,
            c.robot_xy.0 + 0.0,
            c.robot_xy.1 + 0.0,
            c.robot_orientation.to_degrees() + 0.0
        );
    }
    let _ = writeln!(s, "  wheels in the robot frame Σ_R:");
    let _ = writeln!(
        s,
        "    {:>5} {:>8} {:>8} {:>7} {:>9} {:>10}",
        "id", "x [m]", "y [m]", "l [m]", "alpha [°]", "β_os [°]"
    );
    for w in &out.wheels {
        let _ = writeln!(
            s,
            "    {:>5} {:>8.4} {:>8.4} {:>7.4} {:>9.2} {:>10.2}",
            w.id,
            w.x + 0.0,
            w.y + 0.0,
            w.l,
            w.alpha.to_degrees() + 0.0,
            w.offset.to_degrees() + 0.0
        );
    }
    s
}
