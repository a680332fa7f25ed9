"""Running image statistics that see every few frames of a video, as lerobot's offline statistics do.

lerobot's streaming encoder threads update a :class:`RunningQuantileStats` with every frame they
encode; each update rebuilds 5,000-bin histograms per channel, ~0.45 ms a 224² camera on one CPU core
even on :func:`collection.encoding.stats_pixels`' grid: a third of what saving costs a frame beside
rendering. lerobot's own offline path (``compute_episode_stats`` on image files) samples ~100 frames
of an episode of up to 500 (``sample_indices``), so a video's statistics never needed every frame.
:class:`FrameSampledStats` keeps the first and then every :data:`STATS_EVERY`-th batch it is given.
"""

from __future__ import annotations

import numpy as np
from lerobot.datasets.compute_stats import RunningQuantileStats

STATS_EVERY = 4  # a 400-frame episode: 100 frames, the density of lerobot's offline sample


class FrameSampledStats(RunningQuantileStats):
    """lerobot's running statistics over the first and every ``every``-th batch (frame) given.

    One batch is always kept whole, so lerobot's one-shot users (``get_feature_stats`` updates once
    with a whole column) get exactly what the parent class gives them.
    """

    def __init__(self, *args, every: int = STATS_EVERY, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.every = every
        self.offered = 0  # batches given, kept or not

    def update(self, batch: np.ndarray) -> None:
        keep = self.offered % self.every == 0
        self.offered += 1
        if keep:
            super().update(batch)
