//! B_m from what the robots report at init (SPEC §3, §5): each robot's Z and S̄, from its own
//! model, joined at its pose in the fleet. Every robot of the fleet must report, and the result
//! must hold every motion of the fleet file's B_m, against which the plan was checked at
//! `settings`: a robot whose model differs from the master's copy is found here, before anything
//! moves. A plain function of the replies, unit-tested.

use mprd_common::fleet::Fleet;
use mprd_common::formation::Formation;
use mprd_common::messages::Reply;
use mprd_common::motion::MotionSpaces;
use mprd_common::subspace::{Subspace, DEFAULT_TOLERANCE};
use nalgebra::Vector3;

fn to_space(basis: &[[f64; 3]]) -> Subspace {
    if basis.is_empty() {
        Subspace::zero()
    } else {
        let vectors: Vec<Vector3<f64>> = basis.iter().map(|v| Vector3::new(v[0], v[1], v[2])).collect();
        Subspace::span(&vectors, DEFAULT_TOLERANCE)
    }
}

/// The formation of `fleet` from the motion spaces in `replies` (one per robot, any order).
pub fn reported_formation<'a>(
    fleet: &Fleet,
    replies: impl IntoIterator<Item = &'a Reply>,
) -> Result<Formation, String> {
    let replies: Vec<&Reply> = replies.into_iter().collect();
    let mut members = Vec::with_capacity(fleet.robots.len());
    for robot in &fleet.robots {
        let reported = replies.iter().find(|r| r.robot == robot.name).and_then(|r| r.spaces.as_ref());
        let Some(spaces) = reported else { return Err(format!("robot '{}' reported no motion spaces", robot.name)) };
        let all = spaces.z.iter().chain(&spaces.s_bar).flatten();
        if spaces.z.len() > 3 || spaces.s_bar.len() > 3 || !all.clone().all(|v| v.is_finite()) {
            return Err(format!("robot '{}' reported motion spaces that are not bases of R³", robot.name));
        }
        let spaces = MotionSpaces::from_z_s_bar(to_space(&spaces.z), to_space(&spaces.s_bar), DEFAULT_TOLERANCE);
        members.push((robot.name.clone(), robot.pose, spaces));
    }
    let formation = Formation::new(&members, DEFAULT_TOLERANCE);
    let planned = Formation::of_fleet(fleet, DEFAULT_TOLERANCE).spaces.b;
    if let Some(v) = planned.basis().iter().find(|v| !formation.spaces.b.contains(v, DEFAULT_TOLERANCE)) {
        return Err(format!(
            "the robots' own models allow less than the fleet file (B_m of dimension {} instead of {}; \
             ({:.3}, {:.3}, {:.3}) is missing): their model files differ from the master's",
            formation.spaces.b.dim(),
            planned.dim(),
            v.x,
            v.y,
            v.z
        ));
    }
    Ok(formation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::{NodeState, Outcome, SpacesMessage};

    fn fleet() -> Fleet {
        let text = "name = \"p\"\n[[robot]]\nname = \"a\"\npose = [0.0, 0.0, 0.0]\n\
                    [[robot.wheel]]\nid = 1\nkind = \"steered\"\nx = 0.3\ny = 0.0\nradius = 0.05\n\
                    [[robot.wheel]]\nid = 2\nkind = \"steered\"\nx = -0.3\ny = 0.0\nradius = 0.05\n\
                    [[robot]]\nname = \"b\"\npose = [0.0, 0.5, 0.0]\n\
                    [[robot.wheel]]\nid = 3\nkind = \"steered\"\nx = 0.3\ny = 0.0\nradius = 0.05\n\
                    [[robot.wheel]]\nid = 4\nkind = \"steered\"\nx = -0.3\ny = 0.0\nradius = 0.05\n";
        let mut none = |p: &str| -> Result<(String, String), String> { Err(p.to_string()) };
        Fleet::from_toml_str(text, "p.toml", &mut none).unwrap_or_else(|e| panic!("{e}"))
    }

    fn reply(fleet: &Fleet, i: usize) -> Reply {
        let s = MotionSpaces::of(&fleet.robots[i].model, DEFAULT_TOLERANCE);
        let mut r = Reply::new(&fleet.robots[i].name, NodeState::Initialised, Outcome::Done("init".into()));
        r.spaces = Some(SpacesMessage { z: s.z.basis_arrays(), s_bar: s.s_bar.basis_arrays() });
        r
    }

    #[test]
    fn every_robot_must_report_and_the_models_must_allow_what_the_fleet_file_does() {
        let f = fleet();
        let (a, b) = (reply(&f, 0), reply(&f, 1));
        let formation = reported_formation(&f, [&b, &a]).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(formation.spaces.b.dim(), 3);
        let e = reported_formation(&f, [&a]).err().unwrap_or_default();
        assert!(e.contains("robot 'b' reported no motion spaces"), "{e}");
        // Robot b's own model has a fixed wheel: it cannot move sideways, the fleet file says it can.
        let mut fixed = b.clone();
        fixed.spaces = Some(SpacesMessage { z: vec![[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], s_bar: vec![[0.0, 1.0, 0.0]] });
        let e = reported_formation(&f, [&a, &fixed]).err().unwrap_or_default();
        assert!(e.contains("differ from the master's") && e.contains("instead of 3"), "{e}");
        let mut bad = b.clone();
        bad.spaces = Some(SpacesMessage { z: vec![[f64::NAN, 0.0, 0.0]], s_bar: Vec::new() });
        assert!(reported_formation(&f, [&a, &bad]).is_err());
    }
}
