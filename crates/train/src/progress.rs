//! The progress bar every long `train` job shows: steps, loss terms, samples/s and ETA. Hidden
//! when stderr is not a terminal (CI logs get `metrics.jsonl` instead).

use indicatif::ProgressBar;

/// A bar over steps `start..total` (`data::progress::bar`).
pub fn step_bar(start: u64, total: u64) -> ProgressBar {
    let bar = data::progress::bar(total, "steps").with_position(start);
    bar.reset_eta();
    bar
}
