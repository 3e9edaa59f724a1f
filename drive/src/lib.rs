//! mprd's drive layer: CAN buses (Linux SocketCAN and an in-process virtual bus), the CANopen
//! master side, the Elmo binary interpreter, the wheel-cell driver, simulated Elmo drives and
//! the bus budget, and bus traffic logs in candump format. The only crate that knows CAN frames.

pub mod budget;
pub mod bus;
pub mod can_hub;
pub mod can_log;
pub mod canopen;
pub mod cia402;
pub mod client;
pub mod driver;
pub mod elmo;
pub mod frame;
pub mod heartbeat;
pub mod ledger;
pub mod sim;
#[cfg(target_os = "linux")]
pub mod socketcan_bus;
pub mod socketcand;
pub mod virtual_bus;

pub use bus::{BusError, CanBus, TimedFrame};
pub use frame::CanFrame;
