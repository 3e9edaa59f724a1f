//! ROS 2 interoperability without ROS 2: CDR and the message types mprd uses (`cdr`, `msgs`),
//! MCAP recordings in those types (`record`), and a bridge that speaks rmw_zenoh's protocol
//! (`bridge`).

pub mod bridge;
pub mod cdr;
pub mod msgs;
pub mod record;
