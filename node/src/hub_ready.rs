//! The line `mprd-can-hub` prints once it serves, and how the programs that start it (launch,
//! the benches, the tests) read the port it serves from that line.

use std::net::SocketAddr;

/// What the line begins with.
pub const READY_PREFIX: &str = "mprd-can-hub: socketcand on ";

/// The line for a hub serving `addr` at `bitrate` bit/s.
pub fn ready_line(addr: SocketAddr, bitrate: u32) -> String {
    format!("{READY_PREFIX}{addr} at {bitrate} bit/s")
}

/// The port in the ready line found in `text` (a line, or a whole log), if any.
pub fn port_of_ready_line(text: &str) -> Option<u16> {
    let addr = text.split(READY_PREFIX).nth(1)?.split_whitespace().next()?;
    addr.parse::<SocketAddr>().ok().map(|a| a.port())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_port_comes_back_out_of_the_line() {
        let line = ready_line("127.0.0.1:29536".parse().expect("addr"), 1_000_000);
        assert_eq!(line, "mprd-can-hub: socketcand on 127.0.0.1:29536 at 1000000 bit/s");
        assert_eq!(port_of_ready_line(&format!("a log\n{line}\nmore")), Some(29536));
        assert_eq!(port_of_ready_line("mprd-can-hub: socketcand on nowhere"), None);
        assert_eq!(port_of_ready_line(""), None);
    }
}
