//! ROS 2 interoperability without ROS 2: CDR and the message types mprd uses (`cdr`, `msgs`),
//! a fleet's data as ROS 2 topics (`topics`), from its live Zenoh topics (`live`), into MCAP
//! recordings (`record`) or a live Foxglove view (`view`), and a bridge that speaks rmw_zenoh's
//! protocol (`bridge`).

pub mod bridge;
pub mod cdr;
pub mod diagnostics;
pub mod live;
pub mod msgs;
pub mod record;
pub mod services;
pub mod topics;
pub mod view;

/// Waits for Ctrl-C (SIGINT) or SIGTERM (what `systemctl stop` and test harnesses send).
pub async fn interrupted() {
    mprd_node::cli::shutdown_signal().await;
}
