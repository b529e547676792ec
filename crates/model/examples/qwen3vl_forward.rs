//! Checks any Qwen3-VL checkpoint against transformers: runs the full forward of the inputs in
//! a safetensors file and writes the logits.
//!
//! ```sh
//! cargo run --release -p model --example qwen3vl_forward -- \
//!     --model-dir DIR --inputs IN.safetensors --out OUT.safetensors [--backend flex]
//! ```
//!
//! `IN` holds `input_ids` (i64 `[1, L]`) and optionally `pixel_values` (f32 `[N, C·T·P·P]`)
//! with `image_grid_thw` (i64 `[n, 3]`); image tokens are the config's `image_token_id`. `OUT`
//! gets `logits` (f32 `[1, L, vocab]`).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use burn::prelude::*;
use clap::Parser;
use model::backend::BackendKind;
use model::qwen3vl::{Checkpoint, Visual, load_model_dir};

#[derive(Parser)]
struct Args {
    #[arg(long)]
    model_dir: PathBuf,
    #[arg(long)]
    inputs: PathBuf,
    #[arg(long)]
    out: PathBuf,
    #[arg(long, default_value = "flex")]
    backend: BackendKind,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let device = args.backend.device()?;
    let model = load_model_dir(&args.model_dir, &device)?;
    let inputs = Checkpoint::open_file(&args.inputs)?;
    let name = args.inputs.display();
    let ids_shape = inputs.shape("input_ids").with_context(|| format!("{name}: no `input_ids`"))?.to_vec();
    if ids_shape.len() != 2 || ids_shape[0] != 1 {
        bail!("{name}: `input_ids` has shape {ids_shape:?}; expected [1, L]");
    }
    let ids = inputs
        .read_i64("input_ids")?
        .into_iter()
        .map(|i| u32::try_from(i).with_context(|| format!("{name}: `input_ids` holds {i}, not a token id")))
        .collect::<Result<Vec<u32>>>()?;
    let images = match inputs.shape("pixel_values") {
        None => None,
        Some(shape) => {
            let shape = shape.to_vec();
            if shape.len() != 2 {
                bail!("{name}: `pixel_values` has shape {shape:?}; expected [N, C·T·P·P]");
            }
            let grid = inputs
                .read_i64("image_grid_thw")
                .with_context(|| format!("{name}: `pixel_values` needs `image_grid_thw`"))?;
            if grid.len() % 3 != 0 || grid.iter().any(|&g| g <= 0) {
                bail!("{name}: `image_grid_thw` must be [n, 3] of positive sizes");
            }
            let grids = grid.chunks(3).map(|g| [g[0] as usize, g[1] as usize, g[2] as usize]).collect();
            let values = inputs.read_f32("pixel_values")?;
            Some(Visual { pixel_values: Tensor::from_data(TensorData::new(values, shape), &device), grids })
        }
    };
    let logits = model.forward(&[ids], images.as_ref(), None)?;
    let dims = logits.dims();
    let values: Vec<f32> = logits.into_data().convert::<f32>().try_to_vec::<f32>().expect("f32 logits");
    let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, dims.to_vec(), &bytes)?;
    safetensors::serialize_to_file([("logits", view)], None, &args.out)
        .with_context(|| format!("{}: cannot write", args.out.display()))?;
    println!("{}: logits {dims:?}", args.out.display());
    Ok(())
}
