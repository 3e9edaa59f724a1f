//! The operator's commands to a running fleet (SPEC §2): settings, init, reference, align,
//! start, data, stop, status, and the topic tools `echo` and `hz`.

use anyhow::{anyhow, bail, Result};
use mprd_common::messages::{
    ClockPing, ClockPong, ClockReport, Command, DriveData, FormationOdometry, Reply, RobotState, Status, TeleopCommand,
    XiWindow,
};
use mprd_node::client::ask;
use mprd_node::keys;
use mprd_node::secure;
use mprd_node::session::{self, Endpoints, Security};
use mprd_node::wire;
use std::path::PathBuf;
use std::time::Duration;

/// Where the fleet is.
#[derive(Debug, Clone, clap::Args)]
pub struct FleetArgs {
    /// Fleet name.
    #[arg(long)]
    pub fleet: String,
    /// Zenoh configuration file.
    #[arg(long)]
    pub zenoh_config: Option<PathBuf>,
    /// Zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447, or quic/MASTER:7447
    /// with --tls.
    #[arg(long)]
    pub connect: Vec<String>,
    /// An operator's credentials (`DIR/NAME`: `DIR/NAME.pem`, `DIR/NAME.key`, `DIR/ca.pem`, from
    /// `mprd-host pki issue DIR NAME --role host`), for a secured fleet. NAME is then who you are
    /// to the fleet.
    #[arg(long, value_name = "DIR/NAME")]
    pub tls: Option<String>,
    /// Who you are to the fleet (the teleop lease, the record of a drive): with --tls, your
    /// certificate's name (the default); without, any name (default: $USER, else `operator`).
    #[arg(long)]
    pub operator: Option<String>,
    /// Allow plain TCP endpoints beyond loopback (unauthenticated: only on a network you trust).
    #[arg(long)]
    pub allow_plain_tcp: bool,
}

impl FleetArgs {
    /// How the operator's session is secured (credentials checked to be a host's of this fleet).
    pub fn security(&self) -> Result<Security> {
        Ok(Security::from_flags(self.tls.as_deref(), self.allow_plain_tcp, &self.fleet, secure::Role::Host, None, &[])?)
    }

    /// The operator's name: the certificate's with `--tls` (`--operator` must then agree),
    /// else `--operator`, `$USER` or `operator`; checked as a key chunk.
    pub fn operator(&self) -> Result<String> {
        let certified = match &self.tls {
            Some(spec) => Some(secure::Credentials::load(spec)?.name),
            None => None,
        };
        let name = match (certified, &self.operator) {
            (Some(c), Some(o)) if &c != o => {
                bail!("--operator {o}: your certificate ({}) names you '{c}'", self.tls.as_deref().unwrap_or(""))
            }
            (Some(c), _) => c,
            (None, Some(o)) => o.clone(),
            (None, None) => std::env::var("USER")
                .ok()
                .filter(|u| keys::check_name("operator name", u).is_ok())
                .unwrap_or_else(|| "operator".to_string()),
        };
        keys::check_name("operator name", &name).map_err(|e| anyhow!("--operator: {e}"))?;
        Ok(name)
    }

    /// Opens the operator's session to the fleet. With `--connect`, it fails, saying so, when
    /// no Zenoh node answers at any of the endpoints within [`REACH_TIMEOUT`].
    pub async fn open(&self) -> Result<zenoh::Session> {
        keys::check_fleet(&self.fleet).map_err(|e| anyhow!("--fleet: {e}"))?;
        if self.connect.is_empty() && self.zenoh_config.is_none() {
            bail!(
                "no --connect: name the endpoint of a node of fleet '{}' (the master's, e.g. \
                 --connect tcp/127.0.0.1:7447), or a Zenoh configuration with --zenoh-config",
                self.fleet
            );
        }
        let endpoints = Endpoints { listen: vec![], connect: self.connect.clone() };
        let unreachable = || {
            anyhow!(
                "cannot reach {}: no Zenoh node answered within {} s (is the master running and listening \
                 there{}?)",
                self.connect.join(", "),
                REACH_TIMEOUT.as_secs(),
                if self.tls.is_some() { ", with a certificate of the same CA" } else { "" }
            )
        };
        let s = match session::open_tool(self.zenoh_config.as_deref(), &endpoints, &self.security()?).await {
            Ok(s) => s,
            Err(session::SessionError::Open(e)) if e.contains("Unable to connect") => return Err(unreachable()),
            Err(e) => return Err(e.into()),
        };
        if !self.connect.is_empty() {
            let since = tokio::time::Instant::now();
            loop {
                let info = s.info();
                if info.peers_zid().await.next().is_some() || info.routers_zid().await.next().is_some() {
                    break;
                }
                if since.elapsed() > REACH_TIMEOUT {
                    let _ = s.close().await;
                    return Err(unreachable());
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        }
        Ok(s)
    }
}

/// How long an operator's tool waits for a Zenoh node at its `--connect` endpoints.
pub const REACH_TIMEOUT: Duration = Duration::from_secs(3);

async fn open(args: &FleetArgs) -> Result<zenoh::Session> {
    args.open().await
}

fn print_reply(r: &Reply) -> bool {
    let mut ok = r.ok();
    outln!("{:<12} {:<4} {:<12} {}", r.robot, if r.ok() { "ok" } else { "FAIL" }, r.state.name(), r.message());
    for s in &r.robots {
        ok &= print_reply(s);
    }
    ok
}

/// Sends `command` to the master and prints every robot's result.
pub async fn command(args: &FleetArgs, command: Command) -> Result<()> {
    let s = open(args).await?;
    let name = command.name();
    let reply = ask(&s, &keys::master_command(&args.fleet), &command)
        .await
        .map_err(|e| anyhow!("master of fleet '{}': no answer to {name}: {e}", args.fleet))?;
    let ok = print_reply(&reply);
    let _ = s.close().await;
    if ok {
        Ok(())
    } else {
        bail!("{name} failed on at least one robot")
    }
}

/// The statuses in a master's status reply (its own first), and the robots that answered with
/// something else (their name and message).
pub fn parse_statuses(reply: &Reply) -> (Vec<Status>, Vec<(String, String)>) {
    let mut statuses = Vec::new();
    let mut others = Vec::new();
    for r in std::iter::once(reply).chain(&reply.robots) {
        match &r.status {
            Some(st) => statuses.push((**st).clone()),
            None => others.push((r.robot.clone(), r.message())),
        }
    }
    (statuses, others)
}

/// The master's own state, if it answers a status query on `session`.
pub async fn master_state(session: &zenoh::Session, fleet: &str) -> Option<mprd_common::messages::NodeState> {
    let reply = ask(session, &keys::master_command(fleet), &Command::Status).await.ok()?;
    reply.status.map(|s| s.state)
}

/// The master's recorded drive data, over `session`.
pub async fn fetch_data(session: &zenoh::Session, fleet: &str, timeout: Duration) -> Result<DriveData> {
    fetch(session, &keys::data(fleet), fleet, "drive data", timeout).await
}

/// The master's planned path of the current settings (`mprd/<fleet>/plan`).
pub async fn fetch_plan(
    session: &zenoh::Session,
    fleet: &str,
    timeout: Duration,
) -> Result<mprd_common::messages::PlannedPath> {
    fetch(session, &keys::plan(fleet), fleet, "its planned path", timeout).await
}

/// The master's one answer on `key` (`what` names it in errors).
async fn fetch<T: mprd_node::wire::Message>(
    session: &zenoh::Session,
    key: &str,
    fleet: &str,
    what: &str,
    timeout: Duration,
) -> Result<T> {
    let replies = session.get(key).timeout(timeout).await.map_err(|e| anyhow!("{e}"))?;
    let reply = replies.recv_async().await.map_err(|_| anyhow!("fleet '{fleet}': the master did not send {what}"))?;
    let sample = reply
        .result()
        .map_err(|e| anyhow!("fleet '{fleet}': error reply: {}", String::from_utf8_lossy(&e.payload().to_bytes())))?;
    Ok(wire::decode(&sample.payload().to_bytes(), sample.key_expr().as_str())?)
}

/// Every robot's status, via the master.
pub async fn status(args: &FleetArgs, json: bool) -> Result<Vec<Status>> {
    let s = open(args).await?;
    let reply = ask(&s, &keys::master_command(&args.fleet), &Command::Status)
        .await
        .map_err(|e| anyhow!("master of fleet '{}': no answer to status: {e}", args.fleet))?;
    let _ = s.close().await;
    let (out, unanswered) = parse_statuses(&reply);
    let mut failed = Vec::new();
    for (robot, message) in unanswered {
        eprintln!("mprd-host: robot '{robot}': {message}");
        failed.push(robot);
    }
    if json {
        outln!("{}", serde_json::to_string_pretty(&out)?);
    } else {
        outln!(
            "{:<12} {:<7} {:<12} {:>12} {:>10} {:>8} {:>5} {:>8} {:>9} {:>10}",
            "robot",
            "role",
            "state",
            "offset [µs]",
            "± [µs]",
            "cycles",
            "late",
            "missing",
            "underruns",
            "stall [ms]"
        );
        for st in &out {
            outln!(
                "{:<12} {:<7} {:<12} {:>12.1} {:>10.1} {:>8} {:>5} {:>8} {:>9} {:>10.1}",
                st.robot,
                format!("{:?}", st.role).to_lowercase(),
                st.state.name(),
                st.clock_offset_us,
                st.clock_uncertainty_us,
                st.cycles,
                st.late,
                st.missing,
                st.pt_underruns,
                st.stall_max_us as f64 / 1000.0
            );
        }
    }
    if !failed.is_empty() {
        bail!("no status from {}", failed.join(", "));
    }
    Ok(out)
}

/// Every node's status straight from its status queryable (`mprd/<fleet>/status/*`), as the
/// JSON documents the nodes serve — what `curl` gets through zenohd's REST plugin.
pub async fn status_direct(args: &FleetArgs) -> Result<Vec<serde_json::Value>> {
    let s = open(args).await?;
    let replies = s
        // Every node replies under its own key, so Zenoh's default consolidation keeps them all.
        .get(keys::all_statuses(&args.fleet))
        .timeout(Duration::from_secs(3))
        .await
        .map_err(|e| anyhow!("{e}"))?;
    let mut out = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            match serde_json::from_slice::<serde_json::Value>(&sample.payload().to_bytes()) {
                Ok(v) => out.push(v),
                Err(e) => eprintln!("mprd-host: {}: not JSON: {e}", sample.key_expr()),
            }
        }
    }
    let _ = s.close().await;
    if out.is_empty() {
        bail!("no node of fleet '{}' answered on mprd/{}/status/*", args.fleet, args.fleet);
    }
    outln!("{}", serde_json::to_string_pretty(&out)?);
    Ok(out)
}

/// The master's recorded drive data.
pub async fn data(args: &FleetArgs) -> Result<DriveData> {
    let s = open(args).await?;
    let data = fetch_data(&s, &args.fleet, Duration::from_secs(10)).await;
    let _ = s.close().await;
    data
}

/// Decodes any mprd payload as JSON, by its key (`mprd/<fleet>/<kind>/…`).
fn to_json(key: &str, bytes: &[u8]) -> String {
    fn json<T: wire::Message>(bytes: &[u8], key: &str) -> Result<String, wire::WireError> {
        wire::decode::<T>(bytes, key).map(|v| serde_json::to_string(&v).unwrap_or_default())
    }
    let parts: Vec<&str> = key.split('/').collect();
    let decoded = match (parts.get(2).copied().unwrap_or(""), parts.get(3).copied()) {
        ("xi", _) => json::<XiWindow>(bytes, key),
        ("state", _) => json::<RobotState>(bytes, key),
        ("odom", _) => json::<FormationOdometry>(bytes, key),
        ("clock", _) => json::<ClockReport>(bytes, key),
        ("time", Some("ping")) => json::<ClockPing>(bytes, key),
        ("time", Some("pong")) => json::<ClockPong>(bytes, key),
        ("teleop", _) => json::<TeleopCommand>(bytes, key),
        ("status" | "json", _) => match serde_json::from_slice::<serde_json::Value>(bytes) {
            Ok(v) => Ok(v.to_string()),
            Err(e) => Err(wire::WireError::Decode { key: key.to_string(), reason: format!("not JSON: {e}") }),
        },
        _ => Err(wire::WireError::Decode { key: key.to_string(), reason: "unknown mprd topic".into() }),
    };
    match decoded {
        Ok(json) => format!("{{\"key\":{key:?},\"value\":{json}}}"),
        Err(e) => format!("{{\"key\":{key:?},\"error\":{:?}}}", e.to_string()),
    }
}

/// A session as `args` say, subscribed to key expression `key` (checked first): the key, the
/// session and the subscriber.
async fn subscribed(
    args: &FleetArgs,
    key: &str,
) -> Result<(
    zenoh::key_expr::KeyExpr<'static>,
    zenoh::Session,
    zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
)> {
    let key = key_expr(key)?;
    let s = open(args).await?;
    let sub = s
        .declare_subscriber(key.clone())
        .await
        .map_err(|e| anyhow!("cannot subscribe to '{key}': {}", session::sentence(&e.to_string())))?;
    Ok((key, s, sub))
}

/// Prints every sample on `key` as a JSON line (at most `count`, for at most `duration`).
pub async fn echo(args: &FleetArgs, key: &str, count: Option<u64>, duration: Option<f64>) -> Result<()> {
    let key = key_expr(key)?;
    if count == Some(0) {
        bail!("--count 0: nothing to print; give at least 1 (or leave --count out to print until Ctrl-C)");
    }
    let duration = duration.map(|d| seconds("--duration", d)).transpose()?;
    let (_, s, sub) = subscribed(args, &key).await?;
    let deadline = duration.map(|d| tokio::time::Instant::now() + d);
    // Ctrl-C or SIGTERM ends it cleanly, also where the shell started it with SIGINT ignored.
    let stop = crate::ros::interrupted();
    tokio::pin!(stop);
    let mut n = 0u64;
    loop {
        let sample = tokio::select! {
            s = sub.recv_async() => s,
            _ = &mut stop => break,
            _ = sleep_until(deadline) => break,
        };
        let Ok(sample) = sample else { break };
        outln!("{}", to_json(sample.key_expr().as_str(), &sample.payload().to_bytes()));
        n += 1;
        if count.is_some_and(|c| n >= c) {
            break;
        }
    }
    let _ = s.close().await;
    Ok(())
}

/// Sleeps until `deadline`, or forever without one.
async fn sleep_until(deadline: Option<tokio::time::Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d).await,
        None => std::future::pending().await,
    }
}

/// `key` as a Zenoh key expression, or an error that says what is wrong with it.
pub fn key_expr(key: &str) -> Result<zenoh::key_expr::KeyExpr<'static>> {
    zenoh::key_expr::KeyExpr::try_from(key.to_string()).map_err(|e| {
        anyhow!(
            "'{key}' is not a key expression ({}): chunks separated by '/', none empty, '*' and '**' \
             as whole chunks, e.g. mprd/pair/state/*",
            session::sentence(&e.to_string())
        )
    })
}

/// A time span given as `flag` in seconds: finite and above zero.
pub fn seconds(flag: &str, s: f64) -> Result<Duration> {
    if !(s.is_finite() && s > 0.0 && s < 1e9) {
        bail!("{flag} {s}: give a number of seconds above 0");
    }
    Ok(Duration::from_secs_f64(s))
}

/// clap's parser for a whole number of seconds of at least 1 (negative numbers reach it and are
/// named, instead of being taken for a flag).
pub fn whole_seconds(text: &str) -> std::result::Result<u64, String> {
    match text.trim().parse::<i128>() {
        Ok(n) if n >= 1 && n <= u32::MAX as i128 => Ok(n as u64),
        Ok(n) => Err(format!("{n} seconds: give a whole number of seconds of at least 1")),
        Err(_) => Err(format!("'{text}' is not a whole number of seconds")),
    }
}

/// The intervals between one key's samples in a window, and what `hz` prints of them.
#[derive(Debug, Default, Clone)]
pub struct Rate {
    last: Option<tokio::time::Instant>,
    intervals_s: Vec<f64>,
    samples: u64,
}

impl Rate {
    /// A sample arrived at `at`.
    pub fn add(&mut self, at: tokio::time::Instant) {
        if let Some(last) = self.last {
            self.intervals_s.push(at.duration_since(last).as_secs_f64());
        }
        self.last = Some(at);
        self.samples += 1;
    }

    /// "average rate: 100.0 Hz  min 9.8 ms  max 10.3 ms  std dev 0.12 ms  (500 samples)", like
    /// `ros2 topic hz`; `None` before two samples.
    pub fn line(&self) -> Option<String> {
        let n = self.intervals_s.len();
        if n == 0 {
            return None;
        }
        let mean = self.intervals_s.iter().sum::<f64>() / n as f64;
        let var = self.intervals_s.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n as f64;
        let min = self.intervals_s.iter().copied().fold(f64::INFINITY, f64::min);
        let max = self.intervals_s.iter().copied().fold(0.0, f64::max);
        Some(format!(
            "average rate {:.1} Hz  min {:.2} ms  max {:.2} ms  jitter (std dev) {:.3} ms  ({} samples)",
            1.0 / mean,
            min * 1e3,
            max * 1e3,
            var.sqrt() * 1e3,
            self.samples
        ))
    }
}

/// Prints, once a second for `seconds`, every key's rate over the samples so far: average, the
/// shortest and longest interval, and the jitter (standard deviation of the intervals); `seconds`
/// is at least 1 where the CLI gives it ([`whole_seconds`]).
pub async fn hz(args: &FleetArgs, key: &str, seconds: u64) -> Result<()> {
    let (key, s, sub) = subscribed(args, key).await?;
    let start = tokio::time::Instant::now();
    let mut rates: std::collections::BTreeMap<String, Rate> = std::collections::BTreeMap::new();
    for second in 1..=seconds {
        let end = start + Duration::from_secs(second);
        while let Ok(Ok(sample)) = tokio::time::timeout_at(end, sub.recv_async()).await {
            rates.entry(sample.key_expr().as_str().to_string()).or_default().add(tokio::time::Instant::now());
        }
        if rates.is_empty() {
            outln!("{key}: no samples in {second} s");
        }
        for (k, r) in &rates {
            outln!("{k}: {}", r.line().unwrap_or_else(|| format!("{} sample(s)", r.samples)));
        }
    }
    let _ = s.close().await;
    Ok(())
}

/// What was seen of one key in a survey ([`topics`]).
#[derive(Debug, Clone, Default)]
pub struct TopicSeen {
    /// The samples' encoding (the mprd type and schema version in its schema).
    pub encoding: String,
    /// Samples.
    pub samples: u64,
    /// Payload bytes in all.
    pub bytes: u64,
    /// Time (s since the survey began) of the first and of the last sample.
    pub first_s: f64,
    /// See `first_s`.
    pub last_s: f64,
}

impl TopicSeen {
    /// The mean rate (Hz) between the first and the last sample; `None` before two samples.
    pub fn rate_hz(&self) -> Option<f64> {
        (self.samples >= 2 && self.last_s > self.first_s)
            .then(|| (self.samples - 1) as f64 / (self.last_s - self.first_s))
    }
}

/// Every key that published on `key` during `seconds`, with what was seen of it.
pub async fn topics(
    args: &FleetArgs,
    key: &str,
    seconds: u64,
) -> Result<std::collections::BTreeMap<String, TopicSeen>> {
    let (_, s, sub) = subscribed(args, key).await?;
    let start = tokio::time::Instant::now();
    let end = start + Duration::from_secs(seconds);
    let mut seen: std::collections::BTreeMap<String, TopicSeen> = std::collections::BTreeMap::new();
    while let Ok(Ok(sample)) = tokio::time::timeout_at(end, sub.recv_async()).await {
        let t = start.elapsed().as_secs_f64();
        let entry = seen.entry(sample.key_expr().as_str().to_string()).or_insert_with(|| TopicSeen {
            encoding: sample.encoding().to_string(),
            first_s: t,
            ..TopicSeen::default()
        });
        entry.samples += 1;
        entry.bytes += sample.payload().len() as u64;
        entry.last_s = t;
    }
    let _ = s.close().await;
    Ok(seen)
}

/// `mprd-host topic list`: every key of the fleet that published during `seconds`, its type and
/// rate, like `ros2 topic list -t`.
pub async fn topic_list(args: &FleetArgs, seconds: u64) -> Result<()> {
    let key = format!("mprd/{}/**", args.fleet);
    let seen = topics(args, &key, seconds).await?;
    if seen.is_empty() {
        bail!("nothing published under {key} in {seconds} s (is the fleet up, and is this its name?)");
    }
    for (k, t) in &seen {
        let rate = t.rate_hz().map_or_else(|| format!("{} sample(s)", t.samples), |r| format!("{r:.1} Hz"));
        outln!("{k}  [{}]  {rate}", t.encoding);
    }
    Ok(())
}

/// `mprd-host topic info KEY`: each matching key's encoding, rate and sample size, like
/// `ros2 topic info`.
pub async fn topic_info(args: &FleetArgs, key: &str, seconds: u64) -> Result<()> {
    let seen = topics(args, key, seconds).await?;
    if seen.is_empty() {
        bail!("no sample on '{key}' in {seconds} s");
    }
    for (k, t) in &seen {
        outln!("{k}");
        outln!("  encoding   {}", t.encoding);
        outln!("  samples    {} in {seconds} s", t.samples);
        outln!("  rate       {}", t.rate_hz().map_or("—".to_string(), |r| format!("{r:.2} Hz")));
        outln!("  mean size  {} bytes", t.bytes / t.samples.max(1));
    }
    Ok(())
}
