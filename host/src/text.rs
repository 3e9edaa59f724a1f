//! Readable (non-JSON) renderings of the analysis reports.

use crate::analysis::{FleetReport, ModelReport};
use std::fmt::Write;

/// Degrees for display, without a negative zero.
fn deg(rad: f64) -> f64 {
    rad.to_degrees() + 0.0
}

fn basis(out: &mut String, label: &str, vectors: &[[f64; 3]]) {
    let _ = write!(out, "  {label:<34} dim {}", vectors.len());
    for v in vectors {
        let _ = write!(out, "  ({:+.4}, {:+.4}, {:+.4})", v[0], v[1], v[2]);
    }
    out.push('\n');
}

/// The model report as text.
pub fn model(r: &ModelReport) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "robot '{}': {} wheels", r.name, r.wheels.len());
    let _ = writeln!(
        out,
        "  {:>5}  {:<8} {:<18} {:>8} {:>8} {:>7} {:>9}",
        "id", "kind", "mode", "x [m]", "y [m]", "l [m]", "alpha [°]"
    );
    for w in &r.wheels {
        let _ = writeln!(
            out,
            "  {:>5}  {:<8} {:<18} {:>8.4} {:>8.4} {:>7.4} {:>9.2}",
            w.id,
            w.kind,
            w.mode,
            w.x,
            w.y,
            w.l,
            deg(w.alpha)
        );
    }
    let _ = writeln!(out, "  J_q: {} rolling rows, C_q: {} sliding rows", r.j_q.len(), r.c_q.len());
    basis(&mut out, "Z (admissible):", &r.z);
    basis(&mut out, "S̄ (not controllable):", &r.s_bar);
    basis(&mut out, "B (admissible and controllable):", &r.b);
    let _ = writeln!(
        out,
        "  degree of mobility δm = {}, of steerability δs = {} (Campion class ({}, {}))",
        r.class.mobility, r.class.steerability, r.class.mobility, r.class.steerability
    );
    let _ = writeln!(out, "  possible motions: {}", r.motions);
    if let Some(m) = &r.measured {
        let [vx, vy, w] = m.twist;
        let _ = writeln!(
            out,
            "  odometry of the measured wheels: ξ = ({vx:.4} m/s, {vy:.4} m/s, {w:.4} rad/s) at p0, residual {:.2e} m/s",
            m.residual_rms_mps
        );
        if m.unobservable.is_empty() {
            let _ = writeln!(out, "    every direction of ξ is observed");
        }
        for [x, y, t] in &m.unobservable {
            let _ = writeln!(out, "    not observable: ({x:.4}, {y:.4}, {t:.4}) — any multiple may be added to ξ");
        }
    }
    out
}

/// The fleet report as text.
pub fn fleet(r: &FleetReport) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "fleet '{}': {} robots", r.name, r.robots.len());
    let _ = writeln!(
        out,
        "  {:<12} {:>8} {:>8} {:>8}   {:>7} {:>8} {:>8}   {:>5} {:>6} {:>5}",
        "robot", "x [m]", "y [m]", "θ [°]", "l [m]", "α [°]", "γ [°]", "dim Z", "dim S̄", "dim B"
    );
    for robot in &r.robots {
        let _ = writeln!(
            out,
            "  {:<12} {:>8.4} {:>8.4} {:>8.2}   {:>7.4} {:>8.2} {:>8.2}   {:>5} {:>6} {:>5}",
            robot.name,
            robot.pose[0],
            robot.pose[1],
            deg(robot.pose[2]),
            robot.shift.l,
            deg(robot.shift.alpha),
            deg(robot.shift.gamma),
            robot.z_local.len(),
            robot.s_bar_local.len(),
            robot.dim_b_local
        );
    }
    for robot in r.robots.iter().filter(|robot| robot.source == "cells") {
        let _ = writeln!(
            out,
            "  {}: model of {} wheels found from its contact tables by the geometry protocol (SPEC §4)",
            robot.name, robot.wheels
        );
    }
    basis(&mut out, "Z_m (admissible):", &r.z);
    basis(&mut out, "S̄_m (not controllable):", &r.s_bar);
    basis(&mut out, "B_m (admissible and controllable):", &r.b);
    let _ = writeln!(out, "  possible motions of the formation: {}", r.motions);
    if let Some(c) = &r.command {
        let v = |a: [f64; 3]| format!("({:+.4} m/s, {:+.4} m/s, {:+.4} rad/s)", a[0], a[1], a[2]);
        let _ = writeln!(
            out,
            "command ξ_m = {}: {}",
            v(c.requested),
            if c.feasible { "executable" } else { "NOT executable" }
        );
        if c.reconfigured {
            let _ = writeln!(out, "  reconfigured: {}", c.reconfiguration.description);
            let _ = writeln!(out, "  executing ξ_m = {}", v(c.executed));
        }
        for robot in &c.robots {
            let icr = match robot.icr {
                Some([x, y]) => format!("ICR at ({x:+.4}, {y:+.4}) m"),
                None => "ICR at infinity".to_string(),
            };
            let _ = writeln!(
                out,
                "  {}: ξ = {}, {icr}{}{}",
                robot.name,
                v(robot.xi),
                if robot.flipped { ", flipped" } else { "" },
                if robot.standstill {
                    ", standing still (every wheel slower than the IK's ε)".to_string()
                } else if robot.scale < 1.0 {
                    format!(", desaturated ×{:.3}", robot.scale)
                } else {
                    String::new()
                }
            );
            let _ = writeln!(out, "    {:>5} {:>9} {:>11} {:>15}", "wheel", "β [°]", "ω [rad/s]", "drive angle [°]");
            for w in &robot.wheels {
                let _ = writeln!(
                    out,
                    "    {:>5} {:>9.2} {:>11.4} {:>15.2}",
                    w.id,
                    deg(w.beta),
                    w.omega,
                    deg(w.drive_angle)
                );
            }
        }
    }
    out
}
