#!/usr/bin/env python3
"""PyTorch timing reference of the text decoder at Qwen3-VL-2B's layer shape, the twin of
`cargo bench -p model --bench qwen3vl_decoder`.

  python3 scripts/decoder_reference.py --what prefill --threads 2
  python3 scripts/decoder_reference.py --what decode --threads 2

transformers' Qwen3-VL text model (`model.language_model` of `Qwen3VLForConditionalGeneration`)
with the bench's configuration: hidden 2048, 16 query and 8 key/value heads of 128, SwiGLU 6144,
interleaved MRoPE (24, 20, 20), 2 layers, a vocabulary of 1024, random weights. `prefill` runs
256 random input embeddings through it; `decode` is one step of one token on a KV cache that holds
those 256 (the step's token is cropped off after each step, as the Rust bench starts each from a copy
of it). Prints one JSON line with the median milliseconds per step (progress on stderr); float32,
CPU, no gradients.
"""
import argparse
import json
import os
import sys

import torch
from transformers import Qwen3VLConfig, Qwen3VLForConditionalGeneration
from transformers import logging as hf_logging
from transformers.cache_utils import DynamicCache

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from timing import add_timing_arguments, time_steps  # noqa: E402

SEQ = 256
TEXT = {"vocab_size": 1024, "hidden_size": 2048, "intermediate_size": 6144, "num_hidden_layers": 2,
        "num_attention_heads": 16, "num_key_value_heads": 8, "head_dim": 128, "rms_norm_eps": 1e-6,
        "attention_bias": False, "rope_theta": 5000000.0,
        "rope_scaling": {"rope_type": "default", "mrope_section": [24, 20, 20], "mrope_interleaved": True}}
# The vision tower is not run; it is the smallest the config allows.
VISION = {"depth": 1, "hidden_size": 32, "intermediate_size": 64, "num_heads": 2, "patch_size": 8,
          "out_hidden_size": 2048, "deepstack_visual_indexes": []}


def positions(start, count):
    """`continuation(start, count, [0])`: text positions on all three MRoPE axes."""
    return torch.arange(start, start + count)[None, None].expand(3, 1, -1)


def main(args):
    torch.manual_seed(0)
    if args.threads:
        torch.set_num_threads(args.threads)
    config = Qwen3VLConfig.from_dict({"text_config": TEXT, "vision_config": VISION}, attn_implementation=args.attn)
    text = Qwen3VLForConditionalGeneration(config).model.language_model.eval()
    embeds = torch.randn(1, SEQ, TEXT["hidden_size"])
    with torch.no_grad():
        if args.what == "prefill":
            step = lambda: text(inputs_embeds=embeds, position_ids=positions(0, SEQ)).last_hidden_state
        else:
            cache = DynamicCache(config=config.text_config)
            text(inputs_embeds=embeds, position_ids=positions(0, SEQ), past_key_values=cache, use_cache=True)
            one = embeds[:, :1]

            def step():
                out = text(inputs_embeds=one, position_ids=positions(SEQ, 1), past_key_values=cache,
                           use_cache=True).last_hidden_state
                cache.crop(-1)
                return out
        _, median, _ = time_steps(step, args.warmup, args.steps)
    tokens = SEQ if args.what == "prefill" else 1
    print(json.dumps({"framework": "pytorch", "torch": torch.__version__, "what": args.what, "attn": args.attn,
                      "threads": torch.get_num_threads(), "median_ms_per_step": round(1000 * median, 3),
                      "tokens_per_second": round(tokens / median, 1), "steps": args.steps}))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--what", choices=["prefill", "decode"], default="prefill")
    add_timing_arguments(parser)
    args = parser.parse_args()
    hf_logging.set_verbosity_error()
    main(args)
