//! Offline analysis of robots and fleets: what a configuration can do, as serialisable reports
//! (the `--json` output of `mprd-host model` and `mprd-host fleet`).

use mprd_common::constraints::ConstraintMatrices;
use mprd_common::describe::{describe, FORMATION_FRAME, ROBOT_FRAME};
use mprd_common::fleet::Fleet;
use mprd_common::formation::{Formation, ShiftParameters};
use mprd_common::forward::{forward, WheelMeasurement};
use mprd_common::inverse::{IkConfig, InverseKinematics};
use mprd_common::motion::{CommandSpace, Mobility, MotionSpaces, Reconfiguration};
use mprd_common::{Icr, RobotModel, Twist};
use serde::Serialize;

/// Settings of an analysis.
#[derive(Debug, Clone, Copy)]
pub struct AnalysisSettings {
    /// Relative rank tolerance (SPEC §3).
    pub tolerance: f64,
    /// Characteristic length (m) weighting rotation when a command is projected onto B.
    pub characteristic_length: f64,
}

/// One wheel in a model report (robot frame Σ_R).
#[derive(Debug, Serialize)]
pub struct WheelReport {
    /// Cell id.
    pub id: u32,
    /// Wheel kind.
    pub kind: &'static str,
    /// Operating mode.
    pub mode: &'static str,
    /// Position (m).
    pub x: f64,
    /// Position (m).
    pub y: f64,
    /// Distance from p0 (m).
    pub l: f64,
    /// Polar angle in Σ_R (rad).
    pub alpha: f64,
}

/// Campion's degrees of a robot.
#[derive(Debug, Serialize)]
pub struct ClassReport {
    /// Degree of mobility δ_m.
    pub mobility: usize,
    /// Degree of steerability δ_s.
    pub steerability: usize,
}

/// What `mprd-host model` reports.
#[derive(Debug, Serialize)]
pub struct ModelReport {
    /// Robot name.
    pub name: String,
    /// Wheels with their polar coordinates.
    pub wheels: Vec<WheelReport>,
    /// Rows of J_q.
    #[serde(rename = "J_q")]
    pub j_q: Vec<[f64; 3]>,
    /// Rows of C_q.
    #[serde(rename = "C_q")]
    pub c_q: Vec<[f64; 3]>,
    /// Basis of Z.
    #[serde(rename = "Z")]
    pub z: Vec<[f64; 3]>,
    /// Basis of S̄.
    #[serde(rename = "S_bar")]
    pub s_bar: Vec<[f64; 3]>,
    /// Basis of S.
    #[serde(rename = "S")]
    pub s: Vec<[f64; 3]>,
    /// Basis of B.
    #[serde(rename = "B")]
    pub b: Vec<[f64; 3]>,
    /// dim B.
    #[serde(rename = "dim_B")]
    pub dim_b: usize,
    /// Campion class.
    pub class: ClassReport,
    /// B in words.
    pub motions: String,
    /// Odometry from measured wheels (`--measured`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub measured: Option<OdometryReport>,
}

/// The least-squares twist from measured wheels (`mprd-host model --measured`).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct OdometryReport {
    /// The measurements, per wheel in model order: [β rad, ω rad/s].
    pub measurements: Vec<[f64; 2]>,
    /// The twist at p0 in Σ_R [ẋ m/s, ẏ m/s, θ̇ rad/s] that best explains them.
    pub twist: [f64; 3],
    /// RMS of the residuals (m/s): how much the wheels disagree (0: a rigid, slip-free motion).
    pub residual_rms_mps: f64,
    /// Unit twists the wheels cannot observe: any multiple may be added to `twist`.
    pub unobservable: Vec<[f64; 3]>,
}

/// Parses `--measured "β1,ω1;β2,ω2;…"` (rad, rad/s; one pair per wheel of `model`, in order).
pub fn parse_measured(text: &str, model: &RobotModel) -> Result<Vec<WheelMeasurement>, String> {
    let pairs: Vec<&str> = text.split(';').map(str::trim).filter(|p| !p.is_empty()).collect();
    if pairs.len() != model.wheels.len() {
        let ids: Vec<String> = model.wheels.iter().map(|w| w.id.to_string()).collect();
        return Err(format!(
            "--measured: {} pairs β,ω for {} wheels (ids {}, in that order)",
            pairs.len(),
            model.wheels.len(),
            ids.join(", ")
        ));
    }
    pairs
        .iter()
        .zip(&model.wheels)
        .enumerate()
        .map(|(i, (pair, wheel))| {
            let values: Vec<&str> = pair.split(',').map(str::trim).collect();
            let number = |v: &str, what: &str| {
                v.parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| {
                    format!("--measured: pair {} (wheel {}): {what} '{v}' is not a finite number", i + 1, wheel.id)
                })
            };
            match values.as_slice() {
                [beta, omega] => Ok(WheelMeasurement { beta: number(beta, "β")?, omega: number(omega, "ω")? }),
                _ => Err(format!("--measured: pair {} (wheel {}) is '{pair}', expected β,ω", i + 1, wheel.id)),
            }
        })
        .collect()
}

/// The odometry of `measured` (from [`parse_measured`]) on `model`.
pub fn odometry(model: &RobotModel, measured: &[WheelMeasurement]) -> Result<OdometryReport, String> {
    let e = forward(&model.wheels, measured).map_err(|e| format!("--measured: {e}"))?;
    let v = |t: Twist| [t.vx, t.vy, t.omega];
    Ok(OdometryReport {
        measurements: measured.iter().map(|m| [m.beta, m.omega]).collect(),
        twist: v(e.twist),
        residual_rms_mps: e.residual_rms,
        unobservable: e.unobservable_directions().iter().map(|t| v(*t)).collect(),
    })
}

/// Analyses one robot model.
pub fn analyse_model(model: &RobotModel, settings: &AnalysisSettings) -> ModelReport {
    let matrices = ConstraintMatrices::of(model);
    let spaces = MotionSpaces::from_constraints(&matrices, settings.tolerance);
    let class = Mobility::of(model, &spaces.z, settings.tolerance);
    ModelReport {
        name: model.name.clone(),
        wheels: model
            .wheels
            .iter()
            .map(|w| WheelReport {
                id: w.id,
                kind: w.kind.name(),
                mode: w.mode.name(),
                x: w.x,
                y: w.y,
                l: w.l(),
                alpha: w.alpha(),
            })
            .collect(),
        j_q: matrices.j_q_arrays(),
        c_q: matrices.c_q_arrays(),
        z: spaces.z.basis_arrays(),
        s_bar: spaces.s_bar.basis_arrays(),
        s: spaces.s.basis_arrays(),
        b: spaces.b.basis_arrays(),
        dim_b: spaces.b.dim(),
        class: ClassReport { mobility: class.mobility, steerability: class.steerability },
        motions: describe(&spaces.b, &ROBOT_FRAME),
        measured: None,
    }
}

/// The old host's shift parameters (SPEC §5).
#[derive(Debug, Serialize)]
pub struct ShiftReport {
    /// Distance of p0,m from p0,i (m).
    pub l: f64,
    /// Polar angle of p0,m in Σ_R,i (rad).
    pub alpha: f64,
    /// Rotation of Σ_R,m against Σ_R,i (rad).
    pub gamma: f64,
}

/// One robot in a fleet report.
#[derive(Debug, Serialize)]
pub struct FleetRobotReport {
    /// Robot name.
    pub name: String,
    /// Pose [x m, y m, θ rad] of Σ_R,i in Σ_R,m.
    pub pose: [f64; 3],
    /// Shift parameters.
    pub shift: ShiftReport,
    /// Z_i* (moved to p0,m, in Σ_R,m).
    #[serde(rename = "Z")]
    pub z: Vec<[f64; 3]>,
    /// S̄_i* (moved to p0,m, in Σ_R,m).
    #[serde(rename = "S_bar")]
    pub s_bar: Vec<[f64; 3]>,
    /// Z_i in the robot's own frame.
    #[serde(rename = "Z_local")]
    pub z_local: Vec<[f64; 3]>,
    /// S̄_i in the robot's own frame.
    #[serde(rename = "S_bar_local")]
    pub s_bar_local: Vec<[f64; 3]>,
    /// dim B_i of the robot alone.
    #[serde(rename = "dim_B_local")]
    pub dim_b_local: usize,
    /// Where its model came from: `model` (a model file or inline wheels), or `cells` (its
    /// contact tables, the model found by the geometry protocol).
    pub source: &'static str,
    /// Wheels of its model.
    pub wheels: usize,
}

/// One wheel's answer to a command.
#[derive(Debug, Serialize)]
pub struct WheelCommandReport {
    /// Cell id.
    pub id: u32,
    /// Steering angle β (rad).
    pub beta: f64,
    /// Wheel speed ω (rad/s).
    pub omega: f64,
    /// Commanded drive angle β + β_os (rad).
    pub drive_angle: f64,
}

/// One robot's answer to a command.
#[derive(Debug, Serialize)]
pub struct RobotCommandReport {
    /// Robot name.
    pub name: String,
    /// ξ_i at p0,i in Σ_R,i.
    pub xi: [f64; 3],
    /// ICR in Σ_R,i (m), null at infinity or for standstill.
    pub icr: Option<[f64; 2]>,
    /// Whether the robot drives flipped.
    pub flipped: bool,
    /// Desaturation factor (1 = none).
    pub scale: f64,
    /// Whether the robot stands still: no contact point would move faster than the IK's
    /// standstill speed ε, so every wheel holds its angle and none is driven.
    pub standstill: bool,
    /// Per wheel.
    pub wheels: Vec<WheelCommandReport>,
}

/// How a command was changed.
#[derive(Debug, Serialize)]
pub struct ChangeReport {
    /// "unchanged", "rotation_adjusted" or "projected".
    pub method: &'static str,
    /// In words.
    pub description: String,
}

/// The answer to `--command`.
#[derive(Debug, Serialize)]
pub struct CommandReport {
    /// ξ_m as requested.
    pub requested: [f64; 3],
    /// Whether it lay in B_m.
    pub feasible: bool,
    /// ξ_m as executed.
    pub executed: [f64; 3],
    /// Whether it was changed.
    pub reconfigured: bool,
    /// How it was changed.
    pub reconfiguration: ChangeReport,
    /// Per robot.
    pub robots: Vec<RobotCommandReport>,
}

/// What `mprd-host fleet` reports.
#[derive(Debug, Serialize)]
pub struct FleetReport {
    /// Fleet name.
    pub name: String,
    /// B_m.
    #[serde(rename = "B")]
    pub b: Vec<[f64; 3]>,
    /// dim B_m.
    #[serde(rename = "dim_B")]
    pub dim_b: usize,
    /// Z_m.
    #[serde(rename = "Z")]
    pub z: Vec<[f64; 3]>,
    /// S̄_m.
    #[serde(rename = "S_bar")]
    pub s_bar: Vec<[f64; 3]>,
    /// B_m in words.
    pub motions: String,
    /// Per robot.
    pub robots: Vec<FleetRobotReport>,
    /// The answer to `--command`, if given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub command: Option<CommandReport>,
}

fn arr(t: Twist) -> [f64; 3] {
    [t.vx, t.vy, t.omega]
}

/// Analyses a fleet and, if given, one formation command ξ_m (at p0,m in Σ_R,m).
pub fn analyse_fleet(fleet: &Fleet, command: Option<Twist>, settings: &AnalysisSettings) -> FleetReport {
    let formation = Formation::of_fleet(fleet, settings.tolerance);
    let robots = formation
        .members
        .iter()
        .zip(&fleet.robots)
        .map(|(m, r)| {
            let shift = ShiftParameters::of(m.pose);
            FleetRobotReport {
                name: m.name.clone(),
                pose: [m.pose.x, m.pose.y, m.pose.theta],
                shift: ShiftReport { l: shift.l, alpha: shift.alpha, gamma: shift.gamma },
                z: m.z_star.basis_arrays(),
                s_bar: m.s_bar_star.basis_arrays(),
                z_local: m.local.z.basis_arrays(),
                s_bar_local: m.local.s_bar.basis_arrays(),
                dim_b_local: m.local.b.dim(),
                source: if r.cells.is_some() { "cells" } else { "model" },
                wheels: r.model.wheels.len(),
            }
        })
        .collect();
    let command = command.map(|xi| command_report(fleet, &formation, xi, settings));
    FleetReport {
        name: fleet.name.clone(),
        b: formation.spaces.b.basis_arrays(),
        dim_b: formation.spaces.b.dim(),
        z: formation.spaces.z.basis_arrays(),
        s_bar: formation.spaces.s_bar.basis_arrays(),
        motions: describe(&formation.spaces.b, &FORMATION_FRAME),
        robots,
        command,
    }
}

fn command_report(fleet: &Fleet, formation: &Formation, xi: Twist, settings: &AnalysisSettings) -> CommandReport {
    let space = CommandSpace::new(formation.spaces.b, settings.tolerance, settings.characteristic_length);
    let check = space.check(xi);
    let (method, description) = match check.change {
        Reconfiguration::Unchanged => ("unchanged", "executable as requested".to_string()),
        Reconfiguration::RotationAdjusted { from, to } => {
            ("rotation_adjusted", format!("kept (ẋ, ẏ) and changed θ̇ from {from:.6} to {to:.6} rad/s"))
        }
        Reconfiguration::Projected { distance } => (
            "projected",
            format!(
                "projected onto B_m (rotation weighted by {} m); changed by {distance:.6} m/s",
                settings.characteristic_length
            ),
        ),
    };
    let mut local = vec![Twist::ZERO; formation.members.len()];
    // One slot per member by construction: distribute cannot fail here.
    let _ = formation.distribute(check.executed, &mut local);
    let robots = fleet
        .robots
        .iter()
        .zip(&local)
        .map(|(robot, &xi_i)| {
            // The canonical answer of SPEC §6 from rest: no flip, β wrapped to (−π, π].
            let ik = InverseKinematics::new(&robot.model, IkConfig { flip: false, ..IkConfig::targets_only() });
            let rest = ik.initial_state();
            let mut next = rest.clone();
            let (flipped, scale, standstill) = match ik.solve(&rest, xi_i, 1.0, &mut next) {
                Ok(r) => (r.flipped, r.scale, r.standstill),
                Err(_) => (false, f64::NAN, false),
            };
            let icr = match xi_i.icr(1e-9) {
                Icr::Point { x, y } => Some([x, y]),
                Icr::AtInfinity { .. } | Icr::Undefined => None,
            };
            RobotCommandReport {
                name: robot.name.clone(),
                xi: arr(xi_i),
                icr,
                flipped,
                scale,
                standstill,
                wheels: next
                    .wheels
                    .iter()
                    .map(|s| WheelCommandReport { id: s.id, beta: s.beta, omega: s.omega, drive_angle: s.drive_angle })
                    .collect(),
            }
        })
        .collect();
    CommandReport {
        requested: arr(check.requested),
        feasible: check.feasible,
        executed: arr(check.executed),
        reconfigured: check.change != Reconfiguration::Unchanged,
        reconfiguration: ChangeReport { method, description },
        robots,
    }
}
