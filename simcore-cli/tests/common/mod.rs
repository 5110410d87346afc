//! What the CLI's integration tests share: running the `simcore` binary in a directory and
//! taking the stdout of a run that must succeed.

use std::path::Path;
use std::process::{Command, Output};

/// Runs `simcore args...` in `dir`.
pub fn simcore(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_simcore"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("the simcore binary runs")
}

/// The stdout of a run that must have succeeded (its stderr in the panic otherwise).
pub fn stdout(o: &Output) -> String {
    assert!(
        o.status.success(),
        "failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout.clone()).unwrap()
}
