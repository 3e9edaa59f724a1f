//! Contact tables (SPEC §4) from TOML, and their validation. The cells' contact sensors are
//! simulated by this file; a real sensor would publish the same table.
//!
//! ```toml
//! name = "robot3"          # optional: the robot's name in the emitted model
//! [[cell]]
//! id = 1
//! kind = "cpu"             # wheel | connection | battery | cpu
//! master = true
//! contacts = { b = [2, "a"], d = [3, "a"], f = [4, "c"] }   # side = [neighbour id, neighbour side]
//! [[cell]]
//! id = 2
//! kind = "wheel"
//! cockpit = true
//! contacts = { a = [1, "b"] }
//! radius = 0.05            # wheel cells, optional: wheel radius (m), default 0.05
//! drive_node = 1           # wheel cells, optional: CANopen node ids of the two axes
//! steer_node = 2
//! ```
//!
//! Optional `[drive]` and `[limits]` tables, as in a model file, give the robot's encoder
//! constants and motion limits (defaults where absent).

use super::Side;
use crate::model::{
    drive_constants, motion_limits, DefinitionError, DriveConstants, MotionLimits, RawDrive, RawLimits, Source,
};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use toml::Spanned;

/// Default wheel radius (m) for wheel cells that do not give one.
pub const DEFAULT_RADIUS: f64 = 0.05;

/// Kind of a cell (SPEC §1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum CellKind {
    /// A wheel cell: one steered, driven wheel.
    Wheel,
    /// Structure.
    Connection,
    /// Battery.
    Battery,
    /// The robot computer.
    Cpu,
}

impl CellKind {
    /// The TOML name.
    pub fn name(self) -> &'static str {
        match self {
            CellKind::Wheel => "wheel",
            CellKind::Connection => "connection",
            CellKind::Battery => "battery",
            CellKind::Cpu => "cpu",
        }
    }
}

/// Per-cell wheel parameters (wheel cells only; all optional).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct WheelParams {
    /// Wheel radius (m).
    pub radius: f64,
    /// Steering offset β_os (rad); computed from the cell's orientation when absent.
    pub offset: Option<f64>,
    /// CANopen node of the wheel axis.
    pub drive_node: Option<u8>,
    /// CANopen node of the steering axis.
    pub steer_node: Option<u8>,
}

/// One cell's definition: its identity and its contact table.
#[derive(Debug, Clone, PartialEq)]
pub struct CellDef {
    /// Unique cell id.
    pub id: u32,
    /// Kind.
    pub kind: CellKind,
    /// Whether this is the master cell.
    pub master: bool,
    /// Whether this is the cockpit cell (x_R points from p0 through it).
    pub cockpit: bool,
    /// Side → (neighbour id, neighbour's side).
    pub contacts: BTreeMap<Side, (u32, Side)>,
    /// Wheel parameters, for wheel cells.
    pub wheel: Option<WheelParams>,
}

/// A robot's cells.
#[derive(Debug, Clone, PartialEq)]
pub struct CellsFile {
    /// Robot name.
    pub name: String,
    /// Cells, in file order.
    pub cells: Vec<CellDef>,
    /// The robot's encoder constants (`[drive]`).
    pub drive: DriveConstants,
    /// The robot's motion limits (`[limits]`).
    pub limits: MotionLimits,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCell {
    id: u32,
    kind: CellKind,
    #[serde(default)]
    master: bool,
    #[serde(default)]
    cockpit: bool,
    #[serde(default)]
    contacts: BTreeMap<String, (u32, String)>,
    radius: Option<f64>,
    offset: Option<f64>,
    drive_node: Option<u8>,
    steer_node: Option<u8>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawCells {
    name: Option<String>,
    drive: Option<Spanned<RawDrive>>,
    limits: Option<Spanned<RawLimits>>,
    #[serde(default)]
    cell: Vec<Spanned<RawCell>>,
}

fn side(src: &Source, at: usize, id: u32, name: &str) -> Result<Side, DefinitionError> {
    Side::from_name(name)
        .ok_or_else(|| src.error(Some(at), format!("cell {id}: unknown side '{name}' (sides are a, b, c, d, e, f)")))
}

impl CellsFile {
    /// Parses and validates contact tables from TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<CellsFile, DefinitionError> {
        let src = Source { origin, text };
        let raw: RawCells = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let mut cells = Vec::with_capacity(raw.cell.len());
        for spanned in &raw.cell {
            let at = spanned.span().start;
            let r = spanned.get_ref();
            let mut contacts = BTreeMap::new();
            for (s, (n, t)) in &r.contacts {
                contacts.insert(side(&src, at, r.id, s)?, (*n, side(&src, at, r.id, t)?));
            }
            let is_wheel = r.kind == CellKind::Wheel;
            let has_wheel_fields =
                r.radius.is_some() || r.offset.is_some() || r.drive_node.is_some() || r.steer_node.is_some();
            if !is_wheel && has_wheel_fields {
                return Err(src.error(
                    Some(at),
                    format!("cell {}: radius, offset and node ids belong to wheel cells only", r.id),
                ));
            }
            let wheel = if is_wheel {
                let radius = r.radius.unwrap_or(DEFAULT_RADIUS);
                if !(radius.is_finite() && radius > 0.0) {
                    return Err(
                        src.error(Some(at), format!("cell {}: radius must be a positive number (got {radius})", r.id))
                    );
                }
                if let Some(o) = r.offset.filter(|o| !o.is_finite()) {
                    return Err(src.error(Some(at), format!("cell {}: offset must be finite (got {o})", r.id)));
                }
                Some(WheelParams { radius, offset: r.offset, drive_node: r.drive_node, steer_node: r.steer_node })
            } else {
                None
            };
            cells.push(CellDef { id: r.id, kind: r.kind, master: r.master, cockpit: r.cockpit, contacts, wheel });
        }
        let drive = drive_constants(&src, raw.drive.as_ref())?;
        if matches!(drive.homing, crate::model::SteerHoming::DriveMethod(_))
            && drive.profile != crate::model::DriveProfile::Cia402Csp
        {
            return Err(src.error(None, "drive.homing_method needs drive.profile = \"cia402_csp\""));
        }
        let limits = motion_limits(&src, raw.limits.as_ref())?;
        let file = CellsFile { name: raw.name.unwrap_or_else(|| "robot".to_string()), cells, drive, limits };
        file.validate().map_err(|message| src.error(None, message))?;
        Ok(file)
    }

    /// The cell with id `id`.
    pub fn cell(&self, id: u32) -> Option<&CellDef> {
        self.cells.iter().find(|c| c.id == id)
    }

    /// Checks the tables against each other; the message names the cells involved.
    pub fn validate(&self) -> Result<(), String> {
        if self.cells.is_empty() {
            return Err("no [[cell]] tables".into());
        }
        let mut ids = BTreeSet::new();
        for c in &self.cells {
            if !ids.insert(c.id) {
                return Err(format!("cell id {} is used twice", c.id));
            }
        }
        for c in &self.cells {
            for (&s, &(n, t)) in &c.contacts {
                if n == c.id {
                    return Err(format!("cell {} lists itself as its neighbour on side {}", c.id, s.name()));
                }
                let Some(other) = self.cell(n) else {
                    return Err(format!("cell {} lists cell {n} on side {}, but there is no cell {n}", c.id, s.name()));
                };
                match other.contacts.get(&t) {
                    Some(&(back, back_side)) if back == c.id && back_side == s => {}
                    Some(&(back, back_side)) => {
                        return Err(format!(
                            "contact tables of cells {} and {n} disagree: cell {} has {n}:{} on side {}, but cell {n} has {back}:{} on side {}",
                            c.id,
                            c.id,
                            t.name(),
                            s.name(),
                            back_side.name(),
                            t.name()
                        ))
                    }
                    None => {
                        return Err(format!(
                            "contact tables of cells {} and {n} disagree: cell {} lists {n} on side {} (its side {}), cell {n} lists nothing on side {}",
                            c.id,
                            c.id,
                            s.name(),
                            t.name(),
                            t.name()
                        ))
                    }
                }
            }
        }
        let masters: Vec<u32> = self.cells.iter().filter(|c| c.master).map(|c| c.id).collect();
        if masters.len() != 1 {
            return Err(format!("exactly one cell must be master, found {} ({masters:?})", masters.len()));
        }
        let cockpits: Vec<u32> = self.cells.iter().filter(|c| c.cockpit).map(|c| c.id).collect();
        if cockpits.len() != 1 {
            return Err(format!("exactly one cell must be cockpit, found {} ({cockpits:?})", cockpits.len()));
        }
        // Connectivity from the master.
        let mut seen = BTreeSet::from([masters[0]]);
        let mut stack = vec![masters[0]];
        while let Some(id) = stack.pop() {
            if let Some(c) = self.cell(id) {
                for &(n, _) in c.contacts.values() {
                    if seen.insert(n) {
                        stack.push(n);
                    }
                }
            }
        }
        if seen.len() != self.cells.len() {
            let apart: Vec<u32> = self.cells.iter().map(|c| c.id).filter(|id| !seen.contains(id)).collect();
            return Err(format!(
                "the robot falls apart: cells {apart:?} are not connected to master cell {}",
                masters[0]
            ));
        }
        Ok(())
    }
}
