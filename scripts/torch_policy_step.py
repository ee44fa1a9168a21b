#!/usr/bin/env python3
"""Times one AdamW training step of the gated keypoint transformer in PyTorch on the CPU: the
same architecture as `src/policy/model.rs` (default PolicyConfig: K = 15 + 4 tokens of 10
features since stop 36's depth tokens, `--feat 8` the 2D tokens the committed figure was
measured with, d_model 64, 2 heads, 1 pre-norm layer with a 2×d feed-forward, the softmax gate, an
MLP of 128, delta and gripper heads over a 10-step action chunk; 69,575 parameters, 69,447
with `--feat 8`) at batch 128, MSE + 0.5 BCE. `--chunk 1` is the single-step head (61,320 parameters).

It is the reference figure of issue 17 ("at most PyTorch's time per step"), printed as JSON for
`scripts/policy_step_vs_torch.sh`. Optional and never run in CI: it needs torch, installed in
its own virtual environment by that script.
"""
import argparse
import json
import math
import time

import torch
import torch.nn as nn


class Policy(nn.Module):
    def __init__(self, tokens=19, feat=8, d=64, heads=2, layers=1, hidden=128, gating=True, chunk=10):
        super().__init__()
        self.heads, self.gating = heads, gating
        self.embed = nn.Linear(feat, d)
        self.index = nn.Parameter(torch.randn(tokens, d) * 0.1)
        self.layers = nn.ModuleList()
        for _ in range(layers):
            self.layers.append(nn.ModuleDict({
                "ln1": nn.LayerNorm(d), "qkv": nn.Linear(d, 3 * d), "out": nn.Linear(d, d),
                "ln2": nn.LayerNorm(d), "ff1": nn.Linear(d, 2 * d), "ff2": nn.Linear(2 * d, d),
            }))
        self.lnf = nn.LayerNorm(d)
        self.gate = nn.Linear(d, 1)
        self.mlp1 = nn.Linear(d + 1, hidden)
        self.mlp2 = nn.Linear(hidden, hidden)
        self.delta = nn.Linear(hidden, 6 * chunk)
        self.grip = nn.Linear(hidden, chunk)

    def forward(self, tokens, glob):
        b, n, _ = tokens.shape
        z = self.embed(tokens) + self.index
        for l in self.layers:
            x = l["ln1"](z)
            q, k, v = l["qkv"](x).chunk(3, dim=-1)
            dh = q.shape[-1] // self.heads
            split = lambda t: t.reshape(b, n, self.heads, dh).transpose(1, 2)
            q, k, v = split(q), split(k), split(v)
            att = torch.softmax(q @ k.transpose(2, 3) / math.sqrt(dh), dim=-1)
            y = (att @ v).transpose(1, 2).reshape(b, n, -1)
            z = z + l["out"](y)
            z = z + l["ff2"](torch.relu(l["ff1"](l["ln2"](z))))
        z = self.lnf(z)
        if self.gating:
            g = torch.softmax(self.gate(z).squeeze(-1), dim=-1)
        else:
            g = torch.full((b, n), 1.0 / n)
        h = torch.cat([(z * g.unsqueeze(-1)).sum(1), glob], dim=1)
        m = torch.relu(self.mlp2(torch.relu(self.mlp1(h))))
        return self.delta(m), self.grip(m)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--batch", type=int, default=128)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--warmup", type=int, default=30)
    # The default PolicyConfig's 10-step action chunk (1 = the paper's single-step head).
    ap.add_argument("--chunk", type=int, default=10)
    ap.add_argument("--feat", type=int, default=10)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    model = Policy(feat=a.feat, chunk=a.chunk)
    params = sum(p.numel() for p in model.parameters())
    opt = torch.optim.AdamW(model.parameters(), lr=2e-3, weight_decay=1e-4)
    tokens = torch.randn(a.batch, 19, a.feat)
    glob = (torch.rand(a.batch, 1) > 0.5).float()
    delta = torch.randn(a.batch, 6 * a.chunk)
    grip = torch.rand(a.batch, a.chunk)
    bce = nn.BCEWithLogitsLoss()

    def step():
        opt.zero_grad(set_to_none=True)
        d, g = model(tokens, glob)
        loss = ((d - delta) ** 2).mean() + 0.5 * bce(g, grip)
        loss.backward()
        opt.step()

    for _ in range(a.warmup):
        step()
    t = time.perf_counter()
    for _ in range(a.steps):
        step()
    ms = (time.perf_counter() - t) * 1e3 / a.steps
    print(json.dumps({"torch": torch.__version__, "threads": a.threads, "batch": a.batch, "chunk": a.chunk, "parameters": params, "steps": a.steps, "ms_per_step": ms}))


if __name__ == "__main__":
    main()
