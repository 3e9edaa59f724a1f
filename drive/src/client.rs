//! The CANopen master side of one bus: NMT, SDO transfers, binary-interpreter commands with
//! answer matching and timeouts, SYNC with the Elmo time stamp, and the routing of everything
//! the drives send (TPDO1 actual values, EMCY and heartbeat as drive faults).
//!
//! One owner, no background task: every wait pumps the receive queue, so the state is always
//! that of the frames received so far, and the order of events is deterministic.

use crate::bus::{BusError, CanBus, TimedFrame};
use crate::can_log::CanLogTap;
use crate::canopen::{self, CobKind, Emergency, NmtCommand, NmtState, SdoResponse, Tpdo1};
use crate::elmo::{self, Answer, Request, Value};
use crate::frame::CanFrame;
use std::collections::VecDeque;
use std::time::Duration;
use tokio::time::Instant;

/// How many unmatched answers are kept before the oldest is dropped.
const ANSWER_BACKLOG: usize = 256;

/// A fault a drive reported (or the driver detected).
#[derive(Debug, Clone, PartialEq)]
pub enum DriveFault {
    /// An EMCY message.
    Emergency {
        /// Node.
        node: u8,
        /// The message.
        emergency: Emergency,
    },
    /// A heartbeat reported a state other than operational after start.
    State {
        /// Node.
        node: u8,
        /// The reported state.
        state: NmtState,
    },
    /// The axis does not follow its setpoints (blocked, free-rolling or overloaded).
    FollowingError {
        /// Node.
        node: u8,
        /// |actual − expected| (counts).
        error_counts: i64,
    },
    /// The PT table ran out of fresh rows: the driver held position.
    Underrun {
        /// Node.
        node: u8,
        /// Rows the drive consumed beyond those written.
        missing_rows: u64,
    },
}

/// Errors of CANopen transactions.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CanOpenError {
    /// The bus failed.
    #[error("bus: {0}")]
    Bus(#[from] BusError),
    /// A node did not answer in time.
    #[error("node {node}: no answer to {what} within {timeout:?}")]
    Timeout {
        /// Node.
        node: u8,
        /// What was asked.
        what: String,
        /// How long we waited.
        timeout: Duration,
    },
    /// An SDO transfer was aborted.
    #[error("node {node}: SDO {index:04X}:{sub} aborted with {code:08X} ({})", canopen::abort_text(*code))]
    SdoAbort {
        /// Node.
        node: u8,
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// Abort code.
        code: u32,
    },
    /// The drive refused a binary-interpreter command.
    #[error("node {node}: {command} refused with Elmo error code {code}")]
    Refused {
        /// Node.
        node: u8,
        /// The command, e.g. `MO=1`.
        command: String,
        /// The drive's error code.
        code: i32,
    },
}

/// What the bus knows about one node.
#[derive(Debug, Clone, Copy, Default)]
pub struct NodeStatus {
    /// The last TPDO1 and when it arrived.
    pub tpdo1: Option<(Tpdo1, Instant)>,
    /// TPDO1 frames received.
    pub tpdo1_count: u64,
    /// The last heartbeat state.
    pub state: Option<NmtState>,
    /// The drive sent an emergency (any code but the error reset) since the bus was opened.
    pub faulted: bool,
    /// How its TPDO1 is mapped.
    pub layout: canopen::Tpdo1Layout,
}

/// The clock the bus master uses for SYNC time stamps and time-triggered commands: by default
/// µs since the bus was opened; a node replaces it with its estimate of the formation master's
/// clock, so that every drive of every robot runs on one time base.
pub trait TimeBase: Send + Sync {
    /// Master µs at `t`.
    fn micros_at(&self, t: Instant) -> u64;
    /// The instant of master µs `micros`.
    fn instant_of(&self, micros: u64) -> Instant;
}

/// The CANopen master on one bus.
pub struct DriveBus<B: CanBus> {
    bus: B,
    epoch: Instant,
    time_base: Option<std::sync::Arc<dyn TimeBase>>,
    nodes: Box<[NodeStatus; 128]>,
    sdo: VecDeque<(u8, SdoResponse)>,
    answers: VecDeque<(u8, Answer)>,
    faults: VecDeque<DriveFault>,
    /// Nodes whose heartbeats count as faults when not operational.
    pub watch_states: bool,
    /// Where every frame sent and received goes, on this bus's clock.
    log: Option<CanLogTap>,
}

fn describe(r: &Request) -> String {
    match r.value {
        Some(Value::Int(v)) => format!("{}[{}]={v}", elmo::mnemonic_text(r.mnemonic), r.index),
        Some(Value::Float(v)) => format!("{}[{}]={v}", elmo::mnemonic_text(r.mnemonic), r.index),
        None => format!("{}[{}]?", elmo::mnemonic_text(r.mnemonic), r.index),
    }
}

impl<B: CanBus> DriveBus<B> {
    /// The master on `bus`; its clock counts µs from now.
    pub fn new(bus: B) -> Self {
        DriveBus {
            bus,
            epoch: Instant::now(),
            time_base: None,
            nodes: Box::new([NodeStatus::default(); 128]),
            sdo: VecDeque::with_capacity(16),
            answers: VecDeque::with_capacity(ANSWER_BACKLOG),
            faults: VecDeque::with_capacity(64),
            watch_states: false,
            log: None,
        }
    }

    /// Logs every frame sent and received from now on to `tap`, time-stamped on this bus's clock
    /// (see [`DriveBus::set_time_base`]).
    pub fn set_log(&mut self, tap: CanLogTap) {
        self.log = Some(tap);
    }

    /// Replaces the bus clock (see [`TimeBase`]).
    pub fn set_time_base(&mut self, base: std::sync::Arc<dyn TimeBase>) {
        self.time_base = Some(base);
    }

    /// The master's µs clock at `t`.
    pub fn micros_at(&self, t: Instant) -> u64 {
        match &self.time_base {
            Some(b) => b.micros_at(t),
            None => t.saturating_duration_since(self.epoch).as_micros() as u64,
        }
    }

    /// The master's µs clock now.
    pub fn micros(&self) -> u64 {
        self.micros_at(Instant::now())
    }

    /// The instant of master time `micros`.
    pub fn instant_of(&self, micros: u64) -> Instant {
        match &self.time_base {
            Some(b) => b.instant_of(micros),
            None => self.epoch + Duration::from_micros(micros),
        }
    }

    /// What is known about `node`.
    pub fn node(&self, node: u8) -> &NodeStatus {
        &self.nodes[(node & 0x7F) as usize]
    }

    /// Sets how node `node`'s TPDO1 is mapped, for decoding it.
    pub fn set_tpdo1_layout(&mut self, node: u8, layout: canopen::Tpdo1Layout) {
        self.nodes[(node & 0x7F) as usize].layout = layout;
    }

    /// Takes the faults reported since the last call.
    pub fn take_fault(&mut self) -> Option<DriveFault> {
        self.faults.pop_front()
    }

    /// Forgets the heartbeat misses (EMCY 0x8130) reported so far, and the faulted mark of the
    /// drives that sent them (unless another emergency of theirs is still queued): they predate
    /// a heartbeat consumer that was configured again. Returns how many were forgotten.
    pub fn forget_heartbeat_misses(&mut self) -> usize {
        let before = self.faults.len();
        let mut missed = [false; 128];
        self.faults.retain(|f| match f {
            DriveFault::Emergency { node, emergency } if emergency.code == canopen::EMCY_HEARTBEAT => {
                missed[*node as usize & 127] = true;
                false
            }
            _ => true,
        });
        for (n, status) in self.nodes.iter_mut().enumerate() {
            if missed[n] {
                status.faulted = false;
            }
        }
        for f in &self.faults {
            if let DriveFault::Emergency { node, .. } = f {
                self.nodes[*node as usize & 127].faulted = true;
            }
        }
        before - self.faults.len()
    }

    /// Records a fault found by the driver.
    pub fn report(&mut self, fault: DriveFault) {
        if self.faults.len() == self.faults.capacity() {
            self.faults.pop_front();
        }
        self.faults.push_back(fault);
    }

    /// Sends one frame; returns its transmit time.
    pub async fn send(&mut self, frame: CanFrame) -> Result<Instant, CanOpenError> {
        let at = self.bus.send(frame).await?;
        if let Some(log) = &self.log {
            log.record(self.micros_at(at), frame);
        }
        Ok(at)
    }

    fn handle(&mut self, tf: TimedFrame) {
        if let Some(log) = &self.log {
            log.record(self.micros_at(tf.at), tf.frame);
        }
        let f = tf.frame;
        match canopen::classify(f.id()) {
            CobKind::Tpdo1(n) => {
                if let Some(t) = canopen::parse_tpdo1_as(&f, self.nodes[n as usize].layout) {
                    let s = &mut self.nodes[n as usize];
                    s.tpdo1 = Some((t, tf.at));
                    s.tpdo1_count += 1;
                }
            }
            CobKind::Tpdo2(n) => {
                if let Some(a) = Answer::parse(&f) {
                    if self.answers.len() == ANSWER_BACKLOG {
                        self.answers.pop_front();
                    }
                    self.answers.push_back((n, a));
                }
            }
            CobKind::SdoTx(n) => {
                if let Some(r) = canopen::parse_sdo_response(&f) {
                    if self.sdo.len() == 16 {
                        self.sdo.pop_front();
                    }
                    self.sdo.push_back((n, r));
                }
            }
            CobKind::Emergency(n) => {
                if let Some(e) = canopen::parse_emergency(&f) {
                    if e.code != 0 {
                        self.nodes[n as usize].faulted = true;
                        self.report(DriveFault::Emergency { node: n, emergency: e });
                    }
                }
            }
            CobKind::Heartbeat(n) => {
                if let Some(state) = f.data().first().and_then(|&b| NmtState::from_byte(b)) {
                    let previous = self.nodes[n as usize].state.replace(state);
                    if self.watch_states && state != NmtState::Operational && previous != Some(state) {
                        self.report(DriveFault::State { node: n, state });
                    }
                }
            }
            _ => {}
        }
    }

    /// Receives frames until `done` holds or `deadline` passes; returns whether `done` held.
    pub async fn pump_until(
        &mut self,
        deadline: Instant,
        mut done: impl FnMut(&Self) -> bool,
    ) -> Result<bool, CanOpenError> {
        loop {
            if done(self) {
                return Ok(true);
            }
            match tokio::time::timeout_at(deadline, self.bus.recv()).await {
                Ok(Ok(tf)) => self.handle(tf),
                Ok(Err(e)) => return Err(e.into()),
                Err(_) => return Ok(done(self)),
            }
        }
    }

    /// Handles every frame that arrives until `deadline`.
    pub async fn pump_for(&mut self, deadline: Instant) -> Result<(), CanOpenError> {
        self.pump_until(deadline, |_| false).await.map(|_| ())
    }

    /// Sends an NMT command to `node` (0 = all).
    pub async fn nmt(&mut self, command: NmtCommand, node: u8) -> Result<(), CanOpenError> {
        self.send(canopen::nmt(command, node)).await.map(|_| ())
    }

    async fn sdo_transfer(
        &mut self,
        node: u8,
        frame: CanFrame,
        index: u16,
        sub: u8,
        timeout: Duration,
    ) -> Result<SdoResponse, CanOpenError> {
        self.sdo.retain(|(n, _)| *n != node);
        self.send(frame).await?;
        let deadline = Instant::now() + timeout;
        let found = self.pump_until(deadline, |s| s.sdo.iter().any(|(n, _)| *n == node)).await?;
        let position = self.sdo.iter().position(|(n, _)| *n == node);
        match (found, position.and_then(|p| self.sdo.remove(p))) {
            (true, Some((_, SdoResponse::Abort { index, sub, code }))) => {
                Err(CanOpenError::SdoAbort { node, index, sub, code })
            }
            (true, Some((_, r))) => Ok(r),
            _ => Err(CanOpenError::Timeout { node, what: format!("SDO {index:04X}:{sub}"), timeout }),
        }
    }

    /// Expedited SDO download (write) of `size` bytes.
    pub async fn sdo_write(
        &mut self,
        node: u8,
        index: u16,
        sub: u8,
        value: u32,
        size: u8,
        timeout: Duration,
    ) -> Result<(), CanOpenError> {
        let frame = canopen::sdo_download(node, index, sub, value, size);
        self.sdo_transfer(node, frame, index, sub, timeout).await.map(|_| ())
    }

    /// SDO upload (read).
    pub async fn sdo_read(&mut self, node: u8, index: u16, sub: u8, timeout: Duration) -> Result<u32, CanOpenError> {
        match self.sdo_transfer(node, canopen::sdo_upload(node, index, sub), index, sub, timeout).await? {
            SdoResponse::UploadOk { value, .. } => Ok(value),
            _ => Err(CanOpenError::Timeout { node, what: format!("SDO upload {index:04X}:{sub}"), timeout }),
        }
    }

    fn take_answer(&mut self, node: u8, r: &Request) -> Option<Answer> {
        let p = self.answers.iter().position(|(n, a)| *n == node && a.mnemonic == r.mnemonic && a.index == r.index)?;
        self.answers.remove(p).map(|(_, a)| a)
    }

    async fn await_answer(
        &mut self,
        node: u8,
        r: &Request,
        deadline: Instant,
        timeout: Duration,
    ) -> Result<Value, CanOpenError> {
        if self.take_answer(node, r).map(|a| self.answers.push_front((node, a))).is_none() {
            self.pump_until(deadline, |s| {
                s.answers.iter().any(|(n, a)| *n == node && a.mnemonic == r.mnemonic && a.index == r.index)
            })
            .await?;
        }
        match self.take_answer(node, r) {
            Some(a) if a.error => Err(CanOpenError::Refused { node, command: describe(r), code: a.value.as_int() }),
            Some(a) => Ok(a.value),
            None => Err(CanOpenError::Timeout { node, what: describe(r), timeout }),
        }
    }

    /// Sends one binary-interpreter request and waits for its answer: the value of a query,
    /// the echo of a set.
    pub async fn elmo(&mut self, node: u8, request: Request, timeout: Duration) -> Result<Value, CanOpenError> {
        self.send(request.frame(node)).await?;
        self.await_answer(node, &request, Instant::now() + timeout, timeout).await
    }

    /// Sends all `requests` back to back, then waits for every answer (pipelined). Returns the
    /// transmit time of the last request.
    pub async fn elmo_batch(&mut self, requests: &[(u8, Request)], timeout: Duration) -> Result<Instant, CanOpenError> {
        let mut last = Instant::now();
        for (node, r) in requests {
            last = self.send(r.frame(*node)).await?;
        }
        let deadline = Instant::now() + timeout;
        for (node, r) in requests {
            self.await_answer(*node, r, deadline, timeout).await?;
        }
        Ok(last)
    }

    /// Sends SYNC, then the Elmo time stamp with the master time of that SYNC; returns the
    /// SYNC's transmit time.
    pub async fn sync_with_time_stamp(&mut self) -> Result<Instant, CanOpenError> {
        let at = self.send(canopen::sync()).await?;
        let micros = self.micros_at(at) as u32;
        self.send(canopen::time_stamp(micros)).await?;
        Ok(at)
    }

    /// Sends SYNC only; returns its transmit time.
    pub async fn sync(&mut self) -> Result<Instant, CanOpenError> {
        self.send(canopen::sync()).await
    }
}
