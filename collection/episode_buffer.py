"""The episode being recorded: its frames, each checked against the dataset schema as it arrives.

Both writers use it: ``collection.recorder.Recorder`` (lerobot in this process) and
``collection.save_process.RemoteRecorder`` (lerobot in a save process, the frames recorded here).
Handing an episode over to its save always goes through ``collection.pending`` first, so a stopped
episode is on disk before anyone starts writing it into the dataset.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from collection.annotations import EpisodeAnnotation
from collection.errors import CollectionError
from collection.features import DatasetSchema
from collection.frame import RecordedFrame
from collection.pending import PendingStore
from sim.action_space import ACTION_DIM


class RecordsEpisodes:
    """The recording half of a recorder's API, over its ``_buffer`` (``Recorder``, ``RemoteRecorder``)."""

    _buffer: EpisodeBuffer

    @property
    def recording(self) -> bool:
        return self._buffer.recording

    @property
    def num_frames(self) -> int:
        return len(self._buffer.frames)

    def start_episode(self, instruction: str) -> None:
        self._buffer.start(instruction)

    def add_frame(self, frame: RecordedFrame) -> None:
        self._buffer.add(frame)

    def discard_episode(self) -> int:
        """Drop the episode in progress; returns how many frames were dropped."""
        return self._buffer.discard()


class EpisodeBuffer:
    def __init__(self, schema: DatasetSchema) -> None:
        self.schema = schema
        self.instruction: str | None = None  # None: no episode in progress
        self.frames: list[RecordedFrame] = []

    @property
    def recording(self) -> bool:
        return self.instruction is not None

    def start(self, instruction: str) -> None:
        if self.frames:
            raise CollectionError(f"an episode with {len(self.frames)} frames is in progress; save or discard it first")
        if not instruction:
            raise CollectionError("an episode needs a non-empty instruction (the LeRobot task string)")
        self.instruction = instruction

    def add(self, frame: RecordedFrame) -> None:
        if self.instruction is None:
            raise CollectionError("no episode in progress; call start_episode(instruction) first")
        self.frames.append(self.check(frame))

    def discard(self) -> int:
        """Drop the episode in progress; returns how many frames were dropped."""
        n = len(self.frames)
        self.instruction, self.frames = None, []
        return n

    def store(
        self,
        store: PendingStore,
        annotation: EpisodeAnnotation,
        context: dict,
        first: int | None = None,
        undrawable: str | None = None,
    ) -> tuple[str, str, list[RecordedFrame]]:
        """Write the episode (or its first ``first`` frames) to ``store``: (pending name, instruction, frames).

        Without ``first`` the episode ends; with it the caller records on into the same episode (and
        discards it later). If writing fails, nothing changes: the episode is still being recorded.
        ``undrawable``: nothing can draw frames recorded without images, and the error says this if
        there are any (what to pass instead); None: a renderer will draw them.
        """
        if self.instruction is None or not self.frames:
            raise CollectionError("no frames recorded; nothing to save")
        instruction = self.instruction
        frames = self.frames if first is None else self.frames[:first]
        if undrawable and any(f.images is None for f in frames):
            raise CollectionError(f"some frames have no images; {undrawable}")
        name = store.write(instruction, frames, annotation, context)
        if first is None:
            self.discard()
        return name, instruction, frames

    # -- checks ----------------------------------------------------------------------------------

    def check(self, f: RecordedFrame) -> RecordedFrame:
        """The frame with arrays of the schema's shapes and dtypes (copied), or a CollectionError."""
        s = self.schema
        want = {
            "state": (f.state, len(s.state_names)),
            "action": (f.action, ACTION_DIM),
            "joint_targets": (f.joint_targets, len(s.joint_target_names)),
            "physics_state": (f.physics_state, s.physics_state_dim),
        }
        for name, (value, n) in want.items():
            if np.shape(value) != (n,):
                raise CollectionError(f"frame {name} has shape {np.shape(value)}, expected ({n},)")
        out = replace(
            f,
            state=np.asarray(f.state, np.float32),
            action=np.asarray(f.action, np.float32),
            joint_targets=np.asarray(f.joint_targets, np.float32),
            physics_state=np.array(f.physics_state, np.float64),  # a copy: callers reuse buffers
        )
        if f.images is not None:
            out.images = self.check_images(f.images)
        return out

    def check_images(self, images: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        h, w = self.schema.image_size
        if set(images) != set(self.schema.cameras):
            raise CollectionError(
                f"frame images are for cameras {sorted(images)}, expected {list(self.schema.cameras)}"
            )
        for cam, img in images.items():
            if img.shape != (h, w, 3) or img.dtype != np.uint8:
                raise CollectionError(
                    f"camera {cam!r} image is {img.dtype}{list(img.shape)}, expected uint8[{h}, {w}, 3]"
                )
        return dict(images)
