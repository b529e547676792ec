#!/usr/bin/env python3
"""PyTorch timing reference of one SPAN-Nav training step (crates/train/src/span/step.rs).

  python3 scripts/stage_reference.py bench --model tiny --stage 1 --threads 2

`bench` builds SPAN-Nav with random weights, trains `--steps` optimizer steps (after `--warmup`)
on random inputs of the shapes `cargo bench -p train --bench stage_step` reads from its world,
and prints one JSON line with the median milliseconds per step and `gflop_per_step`, the matrix
products and convolutions of one step's forward and backward by torch's `FlopCounterMode`
(progress goes to stderr). Values do not match the Rust model's; the computation does (layer
shapes, token counts, losses, optimizer), so the Rust step can be given as a ratio to this one.
float32, CPU.

The VLM is transformers' `Qwen3VLForConditionalGeneration` (our port, crates/model/src/qwen3vl,
has its shapes): its vision tower (`model.visual`), text model (`model.language_model`, called on
`inputs_embeds` with DeepStack's `visual_pos_masks` / `deepstack_visual_embeds` and a
`DynamicCache`) and tied LM head. The occupancy VQ-VAE and the Lovasz hinge are
`scripts/vqvae_reference.py`'s. Restated here:

- crates/model/src/span_nav/model.rs: the navigation forward. A row is `[prefix][history frames,
  oldest first][current frame][suffix][N spatial query][N spatial input][action query]`, each
  frame in `<vision_start> ... <vision_end>`; positions are gathered from one table
  `[zero][text embeddings][visual tokens + view and time embeddings][spatial queries][action
  query][spatial inputs]`. Teacher forcing (stage 1): `z_in = Enc(O_GT)` with gradient, one pass.
  Student forcing (stage 2): the prefix (through the spatial queries) runs on a KV cache, then
  `[spatial input = O2H(z_out)][action query]` continue on it. `L_latent`'s target
  `z_target = Enc(O_GT)` is stage 1's `z_in` detached (one encoder pass); stage 2 has none. The
  QA path: `[question][frame][suffix][answer]`, the answer tokens' logits through the LM head.
- crates/model/src/span_nav/projector.rs: O2H and H2O (one cross-attention each, `parts` per
  token), the action head (linear layers with GELU between), learned vectors (normal, sigma 0.02).
- crates/model/src/span_nav/history.rs: `pool_matrix`, the p x p average pooling of a history
  frame's merged tokens (and its DeepStack features) as a matrix; edge windows cover fewer tokens
  (a 3 x 3 grid pools to 2 x 2).
- crates/model/src/span_nav/sequence.rs: the token layout.
- crates/model/src/span_nav/config.rs: the `[span_nav]` defaults that configs/tiny.toml leaves out.
- crates/train/src/span/batch.rs: one vision pass over all navigation rows' frames, one over the
  QA rows' frames; history frames pooled, the current one at full resolution.
- crates/train/src/span/losses.rs and crates/train/src/config.rs (`StageLossWeights`, all 1):
  `L_occ` = BCE + per-sample Lovasz hinge of `Dec(z_out)`, `L_latent` = MSE(z_out, z_target)
  (stage 1), `L_act` = squared error summed over (x, y, theta), mean over rows and waypoints,
  `L_qa` = cross entropy of the answer tokens.
- crates/train/src/span/step.rs: forward, loss (host copies, checked finite), backward, global-norm
  clip, AdamW with the heads (action query, view / time embeddings, action head, O2H, H2O, spatial
  queries) at `head_lr` and the rest at `lr`.
- crates/train/benches/stage_step.rs: the cases. `tiny`: configs/vlm/tiny.json, 16 navigation +
  4 QA rows. `2b_2layer`: configs/vlm/qwen3-vl-2b.json cut to 2 text and 2 vision layers
  (DeepStack after vision layer 0), 2 + 1 rows. Both: vocabulary 512, configs/tiny.toml's heads,
  VQ-VAE and `[stage1]` / `[stage2]` rates; every navigation row annotated, 4 history frames,
  96 x 96 frames of one camera.

Approximations: positions are `arange` on all three MRoPE axes (Qwen3-VL's 3D visual positions
cost the same to apply); rows have equal lengths, so nothing is padded and the attention mask is
the causal one (transformers builds it; the Rust model passes its layout's mask); the history
frames' pooling is one batched matmul where the Rust model runs one per frame.
"""
import argparse
import json
import math
import os
import statistics
import sys
import time
import tomllib

import torch
from torch.utils.flop_counter import FlopCounterMode
import torch.nn as nn
import torch.nn.functional as F
from transformers import Qwen3VLConfig, Qwen3VLForConditionalGeneration
from transformers import logging as hf_logging
from transformers.cache_utils import DynamicCache

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import vqvae_reference  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
IMAGE = 96  # the tiny world's camera, square
VOCAB = 512  # the project's BPE
# (VLM config, text layers, vision depth, DeepStack layers, navigation rows, QA rows); None keeps
# the config's value.
MODELS = {
    "tiny": ("configs/vlm/tiny.json", None, None, None, 16, 4),
    "2b_2layer": ("configs/vlm/qwen3-vl-2b.json", 2, 2, [0], 2, 1),
}
# crates/model/src/span_nav/config.rs defaults of what configs/tiny.toml does not set.
MAX_AGE = 64


# ----------------------------------------------------------------------------- configs
def vlm_config(model, attn):
    path, layers, depth, deepstack, _, _ = MODELS[model]
    with open(os.path.join(ROOT, path)) as f:
        raw = json.load(f)
    with open(os.path.join(ROOT, MODELS["tiny"][0])) as f:
        tiny = json.load(f)
    # `fit_to_tokenizer`: the vocabulary and marker ids are the BPE's (below 512).
    for key in ["image_token_id", "video_token_id", "vision_start_token_id", "vision_end_token_id"]:
        raw[key] = tiny[key]
    raw["text_config"]["vocab_size"] = VOCAB
    if layers is not None:
        raw["text_config"]["num_hidden_layers"] = layers
        raw["vision_config"]["depth"] = depth
        raw["vision_config"]["deepstack_visual_indexes"] = deepstack
    return Qwen3VLConfig.from_dict(raw, attn_implementation=attn)


def train_config():
    with open(os.path.join(ROOT, "configs", "tiny.toml"), "rb") as f:
        config = tomllib.load(f)
    span = config["span_nav"]
    assert span["spatial"] == "continuous" and span["occupancy"] and span["cot"], "the default variant"
    assert span["action_head"].get("modes", 1) == 1 and not span["action_head"].get("reads_latent", False)
    return config


# ----------------------------------------------------------------------------- heads
def learned(rows, width):
    return nn.Parameter(torch.randn(rows, width) * 0.02)


class CrossAttention(nn.Module):
    def __init__(self, width, heads):
        super().__init__()
        self.q_proj, self.k_proj = nn.Linear(width, width), nn.Linear(width, width)
        self.v_proj, self.o_proj = nn.Linear(width, width), nn.Linear(width, width)
        self.heads = heads

    def forward(self, queries, context):
        b, sq, width = queries.shape
        split = lambda t: t.reshape(b, t.shape[1], self.heads, width // self.heads).transpose(1, 2)
        q, k, v = split(self.q_proj(queries)), split(self.k_proj(context)), split(self.v_proj(context))
        out = F.scaled_dot_product_attention(q, k, v)
        return self.o_proj(out.transpose(1, 2).reshape(b, sq, width))


def cells(z):
    """`[B, C, x, y]` -> `[B, x*y, C]`."""
    b, c, x, y = z.shape
    return z.permute(0, 2, 3, 1).reshape(b, x * y, c)


class OccToHidden(nn.Module):
    def __init__(self, latent, tokens, hidden, width, heads, parts):
        super().__init__()
        c, x, y = latent
        self.cell_proj, self.cell_pos = nn.Linear(c, width), learned(x * y, width)
        self.norm, self.queries = nn.LayerNorm(width, eps=1e-6), learned(tokens * parts, width)
        self.attn, self.out_norm = CrossAttention(width, heads), nn.LayerNorm(width, eps=1e-6)
        self.out_fc1, self.out_fc2 = nn.Linear(parts * width, hidden), nn.Linear(hidden, hidden)
        self.parts = parts

    def forward(self, z):
        b = z.shape[0]
        context = self.norm(self.cell_proj(cells(z)) + self.cell_pos[None])
        q = self.queries[None].expand(b, -1, -1)
        x = q + self.attn(q, context)
        tokens = self.out_norm(x).reshape(b, self.queries.shape[0] // self.parts, -1)
        return self.out_fc2(F.gelu(self.out_fc1(tokens)))


class HiddenToOcc(nn.Module):
    def __init__(self, latent, hidden, width, heads, parts):
        super().__init__()
        c, x, y = latent
        self.in_proj, self.norm = nn.Linear(hidden, parts * width), nn.LayerNorm(width, eps=1e-6)
        self.cell_queries, self.attn = learned(x * y, width), CrossAttention(width, heads)
        self.mlp_norm = nn.LayerNorm(width, eps=1e-6)
        self.mlp_fc1, self.mlp_fc2 = nn.Linear(width, 2 * width), nn.Linear(2 * width, width)
        self.out_proj = nn.Linear(width, c)
        self.latent, self.parts, self.width = latent, parts, width

    def forward(self, hidden):
        b, n, _ = hidden.shape
        c, x, y = self.latent
        context = self.norm(self.in_proj(hidden).reshape(b, n * self.parts, self.width))
        q = self.cell_queries[None].expand(b, -1, -1)
        h = q + self.attn(q, context)
        h = h + self.mlp_fc2(F.gelu(self.mlp_fc1(self.mlp_norm(h))))
        return self.out_proj(h).reshape(b, x, y, c).permute(0, 3, 1, 2)


class ActionHead(nn.Module):
    def __init__(self, width_in, width, layers, waypoints):
        super().__init__()
        sizes = [width_in] + [width] * (layers - 1) + [waypoints * 3]
        self.layers = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes, sizes[1:]))
        self.waypoints = waypoints

    def forward(self, e_act):
        x = e_act
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i + 1 < len(self.layers):
                x = F.gelu(x)
        return x.reshape(-1, self.waypoints, 3)


def pool_matrix(gh, gw, p):
    """history.rs `pool_matrix`: `[ceil(gh/p) * ceil(gw/p), gh * gw]` and the pooled grid."""
    oh, ow = math.ceil(gh / p), math.ceil(gw / p)
    m = torch.zeros(oh * ow, gh * gw)
    for oy in range(oh):
        for ox in range(ow):
            ys, xs = range(oy * p, min((oy + 1) * p, gh)), range(ox * p, min((ox + 1) * p, gw))
            for yy in ys:
                for xx in xs:
                    m[oy * ow + ox, yy * gw + xx] = 1.0 / (len(ys) * len(xs))
    return m, (oh, ow)


# ----------------------------------------------------------------------------- layout
def lay_out(rows, markers, n):
    """sequence.rs `Layout` and model.rs `embed` for rows of equal length. A row is a list of
    segments: a list of token ids, an int (a frame of that many visual tokens), or "query",
    "input", "action". Returns the text ids, the table row of each position `[B, S]` (table:
    `[zero][text][visual][N queries][action query][B*N spatial inputs]`) and the visual mask."""
    slots = []
    for segments in rows:
        row = []
        for segment in segments:
            if isinstance(segment, int):
                row += [("text", markers[0])] + [("visual", 0)] * segment + [("text", markers[1])]
            elif isinstance(segment, str):
                row += [(segment, k) for k in range(1 if segment == "action" else n)]
            else:
                row += [("text", t) for t in segment]
        slots.append(row)
    assert len({len(r) for r in slots}) == 1, "rows of equal length (no padding)"
    text_ids = [v for row in slots for kind, v in row if kind == "text"]
    visual = sum(kind == "visual" for row in slots for kind, _ in row)
    text_base, visual_base = 1, 1 + len(text_ids)
    query_base = visual_base + visual
    count = {"text": 0, "visual": 0}
    index = []
    for r, row in enumerate(slots):
        for kind, k in row:
            if kind in count:
                index.append((text_base if kind == "text" else visual_base) + count[kind])
                count[kind] += 1
            else:
                index.append({"query": query_base + k, "action": query_base + n,
                              "input": query_base + n + 1 + r * n + k}[kind])
    mask = torch.tensor([[kind == "visual" for kind, _ in row] for row in slots])
    return torch.tensor(text_ids), torch.tensor(index).reshape(len(rows), -1), mask


# ----------------------------------------------------------------------------- model
class SpanNav(nn.Module):
    def __init__(self, vlm, config):
        super().__init__()
        span, vq = config["span_nav"], config["vqvae"]["model"]
        self.vlm = Qwen3VLForConditionalGeneration(vlm)
        hidden = vlm.text_config.hidden_size
        self.occ = vqvae_reference.OccVqVae(
            z=vq["height_slices"], grid=tuple(vq["grid"]), channels=vq["channels"], mult=tuple(vq["channel_mult"]),
            res_blocks=vq["res_blocks"], latent=vq["latent_dim"], codes=vq["codes"], beta=vq["beta"])
        latent = (vq["latent_dim"], *self.occ.sizes[-1])
        p, a = span["projector"], span["action_head"]
        self.n = span["spatial_tokens"]
        self.o2h = OccToHidden(latent, self.n, hidden, p["width"], p["heads"], p["parts"])
        self.h2o = HiddenToOcc(latent, hidden, p["width"], p["heads"], p["parts"])
        self.queries = learned(self.n, hidden)
        self.action_query = learned(1, hidden)
        self.view_embed = nn.Parameter(torch.zeros(span["views"], hidden))
        self.time_embed = nn.Parameter(torch.zeros(MAX_AGE + 1, hidden))
        self.action_head = ActionHead(hidden, a["hidden"], a["layers"], span["waypoints"])
        self.pool = span["history"]["pool"]
        self.markers = (vlm.vision_start_token_id, vlm.vision_end_token_id)

    def head_parameters(self):
        """step.rs `head_modules`: the parameters trained at `head_lr`."""
        modules = [self.action_head, self.o2h, self.h2o]
        return [self.action_query, self.view_embed, self.time_embed, self.queries] + [
            p for m in modules for p in m.parameters()]

    def encode_frames(self, pixels, grid_thw):
        """One vision pass: merged tokens `[F, h*w, hidden]` and the DeepStack levels alike."""
        out = self.vlm.model.visual(pixels, grid_thw=grid_thw)
        frames = grid_thw.shape[0]
        return (out.pooler_output.reshape(frames, -1, out.pooler_output.shape[-1]),
                [d.reshape(frames, -1, d.shape[-1]) for d in out.deepstack_features])

    def embed(self, rows, visual):
        """The table, the positions' table rows and the visual mask of `rows` over `visual`
        `[tokens, hidden]` (visual tokens in row order)."""
        text_ids, index, mask = lay_out(rows, self.markers, self.n)
        text = self.vlm.model.language_model.embed_tokens(text_ids)
        table = torch.cat([text.new_zeros(1, text.shape[1]), text, visual, self.queries, self.action_query])
        return table, index, mask

    def run(self, table, index, mask, deepstack, cols, cache=None):
        """The decoder over columns `cols` of the layout (after the cached ones)."""
        b = index.shape[0]
        embeds = table[index[:, cols].reshape(-1)].reshape(b, len(cols), -1)
        positions = torch.tensor(cols)[None, None].expand(3, b, -1)
        inside = mask[:, cols]
        ds = {}
        if inside.any():
            keep = torch.zeros_like(mask)
            keep[:, cols] = inside
            keep = keep[mask]
            ds = {"visual_pos_masks": inside, "deepstack_visual_embeds": [d[keep] for d in deepstack]}
        out = self.vlm.model.language_model(inputs_embeds=embeds, position_ids=positions, cache=cache,
                                            use_cache=cache is not None, **ds)
        return out.last_hidden_state

    def forward(self, nav, teacher):
        """model.rs `SpanNav::forward`: trajectory, z_out, occupancy logits and z_target."""
        merged, deep = self.encode_frames(nav["pixels"], nav["grid_thw"])
        b, k = nav["prefix"].shape[0], nav["history"]
        frames = merged.shape[0] // b
        matrix, grid = pool_matrix(*nav["grid"], self.pool)

        def row_tokens(t):  # [B*F, T, H] -> [B * (K*T' + T), H]: pooled history, then current
            t = t.reshape(b, frames, *t.shape[1:])
            pooled = (matrix @ t[:, :k]).flatten(1, 2)
            return torch.cat([pooled, t[:, k:].flatten(1, 2)], 1).flatten(0, 1)

        tokens = [grid[0] * grid[1]] * k + [merged.shape[1]] * (frames - k)
        ages = torch.cat([torch.full((count,), k - f if f < k else 0) for f, count in enumerate(tokens)]).repeat(b)
        views = torch.zeros_like(ages)  # one camera
        visual = row_tokens(merged) + self.view_embed[views] + self.time_embed[ages]
        deepstack = [row_tokens(d) for d in deep]
        rows = [[p.tolist(), *tokens, s.tolist(), "query", "input", "action"]
                for p, s in zip(nav["prefix"], nav["suffix"])]
        table, index, mask = self.embed(rows, visual)
        s = index.shape[1]
        query = s - 2 * self.n - 1  # the first spatial query's column: the tail is [N][N][1]
        occupancy = nav["occupancy"]
        z_target = None  # L_latent's target, stage 1 only: the input's encoding, detached
        to_rows = lambda h: h.reshape(b * self.n, -1)
        if teacher:
            z_in = self.occ.encode(occupancy)
            z_target = z_in.detach()
            table = torch.cat([table, to_rows(self.o2h(z_in))])
            h = self.run(table, index, mask, deepstack, list(range(s)))
            z_out = self.h2o(h[:, query:query + self.n])
            e_act = h[:, s - 1]
        else:
            cache = DynamicCache(config=self.vlm.config.text_config)
            prefix_end = query + self.n
            h = self.run(table, index, mask, deepstack, list(range(prefix_end)), cache)
            z_out = self.h2o(h[:, query:query + self.n])
            table = torch.cat([table, to_rows(self.o2h(z_out))])
            e_act = self.run(table, index, mask, deepstack, list(range(prefix_end, s)), cache)[:, -1]
        return {"trajectory": self.action_head(e_act), "z_out": z_out, "logits": self.occ.decode(z_out),
                "z_target": z_target}

    def qa_forward(self, qa):
        """model.rs `qa_forward`: `[answer tokens, vocab]` logits."""
        merged, deep = self.encode_frames(qa["pixels"], qa["grid_thw"])
        answer = qa["answer"].shape[1]
        rows = [[q.tolist(), merged.shape[1], s.tolist(), a.tolist()]
                for q, s, a in zip(qa["question"], qa["suffix"], qa["answer"])]
        table, index, mask = self.embed(rows, merged.flatten(0, 1))
        b, s = index.shape
        h = self.run(table, index, mask, [d.flatten(0, 1) for d in deep], list(range(s)))
        return self.vlm.lm_head(h[:, s - 1 - answer:s - 1].reshape(b * answer, -1))


# ----------------------------------------------------------------------------- inputs
def random_frames(vlm, count):
    """`count` random 96 x 96 frames patchified: `[count * h * w, C * T * P * P]`, grids `[t, h, w]`."""
    v = vlm.vision_config
    side = IMAGE // v.patch_size
    pixels = torch.randn(count * side * side, v.in_channels * v.temporal_patch_size * v.patch_size ** 2)
    return pixels, torch.tensor([[1, side, side]] * count), (side // v.spatial_merge_size,) * 2


def inputs(vlm, config, args, nav_rows, qa_rows):
    span, vq = config["span_nav"], config["vqvae"]["model"]
    k = span["history"]["frames"]
    tokens = lambda rows, n: torch.randint(0, VOCAB, (rows, n))
    pixels, grid_thw, grid = random_frames(vlm, nav_rows * (k + 1) * span["views"])
    nav = {"pixels": pixels, "grid_thw": grid_thw, "grid": grid, "history": k * span["views"],
           "prefix": tokens(nav_rows, args.prefix_tokens), "suffix": tokens(nav_rows, args.suffix_tokens),
           "occupancy": (torch.rand(nav_rows, vq["height_slices"], *vq["grid"]) < 0.1).float(),
           "trajectory": torch.randn(nav_rows, span["waypoints"], 3)}
    pixels, grid_thw, _ = random_frames(vlm, qa_rows)
    qa = {"pixels": pixels, "grid_thw": grid_thw, "question": tokens(qa_rows, args.question_tokens),
          "suffix": tokens(qa_rows, args.qa_suffix_tokens), "answer": tokens(qa_rows, args.answer_tokens)}
    return nav, qa


# ----------------------------------------------------------------------------- step
def stage_losses(stage, out, nav, qa_logits, qa):
    """losses.rs `stage_loss` (every weight 1; every row annotated)."""
    occupancy = nav["occupancy"]
    terms = {"act": (out["trajectory"] - nav["trajectory"]).pow(2).sum(2).mean(),
             "occ": F.binary_cross_entropy_with_logits(out["logits"], occupancy)
             + vqvae_reference.lovasz_hinge(out["logits"], occupancy, True)}
    if stage == 1:
        terms["latent"] = (out["z_out"] - out["z_target"]).pow(2).mean()
    terms["qa"] = F.cross_entropy(qa_logits, qa["answer"].reshape(-1))
    return terms


def train_step(model, optimizer, stage, nav, qa, clip):
    """step.rs `StageStep::train` with one micro-batch; returns the terms' values."""
    optimizer.zero_grad(set_to_none=True)
    out = model(nav, teacher=stage == 1)
    terms = stage_losses(stage, out, nav, model.qa_forward(qa), qa)
    total = sum(terms.values())
    values = {"loss": total.item(), **{name: t.item() for name, t in terms.items()}}
    bad = [name for name, v in values.items() if not math.isfinite(v)]
    if bad:
        raise RuntimeError(f"non-finite loss terms: {bad} in {values}")
    total.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), clip)
    optimizer.step()
    return values


def bench(args):
    torch.manual_seed(0)
    if args.threads:
        torch.set_num_threads(args.threads)
    config = train_config()
    run = config[f"stage{args.stage}"]
    vlm = vlm_config(args.model, args.attn)
    model = SpanNav(vlm, config).train()
    heads = {id(p) for p in model.head_parameters()}
    backbone = [p for p in model.parameters() if id(p) not in heads]
    optimizer = torch.optim.AdamW(
        [{"params": backbone, "lr": run["optim"]["lr"]}, {"params": model.head_parameters(), "lr": run["head_lr"]}],
        weight_decay=run["optim"]["weight_decay"])
    nav, qa = inputs(vlm, config, args, *MODELS[args.model][4:])
    # One step under torch's FLOP counter first: the matrix products and convolutions of the
    # forward and backward passes (element-wise work and the optimizer are not counted).
    with FlopCounterMode(display=False) as counter:
        train_step(model, optimizer, args.stage, nav, qa, run["optim"]["grad_clip"])
    flops = counter.get_total_flops()
    times = []
    for i in range(args.warmup + args.steps):
        start = time.perf_counter()
        values = train_step(model, optimizer, args.stage, nav, qa, run["optim"]["grad_clip"])
        elapsed = time.perf_counter() - start
        if i >= args.warmup:
            times.append(elapsed)
        terms = " ".join(f"{k} {v:.4f}" for k, v in values.items())
        print(f"step {i}{' (warm-up)' if i < args.warmup else ''}: {1000 * elapsed:.1f} ms, {terms}", file=sys.stderr)
    print(json.dumps({"framework": "pytorch", "torch": torch.__version__, "model": args.model, "stage": args.stage,
                      "attn": args.attn, "threads": torch.get_num_threads(),
                      "median_ms_per_step": round(1000 * statistics.median(times), 1),
                      "min_ms_per_step": round(1000 * min(times), 1), "steps": args.steps,
                      "gflop_per_step": round(flops / 1e9, 2)}))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    b = sub.add_parser("bench")
    b.add_argument("--model", choices=sorted(MODELS), default="tiny")
    b.add_argument("--stage", type=int, choices=[1, 2], default=1)
    b.add_argument("--threads", type=int, default=0, help="torch.set_num_threads (0: torch's default)")
    b.add_argument("--steps", type=int, default=10)
    b.add_argument("--warmup", type=int, default=2)
    b.add_argument("--attn", choices=["sdpa", "eager"], default="sdpa", help="transformers' attention")
    b.add_argument("--prefix-tokens", type=int, default=20)
    b.add_argument("--suffix-tokens", type=int, default=12)
    b.add_argument("--question-tokens", type=int, default=12)
    b.add_argument("--qa-suffix-tokens", type=int, default=4)
    b.add_argument("--answer-tokens", type=int, default=6)
    args = parser.parse_args()
    hf_logging.set_verbosity_error()
    bench(args)
