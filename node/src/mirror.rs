//! The JSON mirror (`--json-mirror`): every topic a node publishes in postcard is then also
//! published as `application/json` under `mprd/<fleet>/json/<suffix>`, so that any Zenoh tool
//! (the Python client, `zenoh-cli`, zenohd's REST plugin) shows readable values. The mirror is
//! published after the postcard sample, from the thread or task that published it, never from
//! the cycle thread; a mirror that cannot keep up drops samples (congestion control `Drop`).

use crate::keys;
use crate::wire::{self, Message};
use std::marker::PhantomData;
use zenoh::Wait;

/// The JSON publisher of one postcard topic, or nothing when the mirror is off.
pub struct JsonMirror<T> {
    publisher: Option<zenoh::pubsub::Publisher<'static>>,
    key: String,
    _type: PhantomData<fn(&T)>,
}

impl<T: Message> JsonMirror<T> {
    /// The mirror of the postcard topic `key` (`mprd/<fleet>/<suffix>`), declared when `on`.
    /// A key outside `mprd/<fleet>/` or a refused declaration leave it off, with a warning.
    pub fn declare(session: &zenoh::Session, key: &str, on: bool) -> Self {
        let off = JsonMirror { publisher: None, key: key.to_string(), _type: PhantomData };
        if !on {
            return off;
        }
        let Some(json_key) = keys::json_mirror(key) else {
            tracing::warn!("{key}: no JSON mirror for a key outside mprd/<fleet>/");
            return off;
        };
        match session
            .declare_publisher(json_key.clone())
            .encoding(wire::json_encoding::<T>())
            .congestion_control(zenoh::qos::CongestionControl::Drop)
            .wait()
        {
            Ok(p) => JsonMirror { publisher: Some(p), key: key.to_string(), _type: PhantomData },
            Err(e) => {
                tracing::warn!("cannot declare the JSON mirror {json_key}: {e}");
                off
            }
        }
    }

    /// Whether the mirror is on.
    pub fn is_on(&self) -> bool {
        self.publisher.is_some()
    }

    /// Publishes `value` as JSON.
    pub fn put(&self, value: &T) {
        let Some(p) = &self.publisher else { return };
        match serde_json::to_vec(value) {
            Ok(json) => {
                let _ = p.put(json).wait();
            }
            Err(e) => tracing::warn!("{}: cannot mirror as JSON: {e}", self.key),
        }
    }

    /// Publishes the postcard payload `bytes` (schema header included) as JSON.
    pub fn put_encoded(&self, bytes: &[u8]) {
        if self.publisher.is_none() {
            return;
        }
        match wire::decode::<T>(bytes, &self.key) {
            Ok(value) => self.put(&value),
            Err(e) => tracing::warn!("cannot mirror: {e}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirror_keys_keep_the_suffix_under_json() {
        assert_eq!(keys::json_mirror("mprd/trio/xi").as_deref(), Some("mprd/trio/json/xi"));
        assert_eq!(keys::json_mirror("mprd/trio/state/front").as_deref(), Some("mprd/trio/json/state/front"));
        assert_eq!(keys::json_mirror("mprd/trio/time/pong/rear").as_deref(), Some("mprd/trio/json/time/pong/rear"));
        assert_eq!(keys::json_mirror("other/trio/xi"), None);
        assert_eq!(keys::json_mirror("mprd/trio"), None);
    }
}
