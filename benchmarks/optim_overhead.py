"""Optimizer overhead as a multiple of forward+backward time (Wall-OSS report §2.2.4).

The report measures Muon's extra optimizer time at ~2x forward+backward for a naive distributed
implementation and ~0.02x with DMuon (at scale, on GPUs). This script measures the same ratio on a
small transformer-like stack of linear layers on the CPU:

- AdamW            all parameters on AdamW, one process
- Muon             torch.optim.Muon on the 2-D weights (+ AdamW for the rest), one process
- replicated Muon  2 gloo ranks: all-reduce every gradient, every rank orthogonalises every matrix
- DMuon            2 gloo ranks: reduce to the LPT owner, owner-only Newton–Schulz, async broadcast

"optimizer" time is gradient synchronisation + clipping + step + waiting for DMuon's broadcasts
(all inside the timed window, so no credit is taken for overlapping them with the next forward),
"fwd+bwd" is one forward and backward of the per-rank micro-batch. Every process runs one thread
(2 ranks on 2 cores). Distributed figures take, per iteration, the slowest rank. Medians printed.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/optim_overhead.py [--dim 256 --layers 4 --tokens 512]
"""

from __future__ import annotations

import argparse
import json
import socket
import statistics
import tempfile
import time
from pathlib import Path

import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from torch import nn

from policy.train import OptimConfig, build_optimizer


class Block(nn.Module):
    """Pre-norm block with attention-shaped and MLP-shaped projections (the matrices Muon sees)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.norm1, self.norm2 = nn.LayerNorm(dim), nn.LayerNorm(dim)
        self.qkv, self.o = nn.Linear(dim, 3 * dim), nn.Linear(dim, dim)
        self.up, self.down = nn.Linear(dim, 4 * dim), nn.Linear(4 * dim, dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        q, k, v = self.qkv(self.norm1(x)).chunk(3, dim=-1)
        x = x + self.o(torch.sigmoid(q * k) * v)  # token-local mixing: cost is in the projections
        return x + self.down(nn.functional.gelu(self.up(self.norm2(x))))


PHASES = ("fb", "optim", "sync", "step", "wait")  # optim = sync (+clip) + step + wait


def make_model(dim: int, layers: int) -> nn.Module:
    torch.manual_seed(0)
    return nn.Sequential(*[Block(dim) for _ in range(layers)])


def run(variant: str, args: argparse.Namespace, rank: int = 0, world: int = 1) -> dict[str, list[float]]:
    model = make_model(args.dim, args.layers)
    matrices = [p for p in model.parameters() if p.ndim == 2]
    others = [p for p in model.parameters() if p.ndim != 2]
    runtime = {"adamw": "local", "muon": "local", "replicated": "replicated", "dmuon": "dmuon"}[variant]
    muon, adamw = ([], matrices + others) if variant == "adamw" else (matrices, others)
    opt = build_optimizer(muon, adamw, OptimConfig(lr=1e-3, muon_lr=1e-3, runtime=runtime))
    x = torch.randn(args.tokens, args.dim, generator=torch.Generator().manual_seed(rank))

    def barrier() -> None:
        if world > 1:
            dist.barrier()

    times: dict[str, list[float]] = {k: [] for k in PHASES}
    for it in range(args.warmup + args.iters):
        barrier()
        t0 = time.perf_counter()
        model(x).square().mean().backward()
        t1 = time.perf_counter()
        barrier()
        t2 = time.perf_counter()
        opt.sync_gradients()
        opt.clip_grad_norm_(1.0)
        t3 = time.perf_counter()
        opt.step()
        t4 = time.perf_counter()
        opt.finish()
        t5 = time.perf_counter()
        opt.zero_grad()
        if it >= args.warmup:
            for k, v in zip(PHASES, (t1 - t0, t5 - t2, t3 - t2, t4 - t3, t5 - t4), strict=True):
                times[k].append(v)
    return times


def _rank_main(rank: int, world: int, port: int, variant: str, args: argparse.Namespace, out: str) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"tcp://127.0.0.1:{port}", rank=rank, world_size=world)
    try:
        times = run(variant, args, rank, world)
        Path(out, f"{variant}_{rank}.json").write_text(json.dumps(times))
    finally:
        dist.destroy_process_group()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def distributed(variant: str, args: argparse.Namespace, world: int = 2) -> dict[str, list[float]]:
    with tempfile.TemporaryDirectory() as out:
        mp.spawn(_rank_main, args=(world, _free_port(), variant, args, out), nprocs=world)
        per_rank = [json.loads(Path(out, f"{variant}_{r}.json").read_text()) for r in range(world)]
    return {k: [max(vals) for vals in zip(*(t[k] for t in per_rank), strict=True)] for k in PHASES}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--dim", type=int, default=256)
    parser.add_argument("--layers", type=int, default=4)
    parser.add_argument("--tokens", type=int, default=512, help="tokens per rank per step")
    parser.add_argument("--iters", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    n_params = sum(p.numel() for p in make_model(args.dim, args.layers).parameters())
    print(f"stack: {args.layers} blocks, dim {args.dim}, {n_params / 1e6:.2f} M params, {args.tokens} tokens/rank")
    results = {
        "AdamW (1 proc)": run("adamw", args),
        "Muon (1 proc)": run("muon", args),
        "replicated Muon (2 ranks)": distributed("replicated", args),
        "DMuon (2 ranks)": distributed("dmuon", args),
    }
    print("median ms per step; optim = grad sync (+clip) + step + broadcast wait; ratio = optim / fwd+bwd")
    print(f"{'optimizer':27s} {'fwd+bwd':>8s} {'optim':>8s} {'sync':>7s} {'step':>7s} {'wait':>7s} {'ratio':>7s}")
    for name, t in results.items():
        med = {k: statistics.median(v) * 1e3 for k, v in t.items()}
        row = " ".join(f"{med[k]:{8 if k in ('fb', 'optim') else 7}.1f}" for k in PHASES)
        print(f"{name:27s} {row} {med['optim'] / med['fb']:7.3f}")


if __name__ == "__main__":
    main()
