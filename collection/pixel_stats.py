"""Image statistics from counts of pixel values.

lerobot's streaming encoder threads update a :class:`RunningQuantileStats` with every frame they
encode. Each update bins the frame into 5,000-bin histograms per channel (``np.histogram`` against
explicit edges: a binary search per pixel) and rebins every histogram whenever the minimum or the
maximum grows. Even on :func:`collection.encoding.stats_pixels`' grid, and kept to every fourth
frame, that was a quarter of an encoder thread's CPU, ~1 ms of a demo frame's ~40 (``py-spy`` of
``wall-studio demos``).

A uint8 channel takes only 256 values, so counting them (one ``np.bincount`` a frame) keeps all
that the statistics are made of, exactly: minimum, maximum, mean, spread and the histogram the
quantiles are read from. :class:`PixelCountStats` counts uint8 batches, every frame's. Asked for
its statistics, it gives lerobot's class the state one update with all the counted pixels would
have left, and lets it compute them. That is also what lerobot's running histograms approximate:
rebinning them as the range grows moves counts between bins. Batches of any other dtype (the state
and action columns, which ``get_feature_stats`` passes in one update) go to lerobot's class as they are.
"""

from __future__ import annotations

import numpy as np
from lerobot.datasets.compute_stats import RunningQuantileStats

_VALUES = np.arange(256, dtype=np.float64)  # what each count of a channel counts


class PixelCountStats(RunningQuantileStats):
    """lerobot's running statistics, counting pixel values for uint8 batches (see the module)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._pixel_counts: np.ndarray | None = None  # (C, 256) int64, for uint8 batches

    def update(self, batch: np.ndarray) -> None:
        if batch.dtype != np.uint8:
            if self._pixel_counts is not None:
                raise ValueError(f"a {batch.dtype} batch after uint8 ones: one statistics object counts one kind")
            super().update(batch)
            return
        if self._count and self._pixel_counts is None:
            raise ValueError("a uint8 batch after batches of another dtype: one statistics object counts one kind")
        batch = batch.reshape(-1, batch.shape[-1])  # (n, C)
        channels = batch.shape[1]
        if self._pixel_counts is None:
            self._pixel_counts = np.zeros((channels, 256), np.int64)
        elif channels != len(self._pixel_counts):
            raise ValueError("The length of new vectors does not match the initialized vector length.")
        # One bincount for all channels: channel c's values land in bins 256c .. 256c + 255.
        offsets = np.arange(0, 256 * channels, 256, dtype=np.intp)  # (C,)
        self._pixel_counts += np.bincount((batch + offsets).ravel(), minlength=256 * channels).reshape(channels, 256)

    def get_statistics(self) -> dict[str, np.ndarray]:
        if self._pixel_counts is not None:
            self._load_counts(self._pixel_counts)
        return super().get_statistics()

    def _load_counts(self, counts: np.ndarray) -> None:
        """Set lerobot's fields as one update with every counted pixel would have (its first update:
        edges from min - 1e-10 to max + 1e-10)."""
        n = int(counts[0].sum())
        self._count = n
        if n == 0:
            return  # the parent's "fewer than 2 vectors" error follows
        seen = counts > 0  # (C, 256)
        self._min = np.array([_VALUES[s][0] for s in seen])  # (C,)
        self._max = np.array([_VALUES[s][-1] for s in seen])  # (C,)
        self._mean = counts @ _VALUES / n  # (C,)
        self._mean_of_squares = counts @ _VALUES**2 / n  # (C,)
        self._bin_edges = [
            np.linspace(lo - 1e-10, hi + 1e-10, self._num_quantile_bins + 1) for lo, hi in zip(self._min, self._max)
        ]
        self._histograms = [
            np.histogram(_VALUES, bins=edges, weights=c)[0] for c, edges in zip(counts, self._bin_edges)
        ]
