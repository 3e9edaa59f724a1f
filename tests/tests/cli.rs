//! The offline CLI as operators use it: real `mprd-host` processes on the example robots and fleets.

use mprd_tests::{example, run};
use serde_json::Value;
use std::process::Output;

fn json(out: &Output) -> Value {
    assert!(out.status.success(), "failed: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    match serde_json::from_str(&text) {
        Ok(v) => v,
        Err(e) => panic!("stdout is not exactly one JSON document ({e}):\n{text}"),
    }
}

fn host(args: &[&str]) -> Output {
    run("mprd-host", args)
}

fn path(name: &str) -> String {
    example(name).display().to_string()
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

#[test]
fn model_json_has_the_documented_keys() {
    let v = json(&host(&["model", &path("robot3.toml"), "--json"]));
    for key in ["name", "wheels", "J_q", "C_q", "Z", "S_bar", "B", "dim_B"] {
        assert!(v.get(key).is_some(), "missing key {key}");
    }
    assert_eq!(v["name"], "robot3");
    assert_eq!(v["dim_B"], 3);
    // The SPEC §4 example: wheel 3 at α = 120°, l = 0.26.
    let w3 = &v["wheels"][1];
    assert_eq!(w3["id"], 3);
    assert!((num(&w3["alpha"]).to_degrees() - 120.0).abs() < 0.01);
    assert!((num(&w3["l"]) - 0.26).abs() < 1e-4);
    for key in ["id", "kind", "mode", "x", "y", "l", "alpha"] {
        assert!(w3.get(key).is_some(), "wheel misses {key}");
    }
    assert_eq!(v["J_q"].as_array().map(Vec::len), Some(6));
    assert_eq!(v["C_q"].as_array().map(Vec::len), Some(0));
}

#[test]
fn model_report_says_what_the_robot_can_do() {
    let out = host(&["model", &path("robot5.toml")]);
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("robot 'robot5': 5 wheels"), "{text}");
    assert!(text.contains("Campion class (1, 2)"), "{text}");
    assert!(text.contains("omnidirectional"), "{text}");
}

#[test]
fn fleet_json_with_command() {
    let v = json(&host(&["fleet", &path("pair.toml"), "--command", "0.5,0,0.3", "--json"]));
    for key in ["B", "dim_B", "Z", "S_bar", "robots", "command"] {
        assert!(v.get(key).is_some(), "missing key {key}");
    }
    assert_eq!(v["dim_B"], 3);
    let robots = v["robots"].as_array().cloned().unwrap_or_default();
    assert_eq!(robots.len(), 2);
    assert_eq!(robots[0]["name"], "master");
    // Master frame at (−0.26, 0): p0,m lies 0.26 m ahead of it, γ = 0.
    assert!((num(&robots[0]["shift"]["l"]) - 0.26).abs() < 1e-9);
    assert!(num(&robots[0]["shift"]["alpha"]).abs() < 1e-9);
    let c = &v["command"];
    assert_eq!(c["feasible"], true);
    assert_eq!(c["reconfigured"], false);
    for key in ["requested", "feasible", "executed", "reconfigured", "robots"] {
        assert!(c.get(key).is_some(), "command misses {key}");
    }
    let master = &c["robots"][0];
    // ξ at the master's centre: (0.5 − 0.3·0, 0 + 0.3·(−0.26), 0.3).
    assert!((num(&master["xi"][1]) + 0.078).abs() < 1e-9);
    let wheels = master["wheels"].as_array().cloned().unwrap_or_default();
    assert_eq!(wheels.len(), 3);
    for w in &wheels {
        for key in ["id", "beta", "omega", "drive_angle"] {
            assert!(w.get(key).is_some(), "wheel misses {key}");
        }
    }
    assert!(master["icr"].is_array());
}

#[test]
fn pure_translation_has_icr_at_infinity() {
    let v = json(&host(&["fleet", &path("single5.toml"), "--command", "0.3,0.1,0", "--json"]));
    assert!(v["command"]["robots"][0]["icr"].is_null());
}

#[test]
fn distributed_fleet_can_rotate_only_together() {
    let v = json(&host(&["fleet", &path("distributed.toml"), "--json"]));
    assert_eq!(v["dim_B"], 3, "two single wheels together control rotation");
    for r in v["robots"].as_array().cloned().unwrap_or_default() {
        assert_eq!(r["dim_B_local"], 2, "one wheel alone cannot rotate its own frame");
    }
}

#[test]
fn infeasible_command_is_reconfigured() {
    let dir = std::env::temp_dir().join(format!("mprd-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let fleet = dir.join("diff.toml");
    std::fs::write(
        &fleet,
        "name = \"diff\"\n[[robot]]\nname = \"d\"\npose = [0.0, 0.0, 0.0]\n\
         [[robot.wheel]]\nid = 1\nkind = \"fixed\"\nx = 0.0\ny = 0.2\nbeta = 0.0\nradius = 0.05\n\
         [[robot.wheel]]\nid = 2\nkind = \"fixed\"\nx = 0.0\ny = -0.2\nbeta = 3.141592653589793\nradius = 0.05\n\
         [[robot.wheel]]\nid = 3\nkind = \"castor\"\nx = -0.3\ny = 0.0\nradius = 0.03\n",
    )
    .expect("write");
    let v = json(&host(&["fleet", &fleet.display().to_string(), "--command", "0.5,0.2,0", "--json"]));
    assert_eq!(v["dim_B"], 2);
    let c = &v["command"];
    assert_eq!(c["feasible"], false);
    assert_eq!(c["reconfigured"], true);
    assert!(num(&c["executed"][1]).abs() < 1e-9, "the sideways part is removed");
    let text =
        String::from_utf8_lossy(&host(&["fleet", &fleet.display().to_string(), "--command", "0.5,0.2,0"]).stdout)
            .to_string();
    assert!(text.contains("translate along x_R,m and rotate about p0,m"), "{text}");
    assert!(text.contains("NOT executable") && text.contains("reconfigured:"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

fn fails_with(args: &[&str], needle: &str) {
    let out = host(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "expected failure for {args:?}");
    assert!(err.contains(needle), "stderr lacks '{needle}': {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one-line error: {err}");
}

#[test]
fn bad_input_gives_one_line_errors() {
    fails_with(&["model", "/nonexistent/robot.toml"], "cannot read /nonexistent/robot.toml");
    let dir = std::env::temp_dir().join(format!("mprd-cli-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let bad = dir.join("bad.toml");
    std::fs::write(&bad, "name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = 0.0\nradius = -1.0\n")
        .expect("write");
    let bad = bad.display().to_string();
    fails_with(&["model", &bad], &format!("{bad}:2: wheel 1: radius must be greater than zero"));
    let fleet = dir.join("fleet.toml");
    std::fs::write(&fleet, "name = \"f\"\n[[robot]]\nmodel = \"missing.toml\"\npose = [0.0, 0.0, 0.0]\n")
        .expect("write");
    fails_with(&["fleet", &fleet.display().to_string()], "cannot read model 'missing.toml'");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_command_arguments_are_refused() {
    for (arg, needle) in
        [("1,2", "three comma-separated"), ("1,x,3", "VY 'x' is not a number"), ("1,2,inf", "W must be finite")]
    {
        let out = host(&["fleet", &path("pair.toml"), "--command", arg]);
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(needle), "{arg}: {err}");
    }
}

#[test]
fn master_and_slave_check_their_arguments() {
    let out = run("mprd-master", &["--fleet", &path("pair.toml"), "--check"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = run("mprd-master", &["--fleet", &path("pair.toml"), "--drive", "can0", "--check"]);
    assert!(
        !out.status.success()
            && String::from_utf8_lossy(&out.stderr)
                .contains("expected 'sim', 'socketcan:IFACE' or 'socketcand:HOST:PORT:CHANNEL'")
    );
    let out = run("mprd-slave", &["--model", &path("robot2.toml"), "--fleet", "pair", "--check"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = run("mprd-slave", &["--model", &path("robot2.toml"), "--fleet", "a/b", "--check"]);
    assert!(!out.status.success());
    // Names are key chunks wherever they enter: a slave's --robot, a fleet file's robots.
    for bad in ["*", "a/b", "x y"] {
        let out = run("mprd-slave", &["--model", &path("robot2.toml"), "--robot", bad, "--fleet", "pair", "--check"]);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains("--robot: robot name"), "{bad}: {err}");
    }
    let dir = std::env::temp_dir().join(format!("mprd-cli-names-{}", std::process::id()));
    assert!(std::fs::create_dir_all(&dir).is_ok());
    let _ = std::fs::copy(path("robot2.toml"), dir.join("robot2.toml"));
    for bad in ["*", "a/b"] {
        let fleet = dir.join("fleet.toml");
        let text =
            format!("name = \"pair\"\n[[robot]]\nname = \"{bad}\"\nmodel = \"robot2.toml\"\npose = [0.0, 0.0, 0.0]\n");
        assert!(std::fs::write(&fleet, text).is_ok());
        let fleet = fleet.display().to_string();
        for (binary, args) in
            [("mprd-master", vec!["--fleet", &fleet, "--check"]), ("mprd-host", vec!["fleet", &fleet])]
        {
            let out = run(binary, &args);
            let err = String::from_utf8_lossy(&out.stderr);
            assert!(!out.status.success() && err.contains(&format!("robot name '{bad}'")), "{binary}: {err}");
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    let spec4 = mprd_tests::workspace_root().join("deploy/cells/spec4.toml").display().to_string();
    let out = run("mprd-slave", &["--cells", &spec4, "--fleet", "pair", "--check"]);
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(out.status.success() && text.contains("robot 'robot3' (3 wheels)"), "{text}");
    let out = run(
        "mprd-slave",
        &["--model", &path("robot2.toml"), "--fleet", "pair", "--clock-drift-ppm", "5000", "--check"],
    );
    assert!(!out.status.success());
}

fn cells(name: &str) -> String {
    mprd_tests::workspace_root().join("deploy").join("cells").join(name).display().to_string()
}

#[test]
fn geometry_reproduces_the_spec_example_on_both_transports() {
    let memory = json(&host(&["geometry", &cells("spec4.toml"), "--json"]));
    let zenoh = json(&host(&["geometry", &cells("spec4.toml"), "--json", "--zenoh"]));
    for v in [&memory, &zenoh] {
        for key in ["cells", "wheels", "messages", "rounds"] {
            assert!(v.get(key).is_some(), "missing {key}");
        }
        let c2 = v["cells"].as_array().and_then(|a| a.iter().find(|c| c["id"] == 2)).cloned().unwrap_or_default();
        assert!((num(&c2["p0_local"][0]) - 0.2252).abs() < 1e-4 && (num(&c2["p0_local"][1]) - 0.13).abs() < 1e-9);
        assert_eq!(c2["positions"].as_object().map(|o| o.len()), Some(4));
        let w3 = v["wheels"].as_array().and_then(|a| a.iter().find(|w| w["id"] == 3)).cloned().unwrap_or_default();
        assert!((num(&w3["x"]) + 0.13).abs() < 1e-9 && (num(&w3["y"]) - 0.2252).abs() < 1e-4);
        assert!((num(&w3["alpha"]).to_degrees() - 120.0).abs() < 1e-6);
        for key in ["id", "x", "y", "l", "alpha"] {
            assert!(w3.get(key).is_some(), "wheel misses {key}");
        }
    }
    assert_eq!(memory["cells"], zenoh["cells"], "both transports give the same answer");
    assert_eq!(memory["wheels"], zenoh["wheels"]);
    assert_eq!(memory["protocol"], "flood");
}

#[test]
fn the_wave_finds_the_floods_wheels_with_fewer_messages() {
    for file in ["spec4.toml", "blob19.toml"] {
        let flood = json(&host(&["geometry", &cells(file), "--json"]));
        let wave = json(&host(&["geometry", &cells(file), "--json", "--wave"]));
        assert_eq!(wave["protocol"], "wave");
        let (f, w) = (
            flood["wheels"].as_array().cloned().unwrap_or_default(),
            wave["wheels"].as_array().cloned().unwrap_or_default(),
        );
        assert!(!w.is_empty() && f.len() == w.len(), "{file}: {} vs {} wheels", f.len(), w.len());
        for (a, b) in f.iter().zip(&w) {
            assert_eq!(a["id"], b["id"]);
            for key in ["x", "y", "l", "alpha", "offset"] {
                assert!((num(&a[key]) - num(&b[key])).abs() < 1e-9, "{file}: wheel {} {key}", a["id"]);
            }
        }
        // The flood's count depends on the order of delivery. In the star of spec4 (3 links) the
        // wave always takes 2·3 + 2·3 = 12 messages; so does the flood's luckiest order (seen once
        // in 40 runs), its usual one 15. In blob19 the flood takes 290–450, the wave 120.
        let (w, f) = (num(&wave["messages"]), num(&flood["messages"]));
        let fewer = if file == "spec4.toml" { w <= f } else { w < f };
        assert!(fewer, "{file}: {w} vs {f}");
        // Every cell knows p0; only the master lists every position.
        let listed: Vec<usize> = wave["cells"]
            .as_array()
            .cloned()
            .unwrap_or_default()
            .iter()
            .map(|c| c["positions"].as_object().map_or(0, |o| o.len()))
            .collect();
        assert_eq!(listed.iter().filter(|&&l| l == listed.len()).count(), 1, "{file}: {listed:?}");
        assert_eq!(listed.iter().filter(|&&l| l == 1).count(), listed.len() - 1, "{file}: {listed:?}");
    }
    let r = host(&["geometry", &cells("spec4.toml"), "--wave", "--zenoh"]);
    assert!(!r.status.success(), "--wave runs in memory only");
}

#[test]
fn emitted_model_loads_in_model() {
    let dir = std::env::temp_dir().join(format!("mprd-geometry-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let out = dir.join("emitted.toml");
    let r = host(&["geometry", &cells("blob19.toml"), "--emit-model", &out.display().to_string()]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let v = json(&host(&["model", &out.display().to_string(), "--json"]));
    assert_eq!(v["name"], "blob19");
    assert_eq!(v["wheels"].as_array().map(Vec::len), Some(12));
    assert_eq!(v["dim_B"], 3);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn geometry_errors_name_the_cells() {
    let dir = std::env::temp_dir().join(format!("mprd-geometry-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("temp dir");
    let bad = dir.join("bad.toml");
    std::fs::write(
        &bad,
        "[[cell]]\nid = 1\nkind = \"cpu\"\nmaster = true\ncontacts = { b = [2, \"a\"] }\n[[cell]]\nid = 2\nkind = \"wheel\"\ncockpit = true\ncontacts = { a = [1, \"c\"] }\n",
    )
    .expect("write");
    fails_with(&["geometry", &bad.display().to_string()], "cells 1 and 2 disagree");
    let clash = dir.join("clash.toml");
    std::fs::write(
        &clash,
        "[[cell]]\nid = 1\nkind = \"cpu\"\nmaster = true\ncontacts = { a = [2, \"d\"], b = [4, \"e\"] }\n\
         [[cell]]\nid = 2\nkind = \"wheel\"\ncockpit = true\ncontacts = { d = [1, \"a\"] }\n\
         [[cell]]\nid = 4\nkind = \"battery\"\ncontacts = { e = [1, \"b\"], f = [3, \"c\"] }\n\
         [[cell]]\nid = 3\nkind = \"wheel\"\ncontacts = { c = [4, \"f\"] }\n",
    )
    .expect("write");
    fails_with(&["geometry", &clash.display().to_string()], "cells 2 and 3 are at the same position");
    fails_with(&["geometry", &clash.display().to_string(), "--wave"], "cells 2 and 3 are at the same position");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn measured_wheels_give_the_twist_and_what_they_cannot_see() {
    // Every wheel of robot2 (radius 0.05 m) rolling along x_R at 0.1 m/s: the odometry is that
    // translation, the wheels agree, and every direction is observed.
    let model = json(&host(&["model", &path("robot2.toml"), "--json"]));
    let wheels = model["wheels"].as_array().cloned().unwrap_or_default();
    assert_eq!(wheels.len(), 2);
    let pairs: Vec<String> =
        wheels.iter().map(|w| format!("{},{}", std::f64::consts::FRAC_PI_2 - num(&w["alpha"]), 0.1 / 0.05)).collect();
    let out = json(&host(&["model", &path("robot2.toml"), "--json", "--measured", &pairs.join(";")]));
    let m = &out["measured"];
    let twist: Vec<f64> = m["twist"].as_array().map(|t| t.iter().map(num).collect()).unwrap_or_default();
    assert!((twist[0] - 0.1).abs() < 1e-9 && twist[1].abs() < 1e-9 && twist[2].abs() < 1e-9, "{m}");
    assert!(num(&m["residual_rms_mps"]) < 1e-9, "{m}");
    assert_eq!(m["unobservable"].as_array().map(Vec::len), Some(0), "{m}");
    // A wrong count or a bad number is refused, naming the wheel.
    let o = host(&["model", &path("robot2.toml"), "--measured", "0.1,2"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("1 pairs") && err.contains("2 wheels"), "{err}");
    let o = host(&["model", &path("robot2.toml"), "--measured", "0.1,2;0.2,nan"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("pair 2") && err.contains("'nan'"), "{err}");
}

/// Fails with a message containing `needle` and no panic, clap's or ours (clap's add a usage
/// hint, so more than one line).
fn refused(args: &[&str], needle: &str) {
    let out = host(args);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "expected failure for {args:?}");
    assert!(err.contains(needle), "{args:?}: stderr lacks '{needle}': {err}");
    assert!(!err.contains("panicked") && !err.contains(".rs:") && !err.contains("tip:"), "{args:?}: {err}");
}

#[test]
fn wrong_tool_invocations_say_what_is_wrong_at_once() {
    let at = ["--fleet", "trio", "--connect", "tcp/127.0.0.1:1"];
    let with = |args: &[&'static str]| -> Vec<&'static str> { args.iter().chain(at.iter()).copied().collect() };
    fails_with(&["status", "--fleet", "trio", "--connect", "bogus"], "endpoint 'bogus' is not PROTOCOL/HOST:PORT");
    fails_with(&["status", "--fleet", "trio", "--connect", "tls/127.0.0.1:7447"], "this build speaks tcp and quic");
    fails_with(&["status", "--fleet", "trio", "--connect", "tcp/127.0.0.1:notaport"], "no valid port");
    // Without an endpoint the tool would reach nobody and wait: it says so instead.
    fails_with(&["echo", "mprd/trio/xi", "--fleet", "trio"], "no --connect");
    fails_with(&["hz", "mprd/trio/xi", "--fleet", "trio"], "no --connect");
    fails_with(&with(&["echo", "mprd//x"]), "'mprd//x' is not a key expression");
    fails_with(&with(&["hz", "mprd/trio/**/"]), "is not a key expression");
    fails_with(&with(&["echo", "mprd/trio/xi", "--count", "0"]), "--count 0");
    fails_with(&with(&["echo", "mprd/trio/xi", "--duration", "-2"]), "--duration -2: give a number of seconds above 0");
    refused(&with(&["hz", "mprd/trio/xi", "--seconds", "0"]), "give a whole number of seconds of at least 1");
    refused(&with(&["hz", "mprd/trio/xi", "--seconds", "-1"]), "-1 seconds: give a whole number");
    refused(&["launch", "scenario.toml", "--out", "results", "--rt-priority", "100"], "100 is not in 0..=99");
}

#[test]
fn completions_and_manual_pages() {
    for shell in ["bash", "zsh", "fish"] {
        let out = host(&["completions", shell]);
        let text = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success() && text.contains("mprd-host") && text.contains("teleop"), "{shell}: {text}");
    }
    let dir = std::env::temp_dir().join(format!("mprd-cli-man-{}", std::process::id()));
    let out = host(&["man", "--out", &dir.display().to_string()]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let page = std::fs::read_to_string(dir.join("mprd-host-hz.1")).unwrap_or_default();
    assert!(page.starts_with(".ie") || page.contains(".TH"), "{page}");
    assert!(page.contains("seconds"), "{page}");
    assert!(dir.join("mprd-host.1").is_file() && dir.join("mprd-host-teleop.1").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

/// `echo` ends cleanly on SIGINT also when its shell started it with SIGINT ignored (as a
/// non-interactive shell does for a command in the background).
#[test]
fn echo_ends_on_sigint_even_where_it_was_ignored() {
    let dir = std::env::temp_dir().join(format!("mprd-cli-sigint-{}", std::process::id()));
    assert!(std::fs::create_dir_all(&dir).is_ok());
    let config = dir.join("alone.json5");
    // A peer that listens on a free port of loopback and connects nowhere: echo waits for samples.
    let text =
        "{ mode: \"peer\", listen: { endpoints: [\"tcp/127.0.0.1:0\"] }, scouting: { multicast: { enabled: false } } }";
    assert!(std::fs::write(&config, text).is_ok());
    let bin = mprd_tests::binary("mprd-host").display().to_string();
    let config = config.display().to_string();
    let mut child = std::process::Command::new("sh")
        .args([
            "-c",
            "trap '' INT; exec \"$0\" \"$@\"",
            &bin,
            "echo",
            "mprd/trio/xi",
            "--fleet",
            "trio",
            "--zenoh-config",
            &config,
        ])
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("sh");
    std::thread::sleep(std::time::Duration::from_millis(1500));
    assert!(child.try_wait().ok().flatten().is_none(), "echo ended before it was told to");
    let _ = std::process::Command::new("kill").args(["-INT", &child.id().to_string()]).status();
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(10);
    let status = loop {
        if let Ok(Some(s)) = child.try_wait() {
            break Some(s);
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            break None;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    };
    let _ = std::fs::remove_dir_all(&dir);
    assert!(status.is_some_and(|s| s.success()), "echo did not end on SIGINT: {status:?}");
}
