//! The key space under `mprd/<fleet>/` (see ARCHITECTURE.md for the table of every key).

/// Longest fleet, robot or operator name (characters).
pub const MAX_NAME: usize = 64;

/// Checks that `name` (a fleet's, a robot's or an operator's; `what` says which, e.g.
/// "robot name") can be one key chunk of `mprd/<fleet>/…` and one certificate name: 1 to
/// [`MAX_NAME`] ASCII letters, digits, `-` or `_`. Anything else (`*`, `/`, `$`, spaces, …)
/// would name other keys, or several.
pub fn check_name(what: &str, name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= MAX_NAME
        && name.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(format!(
            "{what} '{}' must be 1 to {MAX_NAME} ASCII letters, digits, '-' or '_': it is one chunk of the key space mprd/<fleet>/…",
            name.escape_debug()
        ))
    }
}

/// Checks that a fleet name can be one key chunk ([`check_name`]).
pub fn check_fleet(fleet: &str) -> Result<(), String> {
    check_name("fleet name", fleet)
}

/// Checks that a robot name can be one key chunk ([`check_name`]).
pub fn check_robot(robot: &str) -> Result<(), String> {
    check_name("robot name", robot)
}

/// Messages from cell `from` to its docked neighbour `to`: `mprd/<fleet>/cell/<from>/to/<to>`.
pub fn cell_link(fleet: &str, from: u32, to: u32) -> String {
    format!("mprd/{fleet}/cell/{from}/to/{to}")
}

/// Clock pings of a slave to the master: `mprd/<fleet>/time/ping/<robot>`.
pub fn time_ping(fleet: &str, robot: &str) -> String {
    format!("mprd/{fleet}/time/ping/{robot}")
}

/// The master's answers to them: `mprd/<fleet>/time/pong/<robot>`.
pub fn time_pong(fleet: &str, robot: &str) -> String {
    format!("mprd/{fleet}/time/pong/{robot}")
}

/// The master's command queryable, used by the host: `mprd/<fleet>/master/command`.
pub fn master_command(fleet: &str) -> String {
    format!("mprd/{fleet}/master/command")
}

/// A slave's command queryable, used by the master: `mprd/<fleet>/node/<robot>/command`.
pub fn node_command(fleet: &str, robot: &str) -> String {
    format!("mprd/{fleet}/node/{robot}/command")
}

/// ξ_m for each cycle, published by the master: `mprd/<fleet>/xi`.
pub fn xi(fleet: &str) -> String {
    format!("mprd/{fleet}/xi")
}

/// A robot's state every cycle: `mprd/<fleet>/state/<robot>`.
pub fn state(fleet: &str, robot: &str) -> String {
    format!("mprd/{fleet}/state/{robot}")
}

/// All robots' states.
pub fn all_states(fleet: &str) -> String {
    format!("mprd/{fleet}/state/*")
}

/// A node's clock estimate, published every second: `mprd/<fleet>/clock/<robot>`.
pub fn clock(fleet: &str, robot: &str) -> String {
    format!("mprd/{fleet}/clock/{robot}")
}

/// A node's status queryable (JSON): `mprd/<fleet>/status/<robot>`.
pub fn status(fleet: &str, robot: &str) -> String {
    format!("mprd/{fleet}/status/{robot}")
}

/// Every node's status queryable: `mprd/<fleet>/status/*`.
pub fn all_statuses(fleet: &str) -> String {
    format!("mprd/{fleet}/status/*")
}

/// The master's recorded drive data (queryable): `mprd/<fleet>/data`.
pub fn data(fleet: &str) -> String {
    format!("mprd/{fleet}/data")
}

/// A node's liveliness token: `mprd/<fleet>/alive/<robot>`.
pub fn alive(fleet: &str, robot: &str) -> String {
    format!("mprd/{fleet}/alive/{robot}")
}

/// All liveliness tokens of the fleet.
pub fn all_alive(fleet: &str) -> String {
    format!("mprd/{fleet}/alive/*")
}

/// The robot name at the end of a key such as `mprd/<fleet>/alive/<robot>`.
pub fn last_chunk(key: &str) -> &str {
    key.rsplit('/').next().unwrap_or(key)
}

/// Operator `operator`'s inputs of a teleoperated drive (host → master):
/// `mprd/<fleet>/teleop/<operator>`. On a secured fleet only that operator's certificate may put
/// there, so the key tells the master who sent an input.
pub fn teleop(fleet: &str, operator: &str) -> String {
    format!("mprd/{fleet}/teleop/{operator}")
}

/// Every operator's teleop inputs (the master's subscription): `mprd/<fleet>/teleop/*`.
pub fn all_teleop(fleet: &str) -> String {
    format!("mprd/{fleet}/teleop/*")
}

/// The teleop lease, after every change (master): `mprd/<fleet>/lease/teleop`.
pub fn teleop_lease(fleet: &str) -> String {
    format!("mprd/{fleet}/lease/teleop")
}

/// The fused odometry of the formation, every cycle (master): `mprd/<fleet>/odom`.
pub fn odom(fleet: &str) -> String {
    format!("mprd/{fleet}/odom")
}

/// The planned path of the current settings (master, queryable): `mprd/<fleet>/plan`.
pub fn plan(fleet: &str) -> String {
    format!("mprd/{fleet}/plan")
}

/// The fleet's robots as viewers draw them (master, queryable): `mprd/<fleet>/description`.
pub fn description(fleet: &str) -> String {
    format!("mprd/{fleet}/description")
}

/// The JSON mirror of a key `mprd/<fleet>/<suffix>`: `mprd/<fleet>/json/<suffix>`.
pub fn json_mirror(key: &str) -> Option<String> {
    let rest = key.strip_prefix("mprd/")?;
    let (fleet, suffix) = rest.split_once('/')?;
    (!fleet.is_empty() && !suffix.is_empty()).then(|| format!("mprd/{fleet}/json/{suffix}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_single_key_chunks() {
        for good in ["trio", "front-2", "robot_1", "A"] {
            assert!(check_robot(good).is_ok(), "{good}");
        }
        for bad in ["", "*", "a/b", "**", "$x", "a b", " a", "a?", "a#", "ä", &"x".repeat(65)] {
            let e = check_robot(bad).err().unwrap_or_default();
            assert!(e.starts_with("robot name '"), "{bad}: {e}");
        }
        assert!(check_fleet("trio/x").err().unwrap_or_default().starts_with("fleet name"));
    }
}
