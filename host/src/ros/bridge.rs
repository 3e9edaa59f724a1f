//! `mprd-host ros2`: a ROS 2 node without ROS 2. It speaks rmw_zenoh's protocol on the same
//! Zenoh network as the fleet: data on `<domain>/<topic>/<dds type>/<RIHS01 hash>` in CDR with
//! rmw_zenoh's attachment (sequence number, source time stamp, GID), and liveliness tokens under
//! `@ros2_lv/…` for the node and each of its publishers and subscriptions, so that
//! `ros2 topic list`, `ros2 node list` and any ROS 2 node see it.
//!
//! - `<ns>/cmd_vel` (`geometry_msgs/msg/Twist`, any type hash) → teleop inputs of the fleet
//!   (`mprd/<fleet>/teleop`): linear.x, linear.y, angular.z are ξ_m at p0,m in Σ_R,m. The
//!   master applies the same limits, dead man's timeout and B_m check as for `mprd-host
//!   teleop`. The newest input is repeated at `--rate-hz` for `--hold-ms`, then no longer, so
//!   the master brakes when the ROS 2 publisher stops. Ctrl-C ends the drive.
//! - the fleet's data → the recording's topics under `<ns>` (`odom`, `cmd`, `plan`,
//!   `<robot>/joint_states`, …) and `/tf`, `/tf_static`, `/diagnostics` ([`super::topics`]).
//! - services `<ns>/settings`, `init`, `reference`, `align`, `start`, `stop`
//!   (`std_srvs/srv/Trigger`, [`super::services`]) → the operator's commands.

use super::msgs::{self, RosType};
use super::topics::{FleetTopics, Frames, Sink};
use crate::fleet_cmd::FleetArgs;
use anyhow::{anyhow, bail, Result};
use mprd_common::messages::TeleopCommand;
use mprd_node::{keys, wire};
use std::time::{Duration, Instant};

/// Options of `mprd-host ros2`.
#[derive(Debug, Clone, clap::Args)]
pub struct Ros2Args {
    #[command(flatten)]
    pub fleet: FleetArgs,
    /// ROS domain id (`ROS_DOMAIN_ID`).
    #[arg(long, default_value_t = 0, value_parser = clap::value_parser!(u32).range(0..=232))]
    pub domain: u32,
    /// Namespace of the topics (`cmd_vel`, `odom`), e.g. `trio` for /trio/cmd_vel.
    #[arg(long, default_value = "")]
    pub namespace: String,
    /// The ROS 2 node's name.
    #[arg(long, default_value = "mprd_bridge")]
    pub node_name: String,
    /// Prefix of every frame name (e.g. `trio/` for several fleets): frames `<prefix>odom`,
    /// `<prefix>base_link` (p0,m), `<prefix><robot>/base_link`, as in the MCAP and the view.
    #[arg(long, default_value = "")]
    pub frame_prefix: String,
    /// Rate (Hz) at which the newest cmd_vel is passed on.
    #[arg(long, default_value_t = 20.0)]
    pub rate_hz: f64,
    /// How long (ms) a cmd_vel is passed on after it arrived.
    #[arg(long, default_value_t = 500)]
    pub hold_ms: u64,
    /// The settings file the `settings` service saves on the fleet (TOML, as `mprd-host
    /// settings`).
    #[arg(long, value_name = "FILE")]
    pub settings: Option<std::path::PathBuf>,
    /// End after this many seconds (default: run until Ctrl-C), ending the drive.
    #[arg(long)]
    pub seconds: Option<f64>,
}

/// Whether `name` can be a ROS 2 name token sequence (letters, digits, `_`, separated by `/`).
fn check_name(what: &str, name: &str, may_be_empty: bool) -> Result<()> {
    let ok = name.split('/').filter(|t| !t.is_empty()).all(|t| {
        t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') && !t.starts_with(|c: char| c.is_ascii_digit())
    });
    if !ok || (!may_be_empty && name.trim_matches('/').is_empty()) {
        bail!("{what} '{name}' is not a ROS 2 name (letters, digits and _, separated by /)");
    }
    Ok(())
}

/// A fully qualified topic name: `/<ns>/<topic>` (or `/<topic>`).
pub fn qualified(namespace: &str, topic: &str) -> String {
    let ns = namespace.trim_matches('/');
    if ns.is_empty() {
        format!("/{topic}")
    } else {
        format!("/{ns}/{topic}")
    }
}

/// rmw_zenoh's data key of topic `fqn` (`/a/b`) carrying `ty`:
/// `<domain>/a/b/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>`.
pub fn topic_key(domain: u32, fqn: &str, ty: RosType) -> String {
    format!("{domain}/{}/{}/{}", fqn.trim_start_matches('/'), ty.dds_name(), ty.hash())
}

/// A name with `/` replaced by `%`, as in rmw_zenoh's liveliness tokens (`%` when empty).
fn mangle(name: &str) -> String {
    if name.is_empty() {
        "%".to_string()
    } else {
        name.replace('/', "%")
    }
}

/// The identity of the bridge's ROS 2 node in the graph.
#[derive(Debug, Clone)]
struct Graph {
    domain: u32,
    zid: String,
    namespace: String,
    node: String,
}

impl Graph {
    fn node_token(&self) -> String {
        format!("@ros2_lv/{}/{}/0/0/NN/%/{}/{}", self.domain, self.zid, mangle(&self.namespace), self.node)
    }

    /// The token of service server `id` on service `fqn` (a `std_srvs/srv/Trigger`).
    fn service_token(&self, id: u32, fqn: &str) -> String {
        format!(
            "@ros2_lv/{}/{}/0/{id}/SS/%/{}/{}/{}/{}/{}/::,10:,:,:,,",
            self.domain,
            self.zid,
            mangle(&self.namespace),
            self.node,
            mangle(fqn),
            super::services::TRIGGER_DDS,
            super::services::TRIGGER_HASH
        )
    }

    /// The token of entity `id` (`MP` publisher, `MS` subscription) on topic `fqn`; `qos` in
    /// rmw_zenoh's form (reliable, volatile, keep last `depth`).
    fn entity_token(&self, id: u32, kind: &str, fqn: &str, ty: RosType, depth: u32) -> String {
        format!(
            "@ros2_lv/{}/{}/0/{id}/{kind}/%/{}/{}/{}/{}/{}/::,{depth}:,:,:,,",
            self.domain,
            self.zid,
            mangle(&self.namespace),
            self.node,
            mangle(fqn),
            ty.dds_name(),
            ty.hash()
        )
    }
}

/// A publisher with rmw_zenoh's attachment: sequence number (from 1), source time stamp (ns
/// since the Unix epoch), and the publisher's GID, as zenoh-ext serializes them (two i64 LE, the
/// GID's length 16 as LEB128, the GID).
struct RosPublisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    gid: [u8; 16],
    sequence: i64,
}

impl RosPublisher {
    fn put(&mut self, cdr: &[u8]) {
        use zenoh::Wait;
        self.sequence += 1;
        let attachment = super::services::attachment(self.sequence, super::services::now_ns(), &self.gid);
        let _ = self.publisher.put(cdr.to_vec()).attachment(attachment).wait();
    }
}

/// A 16-byte id of an entity from its liveliness token (FNV-1a, two lanes): stable and unique
/// enough to tell publishers apart.
fn gid_of(token: &str) -> [u8; 16] {
    let lane = |seed: u64| token.bytes().fold(seed, |h, b| (h ^ b as u64).wrapping_mul(0x0000_0100_0000_01b3));
    let (a, b) = (lane(0xcbf2_9ce4_8422_2325), lane(0x8422_2325_cbf2_9ce4));
    let mut gid = [0u8; 16];
    gid[..8].copy_from_slice(&a.to_le_bytes());
    gid[8..].copy_from_slice(&b.to_le_bytes());
    gid
}

/// The [`Sink`] of the bridge: each channel a ROS 2 publisher (rmw_zenoh's key, attachment and
/// liveliness token), declared when the converter first needs it. Latched channels (the plan,
/// URDFs, `/tf_static`) are published again every [`LATCH_REPEAT`]: the bridge advertises them
/// volatile, as it keeps no history for late subscribers to query.
struct Ros2Sink {
    session: zenoh::Session,
    graph: Graph,
    publishers: Vec<Ros2Channel>,
    tokens: Vec<zenoh::liveliness::LivelinessToken>,
    /// The next entity id (1 is the cmd_vel subscription).
    next_id: u32,
}

struct Ros2Channel {
    topic: String,
    publisher: RosPublisher,
    latched: Option<Vec<u8>>,
}

/// How often a latched channel's last message is published again.
const LATCH_REPEAT: Duration = Duration::from_secs(2);

impl Sink for Ros2Sink {
    fn channel(&mut self, topic: &str, ty: RosType, latched: bool) -> Result<u16> {
        use zenoh::Wait;
        if let Some(i) = self.publishers.iter().position(|p| p.topic == topic) {
            return Ok(i as u16);
        }
        self.next_id += 1;
        let token = self.graph.entity_token(self.next_id, "MP", topic, ty, if latched { 1 } else { 10 });
        let key = topic_key(self.graph.domain, topic, ty);
        self.tokens.push(
            self.session
                .liveliness()
                .declare_token(token.clone())
                .wait()
                .map_err(|e| anyhow!("cannot declare {token}: {e}"))?,
        );
        let publisher = self
            .session
            .declare_publisher(key.clone())
            .encoding(zenoh::bytes::Encoding::APPLICATION_CDR)
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .wait()
            .map_err(|e| anyhow!("cannot publish on {key}: {e}"))?;
        self.publishers.push(Ros2Channel {
            topic: topic.to_string(),
            publisher: RosPublisher { publisher, gid: gid_of(&token), sequence: 0 },
            latched: latched.then(Vec::new),
        });
        Ok(self.publishers.len() as u16 - 1)
    }

    fn message(&mut self, channel: u16, _t_us: u64, cdr: &[u8]) -> Result<()> {
        if let Some(c) = self.publishers.get_mut(channel as usize) {
            c.publisher.put(cdr);
            if let Some(last) = c.latched.as_mut() {
                last.clear();
                last.extend_from_slice(cdr);
            }
        }
        Ok(())
    }
}

impl Ros2Sink {
    /// Publishes every latched channel's last message again.
    fn repeat_latched(&mut self) {
        for c in &mut self.publishers {
            if let Some(last) = c.latched.as_ref().filter(|l| !l.is_empty()) {
                let last = last.clone();
                c.publisher.put(&last);
            }
        }
    }
}

/// Runs the bridge until Ctrl-C (or `--seconds`).
pub async fn run(args: &Ros2Args) -> Result<()> {
    check_name("--namespace", &args.namespace, true)?;
    check_name("--node-name", &args.node_name, false)?;
    let frames = Frames::new(&args.frame_prefix).map_err(|e| anyhow!(e))?;
    if !(args.rate_hz.is_finite() && (1.0..=200.0).contains(&args.rate_hz)) {
        bail!("--rate-hz {} must be within 1 … 200", args.rate_hz);
    }
    if args.seconds.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        bail!("--seconds must be a positive number of seconds");
    }
    let session = args.fleet.open().await?;
    let fleet = args.fleet.fleet.clone();
    let ns = args.namespace.trim_matches('/').to_string();
    let graph = Graph {
        domain: args.domain,
        zid: session.zid().to_string(),
        namespace: if ns.is_empty() { String::new() } else { format!("/{ns}") },
        node: args.node_name.clone(),
    };
    let cmd_vel = qualified(&ns, "cmd_vel");
    let liveliness = session.liveliness();
    let mut tokens = Vec::new();
    for t in [graph.node_token(), graph.entity_token(1, "MS", &cmd_vel, RosType::Twist, 10)] {
        tokens.push(liveliness.declare_token(t.clone()).await.map_err(|e| anyhow!("cannot declare {t}: {e}"))?);
    }
    // Any type hash: a distribution that hashes differently (or not at all) still drives.
    let cmd_key = format!("{}/{}/{}/*", args.domain, cmd_vel.trim_start_matches('/'), RosType::Twist.dds_name());
    let twists =
        session.declare_subscriber(cmd_key.clone()).await.map_err(|e| anyhow!("cannot subscribe to {cmd_key}: {e}"))?;
    let operator = args.fleet.operator()?;
    let teleop = session
        .declare_publisher(keys::teleop(&fleet, &operator))
        .encoding(wire::encoding::<TeleopCommand>())
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .await
        .map_err(|e| anyhow!("cannot publish teleop inputs: {e}"))?;
    let root = graph.namespace.clone();
    if let Some(file) = &args.settings {
        // Refused now rather than at the first call.
        crate::settings_file::load_settings(file)?;
    }
    let service_graph = graph.clone();
    let _services = super::services::serve(&session, args.domain, &root, &fleet, args.settings.clone(), |id, s| {
        service_graph.service_token(id, s)
    })
    .await?;
    let sink = Ros2Sink { session: session.clone(), graph, publishers: Vec::new(), tokens: Vec::new(), next_id: 1 };
    let mut topics = FleetTopics::with_root(sink, &fleet, frames, &root)?;
    let mut live = super::live::LiveFleet::on(session.clone(), &fleet).await?;
    eprintln!(
        "mprd-host ros2: node {root}/{} on domain {}: {cmd_vel} → fleet '{fleet}' as operator '{operator}', \
         fleet → {root}/odom, {root}/<robot>/joint_states, /tf, /tf_static, /diagnostics; \
         services {root}/settings, init, reference, align, start, stop (std_srvs/srv/Trigger)",
        args.node_name, args.domain
    );
    // cmd_vel → teleop inputs, on a task of its own beside the fleet's data.
    let (rate_hz, hold) = (args.rate_hz, Duration::from_millis(args.hold_ms));
    let session_id = crate::teleop::operator_session_id();
    let seq = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let input = move |xi: [f64; 3], end: bool, seq: &std::sync::atomic::AtomicU64| {
        let seq = seq.fetch_add(1, std::sync::atomic::Ordering::Relaxed) + 1;
        let sent_us = mprd_node::clock::true_now_us();
        wire::encode(&TeleopCommand { session: session_id, seq, sent_us, xi, end, take_over: false }).ok()
    };
    let teleop = std::sync::Arc::new(teleop);
    let (task_seq, task_teleop) = (seq.clone(), teleop.clone());
    let drive = tokio::spawn(async move {
        let (seq, teleop) = (task_seq, task_teleop);
        let mut newest: Option<([f64; 3], Instant)> = None;
        let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / rate_hz));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut warned = false;
        loop {
            tokio::select! {
                s = twists.recv_async() => {
                    let Ok(s) = s else { break };
                    match msgs::read_twist(&s.payload().to_bytes()) {
                        Ok(xi) if xi.iter().all(|v| v.is_finite()) => {
                            newest = Some((xi, Instant::now()));
                            if let Some(bytes) = input(xi, false, &seq) {
                                let _ = teleop.put(bytes).await;
                            }
                        }
                        Ok(xi) => tracing::warn!("{}: a Twist with non-finite values {xi:?}: ignored", s.key_expr()),
                        Err(e) if !warned => {
                            warned = true;
                            eprintln!("mprd-host ros2: {}: not a geometry_msgs/msg/Twist: {e}", s.key_expr());
                        }
                        Err(_) => {}
                    }
                }
                _ = tick.tick() => {
                    if let Some((xi, at)) = newest {
                        if at.elapsed() <= hold {
                            if let Some(bytes) = input(xi, false, &seq) {
                                let _ = teleop.put(bytes).await;
                            }
                        } else {
                            newest = None;
                        }
                    }
                }
            }
        }
    });
    let deadline = args.seconds.map(|s| tokio::time::Instant::now() + Duration::from_secs_f64(s));
    let mut repeated = Instant::now();
    let outcome = live
        .run(&mut topics, deadline, |t| {
            if repeated.elapsed() >= LATCH_REPEAT {
                repeated = Instant::now();
                t.sink_mut().repeat_latched();
            }
            Ok(())
        })
        .await;
    drive.abort();
    let _ = drive.await;
    // The operator is gone: end the drive (the master brakes to a stop first).
    if let Some(bytes) = input([0.0; 3], true, &seq) {
        for _ in 0..5 {
            let _ = teleop.put(bytes.clone()).await;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    let _ = live.close().await;
    drop(topics);
    drop(tokens);
    let _ = session.close().await;
    eprintln!("mprd-host ros2: ended");
    outcome
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_and_tokens_follow_rmw_zenoh() {
        assert_eq!(
            topic_key(0, &qualified("", "cmd_vel"), RosType::Twist),
            "0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
        );
        assert_eq!(qualified("/trio/", "odom"), "/trio/odom");
        let g = Graph { domain: 7, zid: "abc".into(), namespace: "/trio".into(), node: "mprd_bridge".into() };
        assert_eq!(g.node_token(), "@ros2_lv/7/abc/0/0/NN/%/%trio/mprd_bridge");
        let t = g.entity_token(2, "MP", "/trio/odom", RosType::Odometry, 10);
        assert!(t.starts_with(
            "@ros2_lv/7/abc/0/2/MP/%/%trio/mprd_bridge/%trio%odom/nav_msgs::msg::dds_::Odometry_/RIHS01_"
        ));
        assert!(t.ends_with("/::,10:,:,:,,"), "{t}");
        assert_ne!(gid_of("a"), gid_of("b"));
        assert!(check_name("--namespace", "trio/a_1", true).is_ok());
        assert!(check_name("--namespace", "", true).is_ok());
        assert!(check_name("--node-name", "", false).is_err());
        assert!(check_name("--namespace", "a b", true).is_err());
    }
}
