//! mprd's pure core: the robot model, kinematic constraints, motion spaces, formations,
//! inverse and forward kinematics. No I/O, no networking, no async: every function's result
//! depends only on its arguments.

pub mod align;
pub mod clock;
pub mod constraints;
pub mod coordination;
pub mod describe;
pub mod fleet;
pub mod formation;
pub mod forward;
pub mod geometry;
pub mod inverse;
pub mod limits;
pub mod messages;
pub mod model;
pub mod motion;
pub mod path;
pub mod subspace;
pub mod timing;
pub mod tracking;
pub mod twist;
pub mod urdf;

pub use model::{DefinitionError, RobotModel, Wheel, WheelKind, WheelMode};
pub use subspace::Subspace;
pub use twist::{Icr, Pose2, Twist, TwistShift};
