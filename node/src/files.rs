//! Reading definition files (models, fleets, cells, settings, scenarios) with a bound: a file
//! that is not a regular file (a device such as `/dev/zero`, a FIFO, a directory) or that is
//! larger than [`MAX_FILE_BYTES`] is refused with its name, never read until memory runs out.

use mprd_common::fleet::Fleet;
use mprd_common::RobotModel;
use std::io::Read;
use std::path::Path;

/// The largest definition file read (4 MiB: a model of thousands of wheels is far smaller).
pub const MAX_FILE_BYTES: u64 = 4 << 20;

/// Reads `path` as UTF-8 text, refusing non-regular files and files over [`MAX_FILE_BYTES`].
pub fn read_text(path: &Path) -> Result<String, String> {
    let bytes = read_capped(path, MAX_FILE_BYTES)?;
    String::from_utf8(bytes).map_err(|e| format!("cannot read {}: not UTF-8 text ({e})", path.display()))
}

/// Reads `path`, refusing non-regular files and files over `max` bytes (each error names the
/// file).
pub fn read_capped(path: &Path, max: u64) -> Result<Vec<u8>, String> {
    let name = path.display();
    let meta = std::fs::metadata(path).map_err(|e| format!("cannot read {name}: {e}"))?;
    if !meta.is_file() {
        return Err(format!("cannot read {name}: not a regular file"));
    }
    if meta.len() > max {
        return Err(format!("cannot read {name}: {} bytes, more than the {max} allowed", meta.len()));
    }
    let file = std::fs::File::open(path).map_err(|e| format!("cannot read {name}: {e}"))?;
    // The size may change between the look and the read: never take more than the bound.
    let mut bytes = Vec::new();
    file.take(max + 1).read_to_end(&mut bytes).map_err(|e| format!("cannot read {name}: {e}"))?;
    if bytes.len() as u64 > max {
        return Err(format!("cannot read {name}: more than the {max} bytes allowed"));
    }
    Ok(bytes)
}

/// Loads a fleet file, resolving model paths relative to it.
pub fn load_fleet(path: &Path) -> Result<Fleet, String> {
    let text = read_text(path)?;
    let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
    let mut loader = |rel: &str| -> Result<(String, String), String> {
        let p = dir.join(rel);
        read_text(&p).map(|t| (t, p.display().to_string()))
    };
    let fleet = Fleet::from_toml_str(&text, &path.display().to_string(), &mut loader).map_err(|e| e.to_string())?;
    // Names become key chunks (`mprd/<fleet>/state/<robot>`): a `*` or an `a/b` would name other keys.
    crate::keys::check_fleet(&fleet.name).map_err(|e| format!("{}: {e}", path.display()))?;
    for r in &fleet.robots {
        crate::keys::check_robot(&r.name).map_err(|e| format!("{}: {e}", path.display()))?;
    }
    Ok(fleet)
}

/// Loads a robot model file.
pub fn load_model(path: &Path) -> Result<RobotModel, String> {
    let text = read_text(path)?;
    RobotModel::from_toml_str(&text, &path.display().to_string()).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_directories_and_large_files_are_refused_by_name() {
        let e = read_text(Path::new("/dev/zero")).err().unwrap_or_default();
        assert!(e.contains("/dev/zero") && e.contains("not a regular file"), "{e}");
        let dir = std::env::temp_dir();
        let e = read_text(&dir).err().unwrap_or_default();
        assert!(e.contains("not a regular file"), "{e}");
        let big = dir.join(format!("mprd-files-test-{}.toml", std::process::id()));
        let ok = std::fs::write(&big, vec![b'#'; (MAX_FILE_BYTES + 1) as usize]).is_ok();
        if ok {
            let e = read_text(&big).err().unwrap_or_default();
            assert!(e.contains("more than"), "{e}");
            let _ = std::fs::remove_file(&big);
        }
        let e = load_fleet(Path::new("/nonexistent/fleet.toml")).err().unwrap_or_default();
        assert!(e.contains("/nonexistent/fleet.toml"), "{e}");
    }
}
