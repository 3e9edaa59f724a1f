//! What a transport needs of a cell's side of a geometry protocol ([`CellProtocol`]), and what
//! every protocol's run produces: the outcome collected from its agents ([`collect`]) and a
//! lock-step run in one thread ([`lockstep`]).
//!
//! Two protocols implement it: [`super::agent::CellAgent`], SPEC §4 as written (every cell
//! learns every position), and [`super::wave::WaveAgent`], the aggregating echo wave from the
//! master cell (every cell learns p0 and the cockpit, the master every position).

use super::agent::{CellView, GeometryError, WheelReport};
use super::table::{CellDef, CellsFile};
use super::Side;
use crate::model::RobotModel;
use std::collections::BTreeMap;

/// One cell's agent of a geometry protocol, as a transport runs it: it starts, handles every
/// message addressed to it, and is flushed once its inbox is empty.
pub trait CellProtocol: Clone + Send + 'static {
    /// What cells send each other.
    type Message: Clone + Send + 'static;

    /// The agent of cell `def` of robot `robot_name`.
    fn create(def: CellDef, robot_name: &str) -> Self;
    /// The cell's definition (its current contacts).
    fn def(&self) -> &CellDef;
    /// Starts the computation of the current generation.
    fn start(&mut self, out: &mut Vec<Self::Message>);
    /// Handles one message, appending what it sends to `out`.
    fn receive(&mut self, msg: &Self::Message, out: &mut Vec<Self::Message>);
    /// Sends what the messages handled since the last flush left to send.
    fn flush(&mut self, out: &mut Vec<Self::Message>);
    /// The contacts changed: start a new generation.
    fn set_contacts(&mut self, contacts: BTreeMap<Side, (u32, Side)>, out: &mut Vec<Self::Message>);
    /// The cell a message is addressed to.
    fn recipient(msg: &Self::Message) -> u32;
    /// Inconsistencies this cell found (in this generation).
    fn errors(&self) -> &[GeometryError];
    /// What the cell knows once complete; `None` before.
    fn view(&self) -> Option<Result<CellView, GeometryError>>;
    /// The master cell's model once it has every wheel cell's report; `None` before and on
    /// every other cell.
    fn model(&self) -> Option<Result<RobotModel, GeometryError>>;
    /// The model this wheel cell reported (once complete).
    fn own_report(&self) -> Option<WheelReport>;
    /// Messages this agent has sent.
    fn messages_sent(&self) -> u64;
    /// The largest hop count of any message this agent sent.
    fn max_round(&self) -> u32;
}

/// The outcome of running all agents of a robot to completion.
#[derive(Debug, Clone, PartialEq)]
pub struct GeometryOutcome {
    /// Every cell's view, by id.
    pub cells: Vec<CellView>,
    /// Every wheel cell's report.
    pub wheels: Vec<WheelReport>,
    /// The master's assembled model.
    pub model: RobotModel,
    /// Messages sent in total.
    pub messages: u64,
    /// Largest hop count of a message.
    pub rounds: u32,
}

/// Why a run of the agents did not produce a model.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RunError {
    /// A cell found an inconsistency.
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    /// The messages stopped before every cell was complete.
    #[error("the computation stopped before cells {0:?} knew their robot")]
    Incomplete(Vec<u32>),
}

/// Collects the outcome from agents that have stopped exchanging messages.
pub fn collect<P: CellProtocol>(agents: &[P]) -> Result<GeometryOutcome, RunError> {
    for a in agents {
        if let Some(e) = a.errors().first() {
            return Err(e.clone().into());
        }
    }
    let mut cells = Vec::with_capacity(agents.len());
    let mut incomplete = Vec::new();
    for a in agents {
        match a.view() {
            Some(Ok(v)) => cells.push(v),
            Some(Err(e)) => return Err(e.into()),
            None => incomplete.push(a.def().id),
        }
    }
    if !incomplete.is_empty() {
        return Err(RunError::Incomplete(incomplete));
    }
    let master = agents.iter().find(|a| a.def().master).ok_or_else(|| RunError::Incomplete(vec![]))?;
    let model = match master.model() {
        Some(Ok(m)) => m,
        Some(Err(e)) => return Err(e.into()),
        None => return Err(RunError::Incomplete(vec![master.def().id])),
    };
    Ok(GeometryOutcome {
        wheels: agents.iter().filter_map(P::own_report).collect(),
        cells,
        model,
        messages: agents.iter().map(P::messages_sent).sum(),
        rounds: agents.iter().map(P::max_round).max().unwrap_or(0),
    })
}

/// Runs every cell of `file` with protocol `P` in one thread in lock-step rounds: every message
/// of a round is delivered (in an order chosen by `seed`; 0: first in, first out), then every
/// cell flushes; until no message is left.
pub fn lockstep<P: CellProtocol>(file: &CellsFile, seed: u64) -> Result<GeometryOutcome, RunError> {
    let mut agents: Vec<P> = file.cells.iter().map(|c| P::create(c.clone(), &file.name)).collect();
    let index: BTreeMap<u32, usize> = agents.iter().enumerate().map(|(i, a)| (a.def().id, i)).collect();
    let mut round = Vec::new();
    for a in agents.iter_mut() {
        a.start(&mut round);
    }
    let mut next = Vec::new();
    let mut rng = seed | 1;
    while !round.is_empty() {
        if seed != 0 {
            // Fisher–Yates with xorshift: the order within a round.
            for i in (1..round.len()).rev() {
                rng ^= rng << 13;
                rng ^= rng >> 7;
                rng ^= rng << 17;
                round.swap(i, (rng % (i as u64 + 1)) as usize);
            }
        }
        for msg in round.drain(..) {
            if let Some(&i) = index.get(&P::recipient(&msg)) {
                agents[i].receive(&msg, &mut next);
            }
        }
        for a in agents.iter_mut() {
            a.flush(&mut next);
        }
        std::mem::swap(&mut round, &mut next);
    }
    collect(&agents)
}
