//! The subcommands, one module each. To add one: a module with `Args` and `run`, a variant in
//! [`Command`] and a line in [`run`].

use anyhow::Result;
use clap::{Parser, Subcommand};

mod bench;
mod debug;
mod eval;
mod import;
mod match_cmd;

/// SURE feature matching with uncertainty, for microcontrollers: host tools.
#[derive(Parser)]
#[command(name = "sure", version, about, long_about = None, propagate_version = true)]
pub struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Match two images, print a summary, write JSON and a picture.
    Match(match_cmd::Args),
    /// Evaluate on a benchmark (HPatches homographies).
    #[command(subcommand)]
    Eval(eval::Benchmark),
    /// Time and count MACs per stage for a model and frame size.
    Bench(bench::Args),
    /// Convert a safetensors export (tools/export.py) to a .sure blob.
    Import(import::Args),
    /// Developer checks (geometry cross-checks against OpenCV).
    #[command(hide = true, subcommand)]
    Debug(debug::Command),
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Match(a) => match_cmd::run(a),
        Command::Eval(b) => eval::run(b),
        Command::Bench(a) => bench::run(a),
        Command::Import(a) => import::run(a),
        Command::Debug(c) => debug::run(c),
    }
}
