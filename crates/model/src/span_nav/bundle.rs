//! The deployable bundle `train export` writes and deployment code loads with `crates/model`
//! alone:
//!
//! | file | contents |
//! |---|---|
//! | `config.json` | the VLM's HF Qwen3-VL config |
//! | `model.safetensors` | the VLM's weights under HF names (`qwen3vl::save_weights`) |
//! | `span_nav.json` | `{"span_nav": SpanNavConfig, "vqvae": VqVaeConfig, "robot": Robot}` |
//! | `span_nav.safetensors` | SPAN-Nav's own modules under their burn paths: the VQ-VAE (its decoder turns `z_out` into occupancy), the projectors, the learned tokens and embeddings, the action head |
//! | `tokenizer.json` | the tokenizer |

use std::path::Path;

use burn::module::{Module, Param};
use burn::prelude::*;
use burn::store::{ApplyResult, ModuleSnapshot, SafetensorsStore};
use data::camera::validate_cameras;
use data::config::{Invalid, Validate};
use data::{CameraSpec, GridSpec};
use occ_vqvae::model::VqVaeConfig;
use serde::{Deserialize, Serialize};

use super::config::SpanNavConfig;
use super::model::{SpanNav, SpatialModules};
use super::projector::ActionHead;
use crate::qwen3vl::load::{Checkpoint, load_weights};
use crate::qwen3vl::{
    ImageProcessor, LoadError, Qwen3VlConfig, SaveError, Tokenizer, VisionPreprocess, save_weights,
};

pub const VLM_CONFIG: &str = "config.json";
pub const VLM_WEIGHTS: &str = "model.safetensors";
pub const SPAN_CONFIG: &str = "span_nav.json";
pub const SPAN_WEIGHTS: &str = "span_nav.safetensors";
pub const TOKENIZER: &str = "tokenizer.json";

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BundleConfig {
    pub span_nav: SpanNavConfig,
    pub vqvae: VqVaeConfig,
    /// The robot the model was trained for; absent in bundles exported before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub robot: Option<Robot>,
}

/// The robot a bundle was trained for, from its dataset's manifest: what deployment checks a
/// robot's frames against, and the grid its occupancy is predicted on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robot {
    /// One camera per view, in the model's view order.
    pub cameras: Vec<CameraSpec>,
    /// The occupancy grid around the robot that the decoder predicts.
    pub grid: GridSpec,
}

impl Validate for BundleConfig {
    fn validate(&self) -> Result<(), Invalid> {
        self.span_nav.validate().map_err(|e| e.within("span_nav"))?;
        self.vqvae.validate().map_err(|e| e.within("vqvae"))?;
        let Some(robot) = &self.robot else { return Ok(()) };
        let invalid = |key: &str, message: String| Err(Invalid::new(key, message).within("robot"));
        if robot.cameras.len() != self.span_nav.views {
            return invalid(
                "cameras",
                format!(
                    "the model has {} views; expected as many cameras, got {}",
                    self.span_nav.views,
                    robot.cameras.len()
                ),
            );
        }
        validate_cameras(&robot.cameras).map_err(|e| e.within("robot"))?;
        let [z, x, y] = robot.grid.shape_zxy();
        if (z, [x, y]) != (self.vqvae.height_slices, self.vqvae.grid) {
            return invalid(
                "grid",
                format!(
                    "the occupancy decoder predicts {} × {:?} cells; the grid has {z} × [{x}, {y}]",
                    self.vqvae.height_slices, self.vqvae.grid
                ),
            );
        }
        Ok(())
    }
}

/// SPAN-Nav's modules outside the VLM, as one module for the store.
#[derive(Module, Debug)]
struct Heads {
    spatial: Option<SpatialModules>,
    action_query: Param<Tensor<2>>,
    view_embed: Param<Tensor<2>>,
    time_embed: Param<Tensor<2>>,
    action_head: ActionHead,
}

/// A loaded bundle.
pub struct Bundle {
    pub model: SpanNav,
    pub tokenizer: Tokenizer,
    /// Camera frames → model input, exactly as in training.
    pub processor: ImageProcessor,
    pub config: BundleConfig,
}

/// The image processor SPAN-Nav trains and plans with: Qwen3-VL's normalisation (mean = std =
/// 0.5, rescale 1/255, bicubic smart resize), with a minimum of one merge window so that frames
/// already a multiple of `patch × merge` keep their size.
pub fn image_processor(vlm: &Qwen3VlConfig) -> ImageProcessor {
    let v = &vlm.vision;
    let factor = (v.patch_size * v.spatial_merge_size) as u64;
    ImageProcessor {
        config: VisionPreprocess {
            min_pixels: factor * factor,
            max_pixels: 16_777_216,
            patch_size: v.patch_size,
            temporal_patch_size: v.temporal_patch_size,
            merge_size: v.spatial_merge_size,
            rescale_factor: 1.0 / 255.0,
            image_mean: [0.5; 3],
            image_std: [0.5; 3],
        },
    }
}

fn heads(model: &SpanNav) -> Heads {
    Heads {
        spatial: model.spatial.clone(),
        action_query: model.action_query.clone(),
        view_embed: model.view_embed.clone(),
        time_embed: model.time_embed.clone(),
        action_head: model.action_head.clone(),
    }
}

/// Writes `model` (built from `vqvae`, trained for `robot`), with the tokenizer file `tokenizer`,
/// into `dir`. Every
/// file is a function of the model, its configs and the tokenizer: models with equal weights give
/// byte-equal bundles, so runs can be compared by the bundles' hashes.
pub fn save_bundle(
    model: &SpanNav,
    vqvae: &VqVaeConfig,
    robot: &Robot,
    tokenizer: &Path,
    dir: &Path,
) -> Result<(), SaveError> {
    std::fs::create_dir_all(dir).map_err(|e| SaveError::io(dir, e))?;
    let write = |name: &str, text: String| {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(|e| SaveError::io(&path, e))
    };
    let json = |v: &serde_json::Value| serde_json::to_string_pretty(v).expect("JSON values serialise");
    write(VLM_CONFIG, json(&model.vlm.config.to_json()))?;
    let config =
        BundleConfig { span_nav: model.config.clone(), vqvae: vqvae.clone(), robot: Some(robot.clone()) };
    write(SPAN_CONFIG, json(&serde_json::to_value(&config).expect("configs serialise")))?;
    save_weights(&model.vlm, &dir.join(VLM_WEIGHTS))?;
    let path = dir.join(SPAN_WEIGHTS);
    // burn's default header metadata is a hash map, written in a different order each time; one
    // entry keeps the file a function of the weights, so equal models give byte-equal bundles.
    let mut store =
        SafetensorsStore::from_file(&path).overwrite(true).clear_metadata().metadata("producer", "span-nav");
    heads(model).save_into(&mut store).map_err(|e| SaveError::weights(&path, e.to_string()))?;
    let target = dir.join(TOKENIZER);
    std::fs::copy(tokenizer, &target).map_err(|e| SaveError::io(&target, e))?;
    Ok(())
}

/// Loads a bundle onto `device`.
pub fn load_bundle(dir: &Path, device: &Device) -> Result<Bundle, LoadError> {
    let vlm = Qwen3VlConfig::load(&dir.join(VLM_CONFIG))?;
    let path = dir.join(SPAN_CONFIG);
    let text = std::fs::read_to_string(&path).map_err(|e| LoadError::io(&path, e))?;
    let config: BundleConfig =
        serde_json::from_str(&text).map_err(|e| LoadError::config(&path, e.to_string()))?;
    config.validate().map_err(|e| LoadError::config(&path, e.to_string()))?;
    let mut model = SpanNav::new(&config.span_nav, &vlm, &config.vqvae, device);
    model.vlm = load_weights(model.vlm, &Checkpoint::open(dir)?)?;
    let path = dir.join(SPAN_WEIGHTS);
    let mut loaded = heads(&model);
    let result = loaded
        .load_from(&mut SafetensorsStore::from_file(&path))
        .map_err(|e| LoadError::safetensors(&path, e.to_string()))?;
    applied_fully(result, &path)?;
    model.spatial = loaded.spatial;
    model.action_query = loaded.action_query;
    model.view_embed = loaded.view_embed;
    model.time_embed = loaded.time_embed;
    model.action_head = loaded.action_head;
    let tokenizer = Tokenizer::from_file(&dir.join(TOKENIZER))?;
    let processor = image_processor(&model.vlm.config);
    Ok(Bundle { model, tokenizer, processor, config })
}

/// Fails unless every tensor of the module was loaded and every stored tensor was used, listing
/// all problems.
pub fn applied_fully(result: ApplyResult, path: &Path) -> Result<(), LoadError> {
    let mut problems: Vec<String> =
        result.missing.iter().map(|(p, _)| format!("missing tensor `{p}`")).collect();
    problems.extend(result.unused.iter().map(|p| format!("unexpected tensor `{p}`")));
    problems.extend(result.errors.iter().map(|e| format!("{e:?}")));
    if problems.is_empty() { Ok(()) } else { Err(LoadError::Tensors { dir: path.to_owned(), problems }) }
}
