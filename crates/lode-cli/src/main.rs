//! The `lode` command-line tool: a thin layer of argument parsing and printing over the
//! library crates. Each subcommand lives in its own module.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod inspect;
mod score;
mod synth;

/// LODE-rs: locally conditioned Eikonal implicit scene completion from sparse LiDAR.
#[derive(Debug, Parser)]
#[command(name = "lode", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Show what a scan, label file, voxel file, sequence or dataset directory holds.
    Inspect(inspect::Args),
    /// Score prediction files with the official SemanticKITTI completion metric.
    Score(score::Args),
    /// Write a synthetic SemanticKITTI dataset: procedural streets, a simulated HDL-64E,
    /// completion ground truth made like SemanticKITTI's.
    Synth(synth::Args),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Inspect(a) => inspect::run(a),
        Command::Score(a) => score::run(a),
        Command::Synth(a) => synth::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
