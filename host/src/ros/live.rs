//! A running fleet's data, live from its Zenoh topics (ξ_m windows, robot states, the master's
//! odometry, and the plan from the master's `plan` queryable), fed into [`FleetTopics`]: what
//! `mprd-host record` and `mprd-host view` share. The Zenoh callbacks only decode and forward
//! into a bounded queue; beyond it, samples are dropped and counted, never memory grown, and
//! the fleet never waits for this process.

use super::topics::{FleetTopics, Sink};
use crate::fleet_cmd::FleetArgs;
use anyhow::{anyhow, Result};
use mprd_common::messages::{FormationOdometry, PlannedPath, RobotState, XiWindow};
use mprd_node::{keys, session, wire};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Samples queued between the Zenoh callbacks and the converter at most.
const LIVE_QUEUE: usize = 4096;

/// How often the plan is asked for until there is one, and after.
const PLAN_FIRST_ASK: Duration = Duration::from_secs(2);
const PLAN_ASK_AGAIN: Duration = Duration::from_secs(10);

/// What the fleet's topics deliver.
enum Live {
    Xi(XiWindow),
    State(RobotState),
    Odom(FormationOdometry),
    Plan(PlannedPath),
}

/// A fleet's data topics, subscribed.
pub struct LiveFleet {
    session: zenoh::Session,
    rx: tokio::sync::mpsc::Receiver<Live>,
    dropped: Arc<AtomicU64>,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    plan_task: tokio::task::JoinHandle<()>,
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
        let s = args.open().await?;
        let fleet = args.fleet.clone();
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
        let plan_task = tokio::spawn(ask_for_plans(s.clone(), keys::plan(&fleet), tx, dropped.clone()));
        Ok(LiveFleet { session: s, rx, dropped, subscribers, plan_task })
    }

    /// Feeds `topics` until Ctrl-C/SIGTERM or `deadline`, calling `every_second` about once a
    /// second (to flush a file, say). Ends early on the first error of the sink.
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
                    every_second(topics)?;
                    continue;
                }
                l = self.rx.recv() => l,
            };
            match live {
                None => return Ok(()),
                Some(Live::Xi(w)) => topics.xi_window(&w)?,
                Some(Live::State(st)) => topics.wheels(&st.robot, st.t_us, &st.wheels)?,
                Some(Live::Odom(o)) => topics.odometry(o.t_us, o.pose, o.twist, &o.robots)?,
                Some(Live::Plan(p)) => topics.plan(mprd_node::clock::true_now_us() as u64, &p.poses)?,
            }
        }
    }

    /// Leaves the fleet; returns how many samples were dropped because this process did not
    /// keep up.
    pub async fn close(self) -> u64 {
        self.plan_task.abort();
        drop(self.subscribers);
        let _ = self.session.close().await;
        self.dropped.load(Ordering::Relaxed)
    }
}

/// Asks the master for its plan, often until there is one, then now and then; forwards each
/// plan that differs from the last.
async fn ask_for_plans(s: zenoh::Session, key: String, tx: tokio::sync::mpsc::Sender<Live>, dropped: Arc<AtomicU64>) {
    let mut last: Option<Vec<[f64; 3]>> = None;
    loop {
        if let Ok(replies) = s.get(&key).timeout(Duration::from_secs(1)).await {
            if let Ok(reply) = replies.recv_async().await {
                if let Ok(sample) = reply.result() {
                    match wire::decode::<PlannedPath>(&sample.payload().to_bytes(), sample.key_expr().as_str()) {
                        Ok(p) if !p.poses.is_empty() && last.as_ref() != Some(&p.poses) => {
                            last = Some(p.poses.clone());
                            if tx.try_send(Live::Plan(p)).is_err() {
                                dropped.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                        Ok(_) => {}
                        Err(e) => tracing::warn!("{e}"),
                    }
                }
            }
        }
        tokio::time::sleep(if last.is_some() { PLAN_ASK_AGAIN } else { PLAN_FIRST_ASK }).await;
    }
}
