//! The command state machine of every node (SPEC §2): idle → configured → initialised →
//! referenced → aligned → driving → stopped. Which command is allowed in which state, as data.

use mprd_common::messages::{Command, NodeState, Refusal};

/// The states in which `command` may be given (`stop` and `status` always).
pub fn allowed_in(command: &Command) -> &'static [NodeState] {
    use NodeState::*;
    match command {
        Command::Settings { .. } => &[Idle, Configured, Stopped],
        Command::Init => &[Configured, Initialised, Stopped],
        Command::Reference => &[Initialised, Referenced],
        Command::Align { .. } => &[Referenced],
        Command::Start { .. } => &[Aligned],
        Command::Stop | Command::Status => &[Idle, Configured, Initialised, Referenced, Aligned, Driving, Stopped],
    }
}

/// `Ok` if `command` may be given in `state`, else the refusal naming both.
pub fn check(command: &Command, state: NodeState) -> Result<(), Refusal> {
    let needs = allowed_in(command);
    if needs.contains(&state) {
        Ok(())
    } else {
        Err(Refusal::WrongState { command: command.name().to_string(), state, needs: needs.to_vec() })
    }
}

/// Whether a node in `state` has its wheels under time-triggered control (the formation is
/// watched, a lost robot stops it).
pub fn moving(state: NodeState) -> bool {
    matches!(state, NodeState::Aligned | NodeState::Driving)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_normal_order_is_allowed_and_skipping_is_refused_with_the_reason() {
        use NodeState::*;
        assert!(check(&Command::Init, Configured).is_ok());
        assert!(check(&Command::Reference, Initialised).is_ok());
        assert!(check(&Command::Align { at_us: 1 }, Referenced).is_ok());
        assert!(check(&Command::Start { at_us: 1 }, Aligned).is_ok());
        let r = check(&Command::Start { at_us: 1 }, Referenced).err().map(|r| r.to_string()).unwrap_or_default();
        assert_eq!(r, "refused start: the node is referenced, start needs aligned");
        assert!(check(&Command::Reference, Idle).is_err());
        assert!(check(&Command::Init, Driving).is_err());
        for s in [Idle, Configured, Initialised, Referenced, Aligned, Driving, Stopped] {
            assert!(check(&Command::Stop, s).is_ok() && check(&Command::Status, s).is_ok());
        }
        assert!(moving(Aligned) && moving(Driving) && !moving(Stopped));
    }
}
