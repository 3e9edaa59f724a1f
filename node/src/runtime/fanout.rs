//! What the master answers once a command reached every robot (SPEC §2): a command counts only
//! if every robot carried it out, and a time-triggered one that not everyone accepted must not
//! run on anyone. A plain function of the replies, unit-tested.

use mprd_common::messages::{Command, Reply};

/// The master's verdict on a fanned-out command.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Every robot carried it out.
    Done,
    /// The master refused it itself: its own reply stands.
    RefusedHere,
    /// A robot refused or did not answer: the command failed.
    FailedOnARobot,
    /// A time-triggered command (align, start) that not every robot accepted: every robot must
    /// be stopped, the master included.
    StopEveryone,
}

/// The verdict on `command` with the master's own reply `own_ok` and the slaves' `robots`.
pub fn verdict(command: &Command, own_ok: bool, robots: &[Reply]) -> Verdict {
    let all_ok = own_ok && robots.iter().all(Reply::ok);
    match command {
        _ if all_ok => Verdict::Done,
        Command::Align { .. } | Command::Start { .. } => Verdict::StopEveryone,
        _ if !own_ok => Verdict::RefusedHere,
        _ => Verdict::FailedOnARobot,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mprd_common::messages::{NodeState, Outcome, Refusal};

    fn reply(ok: bool) -> Reply {
        let outcome = if ok { Outcome::Done("ok".into()) } else { Outcome::Refused(Refusal::NoAnswer("gone".into())) };
        Reply::new("r", NodeState::Idle, outcome)
    }

    #[test]
    fn time_triggered_commands_are_all_or_nothing() {
        let start = Command::Start { at_us: 1 };
        assert_eq!(verdict(&start, true, &[reply(true), reply(true)]), Verdict::Done);
        assert_eq!(verdict(&start, true, &[reply(true), reply(false)]), Verdict::StopEveryone);
        assert_eq!(verdict(&Command::Align { at_us: 1 }, false, &[reply(true)]), Verdict::StopEveryone);
        assert_eq!(verdict(&Command::Init, true, &[reply(false)]), Verdict::FailedOnARobot);
        assert_eq!(verdict(&Command::Init, false, &[reply(true)]), Verdict::RefusedHere);
        assert_eq!(verdict(&Command::Stop, true, &[]), Verdict::Done);
    }
}
