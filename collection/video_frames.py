"""An episode's camera frames as its video encoder wrote them, for the MCAP file.

The MCAP file's camera topics carry the dataset video's own H.264 frames (``foxglove.CompressedVideo``)
instead of a JPEG per camera and frame: the frames are encoded once, not twice. JPEG encoding was a
seventh of the recording process's CPU (``benchmarks/record_speed.py``). Foxglove wants each message
to hold one frame in Annex B form, with the parameter sets in front of each keyframe, and no
B-frames. FFmpeg's ``h264_mp4toannexb`` bitstream filter rewrites the MP4's samples that way, and
x264 at its ``ultrafast`` preset (:data:`collection.encoding.X264_PRESET`) makes no B-frames.
Nothing is decoded here. Other codecs keep JPEG images (:func:`mcap_video_format` is ``None``).
"""

from __future__ import annotations

from pathlib import Path

from collection.errors import CollectionError

# Dataset codecs whose frames go into the MCAP file as they are, and Foxglove's name for them.
_FORMATS = {"h264": "h264"}


def mcap_video_format(vcodec: str) -> str | None:
    """Foxglove's ``format`` for a dataset codec whose frames the MCAP file can carry, else ``None``."""
    return _FORMATS.get(vcodec)


def annexb_frames(path: str | Path, start: float, end: float, fps: int) -> list[bytes]:
    """The frames of ``path`` (an MP4 file) from ``start`` to ``end`` seconds, one Annex B access
    unit each, in order. Raises if the stream reorders frames (B-frames), which Foxglove cannot play."""
    import av
    from av.bitstream import BitStreamFilterContext

    half = 0.5 / fps
    out: list[bytes] = []
    last_pts = None
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        annexb = BitStreamFilterContext(f"{stream.codec_context.name}_mp4toannexb", stream)
        for packet in container.demux(stream):
            if packet.pts is None:  # the demuxer's end-of-stream packet
                continue
            if last_pts is not None and packet.pts <= last_pts:
                raise CollectionError(f"{path} reorders frames (B-frames); the MCAP file cannot carry them")
            last_pts = packet.pts
            t = float(packet.pts * stream.time_base)
            if start - half <= t < end - half:
                out.extend(bytes(p) for p in annexb.filter(packet))
    return out
