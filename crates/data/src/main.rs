//! The `data` command line: dataset tools.
//!
//! `data validate DIR` checks a dataset and lists every problem it finds.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(name = "data", about = "span-nav dataset tools", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check a dataset (format v1) and report every problem; exits 1 when there is one.
    Validate {
        /// Dataset directory (the one holding manifest.json).
        dir: PathBuf,
    },
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Validate { dir } => validate(&dir),
    }
}

fn validate(dir: &std::path::Path) -> ExitCode {
    let problems = data::dataset::validate(dir);
    if problems.is_empty() {
        println!("{}: valid", dir.display());
        return ExitCode::SUCCESS;
    }
    for problem in &problems {
        eprintln!("error: {problem}");
    }
    eprintln!("{}: {} problem(s)", dir.display(), problems.len());
    ExitCode::FAILURE
}
