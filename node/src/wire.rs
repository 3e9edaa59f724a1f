//! The wire format: every payload is a 2-byte little-endian schema version followed by the
//! postcard encoding of the message. A payload of another version, or one that does not decode,
//! is an error that names the key it came on; receivers log it and drop the sample.

use serde::de::DeserializeOwned;
use serde::Serialize;

/// Schema version of all mprd messages on the wire.
pub const SCHEMA_VERSION: u16 = 4;

/// A payload that cannot be used.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum WireError {
    /// Shorter than the version header.
    #[error("{key}: payload of {len} bytes has no schema version")]
    Short {
        /// Key expression of the sample.
        key: String,
        /// Payload length.
        len: usize,
    },
    /// Another schema version.
    #[error("{key}: schema version {found}, this node speaks {SCHEMA_VERSION}")]
    Version {
        /// Key expression of the sample.
        key: String,
        /// The version found.
        found: u16,
    },
    /// The body does not decode as the expected message.
    #[error("{key}: undecodable payload: {reason}")]
    Decode {
        /// Key expression of the sample.
        key: String,
        /// postcard's reason.
        reason: String,
    },
    /// The message could not be encoded.
    #[error("cannot encode message: {0}")]
    Encode(String),
}

/// Encodes `message` with the schema version header.
pub fn encode<T: Serialize>(message: &T) -> Result<Vec<u8>, WireError> {
    let mut out = SCHEMA_VERSION.to_le_bytes().to_vec();
    let body = postcard::to_stdvec(message).map_err(|e| WireError::Encode(e.to_string()))?;
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decodes a payload received on `key`.
pub fn decode<T: DeserializeOwned>(bytes: &[u8], key: &str) -> Result<T, WireError> {
    if bytes.len() < 2 {
        return Err(WireError::Short { key: key.to_string(), len: bytes.len() });
    }
    let found = u16::from_le_bytes([bytes[0], bytes[1]]);
    if found != SCHEMA_VERSION {
        return Err(WireError::Version { key: key.to_string(), found });
    }
    postcard::from_bytes(&bytes[2..]).map_err(|e| WireError::Decode { key: key.to_string(), reason: e.to_string() })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_refusals() {
        let bytes = encode(&(7u32, "x".to_string())).expect("encodes");
        assert_eq!(decode::<(u32, String)>(&bytes, "k"), Ok((7, "x".into())));
        assert!(matches!(decode::<u32>(&[1], "k"), Err(WireError::Short { .. })));
        let mut other = bytes.clone();
        other[0] = 9;
        assert!(matches!(decode::<(u32, String)>(&other, "mprd/a"), Err(WireError::Version { found: 9, .. })));
        assert!(matches!(decode::<(u32, String)>(&bytes[..3], "k"), Err(WireError::Decode { .. })));
    }
}
