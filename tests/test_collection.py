"""Recording: LeRobot v3 round trip, MCAP round trip, crash safety (SIGKILL), resume, names, annotations."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest

from collection import (
    Annotations,
    CollectionError,
    DatasetSchema,
    EpisodeAnnotation,
    RecordedFrame,
    Recorder,
    RubricMark,
    RubricOverride,
    Segment,
    check_name,
    episode_physics_states,
)
from collection.annotations import ANNOTATIONS_PATH
from sim.action_space import ACTION_NAMES

REPO = Path(__file__).resolve().parents[1]
H = W = 64  # the smallest size SVT-AV1 encodes comfortably
CAMS = ("head", "left_wrist", "right_wrist")


def make_schema(robot: str = "aloha", fps: int = 30, cameras=CAMS) -> DatasetSchema:
    mask = [True] * 20 + [False] * 6
    return DatasetSchema(
        robot=robot,
        fps=fps,
        cameras=tuple(cameras),
        image_size=(H, W),
        state_names=tuple(f"s{i}" for i in range(5)),
        joint_target_names=tuple(f"j{i}" for i in range(4)),
        physics_state_dim=7,
        dof_mask=tuple(mask),
    )


def image(i: int, cam: int) -> np.ndarray:
    return np.full((H, W, 3), (20 * i + 60 * cam) % 250, np.uint8)


def frame(i: int, schema: DatasetSchema, images: bool = True, episode: int = 0) -> RecordedFrame:
    return RecordedFrame(
        state=np.arange(5, dtype=np.float32) + i,
        action=np.linspace(0, 1, 26, dtype=np.float32) * i,
        joint_targets=np.full(4, 0.5 * i, np.float32),
        physics_state=np.array([np.pi * i, 1e-9 * i, episode, 0, 0, 0, 1 / 3]),
        time=i / schema.fps,
        images={c: image(i, k) for k, c in enumerate(schema.cameras)} if images else None,
        ee_poses={"left": (np.array([0.1, 0.2, 0.3 + i]), np.array([1.0, 0, 0, 0]))},
        events=("scored grasp (+2)",) if i == 2 else (),
    )


def annotation(**kw) -> EpisodeAnnotation:
    base = dict(task="toy", robot="aloha", source="scripted", instruction="stack the cubes", seed=3)
    return EpisodeAnnotation(**{**base, **kw})


def record(rec: Recorder, n: int, episode: int = 0, **ann) -> object:
    rec.start_episode("stack the cubes")
    for i in range(n):
        rec.add_frame(frame(i, rec.schema, episode=episode))
    return rec.save_episode(annotation(**ann))


def load(root: Path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset(f"local/{root.name}", root=root)


def test_lerobot_round_trip(tmp_path):
    root = tmp_path / "ds"
    with Recorder(root, make_schema()) as rec:
        saved = [record(rec, 6, episode=0), record(rec, 4, episode=1)]
    assert [s.index for s in saved] == [0, 1]
    assert all((root / f).is_file() for s in saved for f in s.files)

    ds = load(root)
    assert (ds.num_episodes, len(ds)) == (2, 10)
    assert ds.meta.robot_type == "aloha" and ds.fps == 30
    assert ds.meta.features["action"]["names"] == list(ACTION_NAMES)
    assert ds.meta.features["joint_targets"]["names"] == [f"j{i}" for i in range(4)]
    assert sorted(ds.meta.video_keys) == sorted(f"observation.images.{c}" for c in CAMS)
    item = ds[6 + 3]  # episode 1, frame 3
    assert item["episode_index"].item() == 1 and item["frame_index"].item() == 3
    assert item["task"] == "stack the cubes"
    np.testing.assert_allclose(item["observation.state"].numpy(), np.arange(5) + 3)
    np.testing.assert_allclose(item["action"].numpy(), np.linspace(0, 1, 26, dtype=np.float32) * 3)
    expected = frame(3, make_schema(), episode=1).physics_state
    np.testing.assert_allclose(item["physics_state"].numpy(), expected, rtol=1e-6)  # torch: float32
    np.testing.assert_array_equal(episode_physics_states(ds, 1)[3], expected)  # exact, for re-rendering
    np.testing.assert_array_equal(item["dof_mask"].numpy(), [1.0] * 20 + [0.0] * 6)
    for k in range(3):  # a decoded video frame: constant colour survives lossy coding
        pix = item[f"observation.images.{CAMS[k]}"].numpy()  # (3, H, W) in [0, 1]
        assert pix.shape == (3, H, W)
        assert abs(pix.mean() * 255 - image(3, k)[0, 0, 0]) < 4


def _read_mcap(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        topics = {c.id: c.topic for c in summary.channels.values()}
        counts = {topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()}
        msgs = [
            (ch.topic, schemas_of(summary, ch), json.loads(m.data), m.log_time) for _, ch, m in reader.iter_messages()
        ]
    return schemas, counts, msgs


def schemas_of(summary, channel) -> str:
    return summary.schemas[channel.schema_id].name


def _nal_types(annexb: bytes) -> set[int]:
    """The NAL unit types of an H.264 Annex B access unit (after each 00 00 01 start code)."""
    parts = annexb.split(b"\x00\x00\x01")[1:]
    return {p[0] & 0x1F for p in parts if p}


@pytest.mark.parametrize("vcodec", ["h264", "hevc"])
def test_mcap_round_trip(tmp_path, vcodec):
    """H.264 datasets carry the video's own frames in the MCAP file (decodable on their own, parameter
    sets before every keyframe, as Foxglove needs); other codecs a JPEG per frame."""
    import base64

    root = tmp_path / "ds"
    with Recorder(root, make_schema(), vcodec=vcodec) as rec:
        record(rec, 3)  # a second episode: its frames come from its own span of the videos
        saved = record(rec, 5)
    path = root / "mcap" / "episode_000001.mcap"
    assert saved.annotation.mcap == "mcap/episode_000001.mcap" and path.is_file()
    schemas, counts, msgs = _read_mcap(path)
    image_schema = "foxglove.CompressedVideo" if vcodec == "h264" else "foxglove.CompressedImage"
    assert {image_schema, "foxglove.PoseInFrame", "foxglove.FrameTransform", "foxglove.Log"} <= set(schemas)
    assert all(s.encoding == "jsonschema" for s in schemas.values())
    assert json.loads(schemas[image_schema].data)["properties"]["data"]["contentEncoding"] == "base64"
    for cam in CAMS:
        assert counts[f"/camera/{cam}"] == 5
    assert counts["/joint_states"] == counts["/action"] == counts["/ee_pose/left"] == counts["/tf"] == 5
    assert counts["/events"] == 2  # the instruction, then the rubric event of frame 2
    for k, cam in enumerate(CAMS):
        frames = [(m, t) for topic, schema, m, t in msgs if topic == f"/camera/{cam}"]
        assert all(schema == image_schema for topic, schema, _, _ in msgs if topic == f"/camera/{cam}")
        assert [round(t * 30 / 1e9) for _, t in frames] == list(range(5))
        data = [base64.b64decode(m["data"]) for m, _ in frames]
        if vcodec == "h264":
            import av

            assert {m["format"] for m, _ in frames} == {"h264"}
            assert all(d.startswith((b"\x00\x00\x00\x01", b"\x00\x00\x01")) for d in data)  # Annex B
            assert {7, 8, 5} <= _nal_types(data[0]) and {7, 8, 5} <= _nal_types(data[2])  # SPS, PPS, IDR
            decoder = av.CodecContext.create("h264", "r")
            decoded = [f.to_ndarray(format="rgb24") for d in data for f in decoder.decode(av.Packet(d))]
            decoded += [f.to_ndarray(format="rgb24") for f in decoder.decode(None)]
        else:
            assert {m["format"] for m, _ in frames} == {"jpeg"}
            decoded = [cv2.imdecode(np.frombuffer(d, np.uint8), cv2.IMREAD_COLOR) for d in data]
        assert len(decoded) == 5
        for i, pix in enumerate(decoded):  # a constant colour survives either lossy coding
            assert pix.shape == (H, W, 3) and abs(int(pix[0, 0, 0]) - int(image(i, k)[0, 0, 0])) < 4
    events = [m["message"] for topic, _, m, _ in msgs if topic == "/events"]
    assert events == ["stack the cubes", "scored grasp (+2)"]
    action = next(m for topic, _, m, _ in msgs if topic == "/action")
    assert action["name"] == list(ACTION_NAMES) and len(action["value"]) == 26


CHILD = textwrap.dedent(
    """
    import os, sys, time
    sys.path.insert(0, {repo!r})
    sys.path.insert(0, {tests!r})
    os.environ["HF_HUB_OFFLINE"] = "1"
    from test_collection import make_schema, record, frame
    from collection import Recorder
    mode = sys.argv[1]
    rec = Recorder(sys.argv[2], make_schema())
    record(rec, 4, episode=0)
    record(rec, 3, episode=1)
    if mode == "in_save":
        # Die at lerobot's worst moment: info.json already counts the episode, writers still open.
        from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
        original = LeRobotDatasetMetadata.save_episode
        def save_then_die(self, *a, **k):
            original(self, *a, **k)
            os.kill(os.getpid(), 9)
        LeRobotDatasetMetadata.save_episode = save_then_die
        record(rec, 5, episode=2)
    rec.start_episode("stack the cubes")
    for i in range(10_000):
        rec.add_frame(frame(i % 50, rec.schema))
        if i == 20:
            print("RECORDING", flush=True)
        time.sleep(0.001)
    """
)


def run_and_kill(mode: str, root: Path) -> None:
    script = CHILD.format(repo=str(REPO), tests=str(REPO / "tests"))
    proc = subprocess.Popen([sys.executable, "-c", script, mode, str(root)], stdout=subprocess.PIPE, text=True)
    try:
        if mode == "in_save":
            assert proc.wait(timeout=120) == -signal.SIGKILL  # it killed itself mid-save
            return
        line = "?"
        while line and line.strip() != "RECORDING":
            line = proc.stdout.readline()  # "" once the child has exited
        assert line, f"the recording child exited early with code {proc.wait()}"
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()


def test_kill9_while_recording_keeps_saved_episodes(tmp_path):
    root = tmp_path / "ds"
    run_and_kill("recording", root)
    ds = load(root)  # straight lerobot, no repair step needed
    assert (ds.num_episodes, len(ds)) == (2, 7)
    assert ds[5]["episode_index"].item() == 1
    with Recorder(root, make_schema()) as rec:  # and recording resumes
        assert rec.recovered is None and rec.num_episodes == 2
        assert record(rec, 2, episode=2).index == 2
    assert len(load(root)) == 9


def test_kill9_inside_save_is_rolled_back(tmp_path):
    root = tmp_path / "ds"
    run_and_kill("in_save", root)
    assert (root / ".wall_journal" / "pending.json").is_file()
    from datasets.exceptions import DatasetGenerationError

    with pytest.raises(DatasetGenerationError):  # lerobot alone cannot read it: a parquet file has no footer
        load(root)
    with Recorder(root, make_schema()) as rec:
        assert rec.recovered == "rolled back the interrupted save of episode 2"
        (again,) = rec.resumed  # the episode had been handed over, so it is saved again from .wall_pending
        assert (again.result().index, again.result().num_frames) == (2, 5)
        assert record(rec, 2, episode=3).index == 3
    ds = load(root)
    assert (ds.num_episodes, len(ds)) == (4, 14)
    assert [ds[k]["physics_state"][2].item() for k in (8, 13)] == [2, 3]


def test_resume_appends_and_mismatch_is_refused(tmp_path):
    root = tmp_path / "ds"
    with Recorder(root, make_schema()) as rec:
        record(rec, 3)
    with Recorder(root, make_schema()) as rec:
        assert rec.num_episodes == 1
        with pytest.raises(CollectionError, match="already open in another recorder"):
            Recorder(root, make_schema())
        assert record(rec, 2, episode=1).index == 1
    assert load(root).num_episodes == 2
    cases = {
        "robot": make_schema(robot="mobile_aloha"),
        "fps": make_schema(fps=15),
        "cameras": make_schema(cameras=("head", "left_wrist")),
    }
    for what, schema in cases.items():
        with pytest.raises(CollectionError, match=f"does not match.*\n.*{what}"):
            Recorder(root, schema)
    assert Annotations.load(root).indices() == [0, 1]


def test_empty_dataset_is_reopened(tmp_path):
    root = tmp_path / "ds"
    Recorder(root, make_schema()).close()  # created, nothing saved: lerobot cannot load it yet
    with Recorder(root, make_schema()) as rec:
        assert rec.num_episodes == 0
        record(rec, 2)
    assert load(root).num_episodes == 1
    with pytest.raises(CollectionError, match="not a LeRobot dataset"):
        (tmp_path / "other").mkdir()
        (tmp_path / "other" / "notes.txt").write_text("mine")
        Recorder(tmp_path / "other", make_schema())


@pytest.mark.parametrize("name", ["../x", "/etc", "a/b", "", "..", ".hidden", "a\\b", "x y", "é", "a" * 101])
def test_hostile_names_are_rejected(tmp_path, name):
    with pytest.raises(CollectionError, match="name"):
        Recorder.open(tmp_path, name, make_schema())
    assert list(tmp_path.iterdir()) == []


def test_safe_names_pass(tmp_path):
    assert check_name("demo_block-sorting.v2") == "demo_block-sorting.v2"
    with Recorder.open(tmp_path, "demos.1", make_schema()) as rec:
        assert rec.root == (tmp_path / "demos.1").resolve()


def test_annotations_survive_reopen(tmp_path):
    root = tmp_path / "ds"
    rubric = (RubricMark("grasp", 2.0, 2, 0.07), RubricMark("lift", 3.0, 4, 0.13))
    with Recorder(root, make_schema()) as rec:
        saved = record(
            rec,
            6,
            paraphrases=("put one cube on the other",),
            rubric=rubric,
            progress=50.0,
            segments=(Segment("grasp", 0, 3), Segment("lift", 3, 6)),
            tags=("demo",),
        )
    assert saved.annotation.num_frames == 6 and saved.annotation.episode_index == 0
    doc = json.loads((root / ANNOTATIONS_PATH).read_text())
    assert doc["version"] == 1 and doc["episodes"]["0"]["rubric"][1]["key"] == "lift"

    ann = Annotations.load(root)
    assert ann.get(0) == saved.annotation
    ann.update(0, tags=("demo", "reviewed"), rubric_overrides={"lift": RubricOverride(False, 3.0, "dropped")})
    ann.save()
    again = Annotations.load(root).get(0)
    assert again.tags == ("demo", "reviewed") and again.rubric_overrides["lift"].note == "dropped"
    assert again.scored_keys() == {"grasp"} and again.effective_progress() == 20.0
    with pytest.raises(CollectionError, match="no annotation for episode 5"):
        again_all = Annotations.load(root)
        again_all.get(5)
    with Recorder(root, make_schema()) as rec:  # edits made while a recorder is open survive its saves
        with Annotations.edit(root) as live:
            live.update(0, tags=("demo", "reviewed", "live"))
        record(rec, 2, episode=1)
    assert Annotations.load(root).get(0).tags == ("demo", "reviewed", "live")
    assert Annotations.load(root).indices() == [0, 1]

    (root / ANNOTATIONS_PATH).write_text(json.dumps({"version": 99, "episodes": {}}))
    with pytest.raises(CollectionError, match="unsupported annotations version 99"):
        Annotations.load(root)
    with pytest.raises(CollectionError, match="source 'dream'"):
        annotation(source="dream")
    with pytest.raises(CollectionError, match="outside the episode"):
        EpisodeAnnotation("t", "aloha", "teleop", "x", segments=(Segment("a", 0, 9),), num_frames=5)


def test_discard_and_bad_frames(tmp_path):
    root = tmp_path / "ds"
    schema = make_schema()
    with Recorder(root, schema) as rec:
        rec.start_episode("stack the cubes")
        for i in range(4):
            rec.add_frame(frame(i, schema))
        assert rec.discard_episode() == 4
        with pytest.raises(CollectionError, match="no episode in progress"):
            rec.add_frame(frame(0, schema))
        rec.start_episode("stack the cubes")
        with pytest.raises(CollectionError, match=r"state has shape \(3,\), expected \(5,\)"):
            rec.add_frame(RecordedFrame(np.zeros(3), np.zeros(26), np.zeros(4), np.zeros(7), 0.0))
        bad = frame(0, schema)
        bad.images["head"] = np.zeros((H, W + 2, 3), np.uint8)
        with pytest.raises(CollectionError, match="camera 'head' image is uint8"):
            rec.add_frame(bad)
        with pytest.raises(CollectionError, match="nothing to save"):
            rec.save_episode(annotation())
        rec.add_frame(frame(1, schema))
        assert rec.save_episode(annotation()).num_frames == 1
    assert len(load(root)) == 1


def test_render_later_in_background_and_failed_save_rolls_back(tmp_path):
    root = tmp_path / "ds"
    schema = make_schema()
    renders = []

    def render(physics_state):  # rendering is a function of the logged state
        renders.append(physics_state[0])
        i = int(round(physics_state[0] / np.pi))
        return {c: image(i, k) for k, c in enumerate(schema.cameras)}

    def broken(physics_state):
        raise RuntimeError("GL context lost")

    with Recorder(root, schema) as rec:
        rec.start_episode("stack the cubes")
        for i in range(5):
            rec.add_frame(frame(i, schema, images=False))
        first = rec.save_episode_async(annotation(), render=render)
        rec.start_episode("stack the cubes")  # record on while the first episode encodes
        for i in range(3):
            rec.add_frame(frame(i, schema, images=False))
        with pytest.raises(CollectionError, match="pass render="):
            rec.save_episode(annotation())
        with pytest.raises(CollectionError, match="rendering frame 0 from its physics state failed.*GL context"):
            rec.save_episode(annotation(), render=broken)
        rec.start_episode("stack the cubes")
        for i in range(2):
            rec.add_frame(frame(i, schema))
        second = rec.save_episode_async(annotation())
        rec.wait()
        assert (first.result().index, second.result().index) == (0, 1)
    assert len(renders) == 5
    ds = load(root)
    assert (ds.num_episodes, len(ds)) == (2, 7)
    assert abs(ds[4]["observation.images.head"].numpy().mean() * 255 - image(4, 0)[0, 0, 0]) < 4
    assert not (root / ".wall_journal").exists()


def test_segments_from_rubric():
    from collection.segments import segments_from_rubric

    texts, keys = ("pick red", "pick blue", "retract"), ("red", "blue", "retract")
    marks = (RubricMark("blue", 3, 40, 1.3), RubricMark("red", 3, 10, 0.3))
    segs = segments_from_rubric(texts, keys, marks, 100)
    assert segs == (Segment("pick red", 0, 10), Segment("pick blue", 10, 40), Segment("retract", 40, 100))
    assert segments_from_rubric(texts[:2], keys, marks, 100) == ()  # texts and rubric don't pair up


def test_record_demos_with_a_real_task(tmp_path):
    import sim.tasks.color_block_sorting  # noqa: F401  (registers the task)
    from collection import record_demos
    from collection.from_env import render_cameras
    from sim.env import make_env

    with pytest.raises(CollectionError, match="dataset name '../up'"):
        record_demos("color_block_sorting", "aloha", 1, tmp_path, dataset="../up", progress=False)
    summary = record_demos(
        "color_block_sorting", "aloha", 2, tmp_path, seed=5, image_size=(64, 64), progress=False, max_frames=4
    )
    root = tmp_path / "aloha_color_block_sorting"
    assert summary["dataset"] == str(root.resolve())
    json.dumps(summary)  # JSON-serialisable
    assert [e["seed"] for e in summary["episodes"]] == [5, 6]
    assert [e["frames"] for e in summary["episodes"]] == [4, 4] and summary["frames"] == 8
    assert all((root / f).is_file() for e in summary["episodes"] for f in e["files"])

    ds = load(root)
    assert (ds.num_episodes, len(ds), ds.meta.robot_type) == (2, 8, "aloha")
    env = make_env("aloha", "color_block_sorting", seed=6, image_size=(64, 64))
    assert ds.meta.features["joint_targets"]["names"] == list(env.joint_target_names)
    assert ds[4]["task"] == env.instruction.goal
    ann = Annotations.load(root).get(1)
    assert (ann.source, ann.seed, ann.task, ann.num_frames) == ("scripted", 6, "color_block_sorting", 4)
    assert ann.paraphrases == env.instruction.paraphrases
    assert ann.segments == (Segment(env.instruction.steps[0], 0, 4),)  # nothing scored in 4 frames
    # The logged physics state re-renders the recorded view: what the studio's background renderer does.
    states = episode_physics_states(ds, 1)
    env.set_physics_state(states[2])
    redrawn = render_cameras(env)["head"].astype(float) / 255
    recorded = ds[4 + 2]["observation.images.head"].numpy().transpose(1, 2, 0)
    assert np.abs(redrawn - recorded).mean() < 0.03
    env.close()


def test_failure_after_lerobot_save_rolls_back(tmp_path, monkeypatch):
    import collection.recorder as recorder_module

    root = tmp_path / "ds"
    real = recorder_module._seal

    def disk_full(ds):
        real(ds)  # lerobot has written and sealed the episode; then the disk fills up
        raise OSError(28, "No space left on device")

    with Recorder(root, make_schema()) as rec:
        record(rec, 3, episode=0)
        monkeypatch.setattr(recorder_module, "_seal", disk_full)
        with pytest.raises(CollectionError, match="saving episode 1 failed and was rolled back.*No space"):
            record(rec, 4, episode=1)  # lerobot had already sealed it: its files must go again
        assert rec.num_episodes == 1 and not (root / "data" / "chunk-000" / "file-001.parquet").exists()
        monkeypatch.setattr(recorder_module, "_seal", real)
        assert record(rec, 2, episode=2).index == 1
    ds = load(root)
    assert (ds.num_episodes, len(ds)) == (2, 5)
    assert ds[4]["physics_state"][2].item() == 2


QUEUED_CHILD = textwrap.dedent(
    """
    import os, sys, threading, time
    sys.path.insert(0, {repo!r})
    sys.path.insert(0, {tests!r})
    os.environ["HF_HUB_OFFLINE"] = "1"
    from test_collection import make_schema, frame, annotation
    from collection import Recorder
    rec = Recorder(sys.argv[1], make_schema())
    rendering = threading.Event()
    def slow_render(physics_state):  # the first save blocks here while the others wait their turn
        rendering.set()
        time.sleep(60)
    for ep, n in enumerate((4, 3, 5)):
        rec.start_episode("stack the cubes")
        for i in range(n):
            rec.add_frame(frame(i, rec.schema, images=False, episode=ep))
        rec.save_episode_async(annotation(seed=10 + ep, tags=(f"ep{{ep}}",)), render=slow_render)
    rendering.wait(60)  # the kill must land inside the first save, however slowly its thread starts
    print("QUEUED", flush=True)
    time.sleep(120)
    """
)


def test_kill9_with_stopped_episodes_queued_saves_them_on_reopen(tmp_path):
    root = tmp_path / "ds"
    script = QUEUED_CHILD.format(repo=str(REPO), tests=str(REPO / "tests"))
    proc = subprocess.Popen([sys.executable, "-c", script, str(root)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "QUEUED", f"the child exited early with code {proc.wait()}"
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
    schema = make_schema()

    def render(physics_state):
        i = int(round(physics_state[0] / np.pi))
        return {c: image(i, k) for k, c in enumerate(schema.cameras)}

    with Recorder(root, schema) as rec:  # no renderer here: they wait, in order, for one
        assert rec.recovered == "rolled back the interrupted save of episode 0"  # killed inside the first
        assert rec.resumed == [] and rec.num_episodes == 0
        assert [(p.num_frames, p.annotation.seed, p.needs_render) for p in rec.pending()] == [
            (4, 10, True),
            (3, 11, True),
            (5, 12, True),
        ]
    with Recorder(root, schema, render_pending=lambda p: render) as rec:
        saved = [f.result(timeout=120) for f in rec.resumed]
        assert [s.index for s in saved] == [0, 1, 2] and rec.pending() == ()
        assert record(rec, 2, episode=3).index == 3  # new episodes come after the resumed ones
    assert list((root / ".wall_pending").iterdir()) == []
    ds = load(root)
    assert (ds.num_episodes, len(ds)) == (4, 14)
    assert [ds[k]["physics_state"][2].item() for k in (0, 4, 7, 12)] == [0, 1, 2, 3]
    assert abs(ds[4 + 2]["observation.images.head"].numpy().mean() * 255 - image(2, 0)[0, 0, 0]) < 4
    ann = Annotations.load(root)
    assert [(ann.get(i).seed, ann.get(i).tags, ann.get(i).num_frames) for i in range(3)] == [
        (10, ("ep0",), 4),
        (11, ("ep1",), 3),
        (12, ("ep2",), 5),
    ]


def test_malformed_pending_files_are_set_aside(tmp_path):
    root = tmp_path / "ds"
    with Recorder(root, make_schema()) as rec:
        record(rec, 2)
    pending = root / ".wall_pending"
    assert list(pending.iterdir()) == []  # a committed save leaves nothing behind
    (pending / "000000.npz").write_bytes(b"not a zip archive")
    (pending / "000000.json").write_text('{"version": 1, "instruction": "x", "num_frames": 2}')
    (pending / "000001.json").write_text("{ cut short")
    np.savez(pending / "000002.npz", state=np.zeros((2, 3)))  # no record: the hand-over was cut short
    with Recorder(root, make_schema()) as rec:
        assert rec.pending() == () and rec.resumed == [] and rec.num_episodes == 1
        problems = "\n".join(rec.pending_problems)
        assert len(rec.pending_problems) == 3
        assert "pending episode 000000" in problems and "not a readable npz file" in problems
        assert "000001.json is not readable JSON" in problems and "000002.json is missing" in problems
        assert "kept aside as 000000.npz.broken, 000000.json.broken" in problems
        assert record(rec, 2, episode=1).index == 1
    assert sorted(p.name for p in pending.iterdir()) == [
        "000000.json.broken",
        "000000.npz.broken",
        "000001.json.broken",
        "000002.npz.broken",
    ]
    with Recorder(root, make_schema()) as rec:  # reported once; the files stay for a human to look at
        assert rec.pending_problems == () and rec.num_episodes == 2
