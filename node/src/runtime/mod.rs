//! The node runtime of mprd-master and mprd-slave (SPEC §2, §7, §9).
//!
//! A node is two actors and the Zenoh wiring between them:
//! - [`actor::NodeActor`], a tokio task that owns the node's state (the command state machine,
//!   settings, counters, the master's [`recorder::Recorder`] and [`watch::FormationWatch`]) and
//!   handles a closed set of [`actor::Event`]s;
//! - the cycle thread ([`cycle`]), a dedicated real-time thread that owns the drives and runs
//!   the control cycle on the master-time grid; it plans ξ_m with the master's
//!   [`planner::Planner`], and never waits on the network or on a lock a network handler holds.
//!
//! Zenoh callbacks only decode and forward: commands, status and data queries, robot states and
//! liveliness changes to the actor; ξ_m, teleop inputs to the cycle thread. The clock exchange
//! runs in its own task, which owns the estimator and hands its fit to the cycle thread through
//! a lock-free cell ([`crate::clock::SharedClockFit`]).

pub mod actor;
pub mod cycle;
pub mod drive_log;
pub mod fanout;
pub mod faults;
pub mod independent;
pub mod lease;
pub mod machine;
pub mod outbox;
pub mod phases;
pub mod planner;
pub mod prepare;
pub mod recorder;
pub mod schedule;
pub mod spaces;
pub mod watch;

use crate::clock::{follow_master, serve_time, MasterTime, NodeClock, SharedClockFit};
use crate::impair::{Channel, Impairment};
use crate::keys;
use crate::quiet::RateLimited;
use crate::robot::DriveSpec;
use crate::stall::StallWatch;
use actor::{ActorConfig, Event, NodeActor, Share};
use cycle::{CycleConfig, Inbound};
use mprd_common::fleet::Fleet;
use mprd_common::messages::{RobotState, Role, TeleopCommand, XiWindow};
use mprd_common::RobotModel;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::mpsc;

/// Events queued for the actor.
const EVENTS: usize = 1024;

/// What a node needs to run.
pub struct NodeConfig {
    /// Fleet name (key prefix).
    pub fleet: String,
    /// This robot's name.
    pub robot: String,
    /// Role.
    pub role: Role,
    /// This robot's model.
    pub model: RobotModel,
    /// Its drives.
    pub drive: DriveSpec,
    /// Its clock.
    pub clock: NodeClock,
    /// The fleet (master only): the robots and their poses; the first is the master's own.
    pub fleet_def: Option<Fleet>,
    /// Simulated network impairment of the messages this node receives (off in deployment).
    pub impairment: Impairment,
    /// `SCHED_FIFO` priority of the cycle thread (0: normal scheduling).
    pub rt_priority: i32,
    /// Also publish every topic as JSON under `mprd/<fleet>/json/…` (`--json-mirror`).
    pub json_mirror: bool,
    /// Where the master records its drives (`--data-dir`); `None` on a slave.
    pub data_dir: Option<std::path::PathBuf>,
    /// Where the drives' CAN traffic is logged in candump format (`--can-log`).
    pub can_log: Option<std::path::PathBuf>,
}

/// Errors that end a node.
#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    /// Zenoh refused a declaration.
    #[error("Zenoh: {0}")]
    Zenoh(String),
    /// The configuration is unusable.
    #[error("{0}")]
    Config(String),
}

fn zerr(e: zenoh::Error) -> NodeError {
    NodeError::Zenoh(e.to_string())
}

/// Forwards `event` to the actor without waiting; a full queue drops it with a rate-limited
/// warning.
fn post(events: &mpsc::Sender<Event>, warn: &RateLimited, event: Event) {
    if events.try_send(event).is_err() {
        warn.warn(|| "the node's event queue is full: an event was dropped".to_string());
    }
}

/// Declares a queryable on `key` whose queries go to the actor as `event` (without waiting; a
/// full queue drops them with a rate-limited warning).
async fn queryable(
    session: &zenoh::Session,
    key: String,
    events: &mpsc::Sender<Event>,
    share: Share,
    event: fn(zenoh::query::Query) -> Event,
) -> Result<zenoh::query::Queryable<()>, NodeError> {
    let tx = events.clone();
    session
        .declare_queryable(key)
        .callback(move |q| {
            share.post(&tx, event(q));
        })
        .await
        .map_err(zerr)
}

/// Queries of one kind that may wait for the actor at once (a flood of them from one peer is
/// dropped beyond this, and Zenoh answers the querier with its timeout).
const QUERIES_WAITING: usize = 16;
/// Liveliness changes that may wait for the actor at once.
const LIVELINESS_WAITING: usize = 64;

/// Runs a node until SIGTERM or SIGINT: then its drives are stopped and it returns.
pub async fn run(session: zenoh::Session, cfg: NodeConfig) -> Result<(), NodeError> {
    let fleet = cfg.fleet.clone();
    let robot = cfg.robot.clone();
    let fit: SharedClockFit = Arc::default();
    let time = Arc::new(match cfg.role {
        Role::Master => MasterTime::master(cfg.clock),
        Role::Slave => MasterTime::follower(cfg.clock, fit.clone()),
    });
    let fleet_def = cfg.fleet_def.map(Arc::new);
    let robots: Vec<String> =
        fleet_def.as_ref().map(|f| f.robots.iter().map(|r| r.name.clone()).collect()).unwrap_or_default();
    let _time_service = match cfg.role {
        Role::Master => Some(
            serve_time(
                &session,
                &fleet,
                &robots[1.min(robots.len())..],
                cfg.clock,
                Channel::new(cfg.impairment, 1),
                cfg.json_mirror,
            )
            .await
            .map_err(zerr)?,
        ),
        Role::Slave => None,
    };
    let follower = match cfg.role {
        Role::Slave => Some(tokio::spawn(follow_master(
            session.clone(),
            crate::clock::Follower {
                fleet: fleet.clone(),
                robot: robot.clone(),
                period: Duration::from_millis(100),
                json_mirror: cfg.json_mirror,
            },
            cfg.clock,
            fit,
            Channel::new(cfg.impairment, 2),
        ))),
        Role::Master => None,
    };

    // Memory locked and the cycle thread real-time, where permitted (one warning if not).
    let memory = if cfg.rt_priority > 0 { Some(crate::realtime::lock_memory()) } else { None };
    let memory_locked = matches!(memory, Some(Ok(())));
    let stall = match StallWatch::spawn() {
        Ok(w) => Some(w),
        Err(e) => {
            tracing::warn!("no stall watch (cannot start its thread: {e}); stalls go unreported");
            None
        }
    };
    let (outbox, publications) = outbox::Outbox::new();
    let master = cfg.role == Role::Master;
    let publisher_keys = outbox::PublisherKeys {
        xi: master.then(|| keys::xi(&fleet)),
        state: keys::state(&fleet, &robot),
        odom: master.then(|| keys::odom(&fleet)),
        lease: master.then(|| keys::teleop_lease(&fleet)),
        json_mirror: cfg.json_mirror,
    };
    let _publisher = outbox::spawn_publisher(session.clone(), publisher_keys, publications)
        .map_err(|e| NodeError::Config(format!("cannot start the publisher thread: {e}")))?;
    // Held to the end of `run`: dropped, it writes out the last frames (the drives' stop too).
    let can_log = match &cfg.can_log {
        Some(path) => Some(
            mprd_drive::can_log::CanLog::create(path, cfg.drive.channel())
                .map_err(|e| NodeError::Config(e.to_string()))?,
        ),
        None => None,
    };
    let (cycle_tx, cycle_rx) = mpsc::channel(EVENTS);
    let xi_lane = Arc::new(std::sync::atomic::AtomicUsize::new(cycle::FORMATION));
    let cycle = cycle::spawn(CycleConfig {
        robot: robot.clone(),
        model: cfg.model.clone(),
        drive: cfg.drive.clone(),
        can_log: can_log.as_ref().map(|l| l.tap()),
        time: time.clone(),
        master: cfg.role == Role::Master,
        rt_priority: cfg.rt_priority,
        stall,
        outbox: outbox.clone(),
        events: cycle_tx,
        xi_lane: xi_lane.clone(),
    })
    .map_err(|e| NodeError::Config(format!("cannot start the cycle thread: {e}")))?;
    if cfg.rt_priority > 0 {
        let mut refused = Vec::new();
        if let crate::realtime::Scheduling::Normal(why) = &cycle.scheduling {
            refused.push(why.clone());
        }
        if let Some(Err(why)) = &memory {
            refused.push(why.clone());
        }
        if !refused.is_empty() {
            tracing::warn!("{robot}: real-time set-up incomplete, running on: {}", refused.join("; "));
        }
    }
    let realtime = cycle.scheduling.describe(memory_locked);
    let drive_log = match (&cfg.data_dir, cfg.role) {
        (Some(dir), Role::Master) => Some(drive_log::DriveLog::create(dir).map_err(NodeError::Config)?),
        (None, Role::Master) => return Err(NodeError::Config("a master needs a data directory".into())),
        _ => None,
    };
    let inbox = cycle.inbox.clone();
    let (events_tx, events_rx) = mpsc::channel(EVENTS);
    let actor = NodeActor::new(
        ActorConfig {
            fleet: fleet.clone(),
            robot: robot.clone(),
            role: cfg.role,
            model: cfg.model,
            fleet_def: fleet_def.clone(),
            drive_log,
            realtime,
            outbox,
        },
        session.clone(),
        time,
        cycle,
        events_tx.clone(),
    );
    let actor = tokio::spawn(actor.run(events_rx, cycle_rx));
    let _token = session.liveliness().declare_token(keys::alive(&fleet, &robot)).await.map_err(zerr)?;

    let full = Arc::new(RateLimited::default());
    // Commands.
    let key = match cfg.role {
        Role::Master => keys::master_command(&fleet),
        Role::Slave => keys::node_command(&fleet, &robot),
    };
    let _commands =
        queryable(&session, key, &events_tx, Share::new("command queries", QUERIES_WAITING), Event::Command).await?;
    // Status (JSON) for tools such as zenohd's REST plugin and curl.
    let _status = queryable(
        &session,
        keys::status(&fleet, &robot),
        &events_tx,
        Share::new("status queries", QUERIES_WAITING),
        Event::StatusQuery,
    )
    .await?;

    // ξ_m (slaves): straight to the cycle thread.
    let xi_full = Arc::new(RateLimited::default());
    let _xi = if cfg.role == Role::Slave {
        let (inbox, warn) = (inbox.clone(), xi_full.clone());
        let channel = Channel::new(cfg.impairment, 3);
        Some(
            crate::session::subscribe_impaired(&session, keys::xi(&fleet), channel, move |w: XiWindow| {
                let n = w.commands.len();
                let own = cycle::own_commands(&w, xi_lane.load(std::sync::atomic::Ordering::SeqCst));
                for (i, &command) in own.iter().enumerate() {
                    if !cycle::forward(&inbox, Inbound::Xi { command, newest: i + 1 == n }) {
                        warn.warn(|| format!("the cycle thread's inbox is full: ξ_m of cycle {} dropped", command.k));
                    }
                }
            })
            .await
            .map_err(zerr)?,
        )
    } else {
        None
    };
    // Robot states and teleop inputs (master).
    let (_states, _teleop) = if cfg.role == Role::Master {
        let (tx, warn) = (events_tx.clone(), full.clone());
        let channel = Channel::new(cfg.impairment, 4);
        // A state speaks for the robot its key names (the key is what access control checks).
        let impostor = Arc::new(RateLimited::default());
        let known_states = robots.clone();
        let states = crate::session::subscribe_impaired_keyed(
            &session,
            keys::all_states(&fleet),
            channel,
            move |key: &str, s: RobotState| {
                if !known_states.contains(&s.robot) {
                    impostor.warn(|| format!("{key}: a state of robot '{}', not one of the fleet: dropped", s.robot));
                } else if keys::last_chunk(key) == s.robot {
                    post(&tx, &warn, Event::RobotState(Box::new(s)))
                } else {
                    impostor.warn(|| format!("{key}: a state in the name of robot '{}': dropped", s.robot));
                }
            },
        )
        .await
        .map_err(zerr)?;
        let (inbox, warn) = (inbox.clone(), xi_full.clone());
        let channel = Channel::new(cfg.impairment, 5);
        // The operator is the one its key names (on a secured fleet, the only one allowed to
        // put there); a key that names nobody valid is dropped.
        let unnamed = Arc::new(RateLimited::default());
        let teleop = crate::session::subscribe_impaired_keyed(
            &session,
            keys::all_teleop(&fleet),
            channel,
            move |key: &str, c: TeleopCommand| {
                let Some(operator) = lease::OperatorName::new(keys::last_chunk(key)) else {
                    unnamed.warn(|| format!("{key}: a teleop input under no valid operator name: dropped"));
                    return;
                };
                let from = lease::Holder { operator, session: c.session };
                if !cycle::forward(&inbox, Inbound::Teleop(from, c, std::time::Instant::now())) {
                    warn.warn(|| "the cycle thread's inbox is full: a teleop input dropped".to_string());
                }
            },
        )
        .await
        .map_err(zerr)?;
        (Some(states), Some(teleop))
    } else {
        (None, None)
    };
    // Drive data, the planned path and the fleet's description (master).
    let (_data, _plan, _description) = if cfg.role == Role::Master {
        (
            Some(
                queryable(&session, keys::data(&fleet), &events_tx, Share::new("data queries", 4), Event::DataQuery)
                    .await?,
            ),
            Some(
                queryable(&session, keys::plan(&fleet), &events_tx, Share::new("plan queries", 4), Event::PlanQuery)
                    .await?,
            ),
            Some(
                queryable(
                    &session,
                    keys::description(&fleet),
                    &events_tx,
                    Share::new("description queries", 4),
                    Event::DescriptionQuery,
                )
                .await?,
            ),
        )
    } else {
        (None, None, None)
    };
    // Liveliness of the fleet's nodes.
    // Only the fleet's robots are tracked (the master knows them; a slave, that the names are
    // names): a peer declaring thousands of tokens costs a look each, not a queued event each.
    let (tx, share, known) = (events_tx.clone(), Share::new("liveliness changes", LIVELINESS_WAITING), robots.clone());
    let stranger = Arc::new(RateLimited::default());
    let _alive = session
        .liveliness()
        .declare_subscriber(keys::all_alive(&fleet))
        .history(true)
        .callback(move |sample| {
            let name = keys::last_chunk(sample.key_expr().as_str());
            let in_fleet =
                if known.is_empty() { keys::check_robot(name).is_ok() } else { known.iter().any(|r| r == name) };
            if !in_fleet {
                stranger
                    .warn(|| format!("{}: a liveliness token of no robot of the fleet: ignored", sample.key_expr()));
                return;
            }
            let alive = sample.kind() != zenoh::sample::SampleKind::Delete;
            share.post(&tx, Event::Liveliness { robot: name.to_string(), alive });
        })
        .await
        .map_err(zerr)?;

    crate::cli::shutdown_signal().await;
    tracing::info!("{robot}: shutting down: stopping the drives");
    let _ = events_tx.send(Event::Shutdown).await;
    let _ = tokio::time::timeout(Duration::from_secs(5), actor).await;
    if let Some(f) = follower {
        f.abort();
    }
    Ok(())
}
