//! OMG CDR (XCDR1, little endian) as ROS 2 puts messages on the wire and in bags: a 4-byte
//! encapsulation header (`00 01 00 00`), then every primitive aligned to its size relative to
//! the end of the header; strings are a u32 length (NUL included), the bytes and a NUL;
//! sequences a u32 count and their elements; fixed arrays their elements only.

/// Writes one CDR message into a reusable buffer.
#[derive(Debug, Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

/// The encapsulation header of little-endian plain CDR.
const HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

impl CdrWriter {
    /// A writer with the header written.
    pub fn new() -> Self {
        CdrWriter { buf: HEADER.to_vec() }
    }

    /// Starts the next message in the same buffer.
    pub fn clear(&mut self) {
        self.buf.clear();
        self.buf.extend_from_slice(&HEADER);
    }

    fn align(&mut self, n: usize) {
        let offset = self.buf.len() - HEADER.len();
        let pad = (n - offset % n) % n;
        self.buf.extend(std::iter::repeat_n(0u8, pad));
    }

    /// A `byte` or `uint8`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// An `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float32`.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// A `string`.
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// The length of a sequence that follows.
    pub fn sequence_len(&mut self, n: usize) {
        self.u32(n as u32);
    }

    /// The message.
    pub fn bytes(&self) -> &[u8] {
        &self.buf
    }
}

/// Reads one CDR message (little endian only).
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

/// A message that does not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum CdrError {
    /// Shorter than its header or its fields.
    #[error("CDR message ends at byte {0} in the middle of a field")]
    Short(usize),
    /// Not little-endian plain CDR.
    #[error("CDR encapsulation {0:02x?} is not little-endian CDR (00 01)")]
    Encapsulation([u8; 2]),
}

impl<'a> CdrReader<'a> {
    /// A reader past the encapsulation header of `buf`.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < 4 {
            return Err(CdrError::Short(buf.len()));
        }
        if buf[0..2] != [0x00, 0x01] {
            return Err(CdrError::Encapsulation([buf[0], buf[1]]));
        }
        Ok(CdrReader { buf: &buf[4..], pos: 0 })
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], CdrError> {
        self.pos += (n - self.pos % n) % n;
        let end = self.pos + n;
        let s = self.buf.get(self.pos..end).ok_or(CdrError::Short(self.pos + 4))?;
        self.pos = end;
        Ok(s)
    }

    /// A `float64`.
    pub fn f64(&mut self) -> Result<f64, CdrError> {
        let b = self.take(8)?;
        Ok(f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_counts_from_the_end_of_the_header() {
        let mut w = CdrWriter::new();
        w.string("ab");
        w.f64(1.5);
        // header, u32 3, "ab\0", pad to 8 (offset 7 → 8), f64
        assert_eq!(w.bytes().len(), 4 + 4 + 3 + 1 + 8);
        assert_eq!(&w.bytes()[4..11], &[3, 0, 0, 0, b'a', b'b', 0]);
        let mut r = CdrReader::new(w.bytes()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(r.f64(), Ok(f64::from_le_bytes([3, 0, 0, 0, b'a', b'b', 0, 0])));
        assert_eq!(r.f64(), Ok(1.5));
        assert_eq!(r.f64(), Err(CdrError::Short(20)));
        assert!(matches!(CdrReader::new(&[1, 0, 0, 0]), Err(CdrError::Encapsulation(_))));
    }
}
