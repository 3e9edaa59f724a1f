//! A fleet's data as ROS 2 topics, written to any [`Sink`]: the MCAP file of a drive
//! (`launch`, `record`), or the live view's WebSocket clients (`view`). One converter, so that a
//! recording and the live view carry the same channels, types, frames and CDR.
//!
//! | topic | type | content |
//! |---|---|---|
//! | `/<fleet>/cmd` | `geometry_msgs/msg/TwistStamped` | ξ_m of every cycle, stamped with t_k |
//! | `/<fleet>/odom` | `nav_msgs/msg/Odometry` | the fused pose and twist of p0,m |
//! | `/<fleet>/plan` | `nav_msgs/msg/Path` | the planned path (latched) |
//! | `/<fleet>/<robot>/joint_states` | `sensor_msgs/msg/JointState` | actual β, drive angle, their rates |
//! | `/<fleet>/<robot>/joint_commands` | `sensor_msgs/msg/JointState` | the set values |
//! | `/<fleet>/<robot>/odom` | `nav_msgs/msg/Odometry` | the robot's own odometry (its wheels only) |
//! | `/<fleet>/<robot>/robot_description` | `std_msgs/msg/String` | its URDF (latched) |
//! | `/tf` | `tf2_msgs/msg/TFMessage` | what moves: p0,m, each robot's own odometry, every wheel |
//! | `/tf_static` | `tf2_msgs/msg/TFMessage` | what does not (latched, the whole set each time) |
//! | `/diagnostics` | `diagnostic_msgs/msg/DiagnosticArray` | every node's state, 1 Hz and on change |
//! | `/<fleet>/scene` | `visualization_msgs/msg/MarkerArray` | every robot's footprint and the planned path (latched) |
//! | `/<fleet>/icr` | `visualization_msgs/msg/MarkerArray` | the commanded motion's instantaneous centre, 10 Hz |
//!
//! Frames ([`Frames`], all with the same prefix, `--frame-prefix`): `odom` (Σ_I, the drive's
//! start frame) → `base_link` (p0,m, Σ_R,m) → `<robot>/base_link` (Σ_R, static) →
//! `<robot>/wheel<id>_steer_link` (turned by β) → `<robot>/wheel<id>_link` (turned by the drive
//! angle); and `odom` → `<robot>/odom` (static: where the robot stood when its odometry began)
//! → `<robot>/base_footprint` (its own odometry). Joints `wheel<id>_steer`, `wheel<id>_drive`,
//! as in the URDF. Times: master time (µs).

use super::cdr::CdrWriter;
use super::diagnostics::{self, FleetDiagnostics};
use super::msgs::{self, Diagnostic, Marker, MarkerKind, RosType, Transform};
use anyhow::Result;
use mprd_common::messages::{FleetDescription, RobotState, Status, WheelSample, XiWindow};
use mprd_common::twist::{Pose2, Twist};
use std::collections::BTreeMap;

/// Where converted messages go: channels declared once, then messages on them.
pub trait Sink {
    /// Declares the channel `topic` carrying `ty`; `latched`: a new reader wants the last
    /// message at once (the plan, a URDF, the static transforms). Returns the channel's id.
    fn channel(&mut self, topic: &str, ty: RosType, latched: bool) -> Result<u16>;
    /// One CDR message on `channel`, stamped `t_us` (master time, µs).
    fn message(&mut self, channel: u16, t_us: u64, cdr: &[u8]) -> Result<()>;
}

/// The frame names of one fleet: every name with the same prefix (empty, or e.g. `trio/` for
/// several fleets in one viewer).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Frames {
    prefix: String,
}

impl Frames {
    /// Frames named with `prefix` (checked: letters, digits, `_` and `/`, ending in `/` if not
    /// empty; a missing final `/` is added).
    pub fn new(prefix: &str) -> Result<Frames, String> {
        let ok = prefix.chars().all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '/') && !prefix.starts_with('/');
        if !ok {
            return Err(format!(
                "--frame-prefix '{prefix}': letters, digits, _ and /, not starting with / (e.g. trio/)"
            ));
        }
        let prefix = if prefix.is_empty() || prefix.ends_with('/') { prefix.to_string() } else { format!("{prefix}/") };
        Ok(Frames { prefix })
    }

    /// Σ_I, the drive's start frame.
    pub fn odom(&self) -> String {
        format!("{}odom", self.prefix)
    }

    /// p0,m (Σ_R,m).
    pub fn base(&self) -> String {
        format!("{}base_link", self.prefix)
    }

    /// A robot's frame `name` (`base_link`, `odom`, `wheel3_link`…).
    pub fn robot(&self, robot: &str, name: &str) -> String {
        format!("{}{robot}/{name}", self.prefix)
    }
}

/// One wheel's joint state as integrated from the samples.
#[derive(Debug, Clone, Copy, Default)]
struct JointTrack {
    /// Drive angle (rad): ω integrated.
    angle: f64,
    /// The previous β (rad), for the steering rate.
    beta: Option<f64>,
}

/// What is kept of one robot between its states.
struct RobotTrack {
    ids: Vec<u32>,
    names: Vec<String>,
    states: u16,
    commands: u16,
    odom: u16,
    /// The previous state's time and cycle.
    last: Option<(u64, u64)>,
    actual: Vec<JointTrack>,
    set: Vec<JointTrack>,
    /// Its own odometry pose in `<robot>/odom`.
    own: Pose2,
    /// Where `<robot>/odom` stands in `odom`.
    origin: Pose2,
    position: Vec<f64>,
    velocity: Vec<f64>,
}

/// A gap between two states (s) beyond which rates are unknown and nothing is integrated.
const GAP_S: f64 = 0.5;

/// The farthest instantaneous centre shown (m): beyond, the formation drives nearly straight.
pub const ICR_MAX_M: f64 = 50.0;
/// Commands per instantaneous centre sent (50 Hz commands: 10 Hz).
const ICR_EVERY: u32 = 5;
/// The most points of the plan's line in the scene.
const PLAN_POINTS: usize = 2000;
/// Centre to corner of a cell (m), SPEC §1: a regular hexagon's edge.
const CELL_CORNER_M: f64 = mprd_common::urdf::CELL_EDGE_M;

/// A robot's footprint: the outline of each of its cells (hexagons with their flats facing the
/// lattice's neighbour directions), as a line list in its frame `frame`.
fn footprint(frame: &str, id: i32, cells: &[[f64; 2]]) -> Marker {
    let corner = |c: &[f64; 2], k: usize| {
        let a = std::f64::consts::FRAC_PI_6 + k as f64 * std::f64::consts::FRAC_PI_3;
        [c[0] + CELL_CORNER_M * a.cos(), c[1] + CELL_CORNER_M * a.sin(), 0.002]
    };
    let points = cells.iter().flat_map(|c| (0..6).flat_map(move |k| [corner(c, k), corner(c, k + 1)])).collect();
    let palette = [[0.12, 0.47, 0.71], [0.84, 0.15, 0.16], [0.17, 0.63, 0.17], [0.58, 0.4, 0.74], [1.0, 0.5, 0.05]];
    let [r, g, b] = palette[id as usize % palette.len()];
    Marker {
        frame: frame.to_string(),
        ns: "footprint".into(),
        id,
        kind: MarkerKind::LineList,
        delete: false,
        position: [0.0; 3],
        scale: [0.012, 0.0, 0.0],
        color: [r, g, b, 1.0],
        points,
    }
}

/// Converts one fleet's data into ROS 2 messages on a [`Sink`].
pub struct FleetTopics<S: Sink> {
    sink: S,
    /// The topics' root: `/<fleet>` (the MCAP, the view) or the bridge's namespace.
    root: String,
    frames: Frames,
    cmd: u16,
    odom: u16,
    plan: u16,
    tf: u16,
    tf_static: u16,
    diagnostics: u16,
    scene: u16,
    icr: u16,
    /// The scene as last sent: footprints (by robot) and the plan.
    footprints: Vec<Marker>,
    plan_marker: Option<Marker>,
    /// Whether an instantaneous centre is shown, and the commands since it was last sent.
    icr_shown: bool,
    icr_skipped: u32,
    robots: BTreeMap<String, RobotTrack>,
    description: FleetDescription,
    /// Every robot's pose in Σ_R,m, from the description or the odometry.
    placement: BTreeMap<String, [f64; 3]>,
    /// Whether the placement moves (robots on their own paths): then on `/tf`, every cycle.
    robots_move: bool,
    /// The formation's newest pose in `odom`.
    formation: Pose2,
    /// The static transforms as last sent.
    statics: Vec<(String, String, Transform)>,
    cdr: CdrWriter,
    /// The newest cycle whose ξ_m was written (each command arrives in `lookahead` windows).
    newest_k: Option<u64>,
    /// What is known of every node, and the entries as last sent (sent again at once when a
    /// level or a message changes).
    diag: FleetDiagnostics,
    last_diagnostics: Vec<Diagnostic>,
    /// The newest master time seen (µs) and when: the clock of the diagnostics.
    newest_us: Option<(u64, std::time::Instant)>,
}

impl<S: Sink> FleetTopics<S> {
    /// The topics of fleet `fleet` on `sink`, frames named by `frames` (the fleet's channels
    /// declared; each robot's when its description or first state arrives).
    pub fn new(sink: S, fleet: &str, frames: Frames) -> Result<Self> {
        FleetTopics::with_root(sink, fleet, frames, &format!("/{fleet}"))
    }

    /// [`FleetTopics::new`] with the fleet's topics under `root` (`""` or `/<namespace>`, as the
    /// ROS 2 bridge has them) instead of `/<fleet>`.
    pub fn with_root(mut sink: S, fleet: &str, frames: Frames, root: &str) -> Result<Self> {
        let cmd = sink.channel(&format!("{root}/cmd"), RosType::TwistStamped, false)?;
        let odom = sink.channel(&format!("{root}/odom"), RosType::Odometry, false)?;
        let plan = sink.channel(&format!("{root}/plan"), RosType::Path, true)?;
        let tf = sink.channel("/tf", RosType::TfMessage, false)?;
        let tf_static = sink.channel("/tf_static", RosType::TfMessage, true)?;
        let diagnostics = sink.channel("/diagnostics", RosType::DiagnosticArray, false)?;
        let scene = sink.channel(&format!("{root}/scene"), RosType::MarkerArray, true)?;
        let icr = sink.channel(&format!("{root}/icr"), RosType::MarkerArray, false)?;
        Ok(FleetTopics {
            sink,
            root: root.to_string(),
            frames,
            cmd,
            odom,
            plan,
            tf,
            tf_static,
            diagnostics,
            scene,
            icr,
            footprints: Vec::new(),
            plan_marker: None,
            icr_shown: false,
            icr_skipped: 0,
            robots: BTreeMap::new(),
            description: FleetDescription::default(),
            placement: BTreeMap::new(),
            robots_move: false,
            formation: Pose2::IDENTITY,
            statics: Vec::new(),
            cdr: CdrWriter::new(),
            newest_k: None,
            diag: FleetDiagnostics::new(fleet),
            last_diagnostics: Vec::new(),
            newest_us: None,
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

    /// ξ_m of one cycle [ẋ m/s, ẏ m/s, θ̇ rad/s] at p0,m, stamped with its execution time, and
    /// its instantaneous centre of rotation.
    pub fn command(&mut self, t_us: u64, xi: [f64; 3]) -> Result<()> {
        msgs::write_twist_stamped(&mut self.cdr, t_us, &self.frames.base(), xi);
        self.sink.message(self.cmd, t_us, self.cdr.bytes())?;
        self.centre(t_us, xi)
    }

    /// The instantaneous centre of rotation of ξ_m in Σ_R,m, (−ẏ/θ̇, ẋ/θ̇), as a sphere in
    /// `base_link` (removed while the formation does not turn, or turns about a centre farther
    /// than [`ICR_MAX_M`]); at most every [`ICR_EVERY`]th command unless it appears or goes.
    fn centre(&mut self, t_us: u64, xi: [f64; 3]) -> Result<()> {
        let at = (xi[2].abs() > 1e-9).then(|| [-xi[1] / xi[2], xi[0] / xi[2], 0.05]);
        let at = at.filter(|p| p[0].hypot(p[1]) <= ICR_MAX_M);
        self.icr_skipped += 1;
        if at.is_some() == self.icr_shown && self.icr_skipped < ICR_EVERY {
            return Ok(());
        }
        if at.is_none() && !self.icr_shown {
            return Ok(());
        }
        self.icr_skipped = 0;
        self.icr_shown = at.is_some();
        let marker = Marker {
            frame: self.frames.base(),
            ns: "icr".into(),
            id: 0,
            kind: MarkerKind::Sphere,
            delete: at.is_none(),
            position: at.unwrap_or([0.0; 3]),
            scale: [0.06, 0.06, 0.06],
            color: [0.85, 0.1, 0.1, 0.9],
            points: Vec::new(),
        };
        msgs::write_markers(&mut self.cdr, t_us, &[marker]);
        self.sink.message(self.icr, t_us, self.cdr.bytes())
    }

    /// The scene (every footprint and the plan) as one latched array.
    fn send_scene(&mut self, t_us: u64) -> Result<()> {
        let mut markers = self.footprints.clone();
        markers.extend(self.plan_marker.clone());
        msgs::write_markers(&mut self.cdr, t_us, &markers);
        self.sink.message(self.scene, t_us, self.cdr.bytes())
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

    /// The fleet's description: every robot's URDF on its `robot_description` (latched), its
    /// placement in the formation on `/tf_static`. Sent again only when it changed.
    pub fn description(&mut self, t_us: u64, d: &FleetDescription) -> Result<()> {
        if *d == self.description {
            return Ok(());
        }
        self.description = d.clone();
        for r in &d.robots {
            // Its channels from the start, so that a ROS 2 graph shows them before it drives.
            let ids: Vec<u32> = r.wheels.iter().map(|w| w.id).collect();
            if self.robots.get(&r.name).is_none_or(|t| t.ids != ids) {
                self.declare_robot(&r.name, &ids)?;
            }
            let topic = format!("{}/{}/robot_description", self.root, r.name);
            let channel = self.sink.channel(&topic, RosType::StdString, true)?;
            msgs::write_string(&mut self.cdr, &r.urdf);
            self.sink.message(channel, t_us, self.cdr.bytes())?;
        }
        self.footprints = d
            .robots
            .iter()
            .enumerate()
            .map(|(i, r)| footprint(&self.frames.robot(&r.name, "base_link"), i as i32, &r.cells))
            .collect();
        self.send_scene(t_us)?;
        let placement: BTreeMap<String, [f64; 3]> = d.robots.iter().map(|r| (r.name.clone(), r.pose)).collect();
        self.place(t_us, placement)
    }

    /// Robots' poses in Σ_R,m: sent on `/tf_static` when they differ from what was sent.
    fn place(&mut self, t_us: u64, placement: BTreeMap<String, [f64; 3]>) -> Result<()> {
        if placement == self.placement {
            return Ok(());
        }
        self.placement = placement;
        self.send_statics(t_us)
    }

    /// The whole set of static transforms on `/tf_static` (a latched reader gets all of it).
    fn send_statics(&mut self, t_us: u64) -> Result<()> {
        let f = &self.frames;
        let placed = if self.robots_move { None } else { Some(&self.placement) };
        let mut statics: Vec<(String, String, Transform)> = placed
            .into_iter()
            .flatten()
            .map(|(r, p)| (f.base(), f.robot(r, "base_link"), Transform::planar(*p)))
            .collect();
        for (r, track) in &self.robots {
            let o = track.origin;
            statics.push((f.odom(), f.robot(r, "odom"), Transform::planar([o.x, o.y, o.theta])));
        }
        if statics == self.statics {
            return Ok(());
        }
        msgs::write_transforms(&mut self.cdr, t_us, &statics);
        self.statics = statics;
        self.sink.message(self.tf_static, t_us, self.cdr.bytes())
    }

    /// The fused odometry of one cycle (pose in `odom`, twist in Σ_R,m), the transform
    /// odom → p0,m, and the robots' placement (poses in Σ_R,m) where it changed; with
    /// `robots_move` (robots on their own paths) the placement is every robot's pose of this
    /// cycle, sent on `/tf` with the formation's.
    pub fn odometry(
        &mut self,
        t_us: u64,
        pose: [f64; 3],
        twist: [f64; 3],
        robots: &[(String, [f64; 3])],
        robots_move: bool,
    ) -> Result<()> {
        self.formation = Pose2::new(pose[0], pose[1], pose[2]);
        let (odom, base) = (self.frames.odom(), self.frames.base());
        msgs::write_odometry(&mut self.cdr, t_us, &odom, &base, pose, twist);
        self.sink.message(self.odom, t_us, self.cdr.bytes())?;
        let mut moving = vec![(odom, base.clone(), Transform::planar(pose))];
        if robots_move {
            moving.extend(
                robots.iter().map(|(r, p)| (base.clone(), self.frames.robot(r, "base_link"), Transform::planar(*p))),
            );
        }
        msgs::write_transforms(&mut self.cdr, t_us, &moving);
        self.sink.message(self.tf, t_us, self.cdr.bytes())?;
        if robots_move != self.robots_move {
            self.robots_move = robots_move;
            self.statics.clear();
        }
        let placement: BTreeMap<String, [f64; 3]> = robots.iter().cloned().collect();
        if !placement.is_empty() {
            self.place(t_us, placement)?;
        }
        Ok(())
    }

    /// The planned path of p0,m (poses in `odom`), also as a line in the scene.
    pub fn plan(&mut self, t_us: u64, poses: &[[f64; 3]]) -> Result<()> {
        msgs::write_path(&mut self.cdr, t_us, &self.frames.odom(), poses);
        self.sink.message(self.plan, t_us, self.cdr.bytes())?;
        let step = poses.len().div_ceil(PLAN_POINTS).max(1);
        let mut points: Vec<[f64; 3]> = poses.iter().step_by(step).map(|p| [p[0], p[1], 0.003]).collect();
        if let Some(last) = poses.last().filter(|_| !(poses.len() - 1).is_multiple_of(step)) {
            points.push([last[0], last[1], 0.003]);
        }
        self.plan_marker = Some(Marker {
            frame: self.frames.odom(),
            ns: "plan".into(),
            id: 0,
            kind: MarkerKind::LineStrip,
            delete: false,
            position: [0.0; 3],
            scale: [0.01, 0.0, 0.0],
            color: [0.1, 0.1, 0.1, 0.8],
            points,
        });
        self.send_scene(t_us)
    }

    /// Master time now (µs): the newest seen, advanced by the time since; before any, this
    /// machine's clock.
    fn now_us(&self) -> u64 {
        self.newest_us.map_or(mprd_node::clock::true_now_us() as u64, |(t, at)| t + at.elapsed().as_micros() as u64)
    }

    fn saw_time(&mut self, t_us: u64) {
        if self.newest_us.is_none_or(|(t, _)| t_us >= t) {
            self.newest_us = Some((t_us, std::time::Instant::now()));
        }
    }

    /// A node's status (from its status queryable): on `/diagnostics` at once if it changes a
    /// level or a message, else with the next beat.
    pub fn status(&mut self, s: &Status) -> Result<()> {
        let now = self.now_us();
        self.diag.status(now, s);
        self.send_diagnostics(now, false)
    }

    /// A node's status taken at master time `t_us` (for a recorded drive's sampled statuses).
    pub fn status_at(&mut self, t_us: u64, s: &Status) -> Result<()> {
        self.saw_time(t_us);
        self.diag.status(t_us, s);
        self.send_diagnostics(t_us, false)
    }

    /// The 1 Hz beat of `/diagnostics`: every node's entry, changed or not.
    pub fn beat(&mut self) -> Result<()> {
        let now = self.now_us();
        self.send_diagnostics(now, true)
    }

    /// The beat at master time `t_us` (for a recorded drive, whose time is its cycles').
    pub fn beat_at(&mut self, t_us: u64) -> Result<()> {
        self.saw_time(t_us);
        self.send_diagnostics(t_us, true)
    }

    fn send_diagnostics(&mut self, t_us: u64, force: bool) -> Result<()> {
        let entries = self.diag.entries(t_us);
        if entries.is_empty() || (!force && !diagnostics::changed(&entries, &self.last_diagnostics)) {
            return Ok(());
        }
        msgs::write_diagnostics(&mut self.cdr, t_us, &entries);
        self.last_diagnostics = entries;
        self.sink.message(self.diagnostics, t_us, self.cdr.bytes())
    }

    /// One robot's state of one cycle: its joints (actual on `joint_states`, set on
    /// `joint_commands`), its own odometry and its transforms.
    pub fn robot_state(&mut self, st: &RobotState) -> Result<()> {
        self.saw_time(st.t_us);
        self.diag.state(st.t_us, st);
        self.wheels(&st.robot, st.k, st.t_us, &st.wheels, st.odometry_twist)?;
        self.send_diagnostics(st.t_us, false)
    }

    /// One robot's wheels in cycle `k` at `t_us`, and its own odometry twist [ẋ, ẏ, θ̇] in
    /// Σ_R. A robot's channels are declared when its first wheels arrive (again if its wheels
    /// change); its odometry starts again with a new drive (a cycle number that went back).
    pub fn wheels(&mut self, robot: &str, k: u64, t_us: u64, wheels: &[WheelSample], own: [f64; 3]) -> Result<()> {
        let same = |r: &RobotTrack| r.ids.len() == wheels.len() && r.ids.iter().zip(wheels).all(|(a, w)| *a == w.id);
        if !self.robots.get(robot).is_some_and(same) {
            let ids: Vec<u32> = wheels.iter().map(|w| w.id).collect();
            self.declare_robot(robot, &ids)?;
        }
        let formation = self.formation;
        let placed = self.placement.get(robot).map(|p| Pose2::new(p[0], p[1], p[2])).unwrap_or(Pose2::IDENTITY);
        let Some(r) = self.robots.get_mut(robot) else { return Ok(()) };
        let dt = match r.last {
            Some((t0, k0)) if k > k0 && t_us > t0 => Some((t_us - t0) as f64 * 1e-6).filter(|dt| *dt <= GAP_S),
            _ => None,
        };
        let restarted = r.last.is_none_or(|(_, k0)| k < k0);
        r.last = Some((t_us, k));
        if restarted {
            // Its odometry begins where the formation puts the robot now.
            r.own = Pose2::IDENTITY;
            r.origin = formation.compose(placed);
        } else if let Some(dt) = dt {
            r.own = r.own.integrate(Twist::new(own[0], own[1], own[2]), dt);
        }
        for set in [false, true] {
            r.position.clear();
            r.velocity.clear();
            for (i, w) in wheels.iter().enumerate() {
                let (beta, omega) = if set { (w.beta_set, w.omega_set) } else { (w.beta_actual, w.omega_actual) };
                let track = if set { &mut r.set[i] } else { &mut r.actual[i] };
                if let Some(dt) = dt {
                    track.angle += omega * dt;
                }
                let rate = match (track.beta, dt) {
                    (Some(b), Some(dt)) => (beta - b) / dt,
                    _ => f64::NAN,
                };
                track.beta = Some(beta);
                r.position.extend([beta, track.angle]);
                r.velocity.extend([rate, omega]);
            }
            msgs::write_joint_state(&mut self.cdr, t_us, &r.names, &r.position, &r.velocity);
            let channel = if set { r.commands } else { r.states };
            self.sink.message(channel, t_us, self.cdr.bytes())?;
        }
        let f = &self.frames;
        let (robot_odom, footprint) = (f.robot(robot, "odom"), f.robot(robot, "base_footprint"));
        msgs::write_odometry(&mut self.cdr, t_us, &robot_odom, &footprint, [r.own.x, r.own.y, r.own.theta], own);
        self.sink.message(r.odom, t_us, self.cdr.bytes())?;
        // What moves: its own odometry and every wheel the description places.
        let mut moving = vec![(robot_odom, footprint, Transform::planar([r.own.x, r.own.y, r.own.theta]))];
        if let Some(d) = self.description.robots.iter().find(|d| d.name == robot) {
            for (i, w) in wheels.iter().enumerate() {
                let Some(geometry) = d.wheels.iter().find(|g| g.id == w.id) else { continue };
                let (steer, link) = (
                    f.robot(robot, &format!("wheel{}_steer_link", w.id)),
                    f.robot(robot, &format!("wheel{}_link", w.id)),
                );
                moving.push((
                    f.robot(robot, "base_link"),
                    steer.clone(),
                    Transform::planar([geometry.x, geometry.y, w.beta_actual]),
                ));
                moving.push((steer, link, Transform::about_y([0.0, 0.0, geometry.radius], r.actual[i].angle)));
            }
        }
        msgs::write_transforms(&mut self.cdr, t_us, &moving);
        self.sink.message(self.tf, t_us, self.cdr.bytes())?;
        if restarted {
            self.send_statics(t_us)?;
        }
        Ok(())
    }

    fn declare_robot(&mut self, robot: &str, ids: &[u32]) -> Result<()> {
        let ids = ids.to_vec();
        let root = &self.root;
        let states = self.sink.channel(&format!("{root}/{robot}/joint_states"), RosType::JointState, false)?;
        let commands = self.sink.channel(&format!("{root}/{robot}/joint_commands"), RosType::JointState, false)?;
        let odom = self.sink.channel(&format!("{root}/{robot}/odom"), RosType::Odometry, false)?;
        let names =
            ids.iter().flat_map(|id| [format!("wheel{id}_steer"), format!("wheel{id}_drive")]).collect::<Vec<_>>();
        let n = names.len();
        self.robots.insert(
            robot.to_string(),
            RobotTrack {
                names,
                states,
                commands,
                odom,
                last: None,
                actual: vec![JointTrack::default(); ids.len()],
                set: vec![JointTrack::default(); ids.len()],
                ids,
                own: Pose2::IDENTITY,
                origin: Pose2::IDENTITY,
                position: Vec::with_capacity(n),
                velocity: Vec::with_capacity(n),
            },
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sink that keeps everything.
    #[derive(Default)]
    struct Kept {
        channels: Vec<(String, bool)>,
        messages: Vec<(u16, u64, Vec<u8>)>,
    }

    impl Sink for Kept {
        fn channel(&mut self, topic: &str, _ty: RosType, latched: bool) -> Result<u16> {
            if let Some(i) = self.channels.iter().position(|(t, _)| t == topic) {
                return Ok(i as u16 + 1);
            }
            self.channels.push((topic.to_string(), latched));
            Ok(self.channels.len() as u16)
        }
        fn message(&mut self, channel: u16, t_us: u64, cdr: &[u8]) -> Result<()> {
            self.messages.push((channel, t_us, cdr.to_vec()));
            Ok(())
        }
    }

    fn wheel(id: u32, beta: f64, omega: f64) -> WheelSample {
        WheelSample {
            id,
            beta_set: beta,
            omega_set: omega,
            beta_actual: beta,
            omega_actual: omega,
            ..WheelSample::default()
        }
    }

    #[test]
    fn frame_prefixes_are_checked_and_end_in_a_slash() {
        assert_eq!(Frames::new("").map(|f| f.base()), Ok("base_link".to_string()));
        assert_eq!(Frames::new("trio").map(|f| f.robot("front", "odom")), Ok("trio/front/odom".to_string()));
        assert!(Frames::new("/abs").is_err() && Frames::new("a b").is_err());
    }

    #[test]
    fn joints_get_the_drive_angle_integrated_and_the_steering_rate_differenced() {
        let mut t = match FleetTopics::new(Kept::default(), "f", Frames::default()) {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        };
        for (k, beta) in [(0u64, 0.0), (1, 0.01), (2, 0.03)] {
            let r = t.wheels("r", k, 1_000_000 + k * 10_000, &[wheel(7, beta, 2.0)], [0.1, 0.0, 0.0]);
            assert!(r.is_ok());
        }
        let track = &t.robots["r"];
        assert!((track.actual[0].angle - 2.0 * 0.02).abs() < 1e-12, "{}", track.actual[0].angle);
        assert_eq!(track.position.len(), 2);
        assert!((track.velocity[0] - 2.0).abs() < 1e-9, "β̇ {}", track.velocity[0]);
        assert!((track.own.x - 0.002).abs() < 1e-12, "own odometry {:?}", track.own);
        // A new drive (the cycle number went back): the robot's odometry begins again.
        assert!(t.wheels("r", 0, 5_000_000, &[wheel(7, 0.0, 0.0)], [0.0; 3]).is_ok());
        assert_eq!(t.robots["r"].own, Pose2::IDENTITY);
        let topics: Vec<&str> = t.sink.channels.iter().map(|(c, _)| c.as_str()).collect();
        for want in ["/f/r/joint_states", "/f/r/joint_commands", "/f/r/odom", "/tf_static", "/diagnostics", "/f/scene"]
        {
            assert!(topics.contains(&want), "{topics:?}");
        }
    }

    #[test]
    fn the_instantaneous_centre_is_shown_while_turning_and_removed_when_straight() {
        let mut t = match FleetTopics::new(Kept::default(), "f", Frames::default()) {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        };
        let icr = t.icr;
        let sent = |t: &FleetTopics<Kept>| t.sink.messages.iter().filter(|(c, _, _)| *c == icr).count();
        assert!(t.command(0, [0.3, 0.0, 0.0]).is_ok());
        assert_eq!(sent(&t), 0, "no centre driving straight");
        assert!(t.command(1, [0.3, 0.0, 0.3]).is_ok());
        assert_eq!(sent(&t), 1, "shown at once when turning");
        for k in 2..7 {
            assert!(t.command(k, [0.3, 0.0, 0.3]).is_ok());
        }
        assert_eq!(sent(&t), 2, "again after ICR_EVERY commands");
        assert!(t.command(7, [0.3, 0.0, 0.0]).is_ok());
        assert_eq!(sent(&t), 3, "removed at once when straight");
        assert!(!t.icr_shown);
        let f = footprint("r/base_link", 0, &[[0.0, 0.0], [0.26, 0.0]]);
        assert_eq!(f.points.len(), 2 * 6 * 2);
        // Neighbours share an edge (0.26 m apart, corners 0.150 m out: within 0.2 mm).
        let shared = f.points[0];
        assert!(f.points[12..].iter().any(|p| (p[0] - shared[0]).abs() < 1e-3 && (p[1] - shared[1]).abs() < 1e-9));
    }

    #[test]
    fn static_transforms_are_sent_whole_and_only_when_they_change() {
        let mut t = match FleetTopics::new(Kept::default(), "f", Frames::default()) {
            Ok(t) => t,
            Err(e) => panic!("{e}"),
        };
        let robots = vec![("a".to_string(), [0.5, 0.0, 0.0]), ("b".to_string(), [-0.5, 0.0, 0.0])];
        for k in 0..5 {
            assert!(t.odometry(k * 10_000, [k as f64 * 0.01, 0.0, 0.0], [1.0, 0.0, 0.0], &robots, false).is_ok());
        }
        let statics = t.tf_static;
        assert_eq!(t.sink.messages.iter().filter(|(c, _, _)| *c == statics).count(), 1);
        assert_eq!(t.statics.len(), 2);
        assert_eq!(t.statics[1].1, "b/base_link");
    }
}
