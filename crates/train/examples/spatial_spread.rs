//! How much of the map reaches the action in a stage run: for the first 64 occupancy-annotated
//! validation steps, the spread across rows of `Enc(O_GT)` and of `O2H(Enc(O_GT))` (the spatial
//! input token), with the trained O2H and with a freshly initialised one on the same latents, and
//! the norms of the action head's first-layer weights on `E_act` and on the rest of its input (the
//! latent, with `action_head.reads_latent`).
//!
//! ```sh
//! cargo run --release -p train --example spatial_spread -- runs/small/stage1
//! ```
//!
//! "spread" is the standard deviation across rows, averaged over features; "rms" the root mean
//! square over rows and features. A spatial input whose spread is a small fraction of its rms is
//! nearly the same token for every map.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use data::config::load_toml;
use data::dataset::Dataset;
use model::qwen3vl::Qwen3VlConfig;
use model::span_nav::SpanNav;
use train::config::TrainConfig;

const ROWS: usize = 64;

/// `(rms, spread)` of `[rows, features]`.
fn spread(t: Tensor<2>) -> Result<(f64, f64)> {
    let [n, d] = t.dims();
    let v: Vec<f32> =
        t.into_data().convert::<f32>().try_to_vec::<f32>().map_err(|e| anyhow::anyhow!("{e:?}"))?;
    let mut mean = vec![0.0f64; d];
    for row in v.chunks_exact(d) {
        for (m, &x) in mean.iter_mut().zip(row) {
            *m += f64::from(x) / n as f64;
        }
    }
    let (mut var, mut square) = (0.0, 0.0);
    for row in v.chunks_exact(d) {
        for (m, &x) in mean.iter().zip(row) {
            var += (f64::from(x) - m).powi(2);
            square += f64::from(x).powi(2);
        }
    }
    let cells = (n * d) as f64;
    Ok(((square / cells).sqrt(), (var / cells).sqrt()))
}

fn main() -> Result<()> {
    let run: PathBuf = std::env::args_os().nth(1).context("usage: spatial_spread STAGE_RUN_DIR")?.into();
    let config: TrainConfig = load_toml(&run.join("config.toml"))?;
    let vlm = Qwen3VlConfig::load(&run.join("vlm.json"))?;
    let device = Device::flex();
    let build = || SpanNav::new(&config.span_nav, &vlm, &config.vqvae.model, &device);
    let weights = run.join("model.bpk");
    let model =
        build().try_load_file(&weights).with_context(|| format!("{}: cannot load", weights.display()))?;
    let Some(spatial) = model.spatial.as_ref() else {
        bail!("{}: the model has no spatial tokens (`span_nav.occupancy = false`)", run.display());
    };
    let dataset = Dataset::open(&config.dataset)?;
    let mut samples = Vec::with_capacity(ROWS);
    for record in dataset.episodes()? {
        let record = record?;
        if record.split == "val" {
            samples.extend(record.steps.iter().filter_map(|s| s.occupancy));
        }
    }
    samples.truncate(ROWS);
    if samples.is_empty() {
        bail!("{}: no occupancy-annotated validation steps", dataset.root().display());
    }
    let [z, x, y] = dataset.manifest().grid.shape_zxy();
    let mut dense = vec![0.0f32; samples.len() * z * x * y];
    dataset.occupancy_dense_batch(&samples, &mut dense)?;
    let n = samples.len() as i32;
    let grids = Tensor::<4>::from_data(TensorData::new(dense, [samples.len(), z, x, y]), &device);
    let latent = spatial.occ.encode(grids);
    let fresh = build();
    let rows = [
        ("Enc(O_GT)", latent.clone().reshape([n, -1])),
        ("O2H(Enc(O_GT)), trained", spatial.o2h.forward(latent.clone()).reshape([n, -1])),
        (
            "O2H(Enc(O_GT)), initial",
            fresh.spatial.as_ref().context("spatial")?.o2h.forward(latent).reshape([n, -1]),
        ),
    ];
    println!("{} validation rows of {}", samples.len(), run.display());
    println!("| tensor | rms | spread | spread / rms |\n|---|---|---|---|");
    for (name, t) in rows {
        let (rms, s) = spread(t)?;
        println!("| {name} | {rms:.4} | {s:.4} | {:.4} |", s / rms);
    }
    let w = model.action_head.layers[0].weight.val();
    let (inputs, hidden) = (w.dims()[0], vlm.text.hidden_size);
    let norm = |t: Tensor<2>| f64::from(t.powi_scalar(2).sum().sqrt().into_scalar::<f32>());
    print!(
        "action head's first layer {:?}: ‖W[E_act]‖ {:.3}",
        w.dims(),
        norm(w.clone().narrow(0, 0, hidden))
    );
    if inputs > hidden {
        print!(", ‖W[latent]‖ {:.3}", norm(w.narrow(0, hidden, inputs - hidden)));
    }
    println!();
    Ok(())
}
