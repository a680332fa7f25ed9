"""Chunk latency and control-rate of the inference stack: optimized vs plain eager, same run.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/inference.py                 # debug preset, CPU
    .venv/bin/python benchmarks/inference.py --preset wall-oss-0.5 --sizes 224 448   # GPU: 3 views

Each configuration times ``Policy.infer`` (observation -> unnormalised (H, 26) chunk: sequence
building, vision tower, prefix encoding, 10 denoising steps) over ``--iters`` calls after warm-up
and prints the median latency and the chunk rate (Hz). Paths compared:

- ``eager-uncached``: every denoising step re-runs the whole prefix;
- ``eager``: prefix KV cache computed once per chunk, reused by the 10 steps (the plain baseline);
- ``optimized``: ``eager`` + CUDA-Graph denoising step + fused RMSNorm/RoPE (CUDA only).

Random weights (speed does not depend on their values), synthetic stats, random camera images.
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy.config import WallOSSConfig  # noqa: E402
from policy.data.normalize import NormStats  # noqa: E402
from policy.inference import InferenceConfig, Policy  # noqa: E402
from policy.model import WallOSS  # noqa: E402

STATE_DIM = 41


def stats() -> dict[str, NormStats]:
    a = NormStats(tuple([-1.0] * 26), tuple([1.0] * 26), tuple([True] * 20 + [False] * 6), 1)
    s = NormStats(tuple([-2.0] * STATE_DIM), tuple([2.0] * STATE_DIM), tuple([True] * STATE_DIM), 1)
    return {"action": a, "observation.state/bench": s}


def observation(size: int, views: int, rng: np.random.Generator) -> dict:
    return {
        "images": {f"cam{i}": rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for i in range(views)},
        "state": rng.uniform(-1, 1, STATE_DIM).astype(np.float32),
        "instruction": "sort the blocks by color",
    }


def time_policy(policy: Policy, obs: dict, iters: int, warmup: int) -> tuple[float, float]:
    for _ in range(warmup):
        policy.infer(obs)
    total, model = [], []
    for _ in range(iters):
        t = time.perf_counter()
        out = policy.infer(obs)
        total.append(time.perf_counter() - t)
        model.append(out["timing"]["model_ms"] / 1e3)
    return statistics.median(total), statistics.median(model)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default=None, help="default: debug, plus wall-oss-0.5 when a GPU exists")
    ap.add_argument(
        "--sizes", type=int, nargs="+", default=None, help="image sides (default: 224 on CPU; 224 448 on GPU)"
    )
    ap.add_argument("--views", type=int, default=3)
    ap.add_argument("--iters", type=int, default=10)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cuda = torch.cuda.is_available()
    presets = [args.preset] if args.preset else (["debug", "wall-oss-0.5"] if cuda else ["debug"])
    sizes = args.sizes or ([224, 448] if cuda else [224])
    device = "cuda" if cuda else "cpu"
    print(
        f"device {torch.cuda.get_device_name() if cuda else 'cpu'}; torch {torch.__version__}; "
        f"{args.views} views; median of {args.iters}"
    )
    rng = np.random.default_rng(0)
    for preset in presets:
        cfg = WallOSSConfig.preset(preset)
        for size in sizes:
            # The sequence builder resizes to image_longest_side; a 448 run of the full preset needs that side.
            cfg_s = (
                cfg
                if preset == "debug"
                else cfg.replace(sequence=dataclasses.replace(cfg.sequence, image_longest_side=size))
            )
            dtype = torch.bfloat16 if cuda else torch.float32
            model = WallOSS.build(cfg_s, device=device, dtype=dtype).eval()
            obs = observation(size, args.views, rng)
            paths = {
                "eager-uncached": InferenceConfig(use_cache=False, cuda_graph="off", fused="off"),
                "eager": InferenceConfig(cuda_graph="off", fused="off"),
            }
            if cuda:
                paths["optimized"] = InferenceConfig(cuda_graph="on", fused="on")
            results = {}
            for name, icfg in paths.items():
                policy = Policy(model, stats(), icfg)
                results[name] = time_policy(policy, obs, args.iters, args.warmup)
                if name == "optimized":
                    from policy.inference import unfuse_model

                    unfuse_model(model)
            base = results["eager"][0]
            for name, (total, model_s) in results.items():
                print(
                    f"{preset:<13} {size:>4}px  {name:<15} chunk {1e3 * total:8.1f} ms  ({1 / total:6.1f} Hz)  "
                    f"model {1e3 * model_s:8.1f} ms   vs eager {base / total:5.2f}x"
                )
            del model
            if cuda:
                torch.cuda.empty_cache()


if __name__ == "__main__":
    main()
