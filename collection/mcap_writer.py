"""One MCAP file per episode, in Foxglove's JSON schemas, so Foxglove opens it without plugins.

Topics (``log_time`` = simulation time since the episode started, in nanoseconds)::

    /camera/<camera>        foxglove.CompressedVideo   the dataset video's own frame (H.264, Annex B:
                                                       ``collection.video_frames``), one per camera and frame
                            foxglove.CompressedImage   or a JPEG (cv2.imencode) where the codec is not H.264
    /joint_states           wall.JointState            observation.state, named
    /joint_targets          wall.JointState            raw actuator targets, named
    /action                 wall.Action                the 26-D action, named, with the DoF mask
    /ee_pose/<arm>          foxglove.PoseInFrame       end-effector pose in the robot-base frame
    /tf                     foxglove.FrameTransform    base -> <arm>_ee, for Foxglove's 3D panel
    /events                 foxglove.Log               instruction at t=0, then rubric events

Foxglove has no joint-state or action schema; the ``wall.*`` schemas are plain JSON schemas whose
arrays Foxglove's Plot panel can chart directly. The file is written to a temporary name and moved
into place once complete, so a crash never leaves a truncated ``.mcap`` behind.
"""

from __future__ import annotations

import base64
import contextlib
import json
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from collection.atomic import atomic_path
from collection.errors import CollectionError
from collection.features import DatasetSchema
from collection.frame import RecordedFrame
from sim.action_space import ACTION_NAMES

LOG_INFO = 2  # foxglove.Log level

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
_VEC3 = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z")},
}
_QUAT = {
    "type": "object",
    "properties": {k: {"type": "number"} for k in ("x", "y", "z", "w")},
}
_NUMBERS = {"type": "array", "items": {"type": "number"}}
_STRINGS = {"type": "array", "items": {"type": "string"}}


def _schema(title: str, description: str, properties: dict) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": properties}


# A camera frame's bytes in one of a format's encodings; an image and a video frame share the fields.
_CODED_FRAME = {
    "timestamp": _TIME,
    "frame_id": {"type": "string"},
    "data": {"type": "string", "contentEncoding": "base64"},
    "format": {"type": "string"},
}

SCHEMAS: dict[str, dict] = {
    "foxglove.CompressedImage": _schema("foxglove.CompressedImage", "A compressed image", _CODED_FRAME),
    "foxglove.CompressedVideo": _schema(
        "foxglove.CompressedVideo", "A single frame of a compressed video bitstream", _CODED_FRAME
    ),
    "foxglove.PoseInFrame": _schema(
        "foxglove.PoseInFrame",
        "A timestamped pose for an object or reference frame in 3D space",
        {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {"type": "object", "properties": {"position": _VEC3, "orientation": _QUAT}},
        },
    ),
    "foxglove.FrameTransform": _schema(
        "foxglove.FrameTransform",
        "A transform between two reference frames in 3D space",
        {
            "timestamp": _TIME,
            "parent_frame_id": {"type": "string"},
            "child_frame_id": {"type": "string"},
            "translation": _VEC3,
            "rotation": _QUAT,
        },
    ),
    "foxglove.Log": _schema(
        "foxglove.Log",
        "A log message",
        {
            "timestamp": _TIME,
            "level": {"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
    ),
    "wall.JointState": _schema(
        "wall.JointState",
        "Named joint-space values",
        {"timestamp": _TIME, "name": _STRINGS, "position": _NUMBERS},
    ),
    "wall.Action": _schema(
        "wall.Action",
        "The 26-D Wall-OSS action; masked dimensions carry zeros",
        {"timestamp": _TIME, "name": _STRINGS, "value": _NUMBERS, "dof_mask": _NUMBERS},
    ),
}


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def _xyzw(quat_wxyz: np.ndarray) -> dict:
    w, x, y, z = (float(v) for v in quat_wxyz)
    return {"x": x, "y": y, "z": z, "w": w}


def _xyz(pos: np.ndarray) -> dict:
    return dict(zip("xyz", (float(v) for v in pos), strict=True))


def encode_jpeg(image: np.ndarray, quality: int = 90) -> bytes:
    """(H, W, 3) RGB uint8 -> JPEG bytes (OpenCV expects BGR)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise CollectionError(f"JPEG encoding failed for an image of shape {image.shape}")
    return buf.tobytes()


class _Channels:
    """Registers schemas and channels lazily, one per topic."""

    def __init__(self, writer: Writer):
        self.writer = writer
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}

    def write(self, topic: str, schema: str, t_ns: int, msg: dict) -> None:
        if topic not in self.channel_ids:
            if schema not in self.schema_ids:
                data = json.dumps(SCHEMAS[schema]).encode()
                self.schema_ids[schema] = self.writer.register_schema(schema, SchemaEncoding.JSONSchema, data)
            self.channel_ids[topic] = self.writer.register_channel(topic, MessageEncoding.JSON, self.schema_ids[schema])
        self.writer.add_message(self.channel_ids[topic], t_ns, json.dumps(msg).encode(), t_ns)


@contextlib.contextmanager
def episode_mcap(
    path: str | Path,
    schema: DatasetSchema,
    instruction: str,
    metadata: dict[str, str] | None = None,
    jpeg_quality: int = 90,
    video_format: str = "h264",
) -> Iterator[Callable[..., None]]:
    """Open one episode's MCAP file; yields ``write(frame, video=None)`` to call per frame.

    ``video`` maps each camera to that frame's encoded video frame (``video_format``, Annex B);
    without it the frame's images are written as JPEG. The file appears at ``path`` only when the
    block exits cleanly.
    """
    mask = schema.dof_mask_array().tolist()
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        writer = Writer(f)
        writer.start(profile="", library="wall-studio collection")
        ch = _Channels(writer)
        writer.add_metadata("episode", {"robot": schema.robot, "instruction": instruction, **(metadata or {})})
        ch.write("/events", "foxglove.Log", 0, _log(0, instruction, "instruction"))
        t0: list[float] = []  # the first frame's time: log times count from the episode start

        def write(frame: RecordedFrame, video: Mapping[str, bytes] | None = None) -> None:
            if not t0:
                t0.append(frame.time)
            t = int(round((frame.time - t0[0]) * 1e9))
            _write_cameras(ch, frame, schema.cameras, t, jpeg_quality, video, video_format)
            _write_state(ch, frame, mask, schema, t)

        yield write
        writer.finish()


def write_episode_mcap(
    path: str | Path,
    frames: Sequence[RecordedFrame],
    schema: DatasetSchema,
    instruction: str,
    metadata: dict[str, str] | None = None,
    jpeg_quality: int = 90,
    video: Mapping[str, Sequence[bytes]] | None = None,
    video_format: str = "h264",
) -> Path:
    """Write one episode's frames to ``path``; returns ``path``. The cameras come from ``video``
    (camera -> one encoded frame per frame, see :func:`episode_mcap`), else from the frames' images."""
    if video is not None:
        for cam in schema.cameras:
            if len(video[cam]) != len(frames):
                raise CollectionError(f"camera {cam!r} has {len(video[cam])} video frames for {len(frames)} frames")
    with episode_mcap(path, schema, instruction, metadata, jpeg_quality, video_format) as write:
        for k, frame in enumerate(frames):
            write(frame, None if video is None else {cam: video[cam][k] for cam in schema.cameras})
    return Path(path)


def _log(t_ns: int, message: str, name: str) -> dict:
    return {"timestamp": _stamp(t_ns), "level": LOG_INFO, "message": message, "name": name, "file": "", "line": 0}


def _write_cameras(
    ch: _Channels,
    frame: RecordedFrame,
    cameras: Sequence[str],
    t: int,
    quality: int,
    video: Mapping[str, bytes] | None,
    video_format: str,
) -> None:
    stamp = _stamp(t)
    if video is None and frame.images is None:
        raise CollectionError("a frame has no images; render them before writing the MCAP file")
    for cam in cameras:
        if video is not None:
            msg = {"timestamp": stamp, "frame_id": cam, "data": _b64(video[cam]), "format": video_format}
            ch.write(f"/camera/{cam}", "foxglove.CompressedVideo", t, msg)
        else:
            msg = {"timestamp": stamp, "frame_id": cam, "data": _b64(encode_jpeg(frame.images[cam], quality))}
            ch.write(f"/camera/{cam}", "foxglove.CompressedImage", t, {**msg, "format": "jpeg"})


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode()


def _write_state(ch: _Channels, frame: RecordedFrame, mask: list, schema: DatasetSchema, t: int) -> None:
    stamp = _stamp(t)
    vectors = {
        "/joint_states": {"name": list(schema.state_names), "position": frame.state.tolist()},
        "/joint_targets": {"name": list(schema.joint_target_names), "position": frame.joint_targets.tolist()},
    }
    for topic, msg in vectors.items():
        ch.write(topic, "wall.JointState", t, {"timestamp": stamp, **msg})
    action = {"timestamp": stamp, "name": list(ACTION_NAMES), "value": frame.action.tolist(), "dof_mask": mask}
    ch.write("/action", "wall.Action", t, action)
    for arm, (pos, quat) in frame.ee_poses.items():
        position, orientation = _xyz(pos), _xyzw(quat)
        pose = {"timestamp": stamp, "frame_id": "base", "pose": {"position": position, "orientation": orientation}}
        ch.write(f"/ee_pose/{arm}", "foxglove.PoseInFrame", t, pose)
        tf = {
            "timestamp": stamp,
            "parent_frame_id": "base",
            "child_frame_id": f"{arm}_ee",
            "translation": position,
            "rotation": orientation,
        }
        ch.write("/tf", "foxglove.FrameTransform", t, tf)
    for event in frame.events:
        ch.write("/events", "foxglove.Log", t, _log(t, event, "rubric"))
