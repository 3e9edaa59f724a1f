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
//! - `mprd/<fleet>/odom` → `<ns>/odom` (`nav_msgs/msg/Odometry`, frame `odom`, child the base
//!   frame) and `/tf` (odom → base frame → `<base>/<robot>` for every robot).

use super::cdr::CdrWriter;
use super::msgs::{self, RosType};
use crate::fleet_cmd::FleetArgs;
use anyhow::{anyhow, bail, Result};
use mprd_common::messages::{FormationOdometry, TeleopCommand};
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
    /// The formation's frame (p0,m), the child frame of the odometry.
    #[arg(long, default_value = "base_link")]
    pub base_frame: String,
    /// Rate (Hz) at which the newest cmd_vel is passed on.
    #[arg(long, default_value_t = 20.0)]
    pub rate_hz: f64,
    /// How long (ms) a cmd_vel is passed on after it arrived.
    #[arg(long, default_value_t = 500)]
    pub hold_ms: u64,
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
    async fn declare(session: &zenoh::Session, key: String, token: &str) -> Result<Self> {
        let publisher = session
            .declare_publisher(key.clone())
            .encoding(zenoh::bytes::Encoding::APPLICATION_CDR)
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .await
            .map_err(|e| anyhow!("cannot publish on {key}: {e}"))?;
        Ok(RosPublisher { publisher, gid: gid_of(token), sequence: 0 })
    }

    async fn put(&mut self, cdr: &[u8]) {
        self.sequence += 1;
        let now_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos().min(i64::MAX as u128) as i64);
        let mut attachment = Vec::with_capacity(33);
        attachment.extend_from_slice(&self.sequence.to_le_bytes());
        attachment.extend_from_slice(&now_ns.to_le_bytes());
        attachment.push(16);
        attachment.extend_from_slice(&self.gid);
        let _ = self.publisher.put(cdr.to_vec()).attachment(attachment).await;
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

/// Runs the bridge until Ctrl-C (or `--seconds`).
pub async fn run(args: &Ros2Args) -> Result<()> {
    check_name("--namespace", &args.namespace, true)?;
    check_name("--node-name", &args.node_name, false)?;
    check_name("--base-frame", &args.base_frame, false)?;
    if !(args.rate_hz.is_finite() && (1.0..=200.0).contains(&args.rate_hz)) {
        bail!("--rate-hz {} must be within 1 … 200", args.rate_hz);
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
    let (cmd_vel, odom, tf) = (qualified(&ns, "cmd_vel"), qualified(&ns, "odom"), "/tf".to_string());
    let odom_token = graph.entity_token(2, "MP", &odom, RosType::Odometry, 10);
    let tf_token = graph.entity_token(3, "MP", &tf, RosType::TfMessage, 100);
    let liveliness = session.liveliness();
    let mut tokens = Vec::new();
    for t in [
        graph.node_token(),
        graph.entity_token(1, "MS", &cmd_vel, RosType::Twist, 10),
        odom_token.clone(),
        tf_token.clone(),
    ] {
        tokens.push(liveliness.declare_token(t.clone()).await.map_err(|e| anyhow!("cannot declare {t}: {e}"))?);
    }
    let mut odom_pub =
        RosPublisher::declare(&session, topic_key(args.domain, &odom, RosType::Odometry), &odom_token).await?;
    let mut tf_pub =
        RosPublisher::declare(&session, topic_key(args.domain, &tf, RosType::TfMessage), &tf_token).await?;
    // Any type hash: a distribution that hashes differently (or not at all) still drives.
    let cmd_key = format!("{}/{}/{}/*", args.domain, cmd_vel.trim_start_matches('/'), RosType::Twist.dds_name());
    let twists =
        session.declare_subscriber(cmd_key.clone()).await.map_err(|e| anyhow!("cannot subscribe to {cmd_key}: {e}"))?;
    let odometry = session
        .declare_subscriber(keys::odom(&fleet))
        .await
        .map_err(|e| anyhow!("cannot subscribe to the odometry: {e}"))?;
    let operator = args.fleet.operator()?;
    let teleop = session
        .declare_publisher(keys::teleop(&fleet, &operator))
        .encoding(wire::encoding::<TeleopCommand>())
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .await
        .map_err(|e| anyhow!("cannot publish teleop inputs: {e}"))?;
    eprintln!(
        "mprd-host ros2: node {}/{} on domain {}: {cmd_vel} → fleet '{fleet}' as operator '{operator}', fleet → {odom} and /tf",
        graph.namespace, graph.node, args.domain
    );
    let session_id = crate::teleop::operator_session_id();
    let (mut seq, mut newest): (u64, Option<([f64; 3], Instant)>) = (0, None);
    let hold = Duration::from_millis(args.hold_ms);
    let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / args.rate_hz));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let deadline = args.seconds.map(|s| tokio::time::Instant::now() + Duration::from_secs_f64(s.max(0.0)));
    let mut cdr = CdrWriter::new();
    let mut warned = false;
    let stop = super::interrupted();
    tokio::pin!(stop);
    let send = |xi: [f64; 3], end: bool, seq: &mut u64| {
        *seq += 1;
        let sent_us = mprd_node::clock::true_now_us();
        let c = TeleopCommand { session: session_id, seq: *seq, sent_us, xi, end, take_over: false };
        wire::encode(&c).ok()
    };
    loop {
        let until_end = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(d).await,
                None => std::future::pending().await,
            }
        };
        tokio::select! {
            _ = &mut stop => break,
            _ = until_end => break,
            s = twists.recv_async() => {
                let Ok(s) = s else { break };
                match msgs::read_twist(&s.payload().to_bytes()) {
                    Ok(xi) if xi.iter().all(|v| v.is_finite()) => {
                        newest = Some((xi, Instant::now()));
                        if let Some(bytes) = send(xi, false, &mut seq) {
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
                        if let Some(bytes) = send(xi, false, &mut seq) {
                            let _ = teleop.put(bytes).await;
                        }
                    } else {
                        newest = None;
                    }
                }
            }
            s = odometry.recv_async() => {
                let Ok(s) = s else { break };
                let Ok(o) = wire::decode::<FormationOdometry>(&s.payload().to_bytes(), s.key_expr().as_str()) else { continue };
                msgs::write_odometry(&mut cdr, o.t_us, super::topics::ODOM_FRAME, &args.base_frame, o.pose, o.twist);
                odom_pub.put(cdr.bytes()).await;
                msgs::write_formation_tf(&mut cdr, o.t_us, super::topics::ODOM_FRAME, &args.base_frame, o.pose, &o.robots);
                tf_pub.put(cdr.bytes()).await;
            }
        }
    }
    // The operator is gone: end the drive (the master brakes to a stop first).
    if let Some(bytes) = send([0.0; 3], true, &mut seq) {
        for _ in 0..5 {
            let _ = teleop.put(bytes.clone()).await;
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
    drop(tokens);
    let _ = session.close().await;
    eprintln!("mprd-host ros2: ended");
    Ok(())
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
