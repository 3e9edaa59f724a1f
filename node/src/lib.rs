//! mprd's node runtime, shared by `mprd-host`, `mprd-master` and `mprd-slave`: the Zenoh key
//! space, session setup, the wire format (postcard behind a schema version), and the cell agents
//! of SPEC §4 on two transports (in-memory tasks and Zenoh).
//!
//! Together with the three binaries this is the only code that knows key expressions.

pub mod bench;
pub mod cells;
pub mod cli;
pub mod client;
pub mod clock;
pub mod files;
pub mod hub_ready;
pub mod impair;
pub mod keys;
pub mod mirror;
pub mod quiet;
pub mod realtime;
pub mod robot;
pub mod runtime;
pub mod secure;
pub mod session;
pub mod stall;
pub mod wheel_faults;
pub mod wire;
