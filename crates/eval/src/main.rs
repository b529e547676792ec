//! `eval`: `cargo run --release -p eval -- metrics --episodes FILE.jsonl --out FILE.json`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, Result};
use clap::{Parser, Subcommand};
use eval::episodes::read_episodes;
use eval::metrics::{EpisodeMetrics, aggregate};

#[derive(Parser)]
#[command(name = "eval", about = "Evaluate span-nav policies")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Navigation metrics (NE, SR, OS, SPL, nDTW, SDTW, Cost, SNS) of episode records.
    Metrics {
        /// JSON Lines, one episode per line (`docs/evaluation.md`).
        #[arg(long)]
        episodes: PathBuf,
        /// Writes `{"aggregate": {...}, "per_episode": [...]}`.
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> Result<()> {
    match cli.command {
        Command::Metrics { episodes, out } => {
            let per_episode: Vec<EpisodeMetrics> =
                read_episodes(&episodes)?.iter().map(|e| e.metrics()).collect();
            let aggregate = aggregate(&per_episode);
            let keys = ["ne", "sr", "os", "spl", "ndtw", "sdtw", "cost", "sns"];
            println!("{:>8} {}", "episodes", keys.map(|k| format!("{k:>7}")).join(" "));
            let values: Vec<String> =
                keys.iter().map(|k| format!("{:>7.4}", aggregate[*k].as_f64().unwrap_or(f64::NAN))).collect();
            println!("{:>8} {}", per_episode.len(), values.join(" "));
            let json = serde_json::json!({ "aggregate": aggregate, "per_episode": per_episode });
            let tmp = out.with_extension("json.partial");
            std::fs::write(&tmp, serde_json::to_string_pretty(&json)?)
                .with_context(|| format!("{}: cannot write", tmp.display()))?;
            std::fs::rename(&tmp, &out).with_context(|| format!("{}: cannot write", out.display()))?;
        }
    }
    Ok(())
}
