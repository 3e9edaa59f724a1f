//! `mprd-fanout-bench`: latency of the ξ_m fan-out from the master to N slaves (N = 1, 4, 8) at
//! T_d = 1 ms and 10 ms, each slave its own Zenoh session linked to the master's over loopback
//! TCP, next to a raw Zenoh ping/pong (half its round trip) measured in the same run; and the
//! error of the slaves' clock estimate against an injected offset and drift. With `--pki DIR`
//! (a PKI of fleet `bench` holding `master`, a master's, and `front`, a slave's certificate, as
//! `mprd-host pki` writes them) it also measures plain TCP against the secured link (QUIC, mutual
//! TLS, each role's access control) side by side in the same run. Prints tables.

use mprd_common::messages::CycleCommand;
use mprd_node::clock::{follow_master, serve_time, MasterTime, NodeClock};
use mprd_node::impair::{Channel, Impairment};
use mprd_node::secure;
use mprd_node::session::{self, Endpoints, Security};
use mprd_node::{keys, wire};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

fn percentiles(mut v: Vec<f64>) -> (f64, f64, f64, f64) {
    if v.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN, f64::NAN);
    }
    v.sort_by(f64::total_cmp);
    let at = |p: f64| v[((v.len() as f64 - 1.0) * p).round() as usize];
    (at(0.5), at(0.99), at(0.999), v[v.len() - 1])
}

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
            let lat = fanout(&m, &s, Duration::from_millis(10), 500).await;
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

/// One-way latencies (µs) of `count` ξ_m messages at period `period` to every slave.
async fn fanout(master: &zenoh::Session, slaves: &[zenoh::Session], period: Duration, count: usize) -> Vec<f64> {
    let epoch = Instant::now();
    let lat = Arc::new(Mutex::new(Vec::with_capacity(count * slaves.len())));
    let mut subs = Vec::new();
    for s in slaves {
        let lat = lat.clone();
        let sub = s
            .declare_subscriber(keys::xi("bench"))
            .callback(move |sample| {
                let now = epoch.elapsed().as_secs_f64() * 1e6;
                if let Ok(c) = wire::decode::<CycleCommand>(&sample.payload().to_bytes(), "bench") {
                    if let Ok(mut l) = lat.lock() {
                        l.push(now - c.t_us as f64);
                    }
                }
            })
            .await;
        subs.push(sub);
    }
    let Ok(publisher) = master
        .declare_publisher(keys::xi("bench"))
        .priority(zenoh::qos::Priority::RealTime)
        .express(true)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
    else {
        return Vec::new();
    };
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut next = tokio::time::Instant::now();
    for k in 0..count as u64 {
        next += period;
        tokio::time::sleep_until(next).await;
        let c = CycleCommand {
            k,
            t_us: (epoch.elapsed().as_secs_f64() * 1e6) as u64,
            xi: [0.1, 0.0, 0.2],
            align: false,
            roll: true,
            last: false,
        };
        if let Ok(bytes) = wire::encode(&c) {
            let _ = publisher.put(bytes).await;
        }
    }
    tokio::time::sleep(Duration::from_millis(200)).await;
    drop(subs);
    let v = lat.lock().map(|l| l.clone()).unwrap_or_default();
    v
}

/// Half the round trip (µs) of `count` raw Zenoh ping/pongs between two sessions.
async fn ping_pong(a: &zenoh::Session, b: &zenoh::Session, count: usize) -> Vec<f64> {
    let (tx, mut rx) = tokio::sync::mpsc::unbounded_channel::<()>();
    let Ok(pong) = b.declare_publisher("bench/pong").express(true).await else { return Vec::new() };
    let pong = Arc::new(pong);
    let p2 = pong.clone();
    let _ping_sub = b
        .declare_subscriber("bench/ping")
        .callback(move |s| {
            let _ = zenoh::Wait::wait(p2.put(s.payload().clone()));
        })
        .await;
    let _pong_sub = a
        .declare_subscriber("bench/pong")
        .callback(move |_| {
            let _ = tx.send(());
        })
        .await;
    let Ok(ping) = a.declare_publisher("bench/ping").express(true).await else { return Vec::new() };
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut out = Vec::with_capacity(count);
    for _ in 0..count {
        let t = Instant::now();
        let _ = ping.put(vec![0u8; 64]).await;
        if tokio::time::timeout(Duration::from_secs(1), rx.recv()).await.is_ok() {
            out.push(t.elapsed().as_secs_f64() * 1e6 / 2.0);
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    out
}

async fn clock_errors(master: &zenoh::Session, slave: &zenoh::Session) -> Vec<f64> {
    let mclock = NodeClock::new(0.0, 0.0);
    let _service =
        serve_time(master, "bench", &["s".to_string()], mclock, Channel::new(Impairment::default(), 0), false).await;
    let sclock = NodeClock::new(250.0, 80.0);
    let estimator: mprd_node::clock::SharedClockFit = Arc::default();
    let follower = mprd_node::clock::Follower {
        fleet: "bench".into(),
        robot: "s".into(),
        period: Duration::from_millis(100),
        json_mirror: false,
    };
    let task = tokio::spawn(follow_master(
        slave.clone(),
        follower,
        sclock,
        estimator.clone(),
        Channel::new(Impairment::default(), 0),
    ));
    tokio::time::sleep(Duration::from_secs(3)).await;
    let time = MasterTime::follower(sclock, estimator);
    let mut errors = Vec::new();
    for _ in 0..100 {
        let now = tokio::time::Instant::now();
        if let Some(est) = time.master_at(now) {
            errors.push((est - mclock.local_at(now)).abs());
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    task.abort();
    errors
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
        _ => {
            eprintln!("usage: mprd-fanout-bench [--pki DIR]");
            std::process::exit(2);
        }
    };
    let result: Result<(), String> = rt.block_on(async {
        let (a, b) = sessions(1, 27_447).await?;
        let ping = percentiles(ping_pong(&a, &b[0], 2000).await);
        println!("raw Zenoh ping/pong (one way = RTT/2), same machine: p50 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs\n", ping.0, ping.1, ping.2, ping.3);
        let clock = percentiles(clock_errors(&a, &b[0]).await);
        println!("clock-sync error |estimated − true master time| (offset 250 ms, drift 80 ppm): p50 {:.1} µs, p99 {:.1} µs, max {:.1} µs\n", clock.0, clock.1, clock.3);
        let _ = a.close().await;
        let _ = b[0].close().await;
        println!("| slaves | T_d | messages | p50 | p99 | p99.9 | max | p50 / ping p50 |");
        println!("|---|---|---|---|---|---|---|---|");
        for (i, n) in [1usize, 4, 8].into_iter().enumerate() {
            let (m, s) = sessions(n, 27_500 + i as u16).await?;
            for period in [Duration::from_millis(1), Duration::from_millis(10)] {
                let count = if period.as_millis() == 1 { 3000 } else { 500 };
                let lat = fanout(&m, &s, period, count).await;
                let got = lat.len();
                let p = percentiles(lat);
                println!(
                    "| {n} | {} ms | {got} | {:.0} µs | {:.0} µs | {:.0} µs | {:.0} µs | {:.2} |",
                    period.as_millis(),
                    p.0,
                    p.1,
                    p.2,
                    p.3,
                    p.0 / ping.0
                );
            }
            let _ = m.close().await;
            for x in s {
                let _ = x.close().await;
            }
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
