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
