//! The master's recording of a drive (SPEC §10): every cycle's ξ_m with every robot's state,
//! and the fused odometry of the formation from all robots' measured wheels. A plain struct,
//! owned by the node's actor; states arrive in any order and are joined by cycle. Closed cycles
//! stay in memory only until they are handed to the [`DriveLog`] (about once a second, and at
//! every stop), so the master's memory does not grow with the drive.

use super::drive_log::DriveLog;
use mprd_common::fleet::Fleet;
use mprd_common::forward::{forward, WheelMeasurement};
use mprd_common::messages::{CycleCommand, CycleRecord, DriveData, FaultEvent, RobotState};
use mprd_common::model::Wheel;
use mprd_common::{Pose2, Twist};
use std::collections::BTreeMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Events kept per drive (later ones are counted, and the count recorded at the next stop).
const MAX_EVENTS: usize = 1000;
/// A cycle is closed this many cycles after it, whether every robot reported or not.
const CLOSE_AFTER: u64 = 10;
/// How often closed cycles go to disk.
pub const CHUNK_INTERVAL: Duration = Duration::from_secs(1);

/// The recording of one drive.
pub struct Recorder {
    fleet: Arc<Fleet>,
    log: DriveLog,
    cycle_us: u32,
    /// Closed cycles not yet handed to the log.
    unwritten: Vec<CycleRecord>,
    /// Of those, how many were already published as odometry.
    published: usize,
    events: Vec<String>,
    fault_events: Vec<FaultEvent>,
    events_kept: usize,
    faults_kept: usize,
    events_dropped: u64,
    /// States that arrived after their cycle had gone to disk.
    late_states_dropped: u64,
    last_chunk: Instant,
    /// The newest cycle closed.
    newest_closed: Option<u64>,
    /// Whether a drive (a file) has begun: before the first, events wait in memory.
    begun: bool,
    pending: BTreeMap<u64, (CycleCommand, BTreeMap<String, RobotState>)>,
    pose: Pose2,
    /// Robots on their own paths: every robot's pose in Σ_I from its own odometry, fleet order
    /// (empty for a formation).
    robot_poses: Vec<Pose2>,
    dt: f64,
}

impl Recorder {
    /// An empty recording for the robots of `fleet`, written to `log`.
    pub fn new(fleet: Arc<Fleet>, log: DriveLog) -> Self {
        Recorder {
            fleet,
            log,
            cycle_us: 0,
            unwritten: Vec::new(),
            published: 0,
            events: Vec::new(),
            fault_events: Vec::new(),
            events_kept: 0,
            faults_kept: 0,
            events_dropped: 0,
            late_states_dropped: 0,
            last_chunk: Instant::now(),
            newest_closed: None,
            begun: false,
            pending: BTreeMap::new(),
            pose: Pose2::IDENTITY,
            robot_poses: Vec::new(),
            dt: 0.01,
        }
    }

    /// Starts a new drive (a new file) of cycle time `cycle_us` µs whose odometry starts at
    /// `initial` (Σ_I). What the last drive had not written yet is written first.
    pub fn reset(&mut self, cycle_us: u32, initial: Pose2) {
        // Events before the first drive (robots joining) go into the first drive's file.
        if self.begun {
            self.persist();
        }
        self.log.begin();
        self.begun = true;
        self.cycle_us = cycle_us;
        self.unwritten.clear();
        self.published = 0;
        self.events_kept = 0;
        self.faults_kept = 0;
        self.events_dropped = 0;
        self.late_states_dropped = 0;
        self.newest_closed = None;
        self.pending.clear();
        self.pose = initial;
        self.robot_poses.clear();
        self.dt = cycle_us as f64 * 1e-6;
    }

    /// The drive just reset is one of robots on their own paths, standing at `initial` (Σ_I,
    /// fleet order) before align: each robot's own odometry is recorded from there.
    pub fn on_own_paths(&mut self, initial: &[Pose2]) {
        self.robot_poses = initial.to_vec();
    }

    /// The formation's odometry starts again at `pose` (Σ_I) after the newest closed cycle:
    /// robots on their own paths joined into the formation there.
    pub fn set_formation_pose(&mut self, pose: Pose2) {
        self.pose = pose;
    }

    /// Every robot's pose (Σ_I, fleet order) after the newest closed cycle, in a drive of
    /// robots on their own paths (empty for a formation).
    pub fn robot_poses(&self) -> &[Pose2] {
        &self.robot_poses
    }

    /// Records an event (a robot left, a stop and why).
    pub fn event(&mut self, text: String) {
        tracing::info!("{text}");
        if self.events_kept < MAX_EVENTS {
            self.events_kept += 1;
            self.events.push(text);
        } else {
            self.events_dropped += 1;
        }
    }

    /// Records the master's decision on a wheel fault (at most [`MAX_EVENTS`] per drive).
    pub fn fault_event(&mut self, e: FaultEvent) {
        if self.faults_kept < MAX_EVENTS {
            self.faults_kept += 1;
            self.fault_events.push(e);
        }
    }

    /// The command executed in cycle `c.k`.
    pub fn command(&mut self, c: CycleCommand) {
        self.pending.entry(c.k).or_insert_with(|| (c, BTreeMap::new())).0 = c;
    }

    /// A robot's state of one cycle; states of robots outside the fleet are ignored. Returns the
    /// newest fused odometry pose (cycle, pose in Σ_I) if this closed cycles.
    pub fn state(&mut self, s: RobotState) -> Option<(u64, Pose2)> {
        if !self.fleet.robots.iter().any(|r| r.name == s.robot) {
            return None;
        }
        let k = s.k;
        // A state for a cycle already closed (it arrived after the record was closed) is added
        // to that record while it is in memory; once on disk, it is counted.
        if self.newest_closed.is_some_and(|c| k <= c) {
            match self.unwritten.binary_search_by_key(&k, |c| c.k) {
                Ok(i) => {
                    let record = &mut self.unwritten[i];
                    if !record.robots.iter().any(|x| x.robot == s.robot) {
                        record.robots.push(s);
                    }
                }
                Err(_) => self.late_states_dropped += 1,
            }
            return None;
        }
        let entry = self.pending.entry(k).or_insert_with(|| {
            (CycleCommand { k, t_us: s.t_us, xi: [0.0; 3], align: true, roll: false, last: false }, BTreeMap::new())
        });
        entry.1.insert(s.robot.clone(), s);
        self.flush(false)
    }

    /// Moves complete cycles (every robot reported, or [`CLOSE_AFTER`] cycles later; with `all`,
    /// every cycle) into the recording with the fused odometry of the formation. Returns the
    /// newest pose if any cycle was closed.
    pub fn flush(&mut self, all: bool) -> Option<(u64, Pose2)> {
        let mut newest_pose = None;
        while let Some((&k, (_, states))) = self.pending.iter().next() {
            let newest = self.pending.keys().next_back().copied().unwrap_or(k);
            let complete = self.fleet.robots.iter().all(|r| states.contains_key(&r.name));
            if !(complete || all || newest >= k + CLOSE_AFTER) {
                break;
            }
            let Some((c, states)) = self.pending.remove(&k) else { break };
            let mut twist = fused_twist(&self.fleet, &states);
            if c.roll {
                self.pose = self.pose.integrate(twist, self.dt);
            } else {
                twist = Twist::ZERO;
            }
            let pose = self.pose;
            // Each robot on its own path integrates its own wheels' odometry (Σ_R,i → Σ_I).
            for (r, pose) in self.fleet.robots.iter().zip(self.robot_poses.iter_mut()) {
                if let Some(s) = states.get(&r.name) {
                    let [vx, vy, w] = s.odometry_twist;
                    let twist = Twist::new(vx, vy, w);
                    if [vx, vy, w].iter().all(|v| v.is_finite()) {
                        *pose = pose.integrate(twist, self.dt);
                    }
                }
            }
            let robot_poses = self.robot_poses.iter().map(|p| [p.x, p.y, p.theta]).collect();
            let robots: Vec<RobotState> =
                self.fleet.robots.iter().filter_map(|r| states.get(&r.name).cloned()).collect();
            self.unwritten.push(CycleRecord {
                k,
                t_us: c.t_us,
                xi_m: c.xi,
                align: c.align,
                robots,
                pose: [pose.x, pose.y, pose.theta],
                twist: [twist.vx, twist.vy, twist.omega],
                robot_poses,
            });
            newest_pose = Some((k, pose));
            self.newest_closed = Some(k);
        }
        newest_pose
    }

    /// The cycles closed since the last call (for the odometry messages).
    pub fn unpublished(&mut self) -> &[CycleRecord] {
        let from = self.published.min(self.unwritten.len());
        self.published = self.unwritten.len();
        &self.unwritten[from..]
    }

    /// Hands what is closed to the log if a chunk is due (call it after [`Recorder::unpublished`]:
    /// what goes to the log leaves memory).
    pub fn persist_if_due(&mut self) {
        if self.last_chunk.elapsed() >= CHUNK_INTERVAL {
            self.persist();
        }
    }

    /// Hands every closed cycle, event and fault decision not yet written to the log (at a stop,
    /// and before the data are read back).
    pub fn persist(&mut self) {
        self.last_chunk = Instant::now();
        if !self.begun || self.unwritten.is_empty() && self.events.is_empty() && self.fault_events.is_empty() {
            return;
        }
        let chunk = DriveData {
            cycle_us: self.cycle_us,
            robots: self.fleet.robots.iter().map(|r| r.name.clone()).collect(),
            cycles: std::mem::take(&mut self.unwritten),
            events: std::mem::take(&mut self.events),
            fault_events: std::mem::take(&mut self.fault_events),
        };
        self.published = 0;
        self.log.append(chunk);
    }

    /// Closes every pending cycle and writes everything, with a count of what was dropped (a
    /// stop, the end of the drive).
    pub fn close(&mut self) {
        self.flush(true);
        if self.events_dropped > 0 {
            self.events.push(format!("… and {} more events", self.events_dropped));
            self.events_dropped = 0;
        }
        if self.late_states_dropped > 0 {
            self.events.push(format!(
                "{} robot states arrived after their cycle was written and are not recorded",
                self.late_states_dropped
            ));
            self.late_states_dropped = 0;
        }
        self.persist();
    }

    /// The recorded drive as on disk, once everything closed so far is written.
    pub fn read(&mut self) -> tokio::sync::oneshot::Receiver<Result<DriveData, String>> {
        self.flush(false);
        self.persist();
        self.log.read()
    }
}

/// The formation twist from every robot's measured wheels, in Σ_R,m (SPEC §6: a single wheel
/// cannot give θ̇; the wheels of all robots together can).
pub fn fused_twist(fleet: &Fleet, states: &BTreeMap<String, RobotState>) -> Twist {
    let mut wheels: Vec<Wheel> = Vec::new();
    let mut measured: Vec<WheelMeasurement> = Vec::new();
    for robot in &fleet.robots {
        let Some(state) = states.get(&robot.name) else { continue };
        let p = robot.pose;
        let (s, c) = p.theta.sin_cos();
        for (w, sample) in robot.model.wheels.iter().zip(&state.wheels) {
            // A measurement that is not a number says nothing about the motion.
            if !(sample.beta_mean.is_finite() && sample.omega_actual.is_finite() && sample.mode_beta.is_finite()) {
                continue;
            }
            let (x, y) = (p.x + c * w.x - s * w.y, p.y + s * w.x + c * w.y);
            // A wheel its robot classified as faulted measures by its mode (a free one not at all).
            let mut moved = if sample.mode == w.mode { w.clone() } else { w.with_fault(sample.mode, sample.mode_beta) };
            moved.x = x;
            moved.y = y;
            // The polar angle exactly as the forward kinematics will take it from the moved
            // position (only α + β matters; a wheel at p0,m must not get two different ones).
            let alpha_m = moved.alpha();
            // α_m + β_m = θ_i + α_i + β_i: the rolling direction seen in Σ_R,m.
            let beta = p.theta + w.alpha() + sample.beta_mean - alpha_m;
            wheels.push(moved);
            measured.push(WheelMeasurement { beta, omega: sample.omega_actual });
        }
    }
    forward(&wheels, &measured).map(|e| e.twist).unwrap_or(Twist::ZERO)
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::WheelSample;

    fn fleet() -> Arc<Fleet> {
        let text = r#"
name = "pair"
[[robot]]
name = "a"
pose = [0.0, 0.0, 0.0]
[[robot.wheel]]
id = 1
kind = "steered"
x = 0.3
y = 0.0
radius = 0.05
[[robot.wheel]]
id = 2
kind = "steered"
x = -0.3
y = 0.0
radius = 0.05
[[robot]]
name = "b"
pose = [0.0, 0.5, 0.0]
[[robot.wheel]]
id = 3
kind = "steered"
x = 0.0
y = 0.0
radius = 0.05
"#;
        let mut none = |p: &str| -> Result<(String, String), String> { Err(p.to_string()) };
        Arc::new(Fleet::from_toml_str(text, "pair.toml", &mut none).unwrap_or_else(|e| panic!("{e}")))
    }

    /// Every wheel rolling along +x at ω (β = π/2 − α, SPEC §3: u = (sin(α+β), −cos(α+β))).
    fn state(robot: &str, k: u64, wheels: &[u32], omega: f64) -> RobotState {
        RobotState {
            robot: robot.into(),
            k,
            t_us: k * 10_000,
            xi: [0.0; 3],
            held: false,
            wheels: wheels
                .iter()
                .map(|&id| {
                    let alpha = if id == 2 { std::f64::consts::PI } else { 0.0 };
                    let beta_mean = std::f64::consts::FRAC_PI_2 - alpha;
                    WheelSample { id, beta_mean, omega_actual: omega, ..WheelSample::default() }
                })
                .collect(),
            odometry_twist: [0.0; 3],
            rows_behind: 0,
        }
    }

    fn recorder(tag: &str) -> (Recorder, std::path::PathBuf) {
        let dir = std::env::temp_dir().join(format!("mprd-recorder-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let log = DriveLog::create(&dir).unwrap_or_else(|e| panic!("{e}"));
        let mut r = Recorder::new(fleet(), log);
        r.reset(10_000, Pose2::IDENTITY);
        (r, dir)
    }

    fn on_disk(r: &mut Recorder) -> DriveData {
        r.read().blocking_recv().unwrap_or_else(|e| panic!("{e}")).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn cycles_close_when_every_robot_reported_and_late_states_are_kept() {
        let (mut r, dir) = recorder("close");
        r.command(CycleCommand { k: 0, t_us: 0, xi: [0.1, 0.0, 0.0], align: false, roll: true, last: false });
        assert!(r.state(state("a", 0, &[1, 2], 0.0)).is_none(), "b has not reported");
        assert!(r.state(state("stranger", 0, &[9], 0.0)).is_none());
        let (k, _) = r.state(state("b", 0, &[3], 0.0)).unwrap_or((99, Pose2::IDENTITY));
        assert_eq!(k, 0);
        assert_eq!(r.unpublished().len(), 1);
        assert!(r.unpublished().is_empty(), "each closed cycle is handed out once");
        // Cycle 1 lacks b; it closes ten cycles later, and b's late state joins it then.
        for k in 1..=11 {
            r.command(CycleCommand { k, t_us: 0, xi: [0.1, 0.0, 0.0], align: false, roll: true, last: false });
            r.state(state("a", k, &[1, 2], 0.0));
        }
        assert_eq!(r.unpublished().len(), 1);
        r.state(state("b", 1, &[3], 0.0));
        let data = on_disk(&mut r);
        assert_eq!(data.cycles.len(), 2);
        assert_eq!(data.cycles[0].robots.len(), 2);
        assert_eq!(data.cycles[1].robots.len(), 2);
        // Once on disk, a late state is counted, and the count is recorded at the stop.
        r.state(state("b", 1, &[3], 0.0));
        r.event("stop".into());
        r.close();
        let data = on_disk(&mut r);
        assert_eq!(data.cycles.len(), 12, "the stop closed the pending cycles");
        assert!(data.events.iter().any(|e| e.contains("1 robot states arrived after")), "{:?}", data.events);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn events_before_the_first_drive_go_into_its_file() {
        let dir = std::env::temp_dir().join(format!("mprd-recorder-early-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let mut r = Recorder::new(fleet(), DriveLog::create(&dir).unwrap_or_else(|e| panic!("{e}")));
        r.event("robot 'b' joined".into());
        r.persist();
        r.reset(10_000, Pose2::IDENTITY);
        assert_eq!(on_disk(&mut r).events, vec!["robot 'b' joined".to_string()]);
        let _ = std::fs::remove_dir_all(dir);
    }

    #[test]
    fn the_fused_pose_integrates_the_measured_motion() {
        let (mut r, dir) = recorder("fused");
        // ω·r = 0.1 m/s with the default radius: 2 rad/s × 0.05 m.
        let mut last = None;
        for k in 0..100 {
            r.command(CycleCommand { k, t_us: 0, xi: [0.1, 0.0, 0.0], align: false, roll: true, last: false });
            r.state(state("a", k, &[1, 2], 2.0));
            last = r.state(state("b", k, &[3], 2.0));
        }
        let (k, pose) = last.unwrap_or((0, Pose2::IDENTITY));
        assert_eq!(k, 99);
        assert!((pose.x - 0.1).abs() < 1e-6 && pose.y.abs() < 1e-9, "{pose:?}");
        let _ = std::fs::remove_dir_all(dir);
    }

    /// A wheel that lands on p0,m up to rounding (a model found from contact tables has such
    /// noise) still counts in the direction it rolls.
    #[test]
    fn a_wheel_at_the_formation_centre_keeps_its_direction() {
        let text = "name = \"c\"\n[[robot]]\nname = \"a\"\npose = [-0.26, 0.0, 0.0]\n\
                    [[robot.wheel]]\nid = 1\nkind = \"steered\"\nx = 0.26\ny = 1.3877787807814457e-17\nradius = 0.05\n\
                    [[robot.wheel]]\nid = 2\nkind = \"steered\"\nx = -0.26\ny = 0.0\nradius = 0.05\n";
        let mut none = |p: &str| -> Result<(String, String), String> { Err(p.to_string()) };
        let fleet = Fleet::from_toml_str(text, "c.toml", &mut none).unwrap_or_else(|e| panic!("{e}"));
        // Both wheels roll along +x at 0.1 m/s: β = π/2 − α in the robot's frame.
        let wheel = |id: u32, alpha: f64| WheelSample {
            id,
            beta_mean: std::f64::consts::FRAC_PI_2 - alpha,
            omega_actual: 2.0,
            ..WheelSample::default()
        };
        let a = fleet.robots[0].model.wheels[0].alpha();
        let s = RobotState { wheels: vec![wheel(1, a), wheel(2, std::f64::consts::PI)], ..state("a", 0, &[], 0.0) };
        let states = BTreeMap::from([("a".to_string(), s)]);
        let xi = fused_twist(&fleet, &states);
        assert!((xi.vx - 0.1).abs() < 1e-9 && xi.vy.abs() < 1e-9 && xi.omega.abs() < 1e-9, "{xi:?}");
    }
}
