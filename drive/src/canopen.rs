//! CANopen, as far as mprd uses it (SPEC §8): COB-IDs, NMT, expedited SDO, SYNC, the Elmo time
//! stamp on 0x100, EMCY and heartbeat. Pure encoding and decoding; the one source of truth for
//! every COB-ID and object index used by the drive layer.

use crate::frame::CanFrame;

/// NMT command COB-ID.
pub const NMT: u16 = 0x000;
/// SYNC COB-ID (no data).
pub const SYNC: u16 = 0x080;
/// Time stamp COB-ID: the master's µs time of the last SYNC (32 bit, little endian).
pub const TIME_STAMP: u16 = 0x100;
/// EMCY base (0x080 + node).
pub const EMCY_BASE: u16 = 0x080;
/// TPDO1 base (0x180 + node): position actual value, PT head and tail pointers.
pub const TPDO1_BASE: u16 = 0x180;
/// TPDO2 base (0x280 + node): Elmo binary interpreter answers.
pub const TPDO2_BASE: u16 = 0x280;
/// RPDO2 base (0x300 + node): Elmo binary interpreter requests.
pub const RPDO2_BASE: u16 = 0x300;
/// SDO server-to-client base (0x580 + node).
pub const SDO_TX_BASE: u16 = 0x580;
/// SDO client-to-server base (0x600 + node).
pub const SDO_RX_BASE: u16 = 0x600;
/// Heartbeat base (0x700 + node).
pub const HEARTBEAT_BASE: u16 = 0x700;

/// TPDO1 mapping object.
pub const TPDO1_MAPPING: u16 = 0x1A00;
/// TPDO1 communication parameters.
pub const TPDO1_COMM: u16 = 0x1800;
/// Heartbeat producer time (ms).
pub const HEARTBEAT_TIME: u16 = 0x1017;
/// Consumer heartbeat time (0x1016): sub 1 holds the monitored node (bits 16–23) and its
/// heartbeat time in ms (bits 0–15); 0 switches monitoring off.
pub const HEARTBEAT_CONSUMER: u16 = 0x1016;
/// Identity object (0x1018): vendor id, product code, revision, serial number.
pub const IDENTITY: u16 = 0x1018;
/// EMCY code of a missed heartbeat ("life guard error or heartbeat error", CiA 301).
pub const EMCY_HEARTBEAT: u16 = 0x8130;
/// The CANopen node id of the node that drives the bus (mprd's master or slave), for its own
/// heartbeat: the highest id, which no drive of a model may use.
pub const CONTROLLER_NODE: u8 = 127;
/// Mapping entry: position actual value 0x6064, 32 bit.
pub const MAP_POSITION_ACTUAL: u32 = 0x6064_0020;
/// Mapping entry: PT head pointer 0x2F11, 16 bit.
pub const MAP_PT_HEAD: u32 = 0x2F11_0010;
/// Mapping entry: PT tail pointer 0x2F12, 16 bit.
pub const MAP_PT_TAIL: u32 = 0x2F12_0010;

/// The SDO writes that remap TPDO1 to (position, PT head, PT tail), sent on every SYNC
/// (SPEC §8), in order: (index, subindex, value, size in bytes).
pub const TPDO1_REMAP: [(u16, u8, u32, u8); 6] = [
    (TPDO1_MAPPING, 0, 0, 1),
    (TPDO1_MAPPING, 1, MAP_POSITION_ACTUAL, 4),
    (TPDO1_MAPPING, 2, MAP_PT_HEAD, 4),
    (TPDO1_MAPPING, 3, MAP_PT_TAIL, 4),
    (TPDO1_COMM, 2, 1, 1),
    (TPDO1_MAPPING, 0, 3, 1),
];

/// NMT commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtCommand {
    /// Start remote node (to operational).
    Start = 0x01,
    /// Stop remote node.
    Stop = 0x02,
    /// Enter pre-operational.
    PreOperational = 0x80,
    /// Reset node.
    ResetNode = 0x81,
    /// Reset communication.
    ResetCommunication = 0x82,
}

impl NmtCommand {
    /// Decodes a command specifier.
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b {
            0x01 => NmtCommand::Start,
            0x02 => NmtCommand::Stop,
            0x80 => NmtCommand::PreOperational,
            0x81 => NmtCommand::ResetNode,
            0x82 => NmtCommand::ResetCommunication,
            _ => return None,
        })
    }
}

/// NMT state of a node, as its heartbeat reports it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NmtState {
    /// Boot-up message.
    BootUp,
    /// Stopped.
    Stopped,
    /// Operational: PDOs run.
    Operational,
    /// Pre-operational: only SDO and NMT.
    PreOperational,
}

impl NmtState {
    /// Heartbeat byte of the state.
    pub fn byte(self) -> u8 {
        match self {
            NmtState::BootUp => 0x00,
            NmtState::Stopped => 0x04,
            NmtState::Operational => 0x05,
            NmtState::PreOperational => 0x7F,
        }
    }

    /// State from a heartbeat byte.
    pub fn from_byte(b: u8) -> Option<Self> {
        Some(match b & 0x7F {
            0x00 => NmtState::BootUp,
            0x04 => NmtState::Stopped,
            0x05 => NmtState::Operational,
            0x7F => NmtState::PreOperational,
            _ => return None,
        })
    }
}

fn frame(id: u16, data: &[u8]) -> CanFrame {
    // Every frame built here has a constant-based id (node ids are 1..127) and at most 8 bytes.
    CanFrame::from_parts(id, data)
}

/// The NMT frame for `command` to `node` (0 = all nodes).
pub fn nmt(command: NmtCommand, node: u8) -> CanFrame {
    frame(NMT, &[command as u8, node])
}

/// The SYNC frame.
pub fn sync() -> CanFrame {
    frame(SYNC, &[])
}

/// The time stamp frame: `micros` is the master's 32-bit µs time of the last SYNC.
pub fn time_stamp(micros: u32) -> CanFrame {
    frame(TIME_STAMP, &micros.to_le_bytes())
}

/// Decodes a time stamp frame.
pub fn parse_time_stamp(f: &CanFrame) -> Option<u32> {
    let d = f.data();
    (f.id() == TIME_STAMP && d.len() >= 4).then(|| u32::from_le_bytes([d[0], d[1], d[2], d[3]]))
}

/// The 0x1016 sub-index value that makes a drive consume `node`'s heartbeat with consumer time
/// `ms` (1 to 65 535 ms; 0 switches monitoring off).
pub fn heartbeat_consumer_entry(node: u8, ms: u16) -> u32 {
    (node as u32) << 16 | ms as u32
}

/// The monitored node and consumer time (ms) of a 0x1016 sub-index value; `None` where
/// monitoring is off (node 0 or above 127, or time 0).
pub fn parse_heartbeat_consumer_entry(value: u32) -> Option<(u8, u16)> {
    let node = (value >> 16) as u8;
    let ms = value as u16;
    (value >> 24 == 0 && (1..=127).contains(&node) && ms > 0).then_some((node, ms))
}

/// Wrap-safe difference a − b of two 32-bit µs time stamps (valid while |a − b| < 35.8 min).
pub fn wrapping_diff_us(a: u32, b: u32) -> i32 {
    a.wrapping_sub(b) as i32
}

/// SDO abort code: timeout.
pub const ABORT_TIMEOUT: u32 = 0x0504_0000;
/// SDO abort code: unknown command specifier.
pub const ABORT_COMMAND: u32 = 0x0504_0001;
/// SDO abort code: object does not exist.
pub const ABORT_NO_OBJECT: u32 = 0x0602_0000;
/// SDO abort code: subindex does not exist.
pub const ABORT_NO_SUBINDEX: u32 = 0x0609_0011;
/// SDO abort code: attempt to write a read-only object.
pub const ABORT_READ_ONLY: u32 = 0x0601_0002;
/// SDO abort code: value range exceeded.
pub const ABORT_RANGE: u32 = 0x0609_0030;

/// Text of an SDO abort code.
pub fn abort_text(code: u32) -> &'static str {
    match code {
        ABORT_TIMEOUT => "SDO protocol timed out",
        ABORT_COMMAND => "command specifier not valid",
        ABORT_NO_OBJECT => "object does not exist",
        ABORT_NO_SUBINDEX => "subindex does not exist",
        ABORT_RANGE => "value range exceeded",
        ABORT_READ_ONLY => "attempt to write a read-only object",
        0x0800_0000 => "general error",
        _ => "unknown abort code",
    }
}

/// An expedited SDO download (write) request of `size` (1 to 4) bytes of `value`.
pub fn sdo_download(node: u8, index: u16, sub: u8, value: u32, size: u8) -> CanFrame {
    let size = size.clamp(1, 4);
    let cs = 0x23 | ((4 - size) << 2);
    let [i0, i1] = index.to_le_bytes();
    let v = value.to_le_bytes();
    frame(SDO_RX_BASE + node as u16, &[cs, i0, i1, sub, v[0], v[1], v[2], v[3]])
}

/// An SDO upload (read) request.
pub fn sdo_upload(node: u8, index: u16, sub: u8) -> CanFrame {
    let [i0, i1] = index.to_le_bytes();
    frame(SDO_RX_BASE + node as u16, &[0x40, i0, i1, sub, 0, 0, 0, 0])
}

/// A decoded SDO request (what a server receives).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoRequest {
    /// Expedited write.
    Download {
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// Value.
        value: u32,
    },
    /// Read.
    Upload {
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
    },
}

/// Decodes an SDO request; `Err(abort code)` for anything but expedited download and upload.
pub fn parse_sdo_request(f: &CanFrame) -> Result<SdoRequest, (u16, u8, u32)> {
    let d = f.data();
    if d.len() < 8 {
        return Err((0, 0, ABORT_COMMAND));
    }
    let index = u16::from_le_bytes([d[1], d[2]]);
    let sub = d[3];
    match d[0] {
        cs if cs & 0xE3 == 0x23 => {
            let size = 4 - ((cs >> 2) & 3) as usize;
            let mut v = [0u8; 4];
            v[..size].copy_from_slice(&d[4..4 + size]);
            Ok(SdoRequest::Download { index, sub, value: u32::from_le_bytes(v) })
        }
        0x40 => Ok(SdoRequest::Upload { index, sub }),
        _ => Err((index, sub, ABORT_COMMAND)),
    }
}

/// A server's reply to a download.
pub fn sdo_download_ok(node: u8, index: u16, sub: u8) -> CanFrame {
    let [i0, i1] = index.to_le_bytes();
    frame(SDO_TX_BASE + node as u16, &[0x60, i0, i1, sub, 0, 0, 0, 0])
}

/// A server's reply to an upload with a 4-byte value.
pub fn sdo_upload_ok(node: u8, index: u16, sub: u8, value: u32) -> CanFrame {
    let [i0, i1] = index.to_le_bytes();
    let v = value.to_le_bytes();
    frame(SDO_TX_BASE + node as u16, &[0x43, i0, i1, sub, v[0], v[1], v[2], v[3]])
}

/// A server's reply to an upload with `size` (1 to 4) bytes of `value` (size indicated).
pub fn sdo_upload_sized(node: u8, index: u16, sub: u8, value: u32, size: u8) -> CanFrame {
    let size = size.clamp(1, 4);
    let [i0, i1] = index.to_le_bytes();
    let v = value.to_le_bytes();
    frame(SDO_TX_BASE + node as u16, &[0x43 | ((4 - size) << 2), i0, i1, sub, v[0], v[1], v[2], v[3]])
}

/// An SDO abort.
pub fn sdo_abort(node: u8, index: u16, sub: u8, code: u32) -> CanFrame {
    let [i0, i1] = index.to_le_bytes();
    let c = code.to_le_bytes();
    frame(SDO_TX_BASE + node as u16, &[0x80, i0, i1, sub, c[0], c[1], c[2], c[3]])
}

/// A decoded SDO response (what a client receives).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SdoResponse {
    /// The download was accepted.
    DownloadOk {
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
    },
    /// The uploaded value.
    UploadOk {
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// Value.
        value: u32,
    },
    /// The server aborted.
    Abort {
        /// Object index.
        index: u16,
        /// Subindex.
        sub: u8,
        /// Abort code.
        code: u32,
    },
}

/// Decodes an SDO response; `None` for malformed frames.
pub fn parse_sdo_response(f: &CanFrame) -> Option<SdoResponse> {
    let d = f.data();
    if d.len() < 8 {
        return None;
    }
    let index = u16::from_le_bytes([d[1], d[2]]);
    let sub = d[3];
    let value = u32::from_le_bytes([d[4], d[5], d[6], d[7]]);
    match d[0] {
        0x60 => Some(SdoResponse::DownloadOk { index, sub }),
        cs if cs & 0xE3 == 0x43 || cs == 0x42 => {
            let size = if cs & 1 == 1 { 4 - ((cs >> 2) & 3) as usize } else { 4 };
            let mask = if size >= 4 { u32::MAX } else { (1u32 << (8 * size)) - 1 };
            Some(SdoResponse::UploadOk { index, sub, value: value & mask })
        }
        0x80 => Some(SdoResponse::Abort { index, sub, code: value }),
        _ => None,
    }
}

/// An emergency message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Emergency {
    /// Emergency error code (0x0000 = error reset).
    pub code: u16,
    /// Error register (object 0x1001).
    pub register: u8,
    /// Manufacturer-specific bytes.
    pub vendor: [u8; 5],
}

/// The EMCY frame of `node`.
pub fn emergency(node: u8, e: &Emergency) -> CanFrame {
    let [c0, c1] = e.code.to_le_bytes();
    let v = e.vendor;
    frame(EMCY_BASE + node as u16, &[c0, c1, e.register, v[0], v[1], v[2], v[3], v[4]])
}

/// Decodes an EMCY frame.
pub fn parse_emergency(f: &CanFrame) -> Option<Emergency> {
    let d = f.data();
    (d.len() == 8).then(|| Emergency {
        code: u16::from_le_bytes([d[0], d[1]]),
        register: d[2],
        vendor: [d[3], d[4], d[5], d[6], d[7]],
    })
}

/// The heartbeat frame of `node` in `state`.
pub fn heartbeat(node: u8, state: NmtState) -> CanFrame {
    frame(HEARTBEAT_BASE + node as u16, &[state.byte()])
}

/// TPDO1 contents after the SPEC §8 remap (an Elmo PT axis), or after the CiA 402 CSP one
/// ([`crate::cia402`]: statusword and position; no table pointers).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Tpdo1 {
    /// Position actual value (counts).
    pub position: i32,
    /// PT head pointer: the table row the drive reads next (0 for a CSP drive).
    pub head: u16,
    /// PT tail pointer: the table row after the last one written (0 for a CSP drive).
    pub tail: u16,
    /// Statusword (CSP drive; 0 for an Elmo PT axis).
    pub statusword: u16,
}

/// Which TPDO1 mapping a node's frames carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Tpdo1Layout {
    /// Position, PT head and tail pointers (SPEC §8, 8 bytes).
    #[default]
    ElmoPt,
    /// Statusword and position (CiA 402 CSP, 6 bytes).
    Cia402,
}

/// The TPDO1 frame of `node`.
pub fn tpdo1(node: u8, t: &Tpdo1) -> CanFrame {
    let p = t.position.to_le_bytes();
    let h = t.head.to_le_bytes();
    let tl = t.tail.to_le_bytes();
    frame(TPDO1_BASE + node as u16, &[p[0], p[1], p[2], p[3], h[0], h[1], tl[0], tl[1]])
}

/// Decodes a TPDO1 frame of an Elmo PT axis.
pub fn parse_tpdo1(f: &CanFrame) -> Option<Tpdo1> {
    let d = f.data();
    (d.len() == 8).then(|| Tpdo1 {
        position: i32::from_le_bytes([d[0], d[1], d[2], d[3]]),
        head: u16::from_le_bytes([d[4], d[5]]),
        tail: u16::from_le_bytes([d[6], d[7]]),
        statusword: 0,
    })
}

/// Decodes a TPDO1 frame in `layout`.
pub fn parse_tpdo1_as(f: &CanFrame, layout: Tpdo1Layout) -> Option<Tpdo1> {
    match layout {
        Tpdo1Layout::ElmoPt => parse_tpdo1(f),
        Tpdo1Layout::Cia402 => {
            crate::cia402::parse_tpdo1(f).map(|(statusword, position)| Tpdo1 { position, head: 0, tail: 0, statusword })
        }
    }
}

/// What kind of message a COB-ID carries, and for which node.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CobKind {
    /// NMT command.
    Nmt,
    /// SYNC.
    Sync,
    /// Time stamp.
    TimeStamp,
    /// EMCY of a node.
    Emergency(u8),
    /// TPDO1 of a node.
    Tpdo1(u8),
    /// Binary interpreter answer of a node.
    Tpdo2(u8),
    /// RPDO1 to a node (a CSP drive's controlword and target).
    Rpdo1(u8),
    /// Binary interpreter request to a node.
    Rpdo2(u8),
    /// SDO response of a node.
    SdoTx(u8),
    /// SDO request to a node.
    SdoRx(u8),
    /// Heartbeat of a node.
    Heartbeat(u8),
    /// Anything else.
    Other,
}

/// Classifies a COB-ID.
pub fn classify(id: u16) -> CobKind {
    let node = |base: u16| (id - base) as u8;
    match id {
        NMT => CobKind::Nmt,
        SYNC => CobKind::Sync,
        TIME_STAMP => CobKind::TimeStamp,
        0x081..=0x0FF => CobKind::Emergency(node(EMCY_BASE)),
        0x181..=0x1FF => CobKind::Tpdo1(node(TPDO1_BASE)),
        0x201..=0x27F => CobKind::Rpdo1(node(crate::cia402::RPDO1_BASE)),
        0x281..=0x2FF => CobKind::Tpdo2(node(TPDO2_BASE)),
        0x301..=0x37F => CobKind::Rpdo2(node(RPDO2_BASE)),
        0x581..=0x5FF => CobKind::SdoTx(node(SDO_TX_BASE)),
        0x601..=0x67F => CobKind::SdoRx(node(SDO_RX_BASE)),
        0x701..=0x77F => CobKind::Heartbeat(node(HEARTBEAT_BASE)),
        _ => CobKind::Other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sized_uploads_carry_only_their_bytes() {
        let f = sdo_upload_sized(3, 0x1017, 0, 0xABCD_0014, 2);
        assert_eq!(f.data()[0], 0x4B);
        assert_eq!(parse_sdo_response(&f), Some(SdoResponse::UploadOk { index: 0x1017, sub: 0, value: 0x14 }));
        assert_eq!(sdo_upload_sized(3, 0x1000, 0, 7, 4).data()[0], 0x43);
        assert_eq!(sdo_upload_sized(3, 0x1A00, 0, 3, 1).data()[0], 0x4F);
    }

    #[test]
    fn heartbeat_consumer_entries_round_trip_and_off_is_none() {
        let v = heartbeat_consumer_entry(CONTROLLER_NODE, 60);
        assert_eq!(v, 0x007F_003C);
        assert_eq!(parse_heartbeat_consumer_entry(v), Some((127, 60)));
        assert_eq!(parse_heartbeat_consumer_entry(0), None);
        assert_eq!(parse_heartbeat_consumer_entry(heartbeat_consumer_entry(5, 0)), None);
        assert_eq!(parse_heartbeat_consumer_entry(0x0100_0000 | 60), None, "reserved bits set");
    }

    #[test]
    fn sdo_round_trips() {
        let f = sdo_download(5, 0x1A00, 1, MAP_POSITION_ACTUAL, 4);
        assert_eq!(f.id(), 0x605);
        assert_eq!(f.data(), &[0x23, 0x00, 0x1A, 0x01, 0x20, 0x00, 0x64, 0x60]);
        assert_eq!(
            parse_sdo_request(&f),
            Ok(SdoRequest::Download { index: 0x1A00, sub: 1, value: MAP_POSITION_ACTUAL })
        );
        let one = sdo_download(5, 0x1800, 2, 1, 1);
        assert_eq!(one.data()[0], 0x2F);
        assert_eq!(parse_sdo_request(&one), Ok(SdoRequest::Download { index: 0x1800, sub: 2, value: 1 }));
        assert_eq!(
            parse_sdo_response(&sdo_upload_ok(5, 0x1017, 0, 100)),
            Some(SdoResponse::UploadOk { index: 0x1017, sub: 0, value: 100 })
        );
        assert_eq!(
            parse_sdo_response(&sdo_abort(5, 0x2000, 0, ABORT_NO_OBJECT)),
            Some(SdoResponse::Abort { index: 0x2000, sub: 0, code: ABORT_NO_OBJECT })
        );
    }

    #[test]
    fn nmt_and_classification() {
        assert_eq!(nmt(NmtCommand::Start, 0).data(), &[0x01, 0x00]);
        assert_eq!(classify(0x185), CobKind::Tpdo1(5));
        assert_eq!(classify(0x285), CobKind::Tpdo2(5));
        assert_eq!(classify(0x085), CobKind::Emergency(5));
        assert_eq!(classify(0x080), CobKind::Sync);
        assert_eq!(classify(0x705), CobKind::Heartbeat(5));
    }

    #[test]
    fn time_stamps_are_wrap_safe() {
        assert_eq!(wrapping_diff_us(5, u32::MAX - 4), 10);
        assert_eq!(wrapping_diff_us(u32::MAX - 4, 5), -10);
        assert_eq!(parse_time_stamp(&time_stamp(0xDEAD_BEEF)), Some(0xDEAD_BEEF));
    }

    #[test]
    fn tpdo1_and_emcy_round_trip() {
        let t = Tpdo1 { position: -123_456, head: 4, tail: 7, statusword: 0 };
        assert_eq!(parse_tpdo1(&tpdo1(3, &t)), Some(t));
        let e = Emergency { code: 0x8611, register: 0x81, vendor: [1, 2, 3, 4, 5] };
        assert_eq!(parse_emergency(&emergency(3, &e)), Some(e));
    }
}
