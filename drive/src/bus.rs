//! The CAN bus abstraction: send and receive CAN 2.0A frames with time stamps.

use crate::frame::CanFrame;
use std::future::Future;
use tokio::time::Instant;

/// A received frame and the time it was complete on the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TimedFrame {
    /// The frame.
    pub frame: CanFrame,
    /// When its last bit was on the bus (receive time stamp).
    pub at: Instant,
}

/// Errors of a CAN bus endpoint.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BusError {
    /// The controller is bus-off and cannot send.
    #[error("CAN controller is bus-off")]
    BusOff,
    /// The bus or its backend is gone.
    #[error("CAN bus closed")]
    Closed,
    /// An operating-system error of the backend.
    #[error("CAN backend error: {0}")]
    Io(String),
}

/// One endpoint (controller) on a CAN bus. Frames from other endpoints are received in bus
/// order; an endpoint does not receive its own frames.
pub trait CanBus: Send {
    /// Sends `frame`; resolves once it has been transmitted, with the transmit time stamp.
    fn send(&self, frame: CanFrame) -> impl Future<Output = Result<Instant, BusError>> + Send;
    /// The next frame from another endpoint.
    fn recv(&mut self) -> impl Future<Output = Result<TimedFrame, BusError>> + Send;
}
