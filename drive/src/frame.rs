//! CAN 2.0A frames (11-bit identifiers, up to 8 data bytes) and their exact length on the wire.
//!
//! A data frame is SOF, 11 identifier bits, RTR, IDE, r0, 4 DLC bits, the data, a 15-bit CRC
//! (the "stuffed region": after five equal bits the transmitter inserts one complementary bit),
//! then CRC delimiter, ACK slot, ACK delimiter, 7 EOF bits and 3 bits of interframe space. So a
//! frame with n data bytes is 47 + 8n bits plus its stuff bits, at most ⌊(34 + 8n − 1) / 4⌋.

use std::fmt;

/// Largest 11-bit identifier.
pub const MAX_STANDARD_ID: u16 = 0x7FF;

/// A classic CAN data frame with an 11-bit identifier.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct CanFrame {
    id: u16,
    len: u8,
    data: [u8; 8],
}

/// A frame that cannot exist on a CAN 2.0A bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum FrameError {
    /// The identifier has more than 11 bits.
    #[error("CAN identifier 0x{0:X} does not fit in 11 bits")]
    Id(u16),
    /// More than 8 data bytes.
    #[error("CAN frame with {0} data bytes (at most 8)")]
    Length(usize),
}

impl CanFrame {
    /// A frame with identifier `id` (COB-ID) and up to 8 bytes of `data`.
    pub fn new(id: u16, data: &[u8]) -> Result<Self, FrameError> {
        if id > MAX_STANDARD_ID {
            return Err(FrameError::Id(id));
        }
        if data.len() > 8 {
            return Err(FrameError::Length(data.len()));
        }
        let mut bytes = [0u8; 8];
        bytes[..data.len()].copy_from_slice(data);
        Ok(CanFrame { id, len: data.len() as u8, data: bytes })
    }

    /// A frame from parts known to be valid: the identifier is masked to 11 bits and the data
    /// cut to 8 bytes. For protocol code whose ids and lengths are constants.
    pub(crate) fn from_parts(id: u16, data: &[u8]) -> Self {
        let n = data.len().min(8);
        let mut bytes = [0u8; 8];
        bytes[..n].copy_from_slice(&data[..n]);
        CanFrame { id: id & MAX_STANDARD_ID, len: n as u8, data: bytes }
    }

    /// The 11-bit identifier.
    pub fn id(&self) -> u16 {
        self.id
    }

    /// The data bytes (0 to 8).
    pub fn data(&self) -> &[u8] {
        &self.data[..self.len as usize]
    }

    /// Number of data bytes (DLC).
    pub fn len(&self) -> usize {
        self.len as usize
    }

    /// Whether the frame carries no data.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Exact number of bits this frame occupies on the bus, stuff bits and interframe space
    /// included.
    pub fn wire_bits(&self) -> u32 {
        let mut bits = BitWriter::default();
        bits.push(false, 1); // SOF (dominant)
        bits.push_value(self.id as u32, 11);
        bits.push(false, 3); // RTR, IDE, r0
        bits.push_value(self.len as u32, 4);
        for &b in self.data() {
            bits.push_value(b as u32, 8);
        }
        let crc = bits.crc15();
        bits.push_value(crc as u32, 15);
        bits.count_stuffed() + 13
    }

    /// The largest number of bits a frame with `len` data bytes can occupy (worst-case stuffing).
    pub fn worst_case_bits(len: usize) -> u32 {
        let n = len.min(8) as u32;
        47 + 8 * n + (34 + 8 * n - 1) / 4
    }
}

impl fmt::Debug for CanFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:03X} [{}]", self.id, self.len)?;
        for b in self.data() {
            write!(f, " {b:02X}")?;
        }
        Ok(())
    }
}

/// The bits of the stuffed region of a frame, before stuffing (at most 34 + 64 bits).
struct BitWriter {
    bits: [bool; 128],
    n: usize,
}

impl Default for BitWriter {
    fn default() -> Self {
        BitWriter { bits: [false; 128], n: 0 }
    }
}

impl BitWriter {
    fn push(&mut self, bit: bool, count: usize) {
        for _ in 0..count {
            self.bits[self.n] = bit;
            self.n += 1;
        }
    }

    fn push_value(&mut self, value: u32, width: usize) {
        for i in (0..width).rev() {
            self.bits[self.n] = (value >> i) & 1 == 1;
            self.n += 1;
        }
    }

    /// CRC-15/CAN (polynomial 0x4599) of the bits so far.
    fn crc15(&self) -> u16 {
        let mut crc: u16 = 0;
        for &bit in &self.bits[..self.n] {
            let next = bit ^ ((crc >> 14) & 1 == 1);
            crc = (crc << 1) & 0x7FFF;
            if next {
                crc ^= 0x4599;
            }
        }
        crc
    }

    /// Number of bits after stuffing.
    fn count_stuffed(&self) -> u32 {
        let mut out = 0u32;
        let mut last = None;
        let mut run = 0;
        for &bit in &self.bits[..self.n] {
            out += 1;
            if Some(bit) == last {
                run += 1;
            } else {
                last = Some(bit);
                run = 1;
            }
            if run == 5 {
                // The stuff bit is the complement and starts a new run.
                out += 1;
                last = Some(!bit);
                run = 1;
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rejects_impossible_frames() {
        assert_eq!(CanFrame::new(0x800, &[]), Err(FrameError::Id(0x800)));
        assert_eq!(CanFrame::new(0x100, &[0; 9]), Err(FrameError::Length(9)));
    }

    #[test]
    fn worst_case_formula() {
        assert_eq!(CanFrame::worst_case_bits(8), 135);
        assert_eq!(CanFrame::worst_case_bits(0), 55);
    }

    #[test]
    fn exact_bits_lie_between_unstuffed_and_worst_case() {
        for len in 0..=8usize {
            for pattern in [0x00u8, 0xFF, 0x55, 0x0F] {
                let data = vec![pattern; len];
                let f = CanFrame::new(0x181, &data).expect("valid");
                let bits = f.wire_bits();
                assert!(bits >= 47 + 8 * len as u32, "{f:?}: {bits}");
                assert!(bits <= CanFrame::worst_case_bits(len), "{f:?}: {bits}");
            }
        }
        // All-zero data stuffs heavily, alternating bits not at all within the data.
        let zeros = CanFrame::new(0x000, &[0; 8]).expect("valid").wire_bits();
        let alternating = CanFrame::new(0x555, &[0x55; 8]).expect("valid").wire_bits();
        assert!(zeros > alternating);
    }

    #[test]
    fn crc_matches_a_known_value() {
        // SOF + id 0x000 + RTR/IDE/r0 + DLC 0: nineteen dominant bits give CRC 0.
        let mut w = BitWriter::default();
        w.push(false, 19);
        assert_eq!(w.crc15(), 0);
        // A single recessive bit gives the polynomial itself.
        let mut w = BitWriter::default();
        w.push(true, 1);
        assert_eq!(w.crc15(), 0x4599);
    }
}
