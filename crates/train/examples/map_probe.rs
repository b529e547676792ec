//! Whether a dataset's trajectory labels can be *learned* from the local occupancy beyond the
//! goal at the dataset's size: an MLP (two hidden layers of 256, ReLU) regresses each step's
//! label (`M` waypoints) on the goal alone, on the goal and a footprint of the ground-truth
//! occupancy, and on the footprint alone. It trains on the training split (each step also
//! mirrored left–right: footprint, goal and label) with AdamW (weight decay 0.1, batch 256,
//! learning rate 1e-3 decaying linearly) and is scored like `L_act` (squared error per waypoint
//! summed over `x, y, θ`) on the held-out scenes (validation and test splits), every 500 steps.
//!
//! ```sh
//! cargo run --release -p train --example map_probe -- data/small
//! ```
//!
//! Features as in `data`'s `label_information` example: the goal's direction in the robot frame
//! (a unit vector) and its distance over 4 m (capped at 1); the footprint the grid's `X × Y`
//! cells max-pooled 4 × 4 over every height slice. VLN's goal is not in the model's prompt; its
//! goal columns are what a goal sensor would add. Where the trained SPAN-Nav's open-loop `L_act`
//! sits near the goal column, the model reads the goal; below it, it uses the map as well.

use std::path::PathBuf;

use anyhow::{Context, Result, bail, ensure};
use burn::module::Module;
use burn::nn::{Linear, LinearConfig, Relu};
use burn::optim::{AdamWConfig, GradientsParams};
use burn::prelude::*;
use data::dataset::{Dataset, TaskKind};
use data::rng::Rng;
use train::span::mirror::check_mirrorable;

const POOL: usize = 4;
const STEPS: usize = 2000;
const REPORT_EVERY: usize = 500;
const BATCH: usize = 256;
const HIDDEN: usize = 256;
const TASKS: [TaskKind; 3] = [TaskKind::PointGoal, TaskKind::Urban, TaskKind::Vln];
/// `(name, uses the goal, uses the footprint)`.
const FEATURES: [(&str, bool, bool); 3] =
    [("goal", true, false), ("goal + map", true, true), ("map", false, true)];

#[derive(Module, Debug)]
struct Mlp {
    layers: Vec<Linear>,
}

impl Mlp {
    fn new(widths: &[usize], device: &Device) -> Self {
        Self { layers: widths.windows(2).map(|w| LinearConfig::new(w[0], w[1]).init(device)).collect() }
    }

    /// `[B, in]` → `[B, out]`.
    fn forward(&self, mut x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        for (i, layer) in self.layers.iter().enumerate() {
            x = layer.forward(x);
            if i < last {
                x = Relu::new().forward(x);
            }
        }
        x
    }
}

/// Steps as rows: features `[goal (3) | footprint (row-major `[⌈X / 4⌉, ⌈Y / 4⌉]`)]` and labels
/// `[M · 3]`.
#[derive(Default)]
struct Rows {
    tasks: Vec<TaskKind>,
    features: Vec<f32>,
    labels: Vec<f32>,
}

impl Rows {
    fn push(&mut self, task: TaskKind, features: Vec<f32>, labels: Vec<f32>) {
        self.tasks.push(task);
        self.features.extend(features);
        self.labels.extend(labels);
    }

    /// `([N, features], [N, labels])` with the unused feature columns zeroed.
    fn tensors(&self, (_, goal, map): (&str, bool, bool), device: &Device) -> (Tensor<2>, Tensor<2>) {
        let n = self.tasks.len();
        let width = self.features.len() / n;
        let mask: Vec<f32> =
            (0..width).map(|i| f32::from(u8::from(if i < 3 { goal } else { map }))).collect();
        let features = Tensor::<1>::from_floats(self.features.as_slice(), device).reshape([n, width])
            * Tensor::<1>::from_floats(mask.as_slice(), device).reshape([1, width]);
        let labels =
            Tensor::<1>::from_floats(self.labels.as_slice(), device).reshape([n, self.labels.len() / n]);
        (features, labels)
    }
}

fn main() -> Result<()> {
    let root: PathBuf = std::env::args_os().nth(1).context("usage: map_probe DATASET_DIR")?.into();
    let dataset = Dataset::open(&root)?;
    let grid = dataset.manifest().grid;
    let ny = grid.shape_zxy()[2];
    // Only the footprint and the goal are mirrored here, so the cameras do not matter.
    if let Some(why) = check_mirrorable(&[], &grid) {
        bail!("{}: the mirror needs a grid symmetric in y: {why}", root.display());
    }
    ensure!(
        ny % POOL == 0,
        "{}: the mirror needs the grid's {ny} y cells to pool in whole {POOL}-cell blocks",
        root.display()
    );
    let fy = ny / POOL;
    let (mut train, mut held_out) = (Rows::default(), Rows::default());
    for (line, episode) in dataset.episodes()?.enumerate() {
        let episode = episode?;
        for step in &episode.steps {
            let Some(sample) = step.occupancy else { continue };
            let g = episode.goal.map_or([0.0, 0.0], |g| step.pose.inverse_transform_point(g));
            let d = g[0].hypot(g[1]).max(1e-9);
            let mut features = vec![(g[0] / d) as f32, (g[1] / d) as f32, (d / 4.0).min(1.0) as f32];
            features.extend(
                dataset.occupancy(sample)?.footprint(POOL).into_iter().map(|c| f32::from(u8::from(c))),
            );
            let labels: Vec<f32> = step
                .trajectory
                .waypoints
                .iter()
                .flat_map(|w| [w.x as f32, w.y as f32, w.theta as f32])
                .collect();
            match episode.split.as_str() {
                "train" => {
                    let (mirrored_features, mirrored_labels) = mirror(&features, &labels, fy);
                    train.push(episode.task, features, labels);
                    train.push(episode.task, mirrored_features, mirrored_labels);
                }
                "val" | "test" => held_out.push(episode.task, features, labels),
                other => bail!("{}: episode line {}: unknown split {other:?}", root.display(), line + 1),
            }
        }
    }
    ensure!(
        !train.tasks.is_empty() && !held_out.tasks.is_empty(),
        "{}: no annotated steps to probe",
        root.display()
    );
    println!(
        "{} training rows (half of them mirrored), {} held-out rows",
        train.tasks.len(),
        held_out.tasks.len()
    );
    let header: Vec<String> = TASKS.iter().map(|t| format!("{t:?}")).collect();
    println!("| features | step | {} |", header.join(" | "));
    println!("|---|---|{}", "---|".repeat(TASKS.len()));
    let device = Device::flex().autodiff();
    for feature in FEATURES {
        device.seed(0);
        let (xs, ys) = train.tensors(feature, &device);
        let (x_held, y_held) = held_out.tensors(feature, &device);
        let [n, width] = xs.dims();
        let waypoints = ys.dims()[1] / 3;
        let mut mlp = Mlp::new(&[width, HIDDEN, HIDDEN, 3 * waypoints], &device);
        let mut optimizer = AdamWConfig::new().with_weight_decay(0.1).init();
        let mut rng = Rng::new(1);
        for step in 1..=STEPS {
            let rows: Vec<i64> = (0..BATCH).map(|_| rng.below(n as u64) as i64).collect();
            let rows = Tensor::<1, Int>::from_ints(rows.as_slice(), &device);
            let error = mlp.forward(xs.clone().select(0, rows.clone())) - ys.clone().select(0, rows);
            let loss = error.powi_scalar(2).sum_dim(1).mean() / waypoints as f64;
            let grads = GradientsParams::from_grads(loss.backward(), &mlp);
            mlp = optimizer.step(1e-3 * (1.0 - step as f64 / STEPS as f64) + 1e-5, mlp, grads);
            if step % REPORT_EVERY == 0 {
                let error = mlp.valid().forward(x_held.clone().inner()) - y_held.clone().inner();
                let per_row: Vec<f32> =
                    (error.powi_scalar(2).sum_dim(1) / waypoints as f64).into_data().try_to_vec::<f32>()?;
                let scores: Vec<String> = TASKS
                    .iter()
                    .map(|&task| {
                        let of_task: Vec<f32> = per_row
                            .iter()
                            .zip(&held_out.tasks)
                            .filter(|(_, t)| **t == task)
                            .map(|(e, _)| *e)
                            .collect();
                        format!("{:.3}", of_task.iter().sum::<f32>() / of_task.len().max(1) as f32)
                    })
                    .collect();
                println!("| {} | {step} | {} |", feature.0, scores.join(" | "));
            }
        }
    }
    Ok(())
}

/// The step seen in a mirror (y → −y): the goal's lateral component, the footprint's columns
/// and the waypoints' `y` and `θ` change sign or order.
fn mirror(features: &[f32], labels: &[f32], fy: usize) -> (Vec<f32>, Vec<f32>) {
    let mut mirrored = features.to_vec();
    mirrored[1] = -features[1];
    for (i, cell) in mirrored[3..].iter_mut().enumerate() {
        let (x, y) = (i / fy, i % fy);
        *cell = features[3 + x * fy + (fy - 1 - y)];
    }
    let labels = labels.iter().enumerate().map(|(i, v)| if i % 3 == 0 { *v } else { -v }).collect();
    (mirrored, labels)
}
