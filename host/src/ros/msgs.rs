//! The ROS 2 message types mprd speaks, written in CDR, with their `ros2msg` definitions (for
//! MCAP schemas) and their type hashes (RIHS01, for rmw_zenoh key expressions). Poses are planar:
//! z = 0, the heading a rotation about z; frames are named by the caller.

use super::cdr::{CdrError, CdrReader, CdrWriter};

/// A ROS 2 message type mprd writes or reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RosType {
    /// `geometry_msgs/msg/Twist`.
    Twist,
    /// `geometry_msgs/msg/TwistStamped`.
    TwistStamped,
    /// `nav_msgs/msg/Odometry`.
    Odometry,
    /// `nav_msgs/msg/Path`.
    Path,
    /// `sensor_msgs/msg/JointState`.
    JointState,
    /// `tf2_msgs/msg/TFMessage`.
    TfMessage,
    /// `std_msgs/msg/String`.
    StdString,
    /// `diagnostic_msgs/msg/DiagnosticArray`.
    DiagnosticArray,
    /// `visualization_msgs/msg/MarkerArray`.
    MarkerArray,
}

impl RosType {
    /// The type's name, `pkg/msg/Type`.
    pub fn name(self) -> &'static str {
        match self {
            RosType::Twist => "geometry_msgs/msg/Twist",
            RosType::TwistStamped => "geometry_msgs/msg/TwistStamped",
            RosType::Odometry => "nav_msgs/msg/Odometry",
            RosType::Path => "nav_msgs/msg/Path",
            RosType::JointState => "sensor_msgs/msg/JointState",
            RosType::TfMessage => "tf2_msgs/msg/TFMessage",
            RosType::StdString => "std_msgs/msg/String",
            RosType::DiagnosticArray => "diagnostic_msgs/msg/DiagnosticArray",
            RosType::MarkerArray => "visualization_msgs/msg/MarkerArray",
        }
    }

    /// The DDS type name rmw_zenoh puts in key expressions: `pkg::msg::dds_::Type_`.
    pub fn dds_name(self) -> String {
        let mut parts = self.name().split('/');
        let (pkg, _, ty) = (parts.next().unwrap_or(""), parts.next(), parts.next().unwrap_or(""));
        format!("{pkg}::msg::dds_::{ty}_")
    }

    /// The type hash (REP 2016 "RIHS01") of the type's description, as ROS 2 Jazzy and later
    /// compute it (these messages have not changed since). Checked against `rosbags` in the
    /// integration tests.
    pub fn hash(self) -> &'static str {
        match self {
            RosType::Twist => "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
            RosType::TwistStamped => "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
            RosType::Odometry => "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
            RosType::Path => "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b",
            RosType::JointState => "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
            RosType::TfMessage => "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
            RosType::StdString => "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
            RosType::DiagnosticArray => "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e",
            RosType::MarkerArray => "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf",
        }
    }

    /// The `ros2msg` definition with every type it uses, as MCAP's ros2msg schema encoding and
    /// rosbag2 store it.
    pub fn definition(self) -> String {
        let top = match self {
            RosType::Twist => "geometry_msgs/Twist",
            RosType::TwistStamped => "geometry_msgs/TwistStamped",
            RosType::Odometry => "nav_msgs/Odometry",
            RosType::Path => "nav_msgs/Path",
            RosType::JointState => "sensor_msgs/JointState",
            RosType::TfMessage => "tf2_msgs/TFMessage",
            RosType::StdString => "std_msgs/String",
            RosType::DiagnosticArray => "diagnostic_msgs/DiagnosticArray",
            RosType::MarkerArray => "visualization_msgs/MarkerArray",
        };
        let mut order = Vec::new();
        collect(top, &mut order);
        let mut out = String::from(text_of(top));
        for dep in order.iter().filter(|d| **d != top) {
            out.push_str(&format!("{}\nMSG: {dep}\n{}", "=".repeat(80), text_of(dep)));
        }
        out
    }
}

/// Every definition: (type, text). Field types are fully qualified, so that each text stands
/// alone.
const DEFINITIONS: &[(&str, &str)] = &[
    ("builtin_interfaces/Time", "int32 sec\nuint32 nanosec\n"),
    ("std_msgs/Header", "builtin_interfaces/Time stamp\nstring frame_id\n"),
    ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/Quaternion", "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"),
    ("geometry_msgs/Twist", "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n"),
    ("geometry_msgs/TwistStamped", "std_msgs/Header header\ngeometry_msgs/Twist twist\n"),
    ("geometry_msgs/Pose", "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"),
    ("geometry_msgs/PoseStamped", "std_msgs/Header header\ngeometry_msgs/Pose pose\n"),
    ("geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose pose\nfloat64[36] covariance\n"),
    ("geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist twist\nfloat64[36] covariance\n"),
    ("geometry_msgs/Transform", "geometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n"),
    (
        "geometry_msgs/TransformStamped",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/Transform transform\n",
    ),
    (
        "nav_msgs/Odometry",
        "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n\
         geometry_msgs/TwistWithCovariance twist\n",
    ),
    ("nav_msgs/Path", "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses\n"),
    (
        "sensor_msgs/JointState",
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
    ),
    ("tf2_msgs/TFMessage", "geometry_msgs/TransformStamped[] transforms\n"),
    ("std_msgs/String", "string data\n"),
    ("diagnostic_msgs/KeyValue", "string key\nstring value\n"),
    (
        "diagnostic_msgs/DiagnosticStatus",
        "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\nstring message\n\
         string hardware_id\ndiagnostic_msgs/KeyValue[] values\n",
    ),
    ("diagnostic_msgs/DiagnosticArray", "std_msgs/Header header\ndiagnostic_msgs/DiagnosticStatus[] status\n"),
    ("std_msgs/ColorRGBA", "float32 r\nfloat32 g\nfloat32 b\nfloat32 a\n"),
    ("builtin_interfaces/Duration", "int32 sec\nuint32 nanosec\n"),
    ("sensor_msgs/CompressedImage", "std_msgs/Header header\nstring format\nuint8[] data\n"),
    ("visualization_msgs/UVCoordinate", "float32 u\nfloat32 v\n"),
    ("visualization_msgs/MeshFile", "string filename\nuint8[] data\n"),
    (
        "visualization_msgs/Marker",
        "int32 ARROW=0\nint32 CUBE=1\nint32 SPHERE=2\nint32 CYLINDER=3\nint32 LINE_STRIP=4\nint32 LINE_LIST=5\n\
         int32 CUBE_LIST=6\nint32 SPHERE_LIST=7\nint32 POINTS=8\nint32 TEXT_VIEW_FACING=9\nint32 MESH_RESOURCE=10\n\
         int32 TRIANGLE_LIST=11\nint32 ARROW_STRIP=12\nint32 ADD=0\nint32 MODIFY=0\nint32 DELETE=2\nint32 DELETEALL=3\n\
         std_msgs/Header header\nstring ns\nint32 id\nint32 type\nint32 action\ngeometry_msgs/Pose pose\n\
         geometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\nbuiltin_interfaces/Duration lifetime\nbool frame_locked\n\
         geometry_msgs/Point[] points\nstd_msgs/ColorRGBA[] colors\nstring texture_resource\n\
         sensor_msgs/CompressedImage texture\nvisualization_msgs/UVCoordinate[] uv_coordinates\nstring text\n\
         string mesh_resource\nvisualization_msgs/MeshFile mesh_file\nbool mesh_use_embedded_materials\n",
    ),
    ("visualization_msgs/MarkerArray", "visualization_msgs/Marker[] markers\n"),
];

fn text_of(name: &str) -> &'static str {
    DEFINITIONS.iter().find(|(n, _)| *n == name).map_or("", |(_, t)| t)
}

/// `name` and every type it uses, depth first, each once.
fn collect(name: &'static str, order: &mut Vec<&'static str>) {
    if order.contains(&name) {
        return;
    }
    order.push(name);
    for line in text_of(name).lines() {
        let ty = line.split_whitespace().next().unwrap_or("");
        let ty = ty.split('[').next().unwrap_or(ty);
        if let Some((dep, _)) = DEFINITIONS.iter().find(|(n, _)| *n == ty) {
            collect(dep, order);
        }
    }
}

/// A time stamp from µs (since the Unix epoch, or of the master clock).
pub fn stamp(t_us: u64) -> (i32, u32) {
    ((t_us / 1_000_000).min(i32::MAX as u64) as i32, ((t_us % 1_000_000) * 1000) as u32)
}

fn header(w: &mut CdrWriter, t_us: u64, frame: &str) {
    let (sec, nanosec) = stamp(t_us);
    w.i32(sec);
    w.u32(nanosec);
    w.string(frame);
}

/// A planar pose [x m, y m, θ rad]: position and the rotation about z as a quaternion.
fn pose(w: &mut CdrWriter, p: [f64; 3]) {
    let (s, c) = (p[2] / 2.0).sin_cos();
    for v in [p[0], p[1], 0.0, 0.0, 0.0, s, c] {
        w.f64(v);
    }
}

/// A planar twist [ẋ m/s, ẏ m/s, θ̇ rad/s] as linear and angular vectors.
fn twist(w: &mut CdrWriter, t: [f64; 3]) {
    for v in [t[0], t[1], 0.0, 0.0, 0.0, t[2]] {
        w.f64(v);
    }
}

fn covariance(w: &mut CdrWriter) {
    for _ in 0..36 {
        w.f64(0.0);
    }
}

/// `geometry_msgs/msg/TwistStamped`.
pub fn write_twist_stamped(w: &mut CdrWriter, t_us: u64, frame: &str, t: [f64; 3]) {
    w.clear();
    header(w, t_us, frame);
    twist(w, t);
}

/// `nav_msgs/msg/Odometry`: pose in `frame`, twist in `child`'s axes (covariances unknown: 0).
pub fn write_odometry(w: &mut CdrWriter, t_us: u64, frame: &str, child: &str, p: [f64; 3], t: [f64; 3]) {
    w.clear();
    header(w, t_us, frame);
    w.string(child);
    pose(w, p);
    covariance(w);
    twist(w, t);
    covariance(w);
}

/// `nav_msgs/msg/Path` of planar poses in `frame`, all stamped `t_us`.
pub fn write_path(w: &mut CdrWriter, t_us: u64, frame: &str, poses: &[[f64; 3]]) {
    w.clear();
    header(w, t_us, frame);
    w.sequence_len(poses.len());
    for p in poses {
        header(w, t_us, frame);
        pose(w, *p);
    }
}

/// `sensor_msgs/msg/JointState` (no efforts).
pub fn write_joint_state(w: &mut CdrWriter, t_us: u64, names: &[String], position: &[f64], velocity: &[f64]) {
    w.clear();
    header(w, t_us, "");
    w.sequence_len(names.len());
    for n in names {
        w.string(n);
    }
    for values in [position, velocity] {
        w.sequence_len(values.len());
        for v in values {
            w.f64(*v);
        }
    }
    w.sequence_len(0);
}

/// A rigid transform: translation [x, y, z] (m) and rotation as a unit quaternion [x, y, z, w].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    /// Translation (m).
    pub translation: [f64; 3],
    /// Rotation (unit quaternion x, y, z, w).
    pub rotation: [f64; 4],
}

impl Transform {
    /// A planar pose [x m, y m, θ rad]: the translation in the plane, the rotation about z.
    pub fn planar(p: [f64; 3]) -> Transform {
        let (s, c) = (p[2] / 2.0).sin_cos();
        Transform { translation: [p[0], p[1], 0.0], rotation: [0.0, 0.0, s, c] }
    }

    /// A rotation by `angle` (rad) about the y axis at `translation`.
    pub fn about_y(translation: [f64; 3], angle: f64) -> Transform {
        let (s, c) = (angle / 2.0).sin_cos();
        Transform { translation, rotation: [0.0, s, 0.0, c] }
    }
}

/// `tf2_msgs/msg/TFMessage`: (parent, child, transform of child in parent) each.
pub fn write_transforms<P: AsRef<str>, C: AsRef<str>>(w: &mut CdrWriter, t_us: u64, transforms: &[(P, C, Transform)]) {
    w.clear();
    w.sequence_len(transforms.len());
    for (parent, child, t) in transforms {
        header(w, t_us, parent.as_ref());
        w.string(child.as_ref());
        for v in t.translation.iter().chain(&t.rotation) {
            w.f64(*v);
        }
    }
}

/// What a `visualization_msgs/msg/Marker` draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MarkerKind {
    /// A sphere at the pose, of diameters `scale`.
    Sphere = 2,
    /// A line through `points` (width `scale.x`).
    LineStrip = 4,
    /// A line between each pair of `points` (width `scale.x`).
    LineList = 5,
}

/// One `visualization_msgs/msg/Marker`.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    /// Its frame.
    pub frame: String,
    /// Namespace and id: a marker replaces the one with the same pair.
    pub ns: String,
    /// See `ns`.
    pub id: i32,
    /// What it draws.
    pub kind: MarkerKind,
    /// `true`: remove the marker `ns`/`id` instead.
    pub delete: bool,
    /// Its position in its frame (m).
    pub position: [f64; 3],
    /// Size (m): diameters of a sphere, the line width in x for lines.
    pub scale: [f64; 3],
    /// Colour: red, green, blue, alpha in 0…1.
    pub color: [f32; 4],
    /// The points of a line (m, in its frame).
    pub points: Vec<[f64; 3]>,
}

/// `visualization_msgs/msg/MarkerArray`, every marker stamped `t_us`, none expiring.
pub fn write_markers(w: &mut CdrWriter, t_us: u64, markers: &[Marker]) {
    w.clear();
    w.sequence_len(markers.len());
    for m in markers {
        header(w, t_us, &m.frame);
        w.string(&m.ns);
        w.i32(m.id);
        w.i32(m.kind as i32);
        w.i32(if m.delete { 2 } else { 0 });
        for v in m.position.iter().chain(&[0.0, 0.0, 0.0, 1.0]) {
            w.f64(*v);
        }
        for v in m.scale {
            w.f64(v);
        }
        for v in m.color {
            w.f32(v);
        }
        // lifetime 0 (forever), frame_locked
        w.i32(0);
        w.u32(0);
        w.u8(1);
        w.sequence_len(m.points.len());
        for p in &m.points {
            for v in p {
                w.f64(*v);
            }
        }
        w.sequence_len(0); // colors
        w.string(""); // texture_resource
        header(w, 0, ""); // texture: an empty CompressedImage
        w.string("");
        w.sequence_len(0);
        w.sequence_len(0); // uv_coordinates
        w.string(""); // text
        w.string(""); // mesh_resource
        w.string(""); // mesh_file: filename, data
        w.sequence_len(0);
        w.u8(0); // mesh_use_embedded_materials
    }
}

/// `std_msgs/msg/String`.
pub fn write_string(w: &mut CdrWriter, data: &str) {
    w.clear();
    w.string(data);
}

/// The level of a `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum DiagnosticLevel {
    /// OK (0).
    Ok = 0,
    /// WARN (1).
    Warn = 1,
    /// ERROR (2).
    Error = 2,
    /// STALE (3): no news from the component.
    Stale = 3,
}

/// One `diagnostic_msgs/msg/DiagnosticStatus`.
#[derive(Debug, Clone, PartialEq)]
pub struct Diagnostic {
    /// Its level.
    pub level: DiagnosticLevel,
    /// Component name, e.g. `mprd/trio/front`.
    pub name: String,
    /// What is wrong (or `ok`).
    pub message: String,
    /// The hardware it is about.
    pub hardware_id: String,
    /// Key-value figures.
    pub values: Vec<(String, String)>,
}

/// `diagnostic_msgs/msg/DiagnosticArray`.
pub fn write_diagnostics(w: &mut CdrWriter, t_us: u64, status: &[Diagnostic]) {
    w.clear();
    header(w, t_us, "");
    w.sequence_len(status.len());
    for d in status {
        w.u8(d.level as u8);
        w.string(&d.name);
        w.string(&d.message);
        w.string(&d.hardware_id);
        w.sequence_len(d.values.len());
        for (k, v) in &d.values {
            w.string(k);
            w.string(v);
        }
    }
}

/// Reads a `geometry_msgs/msg/Twist` as the planar [linear.x, linear.y, angular.z].
pub fn read_twist(bytes: &[u8]) -> Result<[f64; 3], CdrError> {
    let mut r = CdrReader::new(bytes)?;
    let mut v = [0.0; 6];
    for slot in &mut v {
        *slot = r.f64()?;
    }
    Ok([v[0], v[1], v[5]])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn definitions_list_every_dependency_once_after_the_top_level() {
        let d = RosType::Odometry.definition();
        assert!(d.starts_with("std_msgs/Header header\nstring child_frame_id\n"), "{d}");
        for dep in ["std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Quaternion", "geometry_msgs/Vector3"] {
            assert_eq!(d.matches(&format!("MSG: {dep}\n")).count(), 1, "{dep} in {d}");
        }
        assert_eq!(RosType::TfMessage.dds_name(), "tf2_msgs::msg::dds_::TFMessage_");
    }

    #[test]
    fn every_type_has_its_definition_and_every_dependency_is_defined() {
        use RosType::*;
        for t in [Twist, TwistStamped, Odometry, Path, JointState, TfMessage, StdString, DiagnosticArray, MarkerArray] {
            let d = t.definition();
            assert!(!d.is_empty(), "{t:?} has no definition");
            for line in d.lines().filter(|l| !l.is_empty() && !l.starts_with('=') && !l.starts_with("MSG:")) {
                let ty = line.split_whitespace().next().unwrap_or("");
                let ty = ty.split('[').next().unwrap_or(ty);
                let primitive = [
                    "bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64",
                    "float32", "float64", "string",
                ];
                assert!(primitive.contains(&ty) || DEFINITIONS.iter().any(|(n, _)| *n == ty), "{t:?}: {line}");
            }
        }
    }

    #[test]
    fn twists_read_back_and_odometry_has_its_layout() {
        let mut w = CdrWriter::new();
        w.clear();
        twist(&mut w, [0.3, 0.0, -0.2]);
        assert_eq!(w.bytes().len(), 4 + 48);
        assert_eq!(read_twist(w.bytes()), Ok([0.3, 0.0, -0.2]));
        assert!(read_twist(&w.bytes()[..20]).is_err());
        write_odometry(&mut w, 1_500_000, "odom", "trio", [1.0, -2.0, 0.5], [0.1, 0.2, 0.3]);
        // header (4 + 4 + 4 + "odom\0" 5), child (pad 3, 4 + "trio\0" 5), pad to 32, pose 7 f64,
        // covariance 36, twist 6, covariance 36.
        assert_eq!(w.bytes().len(), 4 + 32 + (7 + 36 + 6 + 36) * 8);
        let z = f64::from_le_bytes(w.bytes()[4 + 32 + 5 * 8..4 + 32 + 6 * 8].try_into().unwrap_or([0; 8]));
        assert!((z - 0.25f64.sin()).abs() < 1e-15, "quaternion z {z}");
    }
}
