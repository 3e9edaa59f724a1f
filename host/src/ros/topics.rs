//! A fleet's data as ROS 2 topics, written to any [`Sink`]: the MCAP file of a drive
//! (`record`), or the live view's WebSocket clients (`view`). One converter, so that a recording
//! and the live view carry the same channels, types and CDR.
//!
//! | topic | type | content |
//! |---|---|---|
//! | `/<fleet>/cmd` | `geometry_msgs/msg/TwistStamped` | ξ_m of every cycle, stamped with t_k |
//! | `/<fleet>/odom` | `nav_msgs/msg/Odometry` | the fused pose and twist of p0,m |
//! | `/<fleet>/plan` | `nav_msgs/msg/Path` | the planned path (latched) |
//! | `/<fleet>/<robot>/joint_states` | `sensor_msgs/msg/JointState` | actual β, ω per wheel |
//! | `/<fleet>/<robot>/joint_commands` | `sensor_msgs/msg/JointState` | set β, ω per wheel |
//! | `/tf` | `tf2_msgs/msg/TFMessage` | odom → p0,m and p0,m → each robot |
//!
//! Frames: `odom` (the drive's start frame Σ_I), `<fleet>` (p0,m, Σ_R,m) and `<fleet>/<robot>`
//! (Σ_R). Joints: `wheel<id>_steer` (β, rad) and `wheel<id>_drive` (ω, rad/s). Times: master
//! time (µs).

use super::cdr::CdrWriter;
use super::msgs::{self, RosType};
use anyhow::Result;
use mprd_common::messages::{WheelSample, XiWindow};
use std::collections::BTreeMap;

/// The odometry frame.
pub const ODOM_FRAME: &str = "odom";

/// Where converted messages go: channels declared once, then messages on them.
pub trait Sink {
    /// Declares the channel `topic` carrying `ty`; `latched`: a new reader wants the last
    /// message at once (the plan). Returns the channel's id.
    fn channel(&mut self, topic: &str, ty: RosType, latched: bool) -> Result<u16>;
    /// One CDR message on `channel`, stamped `t_us` (master time, µs).
    fn message(&mut self, channel: u16, t_us: u64, cdr: &[u8]) -> Result<()>;
}

/// Joint names of one robot's wheels, and its two channels.
struct RobotChannels {
    names: Vec<String>,
    ids: Vec<u32>,
    states: u16,
    commands: u16,
    position: Vec<f64>,
    velocity: Vec<f64>,
}

/// Converts one fleet's data into ROS 2 messages on a [`Sink`].
pub struct FleetTopics<S: Sink> {
    sink: S,
    fleet: String,
    cmd: u16,
    odom: u16,
    plan: u16,
    tf: u16,
    robots: BTreeMap<String, RobotChannels>,
    cdr: CdrWriter,
    /// The newest cycle whose ξ_m was written (each command arrives in `lookahead` windows).
    newest_k: Option<u64>,
}

impl<S: Sink> FleetTopics<S> {
    /// The topics of fleet `fleet` on `sink` (the fleet's channels declared; each robot's when
    /// its first wheels arrive).
    pub fn new(mut sink: S, fleet: &str) -> Result<Self> {
        let cmd = sink.channel(&format!("/{fleet}/cmd"), RosType::TwistStamped, false)?;
        let odom = sink.channel(&format!("/{fleet}/odom"), RosType::Odometry, false)?;
        let plan = sink.channel(&format!("/{fleet}/plan"), RosType::Path, true)?;
        let tf = sink.channel("/tf", RosType::TfMessage, false)?;
        Ok(FleetTopics {
            sink,
            fleet: fleet.to_string(),
            cmd,
            odom,
            plan,
            tf,
            robots: BTreeMap::new(),
            cdr: CdrWriter::new(),
            newest_k: None,
        })
    }

    /// The sink.
    pub fn sink_mut(&mut self) -> &mut S {
        &mut self.sink
    }

    /// The sink, the converter done.
    pub fn into_sink(self) -> S {
        self.sink
    }

    /// ξ_m of one cycle [ẋ m/s, ẏ m/s, θ̇ rad/s] at p0,m, stamped with its execution time.
    pub fn command(&mut self, t_us: u64, xi: [f64; 3]) -> Result<()> {
        msgs::write_twist_stamped(&mut self.cdr, t_us, &self.fleet, xi);
        self.sink.message(self.cmd, t_us, self.cdr.bytes())
    }

    /// The commands of a ξ_m window not written before: each command arrives in `lookahead`
    /// windows and is written once, when first seen; a window far before the newest starts a
    /// new drive.
    pub fn xi_window(&mut self, w: &XiWindow) -> Result<()> {
        if let (Some(first), Some(n)) = (w.commands.first(), self.newest_k) {
            if first.k + 64 < n {
                self.newest_k = None;
            }
        }
        for c in &w.commands {
            if self.newest_k.is_none_or(|n| c.k > n) {
                self.newest_k = Some(c.k);
                self.command(c.t_us, c.xi)?;
            }
        }
        Ok(())
    }

    /// The fused odometry of one cycle (pose in `odom`, twist in Σ_R,m) and the transforms
    /// odom → p0,m → every robot (poses in Σ_R,m).
    pub fn odometry(
        &mut self,
        t_us: u64,
        pose: [f64; 3],
        twist: [f64; 3],
        robots: &[(String, [f64; 3])],
    ) -> Result<()> {
        msgs::write_odometry(&mut self.cdr, t_us, ODOM_FRAME, &self.fleet, pose, twist);
        self.sink.message(self.odom, t_us, self.cdr.bytes())?;
        msgs::write_formation_tf(&mut self.cdr, t_us, ODOM_FRAME, &self.fleet, pose, robots);
        self.sink.message(self.tf, t_us, self.cdr.bytes())
    }

    /// The planned path of p0,m (poses in `odom`).
    pub fn plan(&mut self, t_us: u64, poses: &[[f64; 3]]) -> Result<()> {
        msgs::write_path(&mut self.cdr, t_us, ODOM_FRAME, poses);
        self.sink.message(self.plan, t_us, self.cdr.bytes())
    }

    /// One robot's wheels in one cycle: actual values on `joint_states`, set values on
    /// `joint_commands`. A robot's channels are declared when its first wheels arrive (again
    /// if its wheels change).
    pub fn wheels(&mut self, robot: &str, t_us: u64, wheels: &[WheelSample]) -> Result<()> {
        if self
            .robots
            .get(robot)
            .is_none_or(|r| r.ids.len() != wheels.len() || r.ids.iter().zip(wheels).any(|(a, w)| *a != w.id))
        {
            let ids: Vec<u32> = wheels.iter().map(|w| w.id).collect();
            let fleet = &self.fleet;
            let states = self.sink.channel(&format!("/{fleet}/{robot}/joint_states"), RosType::JointState, false)?;
            let commands =
                self.sink.channel(&format!("/{fleet}/{robot}/joint_commands"), RosType::JointState, false)?;
            let names =
                ids.iter().flat_map(|id| [format!("wheel{id}_steer"), format!("wheel{id}_drive")]).collect::<Vec<_>>();
            let n = names.len();
            self.robots.insert(
                robot.to_string(),
                RobotChannels {
                    names,
                    ids,
                    states,
                    commands,
                    position: Vec::with_capacity(n),
                    velocity: Vec::with_capacity(n),
                },
            );
        }
        // Steering joints have a position (β) and no speed reported; drive joints a speed (ω)
        // and no position (NaN, as sensor_msgs allows for unknown values).
        for set in [false, true] {
            let Some(r) = self.robots.get_mut(robot) else { return Ok(()) };
            r.position.clear();
            r.velocity.clear();
            for w in wheels {
                let (beta, omega) = if set { (w.beta_set, w.omega_set) } else { (w.beta_actual, w.omega_actual) };
                r.position.extend([beta, f64::NAN]);
                r.velocity.extend([f64::NAN, omega]);
            }
            msgs::write_joint_state(&mut self.cdr, t_us, &r.names, &r.position, &r.velocity);
            let channel = if set { r.commands } else { r.states };
            self.sink.message(channel, t_us, self.cdr.bytes())?;
        }
        Ok(())
    }
}
