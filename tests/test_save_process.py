"""The save process: datasets written by lerobot in a process of their own, frames recorded here."""

from __future__ import annotations

import gc
import os
import signal
import time

import pytest
from test_collection import annotation, frame, load, make_schema

from collection import CollectionError
from collection.pending import PENDING_DIR, PendingEpisode, PendingStore
from collection.render_pool import Scene
from collection.save_process import SaveProcess, scene_of


def _record(rec, n: int, episode: int = 0):
    rec.start_episode("stack the cubes")
    for i in range(n):
        rec.add_frame(frame(i, rec.schema, episode=episode))
    return rec.save_episode_async(annotation())


def _wait_for(predicate, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


def test_episodes_recorded_here_are_saved_by_the_process(tmp_path, monkeypatch):
    from collection.recorder import Recorder

    monkeypatch.setattr(Recorder, "__init__", lambda *a, **k: pytest.fail("a Recorder opened in this process"))
    root = tmp_path / "ds"
    proc = SaveProcess(render_workers=1)
    try:
        rec = proc.open(root, make_schema(), vcodec="h264")
        assert proc.pid != os.getpid() and rec.num_episodes == 0 and rec.resumed == []
        assert proc._call(gc.get_freeze_count) > 100_000  # lerobot's imports are out of its full collections
        first = _record(rec, 4)
        second = _record(rec, 3, episode=1)  # queued behind the first, recorded while it saves
        saved = [first.result(timeout=120), second.result(timeout=120)]
        assert [(s.index, s.num_frames) for s in saved] == [(0, 4), (1, 3)]
        _wait_for(lambda: rec.num_episodes == 2 and rec.progress() == ())
        assert rec.last_rate is not None and rec.last_rate > 0
        other = SaveProcess(render_workers=1)
        with pytest.raises(CollectionError, match="already open in another recorder"):
            other.open(root, make_schema())  # the first process holds the dataset's lock
        other.close()
        with pytest.raises(CollectionError, match="nothing to save"):
            rec.save_episode_async(annotation())
        rec.close()
        assert not rec.usable
        pid = proc.pid
        with pytest.raises(CollectionError, match="does not match"):  # an error of the call, not of the process
            proc.open(root, make_schema(fps=15))
        assert proc.alive and proc.pid == pid
        rec = proc.open(root, make_schema(), vcodec="h264")  # reopened, it appends
        assert rec.num_episodes == 2
        assert _record(rec, 2, episode=2).result(timeout=120).index == 2
    finally:
        proc.close()
    ds = load(root)
    assert (ds.num_episodes, len(ds)) == (3, 9)
    assert not any((root / PENDING_DIR).iterdir())


def test_a_save_process_that_dies_loses_no_stopped_episode(tmp_path):
    root = tmp_path / "ds"
    proc = SaveProcess(render_workers=1)
    try:
        rec = proc.open(root, make_schema(), vcodec="h264")
        os.kill(proc.pid, signal.SIGSTOP)  # no save can finish before the kill
        future = _record(rec, 5)
        os.kill(proc.pid, signal.SIGKILL)
        with pytest.raises(CollectionError, match="save process died.*stays in ds/.wall_pending"):
            future.result(timeout=60)
        assert not rec.usable and not proc.alive
        with pytest.raises(CollectionError, match="no longer open"):
            _record(rec, 2)
        assert len(list((root / PENDING_DIR).glob("*.json"))) == 1
        rec = proc.open(root, make_schema(), vcodec="h264")  # a new process; it resumes the stopped episode
        (resumed,) = rec.resumed
        assert resumed.result(timeout=120).num_frames == 5
    finally:
        proc.close()
    assert load(root).num_episodes == 1


def test_a_stopped_episode_names_the_scene_that_draws_it():
    schema = make_schema()
    scene = Scene("aloha", "block_sorting", 4, (64, 64), 30, ("head",))

    def pending(context: dict) -> PendingEpisode:
        return PendingEpisode("000001", "go", annotation(), 3, True, context)

    from dataclasses import asdict

    assert scene_of(pending({"scene": asdict(scene)}), schema) == scene
    # What studios before the save process stored: the env spec; image size and cameras are the dataset's.
    legacy = {"spec": {"robot": "aloha", "task": "block_sorting", "seed": 4, "fps": 30, "image_size": [1, 1]}}
    assert scene_of(pending(legacy), schema) == Scene("aloha", "block_sorting", 4, (64, 64), 30, schema.cameras)
    assert scene_of(pending({"spec": {"robot": "aloha"}}), schema) is None


def test_two_writers_of_one_pending_folder_never_reuse_a_number(tmp_path):
    schema = make_schema()
    frames = [frame(i, schema) for i in range(2)]
    here, there = PendingStore(tmp_path), PendingStore(tmp_path)
    assert here.write("go", frames, annotation(), {}) == "000000"
    assert there.write("go", frames, annotation(), {}) == "000001"  # it sees the first on disk
    assert here.write("go", frames, annotation(), {}) == "000002"
    here.remove("000002")  # saved and removed: still never handed out again by this writer
    assert here.write("go", frames, annotation(), {}) == "000003"
