//! The wire format: every payload is a 2-byte little-endian schema version followed by the
//! postcard encoding of the message. A payload of another version, or one that does not decode,
//! is an error that names the key it came on; receivers log it and drop the sample.
//!
//! Every sample names its encoding: postcard payloads are `application/octet-stream` with the
//! schema `mprd.<Type>.v<version>` ([`encoding`]), JSON (status, the JSON mirror) is
//! `application/json` with the schema `mprd.<Type>`. The JSON Schemas of every type are in
//! `deploy/schemas/<Type>.json` (`mprd-host schemas`).

use serde::de::DeserializeOwned;
use serde::Serialize;

/// Schema version of all mprd messages on the wire.
pub const SCHEMA_VERSION: u16 = 13;

/// A message type on the wire, by the name its samples' encodings carry.
pub trait Message: Serialize + DeserializeOwned {
    /// The type's name, as in `deploy/schemas/<NAME>.json`.
    const NAME: &'static str;
}

macro_rules! messages {
    ($($t:ident),* $(,)?) => {
        $(impl Message for mprd_common::messages::$t {
            const NAME: &'static str = stringify!($t);
        })*
        /// The names of every message type in `mprd_common::messages` on the wire (and
        /// `CellMessage` of the geometry protocol).
        pub const MESSAGE_NAMES: &[&str] = &[$(stringify!($t)),*, "CellMessage"];
    };
}

messages!(
    Command,
    Reply,
    XiWindow,
    RobotState,
    TeleopCommand,
    TeleopLease,
    ClockPing,
    ClockPong,
    ClockReport,
    FormationOdometry,
    PlannedPath,
    FleetDescription,
    Status,
    DriveData,
);

impl Message for mprd_common::geometry::agent::CellMessage {
    const NAME: &'static str = "CellMessage";
}

/// The encoding of postcard samples of `T`: `application/octet-stream;mprd.<Type>.v<version>`.
pub fn encoding<T: Message>() -> zenoh::bytes::Encoding {
    zenoh::bytes::Encoding::APPLICATION_OCTET_STREAM.with_schema(format!("mprd.{}.v{SCHEMA_VERSION}", T::NAME))
}

/// The encoding of JSON samples of `T`: `application/json;mprd.<Type>`.
pub fn json_encoding<T: Message>() -> zenoh::bytes::Encoding {
    zenoh::bytes::Encoding::APPLICATION_JSON.with_schema(format!("mprd.{}", T::NAME))
}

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
        // A version other than this build's (whatever it is) is refused, naming the one found.
        let found = (SCHEMA_VERSION as u8).wrapping_add(1);
        other[0] = found;
        assert!(
            matches!(decode::<(u32, String)>(&other, "mprd/a"), Err(WireError::Version { found: f, .. }) if f == found as u16)
        );
        assert!(matches!(decode::<(u32, String)>(&bytes[..3], "k"), Err(WireError::Decode { .. })));
    }
}
