//! Loading an HF Qwen3-VL model directory: `config.json`, then `model.safetensors` or the shards
//! of `model.safetensors.index.json` (memory-mapped), bf16 / f16 / f32 / f64 tensors converted
//! to f32 and onto the model's device.
//!
//! Parameters are named by their module path, which is the HF tensor name
//! (`model.language_model.layers.0.self_attn.q_proj.weight`). Two layout rules bridge burn and
//! PyTorch: a `Linear` weight is stored `[out, in]` in HF and `[in, out]` here (transposed on
//! load), and the patch embedding's `Conv3d` kernel `[hidden, C, T, P, P]` is the weight of the
//! equivalent `Linear(C·T·P·P → hidden)` (flattened, then transposed). Every missing, unexpected
//! and mis-shaped tensor is reported in one error.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use memmap2::Mmap;
use safetensors::{Dtype, SafeTensors, tensor::TensorInfo};

use super::config::Qwen3VlConfig;
use super::error::LoadError;
use super::model::Qwen3Vl;

pub const CONFIG_FILE: &str = "config.json";
pub const WEIGHTS_FILE: &str = "model.safetensors";
pub const INDEX_FILE: &str = "model.safetensors.index.json";

struct Shard {
    path: PathBuf,
    map: Mmap,
    data_start: usize,
    tensors: BTreeMap<String, TensorInfo>,
}

/// The tensors of a checkpoint, one file or several shards.
pub struct Checkpoint {
    dir: PathBuf,
    shards: Vec<Shard>,
    /// Tensor name → shard.
    names: BTreeMap<String, usize>,
}

fn open_shard(path: &Path) -> Result<Shard, LoadError> {
    let file = File::open(path).map_err(|e| LoadError::io(path, e))?;
    // SAFETY: the file is only read; a checkpoint changed on disk while loading is the user's
    // error and gives wrong values, not unsoundness in this process's own data structures.
    let map = unsafe { Mmap::map(&file) }.map_err(|e| LoadError::io(path, e))?;
    let (header, metadata) = SafeTensors::read_metadata(&map)
        .map_err(|e| LoadError::safetensors(path, format!("not a safetensors file: {e}")))?;
    let tensors = metadata.tensors().into_iter().map(|(name, info)| (name, info.clone())).collect();
    Ok(Shard { path: path.to_owned(), map, data_start: 8 + header, tensors })
}

impl Checkpoint {
    /// Opens `dir/model.safetensors.index.json` and its shards, or `dir/model.safetensors`.
    pub fn open(dir: &Path) -> Result<Self, LoadError> {
        let index = dir.join(INDEX_FILE);
        let mut shards = Vec::new();
        let mut names = BTreeMap::new();
        if index.is_file() {
            let text = std::fs::read_to_string(&index).map_err(|e| LoadError::io(&index, e))?;
            let value: serde_json::Value = serde_json::from_str(&text)
                .map_err(|e| LoadError::config(&index, format!("malformed JSON: {e}")))?;
            let map = value.get("weight_map").and_then(|m| m.as_object()).ok_or_else(|| {
                LoadError::config(&index, "expected an object `weight_map` of tensor name → shard file")
            })?;
            let mut files: BTreeMap<String, usize> = BTreeMap::new();
            for (name, file) in map {
                let file = file.as_str().ok_or_else(|| {
                    LoadError::config(&index, format!("weight_map.{name}: expected a file name"))
                })?;
                let shard = match files.get(file) {
                    Some(&i) => i,
                    None => {
                        shards.push(open_shard(&dir.join(file))?);
                        files.insert(file.to_owned(), shards.len() - 1);
                        shards.len() - 1
                    }
                };
                if !shards[shard].tensors.contains_key(name) {
                    return Err(LoadError::safetensors(
                        &shards[shard].path,
                        format!("{INDEX_FILE} places `{name}` here, but the file has no such tensor"),
                    ));
                }
                names.insert(name.clone(), shard);
            }
        } else {
            let single = dir.join(WEIGHTS_FILE);
            if !single.is_file() {
                return Err(LoadError::config(dir, format!("expected {WEIGHTS_FILE} or {INDEX_FILE}")));
            }
            return Ok(Self { dir: dir.to_owned(), ..Self::open_file(&single)? });
        }
        Ok(Self { dir: dir.to_owned(), shards, names })
    }

    /// Opens one safetensors file of any tensors (model inputs, reference outputs).
    pub fn open_file(path: &Path) -> Result<Self, LoadError> {
        let shard = open_shard(path)?;
        let names = shard.tensors.keys().map(|n| (n.clone(), 0)).collect();
        Ok(Self { dir: path.to_owned(), shards: vec![shard], names })
    }

    /// Values of integer tensor `name` (i64 or i32) as i64, row-major.
    pub fn read_i64(&self, name: &str) -> Result<Vec<i64>, LoadError> {
        let (shard, info, bytes) = self.raw(name)?;
        match info.dtype {
            Dtype::I64 => Ok(bytes
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes")))
                .collect()),
            Dtype::I32 => Ok(bytes
                .chunks_exact(4)
                .map(|c| i64::from(i32::from_le_bytes(c.try_into().expect("4 bytes"))))
                .collect()),
            other => Err(LoadError::safetensors(
                &shard.path,
                format!("`{name}` has dtype {other:?}; expected i64 or i32"),
            )),
        }
    }

    fn raw(&self, name: &str) -> Result<(&Shard, &TensorInfo, &[u8]), LoadError> {
        let &s = self
            .names
            .get(name)
            .ok_or_else(|| LoadError::config(&self.dir, format!("no tensor `{name}`")))?;
        let shard = &self.shards[s];
        let info = &shard.tensors[name];
        let (begin, end) = info.data_offsets;
        let bytes = shard.map.get(shard.data_start + begin..shard.data_start + end).ok_or_else(|| {
            LoadError::safetensors(&shard.path, format!("`{name}`: data runs past the end of the file"))
        })?;
        Ok((shard, info, bytes))
    }

    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.names.keys().map(String::as_str)
    }

    /// Shape of tensor `name`.
    pub fn shape(&self, name: &str) -> Option<&[usize]> {
        self.names.get(name).map(|&s| &self.shards[s].tensors[name].shape[..])
    }

    /// Values of tensor `name` as f32, row-major.
    pub fn read_f32(&self, name: &str) -> Result<Vec<f32>, LoadError> {
        let (shard, info, bytes) = self.raw(name)?;
        let chunks = |n: usize| bytes.chunks_exact(n);
        let values: Vec<f32> = match info.dtype {
            Dtype::F32 => chunks(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            Dtype::BF16 => chunks(2).map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
            Dtype::F16 => chunks(2).map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32()).collect(),
            Dtype::F64 => {
                chunks(8).map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")) as f32).collect()
            }
            other => {
                return Err(LoadError::safetensors(
                    &shard.path,
                    format!("`{name}` has dtype {other:?}; expected a float tensor (bf16, f16, f32 or f64)"),
                ));
            }
        };
        if values.len() != info.shape.iter().product::<usize>() {
            return Err(LoadError::safetensors(
                &shard.path,
                format!("`{name}`: data size does not match its shape"),
            ));
        }
        Ok(values)
    }
}

/// Replaces every float parameter by the checkpoint tensor of the same path.
struct Loader<'a> {
    checkpoint: &'a Checkpoint,
    path: Vec<(String, String)>,
    used: BTreeSet<String>,
    problems: Vec<String>,
    failure: Option<LoadError>,
}

impl Loader<'_> {
    /// The checkpoint's values for parameter `key` of shape `want`, in burn's layout.
    fn values(&mut self, key: &str, want: &[usize], linear_weight: bool) -> Option<Vec<f32>> {
        let Some(have) = self.checkpoint.shape(key).map(<[usize]>::to_vec) else {
            self.problems
                .push(format!("missing tensor `{key}` (expected shape {})", hf_shape(want, linear_weight)));
            return None;
        };
        self.used.insert(key.to_owned());
        let fits = if linear_weight {
            want.len() == 2
                && !have.is_empty()
                && have[0] == want[1]
                && have[1..].iter().product::<usize>() == want[0]
        } else {
            have == want
        };
        if !fits {
            self.problems.push(format!(
                "tensor `{key}` has shape {have:?}; expected {}",
                hf_shape(want, linear_weight)
            ));
            return None;
        }
        match self.checkpoint.read_f32(key) {
            Ok(values) if linear_weight => {
                // [out, in] → [in, out].
                let (out, inp) = (want[1], want[0]);
                let mut t = vec![0.0f32; values.len()];
                for o in 0..out {
                    for i in 0..inp {
                        t[i * out + o] = values[o * inp + i];
                    }
                }
                Some(t)
            }
            Ok(values) => Some(values),
            Err(e) => {
                self.failure.get_or_insert(e);
                None
            }
        }
    }
}

fn hf_shape(want: &[usize], linear_weight: bool) -> String {
    if linear_weight {
        format!("[{}, {}] (a Linear's [out, in])", want[1], want[0])
    } else {
        format!("{want:?}")
    }
}

impl ModuleMapper for Loader<'_> {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.push((name.to_owned(), container_type.to_owned()));
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let key = self.path.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(".");
        let linear_weight = self.path.last().is_some_and(|(n, c)| n == "weight" && c == "Struct:Linear");
        let want: Vec<usize> = param.lazy_shape().to_vec();
        let Some(values) = self.values(&key, &want, linear_weight) else { return param };
        param.map(|old| {
            let device = old.device();
            let new = Tensor::from_data(TensorData::new(values, want.clone()), &device);
            if old.is_require_grad() { new.require_grad() } else { new }
        })
    }
}

/// Loads `checkpoint` into `model` (built from the checkpoint's config).
pub fn load_weights(model: Qwen3Vl, checkpoint: &Checkpoint) -> Result<Qwen3Vl, LoadError> {
    let mut loader =
        Loader { checkpoint, path: Vec::new(), used: BTreeSet::new(), problems: Vec::new(), failure: None };
    let tied = model.config.tie_word_embeddings;
    let model = model.map(&mut loader);
    if let Some(e) = loader.failure {
        return Err(e);
    }
    let mut problems = loader.problems;
    for name in checkpoint.names() {
        // A tied head may still be written out; it is the embedding.
        if !(loader.used.contains(name) || tied && name == "lm_head.weight") {
            problems.push(format!("unexpected tensor `{name}` {:?}", checkpoint.shape(name).unwrap_or(&[])));
        }
    }
    if problems.is_empty() {
        Ok(model)
    } else {
        Err(LoadError::Tensors { dir: checkpoint.dir.clone(), problems })
    }
}

/// Loads an HF model directory onto `device`.
pub fn load_model_dir(dir: &Path, device: &Device) -> Result<Qwen3Vl, LoadError> {
    let config = Qwen3VlConfig::load(&dir.join(CONFIG_FILE))?;
    let checkpoint = Checkpoint::open(dir)?;
    load_weights(Qwen3Vl::new(&config, device), &checkpoint)
}
