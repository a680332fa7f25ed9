"""Video codec choice for recordings, and quiet encoders.

lerobot encodes each camera's frames as they are added (``streaming_encoding``), one PyAV encoder
thread per camera, with its own settings (keyframe every 2 frames, CRF 30, yuv420p). Both codecs
offered decode through torchcodec, lerobot's video backend; H.264 is the default here because it
keeps up with rendering on a CPU-only machine.

:func:`tune_lerobot_saving` changes what lerobot 0.4.4 does not expose: what feeds each frame's
running image statistics, the per-save embedding of image bytes (which video-only tables skip), and
x264's speed preset. Every encoder thread updates quantile histograms with all of a frame's pixels,
and ``np.histogram`` sorts them: ~10 ms a frame per 224² camera on one CPU core, more than encoding
itself (``benchmarks/record_speed.py --levers``: demos end to end went from ~0.5 to ~0.7 of the
bare render). The statistics now see every ``stride``-th pixel in each direction (at most
``STATS_SIDE`` a side; lerobot itself subsamples images of 300 px and more) of every frame, as
counts of pixel values (:mod:`collection.pixel_stats`), which also keeps them clear of lerobot's own
bug (huggingface/lerobot#3682, fixed upstream after 0.4.4): squaring uint8 pixels overflowed, so
every image ``std`` in ``stats.json`` came out near 0 and a LeRobot policy normalising its cameras
by it divided by ~0.

libx264 runs at :data:`X264_PRESET` (lerobot 0.4.4 sets a preset for SVT-AV1 only, so x264 ran
at ``medium``). On 240 rendered 224² frames, lerobot's GOP 2 and CRF 30, one thread:

    preset      ms/frame   PSNR      size
    medium      0.82       31.3 dB   258 KiB
    veryfast    0.50       30.9 dB   258 KiB
    ultrafast   0.27       33.4 dB   495 KiB

``ultrafast`` drops CABAC and most motion search: a third of the encoding time, at higher quality
for ~1.9x the bytes (~2 KB a 224² frame). On a CPU-only machine the three encoders are a third of
what a save costs beside rendering, so time wins over bytes. (An earlier, slower machine measured
``veryfast`` at 0.99x on demos end to end, when rendering dwarfed everything else.)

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
STATS_SIDE = 64  # image statistics sample at most about this many pixels a side
X264_PRESET = "ultrafast"  # libx264's speed preset; HEVC and SVT-AV1 keep lerobot's settings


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
    """The pixels of a (C, H, W) image that its running statistics see, in the image's own dtype.

    Replaces lerobot's ``auto_downsample_height_width`` (same signature; its size arguments are
    lerobot's and ignored here): a regular grid, so means, spreads and quantiles stay those of the
    image (``tests/test_recording_speed.py`` bounds the difference).
    """
    _, h, w = img.shape
    stride = max(1, -(-max(h, w) // STATS_SIDE))
    return np.ascontiguousarray(img[:, ::stride, ::stride])


def tune_lerobot_saving() -> None:
    """Point lerobot's image statistics at :func:`stats_pixels`, counted as pixel values
    (:class:`collection.pixel_stats.PixelCountStats`), its per-save image embedding at
    :func:`embed_images_if_any` and its x264 encoders at :data:`X264_PRESET`; idempotent.

    All four are module attributes lerobot looks up each time they are used, so this must run before a
    recorder's first frame (``Recorder`` calls it on open).
    """
    from lerobot.datasets import compute_stats, lerobot_dataset, video_utils

    from collection.pixel_stats import PixelCountStats

    compute_stats.auto_downsample_height_width = stats_pixels
    compute_stats.RunningQuantileStats = PixelCountStats
    lerobot_dataset.embed_images = embed_images_if_any
    if not getattr(video_utils._get_codec_options, "wall_studio", False):
        video_utils._get_codec_options = _with_x264_preset(video_utils._get_codec_options)


def _with_x264_preset(codec_options):
    """lerobot's ``_get_codec_options`` with :data:`X264_PRESET` for H.264 (its encoder threads
    and its one-shot encoder both look it up on the module when they open a video)."""

    def options(vcodec: str, *args, **kwargs) -> dict:
        out = codec_options(vcodec, *args, **kwargs)
        if vcodec == "h264":
            out["preset"] = X264_PRESET
        return out

    options.wall_studio = True
    return options


def embed_images_if_any(dataset):
    """lerobot's ``embed_images``, which a table with no image column does not need.

    ``save_episode`` calls it on every episode; it maps row by row over the whole table to embed
    image bytes, ~0.6 s for a 150-frame episode whose cameras are all videos, and changes nothing.
    """
    from datasets.features.features import require_storage_embed
    from lerobot.datasets.utils import embed_images

    if any(require_storage_embed(feature) for feature in dataset.features.values()):
        return embed_images(dataset)
    return dataset
