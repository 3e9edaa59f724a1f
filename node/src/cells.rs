//! The cell agents of SPEC §4 on real transports: all cells as concurrent tokio tasks with
//! channels (optionally with random delays), or one agent per cell over Zenoh, each publishing
//! on its own keys `mprd/<fleet>/cell/<id>/to/<neighbour>` and subscribing only to the keys of
//! its docked neighbours.
//!
//! Quiescence is detected by counting messages in flight between the agents of this process;
//! the agents themselves decide completeness without it (see `mprd_common::geometry::agent`).

use crate::keys;
use crate::wire;
use mprd_common::geometry::agent::{collect, CellAgent, CellMessage, GeometryOutcome, RunError};
use mprd_common::geometry::protocol::CellProtocol;
use mprd_common::geometry::table::{CellDef, CellsFile};
use mprd_common::geometry::Side;
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{mpsc, oneshot, Notify};
use tokio::task::JoinHandle;

/// Counts messages (and pending starts) not yet handled; wakes waiters at zero.
#[derive(Default)]
struct InFlight {
    count: AtomicI64,
    idle: Notify,
}

impl InFlight {
    fn add(&self, n: i64) {
        self.count.fetch_add(n, Ordering::SeqCst);
    }

    fn done(&self) {
        if self.count.fetch_sub(1, Ordering::SeqCst) == 1 {
            self.idle.notify_waiters();
        }
    }

    async fn wait_idle(&self, timeout: Duration) -> bool {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let notified = self.idle.notified();
            if self.count.load(Ordering::SeqCst) <= 0 {
                return true;
            }
            if tokio::time::timeout_at(deadline, notified).await.is_err() {
                return self.count.load(Ordering::SeqCst) <= 0;
            }
        }
    }
}

/// Random delays for the in-memory transport.
#[derive(Debug, Clone, Copy)]
pub struct Delays {
    /// Seed of the delay sequence.
    pub seed: u64,
    /// Largest delay of one message.
    pub max: Duration,
}

enum Control<A> {
    Contacts(BTreeMap<Side, (u32, Side)>),
    Snapshot(oneshot::Sender<A>),
    Stop,
}

/// Runs all cells of `file` with protocol `P` (SPEC §4's flood, `CellAgent`, or the aggregating
/// wave, `WaveAgent`) as concurrent tasks connected by channels, until no message is in flight,
/// and collects the outcome.
pub async fn run_in_memory<P: CellProtocol>(
    file: &CellsFile,
    delays: Option<Delays>,
) -> Result<GeometryOutcome, RunError> {
    let in_flight = Arc::new(InFlight::default());
    in_flight.add(file.cells.len() as i64);
    let mut inboxes = BTreeMap::new();
    let mut receivers = Vec::new();
    for c in &file.cells {
        let (tx, rx) = mpsc::unbounded_channel::<P::Message>();
        inboxes.insert(c.id, tx);
        receivers.push((c.clone(), rx));
    }
    let inboxes = Arc::new(inboxes);
    let mut tasks: Vec<(mpsc::UnboundedSender<Control<P>>, JoinHandle<P>)> = Vec::new();
    for (i, (def, mut rx)) in receivers.into_iter().enumerate() {
        let (ctl_tx, mut ctl) = mpsc::unbounded_channel::<Control<P>>();
        let inboxes = inboxes.clone();
        let in_flight = in_flight.clone();
        let name = file.name.clone();
        let mut rng = delays.map_or(1, |d| (d.seed ^ (i as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)) | 1);
        let max = delays.map(|d| d.max);
        let task = tokio::spawn(async move {
            let mut agent = P::create(def, &name);
            let mut out = Vec::new();
            let mut dispatch = |out: &mut Vec<P::Message>| {
                for m in out.drain(..) {
                    let Some(tx) = inboxes.get(&P::recipient(&m)).cloned() else { continue };
                    in_flight.add(1);
                    match max {
                        Some(max) if !max.is_zero() => {
                            rng ^= rng << 13;
                            rng ^= rng >> 7;
                            rng ^= rng << 17;
                            let delay = Duration::from_nanos(rng % max.as_nanos().max(1) as u64);
                            tokio::spawn(async move {
                                tokio::time::sleep(delay).await;
                                let _ = tx.send(m);
                            });
                        }
                        _ => {
                            let _ = tx.send(m);
                        }
                    }
                }
            };
            agent.start(&mut out);
            dispatch(&mut out);
            in_flight.done();
            loop {
                tokio::select! {
                    m = rx.recv() => {
                        let Some(m) = m else { break };
                        // Everything waiting now, then one flush: one message per link.
                        agent.receive(&m, &mut out);
                        let mut taken = 1;
                        while let Ok(m) = rx.try_recv() {
                            agent.receive(&m, &mut out);
                            taken += 1;
                        }
                        agent.flush(&mut out);
                        dispatch(&mut out);
                        // Done only after the flush is in flight: idle means nothing is pending.
                        for _ in 0..taken {
                            in_flight.done();
                        }
                    }
                    c = ctl.recv() => match c {
                        Some(Control::Stop) | None => break,
                        Some(Control::Snapshot(reply)) => { let _ = reply.send(agent.clone()); }
                        Some(Control::Contacts(contacts)) => {
                            agent.set_contacts(contacts, &mut out);
                            dispatch(&mut out);
                        }
                    }
                }
            }
            agent
        });
        tasks.push((ctl_tx, task));
    }
    in_flight.wait_idle(Duration::from_secs(600)).await;
    let mut agents = Vec::with_capacity(tasks.len());
    for (ctl, task) in tasks {
        let _ = ctl.send(Control::Stop);
        if let Ok(agent) = task.await {
            agents.push(agent);
        }
    }
    collect(&agents)
}

/// Errors of the Zenoh transport.
#[derive(Debug, thiserror::Error)]
pub enum CellsError {
    /// A Zenoh declaration failed.
    #[error("cell {cell}: Zenoh: {reason}")]
    Zenoh {
        /// Cell.
        cell: u32,
        /// Reason.
        reason: String,
    },
    /// The agents did not settle in time.
    #[error("the cell agents did not settle within {0:?}")]
    Timeout(Duration),
    /// No such local cell.
    #[error("no local cell {0}")]
    NoCell(u32),
}

/// One cell agent over Zenoh, as seen from the process that runs it.
struct ZenohAgent {
    control: mpsc::UnboundedSender<Control<CellAgent>>,
    task: JoinHandle<CellAgent>,
}

/// The cell agents of this process, talking over one Zenoh session.
pub struct ZenohCells {
    session: zenoh::Session,
    fleet: String,
    robot: String,
    in_flight: Arc<InFlight>,
    local: Arc<std::sync::Mutex<BTreeMap<u32, ()>>>,
    agents: BTreeMap<u32, ZenohAgent>,
}

struct Links {
    publishers: BTreeMap<u32, zenoh::pubsub::Publisher<'static>>,
    subscribers: BTreeMap<u32, zenoh::pubsub::Subscriber<()>>,
}

impl ZenohCells {
    /// Agents for `cells` of robot `file` (all of them if `only` is `None`) on `session`.
    pub async fn spawn(
        session: &zenoh::Session,
        fleet: &str,
        file: &CellsFile,
        only: Option<&[u32]>,
    ) -> Result<Self, CellsError> {
        let mut me = ZenohCells {
            session: session.clone(),
            fleet: fleet.to_string(),
            robot: file.name.clone(),
            in_flight: Arc::new(InFlight::default()),
            local: Arc::new(std::sync::Mutex::new(BTreeMap::new())),
            agents: BTreeMap::new(),
        };
        let defs: Vec<CellDef> =
            file.cells.iter().filter(|c| only.is_none_or(|o| o.contains(&c.id))).cloned().collect();
        if let Ok(mut l) = me.local.lock() {
            for d in &defs {
                l.insert(d.id, ());
            }
        }
        // Declare every agent's links first, then let them start: no first message is lost.
        let mut prepared = Vec::new();
        for def in defs {
            let (tx, rx) = mpsc::unbounded_channel::<CellMessage>();
            let links = me.links(&def, &tx).await?;
            prepared.push((def, tx, rx, links));
        }
        me.in_flight.add(prepared.len() as i64);
        for (def, tx, rx, links) in prepared {
            me.launch(def, tx, rx, links);
        }
        Ok(me)
    }

    async fn links(&self, def: &CellDef, inbox: &mpsc::UnboundedSender<CellMessage>) -> Result<Links, CellsError> {
        let mut links = Links { publishers: BTreeMap::new(), subscribers: BTreeMap::new() };
        for &(n, _) in def.contacts.values() {
            self.add_link(def.id, n, inbox, &mut links).await?;
        }
        Ok(links)
    }

    async fn add_link(
        &self,
        me: u32,
        n: u32,
        inbox: &mpsc::UnboundedSender<CellMessage>,
        links: &mut Links,
    ) -> Result<(), CellsError> {
        let err = |e: zenoh::Error| CellsError::Zenoh { cell: me, reason: e.to_string() };
        let key = keys::cell_link(&self.fleet, n, me);
        let tx = inbox.clone();
        let sub = crate::session::subscribe(&self.session, key.clone(), move |m: CellMessage| {
            let _ = tx.send(m);
        })
        .await
        .map_err(err)?;
        let publisher = self
            .session
            .declare_publisher(keys::cell_link(&self.fleet, me, n))
            .encoding(crate::wire::encoding::<CellMessage>())
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .map_err(err)?;
        links.subscribers.insert(n, sub);
        links.publishers.insert(n, publisher);
        Ok(())
    }

    fn launch(
        &mut self,
        def: CellDef,
        inbox: mpsc::UnboundedSender<CellMessage>,
        mut rx: mpsc::UnboundedReceiver<CellMessage>,
        mut links: Links,
    ) {
        let (ctl_tx, mut ctl) = mpsc::unbounded_channel::<Control<CellAgent>>();
        let in_flight = self.in_flight.clone();
        let local = self.local.clone();
        let name = self.robot.clone();
        let this = ZenohCells {
            session: self.session.clone(),
            fleet: self.fleet.clone(),
            robot: self.robot.clone(),
            in_flight: self.in_flight.clone(),
            local: self.local.clone(),
            agents: BTreeMap::new(),
        };
        let id = def.id;
        let task = tokio::spawn(async move {
            let mut agent = CellAgent::new(def, &name);
            let mut out = Vec::new();
            agent.start(&mut out);
            publish(&mut out, &links, &in_flight, &local).await;
            in_flight.done();
            loop {
                tokio::select! {
                    m = rx.recv() => {
                        let Some(m) = m else { break };
                        let is_local = |m: &CellMessage| local.lock().map(|l| l.contains_key(&m.from)).unwrap_or(false);
                        // Everything waiting now, then one flush: one message per link.
                        let mut counted = usize::from(is_local(&m));
                        agent.receive(&m, &mut out);
                        while let Ok(m) = rx.try_recv() {
                            counted += usize::from(is_local(&m));
                            agent.receive(&m, &mut out);
                        }
                        agent.flush(&mut out);
                        publish(&mut out, &links, &in_flight, &local).await;
                        for _ in 0..counted {
                            in_flight.done();
                        }
                    }
                    c = ctl.recv() => match c {
                        Some(Control::Stop) | None => break,
                        Some(Control::Snapshot(reply)) => { let _ = reply.send(agent.clone()); }
                        Some(Control::Contacts(contacts)) => {
                            let wanted: Vec<u32> = contacts.values().map(|(n, _)| *n).collect();
                            links.publishers.retain(|n, _| wanted.contains(n));
                            links.subscribers.retain(|n, _| wanted.contains(n));
                            for n in wanted {
                                if !links.publishers.contains_key(&n) {
                                    if let Err(e) = this.add_link(agent.id(), n, &inbox, &mut links).await {
                                        tracing::warn!("{e}");
                                    }
                                }
                            }
                            agent.set_contacts(contacts, &mut out);
                            publish(&mut out, &links, &in_flight, &local).await;
                            in_flight.done();
                        }
                    }
                }
            }
            agent
        });
        self.agents.insert(id, ZenohAgent { control: ctl_tx, task });
    }

    /// Waits until no message between local agents is in flight.
    pub async fn settle(&self, timeout: Duration) -> Result<(), CellsError> {
        if self.in_flight.wait_idle(timeout).await {
            Ok(())
        } else {
            Err(CellsError::Timeout(timeout))
        }
    }

    /// Snapshots of every local agent.
    pub async fn snapshot(&self) -> Vec<CellAgent> {
        let mut out = Vec::new();
        for a in self.agents.values() {
            let (tx, rx) = oneshot::channel();
            if a.control.send(Control::Snapshot(tx)).is_ok() {
                if let Ok(agent) = rx.await {
                    out.push(agent);
                }
            }
        }
        out
    }

    /// Changes the contacts of local cell `id` (a neighbour docked or left).
    pub fn set_contacts(&self, id: u32, contacts: BTreeMap<Side, (u32, Side)>) -> Result<(), CellsError> {
        let a = self.agents.get(&id).ok_or(CellsError::NoCell(id))?;
        self.in_flight.add(1);
        a.control.send(Control::Contacts(contacts)).map_err(|_| CellsError::NoCell(id))
    }

    /// Starts an agent for a new cell.
    pub async fn add(&mut self, def: CellDef) -> Result<(), CellsError> {
        if let Ok(mut l) = self.local.lock() {
            l.insert(def.id, ());
        }
        let (tx, rx) = mpsc::unbounded_channel::<CellMessage>();
        let links = self.links(&def, &tx).await?;
        self.in_flight.add(1);
        self.launch(def, tx, rx, links);
        Ok(())
    }

    /// Stops the agent of cell `id` (the cell left the robot).
    pub async fn remove(&mut self, id: u32) -> Result<(), CellsError> {
        let a = self.agents.remove(&id).ok_or(CellsError::NoCell(id))?;
        if let Ok(mut l) = self.local.lock() {
            l.remove(&id);
        }
        let _ = a.control.send(Control::Stop);
        let _ = a.task.await;
        Ok(())
    }

    /// Stops every agent and returns them.
    pub async fn stop(self) -> Vec<CellAgent> {
        let mut out = Vec::new();
        for (_, a) in self.agents {
            let _ = a.control.send(Control::Stop);
            if let Ok(agent) = a.task.await {
                out.push(agent);
            }
        }
        out
    }

    /// The outcome, from the local agents (all cells must be local).
    pub async fn outcome(&self) -> Result<GeometryOutcome, RunError> {
        collect(&self.snapshot().await)
    }
}

/// Publishes the agent's outgoing messages on its links, counting those to local agents.
async fn publish(
    out: &mut Vec<CellMessage>,
    links: &Links,
    in_flight: &InFlight,
    local: &std::sync::Mutex<BTreeMap<u32, ()>>,
) {
    for m in out.drain(..) {
        let Some(publisher) = links.publishers.get(&m.to) else { continue };
        let bytes = match wire::encode(&m) {
            Ok(b) => b,
            Err(e) => {
                tracing::warn!("cell {}: {e}", m.from);
                continue;
            }
        };
        // Wait (briefly) for the neighbour's subscriber, so that no message goes nowhere.
        for _ in 0..400 {
            match publisher.matching_status().await {
                Ok(s) if s.matching() => break,
                _ => tokio::time::sleep(Duration::from_millis(5)).await,
            }
        }
        let counted = local.lock().map(|l| l.contains_key(&m.to)).unwrap_or(false);
        if counted {
            in_flight.add(1);
        }
        if let Err(e) = publisher.put(bytes).await {
            tracing::warn!("cell {} → {}: {e}", m.from, m.to);
            if counted {
                in_flight.done();
            }
        }
    }
}
