"""Saving that keeps up: parallel demos, save progress, codecs torchcodec decodes, quiet encoders,
and LeRobot's policy-feature convention (only cameras and ``observation.state`` are inputs)."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import threading

import numpy as np
import pytest
from test_collection import CAMS, REPO, annotation, frame, image, load, make_schema, record

from collection import Annotations, Recorder, episode_physics_states
from collection.annotations import ANNOTATIONS_PATH
from collection.features import CURRENT_KEYS, LEGACY_KEYS, keys_of


def test_policy_features_are_the_cameras_and_the_state(tmp_path):
    from lerobot.configs.types import FeatureType
    from lerobot.datasets.utils import dataset_to_policy_features

    root = tmp_path / "ds"
    with Recorder(root, make_schema()) as rec:
        record(rec, 3)
    feats = dataset_to_policy_features(load(root).meta.features)
    inputs = {k for k, f in feats.items() if f.type is not FeatureType.ACTION}
    outputs = {k for k, f in feats.items() if f.type is FeatureType.ACTION}
    assert inputs == {f"observation.images.{c}" for c in CAMS} | {"observation.state"}
    assert outputs == {"action"}
    assert feats["observation.state"].type is FeatureType.STATE


def test_datasets_of_the_old_layout_still_read_and_resume(tmp_path, monkeypatch):
    import collection.recorder as recorder_module
    from policy.data.mapping import wall_studio_mapping
    from policy.data.source import _legacy_keys

    root = tmp_path / "old"
    monkeypatch.setattr(recorder_module, "CURRENT_KEYS", LEGACY_KEYS)  # what the studio wrote before
    with Recorder(root, make_schema()) as rec:
        record(rec, 3, episode=0)
    monkeypatch.undo()
    with Recorder(root, make_schema()) as rec:  # resumes in the dataset's own layout
        assert rec.keys == LEGACY_KEYS
        record(rec, 2, episode=1)
    ds = load(root)
    assert keys_of(ds.meta.features) == LEGACY_KEYS and "physics_state" not in ds.meta.features
    np.testing.assert_array_equal(episode_physics_states(ds, 1)[1], frame(1, make_schema(), episode=1).physics_state)
    mapping = _legacy_keys(wall_studio_mapping("old"), ds.meta.features)
    assert mapping.dof_mask_key == LEGACY_KEYS.dof_mask
    with Recorder(tmp_path / "new", make_schema()) as rec:
        assert rec.keys == CURRENT_KEYS


@pytest.mark.parametrize("vcodec", ["h264", "libsvtav1"])
def test_each_codec_decodes_with_torchcodec(tmp_path, vcodec):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path / vcodec
    with Recorder(root, make_schema(), vcodec=vcodec) as rec:
        record(rec, 4)
    ds = LeRobotDataset(f"local/{root.name}", root=root, video_backend="torchcodec")
    for k, cam in enumerate(CAMS):
        pix = ds[3][f"observation.images.{cam}"].numpy()
        assert abs(pix.mean() * 255 - image(3, k)[0, 0, 0]) < 4
    import av

    path = root / ds.meta.get_video_file_path(0, f"observation.images.{CAMS[0]}")
    with av.open(str(path)) as container:
        assert (
            container.streams.video[0].codec_context.codec.id
            == av.Codec({"h264": "h264", "libsvtav1": "av1"}[vcodec]).id
        )
    if vcodec == "h264":  # x264 writes its settings into the stream: ultrafast, not lerobot's medium
        assert b"me=dia subme=0" in path.read_bytes()


def test_unknown_codec_is_refused(tmp_path):
    from collection import CollectionError

    with pytest.raises(CollectionError, match="unknown video codec 'av2'; valid: h264, hevc, libsvtav1"):
        Recorder(tmp_path / "ds", make_schema(), vcodec="av2")


def test_progress_of_a_running_and_a_queued_save(tmp_path):
    schema = make_schema()
    gate, reached = threading.Event(), threading.Event()

    def render(physics_state):
        i = int(round(physics_state[0] / np.pi))
        if i == 3:
            reached.set()
            gate.wait(60)
        return {c: image(i, k) for k, c in enumerate(schema.cameras)}

    with Recorder(tmp_path / "ds", schema) as rec:
        futures = []
        for n in (6, 4):
            rec.start_episode("stack the cubes")
            for i in range(n):
                rec.add_frame(frame(i, schema, images=False))
            futures.append(rec.save_episode_async(annotation(), render=render))
        assert reached.wait(60)
        running, queued = rec.progress()
        assert (running.frames_done, running.frames_total, queued.frames_done, queued.frames_total) == (3, 6, 0, 4)
        assert running.started_at is not None and queued.started_at is None and running.fraction == 0.5
        gate.set()
        assert [f.result(timeout=60).num_frames for f in futures] == [6, 4]
        assert rec.progress() == () and rec.last_rate > 0


def test_parallel_demos_keep_seed_order_and_match_the_live_render(tmp_path):
    import sim.tasks.color_block_sorting  # noqa: F401  (registers the task)
    from collection import CollectionError, record_demos
    from collection.from_env import render_cameras
    from sim.env import make_env

    with pytest.raises(CollectionError, match="workers must be a positive integer, got 0"):
        record_demos("color_block_sorting", "aloha", 1, tmp_path, workers=0, progress=False)
    kw = dict(seed=4, image_size=(64, 64), progress=False, max_frames=5)
    summary = record_demos("color_block_sorting", "aloha", 3, tmp_path, dataset="two", workers=2, **kw)
    assert [(e["seed"], e["episode_index"]) for e in summary["episodes"]] == [(4, 0), (5, 1), (6, 2)]
    ann = Annotations.load(tmp_path / "two")
    assert [ann.get(i).seed for i in range(3)] == [4, 5, 6]
    two = load(tmp_path / "two")
    assert (two.num_episodes, len(two)) == (3, 15)
    record_demos("color_block_sorting", "aloha", 3, tmp_path, dataset="one", workers=1, **kw)
    one = load(tmp_path / "one")
    for k in (3, 8, 13):  # frame 3 of each episode: whichever worker drew it, the same pixels
        for cam in CAMS:
            key = f"observation.images.{cam}"
            assert np.abs(one[k][key].numpy() - two[k][key].numpy()).max() < 2 / 255
    env = make_env("aloha", "color_block_sorting", seed=6, image_size=(64, 64))  # and the scene of its seed
    env.set_physics_state(episode_physics_states(two, 2)[3])
    live = render_cameras(env)["head"].astype(float) / 255
    env.close()
    assert np.abs(live - two[13]["observation.images.head"].numpy().transpose(1, 2, 0)).mean() < 0.03


QUIET_CHILD = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {repo!r})
    sys.path.insert(0, {tests!r})
    from sim.env_defaults import configure_environment
    configure_environment()  # as every entry point does first
    from test_collection import make_schema, record
    from collection import Recorder
    with Recorder(sys.argv[1], make_schema(), vcodec=sys.argv[2]) as rec:
        for ep in range(2):
            record(rec, 3, episode=ep)
    print("DONE")
    """
)


@pytest.mark.parametrize("vcodec", ["h264", "libsvtav1"])
def test_encoders_log_nothing(tmp_path, vcodec):
    script = QUIET_CHILD.format(repo=str(REPO), tests=str(REPO / "tests"))
    proc = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "ds"), vcodec], capture_output=True, text=True, timeout=240
    )
    assert proc.returncode == 0 and proc.stdout.strip() == "DONE", proc.stderr[-2000:]
    noise = [line for line in proc.stderr.splitlines() if "x264" in line or "Svt[" in line or "SVT" in line]
    assert noise == [], noise[:5]
    bars = [line for line in proc.stderr.splitlines() if "Map" in line or "progress bars" in line]
    assert bars == [], bars[:5]  # lerobot's per-episode datasets "Map" bars (and datasets' warnings) stay off


DEMOS_CHILD = textwrap.dedent(
    """
    import sys
    sys.path.insert(0, {repo!r})
    from sim.env_defaults import configure_environment
    configure_environment()
    import sim.tasks.color_block_sorting
    from pathlib import Path
    from collection import record_demos
    record_demos("color_block_sorting", "aloha", 5, Path(sys.argv[1]), seed=4, image_size=(32, 32),
                 max_frames=6, workers=2, progress=False)
    print("FINISHED", flush=True)
    """
)


def _children(pid: int) -> list[int]:
    """Child processes of every thread of ``pid`` (a render pool starts its workers from a thread of its own)."""
    from pathlib import Path

    return [int(c) for task in Path(f"/proc/{pid}/task").iterdir() for c in (task / "children").read_text().split()]


def _alive(pid: int) -> bool:
    from pathlib import Path

    try:
        return "\tZ" not in Path(f"/proc/{pid}/status").read_text().split("State:")[1].splitlines()[0]
    except (FileNotFoundError, IndexError):
        return False


def test_kill9_during_parallel_demos_keeps_saved_episodes_and_resumes_the_rest(tmp_path):
    """kill -9 of ``demos`` with 2 render workers, once its first episode is committed: the workers die
    with it, every committed episode loads, and the next run saves the stopped ones first, in seed order."""
    import os
    import signal
    import time

    import sim.tasks.color_block_sorting  # noqa: F401  (registers the task)
    from collection import record_demos

    ds_root = tmp_path / "aloha_color_block_sorting"
    script = DEMOS_CHILD.format(repo=str(REPO))
    proc = subprocess.Popen([sys.executable, "-c", script, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 180
        while not (ds_root / ANNOTATIONS_PATH).is_file() or not len(Annotations.load(ds_root)):
            assert proc.poll() is None, f"the demos child exited early with code {proc.returncode}"
            assert time.monotonic() < deadline, "no episode was committed within 180 s"
            time.sleep(0.02)
        workers = _children(proc.pid)
        os.kill(proc.pid, signal.SIGKILL)
        assert proc.wait(timeout=30) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
    assert len(workers) >= 2  # the render pool (and its manager) ran as children
    deadline = time.monotonic() + 20
    while any(_alive(w) for w in workers):
        assert time.monotonic() < deadline, "render workers outlived the killed demos run"
        time.sleep(0.05)
    committed = len(Annotations.load(ds_root))
    stopped = len(list((ds_root / ".wall_pending").glob("*.json")))  # rolled out, not yet saved (.json comes last)
    assert 1 <= committed and committed + stopped <= 5
    summary = record_demos(
        "color_block_sorting", "aloha", 1, tmp_path, seed=20, image_size=(32, 32), max_frames=6, progress=False
    )
    assert summary["resumed"] == stopped  # every stopped episode, drawn again from its seed's scene
    assert not any((ds_root / ".wall_pending").glob("*.npz"))
    # Rollouts run in seed order, so what was kept is a prefix of the seeds: only the rollout the kill
    # interrupted (and those not begun) are missing, as the guarantee allows.
    kept = committed + stopped
    ann = Annotations.load(ds_root)
    assert [ann.get(i).seed for i in range(kept + 1)] == [*range(4, 4 + kept), 20]
    ds = load(ds_root)
    assert ds.num_episodes == kept + 1 and len(ds) == sum(ann.get(i).num_frames for i in range(kept + 1))
    start = 0
    for i in range(kept + 1):  # every episode's frames decode
        assert ds[start]["episode_index"].item() == i
        assert ds[start]["observation.images.head"].shape == (3, 32, 32)
        start += ann.get(i).num_frames


def test_saving_the_first_frames_leaves_the_episode_recording(tmp_path, monkeypatch):
    """The studio's stop: the control loop records on while another thread stores the episode."""
    from collection.errors import CollectionError
    from collection.pending import PendingStore

    root = tmp_path / "ds"
    with Recorder(root, make_schema()) as rec:
        rec.start_episode("stack the cubes")
        for i in range(5):
            rec.add_frame(frame(i, rec.schema))

        def full_disk(*a, **k):
            raise CollectionError("could not store the stopped episode: no space left on device")

        with monkeypatch.context() as m:
            m.setattr(PendingStore, "write", full_disk)
            with pytest.raises(CollectionError, match="no space"):
                rec.save_episode_async(annotation(), first=4)
        assert rec.recording and rec.num_frames == 5  # nothing lost; still recording
        future = rec.save_episode_async(annotation(), first=4)
        rec.add_frame(frame(5, rec.schema))  # ticks after the stop go to the episode in progress
        assert future.result().num_frames == 4 and rec.num_frames == 6
        rec.discard_episode()
    assert load(root).meta.total_frames == 4
