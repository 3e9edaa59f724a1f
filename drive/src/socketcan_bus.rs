//! The Linux SocketCAN backend of [`CanBus`] (tokio). Time stamps are taken when the kernel
//! accepts a frame (send) or hands it over (receive); error and remote frames are skipped.

use crate::bus::{BusError, CanBus, TimedFrame};
use crate::frame::CanFrame;
use socketcan::{EmbeddedFrame, Id, StandardId};
use tokio::time::Instant;

/// A SocketCAN interface such as `can0`.
pub struct SocketCanBus {
    socket: socketcan::tokio::CanSocket,
}

impl SocketCanBus {
    /// Opens interface `ifname`.
    pub fn open(ifname: &str) -> Result<Self, BusError> {
        socketcan::tokio::CanSocket::open(ifname)
            .map(|socket| SocketCanBus { socket })
            .map_err(|e| BusError::Io(format!("cannot open CAN interface '{ifname}': {e}")))
    }
}

/// Converts an mprd frame to a SocketCAN frame.
pub fn to_socketcan(frame: &CanFrame) -> Option<socketcan::CanFrame> {
    let id = StandardId::new(frame.id())?;
    socketcan::CanFrame::new(id, frame.data())
}

/// Converts a SocketCAN data frame with a standard identifier to an mprd frame.
pub fn from_socketcan(frame: &socketcan::CanFrame) -> Option<CanFrame> {
    match frame {
        socketcan::CanFrame::Data(d) => match d.id() {
            Id::Standard(id) => CanFrame::new(id.as_raw(), d.data()).ok(),
            Id::Extended(_) => None,
        },
        _ => None,
    }
}

impl CanBus for SocketCanBus {
    async fn send(&self, frame: CanFrame) -> Result<Instant, BusError> {
        let f = to_socketcan(&frame).ok_or_else(|| BusError::Io(format!("frame {frame:?} cannot be sent")))?;
        self.socket.write_frame(f).await.map_err(|e| BusError::Io(e.to_string()))?;
        Ok(Instant::now())
    }

    async fn recv(&mut self) -> Result<TimedFrame, BusError> {
        loop {
            let f = self.socket.read_frame().await.map_err(|e| BusError::Io(e.to_string()))?;
            if let Some(frame) = from_socketcan(&f) {
                return Ok(TimedFrame { frame, at: Instant::now() });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_convert_both_ways() {
        let f = CanFrame::new(0x381, &[1, 2, 3, 4]).expect("valid");
        let s = to_socketcan(&f).expect("converts");
        assert_eq!(from_socketcan(&s), Some(f));
    }

    #[test]
    fn opening_a_missing_interface_is_an_error() {
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime");
        rt.block_on(async {
            match SocketCanBus::open("mprd-no-such-can") {
                Err(BusError::Io(msg)) => assert!(msg.contains("mprd-no-such-can")),
                Err(other) => panic!("unexpected error {other}"),
                Ok(_) => panic!("an interface that does not exist opened"),
            }
        });
    }
}
