#!/usr/bin/env python3
"""Reference fixtures for the burn port of Qwen3-VL (crates/model), made with HF transformers.

  pip install torch transformers safetensors
  python3 scripts/make_qwen3vl_fixtures.py

For each configuration below it builds a small random `Qwen3VLForConditionalGeneration`, saves it
as an HF model directory (config.json + safetensors, in the configuration's dtype; one of them
sharded with an index) under tests/fixtures/qwen3vl/<name>/, and writes
  inputs_text.safetensors   input_ids [1, L]
  inputs_image.safetensors  input_ids [1, L], pixel_values [N, C*T*P*P], image_grid_thw [n, 3]
  expected.safetensors      logits_text / logits_image [1, L, vocab] (float32),
                            position_ids_image [3, 1, L], generated_text [1, G] (greedy)
The reference runs in float32 on the saved (possibly bf16 / f16-rounded) weights with eager
attention. The Rust tests read these files; they never run Python.
"""
import json
import os
import shutil

import torch
from safetensors.torch import save_file
from transformers import Qwen3VLConfig, Qwen3VLForConditionalGeneration

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OUT = os.path.join(ROOT, "tests", "fixtures", "qwen3vl")

VOCAB = 256
IMAGE, VIDEO, VSTART, VEND = 250, 251, 248, 249

CONFIGS = {
    # GQA 2:1, tied head, one DeepStack layer, float32, one file.
    "tied_gqa2": dict(dtype=torch.float32, shard=False, text=dict(
        hidden_size=64, intermediate_size=128, num_hidden_layers=2, num_attention_heads=4,
        num_key_value_heads=2, head_dim=16, mrope_section=[4, 2, 2]),
        vision=dict(depth=2, deepstack_visual_indexes=[0]), tie=True),
    # No GQA, untied head, two DeepStack layers, other mrope sections, bfloat16 weights.
    "untied_mha_bf16": dict(dtype=torch.bfloat16, shard=False, text=dict(
        hidden_size=48, intermediate_size=96, num_hidden_layers=3, num_attention_heads=4,
        num_key_value_heads=4, head_dim=12, mrope_section=[2, 2, 2]),
        vision=dict(depth=3, deepstack_visual_indexes=[0, 2]), tie=False),
    # GQA 4:1, tied, float16 weights, sharded checkpoint with an index.
    "gqa4_f16_sharded": dict(dtype=torch.float16, shard=True, text=dict(
        hidden_size=64, intermediate_size=112, num_hidden_layers=2, num_attention_heads=4,
        num_key_value_heads=1, head_dim=16, mrope_section=[2, 3, 3]),
        vision=dict(depth=2, deepstack_visual_indexes=[1]), tie=True),
}


def build(spec):
    t = spec["text"]
    text_config = dict(
        vocab_size=VOCAB, hidden_size=t["hidden_size"], intermediate_size=t["intermediate_size"],
        num_hidden_layers=t["num_hidden_layers"], num_attention_heads=t["num_attention_heads"],
        num_key_value_heads=t["num_key_value_heads"], head_dim=t["head_dim"], rms_norm_eps=1e-6,
        max_position_embeddings=512,
        rope_parameters={"rope_type": "default", "rope_theta": 10000.0, "mrope_section": t["mrope_section"],
                         "mrope_interleaved": True},
    )
    v = spec["vision"]
    vision_config = dict(
        depth=v["depth"], hidden_size=32, intermediate_size=64, num_heads=2, in_channels=3, patch_size=4,
        temporal_patch_size=2, spatial_merge_size=2, out_hidden_size=t["hidden_size"],
        num_position_embeddings=16, deepstack_visual_indexes=v["deepstack_visual_indexes"],
    )
    config = Qwen3VLConfig(text_config=text_config, vision_config=vision_config, image_token_id=IMAGE,
                           video_token_id=VIDEO, vision_start_token_id=VSTART, vision_end_token_id=VEND,
                           tie_word_embeddings=spec["tie"])
    config._attn_implementation = "eager"
    model = Qwen3VLForConditionalGeneration(config).eval()
    # Random init is tiny; give the weights some spread so differences show.
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "norm" in name:
                p.copy_(1.0 + 0.1 * torch.randn_like(p))
            else:
                p.copy_(0.08 * torch.randn_like(p))
    return model


def image_inputs(grids, generator):
    """Prompt `text <vs> IMG×n <ve> text ...` per image, random pixel values."""
    ids = [10, 11, 12]
    pixels = []
    for t, h, w in grids:
        ids += [VSTART] + [IMAGE] * (t * h * w // 4) + [VEND] + [20 + len(pixels), 30]
        pixels.append(torch.randn(t * h * w, 3 * 2 * 4 * 4, generator=generator))
    ids += [40, 41]
    return torch.tensor([ids]), torch.cat(pixels), torch.tensor(grids)


def main():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(1)
    for name, spec in CONFIGS.items():
        model = build(spec)
        out = os.path.join(OUT, name)
        shutil.rmtree(out, ignore_errors=True)
        os.makedirs(out)
        # The reference runs in float32 on weights rounded to the checkpoint's dtype (buffers such
        # as RoPE's inverse frequencies stay float32, as in a float32 run).
        with torch.no_grad():
            for p in model.parameters():
                p.copy_(p.to(spec["dtype"]).to(torch.float32))
        text_ids = torch.tensor([[5, 17, 99, 3, 200, 42, 7, 7, 128, 64, 1, 2]])
        image_ids, pixel_values, grid = image_inputs([(1, 4, 6), (1, 4, 4)], g)
        mm_types = (image_ids == IMAGE).int()
        with torch.no_grad():
            logits_text = model(input_ids=text_ids).logits
            logits_image = model(input_ids=image_ids, pixel_values=pixel_values, image_grid_thw=grid,
                                 mm_token_type_ids=mm_types).logits
            position_ids, _ = model.model.get_rope_index(image_ids, mm_types, image_grid_thw=grid)
            generated = model.generate(input_ids=text_ids, max_new_tokens=8, do_sample=False,
                                       eos_token_id=None, pad_token_id=0)[:, text_ids.shape[1]:]
        model.to(spec["dtype"]).save_pretrained(out, safe_serialization=True,
                                                max_shard_size="100KB" if spec["shard"] else "50GB")
        save_file({"input_ids": text_ids.to(torch.int64)}, os.path.join(out, "inputs_text.safetensors"))
        save_file({"input_ids": image_ids.to(torch.int64), "pixel_values": pixel_values.float().contiguous(),
                   "image_grid_thw": grid.to(torch.int64)}, os.path.join(out, "inputs_image.safetensors"))
        save_file({"logits_text": logits_text.float().contiguous(), "logits_image": logits_image.float().contiguous(),
                   "position_ids_image": position_ids.to(torch.int64).contiguous(),
                   "generated_text": generated.to(torch.int64).contiguous()},
                  os.path.join(out, "expected.safetensors"))
        for junk in ["generation_config.json"]:
            path = os.path.join(out, junk)
            if os.path.exists(path):
                os.remove(path)
        size = sum(os.path.getsize(os.path.join(out, f)) for f in os.listdir(out))
        print(f"{name}: {sorted(os.listdir(out))}, {size / 1024:.0f} KiB")
    with open(os.path.join(OUT, "README.md"), "w") as f:
        f.write("# Qwen3-VL parity fixtures\n\nMade by `scripts/make_qwen3vl_fixtures.py` with transformers "
                f"{__import__('transformers').__version__} and torch {torch.__version__}: small random "
                "Qwen3-VL models as HF model directories, their inputs, and transformers' logits, 3D position "
                "ids and greedy tokens (float32, eager attention). Regenerate with the script; do not edit.\n")


if __name__ == "__main__":
    main()
