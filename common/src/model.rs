//! The robot model definition (SPEC §3, §8): wheels with their kind, fault mode, position in the
//! robot frame Σ_R, steering offset and radius, plus the drive constants and motion limits that
//! belong to the model rather than to code. Loaded from TOML (see `deploy/examples/`) and
//! validated; every error names the origin (file), the line and the field.

use serde::Deserialize;
use std::fmt;
use toml::Spanned;

/// Minimum distance (m) between two wheels; closer ones count as "two wheels at one position".
pub const MIN_WHEEL_SPACING: f64 = 1e-3;
/// The most wheels a robot may have (README, "Limits": what the model's analysis costs).
pub const MAX_WHEELS: usize = 4096;

/// Kind of a wheel (SPEC §1, §3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WheelKind {
    /// Steered standard wheel: driven and steered (a wheel cell).
    Steered,
    /// Fixed standard wheel: driven, not steered (fault 1 by construction).
    Fixed,
    /// Passive castor (fault 4 by construction).
    Castor,
    /// Swedish/omni wheel: driven, rollers at `roller_angle`, not steered.
    Swedish,
}

/// Operating mode of a steered wheel (SPEC §3 table).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
#[serde(rename_all = "snake_case")]
pub enum WheelMode {
    /// Drive and steering work.
    #[default]
    Ok,
    /// Fault 1: drive works, steering blocked at `beta`.
    SteerBlocked,
    /// Fault 2: wheel rolls freely, steering blocked at `beta`.
    FreeSteerBlocked,
    /// Fault 3: wheel blocked, steering works.
    WheelBlocked,
    /// Fault 4: wheel rolls freely, steering works.
    Free,
}

impl WheelKind {
    /// The TOML name of the kind.
    pub fn name(self) -> &'static str {
        match self {
            WheelKind::Steered => "steered",
            WheelKind::Fixed => "fixed",
            WheelKind::Castor => "castor",
            WheelKind::Swedish => "swedish",
        }
    }
}

impl WheelMode {
    /// The TOML name of the mode.
    pub fn name(self) -> &'static str {
        match self {
            WheelMode::Ok => "ok",
            WheelMode::SteerBlocked => "steer_blocked",
            WheelMode::FreeSteerBlocked => "free_steer_blocked",
            WheelMode::WheelBlocked => "wheel_blocked",
            WheelMode::Free => "free",
        }
    }
}

/// One wheel of a robot, validated.
#[derive(Debug, Clone, PartialEq)]
pub struct Wheel {
    /// Cell id (unique within the robot).
    pub id: u32,
    /// Wheel kind.
    pub kind: WheelKind,
    /// Operating mode (always `Ok` for kinds other than `Steered`).
    pub mode: WheelMode,
    /// Position of the wheel's steering axis in Σ_R (m).
    pub x: f64,
    /// Position of the wheel's steering axis in Σ_R (m).
    pub y: f64,
    /// Fixed or blocked steering angle β (rad) for fixed wheels, faults 1/2 and swedish wheels.
    pub beta: f64,
    /// Steering offset β_os (rad): the commanded drive angle is β + β_os (SPEC §6).
    pub offset: f64,
    /// Wheel radius (m).
    pub radius: f64,
    /// Roller angle γ (rad) of a swedish wheel; 0 for other kinds.
    pub roller_angle: f64,
    /// CANopen node id of the wheel (drive) axis, if known.
    pub drive_node: Option<u8>,
    /// CANopen node id of the steering axis, if known.
    pub steer_node: Option<u8>,
    /// Drive profile of the wheel (drive) axis, where it differs from the model's `[drive]`.
    pub drive_profile: Option<DriveProfile>,
    /// Drive profile of the steering axis, where it differs from the model's `[drive]`.
    pub steer_profile: Option<DriveProfile>,
}

impl Wheel {
    /// The profile of the wheel's drive axis under the model's drive constants `drive`.
    pub fn drive_axis_profile(&self, drive: &DriveConstants) -> DriveProfile {
        self.drive_profile.unwrap_or(drive.profile)
    }

    /// The profile of the wheel's steering axis under the model's drive constants `drive`.
    pub fn steer_axis_profile(&self, drive: &DriveConstants) -> DriveProfile {
        self.steer_profile.unwrap_or(drive.profile)
    }

    /// Distance l (m) of the wheel from the robot centre p0.
    pub fn l(&self) -> f64 {
        self.x.hypot(self.y)
    }

    /// Polar angle α (rad) of the wheel position in Σ_R (atan2, SPEC §4).
    pub fn alpha(&self) -> f64 {
        self.y.atan2(self.x)
    }

    /// Whether the steering of this wheel can be commanded (steered kind, steering working).
    pub fn is_steerable(&self) -> bool {
        self.kind == WheelKind::Steered && matches!(self.mode, WheelMode::Ok | WheelMode::WheelBlocked)
    }

    /// The steering angle β (rad) the wheel stands at when no motion is commanded: 0 for a wheel
    /// whose steering works (and for castors), the fixed or blocked angle for the others. The
    /// reference run ends there, so that no command ever steps a wheel to its angle.
    pub fn rest_beta(&self) -> f64 {
        match (self.kind, self.mode) {
            (WheelKind::Steered, WheelMode::Ok | WheelMode::WheelBlocked | WheelMode::Free)
            | (WheelKind::Castor, _) => 0.0,
            _ => self.beta,
        }
    }

    /// The wheel as it is once a fault has put it in `mode` (SPEC §3), its steering measured at
    /// `beta` (rad) when it blocked: a steered wheel takes the mode (blocked at `beta` for the
    /// blocked-steering modes); a fixed wheel, already steer-blocked by construction, becomes a
    /// steered wheel blocked at its own angle (`free` → `free_steer_blocked`); a swedish wheel
    /// whose drive is gone rolls like a castor. `ok` changes nothing.
    pub fn with_fault(&self, mode: WheelMode, beta: f64) -> Wheel {
        let mut w = self.clone();
        match (self.kind, mode) {
            (_, WheelMode::Ok) => {}
            (WheelKind::Steered, m) => {
                w.mode = m;
                if matches!(m, WheelMode::SteerBlocked | WheelMode::FreeSteerBlocked) {
                    w.beta = beta;
                }
            }
            (WheelKind::Fixed, WheelMode::SteerBlocked) | (WheelKind::Castor, _) => {}
            (WheelKind::Fixed, m) => {
                w.kind = WheelKind::Steered;
                w.mode = if m == WheelMode::Free { WheelMode::FreeSteerBlocked } else { m };
            }
            (WheelKind::Swedish, WheelMode::SteerBlocked) => {}
            (WheelKind::Swedish, WheelMode::WheelBlocked) => {
                w.kind = WheelKind::Steered;
                w.mode = WheelMode::WheelBlocked;
            }
            (WheelKind::Swedish, _) => w.kind = WheelKind::Castor,
        }
        w
    }

    /// Whether the wheel's drive motor can be commanded.
    pub fn is_driven(&self) -> bool {
        match self.kind {
            WheelKind::Steered => matches!(self.mode, WheelMode::Ok | WheelMode::SteerBlocked),
            WheelKind::Fixed | WheelKind::Swedish => true,
            WheelKind::Castor => false,
        }
    }
}

/// How the node drives an axis: the drive's device profile.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DriveProfile {
    /// Elmo's position-time tables through the binary interpreter, begun at a drive-clock time
    /// (SPEC §8): a row is reached about three cycles after it is written.
    #[default]
    ElmoPt,
    /// CiA 402 cyclic synchronous position: one target per SYNC in an RPDO, the drive
    /// interpolating across one communication cycle (0x1006): a target is reached two cycles after
    /// it is written.
    Cia402Csp,
}

impl DriveProfile {
    /// The TOML name of the profile.
    pub fn name(self) -> &'static str {
        match self {
            DriveProfile::ElmoPt => "elmo_pt",
            DriveProfile::Cia402Csp => "cia402_csp",
        }
    }
}

/// How a steering axis finds its reference β_ref.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SteerHoming {
    /// The node turns the axis until its light barrier darkens (SPEC §6).
    #[default]
    LightBarrier,
    /// The drive's own CiA 402 homing method (object 0x6098, homing mode 6); CiA 402 drives only.
    DriveMethod(i8),
}

/// Drive constants of a wheel cell (SPEC §8): one source of truth for the unit conversions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriveConstants {
    /// Encoder counts per wheel revolution (2000 counts per motor turn × gear 91/6).
    pub wheel_counts_per_rev: f64,
    /// Encoder counts per steering cage revolution (48.148 counts per 0.1°).
    pub steer_counts_per_rev: f64,
    /// The drives' profile, unless a wheel's axis says otherwise.
    pub profile: DriveProfile,
    /// How the steering axes find their reference.
    pub homing: SteerHoming,
}

impl Default for DriveConstants {
    fn default() -> Self {
        DriveConstants {
            wheel_counts_per_rev: 2000.0 * 91.0 / 6.0,
            steer_counts_per_rev: 2000.0 * 91.0 / 6.0 * 40.0 / 7.0,
            profile: DriveProfile::ElmoPt,
            homing: SteerHoming::LightBarrier,
        }
    }
}

/// Motion limits of the robot's wheels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimits {
    /// Largest wheel speed |ω| (rad/s).
    pub wheel_speed: f64,
    /// Largest steering rate |β̇| (rad/s).
    pub steer_rate: f64,
    /// Largest steering acceleration |β̈| (rad/s²).
    pub steer_accel: f64,
    /// Allowed steering angles [min, max] (rad), or `None` for endless steering.
    pub steer_range: Option<(f64, f64)>,
}

impl Default for MotionLimits {
    fn default() -> Self {
        MotionLimits { wheel_speed: 20.0, steer_rate: 4.0, steer_accel: 40.0, steer_range: None }
    }
}

/// A validated robot model: a name, its wheels in Σ_R, drive constants and limits.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    /// Robot name.
    pub name: String,
    /// Wheels, in file order.
    pub wheels: Vec<Wheel>,
    /// Unit conversion constants of the drives.
    pub drive: DriveConstants,
    /// Wheel and steering limits.
    pub limits: MotionLimits,
    /// The robot's outline in Σ_R (m): points whose convex hull the coordinator of robots on
    /// their own paths keeps apart from other robots (`footprint` in a model file; every cell's
    /// hexagon for a robot given by its contact tables). `None`: the hull of its wheel cells'
    /// hexagons ([`crate::coordination::Footprint::of_model`]).
    pub footprint: Option<Vec<[f64; 2]>>,
}

/// The most points a model's `footprint` may list.
pub const MAX_FOOTPRINT_POINTS: usize = 1024;

impl RobotModel {
    /// The profiles of every axis with a CANopen node id: (node, profile, is steering).
    pub fn axis_profiles(&self) -> impl Iterator<Item = (u8, DriveProfile, bool)> + '_ {
        self.wheels.iter().flat_map(move |w| {
            let drive = w.drive_node.map(|n| (n, w.drive_axis_profile(&self.drive), false));
            let steer = w.steer_node.map(|n| (n, w.steer_axis_profile(&self.drive), true));
            drive.into_iter().chain(steer)
        })
    }

    /// Cycles from the cycle a command is issued for to its effect in the measured motion of
    /// this robot's wheels, with `lead_rows` lead rows on its position-time axes: the slowest
    /// of its axes' profiles ([`crate::timing::profile_lag_cycles`]; the driver holds the
    /// faster axes' targets back to it, so that every wheel moves in step).
    pub fn drive_lag_cycles(&self, lead_rows: u64) -> usize {
        let lag = |p| crate::timing::profile_lag_cycles(p, lead_rows);
        self.axis_profiles().map(|(_, p, _)| lag(p)).max().unwrap_or_else(|| lag(self.drive.profile))
    }
}

/// A model or fleet definition error, naming where it is and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub struct DefinitionError {
    /// The file (or other origin) the definition came from.
    pub origin: String,
    /// 1-based line, where known.
    pub line: Option<usize>,
    /// What is wrong, naming the field.
    pub message: String,
}

impl fmt::Display for DefinitionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(line) => write!(f, "{}:{}: {}", self.origin, line, self.message),
            None => write!(f, "{}: {}", self.origin, self.message),
        }
    }
}

/// Turns TOML text and spans into error locations.
pub(crate) struct Source<'a> {
    pub origin: &'a str,
    pub text: &'a str,
}

impl Source<'_> {
    pub fn line_of(&self, offset: usize) -> usize {
        let end = offset.min(self.text.len());
        self.text.as_bytes()[..end].iter().filter(|&&b| b == b'\n').count() + 1
    }

    pub fn error(&self, offset: Option<usize>, message: impl Into<String>) -> DefinitionError {
        DefinitionError {
            origin: self.origin.to_string(),
            line: offset.map(|o| self.line_of(o)),
            message: message.into(),
        }
    }

    pub fn toml_error(&self, e: &toml::de::Error) -> DefinitionError {
        let message = e.message().trim().to_string();
        self.error(e.span().map(|s| s.start), message)
    }
}

/// A wheel table as written in TOML.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawWheel {
    id: u32,
    kind: WheelKind,
    mode: Option<WheelMode>,
    x: Option<f64>,
    y: Option<f64>,
    l: Option<f64>,
    alpha: Option<f64>,
    beta: Option<f64>,
    offset: Option<f64>,
    radius: f64,
    roller_angle: Option<f64>,
    drive_node: Option<u8>,
    steer_node: Option<u8>,
    drive_profile: Option<DriveProfile>,
    steer_profile: Option<DriveProfile>,
}

/// The `[drive]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawDrive {
    wheel_counts_per_rev: Option<f64>,
    steer_counts_per_rev: Option<f64>,
    profile: Option<DriveProfile>,
    homing_method: Option<i8>,
}

/// The `[limits]` table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub(crate) struct RawLimits {
    wheel_speed: Option<f64>,
    steer_rate: Option<f64>,
    steer_accel: Option<f64>,
    steer_range: Option<[f64; 2]>,
}

/// A robot model file as written in TOML.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawModel {
    name: String,
    footprint: Option<Spanned<Vec<[f64; 2]>>>,
    drive: Option<Spanned<RawDrive>>,
    limits: Option<Spanned<RawLimits>>,
    #[serde(default)]
    wheel: Vec<Spanned<RawWheel>>,
}

impl RobotModel {
    /// Parses and validates a robot model from TOML text; `origin` names it in errors.
    pub fn from_toml_str(text: &str, origin: &str) -> Result<RobotModel, DefinitionError> {
        let src = Source { origin, text };
        let raw: RawModel = toml::from_str(text).map_err(|e| src.toml_error(&e))?;
        let mut model = build_model(&src, raw.name, raw.drive.as_ref(), raw.limits.as_ref(), &raw.wheel)?;
        if let Some(points) = &raw.footprint {
            let at = Some(points.span().start);
            let points = points.get_ref();
            if points.len() > MAX_FOOTPRINT_POINTS {
                return Err(
                    src.error(at, format!("footprint: {} points, at most {MAX_FOOTPRINT_POINTS}", points.len()))
                );
            }
            if let Some(p) = points
                .iter()
                .find(|p| !(p[0].is_finite() && p[1].is_finite() && p[0].abs() <= 100.0 && p[1].abs() <= 100.0))
            {
                return Err(src.error(
                    at,
                    format!(
                        "footprint: point [{}, {}] must be finite and within 100 m of the robot's origin",
                        p[0], p[1]
                    ),
                ));
            }
            crate::coordination::Footprint::hull(points).map_err(|e| src.error(at, e))?;
            model.footprint = Some(points.clone());
        }
        Ok(model)
    }

    /// The wheel with cell id `id`, if any.
    pub fn wheel(&self, id: u32) -> Option<&Wheel> {
        self.wheels.iter().find(|w| w.id == id)
    }

    /// Writes the model as TOML that [`RobotModel::from_toml_str`] accepts.
    pub fn to_toml(&self) -> String {
        use fmt::Write;
        let mut out = String::new();
        let _ = writeln!(out, "name = {}", toml_string(&self.name));
        if let Some(points) = &self.footprint {
            let list: Vec<String> = points.iter().map(|p| format!("[{:?}, {:?}]", p[0], p[1])).collect();
            let _ = writeln!(out, "footprint = [{}]", list.join(", "));
        }
        let _ = writeln!(out, "\n[drive]");
        let _ = writeln!(out, "wheel_counts_per_rev = {:?}", self.drive.wheel_counts_per_rev);
        let _ = writeln!(out, "steer_counts_per_rev = {:?}", self.drive.steer_counts_per_rev);
        let _ = writeln!(out, "profile = \"{}\"", self.drive.profile.name());
        if let SteerHoming::DriveMethod(m) = self.drive.homing {
            let _ = writeln!(out, "homing_method = {m}");
        }
        let _ = writeln!(out, "\n[limits]");
        let _ = writeln!(out, "wheel_speed = {:?}", self.limits.wheel_speed);
        let _ = writeln!(out, "steer_rate = {:?}", self.limits.steer_rate);
        let _ = writeln!(out, "steer_accel = {:?}", self.limits.steer_accel);
        if let Some((lo, hi)) = self.limits.steer_range {
            let _ = writeln!(out, "steer_range = [{lo:?}, {hi:?}]");
        }
        for w in &self.wheels {
            let _ = writeln!(out, "\n[[wheel]]");
            let _ = writeln!(out, "id = {}", w.id);
            let _ = writeln!(out, "kind = \"{}\"", w.kind.name());
            let _ = writeln!(out, "mode = \"{}\"", w.mode.name());
            let _ = writeln!(out, "x = {:?}", w.x);
            let _ = writeln!(out, "y = {:?}", w.y);
            let _ = writeln!(out, "beta = {:?}", w.beta);
            let _ = writeln!(out, "offset = {:?}", w.offset);
            let _ = writeln!(out, "radius = {:?}", w.radius);
            if w.kind == WheelKind::Swedish {
                let _ = writeln!(out, "roller_angle = {:?}", w.roller_angle);
            }
            if let Some(n) = w.drive_node {
                let _ = writeln!(out, "drive_node = {n}");
            }
            if let Some(n) = w.steer_node {
                let _ = writeln!(out, "steer_node = {n}");
            }
            if let Some(p) = w.drive_profile {
                let _ = writeln!(out, "drive_profile = \"{}\"", p.name());
            }
            if let Some(p) = w.steer_profile {
                let _ = writeln!(out, "steer_profile = \"{}\"", p.name());
            }
        }
        out
    }
}

fn toml_string(s: &str) -> String {
    let escaped: String = s
        .chars()
        .flat_map(|c| match c {
            '"' => vec!['\\', '"'],
            '\\' => vec!['\\', '\\'],
            c if c.is_control() => format!("\\u{:04X}", c as u32).chars().collect(),
            c => vec![c],
        })
        .collect();
    format!("\"{escaped}\"")
}

fn finite(src: &Source, at: usize, field: &str, value: f64) -> Result<f64, DefinitionError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(src.error(Some(at), format!("{field} must be a finite number (got {value})")))
    }
}

fn positive(src: &Source, at: usize, field: &str, value: f64) -> Result<f64, DefinitionError> {
    let v = finite(src, at, field, value)?;
    if v > 0.0 {
        Ok(v)
    } else {
        Err(src.error(Some(at), format!("{field} must be greater than zero (got {v})")))
    }
}

/// The drive constants of a `[drive]` table (defaults where it is silent), checked.
pub(crate) fn drive_constants(
    src: &Source,
    drive: Option<&Spanned<RawDrive>>,
) -> Result<DriveConstants, DefinitionError> {
    let mut constants = DriveConstants::default();
    if let Some(d) = drive {
        let at = d.span().start;
        if let Some(v) = d.get_ref().wheel_counts_per_rev {
            constants.wheel_counts_per_rev = positive(src, at, "drive.wheel_counts_per_rev", v)?;
        }
        if let Some(v) = d.get_ref().steer_counts_per_rev {
            constants.steer_counts_per_rev = positive(src, at, "drive.steer_counts_per_rev", v)?;
        }
        if let Some(p) = d.get_ref().profile {
            constants.profile = p;
        }
        if let Some(m) = d.get_ref().homing_method {
            // CiA 402 homing methods are -128..=-1 (manufacturer's) and 1..=37; 0 is none.
            if m == 0 || m > 37 {
                return Err(src.error(
                    Some(at),
                    format!(
                        "drive.homing_method {m}: CiA 402 homing methods are 1 to 37, or negative for a manufacturer's"
                    ),
                ));
            }
            constants.homing = SteerHoming::DriveMethod(m);
        }
    }
    Ok(constants)
}

/// The motion limits of a `[limits]` table (defaults where it is silent), checked.
pub(crate) fn motion_limits(
    src: &Source,
    limits: Option<&Spanned<RawLimits>>,
) -> Result<MotionLimits, DefinitionError> {
    let mut lim = MotionLimits::default();
    if let Some(l) = limits {
        let at = l.span().start;
        let raw = l.get_ref();
        if let Some(v) = raw.wheel_speed {
            lim.wheel_speed = positive(src, at, "limits.wheel_speed", v)?;
        }
        if let Some(v) = raw.steer_rate {
            lim.steer_rate = positive(src, at, "limits.steer_rate", v)?;
        }
        if let Some(v) = raw.steer_accel {
            lim.steer_accel = positive(src, at, "limits.steer_accel", v)?;
        }
        if let Some([lo, hi]) = raw.steer_range {
            let lo = finite(src, at, "limits.steer_range[0]", lo)?;
            let hi = finite(src, at, "limits.steer_range[1]", hi)?;
            if hi - lo < std::f64::consts::PI {
                return Err(src.error(
                    Some(at),
                    format!(
                        "limits.steer_range [{lo}, {hi}] must span at least π rad, or some \
                         directions cannot be steered to"
                    ),
                ));
            }
            if lo > 0.0 || hi < 0.0 {
                return Err(src.error(Some(at), "limits.steer_range must contain β = 0"));
            }
            lim.steer_range = Some((lo, hi));
        }
    }
    Ok(lim)
}

/// Validates the parts of a model (shared by model files and inline fleet robots).
pub(crate) fn build_model(
    src: &Source,
    name: String,
    drive: Option<&Spanned<RawDrive>>,
    limits: Option<&Spanned<RawLimits>>,
    raw_wheels: &[Spanned<RawWheel>],
) -> Result<RobotModel, DefinitionError> {
    if name.trim().is_empty() {
        return Err(src.error(None, "name must not be empty"));
    }
    if raw_wheels.is_empty() {
        return Err(src.error(None, format!("robot '{name}' has no [[wheel]] tables")));
    }
    let constants = drive_constants(src, drive)?;
    let lim = motion_limits(src, limits)?;
    if raw_wheels.len() > MAX_WHEELS {
        return Err(src.error(None, format!("{} wheels: a robot has at most {MAX_WHEELS}", raw_wheels.len())));
    }
    let mut wheels: Vec<Wheel> = Vec::with_capacity(raw_wheels.len());
    // Ids, node ids and positions seen so far, each looked up in constant time: the checks are
    // linear in the number of wheels.
    let mut ids = std::collections::HashMap::new();
    let mut nodes = std::collections::HashMap::new();
    let mut places: std::collections::HashMap<(i64, i64), Vec<usize>> = std::collections::HashMap::new();
    let cell = |v: f64| (v / MIN_WHEEL_SPACING).floor() as i64;
    for spanned in raw_wheels {
        let at = spanned.span().start;
        let wheel = build_wheel(src, at, spanned.get_ref())?;
        if ids.insert(wheel.id, ()).is_some() {
            return Err(src.error(Some(at), format!("wheel id {} is used twice", wheel.id)));
        }
        let (cx, cy) = (cell(wheel.x), cell(wheel.y));
        let near = (cx - 1..=cx + 1).flat_map(|x| (cy - 1..=cy + 1).map(move |y| (x, y)));
        let other = near
            .filter_map(|c| places.get(&c))
            .flatten()
            .map(|&i| &wheels[i])
            .find(|w: &&Wheel| (w.x - wheel.x).hypot(w.y - wheel.y) < MIN_WHEEL_SPACING);
        if let Some(other) = other {
            return Err(src.error(
                Some(at),
                format!(
                    "wheel {} is at the same position ({:.4}, {:.4}) as wheel {}",
                    wheel.id, wheel.x, wheel.y, other.id
                ),
            ));
        }
        places.entry((cx, cy)).or_default().push(wheels.len());
        for node in [wheel.drive_node, wheel.steer_node].into_iter().flatten() {
            if let Some(other) = nodes.get(&node) {
                return Err(src.error(
                    Some(at),
                    format!("wheel {}: CANopen node {node} is already used by wheel {other}", wheel.id),
                ));
            }
        }
        if wheel.drive_node.is_some() && wheel.drive_node == wheel.steer_node {
            return Err(src.error(
                Some(at),
                format!("wheel {}: drive_node and steer_node must differ (line {})", wheel.id, src.line_of(at)),
            ));
        }
        for node in [wheel.drive_node, wheel.steer_node].into_iter().flatten() {
            nodes.insert(node, wheel.id);
        }
        if matches!(constants.homing, SteerHoming::DriveMethod(_))
            && wheel.steer_node.is_some()
            && wheel.steer_axis_profile(&constants) != DriveProfile::Cia402Csp
        {
            return Err(src.error(
                Some(at),
                format!(
                    "wheel {}: drive.homing_method needs a cia402_csp steering axis (this one is {})",
                    wheel.id,
                    wheel.steer_axis_profile(&constants).name()
                ),
            ));
        }
        wheels.push(wheel);
    }
    Ok(RobotModel { name, wheels, drive: constants, limits: lim, footprint: None })
}

fn build_wheel(src: &Source, at: usize, raw: &RawWheel) -> Result<Wheel, DefinitionError> {
    let id = raw.id;
    let field = |f: &str| format!("wheel {id}: {f}");
    let (x, y) = match (raw.x, raw.y, raw.l, raw.alpha) {
        (Some(x), Some(y), None, None) => (finite(src, at, &field("x"), x)?, finite(src, at, &field("y"), y)?),
        (None, None, Some(l), Some(alpha)) => {
            let l = finite(src, at, &field("l"), l)?;
            let alpha = finite(src, at, &field("alpha"), alpha)?;
            if l < 0.0 {
                return Err(src.error(Some(at), format!("{} must not be negative (got {l})", field("l"))));
            }
            (l * alpha.cos(), l * alpha.sin())
        }
        (None, None, None, None) => {
            return Err(src.error(Some(at), format!("wheel {id}: give its position as x and y, or as l and alpha")))
        }
        _ => {
            return Err(
                src.error(Some(at), format!("wheel {id}: give either both x and y or both l and alpha, not a mix"))
            )
        }
    };
    let radius = positive(src, at, &field("radius"), raw.radius)?;
    let offset = finite(src, at, &field("offset"), raw.offset.unwrap_or(0.0))?;
    let mode = raw.mode.unwrap_or(WheelMode::Ok);
    if raw.kind != WheelKind::Steered && mode != WheelMode::Ok {
        return Err(src.error(
            Some(at),
            format!(
                "wheel {id}: mode '{}' applies only to steered wheels, this one is {}",
                mode.name(),
                raw.kind.name()
            ),
        ));
    }
    let needs_beta =
        matches!(raw.kind, WheelKind::Fixed) || matches!(mode, WheelMode::SteerBlocked | WheelMode::FreeSteerBlocked);
    let beta = match raw.beta {
        Some(b) => finite(src, at, &field("beta"), b)?,
        None if needs_beta => {
            return Err(src.error(
                Some(at),
                format!("wheel {id}: beta (the fixed or blocked steering angle) is required for this kind/mode"),
            ))
        }
        None => 0.0,
    };
    let roller_angle = match (raw.kind, raw.roller_angle) {
        (WheelKind::Swedish, Some(g)) => {
            let g = finite(src, at, &field("roller_angle"), g)?;
            if g.cos().abs() < 1e-3 {
                return Err(src.error(
                    Some(at),
                    format!("wheel {id}: roller_angle {g} rad puts the rollers parallel to the axle; the wheel could not drive"),
                ));
            }
            g
        }
        (WheelKind::Swedish, None) => 0.0,
        (_, Some(_)) => {
            return Err(src.error(Some(at), format!("wheel {id}: roller_angle applies only to swedish wheels")))
        }
        (_, None) => 0.0,
    };
    for (name, node) in [("drive_node", raw.drive_node), ("steer_node", raw.steer_node)] {
        if let Some(n) = node {
            if !(1..=127).contains(&n) {
                return Err(
                    src.error(Some(at), format!("wheel {id}: {name} must be a CANopen node id 1..127 (got {n})"))
                );
            }
        }
    }
    Ok(Wheel {
        id,
        kind: raw.kind,
        mode,
        x,
        y,
        beta,
        offset,
        radius,
        roller_angle,
        drive_node: raw.drive_node,
        steer_node: raw.steer_node,
        drive_profile: raw.drive_profile,
        steer_profile: raw.steer_profile,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const GOOD: &str = r#"
name = "robot1"
[[wheel]]
id = 1
kind = "steered"
x = 0.26
y = 0.0
offset = -1.5708
radius = 0.05
drive_node = 1
steer_node = 2
[[wheel]]
id = 2
kind = "fixed"
l = 0.26
alpha = 2.0943951
beta = 0.0
radius = 0.05
[[wheel]]
id = 3
kind = "castor"
x = -0.13
y = -0.2252
radius = 0.03
"#;

    fn err(text: &str) -> String {
        match RobotModel::from_toml_str(text, "r.toml") {
            Ok(_) => panic!("expected an error for:\n{text}"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn loads_a_valid_model() {
        let m = RobotModel::from_toml_str(GOOD, "r.toml").expect("valid");
        assert_eq!(m.name, "robot1");
        assert_eq!(m.wheels.len(), 3);
        assert!((m.wheels[1].x + 0.13).abs() < 1e-6 && (m.wheels[1].y - 0.22517).abs() < 1e-4);
        assert!((m.wheels[0].l() - 0.26).abs() < 1e-12 && m.wheels[0].alpha() == 0.0);
        assert_eq!(m.wheels[0].drive_node, Some(1));
    }

    #[test]
    fn a_footprint_is_read_checked_and_written() {
        let with = GOOD.replace(
            "name = \"robot1\"",
            "name = \"robot1\"\nfootprint = [[0.5, 0.4], [-0.4, 0.4], [-0.4, -0.4], [0.5, -0.4]]",
        );
        let m = RobotModel::from_toml_str(&with, "r.toml").expect("valid");
        assert_eq!(m.footprint.as_deref(), Some(&[[0.5, 0.4], [-0.4, 0.4], [-0.4, -0.4], [0.5, -0.4]][..]));
        assert_eq!(RobotModel::from_toml_str(&m.to_toml(), "again.toml").expect("round trip"), m);
        assert_eq!(RobotModel::from_toml_str(GOOD, "r.toml").expect("valid").footprint, None);
        for (bad, want) in [
            ("footprint = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]]", "not on one line"),
            ("footprint = [[0.0, 0.0], [1.0, 0.0]]", "three points"),
            ("footprint = [[0.0, 0.0], [1.0, 0.0], [0.0, 1e300]]", "within 100 m"),
            ("footprint = [[0.0, 0.0], [1.0, 0.0], [0.0, nan]]", "finite"),
            ("footprint = [0.0, 1.0]", "expected an array"),
        ] {
            let text = GOOD.replace("name = \"robot1\"", &format!("name = \"robot1\"\n{bad}"));
            let e = err(&text);
            assert!(e.contains(want) && e.contains("r.toml:3"), "{bad}: {e}");
        }
    }

    #[test]
    fn round_trips_through_toml() {
        let m = RobotModel::from_toml_str(GOOD, "r.toml").expect("valid");
        let again = RobotModel::from_toml_str(&m.to_toml(), "again.toml").expect("valid");
        assert_eq!(m, again);
    }

    #[test]
    fn unknown_kind_names_line() {
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"hover\"\nx = 0.0\ny = 0.0\nradius = 0.05\n");
        assert!(e.starts_with("r.toml:4:") && e.contains("unknown variant"), "{e}");
    }

    #[test]
    fn missing_field_is_named() {
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = 0.0\n");
        assert!(e.contains("missing field `radius`"), "{e}");
    }

    #[test]
    fn unknown_field_is_rejected() {
        let e =
            err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = 0.0\nradius = 0.05\nradious = 1\n");
        assert!(e.contains("radious"), "{e}");
    }

    #[test]
    fn duplicate_ids_rejected() {
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = 0.0\nradius = 0.05\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 1.0\ny = 0.0\nradius = 0.05\n");
        assert!(e.starts_with("r.toml:8:") && e.contains("wheel id 1 is used twice"), "{e}");
    }

    #[test]
    fn non_finite_rejected() {
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = nan\ny = 0.0\nradius = 0.05\n");
        assert!(e.contains("wheel 1: x must be a finite number"), "{e}");
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = inf\nradius = 0.05\n");
        assert!(e.contains("wheel 1: y must be a finite number"), "{e}");
    }

    #[test]
    fn zero_radius_rejected() {
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0\ny = 0.0\nradius = 0.0\n");
        assert!(e.contains("wheel 1: radius must be greater than zero"), "{e}");
    }

    #[test]
    fn more_wheels_than_the_limit_are_refused_and_neighbours_are_found_in_any_order() {
        let wheel = |i: usize| {
            let a = i as f64 * 1e-3;
            format!(
                "[[wheel]]\nid = {}\nkind = \"steered\"\nx = {}\ny = {}\nradius = 0.05\n",
                i + 1,
                a.cos() * 2.0,
                a.sin() * 2.0
            )
        };
        let text = |n: usize| format!("name = \"r\"\n{}", (0..n).map(wheel).collect::<String>());
        assert!(RobotModel::from_toml_str(&text(MAX_WHEELS), "r.toml").is_ok());
        let e = err(&text(MAX_WHEELS + 1));
        assert!(e.contains(&format!("{} wheels: a robot has at most {MAX_WHEELS}", MAX_WHEELS + 1)), "{e}");
        // Two wheels 0.5 mm apart across a cell border of the position lookup are still found.
        let close = "name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.0099\ny = 0.0\nradius = 0.05\n\
                     [[wheel]]\nid = 2\nkind = \"steered\"\nx = 0.0104\ny = 0.0\nradius = 0.05\n";
        assert!(err(close).contains("wheel 2 is at the same position"), "{}", err(close));
    }

    #[test]
    fn two_wheels_at_one_position_rejected() {
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.1\ny = 0.0\nradius = 0.05\n[[wheel]]\nid = 2\nkind = \"steered\"\nl = 0.1\nalpha = 0.0\nradius = 0.05\n");
        assert!(e.contains("wheel 2 is at the same position") && e.contains("wheel 1"), "{e}");
    }

    #[test]
    fn position_must_be_complete_and_unmixed() {
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.1\nradius = 0.05\n");
        assert!(e.contains("not a mix"), "{e}");
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nradius = 0.05\n");
        assert!(e.contains("give its position"), "{e}");
    }

    #[test]
    fn blocked_modes_need_beta_and_modes_need_steered() {
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nmode = \"steer_blocked\"\nx = 0.1\ny = 0.0\nradius = 0.05\n");
        assert!(e.contains("beta"), "{e}");
        let e = err(
            "name = \"r\"\n[[wheel]]\nid = 1\nkind = \"castor\"\nmode = \"free\"\nx = 0.1\ny = 0.0\nradius = 0.05\n",
        );
        assert!(e.contains("applies only to steered"), "{e}");
    }

    #[test]
    fn node_ids_checked() {
        let e = err("name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.1\ny = 0.0\nradius = 0.05\ndrive_node = 3\n[[wheel]]\nid = 2\nkind = \"steered\"\nx = 0.5\ny = 0.0\nradius = 0.05\nsteer_node = 3\n");
        assert!(e.contains("node 3 is already used by wheel 1"), "{e}");
        let e = err(
            "name = \"r\"\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.1\ny = 0.0\nradius = 0.05\ndrive_node = 0\n",
        );
        assert!(e.contains("1..127"), "{e}");
    }

    #[test]
    fn no_wheels_and_bad_limits_rejected() {
        assert!(err("name = \"r\"\n").contains("no [[wheel]]"));
        let e = err("name = \"r\"\n[limits]\nsteer_range = [-1.0, 1.0]\n[[wheel]]\nid = 1\nkind = \"steered\"\nx = 0.1\ny = 0.0\nradius = 0.05\n");
        assert!(e.starts_with("r.toml:2:") && e.contains("at least π"), "{e}");
    }

    #[test]
    fn drive_profiles_by_model_and_by_axis() {
        let m = RobotModel::from_toml_str(GOOD, "r.toml").expect("valid");
        assert_eq!(m.drive.profile, DriveProfile::ElmoPt);
        assert_eq!(m.drive.homing, SteerHoming::LightBarrier);
        assert_eq!(m.drive_lag_cycles(0), 3);
        assert_eq!(m.drive_lag_cycles(2), 5);
        let csp = GOOD
            .replace("name = \"robot1\"", "name = \"robot1\"\n[drive]\nprofile = \"cia402_csp\"\nhoming_method = 19");
        let m = RobotModel::from_toml_str(&csp, "r.toml").expect("valid");
        assert_eq!((m.drive.profile, m.drive.homing), (DriveProfile::Cia402Csp, SteerHoming::DriveMethod(19)));
        assert_eq!(m.drive_lag_cycles(2), 2, "CSP has no table rows to lead by");
        // The model as written is the model as read.
        assert_eq!(RobotModel::from_toml_str(&m.to_toml(), "again").expect("round trip"), m);
        // One axis of another profile: the robot's lag is its slowest axis's.
        let mixed = GOOD.replace("steer_node = 2", "steer_node = 2\nsteer_profile = \"cia402_csp\"");
        let m = RobotModel::from_toml_str(&mixed, "r.toml").expect("valid");
        let profiles: Vec<(u8, DriveProfile, bool)> = m.axis_profiles().collect();
        assert_eq!(profiles, [(1, DriveProfile::ElmoPt, false), (2, DriveProfile::Cia402Csp, true)]);
        assert_eq!(m.drive_lag_cycles(1), 4);
        assert_eq!(RobotModel::from_toml_str(&m.to_toml(), "again").expect("round trip"), m);
    }

    #[test]
    fn bad_profiles_and_homing_methods_are_named() {
        let with = |drive: &str| GOOD.replace("name = \"robot1\"", &format!("name = \"robot1\"\n[drive]\n{drive}"));
        let e = err(&with("profile = \"canopen_magic\""));
        assert!(e.contains("r.toml:") && e.contains("canopen_magic") && e.contains("cia402_csp"), "{e}");
        let e = err(&with("homing_method = 19"));
        assert!(e.contains("wheel 1") && e.contains("homing_method needs a cia402_csp steering axis"), "{e}");
        let e = err(&with("profile = \"cia402_csp\"\nhoming_method = 40"));
        assert!(e.contains("homing_method 40"), "{e}");
        let e = err(&with("profile = \"cia402_csp\"\nhoming_method = 0"));
        assert!(e.contains("homing_method 0"), "{e}");
        let e = err(&GOOD.replace("steer_node = 2", "steer_node = 2\nsteer_profile = \"pt\""));
        assert!(e.contains("steer_profile") || e.contains("unknown variant"), "{e}");
    }

    #[test]
    fn syntax_error_names_line() {
        let e = err("name = \"r\"\n[[wheel]\nid = 1\n");
        assert!(e.starts_with("r.toml:2:"), "{e}");
    }
}
