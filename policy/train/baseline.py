"""Train a LeRobot policy (ACT by default) as a baseline on exactly the data Wall-OSS trains on.

The LeRobot model is used as LeRobot ships it (``lerobot.policies.act``; no pretrained backbone,
since nothing can be downloaded); only its data comes from the Wall Studio pipeline: the same
stationary-filtered frames, the same chunk-relative one-second 26-D targets and q01/q99
normalisation, the cameras in the same order with the same random-shift augmentation. The
checkpoint layout is the trainer's (``RUN/checkpoints/step_N`` + ``RUN/latest``), with the LeRobot
``save_pretrained`` folder as its model, so ``wall-studio eval`` loads it through
:mod:`policy.inference.lerobot_adapter`.

    python -m policy.train.baseline --dataset DIR --out RUN [--policy act] [--minutes 40 | --steps N]
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from policy.errors import PolicyError

FORMAT = "wall-studio-baseline/1"


@dataclass(frozen=True)
class BaselineConfig:
    datasets: tuple[str, ...]
    out: str
    policy: str = "act"
    steps: int = 100_000  # an upper bound when ``minutes`` is set
    minutes: float | None = None  # wall-clock training budget; the run stops and saves when it is spent
    batch_size: int = 16
    lr: float = 1e-4
    weight_decay: float = 1e-4
    image_shift: int = 4
    save_every_minutes: float | None = None  # also checkpoint every N minutes (learning curves)
    seed: int = 0
    threads: int = 1

    def __post_init__(self) -> None:
        if self.policy != "act":
            raise PolicyError(f"unknown baseline policy {self.policy!r}; valid: act")
        if self.steps < 1 or self.batch_size < 1 or self.lr <= 0 or (self.minutes is not None and self.minutes <= 0):
            raise PolicyError("steps, batch_size, lr and minutes must be positive")


def _features(tset) -> tuple[dict, dict]:
    from lerobot.configs.types import FeatureType, PolicyFeature

    contract = tset.contract()
    inputs = {"observation.state": PolicyFeature(FeatureType.STATE, (contract["state_dim"],))}
    for cam in contract["cameras"]:
        h, w = contract["image_size"][cam]
        inputs[f"observation.images.{cam}"] = PolicyFeature(FeatureType.VISUAL, (3, h, w))
    return inputs, {"action": PolicyFeature(FeatureType.ACTION, (26,))}


def make_policy(tset, horizon: int):
    from lerobot.policies.act.configuration_act import ACTConfig
    from lerobot.policies.act.modeling_act import ACTPolicy

    inputs, outputs = _features(tset)
    config = ACTConfig(
        input_features=inputs,
        output_features=outputs,
        chunk_size=horizon,
        n_action_steps=horizon,
        pretrained_backbone_weights=None,
        device="cpu",
    )
    return ACTPolicy(config)


class _Batches:
    """Random (episode, kept frame) draws -> LeRobot-style batches of normalised Wall Studio samples."""

    def __init__(self, tset, batch_size: int, image_shift: int, seed: int) -> None:
        self.tset, self.batch_size, self.image_shift = tset, batch_size, image_shift
        self.rng = np.random.default_rng(seed)
        self.cameras = tset.contract()["cameras"]
        self.draws = [(e, int(f)) for e, frames in enumerate(tset.kept) for f in frames]
        if not self.draws:
            raise PolicyError("the training set has no drawable frames")

    def __next__(self) -> dict[str, torch.Tensor]:
        from policy.data.augment import random_shift
        from policy.inference.lerobot_adapter import image_tensor

        picks = self.rng.integers(0, len(self.draws), self.batch_size)
        images = {c: [] for c in self.cameras}
        states, actions, pads = [], [], []
        for i in picks:
            e, f = self.draws[i]
            src, ep = self.tset.source_of(e)
            for cam, img in src.images(ep, f).items():
                images[cam].append(random_shift(img, self.image_shift, self.rng))
            chunk, valid, _ = self.tset.normalized_chunk(e, f)
            states.append(self.tset.normalized_state(e, f))
            actions.append(chunk)
            pads.append(~valid)
        batch = {f"observation.images.{c}": image_tensor(v) for c, v in images.items()}
        batch["observation.state"] = torch.from_numpy(np.stack(states).astype(np.float32))
        batch["action"] = torch.from_numpy(np.stack(actions).astype(np.float32))
        batch["action_is_pad"] = torch.from_numpy(np.stack(pads))
        return batch


def _save(run: Path, step: int, policy, tset, config: BaselineConfig) -> Path:
    from policy.data.normalize import save_stats
    from policy.train import resume_state as ckpt

    plan = ckpt.SavePlan(run, step)
    plan.prepare()
    policy.save_pretrained(str(plan.tmp / "model"))
    save_stats(tset.stats, plan.tmp / "norm_stats.json")
    ckpt.write_json(
        plan.tmp / ckpt.TRAINER_FILE,
        {
            "format": FORMAT,
            "step": step,
            "policy_type": config.policy,
            "model": "model",
            "norm_stats": "norm_stats.json",
            "data_contract": tset.contract(),
            "train_config": {**config.__dict__, "datasets": list(config.datasets)},
        },
    )
    return plan.commit()


def train_baseline(config: BaselineConfig, progress: bool = True) -> dict[str, Any]:
    """Train to ``steps`` or until ``minutes`` run out; checkpoints at the end (and every N minutes)."""
    from policy.config import WallOSSConfig
    from policy.data import PipelineConfig, TrainingSet
    from policy.train.data import common_fps, open_sources

    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    sources = open_sources(config.datasets)
    fps = common_fps(sources)
    # The horizon and filtering of Wall-OSS's pipeline: one second of frames (the model config only caps it).
    tset = TrainingSet(
        sources,
        WallOSSConfig.preset("debug").with_fps(fps),
        PipelineConfig(multimodal_ratio=0.0, seed=config.seed, image_shift=config.image_shift),
    )
    policy = make_policy(tset, tset.horizon(sources[0]))
    optimizer = torch.optim.AdamW(policy.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    batches = _Batches(tset, config.batch_size, config.image_shift, config.seed)
    run = Path(config.out)
    run.mkdir(parents=True, exist_ok=True)
    metrics = (run / "metrics.jsonl").open("a")
    t0 = time.monotonic()
    last_save = t0
    bar = tqdm(total=config.steps, desc=f"{config.policy} baseline", disable=not progress)
    step = 0
    policy.train()
    while step < config.steps and (config.minutes is None or time.monotonic() - t0 < 60 * config.minutes):
        loss, parts = policy.forward(next(batches))
        optimizer.zero_grad()
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
        optimizer.step()
        step += 1
        metrics.write(
            json.dumps({"step": step, "time": time.time(), "loss": float(loss), **parts, "grad_norm": float(grad_norm)})
            + "\n"
        )
        metrics.flush()  # live curves (the Train panel) read it while the run goes on
        bar.update(1)
        if config.save_every_minutes and time.monotonic() - last_save >= 60 * config.save_every_minutes:
            _save(run, step, policy, tset, config)
            policy.train()
            last_save = time.monotonic()
    bar.close()
    metrics.close()
    final = _save(run, step, policy, tset, config)
    return {
        "checkpoint": str(final),
        "steps": step,
        "seconds": round(time.monotonic() - t0, 1),
        "parameters": sum(p.numel() for p in policy.parameters()),
    }


def main(argv: list[str] | None = None) -> int:
    from sim.env_defaults import configure_environment

    configure_environment()
    ap = argparse.ArgumentParser(
        prog="python -m policy.train.baseline",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--dataset", action="append", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--policy", default="act")
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--minutes", type=float, default=None)
    ap.add_argument("--save-every-minutes", type=float, default=None)
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--image-shift", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    cfg = BaselineConfig(
        datasets=tuple(args.dataset),
        out=args.out,
        policy=args.policy,
        steps=args.steps,
        minutes=args.minutes,
        save_every_minutes=args.save_every_minutes,
        batch_size=args.batch_size,
        lr=args.lr,
        image_shift=args.image_shift,
        seed=args.seed,
        threads=args.threads,
    )
    print(json.dumps(train_baseline(cfg)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
