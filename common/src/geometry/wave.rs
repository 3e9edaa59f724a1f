//! The aggregating geometry protocol: an echo wave from the master cell, for robots too large
//! for SPEC §4's flooding, in which every cell learns every position (n² entries in all).
//!
//! Every cell needs only p0 and the cockpit's centre to place itself in Σ_R, and the master
//! needs every position for the footprint and its cross-checks. So:
//! 1. **Explore.** The master stands at the origin of its own frame, the *root frame*, and sends
//!    its pose there to every neighbour. A cell hearing it for the first time takes the sender as
//!    its parent, derives its own pose in the root frame with the Θ rule, and tells every other
//!    neighbour its pose. Every later explore (from a neighbour that is not its child) must imply
//!    the same pose: a difference is an inconsistent cycle, found on that link by the cell.
//! 2. **Echo.** A cell that has heard from every neighbour of its table sends its parent the
//!    entries of its subtree (id, parent, pose, kind, flags), already in the root frame. The
//!    master, once it has heard from all its neighbours, knows every cell: it checks that no two
//!    share a place or an id and that there is one cockpit, and computes p0.
//! 3. **Centre.** The master sends p0 (as exact lattice sums) and the cockpit down the tree; every
//!    cell turns both into its own frame with its own pose, and knows its place in Σ_R.
//! 4. **Reports.** Wheel reports travel up the tree, each cell sending once it has its children's.
//!
//! Every link carries two messages in the explore/echo phase and every tree link two more, so
//! messages grow with the links, not with cells × links. Termination is the echo algorithm's own:
//! the master knows it has heard every cell when every neighbour answered, with no counter.
//! **Recomputation:** a cell whose contacts change starts generation g + 1 and tells its
//! neighbours (`Restart`), which pass it on until it reaches the master, which explores again;
//! messages of older generations are ignored.
//!
//! Positions are exact lattice points in the root frame, so every decision is exact.

use super::agent::{assemble, report_of, view_from, CellMessage, CellView, GeometryError, WheelReport};
use super::protocol::{lockstep, CellProtocol, GeometryOutcome, RunError};
use super::table::{CellDef, CellKind, CellsFile};
use super::{lattice_xy, relative_rotation, Lattice, Side};
use crate::model::RobotModel;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet, HashMap};

/// One cell as the echo carries it towards the master.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct WaveEntry {
    /// Cell id.
    pub id: u32,
    /// The cell it joined the tree through (itself for the master).
    pub parent: u32,
    /// Position in the root (master's) frame.
    pub position: Lattice,
    /// Orientation of the cell's frame in the root frame (sixths of a turn).
    pub orientation: u8,
    /// Kind.
    pub kind: CellKind,
    /// Cockpit flag.
    pub cockpit: bool,
}

/// What a message of the wave carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum WavePayload {
    /// A cell's contacts changed: pass it on to the master, which explores again.
    Restart,
    /// The sender's pose in the root frame.
    Explore {
        /// Position of the sender's centre.
        position: Lattice,
        /// Orientation of the sender's frame (sixths of a turn).
        orientation: u8,
    },
    /// The sender's subtree, in the root frame; `faulty` if a cell in it found an inconsistency.
    Echo {
        /// Every cell of the subtree.
        entries: Vec<WaveEntry>,
        /// Whether a cell of the subtree found an inconsistency.
        faulty: bool,
    },
    /// The robot's centre and cockpit in the root frame.
    Centre(Centre),
    /// The wheel reports of the sender's subtree.
    Reports(Vec<WheelReport>),
}

/// A message of the wave from one cell to a docked neighbour.
pub type WaveMessage = CellMessage<WavePayload>;

/// p0 and the cockpit in the root (master's) frame, as the master finds them and the centre
/// message carries them down the tree.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Centre {
    /// Σ of every cell's lattice coordinates (a, b): p0 = sum / count.
    pub sum: (i64, i64),
    /// Number of cells n.
    pub count: u32,
    /// The cockpit cell.
    pub cockpit: u32,
    /// Its centre.
    pub cockpit_at: Lattice,
}

/// One cell's agent of the wave.
#[derive(Debug, Clone)]
pub struct WaveAgent {
    def: CellDef,
    robot_name: String,
    generation: u64,
    /// Pose in the root frame, once explored.
    pose: Option<(Lattice, u8)>,
    /// The neighbour it was explored from (`None` for the master and before).
    parent: Option<u32>,
    /// Links (bits by this cell's side index) heard from in this generation's explore/echo.
    heard: u8,
    /// Links whose neighbour is a child (it echoed here).
    children: u8,
    /// Links whose child's reports are in.
    reported_by: u8,
    echoed: bool,
    /// The subtree's entries until echoed; on the master, every cell once complete.
    gathered: Vec<WaveEntry>,
    faulty: bool,
    centre: Option<Centre>,
    /// The subtree's wheel reports (the master: every wheel's).
    reports: BTreeMap<u32, WheelReport>,
    reports_sent: bool,
    errors: Vec<GeometryError>,
    sent: u64,
    max_round: u32,
}

impl WaveAgent {
    /// The agent of cell `def` of robot `robot_name`.
    pub fn new(def: CellDef, robot_name: &str) -> Self {
        WaveAgent {
            def,
            robot_name: robot_name.to_string(),
            generation: 0,
            pose: None,
            parent: None,
            heard: 0,
            children: 0,
            reported_by: 0,
            echoed: false,
            gathered: Vec::new(),
            faulty: false,
            centre: None,
            reports: BTreeMap::new(),
            reports_sent: false,
            errors: Vec::new(),
            sent: 0,
            max_round: 0,
        }
    }

    /// Cell id.
    pub fn id(&self) -> u32 {
        self.def.id
    }

    /// Current generation.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Whether the cell knows its place in the robot (the centre reached it).
    pub fn is_complete(&self) -> bool {
        self.centre.is_some()
    }

    fn links(&self) -> u8 {
        self.def.contacts.keys().fold(0, |m, s| m | 1 << s.index())
    }

    fn side_of(&self, neighbour: u32) -> Option<Side> {
        self.def.contacts.iter().find(|(_, (n, _))| *n == neighbour).map(|(s, _)| *s)
    }

    fn entry(&self, (position, orientation): (Lattice, u8)) -> WaveEntry {
        WaveEntry {
            id: self.def.id,
            parent: self.parent.unwrap_or(self.def.id),
            position,
            orientation,
            kind: self.def.kind,
            cockpit: self.def.cockpit,
        }
    }

    fn send_on(&mut self, side: Side, round: u32, payload: WavePayload, out: &mut Vec<WaveMessage>) {
        let Some(&(to, to_side)) = self.def.contacts.get(&side) else { return };
        self.sent += 1;
        self.max_round = self.max_round.max(round);
        out.push(WaveMessage {
            generation: self.generation,
            from: self.def.id,
            to,
            from_side: side,
            to_side,
            round,
            payload,
        });
    }

    /// Sends `payload` on every link in `mask`.
    fn send_to(&mut self, mask: u8, round: u32, payload: &WavePayload, out: &mut Vec<WaveMessage>) {
        let sides: Vec<Side> = self.def.contacts.keys().copied().filter(|s| mask & 1 << s.index() != 0).collect();
        for s in sides {
            self.send_on(s, round, payload.clone(), out);
        }
    }

    fn note(&mut self, e: GeometryError) {
        if !self.errors.contains(&e) {
            self.errors.push(e);
        }
        self.faulty = true;
    }

    /// Starts (or restarts) the current generation: the master explores, every other cell
    /// waits to be explored.
    pub fn start(&mut self, out: &mut Vec<WaveMessage>) {
        self.pose = None;
        self.parent = None;
        self.heard = 0;
        self.children = 0;
        self.reported_by = 0;
        self.echoed = false;
        self.gathered.clear();
        self.faulty = false;
        self.centre = None;
        self.reports.clear();
        self.reports_sent = false;
        self.errors.clear();
        if self.def.master {
            let pose = (Lattice::ORIGIN, 0);
            self.pose = Some(pose);
            self.gathered.push(self.entry(pose));
            let explore = WavePayload::Explore { position: pose.0, orientation: pose.1 };
            self.send_to(self.links(), 1, &explore, out);
            self.after_heard(1, out);
        }
    }

    /// The contacts changed (a neighbour docked or left): start a new generation and tell the
    /// neighbours, so that it reaches the master.
    pub fn set_contacts(&mut self, contacts: BTreeMap<Side, (u32, Side)>, out: &mut Vec<WaveMessage>) {
        self.def.contacts = contacts;
        self.generation += 1;
        self.start(out);
        if !self.def.master {
            self.send_to(self.links(), 1, &WavePayload::Restart, out);
        }
    }

    /// Handles one message from a neighbour, appending the messages to send to `out`.
    pub fn receive(&mut self, msg: &WaveMessage, out: &mut Vec<WaveMessage>) {
        if msg.generation < self.generation || msg.to != self.def.id {
            return;
        }
        let side = msg.to_side;
        let bit = 1u8 << side.index();
        let link = self.def.contacts.get(&side).copied();
        if link != Some((msg.from, msg.from_side)) {
            self.note(GeometryError::Asymmetric {
                a: self.def.id,
                b: msg.from,
                a_side: msg.to_side.name(),
                b_side: msg.from_side.name(),
            });
            return;
        }
        if msg.generation > self.generation {
            self.generation = msg.generation;
            self.start(out);
            if matches!(msg.payload, WavePayload::Restart) && !self.def.master {
                self.send_to(self.links() & !bit, msg.round + 1, &WavePayload::Restart, out);
            }
        }
        let round = msg.round + 1;
        match &msg.payload {
            WavePayload::Restart => {}
            &WavePayload::Explore { position, orientation } => {
                // In the sender's frame this cell sits at d_t, turned by Θ(t, s).
                let implied = (
                    msg.from_side.offset().rotated(orientation).plus(position),
                    (orientation + relative_rotation(msg.from_side, side)) % 6,
                );
                match self.pose {
                    None => {
                        self.pose = Some(implied);
                        self.parent = Some(msg.from);
                        self.gathered.push(self.entry(implied));
                        let explore = WavePayload::Explore { position: implied.0, orientation: implied.1 };
                        self.send_to(self.links() & !bit, round, &explore, out);
                    }
                    Some(pose) if pose != implied => {
                        let first = self.parent.unwrap_or(self.def.id);
                        self.note(GeometryError::Inconsistent {
                            id: self.def.id,
                            via_a: first.min(msg.from),
                            via_b: first.max(msg.from),
                            seen_by: self.def.id,
                        });
                    }
                    Some(_) => {}
                }
                self.heard |= bit;
                self.after_heard(round, out);
            }
            WavePayload::Echo { entries, faulty } => {
                self.heard |= bit;
                self.children |= bit;
                self.faulty |= *faulty;
                self.gathered.extend_from_slice(entries);
                self.after_heard(round, out);
            }
            &WavePayload::Centre(centre) => {
                if self.parent == Some(msg.from) && self.centre.is_none() {
                    self.centred(centre, round, out);
                }
            }
            WavePayload::Reports(reports) => {
                if self.children & bit != 0 {
                    self.reported_by |= bit;
                    self.reports.extend(reports.iter().map(|r| (r.id, r.clone())));
                    self.after_reports(round, out);
                }
            }
        }
    }

    /// Echoes once every neighbour was heard; the master then knows every cell.
    fn after_heard(&mut self, round: u32, out: &mut Vec<WaveMessage>) {
        if self.echoed || self.pose.is_none() || self.heard != self.links() {
            return;
        }
        self.echoed = true;
        if !self.def.master {
            let Some(side) = self.parent.and_then(|p| self.side_of(p)) else { return };
            let echo = WavePayload::Echo { entries: std::mem::take(&mut self.gathered), faulty: self.faulty };
            self.send_on(side, round, echo, out);
            return;
        }
        if self.faulty {
            return; // the cell that found it holds the error
        }
        let Some(centre) = self.robot_centre() else { return };
        self.centred(centre, round, out);
    }

    /// The master's checks of every cell it heard of, and the robot's centre.
    fn robot_centre(&mut self) -> Option<Centre> {
        let me = self.def.id;
        let mut places: HashMap<Lattice, u32> = HashMap::with_capacity(self.gathered.len());
        let mut ids: HashMap<u32, u32> = HashMap::with_capacity(self.gathered.len());
        let mut found = Vec::new();
        for e in &self.gathered {
            if let Some(other_parent) = ids.insert(e.id, e.parent) {
                found.push(GeometryError::Inconsistent {
                    id: e.id,
                    via_a: other_parent.min(e.parent),
                    via_b: other_parent.max(e.parent),
                    seen_by: me,
                });
            } else if let Some(other) = places.insert(e.position, e.id) {
                found.push(GeometryError::Collision { a: other.min(e.id), b: other.max(e.id), seen_by: me });
            }
        }
        let cockpits: Vec<&WaveEntry> = self.gathered.iter().filter(|e| e.cockpit).collect();
        if found.is_empty() && cockpits.len() != 1 {
            found.push(GeometryError::Cockpit { count: cockpits.len(), seen_by: me });
        }
        let cockpit = cockpits.first().map(|e| (e.id, e.position));
        for e in found {
            self.note(e);
        }
        if !self.errors.is_empty() {
            return None;
        }
        let (cockpit, cockpit_at) = cockpit?;
        let sum =
            self.gathered.iter().fold((0i64, 0i64), |(a, b), e| (a + e.position.a as i64, b + e.position.b as i64));
        Some(Centre { sum, count: self.gathered.len() as u32, cockpit, cockpit_at })
    }

    /// The centre reached this cell: pass it on to the children, report once they have.
    fn centred(&mut self, centre: Centre, round: u32, out: &mut Vec<WaveMessage>) {
        self.centre = Some(centre);
        let msg = WavePayload::Centre(centre);
        self.send_to(self.children, round, &msg, out);
        if let Some(report) = self.own_report() {
            self.reports.insert(report.id, report);
        }
        self.after_reports(round, out);
    }

    fn after_reports(&mut self, round: u32, out: &mut Vec<WaveMessage>) {
        if self.reports_sent || self.centre.is_none() || self.reported_by != self.children {
            return;
        }
        self.reports_sent = true;
        if self.def.master {
            return;
        }
        let Some(side) = self.parent.and_then(|p| self.side_of(p)) else { return };
        let reports = std::mem::take(&mut self.reports).into_values().collect();
        self.send_on(side, round, WavePayload::Reports(reports), out);
    }

    /// Root-frame point (lattice sums over `count`) in this cell's frame (m).
    fn local(&self, (a, b): (f64, f64)) -> (f64, f64) {
        let (p, o) = self.pose.unwrap_or((Lattice::ORIGIN, 0));
        let (x, y) = lattice_xy(a - p.a as f64, b - p.b as f64);
        let (s, c) = (-(o as f64) * std::f64::consts::FRAC_PI_3).sin_cos();
        (c * x - s * y, s * x + c * y)
    }

    /// What this cell knows, once complete: p0 and its place in Σ_R; the master also every
    /// position (every other cell only its own).
    pub fn view(&self) -> Option<Result<CellView, GeometryError>> {
        let centre = self.centre?;
        if let Some(e) = self.errors.first() {
            return Some(Err(e.clone()));
        }
        let n = centre.count.max(1) as f64;
        let p0 = self.local((centre.sum.0 as f64 / n, centre.sum.1 as f64 / n));
        let pc = self.local((centre.cockpit_at.a as f64, centre.cockpit_at.b as f64));
        let positions: BTreeMap<u32, (f64, f64)> = if self.def.master {
            self.gathered.iter().map(|e| (e.id, e.position.to_xy())).collect()
        } else {
            BTreeMap::from([(self.def.id, (0.0, 0.0))])
        };
        Some(view_from(self.def.id, self.def.kind, p0, (centre.cockpit, pc), positions))
    }

    /// The master's assembled robot model: `None` until every wheel cell has reported.
    pub fn model(&self) -> Option<Result<RobotModel, GeometryError>> {
        if !self.def.master || !self.reports_sent {
            return None;
        }
        let view = match self.view()? {
            Ok(v) => v,
            Err(e) => return Some(Err(e)),
        };
        let wheel_ids: BTreeSet<u32> =
            self.gathered.iter().filter(|e| e.kind == CellKind::Wheel).map(|e| e.id).collect();
        Some(assemble(&self.robot_name, self.def.id, &view, &wheel_ids, &self.reports))
    }

    /// The wheel report this cell makes (wheel cells, once complete).
    pub fn own_report(&self) -> Option<WheelReport> {
        if self.def.kind != CellKind::Wheel {
            return None;
        }
        self.view()?.ok().map(|v| report_of(&self.def, &v))
    }
}

/// Every cell's place and the master's model, as this process computes them for a robot given
/// by its contact tables (fleet files, joins, URDF): the wave in lock-step, delivery in order.
pub fn solve(file: &CellsFile) -> Result<GeometryOutcome, RunError> {
    lockstep::<WaveAgent>(file, 0)
}

impl CellProtocol for WaveAgent {
    type Message = WaveMessage;

    fn create(def: CellDef, robot_name: &str) -> Self {
        WaveAgent::new(def, robot_name)
    }
    fn def(&self) -> &CellDef {
        &self.def
    }
    fn start(&mut self, out: &mut Vec<WaveMessage>) {
        WaveAgent::start(self, out)
    }
    fn receive(&mut self, msg: &WaveMessage, out: &mut Vec<WaveMessage>) {
        WaveAgent::receive(self, msg, out)
    }
    fn flush(&mut self, _out: &mut Vec<WaveMessage>) {
        // Every message of the wave is sent as it arises: nothing to batch.
    }
    fn set_contacts(&mut self, contacts: BTreeMap<Side, (u32, Side)>, out: &mut Vec<WaveMessage>) {
        WaveAgent::set_contacts(self, contacts, out)
    }
    fn recipient(msg: &WaveMessage) -> u32 {
        msg.to
    }
    fn errors(&self) -> &[GeometryError] {
        &self.errors
    }
    fn view(&self) -> Option<Result<CellView, GeometryError>> {
        WaveAgent::view(self)
    }
    fn model(&self) -> Option<Result<RobotModel, GeometryError>> {
        WaveAgent::model(self)
    }
    fn own_report(&self) -> Option<WheelReport> {
        WaveAgent::own_report(self)
    }
    fn messages_sent(&self) -> u64 {
        self.sent
    }
    fn max_round(&self) -> u32 {
        self.max_round
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::agent::simulate;
    use crate::geometry::shapes::random_shape;

    const SPEC4: &str = include_str!("../../../deploy/cells/spec4.toml");

    #[test]
    fn the_worked_example_gives_the_floods_model_and_centres() {
        let file = CellsFile::from_toml_str(SPEC4, "spec4.toml").expect("valid");
        let flood = simulate(&file, 0).expect("flood");
        let wave = lockstep::<WaveAgent>(&file, 0).expect("wave");
        assert_eq!(wave.model, flood.model);
        for v in &wave.cells {
            let f = flood.cells.iter().find(|c| c.id == v.id).expect("cell");
            assert!((v.p0_local.0 - f.p0_local.0).abs() < 1e-12 && (v.p0_local.1 - f.p0_local.1).abs() < 1e-12);
            assert!((v.robot_xy.0 - f.robot_xy.0).abs() < 1e-12 && (v.robot_xy.1 - f.robot_xy.1).abs() < 1e-12);
        }
        // Two messages per link (3 links) to explore and echo, two per tree link for the centre
        // and the reports.
        assert_eq!(wave.messages, 2 * 3 + 2 * 3);
    }

    #[test]
    fn a_robot_of_thousands_of_cells_gets_its_model() {
        let (file, _) = (1..20u64).map(|s| random_shape(3000, s)).find(|(f, _)| solve(f).is_ok()).expect("a shape");
        let model = crate::geometry::agent::model_of(&file).expect("model");
        let wheels = file.cells.iter().filter(|c| c.kind == CellKind::Wheel).count();
        assert_eq!(model.wheels.len(), wheels);
        assert!(model.footprint.is_some_and(|f| f.len() >= 6));
    }

    #[test]
    fn messages_grow_with_the_links() {
        for (n, seed) in [(50, 3u64), (400, 5)] {
            let (file, _) = random_shape(n, seed);
            let links: u64 = file.cells.iter().map(|c| c.contacts.len() as u64).sum::<u64>() / 2;
            let Ok(out) = lockstep::<WaveAgent>(&file, 9) else { continue };
            assert_eq!(out.messages, 2 * links + 2 * (n as u64 - 1), "{n} cells");
        }
    }
}
