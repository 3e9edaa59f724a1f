//! The Elmo binary interpreter over CAN (SPEC §8): SimplIQ commands such as `MO=1` or `QP[4]`
//! as 4- or 8-byte frames on RPDO2 (0x300 + node), answered on TPDO2 (0x280 + node).
//!
//! Bytes 0–1: the two command letters (ASCII); byte 2: array index bits 0–7; byte 3 bits 0–5:
//! index bits 8–13, bit 6: query (request) or error (answer), bit 7: the value is an f32;
//! bytes 4–7: the int32 or f32 value, little endian. A set has DLC 8, a query DLC 4. mprd's
//! convention for answers: a set is answered by its echo, a query by the value, both DLC 8; an
//! error answer has bit 6 set and the Elmo error code (as `EC` would report it) as its value.

use crate::canopen::{RPDO2_BASE, TPDO2_BASE};
use crate::frame::CanFrame;

/// A two-letter command mnemonic such as `*b"MO"`.
pub type Mnemonic = [u8; 2];

/// Motor on/off.
pub const MO: Mnemonic = *b"MO";
/// Main position counter.
pub const PX: Mnemonic = *b"PX";
/// Motion parameters (PT table: [1] first row, [2] last row, [3] cyclic, [4] steps per row).
pub const MP: Mnemonic = *b"MP";
/// Position-table rows.
pub const QP: Mnemonic = *b"QP";
/// PT motion: start row.
pub const PT: Mnemonic = *b"PT";
/// Begin motion.
pub const BG: Mnemonic = *b"BG";
/// Begin at an absolute drive time (µs, 32 bit; the predecessor's "BT").
pub const BT: Mnemonic = *b"BT";
/// Stop motion.
pub const ST: Mnemonic = *b"ST";
/// Unit mode (5 = single-loop position).
pub const UM: Mnemonic = *b"UM";
/// Status register.
pub const SR: Mnemonic = *b"SR";
/// Error code of the last failed command.
pub const EC: Mnemonic = *b"EC";
/// Digital inputs (bit 16 = input 1: the steering light barrier).
pub const IP: Mnemonic = *b"IP";
/// Jog velocity (counts/s).
pub const JV: Mnemonic = *b"JV";
/// Absolute point-to-point target (counts).
pub const PA: Mnemonic = *b"PA";
/// Point-to-point speed (counts/s).
pub const SP: Mnemonic = *b"SP";
/// Drive time (µs, 32 bit). Set: coarse clock preset. `TM[1]` query: the drive time latched at
/// the last SYNC, which the driver compares with its own SYNC time to measure the residual.
pub const TM: Mnemonic = *b"TM";

/// Status register bit: motor on.
pub const SR_MOTOR_ON: i32 = 1 << 4;
/// Status register bit: a motion is in progress.
pub const SR_MOVING: i32 = 1 << 15;
/// Status register bit: a drive fault latched the motor off.
pub const SR_FAULT: i32 = 1 << 6;
/// Digital input bit of the light barrier (input 1).
pub const IP_LIGHT_BARRIER: i32 = 1 << 16;

/// Elmo error code: bad command.
pub const EC_BAD_COMMAND: i32 = 2;
/// Elmo error code: bad index.
pub const EC_BAD_INDEX: i32 = 21;
/// Elmo error code: motor must be off.
pub const EC_MOTOR_ON: i32 = 57;
/// Elmo error code: motor must be on.
pub const EC_MOTOR_OFF: i32 = 58;
/// Elmo error code: value out of range.
pub const EC_RANGE: i32 = 70;

/// A value carried by a command.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    /// 32-bit integer.
    Int(i32),
    /// 32-bit float.
    Float(f32),
}

impl Value {
    /// The value as an integer (floats truncated).
    pub fn as_int(self) -> i32 {
        match self {
            Value::Int(i) => i,
            Value::Float(f) => f as i32,
        }
    }
}

/// A binary interpreter request.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Request {
    /// Command letters.
    pub mnemonic: Mnemonic,
    /// Array index (0 to 16383).
    pub index: u16,
    /// `Some` for a set, `None` for a query.
    pub value: Option<Value>,
}

/// A binary interpreter answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Answer {
    /// Command letters.
    pub mnemonic: Mnemonic,
    /// Array index.
    pub index: u16,
    /// The value, or the error code when `error`.
    pub value: Value,
    /// Whether the drive refused the command.
    pub error: bool,
}

fn header(m: Mnemonic, index: u16, flag: bool, float: bool) -> [u8; 4] {
    let hi = ((index >> 8) as u8 & 0x3F) | if flag { 0x40 } else { 0 } | if float { 0x80 } else { 0 };
    [m[0], m[1], index as u8, hi]
}

fn encode(id: u16, h: [u8; 4], value: Option<Value>) -> CanFrame {
    let bytes = match value {
        None => return CanFrame::from_parts(id, &h),
        Some(Value::Int(i)) => i.to_le_bytes(),
        Some(Value::Float(f)) => f.to_le_bytes(),
    };
    CanFrame::from_parts(id, &[h[0], h[1], h[2], h[3], bytes[0], bytes[1], bytes[2], bytes[3]])
}

impl Request {
    /// A set `MNEMONIC[index] = value`.
    pub fn set(mnemonic: Mnemonic, index: u16, value: Value) -> Self {
        Request { mnemonic, index, value: Some(value) }
    }

    /// A query `MNEMONIC[index]`.
    pub fn query(mnemonic: Mnemonic, index: u16) -> Self {
        Request { mnemonic, index, value: None }
    }

    /// The request frame to `node` (RPDO2).
    pub fn frame(&self, node: u8) -> CanFrame {
        let float = matches!(self.value, Some(Value::Float(_)));
        encode(RPDO2_BASE + node as u16, header(self.mnemonic, self.index, self.value.is_none(), float), self.value)
    }

    /// Decodes a request frame's payload.
    pub fn parse(f: &CanFrame) -> Option<Request> {
        let d = f.data();
        if d.len() != 4 && d.len() != 8 {
            return None;
        }
        let (mnemonic, index, query, float) = parse_header(d);
        if query {
            return Some(Request { mnemonic, index, value: None });
        }
        (d.len() == 8).then(|| Request { mnemonic, index, value: Some(parse_value(d, float)) })
    }
}

impl Answer {
    /// The answer frame from `node` (TPDO2).
    pub fn frame(&self, node: u8) -> CanFrame {
        let float = matches!(self.value, Value::Float(_));
        encode(TPDO2_BASE + node as u16, header(self.mnemonic, self.index, self.error, float), Some(self.value))
    }

    /// Decodes an answer frame's payload.
    pub fn parse(f: &CanFrame) -> Option<Answer> {
        let d = f.data();
        if d.len() != 8 {
            return None;
        }
        let (mnemonic, index, error, float) = parse_header(d);
        Some(Answer { mnemonic, index, value: parse_value(d, float), error })
    }
}

fn parse_header(d: &[u8]) -> (Mnemonic, u16, bool, bool) {
    let index = d[2] as u16 | (((d[3] & 0x3F) as u16) << 8);
    ([d[0], d[1]], index, d[3] & 0x40 != 0, d[3] & 0x80 != 0)
}

fn parse_value(d: &[u8], float: bool) -> Value {
    let raw = [d[4], d[5], d[6], d[7]];
    if float {
        Value::Float(f32::from_le_bytes(raw))
    } else {
        Value::Int(i32::from_le_bytes(raw))
    }
}

/// Text for a mnemonic, for messages.
pub fn mnemonic_text(m: Mnemonic) -> String {
    String::from_utf8_lossy(&m).into_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spec_examples() {
        // AC=150000 → 41 43 00 00 F0 49 02 00
        let f = Request::set(*b"AC", 0, Value::Int(150_000)).frame(1);
        assert_eq!(f.data(), &[0x41, 0x43, 0x00, 0x00, 0xF0, 0x49, 0x02, 0x00]);
        assert_eq!(f.id(), 0x301);
        // CL[1]=1.0 → 43 4C 01 80 00 00 80 3F
        let f = Request::set(*b"CL", 1, Value::Float(1.0)).frame(1);
        assert_eq!(f.data(), &[0x43, 0x4C, 0x01, 0x80, 0x00, 0x00, 0x80, 0x3F]);
    }

    #[test]
    fn queries_are_four_bytes_and_round_trip() {
        let q = Request::query(QP, 300);
        let f = q.frame(7);
        assert_eq!(f.len(), 4);
        assert_eq!(f.data()[3] & 0x40, 0x40);
        assert_eq!(Request::parse(&f), Some(q));
        let s = Request::set(QP, 300, Value::Int(-5));
        assert_eq!(Request::parse(&s.frame(7)), Some(s));
    }

    #[test]
    fn answers_round_trip_with_error_flag() {
        let a = Answer { mnemonic: MO, index: 0, value: Value::Int(EC_MOTOR_OFF), error: true };
        let f = a.frame(9);
        assert_eq!(f.id(), 0x289);
        assert_eq!(Answer::parse(&f), Some(a));
        assert!(Answer::parse(&CanFrame::new(0x289, &[1, 2, 3]).expect("frame")).is_none());
    }
}
