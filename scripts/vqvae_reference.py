#!/usr/bin/env python3
"""PyTorch reference for the occupancy VQ-VAE (crates/occ-vqvae).

  python3 scripts/vqvae_reference.py fixtures   # writes tests/fixtures/vqvae-losses.json
  python3 scripts/vqvae_reference.py bench      # ms per training step, batch 8, default config
  python3 scripts/vqvae_reference.py conv-bench # ms per 3x3 convolution, forward and backward

`fixtures`: BCE with logits (torch's own) and the binary Lovasz hinge (the reference algorithm of
bermanmaxim/LovaszSoftmax, `lovasz_losses.py`, restated below) on seeded random inputs, in
float64, with their gradients by autograd. The Rust tests read the JSON; they never run Python.

`bench`: the same architecture as `occ_vqvae::model` (stem conv, per level ResNet blocks with
GroupNorm + SiLU and a stride-2 conv, mid block, norm + SiLU + conv to the latent; vector
quantizer with straight-through; the mirrored decoder with nearest upsampling) trained one AdamW
step at a time on random occupancy, median over steps. Needs `pip install torch` (CPU).

`conv-bench`: forward and backward of the single 3x3 convolutions that `cargo bench -p occ-vqvae
--bench conv` times (the same shapes, the loss sum(y^2)), median over runs.
"""
import argparse
import json
import os
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


# ----------------------------------------------------------------------------- losses
def lovasz_grad(gt_sorted):
    p = len(gt_sorted)
    gts = gt_sorted.sum()
    intersection = gts - gt_sorted.cumsum(0)
    union = gts + (1 - gt_sorted).cumsum(0)
    jaccard = 1.0 - intersection / union
    if p > 1:
        jaccard[1:p] = jaccard[1:p] - jaccard[0:-1]
    return jaccard


def lovasz_hinge_flat(logits, labels):
    if len(labels) == 0:
        return logits.sum() * 0.0
    signs = 2.0 * labels.to(logits.dtype) - 1.0
    errors = 1.0 - logits * signs
    errors_sorted, perm = torch.sort(errors, dim=0, descending=True)
    gt_sorted = labels[perm]
    grad = lovasz_grad(gt_sorted)
    return torch.dot(F.relu(errors_sorted), grad)


def lovasz_hinge(logits, labels, per_image):
    if per_image:
        losses = [lovasz_hinge_flat(l.reshape(-1), t.reshape(-1)) for l, t in zip(logits, labels)]
        return sum(losses) / len(losses)
    return lovasz_hinge_flat(logits.reshape(-1), labels.reshape(-1))


def case(name, logits, labels):
    out = {"name": name, "shape": list(logits.shape), "logits": logits.reshape(-1).tolist(),
           "labels": labels.reshape(-1).tolist()}
    for key, fn in [
        ("bce", lambda x: F.binary_cross_entropy_with_logits(x, labels)),
        ("lovasz_per_sample", lambda x: lovasz_hinge(x, labels, True)),
        ("lovasz_whole", lambda x: lovasz_hinge(x, labels, False)),
    ]:
        x = logits.clone().requires_grad_(True)
        value = fn(x)
        value.backward()
        out[key] = value.item()
        out[key + "_grad"] = x.grad.reshape(-1).tolist()
    return out


def fixtures():
    g = torch.Generator().manual_seed(20261212)
    cases = []
    # A batch of occupancy-like grids [B, Z, X, Y]; sample 1 has no occupied voxel.
    logits = torch.randn(3, 2, 4, 3, generator=g, dtype=torch.float64) * 2.0
    labels = (torch.rand(3, 2, 4, 3, generator=g) < 0.3).double()
    labels[1] = 0.0
    cases.append(case("batch_with_empty_sample", logits, labels))
    # Large logits: BCE must stay finite and exact.
    logits = torch.tensor([[40.0, -35.0, 0.0, 12.5, -80.0, 3.0]], dtype=torch.float64)
    labels = torch.tensor([[1.0, 0.0, 1.0, 0.0, 1.0, 1.0]], dtype=torch.float64)
    cases.append(case("extreme_logits", logits, labels))
    # Every voxel occupied in one sample.
    logits = torch.randn(2, 10, generator=g, dtype=torch.float64)
    labels = torch.ones(2, 10, dtype=torch.float64)
    labels[1] = (torch.rand(10, generator=g) < 0.5).double()
    cases.append(case("all_positive_sample", logits, labels))
    path = os.path.join(ROOT, "tests", "fixtures", "vqvae-losses.json")
    with open(path, "w") as f:
        json.dump({"generator": "scripts/vqvae_reference.py fixtures", "torch": torch.__version__,
                   "cases": cases}, f, indent=1)
        f.write("\n")
    print(f"wrote {path}")


# ----------------------------------------------------------------------------- model
def norm(c):
    return nn.GroupNorm(c // 4 if c <= 32 else 32, c, eps=1e-6)


def conv3(cin, cout, stride=1):
    return nn.Conv2d(cin, cout, 3, stride=stride, padding=1)


class ResBlock(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.norm1, self.conv1 = norm(cin), conv3(cin, cout)
        self.norm2, self.conv2 = norm(cout), conv3(cout, cout)
        self.shortcut = nn.Conv2d(cin, cout, 1) if cin != cout else None

    def forward(self, x):
        h = self.conv1(F.silu(self.norm1(x)))
        h = self.conv2(F.silu(self.norm2(h)))
        return (self.shortcut(x) if self.shortcut is not None else x) + h


class OccVqVae(nn.Module):
    def __init__(self, z=16, grid=(120, 80), channels=32, mult=(1, 2, 4), res_blocks=1, latent=64,
                 codes=512, beta=1.0):
        super().__init__()
        ch = [m * channels for m in mult]
        self.sizes = [tuple(grid)]
        for _ in mult[1:]:
            x, y = self.sizes[-1]
            self.sizes.append(((x + 1) // 2, (y + 1) // 2))
        self.stem = conv3(z, channels)
        self.enc = nn.ModuleList()
        prev = channels
        for i, c in enumerate(ch):
            blocks = nn.ModuleList([ResBlock(prev if b == 0 else c, c) for b in range(res_blocks)])
            down = conv3(c, c, 2) if i + 1 < len(ch) else None
            self.enc.append(nn.ModuleList([blocks, down]) if down is not None else nn.ModuleList([blocks]))
            prev = c
        last = ch[-1]
        self.enc_mid, self.enc_norm, self.enc_out = ResBlock(last, last), norm(last), conv3(last, latent)
        self.codebook = nn.Parameter(torch.empty(codes, latent).uniform_(-1.0 / codes, 1.0 / codes))
        self.beta = beta
        self.dec_in, self.dec_mid = conv3(latent, last), ResBlock(last, last)
        self.dec = nn.ModuleList()
        prev = last
        for i in reversed(range(len(ch))):
            c = ch[i]
            blocks = nn.ModuleList([ResBlock(prev if b == 0 else c, c) for b in range(res_blocks)])
            up = conv3(c, c) if i > 0 else None
            self.dec.append(nn.ModuleList([blocks, up]) if up is not None else nn.ModuleList([blocks]))
            prev = c
        self.dec_norm, self.dec_out = norm(ch[0]), conv3(ch[0], z)

    def encode(self, x):
        h = self.stem(x)
        for level in self.enc:
            for block in level[0]:
                h = block(h)
            if len(level) > 1:
                h = level[1](h)
        return self.enc_out(F.silu(self.enc_norm(self.enc_mid(h))))

    def quantize(self, z):
        b, c, h, w = z.shape
        flat = z.permute(0, 2, 3, 1).reshape(-1, c)
        d = flat.pow(2).sum(1, keepdim=True) - 2 * flat @ self.codebook.t() + self.codebook.pow(2).sum(1)[None]
        q = self.codebook[d.detach().argmin(1)].reshape(b, h, w, c).permute(0, 3, 1, 2)
        loss = (q - z.detach()).pow(2).mean() + self.beta * (z - q.detach()).pow(2).mean()
        return z + (q - z).detach(), loss

    def decode(self, z):
        h = self.dec_mid(self.dec_in(z))
        depth = len(self.dec)
        for k, level in enumerate(self.dec):
            for block in level[0]:
                h = block(h)
            if len(level) > 1:
                h = level[1](F.interpolate(h, size=self.sizes[depth - 2 - k], mode="nearest"))
        return self.dec_out(F.silu(self.dec_norm(h)))


def bench(args):
    torch.manual_seed(0)
    torch.set_num_threads(args.threads or torch.get_num_threads())
    model = OccVqVae()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.01)
    x = (torch.rand(args.batch, 16, 120, 80) < 0.1).float()
    times = []
    for i in range(args.warmup + args.steps):
        start = time.perf_counter()
        z_q, vq = model.quantize(model.encode(x))
        logits = model.decode(z_q)
        loss = 10.0 * F.binary_cross_entropy_with_logits(logits, x) + lovasz_hinge(logits, x, True) + vq
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        if i >= args.warmup:
            times.append(time.perf_counter() - start)
    print(json.dumps({"framework": "pytorch", "torch": torch.__version__, "threads": torch.get_num_threads(),
                      "batch": args.batch, "median_ms_per_step": 1000 * statistics.median(times),
                      "min_ms_per_step": 1000 * min(times), "steps": args.steps}))


# (batch, C_in, C_out, (H, W), stride), as in crates/occ-vqvae/benches/conv.rs.
CONV_CASES = [(8, 32, 32, (120, 80), 1), (8, 16, 32, (120, 80), 1), (8, 64, 64, (60, 40), 1),
              (8, 32, 32, (120, 80), 2), (4, 16, 16, (60, 40), 1)]


def conv_bench(args):
    torch.manual_seed(0)
    torch.set_num_threads(args.threads or torch.get_num_threads())
    for batch, c_in, c_out, (h, w), stride in CONV_CASES:
        conv = nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1)
        x = torch.randn(batch, c_in, h, w, requires_grad=True)
        times = []
        for i in range(args.warmup + args.steps):
            start = time.perf_counter()
            conv.zero_grad()
            x.grad = None
            conv(x).pow(2).sum().backward()
            if i >= args.warmup:
                times.append(time.perf_counter() - start)
        print(json.dumps({"framework": "pytorch", "threads": torch.get_num_threads(),
                          "case": f"b{batch}_{c_in}to{c_out}_{h}x{w}_s{stride}",
                          "median_ms": 1000 * statistics.median(times)}))


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    sub.add_parser("fixtures")
    b = sub.add_parser("bench")
    b.add_argument("--batch", type=int, default=8)
    b.add_argument("--steps", type=int, default=10)
    b.add_argument("--warmup", type=int, default=2)
    b.add_argument("--threads", type=int, default=0)
    c = sub.add_parser("conv-bench")
    c.add_argument("--steps", type=int, default=10)
    c.add_argument("--warmup", type=int, default=2)
    c.add_argument("--threads", type=int, default=0)
    args = parser.parse_args()
    if args.command == "fixtures":
        fixtures()
    elif args.command == "bench":
        bench(args)
    else:
        conv_bench(args)
