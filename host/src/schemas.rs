//! `mprd-host schemas`: the JSON Schema (draft 2020-12, by schemars from the serde types) of
//! every message on the wire, as `deploy/schemas/<Type>.json` holds them. The JSON mirror and
//! the status queryable publish exactly these documents; postcard samples carry the same types
//! (their encoding's schema names the type).

use anyhow::{Context, Result};
use mprd_common::geometry::agent::CellMessage;
use mprd_common::messages::{
    ClockPing, ClockPong, ClockReport, Command, DriveData, FleetDescription, FormationOdometry, PlannedPath, Reply,
    RobotState, Status, TeleopCommand, TeleopLease, XiWindow,
};
use mprd_node::wire::{Message, SCHEMA_VERSION};
use std::path::Path;

/// The schema of `T`, named and versioned like its samples' encodings.
fn schema<T: Message + schemars::JsonSchema>() -> (&'static str, String) {
    let mut s = serde_json::to_value(schemars::schema_for!(T)).unwrap_or_default();
    if let Some(map) = s.as_object_mut() {
        map.insert("$id".into(), format!("urn:mprd:schema:v{SCHEMA_VERSION}:{}", T::NAME).into());
        map.insert(
            "x-mprd-encoding".into(),
            serde_json::json!({
                "postcard": format!("application/octet-stream;mprd.{}.v{SCHEMA_VERSION}", T::NAME),
                "json": format!("application/json;mprd.{}", T::NAME),
            }),
        );
    }
    (T::NAME, serde_json::to_string_pretty(&s).unwrap_or_default() + "\n")
}

/// Every message type's schema document, by type name.
pub fn all() -> Vec<(&'static str, String)> {
    vec![
        schema::<Command>(),
        schema::<Reply>(),
        schema::<XiWindow>(),
        schema::<RobotState>(),
        schema::<TeleopCommand>(),
        schema::<TeleopLease>(),
        schema::<ClockPing>(),
        schema::<ClockPong>(),
        schema::<ClockReport>(),
        schema::<FormationOdometry>(),
        schema::<PlannedPath>(),
        schema::<FleetDescription>(),
        schema::<Status>(),
        schema::<DriveData>(),
        schema::<CellMessage>(),
    ]
}

/// Writes every schema to `dir` (`<Type>.json`); with `check`, compares instead and fails on
/// any difference (for CI: the shipped schemas must be the code's).
pub fn write(dir: &Path, check: bool) -> Result<()> {
    if !check {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let mut stale = Vec::new();
    for (name, text) in all() {
        let path = dir.join(format!("{name}.json"));
        if check {
            let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
            if on_disk != text {
                stale.push(path.display().to_string());
            }
        } else {
            std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
            outln!("{}", path.display());
        }
    }
    if !stale.is_empty() {
        anyhow::bail!("out of date (run `mprd-host schemas --out {}`): {}", dir.display(), stale.join(", "));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_wire_message_has_a_schema() {
        let mut names: Vec<&str> = all().iter().map(|(n, _)| *n).collect();
        let mut wire: Vec<&str> = mprd_node::wire::MESSAGE_NAMES.to_vec();
        names.sort_unstable();
        wire.sort_unstable();
        assert_eq!(names, wire);
    }

    #[test]
    fn the_shipped_schemas_are_the_codes() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/schemas");
        if let Err(e) = write(&dir, true) {
            panic!("{e:#}");
        }
    }
}
