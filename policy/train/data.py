"""The trainer's view of the data pipeline: datasets -> sources -> training set -> batches.

:class:`BatchStream` walks the pipeline's :class:`~policy.data.sampling.TrajectorySampler` itself
and asks :class:`~policy.data.pipeline.WallDataset` for each draw's sample with the draw's own
generator (seeded by seed, rank, epoch and the draw's position in the epoch). Its state is the
sampler's state after the last consumed draw, so a resumed run builds exactly the batches the
uninterrupted run would have built. Loading runs in the training process (no DataLoader workers),
which keeps that position exact.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from policy.batch import Batch
from policy.data.mapping import SourceMapping, wall_studio_mapping
from policy.data.pipeline import TrainingSet, WallDataset
from policy.data.source import LeRobotSource
from policy.errors import PolicyError

MAPPING_FILE = "meta/source_mapping.json"  # optional: how a foreign dataset maps to the 26-D schema
IMAGE_PREFIX = "observation.images."


def dataset_cameras(root: Path) -> tuple[str, ...]:
    """Camera names of a Wall Studio recording (its ``observation.images.<camera>`` features)."""
    info = json.loads((root / "meta" / "info.json").read_text())
    return tuple(k[len(IMAGE_PREFIX) :] for k in info.get("features", {}) if k.startswith(IMAGE_PREFIX))


def source_mapping(root: Path) -> SourceMapping:
    """The dataset's own mapping file when it has one, else the Wall Studio recording layout."""
    if (root / MAPPING_FILE).is_file():
        return SourceMapping.load(root / MAPPING_FILE)
    cameras = dataset_cameras(root)
    if not cameras:
        raise PolicyError(f"dataset {root} has no camera features and no {MAPPING_FILE}")
    return wall_studio_mapping(root.name, cameras)


def open_sources(paths: Sequence[str | Path]) -> list[LeRobotSource]:
    if not paths:
        raise PolicyError("training needs at least one --dataset")
    roots = [Path(p).expanduser().resolve() for p in paths]
    missing = [str(r) for r in roots if not (r / "meta" / "info.json").is_file()]
    if missing:
        raise PolicyError(f"not LeRobot datasets (no meta/info.json): {', '.join(missing)}")
    names = [r.name for r in roots]
    if len(set(names)) != len(names):
        raise PolicyError(f"datasets must have distinct folder names, got {names}")
    return [LeRobotSource(r, source_mapping(r)) for r in roots]


def common_fps(sources: Sequence[LeRobotSource]) -> int:
    """The action horizon is one second of frames; sources at different rates cannot share one tokenizer."""
    rates = sorted({s.fps for s in sources})
    if len(rates) != 1:
        raise PolicyError(f"datasets record at different rates {rates} fps; train on datasets of one rate")
    return rates[0]


def tokenizer_chunks(training_set: TrainingSet, max_chunks: int = 4096, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Normalised (N, H, 26) chunks and (N, 26) DoF masks from the drawable frames, to fit a tokenizer."""
    rng = np.random.default_rng(seed)
    anchors = [(e, int(f)) for e, frames in enumerate(training_set.kept) for f in frames]
    if not anchors:
        raise PolicyError("no drawable frames: every frame was filtered as stationary")
    pick = rng.choice(len(anchors), min(max_chunks, len(anchors)), replace=False)
    chunks, masks = [], []
    for i in sorted(pick):
        chunk, valid, mask = training_set.normalized_chunk(*anchors[i])
        chunks.append(np.where(valid[:, None], chunk, chunk[valid][-1]))  # padding repeats the last frame
        masks.append(mask)
    return np.stack(chunks).astype(np.float32), np.stack(masks)


@dataclass
class BatchStream:
    """Endless batches of ``batch_size`` samples for this rank (see the module docstring)."""

    dataset: WallDataset
    batch_size: int

    def __post_init__(self) -> None:
        if self.batch_size < 1:
            raise PolicyError(f"batch size must be >= 1, got {self.batch_size}")
        self._draws = iter(())

    @property
    def sampler(self):
        return self.dataset.sampler

    def _next_draw(self) -> tuple[int, int, np.random.Generator]:
        # Up to three tries: the current iterator, the rest of this epoch (empty when a resume lands
        # exactly on its end), a whole fresh epoch; only an epoch with no draws for this rank fails.
        for _ in range(3):
            for draw in self._draws:
                # The sampler advanced its position past this draw before yielding it.
                position = self.sampler.position - 1
                return draw.episode, draw.frame, self.dataset.draw_rng(self.sampler.epoch, position)
            self._draws = iter(self.sampler)
        raise PolicyError(
            f"rank {self.sampler.rank} gets no draws in an epoch of this data "
            f"({self.sampler.world_size} processes); raise the epoch size or use fewer processes"
        )

    def __iter__(self) -> Iterator[Batch]:
        return self

    def __next__(self) -> Batch:
        draws = [self._next_draw() for _ in range(self.batch_size)]
        return self.dataset.builder.collate(self.dataset.samples(draws))

    def state_dict(self) -> dict[str, Any]:
        """The sampler after the last consumed draw (an epoch just finished counts as its end)."""
        return self.sampler.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.sampler.load_state_dict(state)
        self._draws = iter(())


def epoch_size(sources: Sequence[LeRobotSource], world_size: int) -> int | None:
    """Draws per epoch: one per trajectory (the pipeline's default), but at least one per process,
    or a rank of a tiny dataset would get empty epochs."""
    episodes = sum(len(s.episodes) for s in sources)
    return None if episodes >= world_size else world_size
