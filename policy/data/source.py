"""Read a LeRobot v3 dataset (ours or anyone's) through lerobot's ``LeRobotDataset``, into the unified schema.

Numeric columns of every episode are read once from the dataset's arrow table (which keeps float64,
unlike ``__getitem__``) and turned into :class:`~policy.data.chunks.Trajectory` objects through a
:class:`~policy.data.mapping.SourceMapping`. Images are decoded per frame by ``LeRobotDataset``
itself (video or image features alike).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from collection.decode_lock import VIDEO_DECODE_LOCK
from policy.data.chunks import Trajectory, from_relative_actions
from policy.data.mapping import SourceMapping
from policy.errors import PolicyError
from sim.action_space import ACTION_DIM, ARMS

if TYPE_CHECKING:  # pragma: no cover
    from collection.annotations import EpisodeAnnotation


@dataclass(frozen=True)
class EpisodeInfo:
    index: int  # LeRobot episode_index
    start: int  # global frame index of the episode's first frame
    length: int
    task: str  # the LeRobot task string (goal instruction)
    annotation: EpisodeAnnotation | None  # present when the dataset has studio annotations

    @property
    def group_task(self) -> str:
        """The task label used for sampling groups: the sim task name when annotated, else the task string."""
        return self.annotation.task if self.annotation is not None else self.task


# Decoded video frames kept per source (an LRU of whole episodes): 64x64x3 cameras x 3 for 50 demos
# are ~0.25 GB, 224x224 ones ~3 GB.
FRAME_CACHE_MB = int(os.environ.get("WALL_FRAME_CACHE_MB", "3072"))


class LeRobotSource:
    """One dataset on disk + its mapping; ``trajectory(i)`` and ``images(i, t)`` serve the pipeline."""

    def __init__(
        self, root: str | Path, mapping: SourceMapping, repo_id: str | None = None, frame_cache_mb: int = FRAME_CACHE_MB
    ) -> None:
        # A local dataset must never reach the hub: every entry point sets HF_HUB_OFFLINE=1 before
        # huggingface_hub is imported (sim.env_defaults.configure_environment).
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

        self.root = Path(root)
        if not (self.root / "meta" / "info.json").is_file():
            raise PolicyError(f"{self.root} is not a LeRobot dataset (no meta/info.json)")
        self.dataset = LeRobotDataset(repo_id or f"local/{self.root.name}", root=self.root)
        self.mapping = _legacy_keys(mapping, self.dataset.meta.features)
        self.fps = int(self.dataset.meta.fps)
        self._check_keys()
        self.annotations = self._load_annotations()
        self.episodes = [self._episode_info(i) for i in range(self.dataset.meta.total_episodes)]
        self._columns = self._read_columns()
        self._trajectories: dict[int, Trajectory] = {}
        self._frames: OrderedDict[tuple[int, str], np.ndarray] = OrderedDict()  # LRU of decoded episodes
        self._frames_bytes = 0
        self.frame_cache_bytes = int(frame_cache_mb) * 2**20

    @property
    def name(self) -> str:
        return self.mapping.name

    # -- opening -----------------------------------------------------------------------------------

    def _needed_keys(self) -> dict[str, int]:
        """Vector feature -> the smallest width the mapping needs from it."""
        m = self.mapping
        need: dict[str, int] = {m.state_key: 1}
        if m.action_kind == "relative26":
            need[m.action_key] = ACTION_DIM
        fields = [f.state for f in m.arms.values()] + [f.action for f in m.arms.values() if f.action is not None]
        for f in fields:
            need[f.key] = max(need.get(f.key, 0), f.width)
        for f in (m.base_velocity, m.lift, m.head):
            if f is not None:
                need[f.key] = max(need.get(f.key, 0), max(f.indices) + 1)
        if m.dof_mask_key is not None:
            need[m.dof_mask_key] = ACTION_DIM
        return need

    def _check_keys(self) -> None:
        feats = self.dataset.meta.features
        cams = set(self.dataset.meta.camera_keys)
        missing = [k for k in self.mapping.cameras.values() if k not in cams]
        if missing:
            raise PolicyError(
                f"source {self.name!r}: camera keys {missing} are not in {self.root}; its cameras: {sorted(cams)}"
            )
        for key, width in self._needed_keys().items():
            if key not in feats:
                raise PolicyError(
                    f"source {self.name!r}: feature {key!r} is not in {self.root}; its features: {sorted(feats)}"
                )
            shape = tuple(feats[key]["shape"])
            if len(shape) != 1 or shape[0] < width:
                raise PolicyError(
                    f"source {self.name!r}: feature {key!r} has shape {shape}; the mapping reads {width} values from it"
                )

    def _load_annotations(self):
        if not self.mapping.annotations:
            return None
        from collection.annotations import Annotations
        from collection.errors import CollectionError

        try:
            ann = Annotations.load(self.root)
        except CollectionError as e:
            raise PolicyError(f"source {self.name!r}: {e}") from None
        return ann if len(ann) else None

    def _episode_info(self, i: int) -> EpisodeInfo:
        ep = self.dataset.meta.episodes[i]
        tasks = ep["tasks"]
        ann = self.annotations.get(i) if self.annotations is not None and i in self.annotations else None
        start, stop = int(ep["dataset_from_index"]), int(ep["dataset_to_index"])
        return EpisodeInfo(int(ep["episode_index"]), start, stop - start, str(tasks[0]) if len(tasks) else "", ann)

    def _read_columns(self) -> dict[str, np.ndarray]:
        """Every needed vector feature for all frames, (N, D) in global frame-index order (float64)."""
        keys = sorted(self._needed_keys())
        table = self.dataset.hf_dataset.with_format("arrow", columns=["index", *keys])[:]
        index = table["index"].to_numpy()
        order = np.argsort(index)
        self._index = index[order]  # (N,) sorted global frame indices
        out = {}
        for key in keys:
            col = np.stack(table[key].to_numpy(zero_copy_only=False)).astype(np.float64)  # (N, D)
            out[key] = col[order]
        return out

    # -- serving -------------------------------------------------------------------------------------

    def column(self, key: str, episode: int) -> np.ndarray:
        """(T, D) one episode's values of a mapped vector feature."""
        info = self.episodes[episode]
        lo = int(np.searchsorted(self._index, info.start))
        rows = self._index[lo : lo + info.length]
        if len(rows) != info.length or rows[0] != info.start or rows[-1] != info.start + info.length - 1:
            raise PolicyError(
                f"{self.root}: episode {info.index} does not hold frames "
                f"{info.start}..{info.start + info.length - 1} contiguously"
            )
        return self._columns[key][lo : lo + info.length]

    def trajectory(self, episode: int) -> Trajectory:
        if episode not in self._trajectories:
            self._trajectories[episode] = self._build_trajectory(episode)
        return self._trajectories[episode]

    def dof_mask(self, episode: int) -> np.ndarray:
        m = self.mapping
        if m.dof_mask_key is not None:
            return self.column(m.dof_mask_key, episode)[0] > 0.5
        return m.static_dof_mask()

    def state(self, episode: int) -> np.ndarray:
        """(T, S) the proprioception column the model sees."""
        return self.column(self.mapping.state_key, episode)

    def _build_trajectory(self, episode: int) -> Trajectory:
        m = self.mapping
        t = self.episodes[episode].length
        ee_pos = np.zeros((t, 2, 3))
        ee_rot = np.broadcast_to(np.eye(3), (t, 2, 3, 3)).copy()
        for i, arm in enumerate(ARMS):
            if arm in m.arms:
                f = m.arms[arm].state
                ee_pos[:, i], ee_rot[:, i], _ = f.read(self.column(f.key, episode))
        mask = self.dof_mask(episode)
        if m.action_kind == "relative26":
            return from_relative_actions(self.column(m.action_key, episode), ee_pos, ee_rot, mask)
        tpos, trot, grip = ee_pos.copy(), ee_rot.copy(), np.zeros((t, 2))
        for i, arm in enumerate(ARMS):
            if arm in m.arms:
                f = m.arms[arm].action
                tpos[:, i], trot[:, i], g = f.read(self.column(f.key, episode))
                grip[:, i] = 0.0 if g is None else g

        def pick(field, width: int) -> np.ndarray:
            if field is None:
                return np.zeros((t, width))
            return self.column(field.key, episode)[:, list(field.indices)]

        return Trajectory(
            ee_pos=ee_pos,
            ee_rot=ee_rot,
            target_pos=tpos,
            target_rot=trot,
            gripper=grip,
            base_velocity=pick(m.base_velocity, 3),
            lift=pick(m.lift, 1)[:, 0],
            head=pick(m.head, 2),
            dof_mask=mask,
        )

    def images(self, episode: int, frame: int) -> dict[str, np.ndarray]:
        """View name -> (H, W, 3) uint8 image of one frame, decoded by ``LeRobotDataset``."""
        info = self.episodes[episode]
        if not 0 <= frame < info.length:
            raise PolicyError(f"frame {frame} is outside episode {episode}'s {info.length} frames")
        videos = set(self.dataset.meta.video_keys)
        if all(key in videos for key in self.mapping.cameras.values()):
            return {view: self._video_frames(episode, key)[frame] for view, key in self.mapping.cameras.items()}
        item = self.dataset[info.start + frame]
        return {view: to_uint8_image(item[key]) for view, key in self.mapping.cameras.items()}

    def _video_frames(self, episode: int, key: str) -> np.ndarray:
        """(T, H, W, 3) uint8: one camera's whole episode, decoded in one sequential pass and cached.

        Random access through ``LeRobotDataset.__getitem__`` seeks and decodes every camera per
        sample, which costs more than a small model's training step; an episode decoded front to
        back once is cheap, and training draws each frame many times.
        """
        cached = self._frames.get((episode, key))
        if cached is not None:
            self._frames.move_to_end((episode, key))
            return cached
        from lerobot.datasets.video_utils import decode_video_frames

        info = self.episodes[episode]
        meta = self.dataset.meta
        start = float(meta.episodes[info.index][f"videos/{key}/from_timestamp"])
        stamps = [start + t / self.fps for t in range(info.length)]
        path = self.root / meta.get_video_file_path(info.index, key)
        with VIDEO_DECODE_LOCK:
            frames = decode_video_frames(path, stamps, self.dataset.tolerance_s, self.dataset.video_backend)
        out = np.stack([to_uint8_image(f) for f in frames])
        self._frames[(episode, key)] = out
        self._frames_bytes += out.nbytes
        while self._frames_bytes > self.frame_cache_bytes and len(self._frames) > 1:
            _, old = self._frames.popitem(last=False)
            self._frames_bytes -= old.nbytes
        return out


def _legacy_keys(mapping: SourceMapping, features: dict) -> SourceMapping:
    """A studio dataset recorded before its non-policy vectors left the ``observation.`` prefix keeps
    its mask under the old name (``collection.features.LEGACY_KEYS``); read it from there."""
    from dataclasses import replace

    from collection.features import resolve_key

    if mapping.dof_mask_key is None:
        return mapping
    return replace(mapping, dof_mask_key=resolve_key(mapping.dof_mask_key, features))


def to_uint8_image(x) -> np.ndarray:
    """A LeRobot image (C, H, W) float in [0, 1] (or uint8 / HWC) -> (H, W, 3) uint8."""
    a = x.numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
    if a.ndim == 3 and a.shape[0] == 3 and a.shape[-1] != 3:
        a = np.transpose(a, (1, 2, 0))
    if a.dtype != np.uint8:
        a = np.clip(np.round(a.astype(np.float64) * 255.0), 0, 255).astype(np.uint8)
    return np.ascontiguousarray(a)
