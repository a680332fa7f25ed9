"""WallOSS speed: training forward+backward throughput and action-sampling latency (cached vs uncached).

    OMP_NUM_THREADS=2 .venv/bin/python benchmarks/model_speed.py                  # debug preset on CPU
    .venv/bin/python benchmarks/model_speed.py --preset wall-oss-0.5 --cameras 3   # on a GPU (bf16 weights)

Without ``--preset`` the debug preset runs, and the full preset too when a GPU is present.
Prints medians; random weights (speed does not depend on their values).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from policy import SequenceBuilder, WallOSS, WallOSSConfig  # noqa: E402


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _median_seconds(fn, device: torch.device, iters: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(iters):
        _sync(device)
        start = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def make_batch(builder: SequenceBuilder, batch_size: int, cameras: int, image_size: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    cfg = builder.config
    samples = []
    for _ in range(batch_size):
        images = {f"cam{i}": rng.integers(0, 256, (image_size, image_size, 3), dtype=np.uint8) for i in range(cameras)}
        samples.append(
            builder.action_sample(
                images,
                "pick up the red cube and place it in the bowl",
                state=rng.uniform(-1, 1, 14),
                actions=rng.uniform(-1, 1, (cfg.action.horizon, cfg.action.action_dim)),
                action_codes=rng.integers(0, cfg.action_vocab_size, cfg.num_action_tokens),
            )
        )
    return builder.collate(samples)


def run(
    preset: str, device: torch.device, batch_size: int, cameras: int, image_size: int, iters: int, steps: int
) -> None:
    config = WallOSSConfig.preset(preset)
    dtype = torch.bfloat16 if device.type == "cuda" else torch.float32
    torch.manual_seed(0)
    with torch.device(device):
        model = WallOSS(config).to(dtype)
    builder = SequenceBuilder(config)
    batch = make_batch(builder, batch_size, cameras, image_size).to(device)
    tokens = int(batch.attention_mask.sum()) // batch_size

    def train_step() -> None:
        out = model.compute_loss(batch)
        out["loss"].backward()
        model.zero_grad(set_to_none=True)

    model.train()
    t_train = _median_seconds(train_step, device, iters)
    model.eval()
    infer = batch.replace(labels=torch.full_like(batch.labels, -100))
    t_cached = _median_seconds(lambda: model.sample_actions(infer, num_steps=steps, use_cache=True), device, iters)
    t_uncached = _median_seconds(lambda: model.sample_actions(infer, num_steps=steps, use_cache=False), device, iters)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"CPU ({torch.get_num_threads()} threads)"
    print(
        f"preset={preset} device={name} dtype={str(dtype).removeprefix('torch.')} batch={batch_size} "
        f"cameras={cameras}x{image_size}px tokens/sample={tokens} horizon={config.action.horizon}"
    )
    print(f"  train fwd+bwd: {t_train * 1e3:8.1f} ms/step  = {batch_size / t_train:7.2f} samples/s")
    print(f"  sample {steps} steps, KV cache   : {t_cached * 1e3:8.1f} ms/batch")
    print(f"  sample {steps} steps, no cache   : {t_uncached * 1e3:8.1f} ms/batch  (x{t_uncached / t_cached:.2f})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", choices=WallOSSConfig.presets(), default=None)
    parser.add_argument("--batch", type=int, default=2)
    parser.add_argument("--cameras", type=int, default=2)
    parser.add_argument("--image-size", type=int, default=None, help="square camera images (default: preset's)")
    parser.add_argument("--iters", type=int, default=5)
    parser.add_argument("--steps", type=int, default=10)
    args = parser.parse_args()
    gpu = torch.cuda.is_available()
    device = torch.device("cuda" if gpu else "cpu")
    presets = [args.preset] if args.preset else (["debug", "wall-oss-0.5"] if gpu else ["debug"])
    for preset in presets:
        size = args.image_size or WallOSSConfig.preset(preset).sequence.image_longest_side
        run(preset, device, args.batch, args.cameras, size, args.iters, args.steps)


if __name__ == "__main__":
    main()
