//! Geometry from contact tables (SPEC §4): the public worked example exactly, random shapes on
//! the lattice with random cell orientations against direct computation, delivery order, every
//! validation error, and recomputation when contacts change.

mod support;

use mprd_common::geometry::agent::{simulate, CellAgent, CellMessage, GeometryError, RunError};
#[allow(unused_imports)]
use mprd_common::geometry::table::WheelParams;
use mprd_common::geometry::table::{CellDef, CellKind, CellsFile};
use mprd_common::geometry::{relative_rotation, Lattice, Side};
use proptest::prelude::*;
use std::collections::{BTreeMap, BTreeSet};

const SPEC4: &str = include_str!("../../deploy/cells/spec4.toml");

fn close(a: (f64, f64), b: (f64, f64)) -> bool {
    (a.0 - b.0).abs() < 1e-4 && (a.1 - b.1).abs() < 1e-4
}

#[test]
fn the_public_worked_example() {
    let file = CellsFile::from_toml_str(SPEC4, "spec4.toml").expect("valid");
    let out = simulate(&file, 0).expect("solves");
    let view = |id: u32| out.cells.iter().find(|c| c.id == id).expect("cell").clone();
    // p0 is the centre of cell 1; seen from cells 2, 3, 4 as in SPEC §4.
    assert!(close(view(1).p0_local, (0.0, 0.0)));
    assert!(close(view(2).p0_local, (0.2252, 0.1300)), "{:?}", view(2).p0_local);
    assert!(close(view(3).p0_local, (0.2252, 0.1300)), "{:?}", view(3).p0_local);
    assert!(close(view(4).p0_local, (-0.2252, 0.1300)), "{:?}", view(4).p0_local);
    // Wheels in Σ_R.
    let wheel = |id: u32| out.wheels.iter().find(|w| w.id == id).expect("wheel").clone();
    assert!(close((wheel(2).x, wheel(2).y), (0.26, 0.0)) && wheel(2).alpha.abs() < 1e-9);
    assert!(close((wheel(3).x, wheel(3).y), (-0.13, 0.2252)));
    assert!((wheel(3).alpha.to_degrees() - 120.0).abs() < 1e-6);
    assert!(close((wheel(4).x, wheel(4).y), (-0.13, -0.2252)));
    assert!((wheel(4).alpha.to_degrees() + 120.0).abs() < 1e-6);
    assert!((wheel(2).l - 0.26).abs() < 1e-12);
    // The master's model has the same wheels.
    assert_eq!(out.model.wheels.len(), 3);
    assert_eq!(out.model.name, "robot3");
    assert!(close((out.model.wheels[1].x, out.model.wheels[1].y), (-0.13, 0.2252)));
    assert_eq!(out.model.wheels[0].drive_node, Some(1));
}

#[test]
fn a_robot_given_by_its_cells_has_every_cells_hexagon_as_its_footprint() {
    use mprd_common::coordination::Footprint;
    let file = CellsFile::from_toml_str(SPEC4, "spec4.toml").expect("valid");
    let out = simulate(&file, 0).expect("solves");
    let got = Footprint::of_model(&out.model).expect("footprint");

    // The centre cell (no wheel) and the three wheel cells, corners at 30° + k·60° in Σ_R.
    let want = Footprint::of_cells(&[[0.0, 0.0], [0.26, 0.0], [-0.13, 0.2252], [-0.13, -0.2252]]).expect("hull");
    assert_eq!(got.vertices().len(), want.vertices().len(), "{:?}", got.vertices());
    for v in want.vertices() {
        assert!(
            got.vertices().iter().any(|g| (g[0] - v[0]).hypot(g[1] - v[1]) < 1e-3),
            "corner {v:?} missing from {:?}",
            got.vertices()
        );
    }
    // Without the tables, only the wheel cells count.
    let mut wheels_only = out.model.clone();
    wheels_only.footprint = None;
    let smaller = Footprint::of_model(&wheels_only).expect("footprint");
    assert!(smaller.vertices().len() >= 6 && smaller.radius() <= got.radius() + 1e-9);
}

#[test]
fn delivery_order_does_not_change_the_answer() {
    let file = CellsFile::from_toml_str(SPEC4, "spec4.toml").expect("valid");
    let reference = simulate(&file, 0).expect("solves");
    for seed in 1..50 {
        let out = simulate(&file, seed).expect("solves");
        assert_eq!(out.cells, reference.cells);
        assert_eq!(out.model, reference.model);
    }
}

fn shape(n: usize, seed: u64) -> (CellsFile, BTreeMap<u32, (Lattice, u8)>) {
    mprd_common::geometry::shapes::random_shape(n, seed)
}

/// The direct computation from a generated shape's global poses (cell 2 is its cockpit).
struct Direct<'a> {
    poses: &'a BTreeMap<u32, (Lattice, u8)>,
    /// p0 in the global frame (m).
    p0: (f64, f64),
    /// Heading of x_R in the global frame (rad).
    eta: f64,
}

impl<'a> Direct<'a> {
    fn of(poses: &'a BTreeMap<u32, (Lattice, u8)>) -> Self {
        let global = |id: u32| poses[&id].0.to_xy();
        let count = poses.len() as f64;
        let (sx, sy) = poses.keys().map(|&id| global(id)).fold((0.0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
        let p0 = (sx / count, sy / count);
        let pc = global(2);
        Direct { poses, p0, eta: (pc.1 - p0.1).atan2(pc.0 - p0.0) }
    }

    /// Cell `id`'s centre in the global frame (m).
    fn global(&self, id: u32) -> (f64, f64) {
        self.poses[&id].0.to_xy()
    }

    /// Global point `g` in the frame of cell `id`.
    fn in_cell(&self, id: u32, g: (f64, f64)) -> (f64, f64) {
        let (p, o) = self.poses[&id];
        let (px, py) = p.to_xy();
        let theta = o as f64 * std::f64::consts::PI / 3.0;
        let (dx, dy) = (g.0 - px, g.1 - py);
        (theta.cos() * dx + theta.sin() * dy, -theta.sin() * dx + theta.cos() * dy)
    }

    /// Global point `g` in Σ_R.
    fn in_robot(&self, g: (f64, f64)) -> (f64, f64) {
        let (dx, dy) = (g.0 - self.p0.0, g.1 - self.p0.1);
        (self.eta.cos() * dx + self.eta.sin() * dy, -self.eta.sin() * dx + self.eta.cos() * dy)
    }
}

proptest! {
    #![proptest_config(support::proptest_cases(64))]

    /// Every cell's result equals the direct computation from the global shape.
    #[test]
    fn random_shapes_match_direct_computation(n in 3usize..40, seed in 1u64..u64::MAX, order in 0u64..1000) {
        let (file, poses) = shape(n, seed);
        prop_assert!(file.validate().is_ok(), "{:?}", file.validate());
        let out = simulate(&file, order);
        // A cockpit exactly at the centroid is a legitimate error; skip that shape.
        if let Err(RunError::Geometry(GeometryError::CockpitAtCentre { .. })) = out { return Ok(()); }
        let out = out.expect("solves");
        let direct = Direct::of(&poses);
        for view in &out.cells {
            let want = direct.in_cell(view.id, direct.p0);
            prop_assert!(close(view.p0_local, want), "cell {} p0 {:?} vs {:?}", view.id, view.p0_local, want);
            prop_assert_eq!(view.positions.len(), poses.len());
            for (&other, &xy) in &view.positions {
                prop_assert!(close(xy, direct.in_cell(view.id, direct.global(other))));
            }
        }
        // Wheel coordinates in Σ_R: x_R from p0 towards the cockpit.
        for w in &out.wheels {
            prop_assert!(close((w.x, w.y), direct.in_robot(direct.global(w.id))));
        }
        prop_assert_eq!(out.model.wheels.len(), out.wheels.len());
    }
}

#[test]
fn messages_and_rounds_stay_within_their_bounds() {
    for (n, seed) in [(10, 7u64), (60, 11), (150, 13)] {
        let (file, _) = shape(n, seed);
        let Ok(out) = simulate(&file, 0) else { continue };
        let links: usize = file.cells.iter().map(|c| c.contacts.len()).sum();
        assert!(out.messages as usize <= n * links + n * n, "{n} cells: {} messages", out.messages);
        // Rounds: the hop diameter of the cell graph plus a constant.
        let diameter = diameter(&file);
        assert!(out.rounds as usize <= diameter + 2, "{n} cells: {} rounds, diameter {diameter}", out.rounds);
        assert!(out.rounds as usize >= diameter, "{n} cells: {} rounds, diameter {diameter}", out.rounds);
    }
}

fn diameter(file: &CellsFile) -> usize {
    mprd_common::geometry::shapes::hop_diameter(file)
}

fn file_err(text: &str) -> String {
    match CellsFile::from_toml_str(text, "c.toml") {
        Ok(_) => panic!("expected an error:\n{text}"),
        Err(e) => e.to_string(),
    }
}

#[test]
fn every_validation_error_names_the_cells() {
    let base = |extra: &str| {
        format!(
            "[[cell]]\nid = 1\nkind = \"cpu\"\nmaster = true\ncontacts = {{ b = [2, \"a\"] }}\n[[cell]]\nid = 2\nkind = \"wheel\"\ncockpit = true\n{extra}\n"
        )
    };
    let e = file_err(&base("contacts = { a = [1, \"b\"], x = [1, \"a\"] }"));
    assert!(e.contains("cell 2: unknown side 'x'"), "{e}");
    let e = file_err(&base("contacts = { a = [1, \"b\"], c = [2, \"f\"] }"));
    assert!(e.contains("cell 2 lists itself"), "{e}");
    let e = file_err(&base("contacts = { a = [1, \"b\"], c = [7, \"f\"] }"));
    assert!(e.contains("cell 2 lists cell 7 on side c, but there is no cell 7"), "{e}");
    let e = file_err(&base("contacts = {}"));
    assert!(e.contains("cells 1 and 2 disagree"), "{e}");
    let e = file_err(&base("contacts = { a = [1, \"c\"] }"));
    assert!(e.contains("cells 1 and 2 disagree") || e.contains("cells 2 and 1 disagree"), "{e}");
    let e = file_err(&base("contacts = { a = [1, \"b\"] }").replace("master = true", ""));
    assert!(e.contains("exactly one cell must be master, found 0"), "{e}");
    let e = file_err(&base("contacts = { a = [1, \"b\"] }\nmaster = true"));
    assert!(e.contains("exactly one cell must be master, found 2"), "{e}");
    let e = file_err(&base("contacts = { a = [1, \"b\"] }").replace("cockpit = true", ""));
    assert!(e.contains("exactly one cell must be cockpit"), "{e}");
    let e = file_err(&(base("contacts = { a = [1, \"b\"] }") + "[[cell]]\nid = 3\nkind = \"battery\"\n"));
    assert!(e.contains("falls apart: cells [3]"), "{e}");
    let e = file_err(&(base("contacts = { a = [1, \"b\"] }") + "[[cell]]\nid = 2\nkind = \"battery\"\n"));
    assert!(e.contains("cell id 2 is used twice"), "{e}");
    let e = file_err(&base("contacts = { a = [1, \"b\"] }").replace("kind = \"cpu\"", "kind = \"cpu\"\nradius = 0.1"));
    assert!(e.contains("cell 1: radius, offset and node ids belong to wheel cells"), "{e}");
    let e = file_err(&base("contacts = { a = [1, \"b\"] }").replace("\"wheel\"", "\"engine\""));
    assert!(e.contains("unknown variant `engine`"), "{e}");
}

/// Tables that agree pairwise but cannot exist in the plane: found while running.
#[test]
fn inconsistent_cycles_and_collisions_are_found_by_the_cells() {
    // A ring of three cells, each touching both others, closed with a twist: 1–2 and 2–3 and 3–1
    // are symmetric entries, but the triangle does not close.
    let ring = "[[cell]]\nid = 1\nkind = \"cpu\"\nmaster = true\ncontacts = { a = [2, \"d\"], b = [3, \"e\"] }\n\
                [[cell]]\nid = 2\nkind = \"wheel\"\ncockpit = true\ncontacts = { d = [1, \"a\"], b = [3, \"f\"] }\n\
                [[cell]]\nid = 3\nkind = \"wheel\"\ncontacts = { e = [1, \"b\"], f = [2, \"b\"] }\n";
    let file = CellsFile::from_toml_str(ring, "ring.toml").expect("pairwise consistent");
    match simulate(&file, 0) {
        Err(RunError::Geometry(GeometryError::Inconsistent { id, .. } | GeometryError::Collision { a: id, .. })) => {
            assert!([1, 2, 3].contains(&id))
        }
        other => panic!("expected an inconsistency, got {other:?}"),
    }
    // Cell 2 on side a of cell 1 sits at u; cell 4 on side b of cell 1 at v; cell 3 on side f of
    // cell 4 at v + (u − v) = u: cells 2 and 3 would coincide, though no table says so.
    let clash = "[[cell]]\nid = 1\nkind = \"cpu\"\nmaster = true\ncontacts = { a = [2, \"d\"], b = [4, \"e\"] }\n\
                 [[cell]]\nid = 2\nkind = \"wheel\"\ncockpit = true\ncontacts = { d = [1, \"a\"] }\n\
                 [[cell]]\nid = 4\nkind = \"battery\"\ncontacts = { e = [1, \"b\"], f = [3, \"c\"] }\n\
                 [[cell]]\nid = 3\nkind = \"wheel\"\ncontacts = { c = [4, \"f\"] }\n";
    let file = CellsFile::from_toml_str(clash, "clash.toml").expect("pairwise consistent");
    let r = simulate(&file, 0);
    assert!(matches!(r, Err(RunError::Geometry(GeometryError::Collision { a: 2, b: 3, .. }))), "{r:?}");
}

#[test]
fn a_cell_added_and_removed_leads_to_the_new_model() {
    let file = CellsFile::from_toml_str(SPEC4, "spec4.toml").expect("valid");
    let mut agents: Vec<CellAgent> = file.cells.iter().map(|c| CellAgent::new(c.clone(), "robot3")).collect();
    let mut queue: Vec<CellMessage> = Vec::new();
    // Deliver everything (in any order), then let every cell flush what it learned; again until
    // nothing is sent.
    let run = |agents: &mut Vec<CellAgent>, queue: &mut Vec<CellMessage>| loop {
        while let Some(m) = queue.pop() {
            if let Some(a) = agents.iter_mut().find(|a| a.id() == m.to) {
                a.receive(&m, queue);
            }
        }
        for a in agents.iter_mut() {
            a.flush(queue);
        }
        if queue.is_empty() {
            break;
        }
    };
    for a in agents.iter_mut() {
        a.start(&mut queue);
    }
    run(&mut agents, &mut queue);
    let master = |agents: &Vec<CellAgent>| {
        agents.iter().find(|a| a.id() == 1).and_then(|a| a.model()).expect("model").expect("ok")
    };
    assert_eq!(master(&agents).wheels.len(), 3);

    // A new wheel cell 5 docks on side c of cell 2 with its side e.
    let mut new_cell = CellDef {
        id: 5,
        kind: CellKind::Wheel,
        master: false,
        cockpit: false,
        contacts: BTreeMap::from([(Side::E, (2, Side::C))]),
        wheel: None,
    };
    agents.push(CellAgent::new(new_cell.clone(), "robot3"));
    let two = agents.iter().position(|a| a.id() == 2).expect("cell 2");
    let mut contacts = agents[two].def().contacts.clone();
    contacts.insert(Side::C, (5, Side::E));
    agents[two].set_contacts(contacts.clone(), &mut queue);
    let five = agents.len() - 1;
    agents[five].start(&mut queue);
    run(&mut agents, &mut queue);
    let m = master(&agents);
    assert_eq!(m.wheels.len(), 4);
    assert_eq!(m.wheels.iter().map(|w| w.id).collect::<BTreeSet<_>>(), BTreeSet::from([2, 3, 4, 5]));
    assert!(agents.iter().all(|a| a.generation() == 1 && a.is_complete()));

    // It leaves again.
    contacts.remove(&Side::C);
    agents[two].set_contacts(contacts, &mut queue);
    new_cell.contacts.clear();
    agents.remove(five);
    run(&mut agents, &mut queue);
    let m = master(&agents);
    assert_eq!(m.wheels.len(), 3);
    assert_eq!(m, simulate(&file, 0).expect("solves").model);
}

#[test]
fn theta_rule_is_used_for_orientations() {
    assert_eq!(relative_rotation(Side::B, Side::A), 4);
}

mod wave {
    //! The aggregating echo wave ([`WaveAgent`]): the same answers as the flooding protocol, with
    //! messages that grow with the links.

    use super::*;
    use mprd_common::geometry::protocol::lockstep;
    use mprd_common::geometry::wave::{WaveAgent, WaveMessage};

    proptest! {
        #![proptest_config(support::proptest_cases(64))]

        /// Every cell's p0 and place in Σ_R, the master's positions and the model equal the
        /// direct computation and the flood's model.
        #[test]
        fn random_shapes_match_direct_computation(n in 2usize..60, seed in 1u64..u64::MAX, order in 0u64..1000) {
            let (file, poses) = shape(n, seed);
            let out = lockstep::<WaveAgent>(&file, order);
            if let Err(RunError::Geometry(GeometryError::CockpitAtCentre { .. })) = out { return Ok(()); }
            let out = out.expect("solves");
            let direct = Direct::of(&poses);
            prop_assert_eq!(out.cells.len(), poses.len());
            for view in &out.cells {
                let want = direct.in_cell(view.id, direct.p0);
                prop_assert!(close(view.p0_local, want), "cell {} p0 {:?} vs {:?}", view.id, view.p0_local, want);
                prop_assert!(close(view.robot_xy, direct.in_robot(direct.global(view.id))));
                if view.id == 1 {
                    prop_assert_eq!(view.positions.len(), poses.len());
                    for (&other, &xy) in &view.positions {
                        prop_assert!(close(xy, direct.in_cell(1, direct.global(other))));
                    }
                }
            }
            for w in &out.wheels {
                prop_assert!(close((w.x, w.y), direct.in_robot(direct.global(w.id))));
            }
            if n < 40 {
                let flood = simulate(&file, 0).expect("flood solves").model;
                prop_assert_eq!(out.model.wheels.len(), flood.wheels.len());
                for (a, b) in out.model.wheels.iter().zip(&flood.wheels) {
                    prop_assert!(a.id == b.id && close((a.x, a.y), (b.x, b.y)) && (a.offset - b.offset).abs() < 1e-9);
                }
                prop_assert_eq!(&out.model.footprint, &flood.footprint);
            }
            let links: u64 = file.cells.iter().map(|c| c.contacts.len() as u64).sum::<u64>() / 2;
            prop_assert_eq!(out.messages, 2 * links + 2 * (n as u64 - 1));
        }
    }

    #[test]
    fn inconsistent_cycles_and_collisions_are_found() {
        let ring = "[[cell]]\nid = 1\nkind = \"cpu\"\nmaster = true\ncontacts = { a = [2, \"d\"], b = [3, \"e\"] }\n\
                    [[cell]]\nid = 2\nkind = \"wheel\"\ncockpit = true\ncontacts = { d = [1, \"a\"], b = [3, \"f\"] }\n\
                    [[cell]]\nid = 3\nkind = \"wheel\"\ncontacts = { e = [1, \"b\"], f = [2, \"b\"] }\n";
        let file = CellsFile::from_toml_str(ring, "ring.toml").expect("pairwise consistent");
        for order in 0..20 {
            match lockstep::<WaveAgent>(&file, order) {
                Err(RunError::Geometry(GeometryError::Inconsistent { id, via_a, via_b, .. })) => {
                    assert!([2, 3].contains(&id) && via_a != via_b, "{id} {via_a} {via_b}")
                }
                other => panic!("expected an inconsistent cycle, got {other:?}"),
            }
        }
        let clash = "[[cell]]\nid = 1\nkind = \"cpu\"\nmaster = true\ncontacts = { a = [2, \"d\"], b = [4, \"e\"] }\n\
                     [[cell]]\nid = 2\nkind = \"wheel\"\ncockpit = true\ncontacts = { d = [1, \"a\"] }\n\
                     [[cell]]\nid = 4\nkind = \"battery\"\ncontacts = { e = [1, \"b\"], f = [3, \"c\"] }\n\
                     [[cell]]\nid = 3\nkind = \"wheel\"\ncontacts = { c = [4, \"f\"] }\n";
        let file = CellsFile::from_toml_str(clash, "clash.toml").expect("pairwise consistent");
        let r = lockstep::<WaveAgent>(&file, 0);
        assert!(matches!(r, Err(RunError::Geometry(GeometryError::Collision { a: 2, b: 3, seen_by: 1 }))), "{r:?}");
        // Two cockpits.
        let two = SPEC4.replacen("kind = \"wheel\"\n", "kind = \"wheel\"\ncockpit = true\n", 3);
        if let Ok(file) = CellsFile::from_toml_str(&two, "two.toml") {
            let r = lockstep::<WaveAgent>(&file, 0);
            assert!(matches!(r, Err(RunError::Geometry(GeometryError::Cockpit { .. }))), "{r:?}");
        }
    }

    #[test]
    fn a_table_its_neighbour_does_not_share_is_named_and_nothing_completes() {
        let file = CellsFile::from_toml_str(SPEC4, "spec4.toml").expect("valid");
        let mut defs = file.cells.clone();
        // Cell 3 says it touches cell 1 with side b instead of a.
        let three = defs.iter_mut().find(|c| c.id == 3).expect("cell 3");
        let (_, (n, t)) = three.contacts.pop_first().expect("a contact");
        three.contacts.insert(Side::B, (n, t));
        let mut agents: Vec<WaveAgent> = defs.into_iter().map(|c| WaveAgent::new(c, "robot3")).collect();
        let mut queue: Vec<WaveMessage> = Vec::new();
        for a in agents.iter_mut() {
            a.start(&mut queue);
        }
        while let Some(m) = queue.pop() {
            if let Some(a) = agents.iter_mut().find(|a| a.id() == m.to) {
                a.receive(&m, &mut queue);
            }
        }
        let r = mprd_common::geometry::protocol::collect(&agents);
        assert!(matches!(r, Err(RunError::Geometry(GeometryError::Asymmetric { .. }))), "{r:?}");
        assert!(agents.iter().all(|a| !a.is_complete()));
    }

    #[test]
    fn a_cell_added_and_removed_leads_to_the_new_model() {
        let file = CellsFile::from_toml_str(SPEC4, "spec4.toml").expect("valid");
        let mut agents: Vec<WaveAgent> = file.cells.iter().map(|c| WaveAgent::new(c.clone(), "robot3")).collect();
        let mut queue: Vec<WaveMessage> = Vec::new();
        let run = |agents: &mut Vec<WaveAgent>, queue: &mut Vec<WaveMessage>| {
            while let Some(m) = queue.pop() {
                if let Some(a) = agents.iter_mut().find(|a| a.id() == m.to) {
                    a.receive(&m, queue);
                }
            }
        };
        for a in agents.iter_mut() {
            a.start(&mut queue);
        }
        run(&mut agents, &mut queue);
        let model = |agents: &Vec<WaveAgent>| {
            agents.iter().find(|a| a.id() == 1).and_then(|a| a.model()).expect("model").expect("ok")
        };
        assert_eq!(model(&agents).wheels.len(), 3);

        // A new wheel cell 5 docks on side c of wheel cell 3 (not the master) with its side e.
        let new_cell = CellDef {
            id: 5,
            kind: CellKind::Wheel,
            master: false,
            cockpit: false,
            contacts: BTreeMap::from([(Side::E, (3, Side::C))]),
            wheel: None,
        };
        agents.push(WaveAgent::new(new_cell, "robot3"));
        let five = agents.len() - 1;
        agents[five].start(&mut queue);
        let three = agents.iter().position(|a| a.id() == 3).expect("cell 3");
        let mut contacts = file.cells.iter().find(|c| c.id == 3).expect("cell 3").contacts.clone();
        contacts.insert(Side::C, (5, Side::E));
        agents[three].set_contacts(contacts.clone(), &mut queue);
        run(&mut agents, &mut queue);
        let m = model(&agents);
        assert_eq!(m.wheels.iter().map(|w| w.id).collect::<BTreeSet<_>>(), BTreeSet::from([2, 3, 4, 5]));
        assert!(agents.iter().all(|a| a.generation() == 1 && a.is_complete()));

        // It leaves again: the model is the original one.
        contacts.remove(&Side::C);
        agents[three].set_contacts(contacts, &mut queue);
        agents.remove(five);
        run(&mut agents, &mut queue);
        assert_eq!(model(&agents), simulate(&file, 0).expect("solves").model);
        assert!(agents.iter().all(|a| a.generation() == 2 && a.is_complete()));
    }
}
