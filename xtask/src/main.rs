//! Developer workflows: `cargo xtask <command>`.
//!
//! - `ci`: exactly what CI runs (`.ci/run`: fmt check, clippy, the README test command).
//! - `bench`: every criterion bench of the workspace.
//!
//! Later issues add `demo`, `train` and `eval` as wrappers of the `lode` commands.

use std::path::PathBuf;
use std::process::Command;

use anyhow::{Context, Result, bail};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn run(cmd: &mut Command) -> Result<()> {
    eprintln!("xtask: {cmd:?}");
    let status = cmd
        .current_dir(root())
        .status()
        .with_context(|| format!("starting {cmd:?}"))?;
    if !status.success() {
        bail!("{cmd:?} failed with {status}");
    }
    Ok(())
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args.first().map(String::as_str) {
        Some("ci") => run(Command::new("bash").arg(".ci/run")),
        Some("bench") => run(Command::new(env!("CARGO"))
            .args(["bench", "--workspace"])
            .args(&args[1..])),
        Some(other) => bail!("unknown xtask command {other:?}; expected one of: ci, bench"),
        None => {
            eprintln!("usage: cargo xtask <ci|bench> [ARGS...]");
            Ok(())
        }
    }
}
