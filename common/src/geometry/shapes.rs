//! Generated robots for tests and benchmarks: random connected shapes on the cell lattice,
//! every cell mounted at a random orientation, with the consistent contact tables that follow.

use super::table::{CellDef, CellKind, CellsFile, WheelParams, DEFAULT_RADIUS};
use super::{Lattice, Side};
use std::collections::{BTreeMap, HashMap, VecDeque};

/// The pose of a generated cell: lattice position and orientation (sixths of a turn), in a
/// global frame.
pub type CellPose = (Lattice, u8);

/// A random connected shape of `n` cells (n ≥ 2) from `seed`: cell 1 is the cpu and master,
/// cell 2 the cockpit, every third cell a battery, the others wheel cells. Returns the tables
/// and the true global pose of every cell.
pub fn random_shape(n: usize, seed: u64) -> (CellsFile, BTreeMap<u32, CellPose>) {
    let mut rng = seed | 1;
    let mut next = |m: u64| {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        rng % m
    };
    let n = n.max(2);
    let mut cells: BTreeMap<Lattice, u32> = BTreeMap::from([(Lattice::ORIGIN, 1)]);
    let mut order = vec![Lattice::ORIGIN];
    while cells.len() < n {
        let base = order[next(order.len() as u64) as usize];
        let p = base.plus(Side::ALL[next(6) as usize].offset());
        if !cells.contains_key(&p) {
            let id = cells.len() as u32 + 1;
            cells.insert(p, id);
            order.push(p);
        }
    }
    let poses: BTreeMap<u32, CellPose> = cells.iter().map(|(p, id)| (*id, (*p, next(6) as u8))).collect();
    let mut defs = Vec::with_capacity(n);
    for (&id, &(p, o)) in &poses {
        let mut contacts = BTreeMap::new();
        for global in Side::ALL {
            if let Some(&nid) = cells.get(&p.plus(global.offset())) {
                let (_, no) = poses[&nid];
                // This cell's local side that faces the global direction, and the neighbour's
                // local side that faces back.
                let s = Side::ALL[(global.index() + 6 - o as usize) % 6];
                let back = (global.index() + 3) % 6;
                let t = Side::ALL[(back + 6 - no as usize) % 6];
                contacts.insert(s, (nid, t));
            }
        }
        let kind = match id {
            1 => CellKind::Cpu,
            id if id % 3 == 0 => CellKind::Battery,
            _ => CellKind::Wheel,
        };
        let wheel =
            (kind == CellKind::Wheel).then_some(WheelParams { radius: DEFAULT_RADIUS, ..WheelParams::default() });
        defs.push(CellDef { id, kind, master: id == 1, cockpit: id == 2, contacts, wheel });
    }
    let file = CellsFile {
        name: format!("shape{n}"),
        cells: defs,
        drive: crate::model::DriveConstants::default(),
        limits: crate::model::MotionLimits::default(),
    };
    (file, poses)
}

/// The hop diameter of the cell graph of `file`: the largest number of links between two cells
/// (a breadth-first search from every cell, on dense indices).
pub fn hop_diameter(file: &CellsFile) -> usize {
    let index: HashMap<u32, usize> = file.cells.iter().enumerate().map(|(i, c)| (c.id, i)).collect();
    let adj: Vec<Vec<usize>> =
        file.cells.iter().map(|c| c.contacts.values().filter_map(|(n, _)| index.get(n).copied()).collect()).collect();
    let mut dist = vec![usize::MAX; adj.len()];
    let mut queue = VecDeque::with_capacity(adj.len());
    let mut best = 0;
    for start in 0..adj.len() {
        dist.fill(usize::MAX);
        dist[start] = 0;
        queue.push_back(start);
        while let Some(u) = queue.pop_front() {
            best = best.max(dist[u]);
            for &v in &adj[u] {
                if dist[v] == usize::MAX {
                    dist[v] = dist[u] + 1;
                    queue.push_back(v);
                }
            }
        }
    }
    best
}
