//! The teleop lease: one operator at a time drives a teleoperated formation.
//!
//! Inputs arrive on `mprd/<fleet>/teleop/<operator>`; on a secured fleet only that operator's
//! certificate may put there, so the key names the sender. The lease is held by one operator's
//! session (one `mprd-host teleop` run). Anyone else's input is refused until the holder
//! releases it (an input with `end`), until it expires (no input for the teleop timeout), or
//! when the input asks to take it over (`take_over`), which the holder is told at once. Every
//! change is a [`LeaseNote`] for the record and for the lease topic.
//!
//! This runs on the cycle thread: names are fixed buffers, nothing allocates.

use crate::keys;
use mprd_common::messages::{LeaseChange, LeaseHolder, TeleopCommand};
use std::time::{Duration, Instant};

/// An operator's name in a fixed buffer (a key chunk of at most [`keys::MAX_NAME`] bytes), so
/// that inputs pass to the cycle thread without allocating.
#[derive(Clone, Copy, PartialEq, Eq)]
pub struct OperatorName {
    len: u8,
    bytes: [u8; keys::MAX_NAME],
}

impl OperatorName {
    /// The name `name`, if it is a valid operator name ([`keys::check_name`]).
    pub fn new(name: &str) -> Option<OperatorName> {
        keys::check_name("operator name", name).ok()?;
        let mut bytes = [0u8; keys::MAX_NAME];
        bytes[..name.len()].copy_from_slice(name.as_bytes());
        Some(OperatorName { len: name.len() as u8, bytes })
    }

    /// The name as text.
    pub fn as_str(&self) -> &str {
        // Only ever built from a checked ASCII name.
        std::str::from_utf8(&self.bytes[..self.len as usize]).unwrap_or("?")
    }
}

impl std::fmt::Debug for OperatorName {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:?}", self.as_str())
    }
}

/// Who holds (or asks for) the lease: an operator and its session id.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Holder {
    /// The operator (from the input's key).
    pub operator: OperatorName,
    /// The operator's session (from the input).
    pub session: u64,
}

impl Holder {
    /// As it goes on the wire.
    pub fn to_message(self) -> LeaseHolder {
        LeaseHolder { operator: self.operator.as_str().to_string(), session: self.session }
    }
}

/// A change of the lease, to be recorded and published.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LeaseNote {
    /// `holder` took a free lease.
    Acquired(Holder),
    /// `holder` took it over from `from`.
    TakenOver {
        /// The new holder.
        holder: Holder,
        /// The previous one.
        from: Holder,
    },
    /// `from` released it (its input ended the drive).
    Released {
        /// The previous holder.
        from: Holder,
    },
    /// `from` sent nothing for the timeout.
    Expired {
        /// The previous holder.
        from: Holder,
    },
    /// `by`'s input was refused while `holder` holds the lease (noted once per asker).
    Refused {
        /// The holder.
        holder: Holder,
        /// The refused operator.
        by: Holder,
    },
}

impl LeaseNote {
    /// The holder after this change.
    pub fn holder(&self) -> Option<Holder> {
        match *self {
            LeaseNote::Acquired(h) | LeaseNote::TakenOver { holder: h, .. } | LeaseNote::Refused { holder: h, .. } => {
                Some(h)
            }
            LeaseNote::Released { .. } | LeaseNote::Expired { .. } => None,
        }
    }

    /// The change as it goes on the wire.
    pub fn change(&self) -> LeaseChange {
        match *self {
            LeaseNote::Acquired(_) => LeaseChange::Acquired,
            LeaseNote::TakenOver { from, .. } => LeaseChange::TakenOver { from: from.to_message() },
            LeaseNote::Released { from } => LeaseChange::Released { from: from.to_message() },
            LeaseNote::Expired { from } => LeaseChange::Expired { from: from.to_message() },
            LeaseNote::Refused { by, .. } => LeaseChange::Refused { by: by.to_message() },
        }
    }

    /// The change in words, naming every operator involved (for the record).
    pub fn describe(&self) -> String {
        let who = |h: Holder| format!("operator '{}' (session {:016x})", h.operator.as_str(), h.session);
        match *self {
            LeaseNote::Acquired(h) => format!("teleop lease: {} took it", who(h)),
            LeaseNote::TakenOver { holder, from } => {
                format!("teleop lease: {} took it over from {}", who(holder), who(from))
            }
            LeaseNote::Released { from } => format!("teleop lease: {} released it", who(from)),
            LeaseNote::Expired { from } => {
                format!("teleop lease: {} sent nothing for the timeout; it expired", who(from))
            }
            LeaseNote::Refused { holder, by } => {
                format!("teleop lease: input of {} refused, {} holds it", who(by), who(holder))
            }
        }
    }
}

/// The lease and the holder's newest input.
#[derive(Debug, Clone, Copy, Default)]
pub struct Lease {
    /// The holder, its newest input and when it arrived.
    newest: Option<(Holder, TeleopCommand, Instant)>,
    /// The holder's lease ended (released or expired) but nobody took it yet.
    vacant: bool,
    /// The last asker whose refusal was noted (each is noted once until the lease changes).
    refused: Option<Holder>,
}

impl Lease {
    /// Offers `c` from `from`, arrived at `now`: whether it is now the input that drives, and
    /// the change of the lease it made, if any. Non-finite twists are refused unnoted.
    pub fn offer(
        &mut self,
        from: Holder,
        c: TeleopCommand,
        now: Instant,
        timeout: Duration,
    ) -> (bool, Option<LeaseNote>) {
        if !c.xi.iter().all(|v| v.is_finite()) {
            return (false, None);
        }
        let (take, note) = match self.newest {
            None => (true, Some(LeaseNote::Acquired(from))),
            Some((holder, old, _)) if holder == from => {
                // Sequence numbers count within the session; a released lease is free for all,
                // its releaser included (with a new session).
                let newer = c.seq > old.seq && !old.end;
                let note = (newer && c.end).then_some(LeaseNote::Released { from });
                (newer, note)
            }
            Some((holder, old, at)) => {
                let free = self.vacant || old.end || now.saturating_duration_since(at) > timeout;
                if free {
                    (true, Some(LeaseNote::Acquired(from)))
                } else if c.take_over {
                    (true, Some(LeaseNote::TakenOver { holder: from, from: holder }))
                } else if self.refused != Some(from) {
                    self.refused = Some(from);
                    (false, Some(LeaseNote::Refused { holder, by: from }))
                } else {
                    (false, None)
                }
            }
        };
        if take {
            if self.newest.is_none_or(|(h, _, _)| h != from) {
                self.refused = None;
            }
            self.newest = Some((from, c, now));
            self.vacant = false;
        }
        (take, note)
    }

    /// The wanted ξ_m at `now` (zero once the holder's input is older than `timeout` or ended),
    /// whether the holder ended the drive, and the lease's expiry when it happens now (noted
    /// once).
    pub fn wanted(&mut self, now: Instant, timeout: Duration) -> ([f64; 3], bool, Option<LeaseNote>) {
        match self.newest {
            Some((_, c, at)) if !c.end && now.saturating_duration_since(at) <= timeout => (c.xi, false, None),
            Some((h, c, _)) => {
                let expired = !c.end && !self.vacant;
                self.vacant = true;
                ([0.0; 3], c.end, expired.then_some(LeaseNote::Expired { from: h }))
            }
            None => ([0.0; 3], false, None),
        }
    }

    /// The holder, if the lease is held.
    pub fn holder(&self) -> Option<Holder> {
        self.newest.filter(|(_, c, _)| !c.end && !self.vacant).map(|(h, _, _)| h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn op(name: &str, session: u64) -> Holder {
        Holder { operator: OperatorName::new(name).unwrap_or_else(|| panic!("{name}")), session }
    }

    fn input(seq: u64, vx: f64) -> TeleopCommand {
        TeleopCommand { session: 0, seq, sent_us: 0.0, xi: [vx, 0.0, 0.0], end: false, take_over: false }
    }

    #[test]
    fn names_are_checked_and_kept_without_allocating() {
        assert_eq!(OperatorName::new("alice").map(|n| n.as_str().to_string()), Some("alice".into()));
        assert!(OperatorName::new("a/b").is_none() && OperatorName::new("*").is_none());
        assert!(OperatorName::new(&"x".repeat(keys::MAX_NAME)).is_some());
        assert!(OperatorName::new(&"x".repeat(keys::MAX_NAME + 1)).is_none());
    }

    #[test]
    fn one_operator_holds_the_lease_and_a_huge_sequence_number_takes_nothing() {
        let (t0, timeout) = (Instant::now(), Duration::from_millis(500));
        let ms = |m| t0 + Duration::from_millis(m);
        let (alice, bob) = (op("alice", 1), op("bob", 1));
        let mut l = Lease::default();
        assert_eq!(l.offer(alice, input(1, 0.2), ms(0), timeout), (true, Some(LeaseNote::Acquired(alice))));
        // Bob, with alice's session id and sequence 2^64 − 1: refused, noted once.
        let hostile = input(u64::MAX, -0.3);
        assert_eq!(
            l.offer(op("bob", 1), hostile, ms(10), timeout),
            (false, Some(LeaseNote::Refused { holder: alice, by: bob }))
        );
        assert_eq!(l.offer(bob, hostile, ms(20), timeout), (false, None), "noted once");
        // Alice drives on, and her end is heard.
        assert_eq!(l.offer(alice, input(2, 0.2), ms(30), timeout), (true, None));
        assert_eq!(l.wanted(ms(40), timeout).0, [0.2, 0.0, 0.0]);
        let mut end = input(3, 0.0);
        end.end = true;
        assert_eq!(l.offer(alice, end, ms(50), timeout), (true, Some(LeaseNote::Released { from: alice })));
        assert_eq!(l.wanted(ms(60), timeout), ([0.0; 3], true, None));
        assert_eq!(l.holder(), None);
    }

    #[test]
    fn take_over_is_noted_with_both_names_and_expiry_frees_the_lease() {
        let (t0, timeout) = (Instant::now(), Duration::from_millis(500));
        let ms = |m| t0 + Duration::from_millis(m);
        let (alice, bob, carol) = (op("alice", 7), op("bob", 9), op("carol", 3));
        let mut l = Lease::default();
        l.offer(alice, input(1, 0.2), ms(0), timeout);
        let mut take = input(1, -0.1);
        take.take_over = true;
        assert_eq!(
            l.offer(bob, take, ms(10), timeout),
            (true, Some(LeaseNote::TakenOver { holder: bob, from: alice }))
        );
        assert_eq!(l.holder(), Some(bob));
        // Alice's inputs are now refused (once noted), whatever their sequence numbers.
        let (taken, note) = l.offer(alice, input(u64::MAX, 0.2), ms(20), timeout);
        assert!(!taken && matches!(note, Some(LeaseNote::Refused { by, .. }) if by == alice));
        assert_eq!(l.wanted(ms(30), timeout).0, [-0.1, 0.0, 0.0]);
        // Bob goes quiet: the lease expires (noted once) and carol may take it.
        assert_eq!(l.wanted(ms(600), timeout), ([0.0; 3], false, Some(LeaseNote::Expired { from: bob })));
        assert_eq!(l.wanted(ms(610), timeout).2, None);
        assert_eq!(l.holder(), None);
        assert_eq!(l.offer(carol, input(1, 0.1), ms(620), timeout), (true, Some(LeaseNote::Acquired(carol))));
        // A non-finite input is refused without a note.
        let mut nan = input(2, 0.0);
        nan.xi[2] = f64::NAN;
        assert_eq!(l.offer(carol, nan, ms(630), timeout), (false, None));
        // A new session of the same operator is another holder.
        assert!(matches!(
            l.offer(op("carol", 4), input(1, 0.0), ms(640), timeout),
            (false, Some(LeaseNote::Refused { .. }))
        ));
    }
}
