//! Whether a dataset's local occupancy can be *learned* from its camera frames at the dataset's
//! size, apart from SPAN-Nav's vision tower: a small CNN (four 3 × 3 stride-2 convolutions of
//! 16, 32, 64, 64 channels with ReLU, then 256 hidden units) predicts the occupancy footprint
//! (the grid's `X × Y` cells max-pooled 4 × 4 over every height slice) from the current frames
//! of each annotated step. It trains on the training split (Adam, batch 64, learning rate 1e-3
//! decaying linearly, binary cross-entropy) and is scored on the held-out scenes (validation and
//! test splits) against the per-cell prior (each cell's training frequency): cross-entropy per
//! cell, and IoU of the occupied cells, each at the threshold that maximises its IoU (a prior
//! thresholded at 0.5 would mark almost nothing).
//!
//! ```sh
//! cargo run --release -p train --example perception_probe -- data/small
//! ```

use std::path::PathBuf;

use anyhow::{Context, Result, bail, ensure};
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d, Relu};
use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use data::dataset::Dataset;
use data::rng::Rng;
use occ_vqvae::loss::bce_with_logits;

const POOL: usize = 4;
const STEPS: usize = 1500;
const REPORT_EVERY: usize = 500;
const BATCH: usize = 64;
const CHANNELS: [usize; 4] = [16, 32, 64, 64];
const HIDDEN: usize = 256;

#[derive(Module, Debug)]
struct Cnn {
    convs: Vec<Conv2d>,
    hidden: Linear,
    out: Linear,
}

impl Cnn {
    fn new(in_channels: usize, [h, w]: [usize; 2], cells: usize, device: &Device) -> Self {
        let mut convs = Vec::new();
        let (mut c, mut size) = (in_channels, [h, w]);
        for &next in &CHANNELS {
            convs.push(
                Conv2dConfig::new([c, next], [3, 3])
                    .with_stride([2, 2])
                    .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                    .init(device),
            );
            (c, size) = (next, size.map(|s| s.div_ceil(2)));
        }
        Self {
            convs,
            hidden: LinearConfig::new(c * size[0] * size[1], HIDDEN).init(device),
            out: LinearConfig::new(HIDDEN, cells).init(device),
        }
    }

    /// `[B, 3 · cameras, H, W]` in `[0, 1]` → footprint logits `[B, cells]`.
    fn forward(&self, mut x: Tensor<4>) -> Tensor<2> {
        for conv in &self.convs {
            x = Relu::new().forward(conv.forward(x));
        }
        let x: Tensor<2> = x.flatten(1, 3);
        self.out.forward(Relu::new().forward(self.hidden.forward(x)))
    }
}

/// Annotated steps: frames `[N, 3 · cameras, H, W]` and footprints `[N, cells]`, as flat vectors.
#[derive(Default)]
struct Rows {
    count: usize,
    frames: Vec<f32>,
    footprints: Vec<f32>,
}

fn main() -> Result<()> {
    let root: PathBuf = std::env::args_os().nth(1).context("usage: perception_probe DATASET_DIR")?.into();
    let dataset = Dataset::open(&root)?;
    let (mut train, mut held_out) = (Rows::default(), Rows::default());
    let mut frame_shape = None;
    for (line, episode) in dataset.episodes()?.enumerate() {
        let episode = episode?;
        let rows = match episode.split.as_str() {
            "train" => &mut train,
            "val" | "test" => &mut held_out,
            other => bail!("{}: episode line {}: unknown split {other:?}", root.display(), line + 1),
        };
        for step in &episode.steps {
            let Some(sample) = step.occupancy else { continue };
            let images = dataset.load_step_frames(step)?;
            let first = images.first().with_context(|| {
                format!("{}: episode line {}: a step without frames", root.display(), line + 1)
            })?;
            let shape = [3 * images.len(), first.height() as usize, first.width() as usize];
            let expected = *frame_shape.get_or_insert(shape);
            ensure!(
                expected == shape,
                "{}: episode line {}: frames of shape {shape:?}, expected {expected:?}",
                root.display(),
                line + 1
            );
            for image in &images {
                for channel in 0..3 {
                    rows.frames.extend(image.pixels().map(|p| f32::from(p[channel]) / 255.0));
                }
            }
            let footprint = dataset.occupancy(sample)?.footprint(POOL);
            rows.footprints.extend(footprint.into_iter().map(|c| f32::from(u8::from(c))));
            rows.count += 1;
        }
    }
    let [c, h, w] = frame_shape.context("no annotated steps to probe")?;
    ensure!(train.count > 0 && held_out.count > 0, "{}: no annotated steps in a split", root.display());
    println!("{} training rows, {} held-out rows, frames {c} × {h} × {w}", train.count, held_out.count);

    let cells = held_out.footprints.len() / held_out.count;
    let frequency: Vec<f32> = (0..cells)
        .map(|j| (0..train.count).map(|i| train.footprints[i * cells + j]).sum::<f32>() / train.count as f32)
        .collect();
    let prior_probabilities: Vec<f32> =
        (0..held_out.count).flat_map(|_| frequency.iter().map(|p| p.clamp(1e-4, 1.0 - 1e-4))).collect();
    println!(
        "per-cell prior: cross-entropy {:.4}, IoU {:.3}",
        cross_entropy(&prior_probabilities, &held_out.footprints),
        best_iou(&prior_probabilities, &held_out.footprints)
    );

    let device = Device::flex().autodiff();
    device.seed(0);
    let frames = Tensor::<1>::from_floats(train.frames.as_slice(), &device).reshape([train.count, c, h, w]);
    let targets =
        Tensor::<1>::from_floats(train.footprints.as_slice(), &device).reshape([train.count, cells]);
    let mut cnn = Cnn::new(c, [h, w], cells, &device);
    let mut optimizer = AdamConfig::new().init();
    let mut rng = Rng::new(1);
    for step in 1..=STEPS {
        let rows: Vec<i64> = (0..BATCH).map(|_| rng.below(train.count as u64) as i64).collect();
        let rows = Tensor::<1, Int>::from_ints(rows.as_slice(), &device);
        let logits = cnn.forward(frames.clone().select(0, rows.clone()));
        let loss = bce_with_logits(logits, targets.clone().select(0, rows));
        let grads = GradientsParams::from_grads(loss.backward(), &cnn);
        cnn = optimizer.step(1e-3 * (1.0 - step as f64 / STEPS as f64) + 1e-5, cnn, grads);
        if step % REPORT_EVERY == 0 {
            let probabilities = predict(&cnn.valid(), &held_out, [c, h, w])?;
            println!(
                "CNN after {step} steps: cross-entropy {:.4}, IoU {:.3}",
                cross_entropy(&probabilities, &held_out.footprints),
                best_iou(&probabilities, &held_out.footprints)
            );
        }
    }
    Ok(())
}

/// Occupancy probabilities of every held-out row, `[N · cells]`.
fn predict(cnn: &Cnn, rows: &Rows, [c, h, w]: [usize; 3]) -> Result<Vec<f32>> {
    let device = Device::flex();
    let per_row = c * h * w;
    let mut out = Vec::new();
    for chunk in rows.frames.chunks(per_row * 256) {
        let frames = Tensor::<1>::from_floats(chunk, &device).reshape([chunk.len() / per_row, c, h, w]);
        out.extend(burn::tensor::activation::sigmoid(cnn.forward(frames)).into_data().try_to_vec::<f32>()?);
    }
    Ok(out.into_iter().map(|p| p.clamp(1e-4, 1.0 - 1e-4)).collect())
}

/// Mean binary cross-entropy of probabilities `p` against 0/1 targets `t`.
fn cross_entropy(p: &[f32], t: &[f32]) -> f32 {
    p.iter().zip(t).map(|(p, t)| -(t * p.ln() + (1.0 - t) * (1.0 - p).ln())).sum::<f32>() / p.len() as f32
}

/// The best IoU of the occupied cells over thresholds 0.05, 0.10, …, 0.95 of probabilities `p`,
/// against 0/1 targets `t`.
fn best_iou(p: &[f32], t: &[f32]) -> f32 {
    (1..20)
        .map(|k| {
            let threshold = k as f32 / 20.0;
            let both = p.iter().zip(t).filter(|(p, t)| **p > threshold && **t > 0.5).count();
            let either = p.iter().zip(t).filter(|(p, t)| **p > threshold || **t > 0.5).count();
            both as f32 / either.max(1) as f32
        })
        .fold(0.0, f32::max)
}
