//! Writes a Qwen3-VL's weights as an HF checkpoint: tensor names are the module paths (the HF
//! names, `load` reads them back), Linear weights in PyTorch's `[out, in]`, the patch embedding
//! as the `Conv3d` kernel `[out, C, T, P, P]`, f32. A tied LM head is not written (HF omits it).

use std::path::Path;

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use safetensors::Dtype;
use safetensors::tensor::TensorView;

use super::error::SaveError;
use super::layers::to_host;
use super::model::Qwen3Vl;

const PATCH_EMBED: &str = "model.visual.patch_embed.proj.weight";

/// Collects every float parameter under its HF name and shape.
struct Collector {
    path: Vec<(String, String)>,
    /// `[C, T, P, P]` of the patch embedding's kernel.
    patch: [usize; 4],
    tensors: Vec<(String, Vec<usize>, Vec<u8>)>,
}

impl ModuleVisitor for Collector {
    fn enter_module(&mut self, name: &str, container_type: &str) {
        self.path.push((name.to_owned(), container_type.to_owned()));
    }

    fn exit_module(&mut self, _name: &str, _container_type: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let key = self.path.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(".");
        let linear_weight = self.path.last().is_some_and(|(n, c)| n == "weight" && c == "Struct:Linear");
        let tensor = param.val();
        let shape = tensor.dims().to_vec();
        let values = to_host(tensor);
        let (shape, values) = if linear_weight {
            // [in, out] → [out, in].
            let (inp, out) = (shape[0], shape[1]);
            let mut t = vec![0.0f32; values.len()];
            for i in 0..inp {
                for o in 0..out {
                    t[o * inp + i] = values[i * out + o];
                }
            }
            let hf =
                if key == PATCH_EMBED { [vec![out], self.patch.to_vec()].concat() } else { vec![out, inp] };
            (hf, t)
        } else {
            (shape, values)
        };
        let bytes = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.tensors.push((key, shape, bytes));
    }
}

/// Writes `model`'s weights to `path` (one safetensors file).
pub fn save_weights(model: &Qwen3Vl, path: &Path) -> Result<(), SaveError> {
    let v = &model.config.vision;
    let mut collector = Collector {
        path: Vec::new(),
        patch: [v.in_channels, v.temporal_patch_size, v.patch_size, v.patch_size],
        tensors: Vec::new(),
    };
    model.visit(&mut collector);
    let mut views = Vec::with_capacity(collector.tensors.len());
    for (name, shape, bytes) in &collector.tensors {
        let view = TensorView::new(Dtype::F32, shape.clone(), bytes)
            .map_err(|e| SaveError::weights(path, format!("`{name}`: {e}")))?;
        views.push((name.clone(), view));
    }
    safetensors::serialize_to_file(views, None, path).map_err(|e| SaveError::weights(path, e.to_string()))
}
