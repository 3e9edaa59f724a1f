//! Helpers for mprd's multi-process integration tests: find (and build once) the workspace's
//! binaries, run them, and locate the example files in `deploy/`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The workspace root (the parent of this crate).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().map(Path::to_path_buf).unwrap_or_default()
}

/// A file under `deploy/examples/`.
pub fn example(name: &str) -> PathBuf {
    workspace_root().join("deploy").join("examples").join(name)
}

/// Builds the workspace binaries once per test process, in the profile the tests run in, and
/// with the test targets selected too (`--tests`): the features cargo unifies are then those of
/// `cargo test --workspace` itself (the drives' tests add tokio's `test-util`), so the binaries
/// reuse every library the test build made instead of building Zenoh, tokio and mprd's crates
/// a second time in another feature set (which took ~2 minutes of the first test that needs a
/// binary on a fresh clone).
fn build_binaries() -> Result<PathBuf, String> {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BUILT
        .get_or_init(|| {
            // The test executable lives in target/<profile>/deps/.
            let exe = std::env::current_exe().map_err(|e| format!("no current exe: {e}"))?;
            let profile_dir = exe
                .parent()
                .and_then(Path::parent)
                .ok_or_else(|| format!("unexpected test executable path {}", exe.display()))?
                .to_path_buf();
            let mut cmd = Command::new(env!("CARGO"));
            cmd.current_dir(workspace_root()).args(["build", "--quiet", "--workspace", "--bins", "--tests"]);
            // Not the variables cargo set for this test process: build scripts that track them
            // (ring's reads CARGO_MANIFEST_DIR and CARGO_PKG_*) would see other values than in
            // the `cargo test` that built the libraries, rerun, and rebuild everything above them
            // (rustls, QUIC, Zenoh, mprd: ~2 minutes of every test run, both ways).
            for (key, _) in std::env::vars_os() {
                let key = key.to_string_lossy();
                let per_crate = ["CARGO_PKG_", "CARGO_MANIFEST_", "CARGO_CRATE_", "CARGO_BIN_", "CARGO_TARGET_TMPDIR"]
                    .iter()
                    .any(|p| key.starts_with(p))
                    || key == "CARGO_PRIMARY_PACKAGE";
                if per_crate {
                    cmd.env_remove(key.as_ref());
                }
            }
            if profile_dir.file_name().is_some_and(|n| n == "release") {
                cmd.arg("--release");
            }
            let status = cmd.status().map_err(|e| format!("cannot run cargo: {e}"))?;
            if !status.success() {
                return Err(format!("cargo build --bins failed: {status}"));
            }
            Ok(profile_dir)
        })
        .clone()
}

/// The path of workspace binary `name` (e.g. "mprd-host"), built if needed.
pub fn binary(name: &str) -> PathBuf {
    match build_binaries() {
        Ok(dir) => dir.join(name),
        Err(e) => panic!("cannot build the workspace binaries: {e}"),
    }
}

/// Runs binary `name` with `args` and returns its output; a run longer than two minutes is
/// killed and fails the test instead of hanging it.
pub fn run(name: &str, args: &[&str]) -> Output {
    let path = binary(name);
    let child = Command::new(&path)
        .args(args)
        .stdin(std::process::Stdio::null())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn();
    let mut child = match child {
        Ok(c) => c,
        Err(e) => panic!("cannot start {}: {e}", path.display()),
    };
    // Both pipes are read while the child runs: one that writes more than a pipe holds (a
    // shell's completion script) would otherwise wait for a reader forever.
    let drain = |pipe: Option<Box<dyn std::io::Read + Send>>| {
        std::thread::spawn(move || {
            let mut bytes = Vec::new();
            if let Some(mut p) = pipe {
                let _ = p.read_to_end(&mut bytes);
            }
            bytes
        })
    };
    let stdout = drain(child.stdout.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>));
    let stderr = drain(child.stderr.take().map(|p| Box::new(p) as Box<dyn std::io::Read + Send>));
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(120);
    let status = loop {
        match child.try_wait() {
            Ok(Some(status)) => break status,
            Ok(None) if std::time::Instant::now() > deadline => {
                let _ = child.kill();
                panic!("{name} {args:?} did not finish within two minutes");
            }
            Ok(None) => std::thread::sleep(std::time::Duration::from_millis(20)),
            Err(e) => panic!("waiting for {name}: {e}"),
        }
    };
    let read =
        |t: std::thread::JoinHandle<Vec<u8>>| t.join().unwrap_or_else(|_| panic!("reading the output of {name}"));
    Output { status, stdout: read(stdout), stderr: read(stderr) }
}

/// Runs `mprd-host` with `args`: whether it succeeded, and its stdout and stderr.
pub fn host(args: &[&str]) -> (bool, String) {
    let out = run("mprd-host", args);
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

/// A child process that is killed when dropped.
pub struct Node {
    child: std::process::Child,
    /// What was started, for messages.
    pub name: String,
    /// Where its stdout and stderr go (none for [`Node::start_unread`]).
    log: Option<PathBuf>,
}

impl Node {
    /// Starts workspace binary `name` with `args`, output to files under the temp dir.
    pub fn start(name: &str, args: &[&str]) -> Node {
        Node::start_program(&binary(name), name, args)
    }

    /// Starts program `path` (any, e.g. a Python client) as `name`, like [`Node::start`].
    pub fn start_program(path: &Path, name: &str, args: &[&str]) -> Node {
        Node::start_in(None, path, name, args)
    }

    /// [`Node::start_program`] in working directory `dir` (this process's if `None`).
    pub fn start_in(dir: Option<&Path>, path: &Path, name: &str, args: &[&str]) -> Node {
        static STARTED: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let path = path.to_path_buf();
        let n = STARTED.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        let log = std::env::temp_dir().join(format!("mprd-test-{}-{}-{n}.log", name, std::process::id()));
        let out = std::fs::File::create(&log).ok();
        let mut cmd = Command::new(&path);
        cmd.args(args).stdin(std::process::Stdio::null());
        if let Some(d) = dir {
            cmd.current_dir(d);
        }
        if let Some(f) = out {
            if let Ok(g) = f.try_clone() {
                cmd.stdout(f).stderr(g);
            }
        }
        match cmd.spawn() {
            Ok(child) => Node { child, name: name.to_string(), log: Some(log) },
            Err(e) => panic!("cannot start {}: {e}", path.display()),
        }
    }

    /// The last line of its log that is a JSON object (what a client prints as it ends).
    pub fn last_json(&self) -> Option<serde_json::Value> {
        self.log_text()
            .lines()
            .rev()
            .find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok().filter(|v| v.is_object()))
    }

    /// What the process has written to its log so far (empty for [`Node::start_unread`]).
    pub fn log_text(&self) -> String {
        self.log
            .as_ref()
            .and_then(|p| std::fs::read(p).ok())
            .map(|b| String::from_utf8_lossy(&b).into_owned())
            .unwrap_or_default()
    }

    /// Waits up to `within` until the process listens on `port` (TCP or UDP, e.g. for QUIC),
    /// failing with its log if it exits first or never does.
    pub fn wait_listening(&mut self, port: u16, within: std::time::Duration) {
        self.wait_until(&format!("listened on port {port}"), within, |node| node.listen_ports().contains(&port));
    }

    /// Waits up to `within` until the process's log contains `text`, failing with the log if it
    /// exits first or never writes it.
    pub fn wait_log(&mut self, text: &str, within: std::time::Duration) {
        self.wait_until(&format!("logged '{text}'"), within, |node| node.log_text().contains(text));
    }

    /// Waits up to `within` until `done` holds for the process (polled every 20 ms), failing
    /// with its log and `what` never happened if it exits first or the time runs out.
    fn wait_until(&mut self, what: &str, within: std::time::Duration, done: impl Fn(&Node) -> bool) {
        let deadline = std::time::Instant::now() + within;
        while !done(self) {
            assert!(self.running(), "{} exited before it {what}:\n{}", self.name, self.log_text());
            assert!(
                std::time::Instant::now() < deadline,
                "{} never {what} within {within:?}:\n{}",
                self.name,
                self.log_text()
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }

    /// Starts workspace binary `name` with `args` and `env`, its stdout and stderr pipes that
    /// nobody reads: once they are full (64 KiB), a write to them blocks.
    pub fn start_unread(name: &str, args: &[&str], env: &[(&str, &str)]) -> Node {
        let path = binary(name);
        let mut cmd = Command::new(&path);
        cmd.args(args)
            .envs(env.iter().copied())
            .stdin(std::process::Stdio::null())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped());
        match cmd.spawn() {
            Ok(child) => Node { child, name: name.to_string(), log: None },
            Err(e) => panic!("cannot start {}: {e}", path.display()),
        }
    }

    /// Kills the process now (like a crash).
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// The TCP ports the process listens on and the UDP ports it has bound (read from Linux's
    /// /proc: its socket descriptors against /proc/net/{tcp,tcp6,udp,udp6}).
    pub fn listen_ports(&self) -> Vec<u16> {
        let mut ports = self.tcp_listen_ports();
        ports.extend(self.sockets_in(&["/proc/net/udp", "/proc/net/udp6"], None));
        ports
    }

    /// The TCP ports the process listens on (read from Linux's /proc: its socket descriptors
    /// against the listening sockets of /proc/net/tcp and tcp6).
    pub fn tcp_listen_ports(&self) -> Vec<u16> {
        self.sockets_in(&["/proc/net/tcp", "/proc/net/tcp6"], Some("0A"))
    }

    /// The local ports of the process's sockets listed in the /proc/net `tables`, in socket state
    /// `state` if given (0A: LISTEN).
    fn sockets_in(&self, tables: &[&str], state: Option<&str>) -> Vec<u16> {
        let pid = self.child.id();
        let mut inodes = std::collections::HashSet::new();
        for entry in std::fs::read_dir(format!("/proc/{pid}/fd")).into_iter().flatten().flatten() {
            if let Ok(target) = std::fs::read_link(entry.path()) {
                let target = target.to_string_lossy().to_string();
                if let Some(inode) = target.strip_prefix("socket:[").and_then(|r| r.strip_suffix(']')) {
                    inodes.insert(inode.to_string());
                }
            }
        }
        let mut ports = Vec::new();
        for table in tables {
            for line in std::fs::read_to_string(table).unwrap_or_default().lines().skip(1) {
                let f: Vec<&str> = line.split_whitespace().collect();
                // local_address is field 1 (ADDR:PORT in hex), st field 3 (0A: LISTEN), inode 9.
                if f.len() > 9 && state.is_none_or(|s| f[3] == s) && inodes.contains(f[9]) {
                    if let Some(port) = f[1].rsplit(':').next().and_then(|p| u16::from_str_radix(p, 16).ok()) {
                        ports.push(port);
                    }
                }
            }
        }
        ports
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Holds the process for `d` (SIGSTOP, then SIGCONT), as a machine that stops running it
    /// would: every thread stops, the simulated drives inside it included.
    pub fn hold(&self, d: std::time::Duration) {
        let Ok(pid) = libc::pid_t::try_from(self.child.id()) else { panic!("pid {} out of range", self.child.id()) };
        // SAFETY: kill(2) with a pid this test started and still owns (not yet waited for).
        let stopped = unsafe { libc::kill(pid, libc::SIGSTOP) };
        assert_eq!(stopped, 0, "cannot stop {}", self.name);
        std::thread::sleep(d);
        // SAFETY: as above.
        let resumed = unsafe { libc::kill(pid, libc::SIGCONT) };
        assert_eq!(resumed, 0, "cannot resume {}", self.name);
    }
}

impl Node {
    /// Sends SIGTERM (what `systemctl stop` sends) and waits up to `within` for the process to
    /// exit; its exit status, or `None` if it did not exit in time.
    pub fn terminate(&mut self, within: std::time::Duration) -> Option<std::process::ExitStatus> {
        let Ok(pid) = libc::pid_t::try_from(self.child.id()) else { panic!("pid {} out of range", self.child.id()) };
        // SAFETY: kill(2) with a pid this test started and still owns (not yet waited for).
        let sent = unsafe { libc::kill(pid, libc::SIGTERM) };
        assert_eq!(sent, 0, "cannot send SIGTERM to {}", self.name);
        self.wait_exit(within)
    }

    /// The process's resident memory (KiB, VmRSS from /proc), 0 if it cannot be read.
    pub fn rss_kib(&self) -> u64 {
        std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))
            .ok()
            .and_then(|s| {
                s.lines().find(|l| l.starts_with("VmRSS:")).and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
            })
            .unwrap_or(0)
    }

    /// Waits up to `within` for the process to exit by itself; its exit status, or `None`.
    pub fn wait_exit(&mut self, within: std::time::Duration) -> Option<std::process::ExitStatus> {
        let deadline = std::time::Instant::now() + within;
        while std::time::Instant::now() < deadline {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some(status);
            }
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        None
    }

    /// Stops the process (SIGSTOP) until [`Node::resume`] or its drop: a frozen node, or a peer
    /// that stops reading its socket.
    pub fn freeze(&self) {
        let Ok(pid) = libc::pid_t::try_from(self.child.id()) else { panic!("pid {} out of range", self.child.id()) };
        // SAFETY: as in `hold`.
        assert_eq!(unsafe { libc::kill(pid, libc::SIGSTOP) }, 0, "cannot stop {}", self.name);
    }

    /// Resumes a frozen process (SIGCONT).
    pub fn resume(&self) {
        let Ok(pid) = libc::pid_t::try_from(self.child.id()) else { panic!("pid {} out of range", self.child.id()) };
        // SAFETY: as in `hold`.
        assert_eq!(unsafe { libc::kill(pid, libc::SIGCONT) }, 0, "cannot resume {}", self.name);
    }
}

impl Drop for Node {
    fn drop(&mut self) {
        // A frozen process cannot die of SIGKILL until it runs again on some systems' tooling;
        // resume it first (harmless when it runs).
        if let Ok(pid) = libc::pid_t::try_from(self.child.id()) {
            // SAFETY: as in `hold`.
            unsafe { libc::kill(pid, libc::SIGCONT) };
        }
        self.kill();
    }
}

/// A TCP proxy on loopback between a node and the endpoint it connects to, that can cut the
/// link (both directions stop moving, as in a network partition) and restore it: fault
/// injection in user space, for machines without `tc netem`.
pub struct LinkCut {
    /// The port to connect to instead of the target's.
    pub port: u16,
    cut: std::sync::Arc<std::sync::atomic::AtomicBool>,
    done: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl LinkCut {
    /// A proxy listening on 127.0.0.1:`port` that forwards every connection to `target`
    /// (`host:port`).
    pub fn new(port: u16, target: &str) -> LinkCut {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::Arc;
        let listener =
            std::net::TcpListener::bind(("127.0.0.1", port)).unwrap_or_else(|e| panic!("proxy port {port}: {e}"));
        let _ = listener.set_nonblocking(true);
        let cut = Arc::new(AtomicBool::new(false));
        let done = Arc::new(AtomicBool::new(false));
        let (c, d, target) = (cut.clone(), done.clone(), target.to_string());
        std::thread::spawn(move || {
            while !d.load(Ordering::SeqCst) {
                match listener.accept() {
                    Ok((inbound, _)) => {
                        let _ = inbound.set_nonblocking(false);
                        let Ok(outbound) = std::net::TcpStream::connect(&target) else { continue };
                        for (from, to) in
                            [(inbound.try_clone(), outbound.try_clone()), (outbound.try_clone(), inbound.try_clone())]
                        {
                            let (Ok(mut from), Ok(mut to)) = (from, to) else { continue };
                            let (c, d) = (c.clone(), d.clone());
                            let _ = from.set_read_timeout(Some(std::time::Duration::from_millis(5)));
                            std::thread::spawn(move || {
                                use std::io::{Read, Write};
                                let mut buf = [0u8; 16 * 1024];
                                while !d.load(Ordering::SeqCst) {
                                    if c.load(Ordering::SeqCst) {
                                        std::thread::sleep(std::time::Duration::from_millis(5));
                                        continue;
                                    }
                                    match from.read(&mut buf) {
                                        Ok(0) => break,
                                        Ok(n) => {
                                            if to.write_all(&buf[..n]).is_err() {
                                                break;
                                            }
                                        }
                                        Err(e)
                                            if matches!(
                                                e.kind(),
                                                std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                                            ) => {}
                                        Err(_) => break,
                                    }
                                }
                                let _ = to.shutdown(std::net::Shutdown::Both);
                            });
                        }
                    }
                    Err(_) => std::thread::sleep(std::time::Duration::from_millis(5)),
                }
            }
        });
        LinkCut { port, cut, done }
    }

    /// Cuts the link (nothing moves either way) or restores it.
    pub fn set_cut(&self, cut: bool) {
        self.cut.store(cut, std::sync::atomic::Ordering::SeqCst);
    }
}

impl Drop for LinkCut {
    fn drop(&mut self) {
        self.done.store(true, std::sync::atomic::Ordering::SeqCst);
    }
}

/// The ports tests hand out: below Linux's ephemeral range (`ip_local_port_range`, 32768–60999
/// by default), so that the OS never gives one of them to an outgoing connection or to a
/// listener on port 0 meanwhile.
const TEST_PORTS: std::ops::Range<u16> = 20_000..32_000;

/// A loopback port for a test's listener (Zenoh, a proxy): the same for the same `salt` within
/// one test process, different for different salts, and free for TCP and UDP (QUIC) when it is
/// first handed out. Each test process starts at its own place in [`TEST_PORTS`] and takes the
/// next free port from there.
pub fn port(salt: u16) -> u16 {
    static GIVEN: std::sync::Mutex<std::collections::BTreeMap<u16, u16>> =
        std::sync::Mutex::new(std::collections::BTreeMap::new());
    let mut given = GIVEN.lock().unwrap_or_else(|p| p.into_inner());
    if let Some(&p) = given.get(&salt) {
        return p;
    }
    let span = TEST_PORTS.end - TEST_PORTS.start;
    let start = ((std::process::id() % 300) as u16) * 40 + salt % 40;
    let free = |p: u16| {
        std::net::TcpListener::bind(("127.0.0.1", p)).is_ok() && std::net::UdpSocket::bind(("127.0.0.1", p)).is_ok()
    };
    for i in 0..span {
        let p = TEST_PORTS.start + (start + i) % span;
        if !given.values().any(|&q| q == p) && free(p) {
            given.insert(salt, p);
            return p;
        }
    }
    panic!("no free loopback port in {TEST_PORTS:?}")
}

/// How a [`Trio`] is started.
#[derive(Debug, Clone, Default)]
pub struct TrioOptions {
    /// The master listens on `tcp/127.0.0.1:port(salt)`.
    pub salt: u16,
    /// Where the rear slave connects (default: the master; or a proxy in front of it).
    pub rear_connect: Option<String>,
    /// The master logs at debug level into pipes nobody reads (instead of a log file).
    pub master_unread: bool,
    /// More arguments for every node (e.g. `--json-mirror`).
    pub extra: Vec<String>,
    /// The master's network arguments instead of `--listen tcp/127.0.0.1:port(salt)` (e.g.
    /// `--connect` to a router, listening nowhere).
    pub master_net: Option<Vec<String>>,
    /// Where both slaves connect (default: the master); `rear_connect` still decides the rear's.
    pub slaves_connect: Option<String>,
    /// Where the operator's tools connect (default: the master), kept as [`Trio::endpoint`].
    pub tools_connect: Option<String>,
    /// The slaves' clock uncertainty (µs) below which the fleet counts as up (default 1000, what
    /// direct links on loopback reach; router hops lengthen the exchanges' round trips).
    pub settled_uncertainty_us: Option<f64>,
    /// More arguments for the rear slave only (e.g. `--drive socketcand:…`).
    pub rear_extra: Vec<String>,
    /// The master's fleet file (default `deploy/examples/trio.toml`; its fleet must be `trio`).
    pub fleet_file: Option<PathBuf>,
    /// The rear slave's model file (default `deploy/examples/robot2.toml`).
    pub rear_model: Option<PathBuf>,
}

/// The statuses of fleet `trio` from its master at `endpoint` (`mprd-host status --json`), which
/// must answer.
pub fn statuses_at(endpoint: &str) -> Vec<serde_json::Value> {
    let (ok, text) = host(&["status", "--fleet", "trio", "--connect", endpoint, "--json"]);
    assert!(ok, "status failed: {text}");
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("status is not JSON ({e}): {text}"))
}

/// The `trio` fleet of `deploy/examples` as real processes on loopback: a master and two slaves
/// (`front`, `rear`) with simulated drives and clocks 500 ms off and drifting ±100 ppm.
pub struct Trio {
    /// The master's endpoint.
    pub endpoint: String,
    /// Master, front, rear.
    pub nodes: Vec<Node>,
    /// Where the master records its drives (`drive-NNN.mprd`).
    pub data_dir: PathBuf,
    /// Processes that belong to the fleet besides its nodes (CAN hubs, drive simulators), ended
    /// with it.
    pub helpers: Vec<Node>,
}

/// Starts `mprd-can-hub` on a free loopback port with `args` (faults); returns it and its port.
pub fn can_hub(args: &[&str]) -> (Node, u16) {
    let mut all = vec!["--listen", "127.0.0.1:0"];
    all.extend(args);
    let mut hub = Node::start("mprd-can-hub", &all);
    hub.wait_log(mprd_node::hub_ready::READY_PREFIX, std::time::Duration::from_secs(20));
    let text = hub.log_text();
    let port = mprd_node::hub_ready::port_of_ready_line(&text).unwrap_or_else(|| panic!("no port in: {text}"));
    (hub, port)
}

impl Trio {
    /// Starts the trio and waits until the master answers for both slaves and their clock
    /// estimates have settled (uncertainty below 1 ms, as an operator would before a
    /// time-triggered start).
    pub fn start(o: &TrioOptions) -> Trio {
        let listen = format!("tcp/127.0.0.1:{}", port(o.salt));
        let endpoint = o.tools_connect.clone().unwrap_or_else(|| listen.clone());
        let trio = o.fleet_file.clone().unwrap_or_else(|| example("trio.toml")).display().to_string();
        let robot2 = example("robot2.toml").display().to_string();
        let rear_model = o.rear_model.clone().unwrap_or_else(|| example("robot2.toml")).display().to_string();
        let extra: Vec<&str> = o.extra.iter().map(String::as_str).collect();
        let data_dir = std::env::temp_dir().join(format!("mprd-trio-{}-{}", o.salt, std::process::id()));
        let _ = std::fs::remove_dir_all(&data_dir);
        let data = data_dir.display().to_string();
        let net: Vec<&str> = match &o.master_net {
            Some(args) => args.iter().map(String::as_str).collect(),
            None => vec!["--listen", &listen],
        };
        let mut master_args = vec!["--fleet", &trio, "--clock-offset-ms", "0", "--data-dir", &data];
        master_args.extend(&net);
        master_args.extend(&extra);
        let mut master = if o.master_unread {
            Node::start_unread("mprd-master", &master_args, &[("RUST_LOG", "debug")])
        } else {
            Node::start("mprd-master", &master_args)
        };
        if o.master_net.is_none() {
            master.wait_listening(port(o.salt), std::time::Duration::from_secs(20));
        }
        let slave = |robot: &str, model: &str, connect: &str, offset: &str, drift: &str, own: &[String]| {
            let mut args = vec!["--model", model, "--robot", robot, "--fleet", "trio", "--connect", connect];
            args.extend(["--clock-offset-ms", offset, "--clock-drift-ppm", drift]);
            args.extend(&extra);
            args.extend(own.iter().map(String::as_str));
            Node::start("mprd-slave", &args)
        };
        let slaves_connect = o.slaves_connect.clone().unwrap_or_else(|| listen.clone());
        let front = slave("front", &robot2, &slaves_connect, "500", "100", &[]);
        let rear_connect = o.rear_connect.as_deref().unwrap_or(&slaves_connect);
        let rear = slave("rear", &rear_model, rear_connect, "-500", "-100", &o.rear_extra);
        let fleet = Trio { endpoint, nodes: vec![master, front, rear], data_dir, helpers: Vec::new() };
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        let settled = o.settled_uncertainty_us.unwrap_or(1000.0);
        loop {
            let (ok, text) = host(&["status", "--fleet", "trio", "--connect", &fleet.endpoint, "--json"]);
            let settled = ok
                && serde_json::from_str::<Vec<serde_json::Value>>(&text).is_ok_and(|s| {
                    s.len() == 3 && s.iter().all(|r| r["clock_uncertainty_us"].as_f64().is_some_and(|u| u < settled))
                });
            if settled {
                break;
            }
            assert!(std::time::Instant::now() < deadline, "the fleet did not come up: {text}");
            std::thread::sleep(std::time::Duration::from_millis(500));
        }
        fleet
    }

    /// Waits `first_look`, then until every robot has stopped (the drive and its run-out ended,
    /// within 30 s), and returns the statuses.
    pub fn until_stopped(&self, first_look: std::time::Duration) -> Vec<serde_json::Value> {
        // Asking for status starts a process; do not load the two cores while the fleet drives.
        std::thread::sleep(first_look);
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(30);
        loop {
            let s = statuses_at(&self.endpoint);
            if s.iter().all(|r| r["state"] == "stopped") {
                return s;
            }
            assert!(std::time::Instant::now() < deadline, "the drive did not end: {s:?}");
            std::thread::sleep(std::time::Duration::from_millis(1000));
        }
    }

    /// The master's recording of the drive (`mprd-host data`), as JSON (`name` tells the
    /// temporary file apart).
    pub fn drive_data(&self, name: &str) -> serde_json::Value {
        let out = std::env::temp_dir().join(format!("mprd-data-{name}-{}.json", std::process::id()));
        let out_s = out.display().to_string();
        let (ok, text) = host(&["data", "--fleet", "trio", "--connect", &self.endpoint, "--out", &out_s]);
        assert!(ok, "{text}");
        let data = serde_json::from_str(&std::fs::read_to_string(&out).expect("data file")).expect("JSON");
        let _ = std::fs::remove_file(&out);
        data
    }

    /// Runs `steps` (`settings` with the settings file `settings`, else the command of that
    /// name) with `mprd-host`, each of which must succeed.
    pub fn sequence(&self, settings: &Path, steps: &[&str]) {
        let settings = settings.display().to_string();
        for step in steps {
            let (ok, text) = if *step == "settings" {
                host(&["settings", &settings, "--fleet", "trio", "--connect", &self.endpoint])
            } else {
                host(&[step, "--fleet", "trio", "--connect", &self.endpoint])
            };
            assert!(ok, "{step} failed:\n{text}");
        }
    }
}

/// The Python interpreter of a virtual environment with the clients of `tests/py/requirements.txt`
/// (the stock Zenoh client `eclipse-zenoh` of the workspace's Zenoh version, the MCAP readers,
/// rosbags, jsonschema, yourdfpy, python-can, python-canopen): `$MPRD_PYTHON` if set (CI makes one), else `target/py-zenoh`, created
/// on first use from PyPI.
pub fn python_with_zenoh() -> PathBuf {
    static PYTHON: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let made = PYTHON.get_or_init(|| {
        if let Some(p) = std::env::var_os("MPRD_PYTHON") {
            return Ok(PathBuf::from(p));
        }
        let venv = workspace_root().join("target").join("py-zenoh");
        let python = venv.join("bin").join("python");
        let ready = Command::new(&python)
            .args(["-c", "import zenoh, mcap, mcap_ros2, rosbags, jsonschema, yourdfpy, can, canopen"])
            .output()
            .is_ok_and(|o| o.status.success());
        if ready {
            return Ok(python);
        }
        let made = Command::new("python3").args(["-m", "venv"]).arg(&venv).status();
        if !made.is_ok_and(|s| s.success()) {
            return Err(format!("cannot create a Python virtual environment in {}", venv.display()));
        }
        // The clients mprd did not write, the same list as `.ci/run` installs.
        let requirements = workspace_root().join("tests").join("py").join("requirements.txt");
        let pip =
            Command::new(venv.join("bin").join("pip")).args(["install", "--quiet", "-r"]).arg(&requirements).status();
        if !pip.is_ok_and(|s| s.success()) {
            return Err(format!("cannot install the Python clients of {} from PyPI", requirements.display()));
        }
        Ok(python)
    });
    match made {
        Ok(p) => p.clone(),
        Err(e) => panic!("{e}"),
    }
}

/// The Foxglove WebSocket client of `tests/js` (Foxglove's `@foxglove/ws-protocol` client and
/// its ROS 2 CDR reader, pinned in `tests/js/package-lock.json`): the script's path, after
/// `npm ci` has installed them if they are not there yet. `node` runs it.
pub fn foxglove_client() -> PathBuf {
    static CLIENT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    let made = CLIENT.get_or_init(|| {
        let dir = workspace_root().join("tests").join("js");
        let installed = dir.join("node_modules").join("@foxglove").join("ws-protocol").join("package.json");
        if !installed.is_file() {
            let npm =
                Command::new("npm").args(["ci", "--no-audit", "--no-fund", "--silent"]).current_dir(&dir).status();
            if !npm.is_ok_and(|s| s.success()) {
                return Err(format!("cannot install the Foxglove client of {} from npm (npm ci)", dir.display()));
            }
        }
        Ok(dir.join("view-client.mjs"))
    });
    match made {
        Ok(p) => p.clone(),
        Err(e) => panic!("{e}"),
    }
}

/// Eclipse's router `zenohd` of the workspace's Zenoh version and the directory holding its REST
/// plugin (`libzenoh_plugin_rest.so`): `target/zenohd/{bin,lib}`, built from their crates.io
/// sources by `deploy/zenoh/build-zenohd.sh` (which `.ci/run` runs first) on first use.
pub fn zenohd() -> (PathBuf, PathBuf) {
    static ZENOHD: OnceLock<Result<(PathBuf, PathBuf), String>> = OnceLock::new();
    let made = ZENOHD.get_or_init(|| {
        let dir = workspace_root().join("target").join("zenohd");
        let script = workspace_root().join("deploy").join("zenoh").join("build-zenohd.sh");
        let built = Command::new("bash").arg(&script).arg(&dir).status();
        if !built.is_ok_and(|s| s.success()) {
            return Err(format!("{} did not build zenohd and its REST plugin", script.display()));
        }
        Ok((dir.join("bin").join("zenohd"), dir.join("lib")))
    });
    match made {
        Ok(p) => p.clone(),
        Err(e) => panic!("{e}"),
    }
}

/// The text of a caught panic (an assertion's message).
pub fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_else(|| "a panic without a message".to_string())
}

/// Runs one test drive with `drive(attempt)` (attempt 1, then 2) and judges it with `judge`, whose
/// assertions panic on failure. The simulated drives run inside the node processes, so a machine
/// that stops running a process stops its "hardware" too, which real drives never do: when a run
/// fails and `stall(&run)` shows such a stall (two cycles or more), the failure and the stall are
/// printed and the drive runs once more, and that run is judged just as fully. A run that fails
/// without a stall shown fails at once, and a run that passes is never run again: a rerun can
/// only follow a failure that a stall explains, and never hides why the first run failed.
pub fn rerun_once_on_stall<R>(
    what: &str,
    mut drive: impl FnMut(u32) -> R,
    stall: impl Fn(&R) -> Option<String>,
    judge: impl Fn(&R),
) -> R {
    let first = drive(1);
    let failure = match std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| judge(&first))) {
        Ok(()) => return first,
        Err(p) => p,
    };
    let Some(cause) = stall(&first) else { std::panic::resume_unwind(failure) };
    uncaptured(&format!(
        "RERUN {what}: run 1 failed while {cause}; running it once more. Run 1 failed with:\n{}",
        panic_text(failure.as_ref())
    ));
    drop(first);
    let second = drive(2);
    judge(&second);
    uncaptured(&format!("RERUN {what}: run 2 passed"));
    second
}

/// Writes `line` to the test process's stderr past the test harness's output capture (which
/// only takes `print!` and `eprint!`), so that it shows in the output of a passing test too.
fn uncaptured(line: &str) {
    use std::io::Write;
    let _ = writeln!(std::io::stderr().lock(), "{line}");
}

/// A node's process held this long (µs; two cycles of the 10 ms fleet drives, one of the 20 ms
/// teleop drive; normally 2–10 ms here) measured the machine, not mprd: a fleet drive that failed
/// during such a stall runs once more ([`rerun_once_on_stall`]).
pub const STALL_LIMIT_US: u64 = 20_000;

/// The longest machine stall the nodes' `statuses` (as `mprd-host status --json` gives them)
/// report, in words, if it reached [`STALL_LIMIT_US`] for a robot not in `held_on_purpose`
/// (robots a test holds itself): what a failure of the drive may be blamed on.
pub fn stall_in_statuses(statuses: &[serde_json::Value], held_on_purpose: &[&str]) -> Option<String> {
    statuses
        .iter()
        .filter(|s| !held_on_purpose.iter().any(|r| s["robot"] == *r))
        .filter_map(|s| Some((s["robot"].to_string(), s["stall_max_us"].as_u64()?)))
        .filter(|&(_, us)| us >= STALL_LIMIT_US)
        .max_by_key(|&(_, us)| us)
        .map(|(robot, us)| format!("the machine held robot {robot}'s process for {} ms", us / 1000))
}
