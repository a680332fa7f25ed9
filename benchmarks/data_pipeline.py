"""Throughput of the training data pipeline on one CPU process (medians over draws).

    OMP_NUM_THREADS=2 MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/data_pipeline.py \
        [--dataset PATH] [--draws 40] [--preset debug]

Without ``--dataset`` it records 2 scripted block-sorting demos (40 frames, 10 fps, 64x64) into a
temporary folder. Prints: index time (open + stats + stationary filter + sampling plan), the
stationary / group summary, and median milliseconds per action sample (decode 3 views + chunk +
normalise + tokenise the text), per bridge sample (scene re-created, physics state set,
segmentation, projection) and per collate of 8 samples.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def _ms(fn, n: int) -> float:
    times = []
    for i in range(n):
        t0 = time.perf_counter()
        fn(i)
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--dataset", type=Path)
    ap.add_argument("--draws", type=int, default=40)
    ap.add_argument("--preset", default="debug")
    args = ap.parse_args()

    from policy.config import WallOSSConfig
    from policy.data.bridge import BridgeGenerator
    from policy.data.mapping import wall_studio_mapping
    from policy.data.pipeline import PipelineConfig, TrainingSet, WallDataset
    from policy.data.source import LeRobotSource
    from policy.sequence import SequenceBuilder

    path = args.dataset
    if path is None:
        from collection import record_demos

        tmp = Path(tempfile.mkdtemp())
        path = Path(
            record_demos(
                "block_sorting",
                "aloha",
                2,
                tmp,
                fps=10,
                image_size=(64, 64),
                progress=False,
                max_frames=40,
                vcodec="h264",
            )["dataset"]
        )
    config = WallOSSConfig.preset(args.preset)
    t0 = time.perf_counter()
    src = LeRobotSource(path, wall_studio_mapping(path.name))
    ts = TrainingSet([src], config, PipelineConfig())
    index_s = time.perf_counter() - t0
    data = WallDataset(ts, SequenceBuilder(config), bridge=BridgeGenerator(config))
    draws = [d for d, _ in zip(ts.sampler(), range(args.draws))]
    while len(draws) < args.draws:  # small datasets: more epochs
        draws += list(ts.sampler())
    rng = np.random.default_rng(0)
    action_ms = _ms(lambda i: data.action_sample(draws[i].episode, draws[i].frame, rng), args.draws)
    data.multimodal_sample(draws[0].episode, draws[0].frame, rng)  # first scene build is not steady state
    bridge_ms = _ms(lambda i: data.multimodal_sample(draws[i].episode, draws[i].frame, rng), args.draws)
    samples = [data.action_sample(d.episode, d.frame, rng) for d in draws[:8]]
    collate_ms = _ms(lambda i: data.builder.collate(samples), 20)
    print(json.dumps(ts.summary()["stationary"]), json.dumps(ts.summary()["groups"]))
    print(f"dataset {path}  frames {src.dataset.meta.total_frames}  preset {args.preset}")
    print(f"index (open + stats + filter + plan): {index_s:.2f} s")
    print(
        f"action sample: {action_ms:.1f} ms median   bridge sample: {bridge_ms:.1f} ms median   "
        f"collate(8): {collate_ms:.1f} ms median"
    )


if __name__ == "__main__":
    main()
