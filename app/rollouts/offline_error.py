"""Offline action error: ``Policy.infer`` on recorded frames against the chunk the data pipeline builds.

Per chunk row, over the sampled frames: EE position error (mm, both arms), rotation error (degrees,
the angle of ``R_pred R_true^T``) and gripper-opening error, as medians and 90th percentiles. Put
beside the training loss and closed-loop task progress, it tells which stage loses the task: a
model that fits its training chunks here but fails in the sim points at the execution path (or at
states the demos never visit), one that does not fit here at the model and its recipe.

    wall-studio offline-error --checkpoint RUN --dataset DATA [--episodes 4] [--every 10] [--first K]

The last column, the spread, says whether the predictions vary over the frames as the recorded
chunks do. ``--first 1`` scores each episode's first frame alone. There the robot stands in its home pose on
every layout, so the state says nothing about where the objects are and only the cameras can: a
policy that has not learned to read its images yet fits mid-episode frames (whose state carries
the motion under way) and still starts every rollout wrong.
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


def layout_spread(pred: np.ndarray, true: np.ndarray) -> dict[str, np.ndarray]:
    """(F, H, 2, 3) predicted and recorded EE position targets over F frames (NaN where a row is
    padding) -> per row: the mean distance of each from its mean over the frames, in mm, and the
    correlation of the two deviations. Over episode starts the state is the same on every layout, so a
    predicted spread near 0 beside a recorded one of centimetres is a policy that ignores its cameras."""
    dp, dt = pred - np.nanmean(pred, 0), true - np.nanmean(true, 0)  # (F, H, 2, 3)
    spread = lambda d: 1e3 * np.nanmean(np.linalg.norm(d, axis=-1), axis=(0, 2))  # noqa: E731  (H,)
    den = np.sqrt(np.nansum(dp**2, axis=(0, 2, 3)) * np.nansum(dt**2, axis=(0, 2, 3)))
    corr = np.nansum(dp * dt, axis=(0, 2, 3)) / np.where(den > 0, den, np.nan)
    return {"predicted_mm": spread(dp), "recorded_mm": spread(dt), "correlation": corr}


def _positions(chunk: np.ndarray) -> np.ndarray:
    return np.stack([chunk[:, A.ARM_SLICES[arm][0]] for arm in A.ARMS], 1)  # (H, 2, 3)


def _frames(src, episodes: int, every: int, first: int | None):
    for e in range(min(episodes, len(src.episodes))):
        info = src.episodes[e]
        instruction = info.annotation.instruction if info.annotation is not None else info.task
        states = src.state(e)
        for t in range(0, min(info.length, first or info.length), every):
            yield e, t, {"images": src.images(e, t), "state": states[t], "instruction": instruction}


def _summary(values: list[np.ndarray]) -> dict[str, list[float]]:
    h = min(v.shape[0] for v in values)
    flat = np.stack([v[:h] for v in values]).transpose(1, 0, 2).reshape(h, -1)  # (H, frames * 2)
    return {
        "median": np.nanmedian(flat, axis=1).round(4).tolist(),
        "p90": np.nanpercentile(flat, 90, axis=1).round(4).tolist(),
    }


def offline_error(
    checkpoint: str, dataset: str, episodes: int = 4, every: int = 10, seed: int = 0, first: int | None = None
) -> dict[str, Any]:
    """Run the checkpoint on every ``every``-th frame of the first ``episodes`` episodes of ``dataset``
    (of each episode's first ``first`` frames only, if given)."""
    import torch

    from policy.data import PipelineConfig, TrainingSet
    from policy.inference import load_policy
    from policy.train.data import open_sources

    if every < 1 or episodes < 1 or (first is not None and first < 1):
        raise AppError(f"--every, --episodes and --first must be >= 1, got {every}, {episodes} and {first}")
    policy = load_policy(checkpoint)
    sources = open_sources([dataset])
    tset = TrainingSet(sources, _chunk_config(policy, sources), PipelineConfig(train=False))  # raw chunks only
    per_row: dict[str, list[np.ndarray]] = {"position_mm": [], "rotation_deg": [], "gripper": []}
    targets: list[tuple[np.ndarray, np.ndarray]] = []  # (H, 2, 3) predicted and recorded positions
    for e, t, obs in _frames(sources[0], episodes, every, first):
        true, valid, _ = tset.chunk(e, t)
        torch.manual_seed(seed + t)
        pred = policy.infer(obs)["actions"]
        h = min(len(pred), len(true))
        for k, v in row_errors(pred[:h].astype(float), true[:h]).items():
            per_row[k].append(np.where(valid[:h, None], v, np.nan))
        pad = np.where(valid[:h, None, None], 0.0, np.nan)
        targets.append((_positions(pred[:h]) + pad, _positions(true[:h]) + pad))
    if not targets:
        raise AppError(f"{dataset} has no frames to evaluate")
    h = min(len(p) for p, _ in targets)
    spread = layout_spread(np.stack([p[:h] for p, _ in targets]), np.stack([r[:h] for _, r in targets]))
    out: dict[str, Any] = {"checkpoint": checkpoint, "dataset": dataset, "frames": len(targets), "first": first}
    out["rows"] = {k: _summary(v) for k, v in per_row.items()}
    # NaN (no spread to correlate with, e.g. row 0 of every chunk) is not JSON: None.
    out["spread"] = {k: [float(x) if np.isfinite(x) else None for x in v.round(4)] for k, v in spread.items()}
    return out


def format_errors(report: dict[str, Any], rows: tuple[int, ...] | None = None) -> str:
    """The per-row table; the last column is :func:`layout_spread` (how the predicted positions vary
    over the frames, against the recorded ones), whose point is clearest with ``--first 1``."""
    r, spread = report["rows"], report.get("spread")
    h = len(r["position_mm"]["median"])
    rows = rows or tuple(sorted({0, 1, h // 4, h // 2, h - 1}))
    head = f"{'row':>4}  {'pos mm (median / p90)':>22}  {'rot deg (median / p90)':>23}  {'gripper (median / p90)':>23}"
    lines = [
        f"{report['frames']} frames of {report['dataset']}"
        + (f" (each episode's first {report['first']})" if report.get("first") else ""),
        head + ("  spread mm pred / rec (corr)" if spread else ""),
    ]
    for k in rows:
        cell = lambda key: f"{r[key]['median'][k]:9.2f} / {r[key]['p90'][k]:7.2f}"  # noqa: E731
        line = f"{k:>4}  {cell('position_mm'):>22}  {cell('rotation_deg'):>23}  {cell('gripper'):>23}"
        if spread:
            c = spread["correlation"][k]
            corr = f"{c:5.2f}" if c is not None else "  -  "
            line += f"  {spread['predicted_mm'][k]:8.1f} / {spread['recorded_mm'][k]:6.1f} ({corr})"
        lines.append(line)
    return "\n".join(lines)
