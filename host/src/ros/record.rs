//! Drives as MCAP files in ROS 2 types (CDR messages, `ros2msg` schemas), so that Foxglove,
//! PlotJuggler, `ros2 bag` and the `mcap`/`rosbags` readers open them without mprd code. The
//! channels are [`super::topics`]'s. Messages are written as they come, in chunks of 1 MiB:
//! memory stays bounded whatever the length of the recording.

use super::msgs::RosType;
use super::topics::{FleetTopics, Frames, Sink};
use anyhow::{anyhow, Context, Result};
use mprd_common::messages::DriveData;
use std::collections::BTreeMap;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;

/// An MCAP file of ROS 2 messages: the [`Sink`] of a recording.
pub struct McapSink<W: Write + Seek> {
    writer: mcap::Writer<W>,
    schemas: BTreeMap<&'static str, u16>,
    sequence: u32,
    messages: u64,
}

/// A recording of one fleet into an MCAP file.
pub type DriveRecording<W> = FleetTopics<McapSink<W>>;

fn mcap_err(e: mcap::McapError) -> anyhow::Error {
    anyhow!("MCAP: {e}")
}

impl McapSink<BufWriter<std::fs::File>> {
    /// A recording of fleet `fleet` written to `path`, frames named by `frames`.
    pub fn create(path: &Path, fleet: &str, frames: Frames) -> Result<DriveRecording<BufWriter<std::fs::File>>> {
        let file = std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        McapSink::recording(BufWriter::new(file), fleet, frames)
            .with_context(|| format!("cannot write {}", path.display()))
    }
}

impl<W: Write + Seek> McapSink<W> {
    /// A recording of fleet `fleet` into `out`.
    pub fn recording(out: W, fleet: &str, frames: Frames) -> Result<DriveRecording<W>> {
        let options = mcap::WriteOptions::new().compression(None).profile("ros2").library("mprd");
        let writer = options.create(out).map_err(mcap_err)?;
        FleetTopics::new(McapSink { writer, schemas: BTreeMap::new(), sequence: 0, messages: 0 }, fleet, frames)
    }

    /// Writes out what is buffered (the file is readable up to here).
    pub fn flush(&mut self) -> Result<()> {
        self.writer.flush().map_err(mcap_err)
    }

    /// A metadata record `name` (key-value text, e.g. the scenario and the software's version).
    pub fn metadata(&mut self, name: &str, values: BTreeMap<String, String>) -> Result<()> {
        let m = mcap::records::Metadata { name: name.to_string(), metadata: values };
        self.writer.write_metadata(&m).map_err(mcap_err)
    }

    /// A file attached as it is (`media_type` e.g. `application/toml`), stamped `t_us`.
    pub fn attach(&mut self, t_us: u64, name: &str, media_type: &str, data: &[u8]) -> Result<()> {
        let ns = t_us.saturating_mul(1000);
        let a = mcap::Attachment {
            log_time: ns,
            create_time: ns,
            name: name.to_string(),
            media_type: media_type.to_string(),
            data: std::borrow::Cow::Borrowed(data),
        };
        self.writer.attach(&a).map_err(mcap_err)
    }

    /// Finishes the file (summary and footer); returns the number of messages.
    pub fn finish(mut self) -> Result<u64> {
        self.writer.finish().map_err(mcap_err)?;
        Ok(self.messages)
    }
}

/// rosbag2's `offered_qos_profiles` (YAML) of one reliable publisher: transient local (keep
/// last 1) when `latched`, else volatile (keep last 10); deadline, lifespan and lease infinite.
fn qos_profile(latched: bool) -> String {
    let (durability, depth) = if latched { (1, 1) } else { (2, 10) };
    let infinite = "\n    sec: 2147483647\n    nsec: 4294967295";
    format!(
        "- history: 1\n  depth: {depth}\n  reliability: 1\n  durability: {durability}\n  deadline:{infinite}\n  \
         lifespan:{infinite}\n  liveliness: 1\n  liveliness_lease_duration:{infinite}\n  \
         avoid_ros_namespace_conventions: false\n"
    )
}

impl<W: Write + Seek> Sink for McapSink<W> {
    fn channel(&mut self, topic: &str, ty: RosType, latched: bool) -> Result<u16> {
        let schema = match self.schemas.get(ty.name()) {
            Some(id) => *id,
            None => {
                let id = self.writer.add_schema(ty.name(), "ros2msg", ty.definition().as_bytes()).map_err(mcap_err)?;
                self.schemas.insert(ty.name(), id);
                id
            }
        };
        // As rosbag2 records a publisher's QoS: a latched channel is transient local, so that
        // `ros2 bag play` and the viewers give its last message to late subscribers.
        let mut metadata = BTreeMap::new();
        metadata.insert("offered_qos_profiles".to_string(), qos_profile(latched));
        self.writer.add_channel(schema, topic, "cdr", &metadata).map_err(mcap_err)
    }

    fn message(&mut self, channel_id: u16, t_us: u64, cdr: &[u8]) -> Result<()> {
        self.sequence = self.sequence.wrapping_add(1);
        let ns = t_us.saturating_mul(1000);
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time: ns, publish_time: ns };
        self.writer.write_to_known_channel(&header, cdr).map_err(mcap_err)?;
        self.messages += 1;
        Ok(())
    }
}

/// What a drive's MCAP file says about itself: metadata records (name → key-value text) and
/// attached files (name, media type, content).
#[derive(Debug, Clone, Default)]
pub struct DriveContext {
    /// Metadata records.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Attached files.
    pub attachments: Vec<(String, String, Vec<u8>)>,
    /// Every robot's status as sampled during the drive (the master's first, whose clock is
    /// master time), for `/diagnostics`.
    pub statuses: Vec<Vec<mprd_common::messages::Status>>,
}

/// Writes a recorded drive as MCAP: the plan, the fleet's description and static transforms
/// once, then every cycle's ξ_m, odometry, transforms and every robot's wheels, in cycle order
/// (one `cmd` per row of `drive.csv`'s cycles), and diagnostics (from the states and `context`'s
/// sampled statuses) every second of the drive and on every change; then `context`'s metadata
/// and attachments. Returns the number of messages.
pub fn write_drive(
    path: &Path,
    fleet: &mprd_common::fleet::Fleet,
    data: &DriveData,
    planned: &[[f64; 3]],
    context: &DriveContext,
) -> Result<u64> {
    let mut rec = McapSink::create(path, &fleet.name, Frames::default())?;
    let robots: Vec<(String, [f64; 3])> =
        fleet.robots.iter().map(|r| (r.name.clone(), [r.pose.x, r.pose.y, r.pose.theta])).collect();
    let mut records: Vec<_> = data.cycles.iter().collect();
    records.sort_by_key(|r| r.k);
    let first = records.first().map_or(0, |r| r.t_us);
    rec.plan(first, planned)?;
    rec.description(first, &mprd_common::urdf::describe(fleet))?;
    let mut beat_us = first;
    let mut samples = context.statuses.iter().peekable();
    for r in records {
        // The statuses sampled up to this cycle, at their master time.
        while let Some(sample) = samples.next_if(|s| s.first().is_some_and(|m| m.local_us <= r.t_us as f64)) {
            let at = sample.first().map_or(r.t_us, |m| m.local_us.max(0.0) as u64);
            for s in sample {
                rec.status_at(at, s)?;
            }
        }
        rec.command(r.t_us, r.xi_m)?;
        if r.robot_poses.len() == robots.len() && !robots.is_empty() {
            // Robots on their own paths: each where its own odometry puts it in Σ_I.
            let moving: Vec<(String, [f64; 3])> =
                robots.iter().zip(&r.robot_poses).map(|((name, _), p)| (name.clone(), *p)).collect();
            // The formation's frame stands at the origin: every robot is where its own odometry is.
            rec.odometry(r.t_us, [0.0; 3], [0.0; 3], &moving, true)?;
        } else {
            rec.odometry(r.t_us, r.pose, r.twist, &robots, false)?;
        }
        for s in &r.robots {
            rec.robot_state(s)?;
        }
        if r.t_us >= beat_us {
            rec.beat_at(r.t_us)?;
            beat_us = r.t_us + 1_000_000;
        }
    }
    let mut sink = rec.into_sink();
    for (name, values) in &context.metadata {
        sink.metadata(name, values.clone())?;
    }
    for (name, media_type, bytes) in &context.attachments {
        sink.attach(first, name, media_type, bytes)?;
    }
    sink.finish()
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
    #[arg(long, allow_hyphen_values = true)]
    pub seconds: Option<f64>,
    /// Prefix of every frame name (e.g. `trio/` for several fleets in one view).
    #[arg(long, default_value = "")]
    pub frame_prefix: String,
}

/// Records a running fleet from its Zenoh topics into an MCAP file, streaming to disk.
pub async fn record_live(args: &RecordArgs) -> Result<()> {
    if args.seconds.is_some_and(|s| !(s.is_finite() && s > 0.0)) {
        anyhow::bail!("--seconds must be a positive number");
    }
    let frames = Frames::new(&args.frame_prefix).map_err(|e| anyhow!(e))?;
    let mut live = super::live::LiveFleet::open(&args.fleet).await?;
    let fleet = args.fleet.fleet.clone();
    let mut rec = McapSink::create(&args.out, &fleet, frames)?;
    progress!("mprd-host record: fleet '{fleet}' → {}", args.out.display());
    let deadline = args.seconds.map(|v| tokio::time::Instant::now() + std::time::Duration::from_secs_f64(v));
    let outcome = live.run(&mut rec, deadline, |rec| rec.sink_mut().flush()).await;
    let lost = live.close().await;
    let n = rec.into_sink().finish()?;
    progress!(
        "mprd-host record: {n} messages written to {}{}",
        args.out.display(),
        if lost > 0 { format!(" ({lost} samples dropped: the disk did not keep up)") } else { String::new() }
    );
    outcome
}
