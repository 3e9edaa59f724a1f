//! Helpers for mprd's multi-process integration tests: find (and build once) the workspace's
//! binaries, run them, and locate the example files in `deploy/`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

/// The workspace root (the parent of this crate).
pub fn workspace_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().map(Path::to_path_buf).unwrap_or_default()
}

/// A file under `deploy/examples/`.
pub fn example(name: &str) -> PathBuf {
    workspace_root().join("deploy").join("examples").join(name)
}

/// Builds the workspace binaries once per test process, in the profile the tests run in.
fn build_binaries() -> Result<PathBuf, String> {
    static BUILT: OnceLock<Result<PathBuf, String>> = OnceLock::new();
    BUILT
        .get_or_init(|| {
            // The test executable lives in target/<profile>/deps/.
            let exe = std::env::current_exe().map_err(|e| format!("no current exe: {e}"))?;
            let profile_dir = exe
                .parent()
                .and_then(Path::parent)
                .ok_or_else(|| format!("unexpected test executable path {}", exe.display()))?
                .to_path_buf();
            let mut cmd = Command::new(env!("CARGO"));
            cmd.current_dir(workspace_root()).args(["build", "--quiet", "--workspace", "--bins"]);
            if profile_dir.file_name().is_some_and(|n| n == "release") {
                cmd.arg("--release");
            }
            let status = cmd.status().map_err(|e| format!("cannot run cargo: {e}"))?;
            if !status.success() {
                return Err(format!("cargo build --bins failed: {status}"));
            }
            Ok(profile_dir)
        })
        .clone()
}

/// The path of workspace binary `name` (e.g. "mprd-host"), built if needed.
pub fn binary(name: &str) -> PathBuf {
    match build_binaries() {
        Ok(dir) => dir.join(name),
        Err(e) => panic!("cannot build the workspace binaries: {e}"),
    }
}

/// Runs binary `name` with `args` and returns its output.
pub fn run(name: &str, args: &[&str]) -> Output {
    let path = binary(name);
    match Command::new(&path).args(args).output() {
        Ok(out) => out,
        Err(e) => panic!("cannot start {}: {e}", path.display()),
    }
}
