//! `mprd-host launch SCENARIO --out DIR`: a whole simulated test drive on this machine. Starts
//! the master and slave processes with simulated drives (and the scenario's clock and network
//! errors), runs save settings → init → reference → align → start, shows progress until the
//! drive ends, loads the drive data, stops the nodes, and writes `drive.csv`, `path.svg`,
//! `steering.svg`, `speeds.svg` and `summary.json` to DIR.

use crate::footprint::{CpuReading, NodeFootprint, ProcessMeter};
use crate::report::{self, RunFigures, Summary};
use crate::scenario::{DrivesIn, Scenario};
use anyhow::{anyhow, bail, Context, Result};
use mprd_common::messages::{Command, CommandSource, DriveData, NodeState, OwnPathsPlan, PlannedPath, Reply, Status};
use mprd_common::Pose2;
use mprd_node::client::ask;
use mprd_node::keys;
use mprd_node::session::{self, Endpoints};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

/// Processes, each with what it is.
type Named = Vec<(String, Child)>;

/// How a robot's drive simulator process is named (`the drives of <robot>`).
const DRIVES: &str = "the drives of ";

/// The node processes of one launch (and, with `drives = "process"`, each robot's CAN hub and
/// drive simulator); dropped, it kills whatever still runs.
struct Nodes {
    children: Vec<(String, Child)>,
    /// Each robot's drive-side processes: (robot, what it is, the process).
    drives: Vec<(String, String, Child)>,
}

impl Nodes {
    /// Nodes without drive-side processes.
    fn of(children: Vec<(String, Child)>) -> Self {
        Nodes { children, drives: Vec::new() }
    }

    /// Asks every node to shut down (SIGINT: the nodes stop their drives and leave cleanly),
    /// then kills those that have not left after `grace`; then the same for the drive-side
    /// processes, which the nodes' last frames still need.
    fn shut_down(&mut self, grace: Duration) {
        Self::stop_all(&mut self.children, grace);
        // The drive simulators before the hubs they are connected to.
        let (mut sims, mut hubs): (Named, Named) =
            self.drives.drain(..).map(|(_, what, c)| (what, c)).partition(|(what, _)| what.starts_with(DRIVES));
        Self::stop_all(&mut sims, grace);
        Self::stop_all(&mut hubs, grace);
    }

    fn stop_all(children: &mut Vec<(String, Child)>, grace: Duration) {
        for (_, c) in children.iter() {
            let _ =
                std::process::Command::new("kill").arg("-INT").arg(c.id().to_string()).stderr(Stdio::null()).status();
        }
        let until = Instant::now() + grace;
        for (name, c) in children.iter_mut() {
            loop {
                match c.try_wait() {
                    Ok(Some(_)) => break,
                    Ok(None) if Instant::now() < until => std::thread::sleep(Duration::from_millis(50)),
                    _ => {
                        eprintln!("mprd-host: {name} did not stop in time: killed");
                        let _ = c.kill();
                        let _ = c.wait();
                        break;
                    }
                }
            }
        }
        children.clear();
    }

    /// A node (or drive-side process) that has exited, with its exit status.
    fn exited(&mut self) -> Option<String> {
        let nodes = self.children.iter_mut().map(|(name, c)| (name.as_str(), c));
        let drives = self.drives.iter_mut().map(|(_, what, c)| (what.as_str(), c));
        nodes.chain(drives).find_map(|(name, c)| match c.try_wait() {
            Ok(Some(status)) => Some(format!("{name} exited ({status})")),
            _ => None,
        })
    }

    /// The process ids of `robot`'s drive-side processes.
    fn drive_pids(&self, robot: &str) -> Vec<u32> {
        self.drives.iter().filter(|(r, _, _)| r == robot).map(|(_, _, c)| c.id()).collect()
    }
}

impl Drop for Nodes {
    fn drop(&mut self) {
        for c in self.children.iter_mut().map(|(_, c)| c).chain(self.drives.iter_mut().map(|(_, _, c)| c)) {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// The directory of the node binaries: `MPRD_BIN_DIR`, else next to this executable.
fn bin_dir() -> Result<PathBuf> {
    if let Some(d) = std::env::var_os("MPRD_BIN_DIR") {
        return Ok(PathBuf::from(d));
    }
    let exe = std::env::current_exe().context("cannot locate mprd-host")?;
    Ok(exe.parent().map(Path::to_path_buf).unwrap_or_default())
}

fn free_port() -> Result<u16> {
    let l = std::net::TcpListener::bind("127.0.0.1:0").context("cannot find a free TCP port")?;
    Ok(l.local_addr()?.port())
}

/// What `launch` is told beside the scenario.
#[derive(Debug, Clone, Default)]
pub struct LaunchOptions {
    /// The tracking law instead of the scenario's: `mprd` or `predecessor`.
    pub tracking: Option<String>,
    /// Every node's `--rt-priority` (`SCHED_FIFO` priority of the cycle thread, 0–99), else
    /// the nodes' default.
    pub rt_priority: Option<i32>,
    /// Serve the drive live to Foxglove (`mprd-host view`) on this port of 127.0.0.1.
    pub view: Option<u16>,
}

/// Starts the master and the slaves (their cycle threads at `rt_priority`, if given); logs go
/// to DIR/logs/<robot>.log.
fn start_nodes(scenario: &Scenario, out: &Path, endpoint: &str, rt_priority: Option<i32>) -> Result<Nodes> {
    let bins = bin_dir()?;
    let (master_bin, slave_bin) = (bins.join("mprd-master"), bins.join("mprd-slave"));
    for b in [&master_bin, &slave_bin] {
        if !b.is_file() {
            bail!(
                "{} not found: build the node binaries first (cargo build --release), or set MPRD_BIN_DIR",
                b.display()
            );
        }
    }
    let logs = out.join("logs");
    let models = out.join("models");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    std::fs::create_dir_all(&models).with_context(|| format!("cannot create {}", models.display()))?;
    let mut nodes = Nodes::of(Vec::new());
    let net = scenario.network;
    for (i, robot) in scenario.fleet.robots.iter().enumerate() {
        let drive = match scenario.drives {
            DrivesIn::NodeProcess => None,
            DrivesIn::OwnProcess => {
                Some(start_drives(&bins, &robot.name, &robot.model, &models, &logs, rt_priority, &mut nodes)?)
            }
        };
        let clock = scenario.clock(&robot.name);
        let log = std::fs::File::create(logs.join(format!("{}.log", robot.name)))
            .with_context(|| format!("cannot create the log of {}", robot.name))?;
        let mut cmd = if i == 0 {
            let mut c = std::process::Command::new(&master_bin);
            c.arg("--fleet")
                .arg(&scenario.fleet_file)
                .arg("--listen")
                .arg(endpoint)
                .arg("--data-dir")
                .arg(out.join("data"));
            c
        } else {
            let mut c = std::process::Command::new(&slave_bin);
            match &robot.cells {
                // A robot given by its contact tables works its model out itself.
                Some(cells) => c.arg("--cells").arg(&cells.origin),
                None => {
                    let model = models.join(format!("{}.toml", robot.name));
                    std::fs::write(&model, robot.model.to_toml())
                        .with_context(|| format!("cannot write {}", model.display()))?;
                    c.arg("--model").arg(&model)
                }
            };
            c.arg("--robot").arg(&robot.name);
            c.arg("--fleet").arg(&scenario.fleet.name).arg("--connect").arg(endpoint);
            c
        };
        cmd.arg(format!("--clock-offset-ms={}", clock.offset_ms))
            .arg(format!("--clock-drift-ppm={}", clock.drift_ppm))
            .arg(format!("--sim-delay-ms={}", net.delay_ms))
            .arg(format!("--sim-jitter-ms={}", net.jitter_ms))
            .arg(format!("--sim-loss={}", net.loss))
            .arg(format!("--sim-seed={}", net.seed.wrapping_add(i as u64 * 7919)));
        if let Some(p) = rt_priority {
            cmd.arg(format!("--rt-priority={p}"));
        }
        if let Some(d) = &drive {
            cmd.arg("--drive").arg(d);
        }
        if scenario.can_log {
            let dir = out.join("can");
            std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;
            cmd.arg("--can-log").arg(dir.join(format!("{}.log", robot.name)));
        }
        for (_, fault) in scenario.faults.iter().filter(|(r, _)| *r == robot.name) {
            cmd.arg(format!("--sim-fault={}", fault.to_arg()));
        }
        cmd.stdin(Stdio::null()).stdout(log.try_clone()?).stderr(log);
        let child = cmd.spawn().with_context(|| format!("cannot start the node of robot '{}'", robot.name))?;
        nodes.children.push((robot.name.clone(), child));
    }
    Ok(nodes)
}

/// Starts `robot`'s CAN hub and its drive simulator (`drives = "process"`), whose logs go to
/// `logs/<robot>-hub.log` and `logs/<robot>-drives.log` (its quick stops to
/// `logs/<robot>-quick-stops.jsonl`), and adds them to `nodes`; returns the
/// node's `--drive` (`socketcand:127.0.0.1:PORT:can0`).
fn start_drives(
    bins: &Path,
    robot: &str,
    model: &mprd_common::RobotModel,
    models: &Path,
    logs: &Path,
    rt_priority: Option<i32>,
    nodes: &mut Nodes,
) -> Result<String> {
    let (hub_bin, sim_bin) = (bins.join("mprd-can-hub"), bins.join("mprd-drive-sim"));
    for b in [&hub_bin, &sim_bin] {
        if !b.is_file() {
            bail!("{} not found: build the workspace's binaries first (cargo build --release)", b.display());
        }
    }
    let hub_log = logs.join(format!("{robot}-hub.log"));
    let mut hub = std::process::Command::new(&hub_bin);
    hub.args(["--listen", "127.0.0.1:0"]);
    if let Some(p) = rt_priority {
        // The bus: as the drives' thread, one below the node's cycle thread.
        hub.arg(format!("--rt-priority={}", (p - 1).max(0)));
    }
    let (child, ready) =
        start_helper(hub, &hub_log, mprd_node::hub_ready::READY_PREFIX, &format!("the CAN hub of {robot}"))?;
    nodes.drives.push((robot.to_string(), format!("the CAN hub of {robot}"), child));
    let port = mprd_node::hub_ready::port_of_ready_line(&ready)
        .ok_or_else(|| anyhow!("the CAN hub of {robot} said '{ready}': no port"))?;
    let bus = format!("socketcand:127.0.0.1:{port}:can0");
    let model_file = models.join(format!("{robot}-drives.toml"));
    std::fs::write(&model_file, model.to_toml()).with_context(|| format!("cannot write {}", model_file.display()))?;
    let mut sim = std::process::Command::new(&sim_bin);
    sim.arg("--bus").arg(&bus).arg("--model").arg(&model_file);
    // The drives' own quick stops (their node's heartbeat missed), one JSON line each.
    sim.arg("--events").arg(logs.join(format!("{robot}-quick-stops.jsonl")));
    if let Some(p) = rt_priority {
        // One below the node's cycle thread, as the drives' thread in a node's own process.
        sim.arg(format!("--rt-priority={}", (p - 1).max(0)));
    }
    let what = format!("{DRIVES}{robot}");
    let (child, _) = start_helper(sim, &logs.join(format!("{robot}-drives.log")), "mprd-drive-sim: ", &what)?;
    nodes.drives.push((robot.to_string(), what, child));
    Ok(bus)
}

/// Starts `cmd` with its output to `log` and waits up to 15 s for a line starting with `ready`;
/// returns the process and that line. An error names `what` and the log's last line.
fn start_helper(mut cmd: std::process::Command, log: &Path, ready: &str, what: &str) -> Result<(Child, String)> {
    let file = std::fs::File::create(log).with_context(|| format!("cannot create {}", log.display()))?;
    cmd.stdin(Stdio::null()).stdout(file.try_clone()?).stderr(file);
    let mut child = cmd.spawn().with_context(|| format!("cannot start {what}"))?;
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(line) = text.lines().find(|l| l.starts_with(ready)) {
            return Ok((child, line.to_string()));
        }
        let last = text.lines().last().unwrap_or("").to_string();
        if let Ok(Some(status)) = child.try_wait() {
            bail!("{what} exited ({status}): {last} (log: {})", log.display());
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            bail!("{what} was not ready within 15 s: {last} (log: {})", log.display());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The statuses in a master's status reply (its own first).
/// Starts `mprd-host view` of the fleet on `port` (log in DIR/logs/view.log) and waits until it
/// serves; prints the address to open in Foxglove.
async fn start_view(fleet: &str, endpoint: &str, port: u16, out: &Path) -> Result<Nodes> {
    let exe = std::env::current_exe().context("cannot locate mprd-host")?;
    let log_path = out.join("logs").join("view.log");
    let log = std::fs::File::create(&log_path).with_context(|| format!("cannot create {}", log_path.display()))?;
    let child = std::process::Command::new(exe)
        .args(["view", "--fleet", fleet, "--connect", endpoint, "--port", &port.to_string()])
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .context("cannot start mprd-host view")?;
    let mut view = Nodes::of(vec![("the live view".to_string(), child)]);
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        let text = std::fs::read_to_string(&log_path).unwrap_or_default();
        if let Some(url) = text.lines().find(|l| l.starts_with("ws://")) {
            progress!("  live view: {url} (Foxglove: Open connection → Foxglove WebSocket)");
            return Ok(view);
        }
        if let Some(exit) = view.exited() {
            let last = text.lines().last().unwrap_or("").to_string();
            bail!("{exit}: {last} (log: {})", log_path.display());
        }
        if Instant::now() > deadline {
            bail!("the live view did not serve within 15 s (log: {})", log_path.display());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

fn statuses(reply: &Reply) -> Vec<Status> {
    crate::fleet_cmd::parse_statuses(reply).0
}

/// Errors of the slaves' estimates of master time in one set of statuses (µs), from the master's
/// own clock reading and its known drift (simulation: true time is this machine's clock).
pub fn clock_errors(statuses: &[Status], master_drift_ppm: f64) -> Vec<f64> {
    let Some(m) = statuses.first() else { return Vec::new() };
    let master_offset = |true_us: f64| (m.local_us - m.true_us) + master_drift_ppm * 1e-6 * (true_us - m.true_us);
    statuses
        .iter()
        .skip(1)
        .filter(|s| s.clock_offset_us.is_finite())
        .map(|s| (s.local_us + s.clock_offset_us) - (s.true_us + master_offset(s.true_us)))
        .collect()
}

struct Fleet {
    session: zenoh::Session,
    key: String,
    name: String,
}

impl Fleet {
    async fn ask(&self, command: &Command) -> Result<Reply> {
        ask(&self.session, &self.key, command).await.map_err(|e| anyhow!("master of fleet '{}': {e}", self.name))
    }

    /// Runs `command`; prints one line per robot; fails if any robot refused.
    async fn step(&self, command: Command) -> Result<Reply> {
        let name = command.name();
        let reply = self.ask(&command).await?;
        let all: Vec<&Reply> = std::iter::once(&reply).chain(&reply.robots).collect();
        progress!("  {name:<10} {}", if reply.ok() { "ok" } else { "FAILED" });
        for r in &all {
            if !r.ok() || matches!(command, Command::Settings { .. } | Command::Init) {
                progress!("    {:<10} {}", r.robot, r.message());
            }
        }
        if !reply.ok() {
            bail!(
                "{name} failed: {}",
                all.iter()
                    .filter(|r| !r.ok())
                    .map(|r| format!("{}: {}", r.robot, r.message()))
                    .collect::<Vec<_>>()
                    .join("; ")
            );
        }
        Ok(reply)
    }

    async fn data(&self) -> Result<DriveData> {
        crate::fleet_cmd::fetch_data(&self.session, &self.name, Duration::from_secs(20)).await
    }

    async fn plan(&self) -> Result<PlannedPath> {
        crate::fleet_cmd::fetch_plan(&self.session, &self.name, Duration::from_secs(20)).await
    }
}

/// Shows the drive's progress on stderr.
struct Progress {
    tty: bool,
    last_line: Instant,
}

impl Progress {
    fn show(&mut self, text: &str) {
        if self.tty {
            eprint!("\r  {text:<78}");
            let _ = std::io::stderr().flush();
        } else if self.last_line.elapsed() >= Duration::from_secs(2) {
            eprintln!("  {text}");
            self.last_line = Instant::now();
        }
    }

    fn done(&mut self) {
        if self.tty {
            eprintln!();
        }
    }
}

/// Waits for the master and every slave to answer.
async fn wait_ready(fleet: &Fleet, robots: usize, nodes: &mut Nodes) -> Result<()> {
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        if let Some(gone) = nodes.exited() {
            bail!("{gone} before the drive began; see its log");
        }
        if let Ok(r) = fleet.ask(&Command::Status).await {
            if r.robots.len() + 1 == robots && r.robots.iter().all(|s| s.ok()) {
                return Ok(());
            }
        }
        if Instant::now() > until {
            bail!("the fleet did not come up within 60 s (see the logs)");
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// Waits until every slave's clock estimate is certain enough for time-triggered commands
/// (with a margin), so that align is not refused while the estimates still settle.
async fn wait_for_clocks(fleet: &Fleet, allowed_us: f64) -> Result<()> {
    let until = Instant::now() + Duration::from_secs(30);
    loop {
        let st = statuses(&fleet.ask(&Command::Status).await?);
        let worst = st.iter().map(|s| s.clock_uncertainty_us).fold(0.0, f64::max);
        if worst <= 0.7 * allowed_us {
            progress!("  {:<10} ok: master time known to ±{worst:.0} µs on every robot", "clocks");
            return Ok(());
        }
        if Instant::now() > until {
            bail!("clock uncertainty still {worst:.0} µs after 30 s (allowed: {allowed_us:.0} µs)");
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

/// The command sequence and the wait for the end of the drive; returns the figures gathered.
async fn drive(
    fleet: &Fleet,
    scenario: &Scenario,
    nodes: &mut Nodes,
    figures: &mut RunFigures,
    plan: &mut Option<PlannedPath>,
) -> Result<()> {
    let robots = scenario.fleet.robots.len();
    fleet.step(Command::Settings { settings: scenario.settings.clone(), pose: [0.0; 3] }).await?;
    // Robots on their own paths: the master's coordinated plan (how long the drive takes, and
    // every robot's planned poses for the report).
    if own_paths(&scenario.settings) {
        *plan = Some(fleet.plan().await?);
    }
    // The slaves need a few clock exchanges before init can lock their drives to master time.
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let reply = fleet.ask(&Command::Init).await?;
        let all: Vec<&Reply> = std::iter::once(&reply).chain(&reply.robots).collect();
        let waiting =
            all.iter().any(|r| !r.ok() && matches!(r.refusal(), Some(mprd_common::messages::Refusal::NoClockEstimate)));
        if reply.ok() || !waiting || Instant::now() > until {
            progress!("  {:<10} {}", "init", if reply.ok() { "ok" } else { "FAILED" });
            for r in &all {
                progress!("    {:<10} {}", r.robot, r.message());
            }
            if !reply.ok() {
                bail!("init failed");
            }
            break;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    }
    fleet.step(Command::Reference).await?;
    wait_for_clocks(fleet, scenario.settings.max_uncertainty_us).await?;
    fleet.step(Command::Align { at_us: 0 }).await?;
    fleet.step(Command::Start { at_us: 0 }).await?;
    let meters: Vec<(String, ProcessMeter)> = nodes
        .children
        .iter()
        .map(|(name, c)| (name.clone(), ProcessMeter::with_drives(c.id(), nodes.drive_pids(name))))
        .collect();
    let started: Vec<Option<CpuReading>> = meters.iter().map(|(_, m)| m.read()).collect();
    let s = &scenario.settings;
    let td = s.cycle_us as f64 * 1e-6;
    let total = match plan.as_ref().and_then(|p| p.own_paths.as_ref()) {
        Some(own) => (own.makespan_s / td).ceil() as u64,
        None => s.drive_cycles(),
    };
    let timeout = Duration::from_secs_f64(total as f64 * td + 60.0);
    let master_drift = scenario.clock(&scenario.fleet.robots[0].name).drift_ppm;
    let begun = Instant::now();
    let mut progress = Progress { tty: std::io::stderr().is_terminal(), last_line: Instant::now() };
    loop {
        tokio::time::sleep(Duration::from_millis(250)).await;
        if let Some(gone) = nodes.exited() {
            progress.done();
            bail!("{gone} during the drive; see its log");
        }
        let Ok(reply) = fleet.ask(&Command::Status).await else { continue };
        let st = statuses(&reply);
        let Some(master) = st.first() else { continue };
        if matches!(master.state, NodeState::Aligned | NodeState::Driving) && st.len() == robots {
            figures.clock_errors_us.extend(clock_errors(&st, master_drift));
        }
        if matches!(master.state, NodeState::Aligned | NodeState::Driving | NodeState::Stopped) {
            figures.sample(st.clone());
        }
        let late: u64 = st.iter().map(|s| s.late).sum();
        let missing: u64 = st.iter().map(|s| s.missing).sum();
        let underruns: u64 = st.iter().map(|s| s.pt_underruns).sum();
        let share = (master.cycles as f64 / (total as f64 + 1.0)).min(1.0);
        let bar: String = (0..20).map(|i| if (i as f64) < share * 20.0 { '#' } else { '.' }).collect();
        progress.show(&format!(
            "[{bar}] {:<8} cycle {:>5}  late {late}  missing {missing}  underruns {underruns}",
            master.state.name(),
            master.cycles
        ));
        if master.state == NodeState::Stopped && st.iter().all(|s| s.state == NodeState::Stopped) {
            progress.done();
            figures.statuses = st;
            figures.footprint = meters
                .iter()
                .zip(&started)
                .filter_map(|((name, m), start)| NodeFootprint::between(name, (*start)?, m.read()?, m.peak_rss_mib()))
                .collect();
            return Ok(());
        }
        if begun.elapsed() > timeout {
            progress.done();
            figures.statuses = st;
            bail!("the drive did not end within {:.0} s", timeout.as_secs_f64());
        }
    }
}

/// Writes the report files; returns the summary.
fn write_report(
    scenario: &Scenario,
    scenario_file: &Path,
    data: &DriveData,
    figures: &RunFigures,
    out: &Path,
) -> Result<Summary> {
    let plan = scenario.settings.plan().ok_or_else(|| anyhow!("the scenario has no path"))?;
    let path = plan.path().map_err(|e| anyhow!(e))?;
    let dt = scenario.settings.cycle_us as f64 * 1e-6;
    let planned = path.sample(dt, plan.mode);
    let initial = report::initial_pose(plan, &planned);
    let tracks = report::tracks(data, &scenario.fleet, initial);
    // The formation's lag, as the master plans with it.
    let lag_cycles = scenario.settings.clone().for_fleet(&scenario.fleet).drive_lag_cycles as usize;
    let summary =
        report::summarize(&scenario.name, plan, &planned, data, &scenario.fleet, &tracks, figures, lag_cycles);
    let title = format!("{} — tracking: {}", scenario.name, summary.tracking);
    let lag_s = lag_cycles as f64 * dt;
    let fleet = &scenario.fleet;
    let master_drift = scenario.clock(&fleet.robots[0].name).drift_ppm;
    let mut files = vec![
        ("drive.csv", report::csv(data, fleet, &tracks, &planned)),
        ("path.svg", report::path_svg(&title, plan, &planned, fleet, &tracks)),
        ("errors.svg", report::errors_svg(&format!("{title}: errors"), &planned, fleet, &tracks)),
        ("twist.svg", report::twist_svg(&format!("{title}: ξ_m and odometry"), data, &tracks, lag_s)),
    ];
    files.extend(wheel_and_timing_plots(&title, data, fleet, &tracks, figures, lag_s, master_drift));
    files.push(("summary.json", serde_json::to_string_pretty(&summary)? + "\n"));
    write_files(out, files)?;
    let poses: Vec<[f64; 3]> = planned.iter().map(|p| [p.x, p.y, p.theta]).collect();
    let mut context = mcap_context(scenario, scenario_file, &summary)?;
    context.statuses = figures.timeline.clone();
    crate::ros::record::write_drive(&out.join("drive.mcap"), &scenario.fleet, data, &poses, &context)?;
    Ok(summary)
}

/// The plots of every drive over its wheels and its timing: steering, speeds, following errors,
/// timing (`lag_s`: the drives' lag, s).
fn wheel_and_timing_plots(
    title: &str,
    data: &DriveData,
    fleet: &mprd_common::fleet::Fleet,
    tracks: &report::Tracks,
    figures: &RunFigures,
    lag_s: f64,
    master_drift: f64,
) -> [(&'static str, String); 4] {
    [
        ("steering.svg", report::steering_svg(&format!("{title}: steering angles"), data, fleet, tracks, lag_s)),
        ("speeds.svg", report::speeds_svg(&format!("{title}: wheel speeds"), data, fleet, tracks, lag_s)),
        ("following.svg", report::following_svg(&format!("{title}: following errors"), data, fleet, tracks, lag_s)),
        (
            "timing.svg",
            report::timing_svg(&format!("{title}: timing"), data, fleet, tracks, &figures.timeline, master_drift),
        ),
    ]
}

/// Writes every (file name, text) of `files` into `out`.
fn write_files(out: &Path, files: Vec<(&str, String)>) -> Result<()> {
    for (name, text) in files {
        let p = out.join(name);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}

/// Whether `settings` are of robots on their own paths (or phases of them), whose plan the
/// master makes.
fn own_paths(settings: &mprd_common::messages::Settings) -> bool {
    matches!(settings.source, CommandSource::Independent(_) | CommandSource::Phases(_))
}

/// Writes the report files of a drive of robots on their own paths (`own`: the master's plan,
/// sampled every `plan_cycle_us`); returns the summary.
fn write_own_paths_report(
    scenario: &Scenario,
    scenario_file: &Path,
    data: &DriveData,
    own: &OwnPathsPlan,
    plan_cycle_us: u32,
    figures: &RunFigures,
    out: &Path,
) -> Result<Summary> {
    use crate::own_paths;
    let settings = scenario.settings.clone().for_fleet(&scenario.fleet);
    let fleet = &scenario.fleet;
    let planned = own_paths::planned_poses(own, settings.cycle_us, plan_cycle_us);
    if planned.len() != fleet.robots.len() {
        bail!("the master's plan has {} robots, the fleet {}", planned.len(), fleet.robots.len());
    }
    let initial: Vec<Pose2> = fleet
        .robots
        .iter()
        .zip(&planned)
        .map(|(r, p)| {
            let start = p.first().copied().unwrap_or_default();
            let heading = settings.for_robot(&r.name).and_then(|s| s.plan().and_then(|p| p.initial_heading));
            Pose2::new(start.x, start.y, heading.unwrap_or(start.theta))
        })
        .collect();
    let tracks = own_paths::tracks(data, fleet, &initial);
    let lag_cycles = settings.drive_lag_cycles as usize;
    let tracking = match settings.independent().and_then(|i| i.robots.first()).map(|r| r.plan.tracking) {
        Some(mprd_common::tracking::TrackingMethod::Predecessor) => "predecessor",
        _ => "mprd",
    };
    let summary = own_paths::summarize(
        &scenario.name,
        tracking.to_string(),
        own,
        &planned,
        data,
        fleet,
        &tracks,
        figures,
        lag_cycles,
    );
    let title = format!("{} — {}", scenario.name, summary.mode_text);
    let dt = settings.cycle_us as f64 * 1e-6;
    let lag_s = lag_cycles as f64 * dt;
    let master_drift = scenario.clock(&fleet.robots[0].name).drift_ppm;
    let mut files = vec![
        ("drive.csv", own_paths::csv(fleet, &planned, &tracks)),
        ("path.svg", own_paths::path_svg(&title, fleet, &planned, &tracks, dt)),
        ("errors.svg", own_paths::errors_svg(&format!("{title}: errors"), fleet, &planned, &tracks)),
    ];
    files.extend(wheel_and_timing_plots(&title, data, fleet, &tracks, figures, lag_s, master_drift));
    files.push(("summary.json", serde_json::to_string_pretty(&summary)? + "\n"));
    write_files(out, files)?;
    let mut context = mcap_context(scenario, scenario_file, &summary)?;
    context.statuses = figures.timeline.clone();
    crate::ros::record::write_drive(&out.join("drive.mcap"), fleet, data, &[], &context)?;
    Ok(summary)
}

/// What `drive.mcap` says about its drive: metadata `mprd` (versions, scenario, mode, cycle
/// time), `settings` (the settings as the nodes got them, JSON), and the scenario file, the
/// fleet file and summary.json attached.
fn mcap_context(
    scenario: &Scenario,
    scenario_file: &Path,
    summary: &Summary,
) -> Result<crate::ros::record::DriveContext> {
    let mprd = [
        ("mprd_version", env!("CARGO_PKG_VERSION").to_string()),
        ("schema_version", mprd_node::wire::SCHEMA_VERSION.to_string()),
        ("scenario", scenario.name.clone()),
        ("scenario_file", scenario_file.display().to_string()),
        ("fleet", scenario.fleet.name.clone()),
        ("fleet_file", scenario.fleet_file.display().to_string()),
        ("cycle_ms", format!("{}", scenario.settings.cycle_us as f64 / 1000.0)),
        ("mode", summary.mode_text.clone()),
        ("tracking", summary.tracking.clone()),
    ];
    let settings = [("json", serde_json::to_string(&scenario.settings)?)];
    let read = |p: &Path| std::fs::read(p).with_context(|| format!("cannot read {} to attach it", p.display()));
    let name_of =
        |p: &Path| p.file_name().map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into_owned());
    Ok(crate::ros::record::DriveContext {
        metadata: vec![
            ("mprd".into(), mprd.iter().map(|(k, v)| (k.to_string(), v.clone())).collect()),
            ("settings".into(), settings.iter().map(|(k, v)| (k.to_string(), v.clone())).collect()),
        ],
        attachments: vec![
            (format!("scenario/{}", name_of(scenario_file)), "application/toml".into(), read(scenario_file)?),
            (
                format!("fleet/{}", name_of(&scenario.fleet_file)),
                "application/toml".into(),
                read(&scenario.fleet_file)?,
            ),
            ("summary.json".into(), "application/json".into(), serde_json::to_vec_pretty(summary)?),
        ],
        statuses: Vec::new(),
    })
}

/// Runs the scenario at `path`, writing the results to `out`; `tracking` overrides the law.
pub async fn launch(path: &Path, out: &Path, options: &LaunchOptions) -> Result<Summary> {
    let scenario = Scenario::load(path, options.tracking.as_deref())?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let length = match scenario.settings.source {
        CommandSource::Phases(ref p) => format!("{} phases", p.phases.len()),
        CommandSource::Independent(_) => "on their own paths".to_string(),
        _ => format!("{} drive cycles", scenario.settings.drive_cycles()),
    };
    progress!(
        "mprd-host launch: scenario '{}' ({} robots, {length} of {:.1} ms), results in {}",
        scenario.name,
        scenario.fleet.robots.len(),
        scenario.settings.cycle_us as f64 / 1000.0,
        out.display()
    );
    if !scenario.description.is_empty() {
        progress!("  {}", scenario.description.trim());
    }
    // The free port is only free when it is picked: if another process takes it before the
    // master binds it, start again on another.
    let mut attempt = 0;
    let (mut nodes, fleet, endpoint) = loop {
        attempt += 1;
        let endpoint = format!("tcp/127.0.0.1:{}", free_port()?);
        let mut nodes = start_nodes(&scenario, out, &endpoint, options.rt_priority)?;
        let session = session::open(None, &Endpoints { listen: vec![], connect: vec![endpoint.clone()] }).await?;
        let fleet =
            Fleet { session, key: keys::master_command(&scenario.fleet.name), name: scenario.fleet.name.clone() };
        match wait_ready(&fleet, scenario.fleet.robots.len(), &mut nodes).await {
            Ok(()) => break (nodes, fleet, endpoint),
            Err(e) => {
                let log =
                    std::fs::read_to_string(out.join("logs").join(format!("{}.log", scenario.fleet.robots[0].name)))
                        .unwrap_or_default();
                let _ = fleet.session.close().await;
                nodes.shut_down(Duration::from_secs(2));
                if attempt < 3 && log.contains("Address already in use") {
                    eprintln!("mprd-host: {endpoint} was taken meanwhile; starting again on another port");
                    continue;
                }
                return Err(e);
            }
        }
    };
    let mut viewer = match options.view {
        Some(port) => Some(start_view(&scenario.fleet.name, &endpoint, port, out).await?),
        None => None,
    };
    let mut figures = RunFigures::default();
    let mut plan = None;
    let outcome = drive(&fleet, &scenario, &mut nodes, &mut figures, &mut plan).await;
    // Whatever happened, the recorded data is fetched and written before the nodes go.
    let data = fleet.data().await;
    let _ = fleet.ask(&Command::Stop).await;
    if figures.statuses.is_empty() {
        if let Ok(reply) = fleet.ask(&Command::Status).await {
            figures.statuses = statuses(&reply);
        }
    }
    let _ = fleet.session.close().await;
    if let Some(v) = viewer.as_mut() {
        v.shut_down(Duration::from_secs(2));
    }
    nodes.shut_down(Duration::from_secs(5));
    let data = match (data, &outcome) {
        (Ok(d), _) => d,
        (Err(e), Err(first)) => bail!("{first:#}; and no drive data: {e:#}"),
        (Err(e), Ok(())) => return Err(e),
    };
    let raw = out.join("drive-data.json");
    std::fs::write(&raw, serde_json::to_vec(&data)?).with_context(|| format!("cannot write {}", raw.display()))?;
    if data.cycles.is_empty() {
        outcome?;
        bail!("the master recorded no cycles");
    }
    let summary = match plan.as_ref().and_then(|p| p.own_paths.as_ref().map(|own| (p.cycle_us, own))) {
        Some((plan_cycle_us, own)) => {
            write_own_paths_report(&scenario, path, &data, own, plan_cycle_us, &figures, out)?
        }
        None => write_report(&scenario, path, &data, &figures, out)?,
    };
    progress!("{}", report::table(&summary));
    let mut pictures = vec!["path.svg", "errors.svg", "steering.svg", "speeds.svg", "following.svg"];
    if summary.own_paths.is_none() {
        pictures.push("twist.svg");
    }
    pictures.push("timing.svg");
    let dir = out.display();
    progress!(
        "  pictures: {}; data: {dir}/drive.csv, {dir}/summary.json, {dir}/drive.mcap (ROS 2 types: Foxglove, \
         PlotJuggler, ros2 bag)",
        pictures.iter().map(|p| format!("{dir}/{p}")).collect::<Vec<_>>().join(", ")
    );
    if scenario.can_log {
        progress!("  CAN traffic (candump -l, master time): {}/can/<robot>.log", out.display());
    }
    outcome?;
    if let Some(why) = &summary.stop_reason {
        bail!("the drive was stopped (the report has what was recorded): {why}");
    }
    let planned = match summary.own_paths.as_ref() {
        Some(own) => (own.makespan_s / (scenario.settings.cycle_us as f64 * 1e-6)).ceil() as u64,
        None => scenario.settings.drive_cycles(),
    };
    if summary.cycles < planned {
        bail!(
            "the drive ended after {} of its {planned} cycles (the report has what was recorded): {}",
            summary.cycles,
            if summary.events.is_empty() { "no event recorded".to_string() } else { summary.events.join("; ") }
        );
    }
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::Role;

    fn status(robot: &str, local: f64, true_us: f64, offset: f64) -> Status {
        Status {
            robot: robot.into(),
            local_us: local,
            true_us,
            role: Role::Slave,
            state: NodeState::Driving,
            clock_offset_us: offset,
            clock_uncertainty_us: 10.0,
            cycles: 0,
            late: 0,
            missing: 0,
            pt_underruns: 0,
            rows_behind: 0,
            reconfigured: 0,
            reconfigured_max_distance: 0.0,
            tracking_law: None,
            bus_load_max: None,
            stall_max_us: 0,
            stalls: 0,
            cycle_late_max_us: 0,
            cycle_blocked_max_us: 0,
            start_held_us: 0,
            realtime: String::new(),
            stop_reason: None,
            began_true_us: None,
            teleop_holder: None,
            wheels: vec![],
            faults: vec![],
        }
    }

    #[test]
    fn clock_errors_compare_the_estimate_with_the_masters_true_clock() {
        // Master: 1000 µs ahead of true time, 100 ppm fast. Slave: 5000 µs behind true time.
        let master = status("m", 1_000_000.0 + 1000.0, 1_000_000.0, 0.0);
        // 10 s later in true time the master is 1000 µs more ahead; a perfect estimate is
        // master − local = (t + 2000) − (t − 5000) = 7000 µs; this one says 7030.
        let t = 11_000_000.0;
        let slave = status("s", t - 5000.0, t, 7030.0);
        let e = clock_errors(&[master, slave], 100.0);
        assert_eq!(e.len(), 1);
        assert!((e[0] - 30.0).abs() < 1e-6, "{e:?}");
    }
}
