"""Video codec choice for recordings, and quiet encoders.

lerobot encodes each camera's frames as they are added (``streaming_encoding``), one PyAV encoder
thread per camera, with its own settings (keyframe every 2 frames, CRF 30, yuv420p). Both codecs
offered decode through torchcodec, lerobot's video backend; H.264 is the default here because it
keeps up with rendering on a CPU-only machine.

:func:`tune_encoders` sets two things lerobot 0.4.4 does not expose, both measured on one CPU core
for a 224² camera (``benchmarks/record_speed.py``):

- libx264's speed preset. lerobot passes none, so x264 runs its ``medium`` preset (~4.3 ms a
  frame); ``veryfast`` takes ~1.7 ms at the same CRF.
- The pixels that feed each frame's running image statistics. Every encoder thread updates
  quantile histograms with all of a frame's pixels, and ``np.histogram`` sorts them: ~10 ms a
  frame per camera, more than encoding itself. The statistics now see every ``stride``-th pixel in
  each direction (at most ``STATS_SIDE`` a side; lerobot itself subsamples images of 300 px and
  more), as float32. The cast also fixes lerobot's own bug (huggingface/lerobot#3682, fixed
  upstream after 0.4.4): squaring uint8 pixels overflowed, so every image ``std`` in
  ``stats.json`` came out near 0 and a LeRobot policy normalising its cameras by it divided by ~0.

Encoders log on their own: libx264 prints a block of statistics when each video closes, SVT-AV1
its whole configuration when each opens. :func:`quiet_encoders` keeps errors only, so a recording
logs one line per episode.
"""

from __future__ import annotations

import os

import numpy as np

from collection.errors import CollectionError

DEFAULT_CODEC = "h264"
# What lerobot's writer accepts and torchcodec decodes (hardware encoders are not offered: they
# depend on the machine, and "auto" would make the codec of a dataset depend on where it was made).
CODECS = ("h264", "hevc", "libsvtav1")
X264_PRESET = "veryfast"  # libx264 / libx265 speed preset (lerobot's writer sets none: "medium")
STATS_SIDE = 64  # image statistics sample at most about this many pixels a side


def check_codec(vcodec: str) -> str:
    if vcodec not in CODECS:
        raise CollectionError(f"unknown video codec {vcodec!r}; valid: {', '.join(CODECS)}")
    return vcodec


def quiet_encoders() -> None:
    """FFmpeg (libx264 included) logs errors only; SVT-AV1 too. Idempotent; call before encoding.

    lerobot's encoder threads restore FFmpeg's default log callback when they finish, which prints
    to stderr at FFmpeg's own level, so the level itself is what has to go down, not a Python logger.
    """
    import av.logging

    av.logging.set_level(av.logging.ERROR)  # while PyAV's own callback is installed
    av.logging.set_libav_level(av.logging.ERROR)  # FFmpeg's default callback, once lerobot restores it
    os.environ.setdefault("SVT_LOG", "1")  # read by SVT-AV1 when an encoder starts
    import datasets

    datasets.disable_progress_bars()  # lerobot's per-episode parquet "Map" bars: one line per episode is enough


def stats_pixels(img: np.ndarray, target_size: int = 150, max_size_threshold: int = 300) -> np.ndarray:
    """The pixels of a (C, H, W) image that its running statistics see, as float32.

    Replaces lerobot's ``auto_downsample_height_width`` (same signature; its size arguments are
    lerobot's and ignored here): a regular grid, so means, spreads and quantiles stay those of the
    image (``tests/test_recording_speed.py`` bounds the difference).
    """
    _, h, w = img.shape
    stride = max(1, -(-max(h, w) // STATS_SIDE))
    return np.asarray(img[:, ::stride, ::stride], dtype=np.float32)


def _with_preset(get_options):
    def options(vcodec, g=2, crf=30, preset=None):
        out = get_options(vcodec, g, crf, preset)
        if vcodec in ("h264", "hevc"):
            out.setdefault("preset", X264_PRESET)
        return out

    options.wall_tuned = True
    return options


def tune_encoders(preset: bool = True, stats: bool = True) -> None:
    """Point lerobot's encoder threads at :data:`X264_PRESET` and :func:`stats_pixels`; idempotent.

    Both are module attributes lerobot looks up each time a video starts, so this must run before
    a recorder's first frame (``Recorder`` calls it on open). The switches exist for
    ``benchmarks/record_speed.py --levers``, which measures what each one buys.
    """
    from lerobot.datasets import compute_stats, video_utils

    if preset and not getattr(video_utils._get_codec_options, "wall_tuned", False):
        video_utils._get_codec_options = _with_preset(video_utils._get_codec_options)
    if stats:
        compute_stats.auto_downsample_height_width = stats_pixels
