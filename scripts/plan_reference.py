#!/usr/bin/env python3
"""PyTorch timing reference of one SPAN-Nav planning step (`PlannerSession::step`,
crates/model/src/span_nav/planner.rs), the twin of `cargo bench -p model --bench span_nav_plan`.

  python3 scripts/plan_reference.py --model tiny --tokens 1 --threads 2

Builds SPAN-Nav with random weights on the bench's shapes and times `--steps` planning steps after
a history of 10 (progress on stderr), printing one JSON line with the median milliseconds per
step. A step, as the Rust session runs it: the current frame through the vision tower (once), the
previous step's merged tokens and DeepStack features pooled `p x p` into history, `K` = 8 history
frames (every step's pooled tokens are kept; the newest 8 are used, where the Rust session samples
8 of them, the same count), the prefix `[40 prompt tokens][8 pooled frames][current frame][2
suffix tokens][N spatial queries]` on a KV cache, `z_out = H2O(h_out)`, the occupancy logits
`Dec(z_out)`, then `[O2H(z_out)][action query]` on the cache and the action head. No gradients;
float32, CPU. The modules are `scripts/stage_reference.py`'s (transformers' Qwen3-VL and the
restated heads and VQ-VAE).

The shapes restate crates/model/benches/span_nav_plan.rs: `SpanNavConfig::default()` (projector
256 wide, 4 heads, one part; action head 256 wide, 3 layers; 8 waypoints; history pooling 2),
the VQ-VAE of 16 height slices on a 120 x 80 grid (channels 16, multipliers 1, 2, 2, latent 32,
128 codes), and two VLMs: `tiny` (text 64 wide, 2 layers; vision 32 wide, 2 layers, patch 8;
96 x 96 frames) and `2b_2layers` (Qwen3-VL-2B's layers, 2 text and 2 vision; 224 x 224 frames),
both with a vocabulary of 1024.
"""
import argparse
import json
import os
import sys

import torch
from transformers import Qwen3VLConfig
from transformers import logging as hf_logging
from transformers.cache_utils import DynamicCache

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from stage_reference import SpanNav, pool_matrix  # noqa: E402
from timing import add_timing_arguments, time_steps  # noqa: E402

MARKERS = {"image_token_id": 1000, "video_token_id": 1001, "vision_start_token_id": 1002,
           "vision_end_token_id": 1003, "tie_word_embeddings": True}
SHAPES = {
    "tiny": ({"vocab_size": 1024, "hidden_size": 64, "intermediate_size": 128, "num_hidden_layers": 2,
              "num_attention_heads": 4, "num_key_value_heads": 2, "head_dim": 16, "rope_theta": 10000.0,
              "rope_scaling": {"rope_type": "default", "mrope_section": [4, 2, 2], "mrope_interleaved": True}},
             {"depth": 2, "hidden_size": 32, "intermediate_size": 64, "num_heads": 2, "patch_size": 8,
              "temporal_patch_size": 2, "spatial_merge_size": 2, "out_hidden_size": 64,
              "num_position_embeddings": 144, "deepstack_visual_indexes": [0]}, 96),
    "2b_2layers": ({"vocab_size": 1024, "hidden_size": 2048, "intermediate_size": 6144, "num_hidden_layers": 2,
                    "num_attention_heads": 16, "num_key_value_heads": 8, "head_dim": 128, "rope_theta": 5000000.0,
                    "rope_scaling": {"rope_type": "default", "mrope_section": [24, 20, 20],
                                     "mrope_interleaved": True}},
                   {"depth": 2, "hidden_size": 1024, "intermediate_size": 4096, "num_heads": 16, "patch_size": 16,
                    "temporal_patch_size": 2, "spatial_merge_size": 2, "out_hidden_size": 2048,
                    "num_position_embeddings": 2304, "deepstack_visual_indexes": [0, 1]}, 224),
}
HISTORY, PROMPT, SUFFIX, POOL = 8, 40, 2, 2


def config(tokens):
    """The `SpanNavConfig::default()` and VQ-VAE of the Rust bench, as stage_reference's dicts."""
    span = {"spatial_tokens": tokens, "views": 1, "waypoints": 8, "history": {"frames": HISTORY, "pool": POOL},
            "projector": {"width": 256, "heads": 4, "parts": 1}, "action_head": {"hidden": 256, "layers": 3}}
    vqvae = {"height_slices": 16, "grid": [120, 80], "channels": 16, "channel_mult": [1, 2, 2], "res_blocks": 1,
             "latent_dim": 32, "codes": 128, "beta": 1.0}
    return {"span_nav": span, "vqvae": {"model": vqvae}}


class Session:
    """planner.rs `PlannerSession` with the newest `HISTORY` pooled frames as its history."""

    def __init__(self, model, image):
        self.model, self.history, self.last = model, [], None
        v = model.vlm.config.vision_config
        side = image // v.patch_size
        self.grid_thw = torch.tensor([[1, side, side]])
        self.merged_side = side // v.spatial_merge_size
        self.matrix, grid = pool_matrix(self.merged_side, self.merged_side, POOL)
        self.pooled_tokens = grid[0] * grid[1]
        self.prefix, self.suffix = list(range(PROMPT)), [PROMPT + 1, PROMPT + 2]

    def step(self, pixels):
        m = self.model
        merged, deep = m.encode_frames(pixels, self.grid_thw)
        current = (merged[0], [d[0] for d in deep])
        if self.last is not None:
            tokens, levels = self.last
            self.history.append((self.matrix @ tokens, [self.matrix @ d for d in levels]))
        self.last = current
        frames = self.history[-HISTORY:] + [current]
        k = len(frames) - 1
        ages = [k - f for f in range(k)] + [0]
        visual = torch.cat([t + m.view_embed[0] + m.time_embed[a] for (t, _), a in zip(frames, ages)])
        deepstack = [torch.cat([levels[i] for _, levels in frames]) for i in range(len(current[1]))]
        counts = [self.pooled_tokens] * k + [merged.shape[1]]
        table, index, mask = m.embed([[self.prefix, *counts, self.suffix, "query", "input", "action"]], visual)
        s, n = index.shape[1], m.n
        query = s - 2 * n - 1
        cache = DynamicCache(config=m.vlm.config.text_config)
        h = m.run(table, index, mask, deepstack, list(range(query + n)), cache)
        z_out = m.h2o(h[:, query:query + n])
        logits = m.occ.decode(z_out)
        table = torch.cat([table, m.o2h(z_out).reshape(n, -1)])
        e_act = m.run(table, index, mask, deepstack, list(range(query + n, s)), cache)[:, -1]
        return m.action_head(e_act), logits


def main(args):
    torch.manual_seed(0)
    if args.threads:
        torch.set_num_threads(args.threads)
    text, vision, image = SHAPES[args.model]
    vlm = Qwen3VLConfig.from_dict({**MARKERS, "text_config": text, "vision_config": vision},
                                  attn_implementation=args.attn)
    model = SpanNav(vlm, config(args.tokens)).eval()
    session = Session(model, image)
    v = vlm.vision_config
    patches = (image // v.patch_size) ** 2
    frame = lambda: torch.randn(patches, v.in_channels * v.temporal_patch_size * v.patch_size ** 2)
    with torch.no_grad():
        for _ in range(10):
            session.step(frame())
        pixels = frame()
        (trajectory, _), median, fastest = time_steps(lambda: session.step(pixels), args.warmup, args.steps)
    assert trajectory.shape == (1, 8, 3)
    print(json.dumps({"framework": "pytorch", "torch": torch.__version__, "model": args.model, "tokens": args.tokens,
                      "attn": args.attn, "threads": torch.get_num_threads(),
                      "median_ms_per_step": round(1000 * median, 2), "min_ms_per_step": round(1000 * fastest, 2),
                      "steps": args.steps}))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", choices=sorted(SHAPES), default="tiny")
    parser.add_argument("--tokens", type=int, default=1, help="N, the spatial tokens")
    add_timing_arguments(parser)
    args = parser.parse_args()
    hf_logging.set_verbosity_error()
    main(args)
