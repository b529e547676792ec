//! Running means of the loss terms over a logging window (one `metrics.jsonl` record).

use std::collections::BTreeMap;

#[derive(Default)]
pub struct Window {
    /// Each term's sum and the micro-batches that had it.
    sums: BTreeMap<String, (f64, u64)>,
    /// Rows trained on in the window.
    pub rows: u64,
    /// Seconds of training in the window.
    pub seconds: f64,
}

impl Window {
    /// Adds one micro-batch's terms (a batch may lack a term, such as a loss of rows it has none
    /// of).
    pub fn add(&mut self, terms: &[(&'static str, f64)]) {
        for (name, v) in terms {
            let (sum, count) = self.sums.entry((*name).to_owned()).or_default();
            *sum += v;
            *count += 1;
        }
    }

    /// Each term's mean over the micro-batches that had it.
    pub fn means(&self) -> BTreeMap<String, f64> {
        self.sums.iter().map(|(k, &(sum, count))| (k.clone(), sum / count as f64)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_term_is_averaged_over_the_batches_that_had_it() {
        let mut window = Window::default();
        window.add(&[("loss", 1.0), ("bev", 0.5)]);
        window.add(&[("loss", 3.0)]);
        let means = window.means();
        assert_eq!((means["loss"], means["bev"]), (2.0, 0.5));
        assert!(Window::default().means().is_empty());
    }
}
