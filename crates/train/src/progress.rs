//! The progress bar every long `train` job shows: steps, loss terms, samples/s and ETA. Hidden
//! when stderr is not a terminal (CI logs get `metrics.jsonl` instead).

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over steps `start..total`.
pub fn step_bar(start: u64, total: u64) -> ProgressBar {
    let bar = ProgressBar::new(total).with_position(start);
    let style = ProgressStyle::with_template(
        "{prefix} [{bar:30}] {pos}/{len} steps  {msg}  [{elapsed_precise} < {eta_precise}]",
    )
    .expect("a valid template")
    .progress_chars("=> ");
    bar.set_style(style);
    bar.reset_eta();
    bar
}
