//! The key space under `mprd/<fleet>/` (see ARCHITECTURE.md for the table of every key).

/// Checks that a fleet name can be one key chunk.
pub fn check_fleet(fleet: &str) -> Result<(), String> {
    if fleet.is_empty() || fleet.contains(['/', '*', '$', '?', '#']) || fleet.trim() != fleet {
        return Err(format!("fleet name '{fleet}' must be a non-empty key chunk without / * $ ? # or spaces"));
    }
    Ok(())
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

/// Operator inputs of a teleoperated drive (host → master): `mprd/<fleet>/teleop`.
pub fn teleop(fleet: &str) -> String {
    format!("mprd/{fleet}/teleop")
}

/// The fused odometry of the formation, every cycle (master): `mprd/<fleet>/odom`.
pub fn odom(fleet: &str) -> String {
    format!("mprd/{fleet}/odom")
}

/// The planned path of the current settings (master, queryable): `mprd/<fleet>/plan`.
pub fn plan(fleet: &str) -> String {
    format!("mprd/{fleet}/plan")
}

/// The JSON mirror of a key `mprd/<fleet>/<suffix>`: `mprd/<fleet>/json/<suffix>`.
pub fn json_mirror(key: &str) -> Option<String> {
    let rest = key.strip_prefix("mprd/")?;
    let (fleet, suffix) = rest.split_once('/')?;
    (!fleet.is_empty() && !suffix.is_empty()).then(|| format!("mprd/{fleet}/json/{suffix}"))
}
