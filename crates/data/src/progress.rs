//! The one progress bar of every long command line job (`data generate`, the `train` stages,
//! `eval`): `{prefix} [bar] pos/len UNIT  {msg}  [elapsed < eta]`. indicatif hides it when
//! stderr is not a terminal, so logs get the jobs' own records instead.

use indicatif::{ProgressBar, ProgressStyle};

/// A bar over `total` things called `unit` (`steps`, `scenes`, `episodes`).
pub fn bar(total: u64, unit: &str) -> ProgressBar {
    let template = format!(
        "{{prefix}} [{{bar:30}}] {{pos}}/{{len}} {unit}  {{msg}}  [{{elapsed_precise}} < {{eta_precise}}]"
    );
    let style = ProgressStyle::with_template(&template).expect("a valid template").progress_chars("=> ");
    ProgressBar::new(total).with_style(style)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_bar_counts_its_unit() {
        let bar = bar(5, "scenes");
        bar.set_position(2);
        assert_eq!((bar.position(), bar.length()), (2, Some(5)));
    }
}
