//! Drives as MCAP files in ROS 2 types (CDR messages, `ros2msg` schemas), so that Foxglove,
//! PlotJuggler, `ros2 bag` and the `mcap`/`rosbags` readers open them without mprd code.
//!
//! | channel | type | content |
//! |---|---|---|
//! | `/<fleet>/cmd` | `geometry_msgs/msg/TwistStamped` | ξ_m of every cycle, stamped with t_k |
//! | `/<fleet>/odom` | `nav_msgs/msg/Odometry` | the fused pose and twist of p0,m |
//! | `/<fleet>/plan` | `nav_msgs/msg/Path` | the planned path, once |
//! | `/<fleet>/<robot>/joint_states` | `sensor_msgs/msg/JointState` | actual β, ω per wheel |
//! | `/<fleet>/<robot>/joint_commands` | `sensor_msgs/msg/JointState` | set β, ω per wheel |
//! | `/tf` | `tf2_msgs/msg/TFMessage` | odom → p0,m and p0,m → each robot |
//!
//! Frames: `odom` (the drive's start frame Σ_I), `<fleet>` (p0,m, Σ_R,m) and `<fleet>/<robot>`
//! (Σ_R). Joints: `wheel<id>_steer` (β, rad) and `wheel<id>_drive` (ω, rad/s). Times: master
//! time. Messages are written as they come, in chunks of 1 MiB: memory stays bounded whatever
//! the length of the recording.

use super::cdr::CdrWriter;
use super::msgs::{self, RosType};
use anyhow::{anyhow, Context, Result};
use mprd_common::messages::{DriveData, WheelSample};
use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

/// The odometry frame.
pub const ODOM_FRAME: &str = "odom";

/// Joint names of one robot's wheels, and its two channels.
struct RobotChannels {
    names: Vec<String>,
    ids: Vec<u32>,
    states: u16,
    commands: u16,
    position: Vec<f64>,
    velocity: Vec<f64>,
}

/// An MCAP recording of one fleet.
pub struct DriveRecording<W: Write + Seek> {
    writer: mcap::Writer<W>,
    fleet: String,
    schemas: BTreeMap<&'static str, u16>,
    cmd: u16,
    odom: u16,
    plan: u16,
    tf: u16,
    robots: BTreeMap<String, RobotChannels>,
    cdr: CdrWriter,
    sequence: u32,
    messages: u64,
}

fn mcap_err(e: mcap::McapError) -> anyhow::Error {
    anyhow!("MCAP: {e}")
}

impl DriveRecording<BufWriter<std::fs::File>> {
    /// A recording of fleet `fleet` written to `path`.
    pub fn create(path: &Path, fleet: &str) -> Result<Self> {
        let file = std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        DriveRecording::new(BufWriter::new(file), fleet).with_context(|| format!("cannot write {}", path.display()))
    }
}

impl<W: Write + Seek> DriveRecording<W> {
    /// A recording of fleet `fleet` into `out`.
    pub fn new(out: W, fleet: &str) -> Result<Self> {
        let options = mcap::WriteOptions::new().compression(None).profile("ros2").library("mprd");
        let mut writer = options.create(out).map_err(mcap_err)?;
        let mut schemas = BTreeMap::new();
        for t in [RosType::TwistStamped, RosType::Odometry, RosType::Path, RosType::JointState, RosType::TfMessage] {
            let id = writer.add_schema(t.name(), "ros2msg", t.definition().as_bytes()).map_err(mcap_err)?;
            schemas.insert(t.name(), id);
        }
        let channel = |w: &mut mcap::Writer<W>, t: RosType, topic: String| -> Result<u16> {
            let schema = schemas.get(t.name()).copied().unwrap_or(0);
            w.add_channel(schema, &topic, "cdr", &BTreeMap::new()).map_err(mcap_err)
        };
        let cmd = channel(&mut writer, RosType::TwistStamped, format!("/{fleet}/cmd"))?;
        let odom = channel(&mut writer, RosType::Odometry, format!("/{fleet}/odom"))?;
        let plan = channel(&mut writer, RosType::Path, format!("/{fleet}/plan"))?;
        let tf = channel(&mut writer, RosType::TfMessage, "/tf".to_string())?;
        Ok(DriveRecording {
            writer,
            fleet: fleet.to_string(),
            schemas,
            cmd,
            odom,
            plan,
            tf,
            robots: BTreeMap::new(),
            cdr: CdrWriter::new(),
            sequence: 0,
            messages: 0,
        })
    }

    fn put(&mut self, channel_id: u16, t_us: u64) -> Result<()> {
        self.sequence = self.sequence.wrapping_add(1);
        let ns = t_us.saturating_mul(1000);
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time: ns, publish_time: ns };
        self.writer.write_to_known_channel(&header, self.cdr.bytes()).map_err(mcap_err)?;
        self.messages += 1;
        Ok(())
    }

    /// ξ_m of one cycle [ẋ m/s, ẏ m/s, θ̇ rad/s] at p0,m, stamped with its execution time.
    pub fn command(&mut self, t_us: u64, xi: [f64; 3]) -> Result<()> {
        msgs::write_twist_stamped(&mut self.cdr, t_us, &self.fleet, xi);
        self.put(self.cmd, t_us)
    }

    /// The fused odometry of one cycle (pose in `odom`, twist in Σ_R,m) and the transforms
    /// odom → p0,m → every robot (poses in Σ_R,m).
    pub fn odometry(
        &mut self,
        t_us: u64,
        pose: [f64; 3],
        twist: [f64; 3],
        robots: &[(String, [f64; 3])],
    ) -> Result<()> {
        msgs::write_odometry(&mut self.cdr, t_us, ODOM_FRAME, &self.fleet, pose, twist);
        self.put(self.odom, t_us)?;
        msgs::write_formation_tf(&mut self.cdr, t_us, ODOM_FRAME, &self.fleet, pose, robots);
        self.put(self.tf, t_us)
    }

    /// The planned path of p0,m (poses in `odom`), once.
    pub fn plan(&mut self, t_us: u64, poses: &[[f64; 3]]) -> Result<()> {
        msgs::write_path(&mut self.cdr, t_us, ODOM_FRAME, poses);
        self.put(self.plan, t_us)
    }

    /// One robot's wheels in one cycle: actual values on `joint_states`, set values on
    /// `joint_commands`.
    pub fn wheels(&mut self, robot: &str, t_us: u64, wheels: &[WheelSample]) -> Result<()> {
        let ids: Vec<u32> = wheels.iter().map(|w| w.id).collect();
        if self.robots.get(robot).is_none_or(|r| r.ids != ids) {
            let schema = self.schemas.get(RosType::JointState.name()).copied().unwrap_or(0);
            let fleet = &self.fleet;
            let states = self
                .writer
                .add_channel(schema, &format!("/{fleet}/{robot}/joint_states"), "cdr", &BTreeMap::new())
                .map_err(mcap_err)?;
            let commands = self
                .writer
                .add_channel(schema, &format!("/{fleet}/{robot}/joint_commands"), "cdr", &BTreeMap::new())
                .map_err(mcap_err)?;
            let names =
                ids.iter().flat_map(|id| [format!("wheel{id}_steer"), format!("wheel{id}_drive")]).collect::<Vec<_>>();
            let n = names.len();
            self.robots.insert(
                robot.to_string(),
                RobotChannels {
                    names,
                    ids,
                    states,
                    commands,
                    position: Vec::with_capacity(n),
                    velocity: Vec::with_capacity(n),
                },
            );
        }
        // Steering joints have a position (β) and no speed reported; drive joints a speed (ω)
        // and no position (NaN, as sensor_msgs allows for unknown values).
        for set in [false, true] {
            let Some(r) = self.robots.get_mut(robot) else { return Ok(()) };
            r.position.clear();
            r.velocity.clear();
            for w in wheels {
                let (beta, omega) = if set { (w.beta_set, w.omega_set) } else { (w.beta_actual, w.omega_actual) };
                r.position.extend([beta, f64::NAN]);
                r.velocity.extend([f64::NAN, omega]);
            }
            msgs::write_joint_state(&mut self.cdr, t_us, &r.names, &r.position, &r.velocity);
            let channel = if set { r.commands } else { r.states };
            self.put(channel, t_us)?;
        }
        Ok(())
    }

    /// Writes out what is buffered (the file is readable up to here).
    pub fn flush(&mut self) -> Result<()> {
        self.writer.flush().map_err(mcap_err)
    }

    /// Finishes the file (summary and footer).
    pub fn finish(mut self) -> Result<u64> {
        self.writer.finish().map_err(mcap_err)?;
        Ok(self.messages)
    }
}

/// Writes a recorded drive as MCAP: the plan once, then every cycle's ξ_m, odometry,
/// transforms and every robot's wheels, in cycle order (one `cmd` per row of `drive.csv`'s
/// cycles). Returns the number of messages.
pub fn write_drive(
    path: &Path,
    fleet: &mprd_common::fleet::Fleet,
    data: &DriveData,
    planned: &[[f64; 3]],
) -> Result<u64> {
    let mut rec = DriveRecording::create(path, &fleet.name)?;
    let robots: Vec<(String, [f64; 3])> =
        fleet.robots.iter().map(|r| (r.name.clone(), [r.pose.x, r.pose.y, r.pose.theta])).collect();
    let mut records: Vec<_> = data.cycles.iter().collect();
    records.sort_by_key(|r| r.k);
    let first = records.first().map_or(0, |r| r.t_us);
    rec.plan(first, planned)?;
    for r in records {
        rec.command(r.t_us, r.xi_m)?;
        rec.odometry(r.t_us, r.pose, r.twist, &robots)?;
        for s in &r.robots {
            rec.wheels(&s.robot, r.t_us, &s.wheels)?;
        }
    }
    rec.finish()
}

/// Options of `mprd-host record`.
#[derive(Debug, Clone, clap::Args)]
pub struct RecordArgs {
    #[command(flatten)]
    pub fleet: crate::fleet_cmd::FleetArgs,
    /// The MCAP file to write.
    #[arg(long, value_name = "FILE.mcap")]
    pub out: std::path::PathBuf,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    pub seconds: Option<f64>,
}

/// Samples queued between the Zenoh callbacks and the writer at most; beyond, samples are
/// dropped (and counted) rather than memory grown.
const LIVE_QUEUE: usize = 4096;

/// What the live recorder receives.
enum Live {
    Xi(mprd_common::messages::XiWindow),
    State(mprd_common::messages::RobotState),
    Odom(mprd_common::messages::FormationOdometry),
}

/// Records a running fleet from its Zenoh topics (ξ_m windows, robot states, the master's
/// odometry; the plan from the master's `plan` queryable) into an MCAP file, streaming to disk.
pub async fn record_live(args: &RecordArgs) -> Result<()> {
    use mprd_common::messages::{FormationOdometry, PlannedPath, RobotState, XiWindow};
    use mprd_node::{keys, session, wire};
    if args.seconds.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        anyhow::bail!("--seconds must be a positive number");
    }
    let s = args.fleet.open().await?;
    let fleet = args.fleet.fleet.clone();
    let mut rec = DriveRecording::create(&args.out, &fleet)?;
    let (tx, mut rx) = tokio::sync::mpsc::channel::<Live>(LIVE_QUEUE);
    let dropped = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
    let forward = |tx: tokio::sync::mpsc::Sender<Live>, dropped: std::sync::Arc<std::sync::atomic::AtomicU64>| {
        move |live: Live| {
            if tx.try_send(live).is_err() {
                dropped.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            }
        }
    };
    let f = forward(tx.clone(), dropped.clone());
    let _xi = session::subscribe(&s, keys::xi(&fleet), move |w: XiWindow| f(Live::Xi(w)))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let f = forward(tx.clone(), dropped.clone());
    let _states = session::subscribe(&s, keys::all_states(&fleet), move |st: RobotState| f(Live::State(st)))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let f = forward(tx, dropped.clone());
    let _odom = session::subscribe(&s, keys::odom(&fleet), move |o: FormationOdometry| f(Live::Odom(o)))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    progress!("mprd-host record: fleet '{fleet}' → {}", args.out.display());
    let deadline = args.seconds.map(|v| tokio::time::Instant::now() + std::time::Duration::from_secs_f64(v));
    let mut newest_k: Option<u64> = None;
    let mut plan_written = false;
    let mut plan_asked = tokio::time::Instant::now() - std::time::Duration::from_secs(10);
    let mut flushed = tokio::time::Instant::now();
    let stop = super::interrupted();
    tokio::pin!(stop);
    let outcome: Result<()> = loop {
        if !plan_written && plan_asked.elapsed() >= std::time::Duration::from_secs(2) {
            plan_asked = tokio::time::Instant::now();
            if let Ok(replies) = s.get(keys::plan(&fleet)).timeout(std::time::Duration::from_secs(1)).await {
                if let Ok(reply) = replies.recv_async().await {
                    if let Ok(sample) = reply.result() {
                        match wire::decode::<PlannedPath>(&sample.payload().to_bytes(), sample.key_expr().as_str()) {
                            Ok(p) if !p.poses.is_empty() => {
                                if let Err(e) = rec.plan(mprd_node::clock::true_now_us() as u64, &p.poses) {
                                    break Err(e);
                                }
                                plan_written = true;
                            }
                            Ok(_) => {}
                            Err(e) => tracing::warn!("{e}"),
                        }
                    }
                }
            }
        }
        let until_end = async {
            match deadline {
                Some(d) => tokio::time::sleep_until(d).await,
                None => std::future::pending().await,
            }
        };
        let live = tokio::select! {
            _ = &mut stop => break Ok(()),
            _ = until_end => break Ok(()),
            _ = tokio::time::sleep(std::time::Duration::from_millis(500)) => None,
            l = rx.recv() => l,
        };
        let written = match live {
            None => Ok(()),
            Some(Live::Xi(w)) => {
                // Each command arrives in `lookahead` windows: record it once, when first seen; a
                // window far before the newest starts a new drive.
                if let (Some(first), Some(n)) = (w.commands.first(), newest_k) {
                    if first.k + 64 < n {
                        newest_k = None;
                    }
                }
                let mut r = Ok(());
                for c in &w.commands {
                    if newest_k.is_none_or(|n| c.k > n) {
                        newest_k = Some(c.k);
                        r = r.and(rec.command(c.t_us, c.xi));
                    }
                }
                r
            }
            Some(Live::State(st)) => rec.wheels(&st.robot, st.t_us, &st.wheels),
            Some(Live::Odom(o)) => rec.odometry(o.t_us, o.pose, o.twist, &o.robots),
        };
        if let Err(e) = written {
            break Err(e);
        }
        if flushed.elapsed() >= std::time::Duration::from_secs(1) {
            flushed = tokio::time::Instant::now();
            if let Err(e) = rec.flush() {
                break Err(e);
            }
        }
    };
    let _ = s.close().await;
    let n = rec.finish()?;
    let lost = dropped.load(std::sync::atomic::Ordering::Relaxed);
    progress!(
        "mprd-host record: {n} messages written to {}{}",
        args.out.display(),
        if lost > 0 { format!(" ({lost} samples dropped: the disk did not keep up)") } else { String::new() }
    );
    outcome
}
