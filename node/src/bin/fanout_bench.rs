//! `mprd-fanout-bench`: latency of the ξ_m fan-out from the master to N slaves (N = 1, 4, 8) at
//! T_d = 1, 10 and 20 ms, each slave its own Zenoh session linked to the master's over loopback
//! TCP, next to a raw Zenoh ping/pong (half its round trip) and the thread wake-up latency at the
//! same periods, measured in the same run; and the error of 1, 4 and 8 slaves' clock estimates
//! against an injected offset and drift, on a clean and on a jittery link, with how often the
//! error left the reported uncertainty; and the share of a core that Zenoh alone costs a process
//! that sends and receives one message per T_d (against a child process of its own). With
//! `--pki DIR`
//! (a PKI of fleet `bench` holding `master`, a master's, and `front`, a slave's certificate, as
//! `mprd-host pki` writes them) it also measures plain TCP against the secured link (QUIC, mutual
//! TLS, each role's access control) side by side in the same run. Prints tables.

use mprd_common::messages::CycleCommand;
use mprd_node::bench::percentiles;
use mprd_node::clock::{follow_master, serve_time, MasterTime, NodeClock};
use mprd_node::impair::{Channel, Impairment};
use mprd_node::secure;
use mprd_node::session::{self, Endpoints, Security};
use mprd_node::{keys, wire};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

async fn sessions(n: usize, port: u16) -> Result<(zenoh::Session, Vec<zenoh::Session>), String> {
    linked_sessions(n, port, None).await
}

/// The security of a bench session of `role` with the certificate `pki/holder`.
fn secured(pki: &std::path::Path, holder: &str, role: secure::Role) -> Result<Security, String> {
    let spec = pki.join(holder).display().to_string();
    Security::from_flags(Some(&spec), false, "bench", role, None, &["master".into(), "front".into()])
        .map_err(|e| e.to_string())
}

/// A master session and `n` slave sessions linked to it on loopback: plain TCP, or with `pki`
/// QUIC with mutual TLS and access control.
async fn linked_sessions(
    n: usize,
    port: u16,
    pki: Option<&std::path::Path>,
) -> Result<(zenoh::Session, Vec<zenoh::Session>), String> {
    let protocol = if pki.is_some() { secure::PROTOCOL } else { "tcp" };
    let ep = format!("{protocol}/127.0.0.1:{port}");
    let security = |holder: &str, role| pki.map_or(Ok(Security::default()), |d| secured(d, holder, role));
    let master = session::open_secured(
        None,
        &Endpoints { listen: vec![ep.clone()], connect: vec![] },
        &security("master", secure::Role::Master)?,
    )
    .await
    .map_err(|e| e.to_string())?;
    let mut slaves = Vec::new();
    for _ in 0..n {
        slaves.push(
            session::open_secured(
                None,
                &Endpoints { listen: vec![], connect: vec![ep.clone()] },
                &security("front", secure::Role::Slave)?,
            )
            .await
            .map_err(|e| e.to_string())?,
        );
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    Ok((master, slaves))
}

/// ξ_m latency over plain TCP against the secured link, side by side (T_d = 10 ms).
async fn tcp_against_tls(pki: &std::path::Path) -> Result<(), String> {
    println!("\n| slaves | messages | TCP p50 | TCP p99 | QUIC+mTLS+ACL p50 | QUIC+mTLS+ACL p99 |");
    println!("|---|---|---|---|---|---|");
    for (i, n) in [1usize, 4, 8].into_iter().enumerate() {
        let mut row = Vec::new();
        for secured in [false, true] {
            let (m, s) = linked_sessions(n, 27_600 + 2 * i as u16 + secured as u16, secured.then_some(pki)).await?;
            let lat = fanout(&m, &s, Duration::from_millis(10), 500, Payload::Xi).await;
            row.push((lat.len(), percentiles(lat)));
            let _ = m.close().await;
            for x in s {
                let _ = x.close().await;
            }
        }
        let (tcp, tls) = (row[0], row[1]);
        println!(
            "| {n} | {} / {} | {:.0} µs | {:.0} µs | {:.0} µs | {:.0} µs |",
            tcp.0, tls.0, tcp.1 .0, tcp.1 .1, tls.1 .0, tls.1 .1
        );
    }
    Ok(())
}

/// What a fan-out publishes.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Payload {
    /// ξ_m as the master sends it: a `CycleCommand` in the wire format, on `xi`, real-time
    /// priority, express, congestion control `Block`.
    Xi,
    /// The raw ping's message: 64 bytes with the send time in the first 8, express, default
    /// QoS: what Zenoh itself costs to fan one message out to every slave session.
    Raw,
}

/// One-way latencies (µs) of `count` messages at period `period` to every slave.
async fn fanout(
    master: &zenoh::Session,
    slaves: &[zenoh::Session],
    period: Duration,
    count: usize,
    payload: Payload,
) -> Vec<f64> {
    let epoch = Instant::now();
    let key = match payload {
        Payload::Xi => keys::xi("bench"),
        Payload::Raw => "bench/raw-fanout".to_string(),
    };
    let lat = Arc::new(Mutex::new(Vec::with_capacity(count * slaves.len())));
    let mut subs = Vec::new();
    for s in slaves {
        let lat = lat.clone();
        let sub = s
            .declare_subscriber(key.clone())
            .callback(move |sample| {
                let now = epoch.elapsed().as_secs_f64() * 1e6;
                let bytes = sample.payload().to_bytes();
                let sent = match payload {
                    Payload::Xi => wire::decode::<CycleCommand>(&bytes, "bench").ok().map(|c| c.t_us as f64),
                    Payload::Raw => bytes.get(..8).and_then(|b| <[u8; 8]>::try_from(b).ok()).map(f64::from_le_bytes),
                };
                if let (Some(sent), Ok(mut l)) = (sent, lat.lock()) {
                    l.push(now - sent);
                }
            })
            .await;
        subs.push(sub);
    }
    let publisher = match payload {
        Payload::Xi => {
            master
                .declare_publisher(key)
                .priority(zenoh::qos::Priority::RealTime)
                .express(true)
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .await
        }
        Payload::Raw => master.declare_publisher(key).express(true).await,
    };
    let Ok(publisher) = publisher else {
        return Vec::new();
    };
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut next = tokio::time::Instant::now();
    for k in 0..count as u64 {
        next += period;
        tokio::time::sleep_until(next).await;
        let now_us = epoch.elapsed().as_secs_f64() * 1e6;
        let bytes = match payload {
            Payload::Xi => {
                let c =
                    CycleCommand { k, t_us: now_us as u64, xi: [0.1, 0.0, 0.2], align: false, roll: true, last: false };
                match wire::encode(&c) {
                    Ok(b) => b,
                    Err(_) => continue,
                }
            }
            Payload::Raw => {
                let mut b = vec![0u8; 64];
                b[..8].copy_from_slice(&now_us.to_le_bytes());
                b
            }
        };
        let _ = publisher.put(bytes).await;
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    drop(subs);
    let v = lat.lock().map(|l| l.clone()).unwrap_or_default();
    v
}

/// Raw Zenoh ping/pongs between two sessions, one every `period` (so that the threads on both
/// sides idle between them as long as between ξ_m): the one-way latency of each ping (µs, the
/// process's clock on both ends) and half of each round trip. Half a round trip understates a
/// one-way trip after idling: the pong leaves a thread that has just woken.
async fn ping_pong(a: &zenoh::Session, b: &zenoh::Session, period: Duration, count: usize) -> (Vec<f64>, Vec<f64>) {
    let epoch = Instant::now();
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<()>();
    let one_way = Arc::new(Mutex::new(Vec::with_capacity(count)));
    let Ok(pong) = b.declare_publisher("bench/pong").express(true).await else { return (Vec::new(), Vec::new()) };
    let pong = Arc::new(pong);
    let p2 = pong.clone();
    let seen = one_way.clone();
    let _ping_sub = b
        .declare_subscriber("bench/ping")
        .callback(move |s| {
            let now = epoch.elapsed().as_secs_f64() * 1e6;
            let bytes = s.payload().to_bytes();
            if let Some(sent) = bytes.get(..8).and_then(|b| <[u8; 8]>::try_from(b).ok()) {
                if let Ok(mut v) = seen.lock() {
                    v.push(now - f64::from_le_bytes(sent));
                }
            }
            let _ = zenoh::Wait::wait(p2.put(s.payload().clone()));
        })
        .await;
    let _pong_sub = a
        .declare_subscriber("bench/pong")
        .callback(move |_| {
            let _ = tx.send(());
        })
        .await;
    let Ok(ping) = a.declare_publisher("bench/ping").express(true).await else { return (Vec::new(), Vec::new()) };
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut half_rtt = Vec::with_capacity(count);
    let mut next = tokio::time::Instant::now();
    for _ in 0..count {
        next += period;
        tokio::time::sleep_until(next).await;
        let t = Instant::now();
        let mut payload = vec![0u8; 64];
        payload[..8].copy_from_slice(&(t.duration_since(epoch).as_secs_f64() * 1e6).to_le_bytes());
        let _ = ping.put(payload).await;
        if tokio::time::timeout(Duration::from_secs(1), rx.recv()).await.is_ok() {
            half_rtt.push(t.elapsed().as_secs_f64() * 1e6 / 2.0);
        }
    }
    let one_way = one_way.lock().map(|v| v.clone()).unwrap_or_default();
    (one_way, half_rtt)
}

/// How late (µs) a thread blocked on a channel runs after another thread wakes it, when it
/// has slept `period` before: the kernel's (and on a VM the hypervisor's) wake-up latency,
/// which every message pays on each thread it crosses.
fn wake_latency(period: Duration, count: usize) -> Vec<f64> {
    let (tx, rx) = std::sync::mpsc::channel::<Instant>();
    let (back, done) = std::sync::mpsc::channel::<f64>();
    let sleeper = std::thread::spawn(move || {
        while let Ok(sent) = rx.recv() {
            if back.send(sent.elapsed().as_secs_f64() * 1e6).is_err() {
                break;
            }
        }
    });
    let mut out = Vec::with_capacity(count);
    for _ in 0..count {
        std::thread::sleep(period);
        if tx.send(Instant::now()).is_err() {
            break;
        }
        match done.recv() {
            Ok(us) => out.push(us),
            Err(_) => break,
        }
    }
    drop(tx);
    let _ = sleeper.join();
    out
}

/// What the slaves' clock estimates did over a run.
struct ClockRun {
    /// |estimated − true master time| (µs), every slave every 50 ms.
    errors: Vec<f64>,
    /// The reported uncertainties (µs) of the same estimates.
    bounds: Vec<f64>,
    /// Estimates whose error exceeded their reported uncertainty.
    outside: usize,
}

/// The clock-sync error of `slaves.len()` followers (offset 250 ms, drift 80 ppm, each its own
/// robot) against the master's time service, with `impairment` on every message each side
/// receives.
async fn clock_sync(master: &zenoh::Session, slaves: &[zenoh::Session], impairment: Impairment) -> ClockRun {
    let mclock = NodeClock::new(0.0, 0.0);
    let robots: Vec<String> = (0..slaves.len()).map(|i| format!("s{i}")).collect();
    let _service = serve_time(master, "bench", &robots, mclock, Channel::new(impairment, 99), false).await;
    let mut followers = Vec::new();
    for (i, (slave, robot)) in slaves.iter().zip(&robots).enumerate() {
        let sclock = NodeClock::new(250.0, 80.0);
        let fit: mprd_node::clock::SharedClockFit = Arc::default();
        let follower = mprd_node::clock::Follower {
            fleet: "bench".into(),
            robot: robot.clone(),
            period: Duration::from_millis(100),
            json_mirror: false,
        };
        let task = tokio::spawn(follow_master(
            slave.clone(),
            follower,
            sclock,
            fit.clone(),
            Channel::new(impairment, i as u64),
        ));
        followers.push((task, MasterTime::follower(sclock, fit)));
    }
    tokio::time::sleep(Duration::from_secs(3)).await;
    let mut run = ClockRun { errors: Vec::new(), bounds: Vec::new(), outside: 0 };
    for _ in 0..100 {
        let now = tokio::time::Instant::now();
        for (_, time) in &followers {
            let local = time.clock().local_at(now);
            if let (Some(est), Some(e)) = (time.master_at(now), time.estimate(local)) {
                let error = (est - mclock.local_at(now)).abs();
                run.outside += usize::from(error > e.uncertainty_us);
                run.errors.push(error);
                run.bounds.push(e.uncertainty_us);
            }
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    for (task, _) in followers {
        task.abort();
    }
    run
}

/// The table of clock-sync errors for 1, 4 and 8 slaves, on a clean link and with 0.5–2.5 ms of
/// delay injected on every message.
async fn clock_table() -> Result<(), String> {
    println!("clock-sync error |estimated − true master time|, offset 250 ms and drift 80 ppm injected:\n");
    println!("| slaves | link | estimates | p50 | p99 | max | uncertainty p50 | outside its uncertainty |");
    println!("|---|---|---|---|---|---|---|---|");
    for (i, n) in [1usize, 4, 8].into_iter().enumerate() {
        for (j, (link, imp)) in [
            ("loopback", Impairment::default()),
            ("+0.5–2.5 ms", Impairment { delay_ms: 0.5, jitter_ms: 2.0, loss: 0.0, seed: 7 }),
        ]
        .into_iter()
        .enumerate()
        {
            let (m, s) = sessions(n, 27_460 + 2 * i as u16 + j as u16).await?;
            let run = clock_sync(&m, &s, imp).await;
            let e = percentiles(run.errors.clone());
            let b = percentiles(run.bounds.clone());
            println!(
                "| {n} | {link} | {} | {:.1} µs | {:.1} µs | {:.1} µs | {:.0} µs | {} |",
                run.errors.len(),
                e.0,
                e.1,
                e.3,
                b.0,
                run.outside
            );
            let _ = m.close().await;
            for x in s {
                let _ = x.close().await;
            }
        }
    }
    Ok(())
}

/// `--zenoh-peer PORT`, the far side of [`zenoh_floor`]: a session that connects to the bench's
/// and answers every ping with a pong, until its standard input closes.
async fn zenoh_peer(port: &str) -> Result<(), String> {
    let ep = format!("tcp/127.0.0.1:{port}");
    let s = session::open(None, &Endpoints { listen: vec![], connect: vec![ep] }).await.map_err(|e| e.to_string())?;
    let pong = s.declare_publisher("bench/cpu/pong").express(true).await.map_err(|e| e.to_string())?;
    let _sub = s
        .declare_subscriber("bench/cpu/ping")
        .callback(move |sample| {
            let _ = zenoh::Wait::wait(pong.put(sample.payload().clone()));
        })
        .await
        .map_err(|e| e.to_string())?;
    let _ = tokio::task::spawn_blocking(|| {
        let mut line = String::new();
        let _ = std::io::stdin().read_line(&mut line);
    })
    .await;
    let _ = s.close().await;
    Ok(())
}

/// What Zenoh alone costs a node at T_d: this process publishes one 64-byte ping every `period`
/// for `span`, a child process (`--zenoh-peer`) answers each with a pong, as a slave takes ξ_m
/// and sends its state. Returns the share of one core (%) of this process and of the child over
/// the span, and the pongs received.
async fn zenoh_floor(port: u16, period: Duration, span: Duration) -> Result<(f64, f64, usize), String> {
    let ep = format!("tcp/127.0.0.1:{port}");
    let s = session::open(None, &Endpoints { listen: vec![ep], connect: vec![] }).await.map_err(|e| e.to_string())?;
    let exe = std::env::current_exe().map_err(|e| e.to_string())?;
    let mut child = std::process::Command::new(exe)
        .args(["--zenoh-peer", &port.to_string()])
        .stdin(std::process::Stdio::piped())
        .spawn()
        .map_err(|e| format!("cannot start the peer: {e}"))?;
    let pongs = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let seen = pongs.clone();
    let _sub = s
        .declare_subscriber("bench/cpu/pong")
        .callback(move |_| {
            seen.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        })
        .await
        .map_err(|e| e.to_string())?;
    let ping = s.declare_publisher("bench/cpu/ping").express(true).await.map_err(|e| e.to_string())?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let me = std::process::id();
    let cpu = |pid| mprd_node::bench::process_cpu_seconds(pid).ok_or_else(|| format!("no /proc/{pid}/stat"));
    let (mine0, peer0, start) = (cpu(me)?, cpu(child.id())?, Instant::now());
    pongs.store(0, std::sync::atomic::Ordering::Relaxed);
    let mut next = tokio::time::Instant::now();
    while start.elapsed() < span {
        next += period;
        tokio::time::sleep_until(next).await;
        let _ = ping.put(vec![0u8; 64]).await;
    }
    let (mine1, peer1, elapsed) = (cpu(me)?, cpu(child.id())?, start.elapsed().as_secs_f64());
    let got = pongs.load(std::sync::atomic::Ordering::Relaxed);
    drop(child.stdin.take());
    let _ = child.wait();
    let _ = s.close().await;
    Ok((100.0 * (mine1 - mine0) / elapsed, 100.0 * (peer1 - peer0) / elapsed, got))
}

fn main() {
    let rt = match tokio::runtime::Builder::new_multi_thread().enable_all().build() {
        Ok(r) => r,
        Err(e) => {
            eprintln!("mprd-fanout-bench: error: {e}");
            std::process::exit(1);
        }
    };
    let args: Vec<String> = std::env::args().skip(1).collect();
    let pki = match args.as_slice() {
        [] => None,
        [flag, dir] if flag == "--pki" => Some(std::path::PathBuf::from(dir)),
        [flag, port] if flag == "--zenoh-peer" => {
            if let Err(e) = rt.block_on(zenoh_peer(port)) {
                eprintln!("mprd-fanout-bench --zenoh-peer: error: {e}");
                std::process::exit(1);
            }
            return;
        }
        _ => {
            eprintln!("usage: mprd-fanout-bench [--pki DIR]");
            std::process::exit(2);
        }
    };
    let result: Result<(), String> = rt.block_on(async {
        let periods = [Duration::from_millis(1), Duration::from_millis(10), Duration::from_millis(20)];
        println!("thread wake-up latency (one thread wakes another that slept T_d), and raw Zenoh ping/pong (one every T_d: the ping's one-way trip, and half the round trip), same machine:\n");
        println!("| T_d | wake-up p50 | wake-up p99 | ping one way p50 | p99 | p99.9 | max | RTT/2 p50 | RTT/2 p99 |");
        println!("|---|---|---|---|---|---|---|---|---|");
        let (a, b) = sessions(1, 27_447).await?;
        let mut pings = Vec::new();
        for period in periods {
            let count = (2000 / period.as_millis() as usize).clamp(250, 2000);
            let wake = percentiles(wake_latency(period, count));
            let (one_way, half_rtt) = ping_pong(&a, &b[0], period, count).await;
            let (ping, half) = (percentiles(one_way), percentiles(half_rtt));
            println!(
                "| {} ms | {:.0} µs | {:.0} µs | {:.0} µs | {:.0} µs | {:.0} µs | {:.0} µs | {:.0} µs | {:.0} µs |",
                period.as_millis(),
                wake.0,
                wake.1,
                ping.0,
                ping.1,
                ping.2,
                ping.3,
                half.0,
                half.1
            );
            pings.push(ping);
        }
        let _ = a.close().await;
        let _ = b[0].close().await;
        println!();
        clock_table().await?;
        println!("\nξ_m fan-out, master → N slaves, one way; against the raw ping's one-way trip at the same T_d, and against a raw fan-out (the ping's message, published to the same N sessions, in the same run):\n");
        println!("| slaves | T_d | messages | p50 | p99 | p99.9 | max | p50 / ping p50 | p99 / ping p99 | raw fan-out p50 | raw p99 | p50 / raw p50 | p99 / raw p99 |");
        println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
        for (i, n) in [1usize, 4, 8].into_iter().enumerate() {
            let (m, s) = sessions(n, 27_500 + i as u16).await?;
            for (period, ping) in periods.into_iter().zip(&pings) {
                let count = (3000 / period.as_millis() as usize).clamp(250, 3000);
                let lat = fanout(&m, &s, period, count, Payload::Xi).await;
                let raw = percentiles(fanout(&m, &s, period, count, Payload::Raw).await);
                let got = lat.len();
                let p = percentiles(lat);
                println!(
                    "| {n} | {} ms | {got} | {:.0} µs | {:.0} µs | {:.0} µs | {:.0} µs | {:.2} | {:.2} | {:.0} µs | {:.0} µs | {:.2} | {:.2} |",
                    period.as_millis(),
                    p.0,
                    p.1,
                    p.2,
                    p.3,
                    p.0 / ping.0,
                    p.1 / ping.1,
                    raw.0,
                    raw.1,
                    p.0 / raw.0,
                    p.1 / raw.1
                );
            }
            let _ = m.close().await;
            for x in s {
                let _ = x.close().await;
            }
        }
        println!("\nWhat Zenoh alone costs a node: one 64-byte message out and one in every T_d (this process pings, a child process answers), share of one core over 10 s:\n");
        println!("| T_d | pinging process | answering process | pongs |");
        println!("|---|---|---|---|");
        for (i, period) in [Duration::from_millis(10), Duration::from_millis(1)].into_iter().enumerate() {
            let (mine, peer, pongs) = zenoh_floor(27_700 + i as u16, period, Duration::from_secs(10)).await?;
            println!("| {} ms | {mine:.1} % | {peer:.1} % | {pongs} |", period.as_millis());
        }
        if let Some(dir) = &pki {
            tcp_against_tls(dir).await?;
        }
        Ok(())
    });
    if let Err(e) = result {
        eprintln!("mprd-fanout-bench: error: {e}");
        std::process::exit(1);
    }
}
