"""Episode review: one recorded episode's numbers, camera frames and 3D state, frame by frame.

Numbers (state, action, physics state) are read once from the episode's parquet rows; camera frames
are decoded from the dataset's videos on demand through ``LeRobotDataset``; the 3D robot state at a
frame comes from loading that frame's physics state into a review env of the same (robot, task, seed).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.errors import AppError
from collection.decode_lock import VIDEO_DECODE_LOCK


@dataclass
class EpisodeReview:
    root: Path
    episode: int
    fps: int
    cameras: tuple[str, ...]
    state: np.ndarray  # (T, S)
    action: np.ndarray  # (T, 26)
    physics_state: np.ndarray  # (T, P)
    state_names: tuple[str, ...]
    action_names: tuple[str, ...]
    annotation: object | None  # collection EpisodeAnnotation, when the episode is annotated
    _dataset: object = None

    @property
    def num_frames(self) -> int:
        return int(self.action.shape[0])

    @classmethod
    def load(cls, root: Path, episode: int) -> EpisodeReview:
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        from collection.annotations import Annotations
        from collection.features import keys_of

        root = Path(root)
        try:
            ds = LeRobotDataset(f"local/{root.name}", root=root, episodes=[int(episode)])
        except Exception as e:  # noqa: BLE001 - lerobot raises many types for a bad dataset
            raise AppError(f"cannot open episode {episode} of {root.name!r}: {type(e).__name__}: {e}") from None
        total = ds.meta.total_episodes
        if not 0 <= int(episode) < total:
            raise AppError(f"episode {episode} is out of range; {root.name!r} has episodes 0..{total - 1}")
        cols = ds.hf_dataset.with_format("numpy")
        feats = ds.meta.features
        ann = Annotations.load(root)
        return cls(
            root=root,
            episode=int(episode),
            fps=int(ds.meta.fps),
            cameras=tuple(k.split(".", 2)[2] for k in ds.meta.video_keys),
            state=np.stack(cols["observation.state"]),
            action=np.stack(cols["action"]),
            physics_state=np.stack(cols[keys_of(feats).physics_state]).astype(np.float64),  # either layout
            state_names=tuple(feats["observation.state"]["names"]),
            action_names=tuple(feats["action"]["names"]),
            annotation=ann.get(int(episode)) if int(episode) in ann else None,
            _dataset=ds,
        )

    def _check(self, frame: int) -> int:
        frame = int(frame)
        if not 0 <= frame < self.num_frames:
            raise AppError(f"frame {frame} is out of range; episode {self.episode} has frames 0..{self.num_frames - 1}")
        return frame

    def images(self, frame: int) -> dict[str, np.ndarray]:
        """camera -> (H, W, 3) uint8 decoded from the dataset's videos at ``frame``."""
        frame = self._check(frame)
        with VIDEO_DECODE_LOCK:
            item = self._dataset[frame]
        out = {}
        for cam in self.cameras:
            chw = item[f"observation.images.{cam}"].numpy()  # (3, H, W) float in [0, 1]
            out[cam] = (np.clip(chw.transpose(1, 2, 0), 0.0, 1.0) * 255).astype(np.uint8)
        return out

    def physics_at(self, frame: int) -> np.ndarray:
        return self.physics_state[self._check(frame)]

    def rubric_timeline(self) -> list[dict]:
        """Rubric items in scoring order: key, points, frame, and the human verdict if one was given."""
        if self.annotation is None:
            return []
        out = []
        auto = {m.key: m for m in self.annotation.rubric}
        keys = list(auto) + [k for k in self.annotation.rubric_overrides if k not in auto]
        for key in keys:
            m = auto.get(key)
            o = self.annotation.rubric_overrides.get(key)
            out.append(
                {
                    "key": key,
                    "points": (o.points if o else m.points),
                    "frame": m.frame if m else None,
                    "auto": m is not None,
                    "human": None if o is None else o.scored,
                }
            )
        return out


class ReviewScene:
    """A review env that shows one recorded physics state; built from the episode's (robot, task, seed)."""

    def __init__(self, robot: str, task: str, seed: int, fps: int) -> None:
        from app.live import EnvSpec, make_env

        self.spec = EnvSpec(robot, task, int(seed), int(fps))
        self.env = make_env(self.spec)
        self.env.reset(seed=int(seed))

    def show(self, physics_state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body poses (xpos (nbody, 3), xquat (nbody, 4)) at ``physics_state``."""
        self.env.set_physics_state(physics_state)
        data = self.env.view.data
        return data.xpos.copy(), data.xquat.copy()
