//! Tokenizes each line of a text file with an HF tokenizer (special tokens written in the text
//! become their ids) and writes the ids as a JSON array of arrays, one per line.
//!
//! ```sh
//! cargo run --release -p model --example tokenize -- \
//!     --tokenizer DIR --text-file F --out ids.json
//! ```
//!
//! `DIR` holds `tokenizer.json`. Lines are split on `\n` (a `\r` stays in its line); a final
//! `\n` does not start another line.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Parser;
use model::qwen3vl::Tokenizer;
use model::qwen3vl::tokenizer::text_lines;

#[derive(Parser)]
struct Args {
    /// Directory with `tokenizer.json`.
    #[arg(long)]
    tokenizer: PathBuf,
    /// UTF-8 text, one input per line.
    #[arg(long)]
    text_file: PathBuf,
    /// Where to write the ids (JSON).
    #[arg(long)]
    out: PathBuf,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let tokenizer = Tokenizer::from_dir(&args.tokenizer)?;
    let text = std::fs::read_to_string(&args.text_file)
        .with_context(|| format!("{}: cannot read it as UTF-8 text", args.text_file.display()))?;
    let ids = text_lines(&text)
        .iter()
        .enumerate()
        .map(|(i, line)| {
            tokenizer.encode(line).with_context(|| format!("{}: line {}", args.text_file.display(), i + 1))
        })
        .collect::<Result<Vec<_>>>()?;
    let rows: Vec<String> = ids.iter().map(serde_json::to_string).collect::<Result<_, _>>()?;
    let json = if rows.is_empty() { "[]\n".to_owned() } else { format!("[\n{}\n]\n", rows.join(",\n")) };
    std::fs::write(&args.out, json)
        .with_context(|| format!("{}: cannot write the ids", args.out.display()))?;
    println!(
        "{} lines, {} tokens -> {}",
        ids.len(),
        ids.iter().map(Vec::len).sum::<usize>(),
        args.out.display()
    );
    Ok(())
}
