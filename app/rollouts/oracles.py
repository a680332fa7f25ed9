"""Oracle policies that prove the execution path: perfect chunks, fed through what a trained policy uses.

Both answer the :class:`policy.inference.Policy` contract — ``infer(obs) -> {"actions": (H, 26)
chunk-relative targets}`` — and run behind the same thread source, latency skipping, ruckig
streaming, controller and virtual clock as a checkpoint in ``wall-studio eval``. What they lose
against the scripted expert acting directly is what chunking, latency, smoothing (expert oracle) and
the data pipeline's chunk construction and normalisation (replay oracle) cost.

- :class:`ExpertOracle`: at each request, copies the scripted expert and the sim state (a private
  "shadow" env of the same layout) and lets the copy act for H ticks; the targets it commanded, made
  relative to the EE pose at the observation, are the chunk. The expert state the next request
  starts from is the copy's state at that request's frame, so the expert's script advances with the
  robot it actually drives.
- :class:`ReplayOracle`: returns, for the observation frame, the chunk the training pipeline builds
  from a recorded episode (normalised with the training statistics, then unnormalised as inference
  does), to be run on that episode's layout.

The oracles read the rollout env directly (its physics state and frame at request time), which is
exact under the virtual clock: the sim does not step while a request is answered.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.errors import AppError
from sim import action_space as A
from sim.tasks.clone import clone_expert

ORACLES = ("expert", "replay")


class ExpertOracle:
    """The scripted expert's own next-H-ticks targets as chunks (see the module docstring)."""

    def __init__(self, env, horizon: int | None = None) -> None:
        import sim

        self.env = env
        self.horizon = int(horizon or env.fps)
        # The shadow never renders: a tiny image size keeps its framebuffer small.
        self.shadow = sim.make_env(
            env.robot_name,
            env.task.name,
            seed=env.seed,
            fps=env.fps,
            image_size=(8, 8),
            controller_config=env.controller_config,
        )
        self._plan_frame: int | None = None
        self._plan_states: list[Any] = [env.task.expert(env.layout)]  # expert before acting on frame plan+k
        self.metadata = {
            "model": "oracle:expert",
            "horizon": self.horizon,
            "action_dim": A.ACTION_DIM,
            "cameras": list(env.robot.cameras),
            "checkpoint": None,
            "step": None,
        }

    def _expert_at(self, frame: int):
        start = self._plan_frame if self._plan_frame is not None else frame
        k = frame - start
        if not 0 <= k < len(self._plan_states):
            raise AppError(
                f"expert oracle asked for frame {frame}, but its last plan covers "
                f"{start}..{start + len(self._plan_states) - 1}"
            )
        return self._plan_states[k]

    def infer(self, obs: dict) -> dict[str, Any]:
        env, shadow = self.env, self.shadow
        frame = env.frame
        expert = clone_expert(self._expert_at(frame))
        shadow.set_physics_state(env.physics_state())
        shadow.frame = frame
        pose0 = shadow.controller.current_pose()
        mask = env.robot.dof_mask
        rows, states = [], [clone_expert(expert)]
        for _ in range(self.horizon):
            shadow.step(expert.act(shadow.view))
            rows.append(A.target_to_action(shadow.last_target, pose0, mask))
            states.append(clone_expert(expert))
        self._plan_frame, self._plan_states = frame, states
        return {"actions": np.asarray(rows, dtype=np.float32), "timing": {"infer_ms": 0.0}}

    def answer(self, images, question: str, max_new_tokens: int = 64) -> dict:
        raise AppError("an oracle policy has no text pathway")

    def close(self) -> None:
        self.shadow.close()


class ReplayOracle:
    """A recorded episode's training chunks, replayed on its layout (see the module docstring)."""

    def __init__(self, training_set, episode: int, env) -> None:
        from policy.inference.policy import ACTION_STATS

        self.set = training_set
        self.episode = int(episode)
        src, e = training_set.source_of(self.episode)
        self.length = src.episodes[e].length
        self.horizon = training_set.horizon(src)
        self.stats = training_set.stats[ACTION_STATS]
        self.env = env  # the rollout env: the observation frame is read from it
        self.metadata = {
            "model": "oracle:replay",
            "horizon": self.horizon,
            "action_dim": A.ACTION_DIM,
            "cameras": None,
            "checkpoint": str(src.root),
            "step": None,
        }

    def infer(self, obs: dict) -> dict[str, Any]:
        from policy.data import hold_chunk
        from policy.inference.policy import unnormalize_chunk

        if self.env.frame >= self.length:  # past the demo's end: hold its last target
            pose = self.env.controller.current_pose()
            pos, rot = (np.stack([pose[arm][i] for arm in A.ARMS]) for i in (0, 1))  # (2, 3), (2, 3, 3)
            chunk = hold_chunk(self.set.trajectory(self.episode), pos, rot, self.horizon)
            return {"actions": chunk.astype(np.float32), "timing": {"infer_ms": 0.0}}
        normed, _, _ = self.set.normalized_chunk(self.episode, self.env.frame)
        return {"actions": unnormalize_chunk(normed, self.stats), "timing": {"infer_ms": 0.0}}

    def answer(self, images, question: str, max_new_tokens: int = 64) -> dict:
        raise AppError("an oracle policy has no text pathway")


def replay_episodes(
    dataset: str, episodes: int | None = None, action_stats: str = "pooled", **clips: float | None
) -> tuple[Any, list[dict]]:
    """The training set of ``dataset`` and, per episode to replay, its task, robot, seed and demo progress.

    ``clips``: ``action_clip`` / ``rotation_clip`` of the training pipeline (``PipelineConfig``), where
    not None; the replayed chunks are then clamped as a run trained with them saw its targets.
    """
    from pathlib import Path

    from policy.config import WallOSSConfig
    from policy.data import PipelineConfig, TrainingSet
    from policy.train.data import open_sources

    sources = open_sources([dataset])
    fps = sources[0].fps
    # Only the action horizon of the model config matters here: one second of the dataset's frames.
    model = WallOSSConfig.preset("debug").with_fps(fps)
    given = {k: v for k, v in clips.items() if v is not None}
    tset = TrainingSet(sources, model, PipelineConfig(horizon=fps, action_stats=action_stats, **given))
    rows = []
    for i, info in enumerate(sources[0].episodes):
        ann = info.annotation
        if ann is None or ann.seed is None:
            raise AppError(
                f"{Path(dataset).name} episode {info.index} has no layout seed in its annotations: "
                "only studio-recorded episodes can be replayed"
            )
        rows.append(
            {
                "episode": i,
                "task": ann.task,
                "robot": ann.robot,
                "seed": int(ann.seed),
                "frames": info.length,
                "demo_progress": float(ann.progress or 0.0),
            }
        )
    return tset, rows[: episodes or len(rows)]
