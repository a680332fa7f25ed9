"""Offline action error: ``Policy.infer`` on recorded frames against the chunk the data pipeline builds.

Per chunk row, over the sampled frames: EE position error (mm, both arms), rotation error (degrees,
the angle of ``R_pred R_true^T``) and gripper-opening error, as medians and 90th percentiles. Put
beside the training loss and closed-loop task progress, it tells which stage loses the task: a
model that fits its training chunks here but fails in the sim points at the execution path (or at
states the demos never visit), one that does not fit here at the model and its recipe.

    wall-studio offline-error --checkpoint RUN --dataset DATA [--episodes 4] [--every 10]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.errors import AppError
from sim import action_space as A
from sim.rotations import rot6d_to_matrix


def row_errors(pred: np.ndarray, true: np.ndarray) -> dict[str, np.ndarray]:
    """(H, 26) predicted and recorded chunks -> per-row errors, each (H, 2) over the arms."""
    pos, rot, grip = [], [], []
    for arm in A.ARMS:
        p, r, g = A.ARM_SLICES[arm]
        pos.append(1e3 * np.linalg.norm(pred[:, p] - true[:, p], axis=1))
        rel = rot6d_to_matrix(pred[:, r]) @ np.swapaxes(rot6d_to_matrix(true[:, r]), -1, -2)  # (H, 3, 3)
        cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
        rot.append(np.degrees(np.arccos(cos)))
        grip.append(np.abs(pred[:, g] - true[:, g]))
    return {"position_mm": np.stack(pos, 1), "rotation_deg": np.stack(rot, 1), "gripper": np.stack(grip, 1)}


def _chunk_config(policy, sources):
    """The config whose chunks the policy was trained on: a Wall-OSS model's own, or for a LeRobot
    policy (ACT) the one ``policy.train.baseline`` builds its chunks with."""
    model = getattr(policy, "model", None)
    if model is not None:
        return model.config
    from policy.config import WallOSSConfig
    from policy.train.data import common_fps

    return WallOSSConfig.preset("debug").with_fps(common_fps(sources))


def offline_error(checkpoint: str, dataset: str, episodes: int = 4, every: int = 10, seed: int = 0) -> dict[str, Any]:
    """Run the checkpoint on every ``every``-th frame of the first ``episodes`` episodes of ``dataset``."""
    import torch

    from policy.data import PipelineConfig, TrainingSet
    from policy.inference import load_policy
    from policy.train.data import open_sources

    if every < 1 or episodes < 1:
        raise AppError(f"--every and --episodes must be >= 1, got {every} and {episodes}")
    policy = load_policy(checkpoint)
    sources = open_sources([dataset])
    tset = TrainingSet(sources, _chunk_config(policy, sources), PipelineConfig(train=False))  # raw chunks only
    src = sources[0]
    per_row: dict[str, list[np.ndarray]] = {"position_mm": [], "rotation_deg": [], "gripper": []}
    frames = 0
    for e in range(min(episodes, len(src.episodes))):
        info = src.episodes[e]
        instruction = info.annotation.instruction if info.annotation is not None else info.task
        states = src.state(e)
        for t in range(0, info.length, every):
            true, valid, _ = tset.chunk(e, t)
            torch.manual_seed(seed + t)
            obs = {"images": src.images(e, t), "state": states[t], "instruction": instruction}
            pred = policy.infer(obs)["actions"]
            h = min(len(pred), len(true))
            errs = row_errors(pred[:h].astype(float), true[:h])
            for k, v in errs.items():
                v = np.where(valid[:h, None], v, np.nan)
                per_row[k].append(v)
            frames += 1
    if not frames:
        raise AppError(f"{dataset} has no frames to evaluate")
    out: dict[str, Any] = {"checkpoint": checkpoint, "dataset": dataset, "frames": frames, "rows": {}}
    for k, vals in per_row.items():
        h = min(v.shape[0] for v in vals)
        stack = np.stack([v[:h] for v in vals])  # (frames, H, 2)
        flat = stack.transpose(1, 0, 2).reshape(h, -1)  # (H, frames * 2)
        out["rows"][k] = {
            "median": np.nanmedian(flat, axis=1).round(4).tolist(),
            "p90": np.nanpercentile(flat, 90, axis=1).round(4).tolist(),
        }
    return out


def format_errors(report: dict[str, Any], rows: tuple[int, ...] | None = None) -> str:
    r = report["rows"]
    h = len(r["position_mm"]["median"])
    rows = rows or tuple(sorted({0, 1, h // 4, h // 2, h - 1}))
    lines = [
        f"{report['frames']} frames of {report['dataset']}",
        f"{'row':>4}  {'pos mm (median / p90)':>22}  {'rot deg (median / p90)':>23}  {'gripper (median / p90)':>23}",
    ]
    for k in rows:
        cell = lambda key: f"{r[key]['median'][k]:9.2f} / {r[key]['p90'][k]:7.2f}"  # noqa: E731
        lines.append(f"{k:>4}  {cell('position_mm'):>22}  {cell('rotation_deg'):>23}  {cell('gripper'):>23}")
    return "\n".join(lines)
