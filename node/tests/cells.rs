//! The cell agents on both transports: the same answer as the reference run for any delivery
//! order and delay, over Zenoh too, and a new model when a cell docks or leaves at run time.

use mprd_common::geometry::agent::{simulate, CellAgent};
use mprd_common::geometry::table::{CellDef, CellKind, CellsFile, WheelParams};
use mprd_common::geometry::wave::WaveAgent;
use mprd_common::geometry::Side;
use mprd_node::cells::{run_in_memory, Delays, ZenohCells};
use mprd_node::session::{self, Endpoints};
use std::collections::BTreeMap;
use std::time::Duration;

const SPEC4: &str = include_str!("../../deploy/cells/spec4.toml");
const BLOB: &str = include_str!("../../deploy/cells/blob19.toml");

fn file(text: &str) -> CellsFile {
    CellsFile::from_toml_str(text, "cells.toml").expect("valid")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn random_delays_and_orders_give_the_same_result() {
    for text in [SPEC4, BLOB] {
        let f = file(text);
        let reference = simulate(&f, 0).expect("solves");
        for seed in 1..8 {
            let out = run_in_memory::<CellAgent>(&f, Some(Delays { seed, max: Duration::from_millis(3) }))
                .await
                .expect("solves");
            assert_eq!(out.cells, reference.cells, "seed {seed}");
            assert_eq!(out.model, reference.model, "seed {seed}");
        }
    }
}

/// The aggregating wave: the same wheels and centres under random delays, from its own
/// lock-step run.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_wave_gives_the_same_result_under_random_delays() {
    for text in [SPEC4, BLOB] {
        let f = file(text);
        let reference = mprd_common::geometry::protocol::lockstep::<WaveAgent>(&f, 0).expect("solves");
        for seed in 1..8 {
            let out = run_in_memory::<WaveAgent>(&f, Some(Delays { seed, max: Duration::from_millis(3) }))
                .await
                .expect("solves");
            assert_eq!(out.cells, reference.cells, "seed {seed}");
            assert_eq!(out.model, reference.model, "seed {seed}");
            assert_eq!(out.messages, reference.messages, "seed {seed}");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn zenoh_gives_the_same_answer_and_follows_changes() {
    let f = file(SPEC4);
    let reference = simulate(&f, 0).expect("solves");
    let s = session::open(None, &Endpoints::default()).await.expect("session");
    let mut cells = ZenohCells::spawn(&s, "test-cells", &f, None).await.expect("agents");
    cells.settle(Duration::from_secs(30)).await.expect("settles");
    let out = cells.outcome().await.expect("solves");
    assert_eq!(out.cells, reference.cells);
    assert_eq!(out.model, reference.model);

    // A wheel cell docks on side c of cell 2 with its side e.
    let five = CellDef {
        id: 5,
        kind: CellKind::Wheel,
        master: false,
        cockpit: false,
        contacts: BTreeMap::from([(Side::E, (2, Side::C))]),
        wheel: Some(WheelParams { radius: 0.05, ..WheelParams::default() }),
    };
    let mut two = f.cell(2).expect("cell 2").contacts.clone();
    two.insert(Side::C, (5, Side::E));
    cells.add(five.clone()).await.expect("added");
    cells.set_contacts(2, two.clone()).expect("contacts");
    cells.settle(Duration::from_secs(30)).await.expect("settles");
    let grown = cells.outcome().await.expect("solves");
    let mut bigger = f.clone();
    bigger.cells.push(five);
    if let Some(c) = bigger.cells.iter_mut().find(|c| c.id == 2) {
        c.contacts = two.clone();
    }
    assert_eq!(grown.model, simulate(&bigger, 0).expect("solves").model);
    assert_eq!(grown.model.wheels.len(), 4);

    // It leaves again.
    two.remove(&Side::C);
    cells.remove(5).await.expect("removed");
    cells.set_contacts(2, two).expect("contacts");
    cells.settle(Duration::from_secs(30)).await.expect("settles");
    let back = cells.outcome().await.expect("solves");
    assert_eq!(back.model, reference.model);
    cells.stop().await;
    let _ = s.close().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn agents_in_two_sessions_find_each_other() {
    // Two sessions linked over loopback TCP, like two processes: cells 1 and 2 in one, 3 and 4
    // in the other.
    let port = 17_400 + (std::process::id() % 500) as u16;
    let listen = Endpoints { listen: vec![format!("tcp/127.0.0.1:{port}")], connect: vec![] };
    let connect = Endpoints { listen: vec![], connect: vec![format!("tcp/127.0.0.1:{port}")] };
    let a = session::open(None, &listen).await.expect("session a");
    let b = session::open(None, &connect).await.expect("session b");
    let f = file(SPEC4);
    let left = ZenohCells::spawn(&a, "two-sessions", &f, Some(&[1, 2])).await.expect("agents");
    let right = ZenohCells::spawn(&b, "two-sessions", &f, Some(&[3, 4])).await.expect("agents");
    let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
    let reference = simulate(&f, 0).expect("solves");
    loop {
        let mut agents = left.snapshot().await;
        agents.extend(right.snapshot().await);
        if let Ok(out) = mprd_common::geometry::agent::collect(&agents) {
            assert_eq!(out.model, reference.model);
            break;
        }
        assert!(tokio::time::Instant::now() < deadline, "no result across sessions");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    left.stop().await;
    right.stop().await;
    let _ = a.close().await;
    let _ = b.close().await;
}
