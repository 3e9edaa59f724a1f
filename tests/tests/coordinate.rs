//! `mprd-host coordinate`: robots on their own paths planned offline by real `mprd-host`
//! processes, on the example corner swap and on files written here.

use mprd_tests::{example, run};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn host(args: &[&str]) -> (bool, String, String) {
    let out = run("mprd-host", args);
    (out.status.success(), String::from_utf8_lossy(&out.stdout).into(), String::from_utf8_lossy(&out.stderr).into())
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// A fresh directory for one test's files.
fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("mprd-coordinate-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("{}: {e}", d.display()));
    d
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    p.display().to_string()
}

#[test]
fn four_robots_swap_corners_without_coming_closer_than_the_clearance() {
    let settings = example("swap4/settings.toml").display().to_string();
    let fleet = example("swap4/fleet.toml").display().to_string();
    let d = dir("swap4");
    let svg = d.join("swap4.svg").display().to_string();
    let (ok, out, err) = host(&["coordinate", &settings, "--fleet", &fleet, "--json", "--svg", &svg]);
    assert!(ok, "{err}");
    let v: Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert!(num(&v["min_clearance_m"]) >= 0.1, "{v}");
    let longest = num(&v["longest_alone_s"]);
    assert!(num(&v["makespan_s"]) > longest, "they cannot all cross the middle at once: {v}");
    let robots = v["robots"].as_array().cloned().unwrap_or_default();
    assert_eq!(robots.len(), 4);
    for r in &robots {
        assert!(num(&r["arrival_s"]) >= num(&r["alone_s"]) - 1e-9, "{r}");
        assert!((num(&r["length_m"]) - 32f64.sqrt()).abs() < 1e-3, "{r}");
    }
    assert!(robots.iter().any(|r| num(&r["waiting_s"]) > 0.5), "someone waits: {v}");
    let picture = std::fs::read_to_string(&svg).unwrap_or_default();
    assert!(picture.starts_with("<svg") && ["r1", "r2", "r3", "r4"].iter().all(|n| picture.contains(n)));
    // The text report says the same.
    let (ok, text, err) = host(&["coordinate", &settings, "--fleet", &fleet]);
    assert!(ok && text.contains("4 robots on their own paths") && text.contains("r4"), "{text}{err}");
    let _ = std::fs::remove_dir_all(d);
}

const LINE_FLEET: &str = r#"
name = "two"
[[robot]]
name = "left"
model = "ROBOT"
pose = [0.0, 0.0, 0.0]
[[robot]]
name = "right"
model = "ROBOT"
pose = [1.0, 0.0, 0.0]
"#;

fn line(start: [f64; 3], length: f64) -> String {
    format!(
        "start = [{}, {}, {}]\nspeed = 0.3\naccel = 0.3\ndecel = 0.3\n[[segment]]\nline = {length}\n",
        start[0], start[1], start[2]
    )
}

#[test]
fn robots_head_on_in_one_corridor_are_refused_naming_both_the_place_and_the_time() {
    let d = dir("corridor");
    let robot = example("robot3.toml").display().to_string();
    let fleet = write(&d, "fleet.toml", &LINE_FLEET.replace("ROBOT", &robot));
    write(&d, "left.toml", &line([0.0, 0.0, 0.0], 4.0));
    write(&d, "right.toml", &line([4.0, 0.1, std::f64::consts::PI], 4.0));
    let settings = write(
        &d,
        "settings.toml",
        "coupled = false\ncycle_ms = 20.0\n[[robot]]\nname = \"left\"\npath = \"left.toml\"\n\
         [[robot]]\nname = \"right\"\npath = \"right.toml\"\n",
    );
    let (ok, _, err) = host(&["coordinate", &settings, "--fleet", &fleet]);
    assert!(!ok, "head on in one corridor: {err}");
    assert!(err.contains("'left'") && err.contains("'right'") && err.contains("t = "), "{err}");
    assert!(err.contains("cannot get past") && err.contains("settings.toml"), "{err}");
    let _ = std::fs::remove_dir_all(d);
}

const CAR_FLEET: &str = r#"
name = "one-car"
[[robot]]
name = "car"
pose = [0.0, 0.0, 0.0]
[[robot.wheel]]
id = 1
kind = "steered"
x = 0.52
y = 0.26
offset = -1.5707963267948966
radius = 0.05
drive_node = 1
steer_node = 2
[[robot.wheel]]
id = 2
kind = "steered"
x = 0.52
y = -0.26
offset = -1.5707963267948966
radius = 0.05
drive_node = 3
steer_node = 4
[[robot.wheel]]
id = 3
kind = "fixed"
x = 0.0
y = 0.26
beta = 0.0
radius = 0.05
[[robot.wheel]]
id = 4
kind = "fixed"
x = 0.0
y = -0.26
beta = 0.0
radius = 0.05
"#;

#[test]
fn a_car_like_robot_gets_a_tangent_plan_and_a_refusal_that_says_where_and_why() {
    let d = dir("car");
    let fleet = write(&d, "fleet.toml", CAR_FLEET);
    write(
        &d,
        "curve.toml",
        "start = [0.0, 0.0, 0.0]\nspeed = 0.3\naccel = 0.3\ndecel = 0.3\n[[segment]]\nline = 0.5\n\
         [[segment]]\narc = { radius = 1.5, angle = 1.0 }\n[[segment]]\nline = 0.5\n",
    );
    let settings = |mode: &str| {
        write(
            &d,
            &format!("{mode}.toml"),
            &format!("coupled = false\ncycle_ms = 20.0\n[[robot]]\nname = \"car\"\npath = \"curve.toml\"\nmode = \"{mode}\"\n"),
        )
    };
    let (ok, out, err) = host(&["coordinate", &settings("tangent"), "--fleet", &fleet]);
    assert!(ok && out.contains("1 robots on their own paths"), "{out}{err}");
    let (ok, _, err) = host(&["coordinate", &settings("fixed_theta"), "--fleet", &fleet]);
    assert!(!ok, "a car cannot keep its heading on a curve");
    assert!(err.contains("robot 'car'") && err.contains("cannot follow") && err.contains("segment 2"), "{err}");
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn bad_independent_settings_are_named() {
    let d = dir("bad");
    let robot = example("robot3.toml").display().to_string();
    let fleet = write(&d, "fleet.toml", &LINE_FLEET.replace("ROBOT", &robot));
    write(&d, "left.toml", &line([0.0, 0.0, 0.0], 2.0));
    write(&d, "right.toml", &line([0.0, 2.0, 0.0], 2.0));
    let both = "[[robot]]\nname = \"left\"\npath = \"left.toml\"\n[[robot]]\nname = \"right\"\npath = \"right.toml\"\n";
    for (i, (text, want)) in [
        (format!("cycle_ms = 20.0\n{both}"), "coupled = false"),
        (format!("coupled = false\ncycle_ms = 20.0\nclearance_m = -1.0\n{both}"), "clearance_m"),
        (format!("coupled = false\ncycle_ms = 20.0\nclearance_m = 1e300\n{both}"), "clearance_m"),
        ("coupled = false\ncycle_ms = 20.0\n[[robot]]\nname = \"left\"\npath = \"left.toml\"\n".into(), "'right'"),
        (
            format!("coupled = false\ncycle_ms = 20.0\n{both}[[robot]]\nname = \"ghost\"\npath = \"left.toml\"\n"),
            "'ghost'",
        ),
        (
            format!("coupled = false\ncycle_ms = 20.0\n{both}[[robot]]\nname = \"left\"\npath = \"left.toml\"\n"),
            "two [[robot]]",
        ),
        (
            "coupled = false\ncycle_ms = 20.0\n[[robot]]\nname = \"left\"\npath = \"left.toml\"\nmode = \"sideways\"\n\
             [[robot]]\nname = \"right\"\npath = \"right.toml\"\n"
                .into(),
            "mode 'sideways'",
        ),
        (format!("coupled = false\ncycle_ms = 20.0\n{}", both.replace("right.toml", "missing.toml")), "missing.toml"),
        (format!("coupled = false\ncycle_ms = 20.0\npath = \"left.toml\"\n{both}"), "[[robot]] table"),
        (
            format!("coupled = false\ncycle_ms = 20.0\n[[segment]]\nxi = [0.1, 0.0, 0.0]\nduration_s = 1.0\n{both}"),
            "[[robot]] table",
        ),
    ]
    .iter()
    .enumerate()
    {
        let settings = write(&d, &format!("s{i}.toml"), text);
        let (ok, _, err) = host(&["coordinate", &settings, "--fleet", &fleet]);
        assert!(!ok && err.contains(want), "{text}\n→ {err}");
    }
    let _ = std::fs::remove_dir_all(d);
}

#[test]
fn a_running_master_refuses_robots_head_on_in_one_corridor_at_settings() {
    // The same refusal from the nodes: real master and slave processes, through `launch`.
    let d = dir("corridor-launch");
    let robot = example("robot3.toml").display().to_string();
    let fleet = write(&d, "fleet.toml", &LINE_FLEET.replace("ROBOT", &robot));
    write(&d, "left.toml", &line([0.0, 0.0, 0.0], 4.0));
    write(&d, "right.toml", &line([4.0, 0.1, std::f64::consts::PI], 4.0));
    let scenario = write(
        &d,
        "corridor.toml",
        &format!(
            "name = \"corridor\"\nfleet = \"{fleet}\"\n[drive]\ncoupled = false\ncycle_ms = 20.0\n\
             [[drive.robot]]\nname = \"left\"\npath = \"left.toml\"\n[[drive.robot]]\nname = \"right\"\npath = \"right.toml\"\n"
        ),
    );
    let out = d.join("out").display().to_string();
    let (ok, text, err) = host(&["launch", &scenario, "--out", &out]);
    let all = format!("{text}{err}");
    assert!(!ok, "head on in one corridor was driven: {all}");
    assert!(all.contains("settings failed") && all.contains("cannot get past"), "{all}");
    assert!(all.contains("'left'") && all.contains("'right'") && all.contains("t = "), "{all}");
    assert!(!all.contains("init "), "nothing after the refused settings: {all}");
    let _ = std::fs::remove_dir_all(d);
}
