//! `mprd-host geometry`: runs the cell agents of SPEC §4 on a robot's contact tables, in memory
//! or over Zenoh, and reports every cell's view, the wheel coordinates and the message counts.

use anyhow::{anyhow, Result};
use mprd_common::geometry::agent::GeometryOutcome;
use mprd_common::geometry::table::CellsFile;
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

/// The JSON report.
#[derive(Serialize)]
pub struct GeometryJson {
    robot: String,
    transport: &'static str,
    cells: Vec<CellJson>,
    wheels: Vec<WheelJson>,
    messages: u64,
    rounds: u32,
}

/// Runs the agents; `zenoh` selects the transport.
pub fn run(file: &CellsFile, zenoh: bool, zenoh_config: Option<&Path>) -> Result<GeometryOutcome> {
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    runtime.block_on(async {
        if zenoh {
            let session = session::open(zenoh_config, &Endpoints::default()).await?;
            let cells = ZenohCells::spawn(&session, "geometry", file, None).await?;
            cells.settle(Duration::from_secs(60)).await?;
            let outcome = cells.outcome().await;
            cells.stop().await;
            let _ = session.close().await;
            outcome.map_err(|e| anyhow!(e))
        } else {
            run_in_memory(file, None).await.map_err(|e| anyhow!(e))
        }
    })
}

/// The JSON report of an outcome.
pub fn json(out: &GeometryOutcome, file: &CellsFile, zenoh: bool) -> GeometryJson {
    GeometryJson {
        robot: file.name.clone(),
        transport: if zenoh { "zenoh" } else { "memory" },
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
pub fn text(out: &GeometryOutcome, file: &CellsFile, zenoh: bool) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "robot '{}': {} cells, {} messages over {}, {} rounds",
        file.name,
        out.cells.len(),
        out.messages,
        if zenoh { "Zenoh" } else { "in-memory channels" },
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
