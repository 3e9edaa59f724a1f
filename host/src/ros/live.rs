//! A running fleet's data, live from its Zenoh topics (ξ_m windows, robot states, the master's
//! odometry, and the plan from the master's `plan` queryable), fed into [`FleetTopics`]: what
//! `mprd-host record` and `mprd-host view` share. The Zenoh callbacks only decode and forward
//! into a bounded queue; beyond it, samples are dropped and counted, never memory grown, and
//! the fleet never waits for this process.

use super::topics::{FleetTopics, Sink};
use crate::fleet_cmd::FleetArgs;
use anyhow::{anyhow, Result};
use mprd_common::messages::{FleetDescription, FormationOdometry, PlannedPath, RobotState, Status, XiWindow};
use mprd_node::{keys, session, wire};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Samples queued between the Zenoh callbacks and the converter at most.
const LIVE_QUEUE: usize = 4096;

/// How often the plan and the description are asked for until there is one, and after.
const FIRST_ASK: Duration = Duration::from_secs(2);
const ASK_AGAIN: Duration = Duration::from_secs(10);
/// How often every node's status is asked for (for `/diagnostics`).
const STATUS_EVERY: Duration = Duration::from_secs(1);

/// What the fleet's topics and queryables deliver.
enum Live {
    Xi(XiWindow),
    State(RobotState),
    Odom(FormationOdometry),
    Plan(PlannedPath),
    Description(FleetDescription),
    Status(Box<Status>),
}

/// A fleet's data topics, subscribed.
pub struct LiveFleet {
    session: zenoh::Session,
    rx: tokio::sync::mpsc::Receiver<Live>,
    dropped: Arc<AtomicU64>,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

/// A callback that forwards into the queue, counting what does not fit.
fn forward<T>(tx: &tokio::sync::mpsc::Sender<Live>, dropped: &Arc<AtomicU64>, wrap: fn(T) -> Live) -> impl Fn(T) {
    let (tx, dropped) = (tx.clone(), dropped.clone());
    move |v: T| {
        if tx.try_send(wrap(v)).is_err() {
            dropped.fetch_add(1, Ordering::Relaxed);
        }
    }
}

impl LiveFleet {
    /// Opens a session as `args` say and subscribes to the fleet's data.
    pub async fn open(args: &FleetArgs) -> Result<Self> {
        LiveFleet::on(args.open().await?, &args.fleet).await
    }

    /// Subscribes to the data of fleet `fleet` on session `s`.
    pub async fn on(s: zenoh::Session, fleet: &str) -> Result<Self> {
        let fleet = fleet.to_string();
        let (tx, rx) = tokio::sync::mpsc::channel::<Live>(LIVE_QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let subscribers = vec![
            session::subscribe(&s, keys::xi(&fleet), forward(&tx, &dropped, Live::Xi)).await,
            session::subscribe(&s, keys::all_states(&fleet), forward(&tx, &dropped, Live::State)).await,
            session::subscribe(&s, keys::odom(&fleet), forward(&tx, &dropped, Live::Odom)).await,
        ]
        .into_iter()
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow!("{e}"))?;
        let tasks = vec![
            tokio::spawn(ask_until_changed(
                s.clone(),
                keys::plan(&fleet),
                tx.clone(),
                dropped.clone(),
                |p: PlannedPath| (!p.poses.is_empty()).then_some(Live::Plan(p)),
            )),
            tokio::spawn(ask_until_changed(
                s.clone(),
                keys::description(&fleet),
                tx.clone(),
                dropped.clone(),
                |d: FleetDescription| (!d.robots.is_empty()).then_some(Live::Description(d)),
            )),
            tokio::spawn(ask_for_statuses(s.clone(), keys::all_statuses(&fleet), tx, dropped.clone())),
        ];
        Ok(LiveFleet { session: s, rx, dropped, subscribers, tasks })
    }

    /// Feeds `topics` until Ctrl-C/SIGTERM or `deadline`; once a second, beats `/diagnostics`
    /// and calls `every_second` (to flush a file, say). Ends early on the first error of the
    /// sink.
    pub async fn run<S: Sink>(
        &mut self,
        topics: &mut FleetTopics<S>,
        deadline: Option<tokio::time::Instant>,
        mut every_second: impl FnMut(&mut FleetTopics<S>) -> Result<()>,
    ) -> Result<()> {
        let stop = super::interrupted();
        tokio::pin!(stop);
        let mut second = tokio::time::interval(Duration::from_secs(1));
        second.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        loop {
            let until_end = async {
                match deadline {
                    Some(d) => tokio::time::sleep_until(d).await,
                    None => std::future::pending().await,
                }
            };
            let live = tokio::select! {
                _ = &mut stop => return Ok(()),
                _ = until_end => return Ok(()),
                _ = second.tick() => {
                    topics.beat()?;
                    every_second(topics)?;
                    continue;
                }
                l = self.rx.recv() => l,
            };
            match live {
                None => return Ok(()),
                Some(Live::Xi(w)) => topics.xi_window(&w)?,
                Some(Live::State(st)) => topics.robot_state(&st)?,
                Some(Live::Odom(o)) => topics.odometry(o.t_us, o.pose, o.twist, &o.robots, o.robots_move)?,
                Some(Live::Plan(p)) => topics.plan(mprd_node::clock::true_now_us() as u64, &p.poses)?,
                Some(Live::Description(d)) => topics.description(mprd_node::clock::true_now_us() as u64, &d)?,
                Some(Live::Status(s)) => topics.status(&s)?,
            }
        }
    }

    /// Leaves the fleet; returns how many samples were dropped because this process did not
    /// keep up.
    pub async fn close(self) -> u64 {
        for t in &self.tasks {
            t.abort();
        }
        drop(self.subscribers);
        let _ = self.session.close().await;
        self.dropped.load(Ordering::Relaxed)
    }
}

/// Asks the master for `key` (a postcard `T`), often until `accept` takes an answer, then now
/// and then; forwards each accepted answer that differs from the last.
async fn ask_until_changed<T>(
    s: zenoh::Session,
    key: String,
    tx: tokio::sync::mpsc::Sender<Live>,
    dropped: Arc<AtomicU64>,
    accept: fn(T) -> Option<Live>,
) where
    T: serde::de::DeserializeOwned + PartialEq + Clone,
{
    let mut last: Option<T> = None;
    loop {
        if let Ok(replies) = s.get(&key).timeout(Duration::from_secs(1)).await {
            if let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    match wire::decode::<T>(&sample.payload().to_bytes(), sample.key_expr().as_str()) {
                        Ok(v) if last.as_ref() != Some(&v) => {
                            if let Some(live) = accept(v.clone()) {
                                last = Some(v);
                                if tx.try_send(live).is_err() {
                                    dropped.fetch_add(1, Ordering::Relaxed);
                                }
                            }
                        }
                        Ok(_) => {}
                        Err(e) => tracing::warn!("{e}"),
                    }
                }
            }
        }
        tokio::time::sleep(if last.is_some() { ASK_AGAIN } else { FIRST_ASK }).await;
    }
}

/// Asks every node for its status once a second (JSON, `mprd/<fleet>/status/*`) and forwards
/// each.
async fn ask_for_statuses(
    s: zenoh::Session,
    key: String,
    tx: tokio::sync::mpsc::Sender<Live>,
    dropped: Arc<AtomicU64>,
) {
    loop {
        if let Ok(replies) = s.get(&key).timeout(Duration::from_secs(1)).await {
            while let Ok(reply) = replies.recv_async().await {
                let Ok(sample) = reply.result() else { continue };
                match status_from_json(&sample.payload().to_bytes()) {
                    Ok(st) => {
                        if tx.try_send(Live::Status(Box::new(st))).is_err() {
                            dropped.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                    Err(e) => tracing::warn!("{}: {e}", sample.key_expr()),
                }
            }
        }
        tokio::time::sleep(STATUS_EVERY).await;
    }
}

/// A status as the status queryable serves it (JSON): a clock not yet estimated is `null`
/// there (NaN offset, infinite uncertainty).
pub fn status_from_json(bytes: &[u8]) -> Result<Status, String> {
    let mut v: serde_json::Value = serde_json::from_slice(bytes).map_err(|e| format!("not JSON: {e}"))?;
    let mut unknown = [false; 2];
    for (i, field) in ["clock_offset_us", "clock_uncertainty_us"].iter().enumerate() {
        if let Some(f) = v.get_mut(*field).filter(|f| f.is_null()) {
            *f = serde_json::json!(0.0);
            unknown[i] = true;
        }
    }
    let mut s: Status = serde_json::from_value(v).map_err(|e| format!("not a status: {e}"))?;
    if unknown[0] {
        s.clock_offset_us = f64::NAN;
    }
    if unknown[1] {
        s.clock_uncertainty_us = f64::INFINITY;
    }
    Ok(s)
}
