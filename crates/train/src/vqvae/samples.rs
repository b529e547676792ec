//! Which occupancy samples a split holds, their order in each epoch, and batches of them in
//! tensor layout.

use std::collections::{BTreeMap, BTreeSet};

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use data::dataset::Dataset;
use data::rng::Rng;

/// Occupancy sample indices of each split, ascending, from the dataset's episodes.
pub fn occupancy_by_split(dataset: &Dataset) -> Result<BTreeMap<String, Vec<u64>>> {
    let mut splits: BTreeMap<String, BTreeSet<u64>> = BTreeMap::new();
    let root = dataset.root().display().to_string();
    for episode in dataset.episodes().with_context(|| format!("{root}: cannot read episodes"))? {
        let episode = episode.with_context(|| format!("{root}: cannot read episodes"))?;
        let samples = splits.entry(episode.split).or_default();
        samples.extend(episode.steps.iter().filter_map(|s| s.occupancy));
    }
    Ok(splits.into_iter().map(|(name, set)| (name, set.into_iter().collect())).collect())
}

/// The samples of `split`, or an error naming the dataset and the splits it has.
pub fn split_samples(
    splits: &BTreeMap<String, Vec<u64>>,
    split: &str,
    dataset: &Dataset,
) -> Result<Vec<u64>> {
    match splits.get(split) {
        Some(samples) if !samples.is_empty() => Ok(samples.clone()),
        _ => {
            let have: Vec<String> = splits
                .iter()
                .filter(|(_, s)| !s.is_empty())
                .map(|(n, s)| format!("{n} ({})", s.len()))
                .collect();
            bail!(
                "{}: no occupancy samples in split `{split}`; splits with occupancy: {}",
                dataset.root().display(),
                if have.is_empty() { "none".to_owned() } else { have.join(", ") }
            )
        }
    }
}

/// `samples` shuffled for `epoch` (Fisher–Yates on the run's seed forked by epoch).
pub fn epoch_order(samples: &[u64], seed: u64, epoch: u64) -> Vec<u64> {
    let mut order = samples.to_vec();
    let mut rng = Rng::new(seed).fork(epoch);
    for i in (1..order.len()).rev() {
        let j = rng.below(i as u64 + 1) as usize;
        order.swap(i, j);
    }
    order
}

/// Occupancy `[B, Z, X, Y]` (0/1) of `samples` on `device`.
pub fn occupancy_batch(dataset: &Dataset, samples: &[u64], device: &Device) -> Result<Tensor<4>> {
    let [z, x, y] = dataset.manifest().grid.shape_zxy();
    let mut dense = vec![0.0f32; samples.len() * z * x * y];
    dataset
        .occupancy_dense_batch(samples, &mut dense)
        .with_context(|| format!("{}: cannot read occupancy", dataset.root().display()))?;
    Ok(Tensor::from_data(TensorData::new(dense, [samples.len(), z, x, y]), device))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epoch_orders_are_permutations_fixed_by_seed_and_epoch() {
        let samples: Vec<u64> = (10..60).collect();
        let a = epoch_order(&samples, 3, 0);
        let mut sorted = a.clone();
        sorted.sort();
        assert_eq!(sorted, samples);
        assert_eq!(a, epoch_order(&samples, 3, 0));
        assert_ne!(a, epoch_order(&samples, 3, 1));
        assert_ne!(a, epoch_order(&samples, 4, 0));
    }
}
