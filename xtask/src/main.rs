//! Developer workflows: `cargo xtask <command>`.
//!
//! - `ci`: exactly what CI runs (`.ci/run`: fmt check, clippy, the README test command).
//! - `bench`: every criterion bench of the workspace.
//! - `demo`: `lode demo` in a release build.
//! - `train`: the shipped model: the synthetic demo dataset (`data/synth`, made if absent),
//!   `lode train --config configs/cpu-small.toml`, then the weights copied to the shipped
//!   model (`SHIPPED`). Extra arguments go to `lode train` (`--resume`, `--until N`).
//! - `eval`: `lode eval` of the shipped model on the real-frame proxy and on the synthetic
//!   validation split (`data/synth`, made if absent).

use std::path::PathBuf;
use std::process::Command;

use anyhow::{Context, Result, bail};

/// The shipped model.
const SHIPPED: &str = "models/lode-cpu-small.safetensors";
const SHIPPED_SEMANTIC: &str = "models/lode-cpu-small-semantic.safetensors";
const SHIPPED_POSS: &str = "models/lode-cpu-small-semanticposs.safetensors";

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

/// `cargo run --release -p lode-cli -- ARGS`.
fn lode(args: &[&str]) -> Command {
    let mut c = Command::new(env!("CARGO"));
    c.args(["run", "--release", "--quiet", "-p", "lode-cli", "--"])
        .args(args);
    c
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let rest: Vec<&str> = args.iter().skip(1).map(String::as_str).collect();
    match args.first().map(String::as_str) {
        Some("ci") => run(Command::new("bash").arg(".ci/run")),
        Some("bench") => run(Command::new(env!("CARGO"))
            .args(["bench", "--workspace"])
            .args(&rest)),
        Some("demo") => run(&mut lode(&[&["demo"], rest.as_slice()].concat())),
        Some("train") => {
            if !root().join("data/synth/lode-dataset.toml").is_file() {
                run(&mut lode(&["synth", "--out", "data/synth"]))?;
            }
            let base = [
                "train",
                "--config",
                "configs/cpu-small.toml",
                "--data",
                "data/synth",
                "--run",
                "runs/cpu-small",
            ];
            run(&mut lode(&[base.as_slice(), rest.as_slice()].concat()))?;
            let done = root().join("runs/cpu-small/model.safetensors");
            if rest.contains(&"--until") {
                eprintln!(
                    "xtask: stopped with --until; `cargo xtask train --resume` continues, models/ unchanged"
                );
                return Ok(());
            }
            std::fs::create_dir_all(root().join("models"))?;
            std::fs::copy(&done, root().join(SHIPPED)).context("copying the trained weights to models/")?;
            eprintln!("xtask: {SHIPPED} updated");
            // Its operating point (threshold and carving) chosen on the real frames, where
            // they are: what `lode complete` and `lode demo` use by default.
            let proxy = "../shared/data/semantickitti-proxy";
            if root().join(proxy).join("lode-dataset.toml").is_file() {
                run(&mut lode(&[
                    "eval",
                    "--checkpoint",
                    SHIPPED,
                    "--data",
                    proxy,
                    "--carve",
                    "--save-operating-point",
                ]))?;
            } else {
                eprintln!(
                    "xtask: {proxy} not found: {SHIPPED} keeps the threshold of its synthetic validation and no carving"
                );
            }
            Ok(())
        }
        Some("train-semantic") => {
            // The shipped semantic model (extension B): configs/cpu-small-b.toml on the
            // default synthetic dataset, its operating point chosen on the real frames.
            if !root().join("data/synth/lode-dataset.toml").is_file() {
                run(&mut lode(&["synth", "--out", "data/synth"]))?;
            }
            let base = [
                "train",
                "--config",
                "configs/cpu-small-b.toml",
                "--data",
                "data/synth",
                "--run",
                "runs/cpu-small-b",
            ];
            run(&mut lode(&[base.as_slice(), rest.as_slice()].concat()))?;
            if rest.contains(&"--until") {
                eprintln!(
                    "xtask: stopped with --until; `cargo xtask train-semantic --resume` continues, models/ unchanged"
                );
                return Ok(());
            }
            std::fs::copy(
                root().join("runs/cpu-small-b/model.safetensors"),
                root().join(SHIPPED_SEMANTIC),
            )
            .context("copying the trained weights to models/")?;
            let proxy = "../shared/data/semantickitti-proxy";
            if root().join(proxy).join("lode-dataset.toml").is_file() {
                run(&mut lode(&[
                    "eval",
                    "--checkpoint",
                    SHIPPED_SEMANTIC,
                    "--data",
                    proxy,
                    "--carve",
                    "--save-operating-point",
                ]))?;
            }
            eprintln!("xtask: {SHIPPED_SEMANTIC} updated");
            Ok(())
        }
        Some("train-poss") => {
            // The shipped SemanticPOSS model: the CPU recipe on simulated SemanticPOSS.
            if !root().join("data/poss-synth/lode-dataset.toml").is_file() {
                run(&mut lode(&[
                    "synth",
                    "--dataset",
                    "semantic-poss",
                    "--voxels-only",
                    "--out",
                    "data/poss-synth",
                ]))?;
            }
            let base = [
                "train",
                "--config",
                "configs/cpu-small.toml",
                "--data",
                "data/poss-synth",
                "--run",
                "runs/cpu-small-poss",
            ];
            run(&mut lode(&[base.as_slice(), rest.as_slice()].concat()))?;
            if rest.contains(&"--until") {
                eprintln!(
                    "xtask: stopped with --until; `cargo xtask train-poss --resume` continues, models/ unchanged"
                );
                return Ok(());
            }
            std::fs::copy(
                root().join("runs/cpu-small-poss/model.safetensors"),
                root().join(SHIPPED_POSS),
            )
            .context("copying the trained weights to models/")?;
            // No real SemanticPOSS frames here: the operating point is chosen on the
            // simulated training split.
            run(&mut lode(&[
                "eval",
                "--checkpoint",
                SHIPPED_POSS,
                "--data",
                "data/poss-synth",
                "--split",
                "train",
                "--carve",
                "--save-operating-point",
            ]))?;
            eprintln!("xtask: {SHIPPED_POSS} updated");
            Ok(())
        }
        Some("eval") => {
            if !root().join("data/synth/lode-dataset.toml").is_file() {
                run(&mut lode(&["synth", "--out", "data/synth"]))?;
            }
            for data in ["../shared/data/semantickitti-proxy", "data/synth"] {
                run(&mut lode(
                    &[
                        ["eval", "--checkpoint", SHIPPED, "--data", data].as_slice(),
                        rest.as_slice(),
                    ]
                    .concat(),
                ))?;
            }
            Ok(())
        }
        Some(other) => {
            bail!(
                "unknown xtask command {other:?}; expected one of: ci, bench, demo, train, train-semantic, train-poss, eval"
            )
        }
        None => {
            eprintln!("usage: cargo xtask <ci|bench|demo|train|train-semantic|train-poss|eval> [ARGS...]");
            Ok(())
        }
    }
}
