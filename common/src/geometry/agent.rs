//! The per-cell algorithm of SPEC §4 as a transport-agnostic state machine.
//!
//! Every cell starts with itself and its direct neighbours (from its contact table) and sends
//! that list to each neighbour. A cell that receives entries converts them into its own frame
//! with the Θ rule; every entry that is new to it — or that brings the description (kind, flags,
//! neighbour ids) of a cell it only knew the position of — is stored and forwarded to all
//! neighbours except the sender. Positions are exact lattice points, so a disagreement is exact:
//! two ids at one place, or one id reached at two places (an inconsistent cycle), is an error
//! naming the cells.
//!
//! **Termination without a counter:** every cell describes itself with the ids of its
//! neighbours. A cell is *complete* when it knows the description of every cell it knows and
//! every neighbour those descriptions name: its knowledge is closed under adjacency, so it knows
//! its whole connected robot. This needs no guess of the robot's size and no global detector;
//! each cell decides for itself after (its eccentricity + 1) hops, and the flood stops by itself
//! because an entry is forwarded at most once per link and direction.
//!
//! **Batching:** what a cell learns is not forwarded message by message. [`CellAgent::receive`]
//! only notes, per link, which entries the neighbour there has not been sent; the transport calls
//! [`CellAgent::flush`] once it has handed over every message waiting for the cell, and each
//! link gets one message with all of them. Messages then grow with links × rounds, not with
//! cells × links: in a lock-step run a link carries at most one message per round and direction.
//!
//! **Recomputation:** every message carries a generation. A cell whose contacts change starts
//! generation g + 1 from scratch; a cell that hears of a newer generation drops what it knew and
//! starts again in it; messages of older generations are ignored.
//!
//! When complete, a cell knows p0 in its own frame and the robot frame (x_R from p0 through the
//! cockpit). A wheel cell then computes its (x, y, l, α) in Σ_R and its qualitative rows and
//! sends them towards the master, hop by hop along the neighbour through which it learned of the
//! master; the master assembles the [`RobotModel`] once it has the report of every wheel cell.

pub use super::protocol::{collect, GeometryOutcome, RunError};
use super::protocol::{lockstep, CellProtocol};
use super::table::{CellDef, CellKind, CellsFile, WheelParams};
use super::{relative_rotation, Lattice, Side};
use crate::constraints::WheelRows;
use crate::coordination::footprint::CELL_CIRCUMRADIUS;
use crate::model::{DriveConstants, MotionLimits, RobotModel, Wheel, WheelKind, WheelMode};
use crate::twist::wrap_angle;
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::f64::consts::FRAC_PI_2;
use std::sync::Arc;

/// What a cell says about itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct CellInfo {
    /// Kind.
    pub kind: CellKind,
    /// Master flag.
    pub master: bool,
    /// Cockpit flag.
    pub cockpit: bool,
    /// Ids of its neighbours, ascending.
    pub neighbours: Vec<u32>,
}

/// One cell as known by the sender, in the sender's frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Entry {
    /// Cell id.
    pub id: u32,
    /// Position in the sender's frame.
    pub position: Lattice,
    /// Orientation of the cell's frame in the sender's frame (sixths of a turn).
    pub orientation: u8,
    /// The cell's description, once the sender has it (shared: the same description goes to
    /// every neighbour, unchanged).
    pub info: Option<Arc<CellInfo>>,
}

/// A wheel cell's model, sent towards the master.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct WheelReport {
    /// Cell id.
    pub id: u32,
    /// Position in Σ_R (m).
    pub x: f64,
    /// Position in Σ_R (m).
    pub y: f64,
    /// Distance from p0 (m).
    pub l: f64,
    /// Polar angle in Σ_R (rad).
    pub alpha: f64,
    /// Orientation ψ of the cell's own frame in Σ_R (rad).
    pub orientation: f64,
    /// Wheel parameters (radius, β_os, nodes).
    pub params: WheelParams,
    /// Steering offset β_os used (rad).
    pub offset: f64,
    /// Rows of J_q.
    pub j_q: Vec<[f64; 3]>,
    /// Rows of C_q.
    pub c_q: Vec<[f64; 3]>,
}

/// What a message carries.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum Payload {
    /// Position entries.
    Positions(Vec<Entry>),
    /// A wheel cell's model on its way to the master.
    Wheel(WheelReport),
}

/// A message from one cell to a docked neighbour, carrying `P` (the flood's [`Payload`] unless
/// named; the wave's is `wave::WavePayload`). On the network it travels in the node's wire
/// format, whose one schema version covers every mprd payload.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct CellMessage<P = Payload> {
    /// Generation of the computation.
    pub generation: u64,
    /// Sender.
    pub from: u32,
    /// Receiver.
    pub to: u32,
    /// The sender's side that touches the receiver.
    pub from_side: Side,
    /// The receiver's side, as the sender's table has it.
    pub to_side: Side,
    /// Hop count: 1 for a cell's first messages, one more than the message that caused it.
    pub round: u32,
    /// Contents.
    pub payload: P,
}

/// An inconsistency found by a cell.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GeometryError {
    /// Two cells at one position.
    #[error("cells {a} and {b} are at the same position (seen by cell {seen_by})")]
    Collision {
        /// One cell.
        a: u32,
        /// The other.
        b: u32,
        /// Who noticed.
        seen_by: u32,
    },
    /// One cell reached at two positions through different paths.
    #[error("cell {id} is at two different positions when reached via cell {via_a} and via cell {via_b} (seen by cell {seen_by}): the contact tables form an inconsistent cycle")]
    Inconsistent {
        /// The cell.
        id: u32,
        /// First path.
        via_a: u32,
        /// Second path.
        via_b: u32,
        /// Who noticed.
        seen_by: u32,
    },
    /// A neighbour's message does not match this cell's contact table.
    #[error("contact tables of cells {a} and {b} disagree (cell {b} sent from its side {b_side} to side {a_side} of cell {a})")]
    Asymmetric {
        /// Receiver.
        a: u32,
        /// Sender.
        b: u32,
        /// Receiver's side as the sender claims.
        a_side: &'static str,
        /// Sender's side.
        b_side: &'static str,
    },
    /// Not exactly one cockpit.
    #[error("cell {seen_by} sees {count} cockpit cells; exactly one is needed")]
    Cockpit {
        /// Number of cockpit cells.
        count: usize,
        /// Who noticed.
        seen_by: u32,
    },
    /// The cockpit lies at p0, so x_R has no direction.
    #[error("cockpit cell {cockpit} lies at the robot centre p0: x_R has no direction; choose another cockpit")]
    CockpitAtCentre {
        /// The cockpit.
        cockpit: u32,
    },
    /// A wheel cell's report disagrees with the master's own view.
    #[error("master cell {master}: the report of wheel cell {wheel} disagrees with its own view")]
    ReportMismatch {
        /// Master.
        master: u32,
        /// Wheel cell.
        wheel: u32,
    },
}

#[derive(Debug, Clone, PartialEq)]
struct Known {
    position: Lattice,
    orientation: u8,
    info: Option<Arc<CellInfo>>,
    via: u32,
    /// The links (bits by this cell's side index) whose neighbour has its description: it sent
    /// it here, or was sent it. Nothing is forwarded to them again.
    shared: u8,
}

/// What a complete cell knows.
#[derive(Debug, Clone, PartialEq)]
pub struct CellView {
    /// Cell id.
    pub id: u32,
    /// Kind.
    pub kind: CellKind,
    /// p0 in this cell's frame (m).
    pub p0_local: (f64, f64),
    /// Every cell's position in this cell's frame (m), by id.
    pub positions: BTreeMap<u32, (f64, f64)>,
    /// This cell's position in Σ_R (m).
    pub robot_xy: (f64, f64),
    /// Orientation ψ of this cell's frame in Σ_R (rad).
    pub robot_orientation: f64,
}

/// One cell's agent.
#[derive(Debug, Clone)]
pub struct CellAgent {
    def: CellDef,
    robot_name: String,
    generation: u64,
    known: HashMap<u32, Known>,
    occupied: HashMap<Lattice, u32>,
    errors: Vec<GeometryError>,
    reported: bool,
    pending_reports: Vec<(WheelReport, u32)>,
    reports: BTreeMap<u32, WheelReport>,
    sent: u64,
    max_round: u32,
    /// Known ids whose description has arrived.
    described: HashSet<u32>,
    /// Ids named as neighbours by some description but not described yet.
    awaited: HashSet<u32>,
    /// Entries to forward at the next [`CellAgent::flush`], per neighbour (ids, in any order and
    /// perhaps twice), and the round.
    pending: BTreeMap<u32, (Vec<u32>, u32)>,
}

/// Distance at which two floating-point coordinates count as equal (m).
const SAME: f64 = 1e-9;

impl CellAgent {
    /// The agent of cell `def` of robot `robot_name`.
    pub fn new(def: CellDef, robot_name: &str) -> Self {
        CellAgent {
            def,
            robot_name: robot_name.to_string(),
            generation: 0,
            known: HashMap::new(),
            occupied: HashMap::new(),
            errors: Vec::new(),
            reported: false,
            pending_reports: Vec::new(),
            reports: BTreeMap::new(),
            sent: 0,
            max_round: 0,
            described: HashSet::new(),
            awaited: HashSet::new(),
            pending: BTreeMap::new(),
        }
    }

    /// Bookkeeping for completeness when cell `id` gets its description.
    fn described_now(&mut self, id: u32, info: &CellInfo) {
        self.described.insert(id);
        self.awaited.remove(&id);
        for n in &info.neighbours {
            if !self.described.contains(n) {
                self.awaited.insert(*n);
            }
        }
    }

    /// Cell id.
    pub fn id(&self) -> u32 {
        self.def.id
    }

    /// The cell's definition.
    pub fn def(&self) -> &CellDef {
        &self.def
    }

    /// Current generation.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Errors found so far (in this generation).
    pub fn errors(&self) -> &[GeometryError] {
        &self.errors
    }

    /// Messages this agent has sent.
    pub fn messages_sent(&self) -> u64 {
        self.sent
    }

    /// The largest hop count of any position message this agent sent.
    pub fn max_round(&self) -> u32 {
        self.max_round
    }

    fn info(&self) -> CellInfo {
        let mut neighbours: Vec<u32> = self.def.contacts.values().map(|(n, _)| *n).collect();
        neighbours.sort_unstable();
        CellInfo { kind: self.def.kind, master: self.def.master, cockpit: self.def.cockpit, neighbours }
    }

    fn entries(&self, ids: &[u32]) -> Vec<Entry> {
        ids.iter()
            .filter_map(|id| {
                self.known.get(id).map(|k| Entry {
                    id: *id,
                    position: k.position,
                    orientation: k.orientation,
                    info: k.info.clone(),
                })
            })
            .collect()
    }

    fn send(&mut self, to: u32, round: u32, payload: Payload, out: &mut Vec<CellMessage>) {
        let Some((&from_side, &(_, to_side))) = self.def.contacts.iter().find(|(_, (n, _))| *n == to) else {
            return;
        };
        if matches!(payload, Payload::Positions(_)) {
            self.max_round = self.max_round.max(round);
        }
        self.sent += 1;
        out.push(CellMessage {
            generation: self.generation,
            from: self.def.id,
            to,
            from_side,
            to_side,
            round,
            payload,
        });
    }

    /// Starts (or restarts) the computation of the current generation: the cell knows itself
    /// and its direct neighbours and tells every neighbour.
    pub fn start(&mut self, out: &mut Vec<CellMessage>) {
        self.known.clear();
        self.occupied.clear();
        self.errors.clear();
        self.reports.clear();
        self.pending_reports.clear();
        self.reported = false;
        self.described.clear();
        self.awaited.clear();
        self.pending.clear();
        let me = self.def.id;
        let info = self.info();
        self.described_now(me, &info);
        self.known.insert(
            me,
            Known { position: Lattice::ORIGIN, orientation: 0, info: Some(Arc::new(info)), via: me, shared: 0 },
        );
        self.occupied.insert(Lattice::ORIGIN, me);
        for (&s, &(n, t)) in &self.def.contacts {
            let position = s.offset();
            self.known
                .insert(n, Known { position, orientation: relative_rotation(s, t), info: None, via: n, shared: 0 });
            self.occupied.insert(position, n);
        }
        let ids: Vec<u32> = self.known.keys().copied().collect();
        let neighbours: Vec<u32> = self.def.contacts.values().map(|(n, _)| *n).collect();
        for n in neighbours {
            let entries = self.entries(&ids);
            self.send(n, 1, Payload::Positions(entries), out);
        }
        self.after_change(1, out);
    }

    /// Sends what [`CellAgent::receive`] noted: one message per link with every entry the
    /// neighbour there has not been sent yet (as this cell knows it now). The transport calls it
    /// after handing over every message waiting for this cell.
    pub fn flush(&mut self, out: &mut Vec<CellMessage>) {
        for (n, (mut ids, round)) in std::mem::take(&mut self.pending) {
            let Some(side) = self.def.contacts.iter().find(|(_, (m, _))| *m == n).map(|(s, _)| *s) else { continue };
            let link = 1u8 << side.index();
            ids.sort_unstable();
            ids.dedup();
            // Not what the neighbour there already has; from now on it has the rest.
            ids.retain(|id| match self.known.get_mut(id) {
                Some(k) if k.shared & link == 0 => {
                    k.shared |= link;
                    true
                }
                _ => false,
            });
            if ids.is_empty() {
                continue;
            }
            let entries = self.entries(&ids);
            self.send(n, round, Payload::Positions(entries), out);
        }
    }

    /// Whether [`CellAgent::flush`] has something to send.
    pub fn has_pending(&self) -> bool {
        !self.pending.is_empty()
    }

    /// The contacts changed (a neighbour docked or left): start a new generation.
    pub fn set_contacts(&mut self, contacts: BTreeMap<Side, (u32, Side)>, out: &mut Vec<CellMessage>) {
        self.def.contacts = contacts;
        self.generation += 1;
        self.start(out);
    }

    /// Handles one message from a neighbour, appending the messages to send to `out`.
    pub fn receive(&mut self, msg: &CellMessage, out: &mut Vec<CellMessage>) {
        if msg.generation < self.generation || msg.to != self.def.id {
            return;
        }
        if msg.generation > self.generation {
            self.generation = msg.generation;
            self.start(out);
        }
        let link = self.def.contacts.get(&msg.to_side).copied();
        let Some((neighbour, neighbour_side)) = link.filter(|&(n, t)| n == msg.from && t == msg.from_side) else {
            let e = GeometryError::Asymmetric {
                a: self.def.id,
                b: msg.from,
                a_side: msg.to_side.name(),
                b_side: msg.from_side.name(),
            };
            if !self.errors.contains(&e) {
                self.errors.push(e);
            }
            return;
        };
        match &msg.payload {
            Payload::Positions(entries) => {
                let (s, t) = (msg.to_side, neighbour_side);
                let theta = relative_rotation(s, t);
                let mut changed = Vec::new();
                let link = 1u8 << s.index();
                for e in entries {
                    let position = e.position.from_neighbour(s, t);
                    let orientation = (theta + e.orientation) % 6;
                    self.merge(e.id, position, orientation, e.info.as_ref(), neighbour, &mut changed);
                    if e.info.is_some() {
                        if let Some(k) = self.known.get_mut(&e.id) {
                            k.shared |= link;
                        }
                    }
                }
                if !changed.is_empty() {
                    // Noted per link; sent by the next flush, all at once.
                    for n in self.def.contacts.values().map(|(n, _)| *n).filter(|&n| n != neighbour) {
                        let (ids, round) = self.pending.entry(n).or_insert_with(|| (Vec::new(), 0));
                        ids.extend_from_slice(&changed);
                        *round = (*round).max(msg.round + 1);
                    }
                }
                self.after_change(msg.round + 1, out);
            }
            Payload::Wheel(report) => {
                if self.def.master {
                    self.reports.insert(report.id, report.clone());
                } else {
                    self.pending_reports.push((report.clone(), msg.round + 1));
                    self.flush_reports(out);
                }
            }
        }
    }

    fn merge(
        &mut self,
        id: u32,
        position: Lattice,
        orientation: u8,
        info: Option<&Arc<CellInfo>>,
        via: u32,
        changed: &mut Vec<u32>,
    ) {
        let me = self.def.id;
        match self.known.get_mut(&id) {
            Some(k) => {
                if k.position != position || k.orientation != orientation {
                    let e =
                        GeometryError::Inconsistent { id, via_a: k.via.min(via), via_b: k.via.max(via), seen_by: me };
                    if !self.errors.contains(&e) {
                        self.errors.push(e);
                    }
                } else if let (None, Some(i)) = (&k.info, info) {
                    k.info = Some(i.clone());
                    self.described_now(id, i);
                    changed.push(id);
                }
            }
            None => {
                if let Some(&other) = self.occupied.get(&position) {
                    let e = GeometryError::Collision { a: other.min(id), b: other.max(id), seen_by: me };
                    if !self.errors.contains(&e) {
                        self.errors.push(e);
                    }
                    return;
                }
                self.known.insert(id, Known { position, orientation, info: info.cloned(), via, shared: 0 });
                self.occupied.insert(position, id);
                // Only described entries travel on: a cell's description floods out from the
                // cell itself (its neighbours hear it first hand), so a bare position would only
                // be followed by the same entry again.
                if let Some(i) = info {
                    self.described_now(id, i);
                    changed.push(id);
                }
            }
        }
    }

    /// Whether this cell knows its whole robot (knowledge closed under adjacency).
    pub fn is_complete(&self) -> bool {
        self.awaited.is_empty() && self.described.len() == self.known.len()
    }

    fn route_to_master(&self) -> Option<u32> {
        self.known.iter().find(|(_, k)| k.info.as_ref().is_some_and(|i| i.master)).map(|(_, k)| k.via)
    }

    fn flush_reports(&mut self, out: &mut Vec<CellMessage>) {
        if self.pending_reports.is_empty() {
            return; // (finding the route looks at every known cell)
        }
        let Some(next) = self.route_to_master() else { return };
        for (report, round) in std::mem::take(&mut self.pending_reports) {
            self.send(next, round, Payload::Wheel(report), out);
        }
    }

    fn after_change(&mut self, round: u32, out: &mut Vec<CellMessage>) {
        if self.reported || !self.errors.is_empty() || self.def.kind != CellKind::Wheel || !self.is_complete() {
            self.flush_reports(out);
            return;
        }
        let Ok(report) = self.wheel_report() else {
            return;
        };
        self.reported = true;
        if self.def.master {
            self.reports.insert(report.id, report);
        } else {
            self.pending_reports.push((report, round));
            self.flush_reports(out);
        }
    }

    /// What this cell knows, once complete: p0, every position, its place in Σ_R.
    pub fn view(&self) -> Option<Result<CellView, GeometryError>> {
        if !self.is_complete() {
            return None;
        }
        if let Some(e) = self.errors.first() {
            return Some(Err(e.clone()));
        }
        let positions: BTreeMap<u32, (f64, f64)> = self.known.iter().map(|(id, k)| (*id, k.position.to_xy())).collect();
        let n = positions.len() as f64;
        let (sx, sy) = positions.values().fold((0.0, 0.0), |(a, b), (x, y)| (a + x, b + y));
        let p0 = (sx / n, sy / n);
        let cockpits: Vec<u32> =
            self.known.iter().filter(|(_, k)| k.info.as_ref().is_some_and(|i| i.cockpit)).map(|(id, _)| *id).collect();
        if cockpits.len() != 1 {
            return Some(Err(GeometryError::Cockpit { count: cockpits.len(), seen_by: self.def.id }));
        }
        let cockpit = (cockpits[0], positions[&cockpits[0]]);
        Some(view_from(self.def.id, self.def.kind, p0, cockpit, positions))
    }

    fn wheel_report(&self) -> Result<WheelReport, GeometryError> {
        match self.view() {
            Some(v) => Ok(report_of(&self.def, &v?)),
            None => Err(GeometryError::Cockpit { count: 0, seen_by: self.def.id }),
        }
    }

    /// The master's assembled robot model: `None` until it knows its robot and has the report
    /// of every wheel cell; an error if a report disagrees with its own view.
    pub fn model(&self) -> Option<Result<RobotModel, GeometryError>> {
        if !self.def.master {
            return None;
        }
        let view = match self.view()? {
            Ok(v) => v,
            Err(e) => return Some(Err(e)),
        };
        let wheel_ids: BTreeSet<u32> = self
            .known
            .iter()
            .filter(|(_, k)| k.info.as_ref().is_some_and(|i| i.kind == CellKind::Wheel))
            .map(|(id, _)| *id)
            .collect();
        if wheel_ids.iter().any(|id| !self.reports.contains_key(id)) {
            return None;
        }
        Some(assemble(&self.robot_name, self.def.id, &view, &wheel_ids, &self.reports))
    }

    /// The wheel report this cell made (wheel cells, once complete).
    pub fn own_report(&self) -> Option<WheelReport> {
        if self.def.kind == CellKind::Wheel && self.is_complete() {
            self.wheel_report().ok()
        } else {
            None
        }
    }
}

/// The view of cell `id` from p0 and the cockpit's centre in its own frame (m): x_R runs from p0
/// through the cockpit; an error if the cockpit lies at p0.
pub(super) fn view_from(
    id: u32,
    kind: CellKind,
    p0: (f64, f64),
    (cockpit, pc): (u32, (f64, f64)),
    positions: BTreeMap<u32, (f64, f64)>,
) -> Result<CellView, GeometryError> {
    let (dx, dy) = (pc.0 - p0.0, pc.1 - p0.1);
    if dx.hypot(dy) < SAME {
        return Err(GeometryError::CockpitAtCentre { cockpit });
    }
    let eta = dy.atan2(dx);
    // This cell's centre (the origin) in Σ_R: R(−η)·(0 − p0).
    let (s, c) = (-eta).sin_cos();
    let robot_xy = (c * -p0.0 - s * -p0.1, s * -p0.0 + c * -p0.1);
    Ok(CellView { id, kind, p0_local: p0, positions, robot_xy, robot_orientation: wrap_angle(-eta) })
}

/// The model that wheel cell `def` reports, from its view.
pub(super) fn report_of(def: &CellDef, view: &CellView) -> WheelReport {
    let params = def.wheel.unwrap_or(WheelParams { radius: super::table::DEFAULT_RADIUS, ..WheelParams::default() });
    // Rounding noise (1e-17 m) must not decide the sign of a coordinate: a wheel on the −x_R
    // axis has α = +π whichever way p0 was summed.
    let snap = |v: f64| if v.abs() < SAME { 0.0 } else { v };
    let (x, y) = (snap(view.robot_xy.0), snap(view.robot_xy.1));
    let (l, alpha) = (x.hypot(y), if x.hypot(y) < SAME { 0.0 } else { y.atan2(x) });
    // The light barrier marks the cell's local x axis as rolling direction: the drive angle
    // is the axle angle less ψ + π/2, so β_os = α − ψ − π/2.
    let offset = params.offset.unwrap_or_else(|| wrap_angle(alpha - view.robot_orientation - FRAC_PI_2));
    let wheel = wheel_of(def.id, x, y, offset, &params);
    let rows = WheelRows::of(&wheel);
    WheelReport {
        id: def.id,
        x,
        y,
        l,
        alpha,
        orientation: view.robot_orientation,
        params,
        offset,
        j_q: rows.rolling().iter().map(|r| [r[0], r[1], r[2]]).collect(),
        c_q: rows.sliding().iter().map(|r| [r[0], r[1], r[2]]).collect(),
    }
}

fn wheel_of(id: u32, x: f64, y: f64, offset: f64, params: &WheelParams) -> Wheel {
    Wheel {
        id,
        kind: WheelKind::Steered,
        mode: WheelMode::Ok,
        x,
        y,
        beta: 0.0,
        offset,
        radius: params.radius,
        roller_angle: 0.0,
        drive_node: params.drive_node,
        steer_node: params.steer_node,
        drive_profile: None,
        steer_profile: None,
    }
}

/// The robot model master cell `master` assembles from its view (which knows every cell's
/// position) and the reports of the wheel cells `wheel_ids`, every report cross-checked against
/// the master's own view of that cell. The footprint is the hull of every cell's hexagon.
pub(super) fn assemble(
    robot_name: &str,
    master: u32,
    view: &CellView,
    wheel_ids: &BTreeSet<u32>,
    reports: &BTreeMap<u32, WheelReport>,
) -> Result<RobotModel, GeometryError> {
    let eta = -view.robot_orientation;
    let (s, c) = (-eta).sin_cos();
    let mut wheels = Vec::with_capacity(wheel_ids.len());
    for id in wheel_ids {
        let (Some(r), Some(&(px, py))) = (reports.get(id), view.positions.get(id)) else {
            return Err(GeometryError::ReportMismatch { master, wheel: *id });
        };
        let (qx, qy) = (px - view.p0_local.0, py - view.p0_local.1);
        let (x, y) = (c * qx - s * qy, s * qx + c * qy);
        if (x - r.x).abs() > 1e-6 || (y - r.y).abs() > 1e-6 {
            return Err(GeometryError::ReportMismatch { master, wheel: *id });
        }
        wheels.push(wheel_of(*id, r.x, r.y, r.offset, &r.params));
    }
    // Every cell's hexagon in Σ_R: corners at k·60° in the lattice's frame (its sides face
    // 30° + k·60°), turned as the positions are.
    let mut outline = Vec::with_capacity(6 * view.positions.len());
    for &(px, py) in view.positions.values() {
        let (qx, qy) = (px - view.p0_local.0, py - view.p0_local.1);
        for k in 0..6 {
            let (ks, kc) = (k as f64 * std::f64::consts::FRAC_PI_3).sin_cos();
            let (cx, cy) = (qx + CELL_CIRCUMRADIUS * kc, qy + CELL_CIRCUMRADIUS * ks);
            outline.push([c * cx - s * cy, s * cx + c * cy]);
        }
    }
    let footprint = crate::coordination::Footprint::hull(&outline).ok().map(|f| f.vertices().to_vec());
    Ok(RobotModel {
        name: robot_name.to_string(),
        wheels,
        drive: DriveConstants::default(),
        limits: MotionLimits::default(),
        footprint,
    })
}

/// The robot model the cells of `file` find, with the file's encoder constants and motion
/// limits. Computed with the aggregating wave ([`super::wave::solve`]), which finds the flood's
/// model with messages that grow with the links, so that a robot of any size loads at once.
pub fn model_of(file: &CellsFile) -> Result<RobotModel, RunError> {
    let mut model = super::wave::solve(file)?.model;
    model.drive = file.drive;
    model.limits = file.limits;
    Ok(model)
}

/// Runs every cell of `file` in one thread in lock-step rounds ([`lockstep`] of this protocol):
/// every message of a round is delivered (in an order chosen by `seed`; 0: first in, first
/// out), then every cell flushes what it learned. For tests and analysis; transports run the
/// same agents.
pub fn simulate(file: &CellsFile, seed: u64) -> Result<GeometryOutcome, RunError> {
    lockstep::<CellAgent>(file, seed)
}

impl CellProtocol for CellAgent {
    type Message = CellMessage;

    fn create(def: CellDef, robot_name: &str) -> Self {
        CellAgent::new(def, robot_name)
    }
    fn def(&self) -> &CellDef {
        &self.def
    }
    fn start(&mut self, out: &mut Vec<CellMessage>) {
        CellAgent::start(self, out)
    }
    fn receive(&mut self, msg: &CellMessage, out: &mut Vec<CellMessage>) {
        CellAgent::receive(self, msg, out)
    }
    fn flush(&mut self, out: &mut Vec<CellMessage>) {
        CellAgent::flush(self, out)
    }
    fn set_contacts(&mut self, contacts: BTreeMap<Side, (u32, Side)>, out: &mut Vec<CellMessage>) {
        CellAgent::set_contacts(self, contacts, out)
    }
    fn recipient(msg: &CellMessage) -> u32 {
        msg.to
    }
    fn errors(&self) -> &[GeometryError] {
        &self.errors
    }
    fn view(&self) -> Option<Result<CellView, GeometryError>> {
        CellAgent::view(self)
    }
    fn model(&self) -> Option<Result<RobotModel, GeometryError>> {
        CellAgent::model(self)
    }
    fn own_report(&self) -> Option<WheelReport> {
        CellAgent::own_report(self)
    }
    fn messages_sent(&self) -> u64 {
        self.sent
    }
    fn max_round(&self) -> u32 {
        self.max_round
    }
}
