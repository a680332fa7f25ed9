"""The studio's Python API without a browser: teleop, operator lock, recording, datasets, annotation."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.errors import AppError
from app.live.teleop import mat_to_quat
from app.studio import Studio, StudioConfig

SMALL = dict(image_size=(32, 48), vcodec="h264", write_mcap=True, threads=False, panel_size=32)


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    s = Studio(StudioConfig(data_dir=tmp_path_factory.mktemp("data"), **SMALL))
    s.connect(1)
    s.connect(2)
    yield s
    s.close()


@pytest.fixture(scope="module")
def recorded(studio):
    """Two episodes recorded back to back: the second starts while the first is still saving."""
    studio.take_control(1)
    studio.start_recording(1)
    studio.step(8)
    first = studio.stop_recording(1)
    studio.start_recording(1)  # must not wait for the first save
    studio.step(5)
    second = studio.stop_recording(1)
    saved = [first.future.result(timeout=120), second.future.result(timeout=120)]
    studio.release_control(1)
    return studio, saved


def test_teleop_moves_end_effector(studio):
    studio.take_control(1)
    try:
        start, _ = studio.ee_pose_world("left")
        pos, rot = studio.target_world("left")
        goal = pos + np.array([0.0, 0.03, 0.05])
        studio.teleop_set_target(1, "left", goal, mat_to_quat(rot))
        snap = studio.step(45)
        end, _ = studio.ee_pose_world("left")
        assert np.linalg.norm(end - goal) < 0.01, (start, end, goal)
        # The logged action is relative: it shrinks as the EE reaches the target.
        assert np.linalg.norm(snap.action[0:3]) < 0.01
        assert snap.frame == 45
    finally:
        studio.release_control(1)


def test_operator_lock_and_disconnect(studio):
    studio.take_control(1)
    with pytest.raises(AppError, match="browser 1 is operating"):
        studio.take_control(2)
    pos, rot = studio.target_world("right")
    with pytest.raises(AppError, match="does not hold the operator lock"):
        studio.teleop_set_target(2, "right", pos, mat_to_quat(rot))
    with pytest.raises(AppError, match="does not hold"):
        studio.start_recording(2)
    # Browser 1 starts a motion, then closes mid-teleop.
    studio.teleop_set_target(1, "right", pos + np.array([0.0, 0.0, 0.08]), mat_to_quat(rot))
    studio.step(3)
    studio.disconnect(1)
    assert studio.lock.holder is None
    held = studio.command.snapshot().arms["right"].pos
    measured = studio.env.view.ee_pose_base("right")[0]
    assert np.allclose(held, measured)  # the target is where the arm is, not where it was going
    assert np.all(studio.command.snapshot().base_vel == 0)
    studio.step(10)
    after = studio.env.view.ee_pose_base("right")[0]
    assert np.linalg.norm(after - measured) < 0.01
    studio.take_control(2)
    studio.release_control(2)
    studio.connect(1)


def test_record_episodes_to_lerobot(recorded):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    studio, saved = recorded
    assert [s.index for s in saved] == [0, 1]
    assert [s.num_frames for s in saved] == [8, 5]
    root = studio.dataset_path(studio.current_dataset())
    ds = LeRobotDataset(f"local/{root.name}", root=root)
    assert ds.meta.total_episodes == 2 and ds.num_frames == 13
    item = ds[0]
    assert tuple(item["observation.images.head"].shape) == (3, 32, 48)
    assert item["action"].shape[0] == 26
    assert isinstance(item["task"], str) and item["task"]
    ann = json.loads((root / "meta" / "wall_annotations.json").read_text())
    ep0 = ann["episodes"]["0"]
    assert ep0["source"] == "teleop" and ep0["num_frames"] == 8 and ep0["seed"] == 0
    assert ann["episodes"]["1"]["seed"] == 1  # the reset phase moved on to the next seed
    assert (root / ep0["mcap"]).is_file()


def test_recording_controls(recorded):
    studio, _ = recorded
    studio.take_control(1)
    try:
        with pytest.raises(AppError, match="not recording"):
            studio.stop_recording(1)
        assert not studio.recording.saving() and not studio.cameras.slowed()  # both saves are done
        studio.recording.saver.close()
        studio.start_recording(1)
        # A closed (or dead) save process starts again with the next Record, its datasets reopened.
        assert studio.recording.saver.alive
        studio.step(4)
        with pytest.raises(AppError, match="already recording"):
            studio.start_recording(1)
        with pytest.raises(AppError, match="stop or discard"):
            studio.configure(1, seed=5)
        assert studio.recording_status().frames == 4
        seed = studio.spec.seed
        studio.rerecord(1)  # discard and start again from the same seed
        assert studio.spec.seed == seed and studio.recording_status().frames == 0
        studio.step(2)
        assert studio.discard_recording(1) == 2
        assert not studio.recording_status().recording
        with pytest.raises(AppError, match="dataset name"):
            studio.start_recording(1, dataset="../escape")
        # An empty Dataset field means <robot>_<task>, not "the name used last time" (issue 14 #11).
        default = f"{studio.spec.robot}_{studio.spec.task}"
        assert studio.start_recording(1, dataset="named_set") == "named_set"
        studio.rerecord(1)  # keeps the dataset it was recording into
        assert studio.recording.active.dataset == "named_set"
        studio.discard_recording(1)
        assert studio.start_recording(1) == default and studio.current_dataset() == default
        studio.discard_recording(1)
        # "Keep the current scene" after Stop: same seed, same frame, the arm where it was.
        studio.start_recording(1, dataset="kept_scene")
        studio.step(3)
        seed, frame = studio.spec.seed, studio.frame
        pose = studio.env.view.ee_pose_base("left")[0].copy()
        saved_before = studio.saved_by(1)
        studio.stop_recording(1, next_seed=False).future.result(timeout=120)
        assert (studio.spec.seed, studio.frame) == (seed, frame)
        assert np.allclose(studio.env.view.ee_pose_base("left")[0], pose)
        # The count a browser shows is its own saves, not every browser's (issue 14 #13).
        _wait_for(lambda: studio.saved_by(1) == saved_before + 1)
        assert studio.saved_by(2) == 0
    finally:
        studio.set_dataset_name(None)  # later tests use the default dataset
        studio.release_control(1)


def _wait_for(predicate, timeout: float = 10.0) -> None:
    import time

    end = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < end, "timed out"
        time.sleep(0.05)


def test_no_render_breaks_a_reset_or_a_stop(tmp_path):
    """Issue 14 #1: MuJoCo's GL contexts are bound to the thread that made them. A rollout renders the live env
    on the control thread and Ask needs an image of the scene; neither may make a later Stop & save (which lays out
    the next seed) or scene change fail with EGL_BAD_ACCESS."""
    import threading

    s = Studio(StudioConfig(data_dir=tmp_path, **{**SMALL, "threads": True, "fps": 20}))
    try:
        s.connect(1)
        s.take_control(1)
        cam = s.env.robot.cameras[0]
        assert s.loop.call(lambda: s.env.render(cam, 48, 32)).shape == (32, 48, 3)  # as a rollout does
        with pytest.raises(AppError, match="control thread"):  # from a GUI thread it is refused, clearly
            s.env.render(cam, 48, 32)
        opened_on = []
        recorder = s.recording.recorder
        s.recording.recorder = lambda *a: opened_on.append(threading.current_thread()) or recorder(*a)
        s.start_recording(1)
        # The dataset was opened (lerobot imported: seconds) on this thread, not the control thread.
        assert opened_on[0] is threading.current_thread()
        _wait_for(lambda: s.recording_status().frames >= 3)
        # Ask's image, from a GUI-like thread while recording: the camera feed renders it.
        out = {}
        t = threading.Thread(target=lambda: out.update(s.render_cameras((cam,))))
        t.start()
        t.join(30)
        assert out[cam].shape == (32, 48, 3) and out[cam].dtype == np.uint8 and out[cam].any()
        prepared_on = []
        prepare = s.env.prepare
        s.env.prepare = lambda seed: prepared_on.append(threading.current_thread()) or prepare(seed)
        record = s.stop_recording(1)  # rebuilds the next seed's scene, freeing the renderer made above
        # The new layout was compiled on this thread; the control thread only swapped it in.
        assert prepared_on == [threading.current_thread()] and not s.loop.on_loop_thread()
        assert not s.recording_status().recording and s.spec.seed == 1
        assert record.future.result(timeout=120).num_frames >= 3
        s.loop.call(lambda: s.env.render(cam, 48, 32))
        s.configure(1, seed=4)
        assert s.spec.seed == 4 and not s.errors, s.errors
    finally:
        s.close()


def _children(pid: int) -> list[int]:
    from pathlib import Path

    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:  # the field after the state is the parent's pid
            out.append(int(stat.parent.name))
    return out


def test_saves_run_in_a_low_priority_process_of_their_own(recorded, monkeypatch):
    """lerobot's writer, its encoders and the render workers run in the save process, at SAVE_NICE and
    in a session of their own (the scheduler shares the CPU between sessions first); the studio's
    process never opens a lerobot recorder: that Python held this process's GIL and the control loop
    overran behind it (collection.save_process)."""
    import os

    from app.live import SAVE_NICE
    from collection.recorder import Recorder

    studio, _ = recorded
    monkeypatch.setattr(Recorder, "__init__", lambda *a, **k: pytest.fail("a Recorder opened in the studio"))
    studio.take_control(1)
    try:
        studio.start_recording(1, dataset="priorities")
        studio.step(3)
        assert studio.stop_recording(1, next_seed=False).future.result(timeout=120).num_frames == 3
    finally:
        studio.release_control(1)
    saver = studio.recording.saver
    low = min(19, os.getpriority(os.PRIO_PROCESS, 0) + SAVE_NICE)
    workers = _children(saver.pid)
    assert saver.pid != os.getpid() and os.getpriority(os.PRIO_PROCESS, saver.pid) == low
    assert workers and all(os.getpriority(os.PRIO_PROCESS, w) == low for w in workers)
    assert os.getsid(saver.pid) == saver.pid != os.getsid(0)
    assert all(os.getsid(w) == saver.pid for w in workers)


def test_a_stop_that_cannot_store_the_episode_keeps_it_recording(recorded, monkeypatch):
    from collection.errors import CollectionError
    from collection.pending import PendingStore

    studio, _ = recorded
    studio.take_control(1)
    try:
        studio.start_recording(1, dataset="store_fails")
        studio.step(3)

        def full_disk(*a, **k):
            raise CollectionError("could not store the stopped episode: no space left on device")

        with monkeypatch.context() as m:
            m.setattr(PendingStore, "write", full_disk)
            with pytest.raises(CollectionError, match="no space"):
                studio.stop_recording(1)
        assert studio.recording_status().recording and studio.recording_status().frames == 3
        studio.step(1)
        record = studio.stop_recording(1, next_seed=False)
        assert record.future.result(timeout=120).num_frames == 4
        assert not studio.recording_status().recording
        # Once stored, until the control thread ends it, a second stop (a double click) is refused.
        studio.start_recording(1, dataset="store_fails")
        studio.step(2)
        stopped = studio.recording.take([], 0.0, False)
        record = studio.recording.queue_save(stopped)
        with pytest.raises(AppError, match="already being stopped"):
            studio.recording.take([], 0.0, False)
        studio.recording.end(stopped)
        assert record.future.result(timeout=120).num_frames == 2 and not studio.recording_status().recording
    finally:
        studio.set_dataset_name(None)
        studio.release_control(1)


def test_resume_appends(recorded, tmp_path):
    studio, _ = recorded
    name = studio.current_dataset()
    studio.recording.release(name)  # a second studio on the same folder, as after a restart
    other = Studio(StudioConfig(data_dir=studio.data_dir, **SMALL))
    try:
        other.connect(7)
        other.take_control(7)
        other.start_recording(7)
        other.step(3)
        other.stop_recording(7).future.result(timeout=120)
        summary = {d.name: d for d in other.datasets()}[name]
        assert summary.total_episodes == 3 and not summary.broken
        other.recording.release(name)
        # Episode deletion: later episodes shift down, annotations follow.
        assert other.delete_episode(name, 1) == 2
        summary = {d.name: d for d in other.datasets()}[name]
        assert [e.length for e in summary.episodes] == [8, 3]
    finally:
        other.close()


def test_annotation_edits_persist(recorded):
    from app.recording.annotate import AnnotationEditor

    studio, _ = recorded
    name = studio.current_dataset()
    editor = studio.annotations(name)
    keys = editor.rubric_keys(0)
    editor.set_instruction(0, "sort the blocks by colour")
    editor.set_paraphrases(0, ["put blocks on matching patches", "  ", "colour sort"])
    editor.add_segment(0, 0, 4, "reach the red block")
    editor.add_segment(0, 4, 8, "lift it")
    editor.set_override(0, keys[0], True, note="judged by hand")
    editor.set_success(0, True)
    editor.set_tags(0, ["good", "demo", "good"])
    with pytest.raises(AppError, match="0 <= start < end"):
        editor.add_segment(0, 5, 99, "too long")
    with pytest.raises(AppError, match="valid"):
        editor.set_override(0, "no_such_step", True)

    fresh = AnnotationEditor(studio.dataset_path(name)).get(0)  # re-read from disk, as after a restart
    assert fresh.instruction == "sort the blocks by colour"
    assert fresh.paraphrases == ("put blocks on matching patches", "colour sort")
    assert [(s.start, s.end, s.text) for s in fresh.segments] == [(0, 4, "reach the red block"), (4, 8, "lift it")]
    assert keys[0] in fresh.scored_keys() and fresh.effective_progress() > 0
    assert fresh.success is True and fresh.extra["auto_success"] is False
    assert fresh.tags == ("good", "demo")
    # Clearing the human verdicts restores the simulator's scores.
    editor.set_override(0, keys[0], None)
    editor.set_success(0, None)
    again = AnnotationEditor(studio.dataset_path(name)).get(0)
    assert keys[0] not in again.scored_keys() and again.success is False


def test_review_episode(recorded):
    from app.recording.review import ReviewScene

    studio, _ = recorded
    review = studio.review(studio.current_dataset(), 0)
    assert review.num_frames == 8 and review.action.shape == (8, 26)
    images = review.images(3)
    assert set(images) == {"head", "left_wrist", "right_wrist"}
    assert images["head"].shape == (32, 48, 3) and images["head"].dtype == np.uint8
    ann = review.annotation
    scene = ReviewScene(ann.robot, ann.task, ann.seed, review.fps)
    xpos, _ = scene.show(review.physics_at(7))
    assert xpos.shape == (scene.env.model.nbody, 3)
    with pytest.raises(AppError, match="out of range"):
        review.images(8)


_DECODE_FROM_THREADS = """
import sys, threading
from app.recording.review import EpisodeReview
review = EpisodeReview.load(sys.argv[1], 0)
def work(k):
    for i in range(200):
        review.images((i + k) % review.num_frames)
threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
[t.start() for t in threads]
[t.join() for t in threads]
print("decoded")
"""


def test_review_decodes_from_many_threads(recorded):
    """A slider callback, playback and a second browser decode at once; torchcodec's shared decoder aborted
    the whole server (SIGABRT in CI) until every decode took one lock. In a child, so a regression fails
    this test instead of killing the suite."""
    import subprocess
    import sys
    from pathlib import Path

    studio, _ = recorded
    root = studio.dataset_path(studio.current_dataset())
    repo = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, "-c", _DECODE_FROM_THREADS, str(root)], cwd=repo, capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0 and "decoded" in out.stdout, (out.returncode, out.stderr[-2000:])


def test_broken_datasets_are_listed(recorded):
    studio, _ = recorded
    bad_json = studio.data_dir / "bad_json"
    (bad_json / "meta").mkdir(parents=True)
    (bad_json / "meta" / "info.json").write_text("{ not json")
    half = studio.data_dir / "half_written"
    (half / "meta").mkdir(parents=True)
    (half / "meta" / "info.json").write_text(json.dumps({"fps": 30, "features": {}, "total_episodes": 2}))
    listing = {d.name: d for d in studio.datasets()}
    assert listing["bad_json"].broken and "not valid JSON" in listing["bad_json"].reason
    assert listing["half_written"].broken and listing["half_written"].reason
    assert not listing[studio.current_dataset()].broken
    with pytest.raises(AppError, match="no dataset"):
        studio.dataset_path("does_not_exist")


def test_mobile_drive_pad_deadman(tmp_path):
    s = Studio(StudioConfig(data_dir=tmp_path, robot="mobile_aloha", **SMALL))
    try:
        s.connect(3)
        s.take_control(3)
        s.drive(3, 0.2, 0.0, 0.0)
        s.step(10)
        assert s.env.view.base_velocity()[0] > 0.05
        s.command._drive_expires = 0.0  # the button was released long ago: the deadman fires next tick
        s.step(15)
        assert np.all(s.command.snapshot().base_vel == 0)
        assert abs(s.env.view.base_velocity()[0]) < 0.05
        s.set_lift(3, 0.1)
        s.set_head(3, 0.3, -0.2)
        assert s.command.snapshot().lift == pytest.approx(0.1)
        with pytest.raises(AppError, match="must be finite"):
            s.set_head(3, float("nan"), 0.0)
    finally:
        s.close()


def test_fixed_robot_has_no_base(studio):
    studio.take_control(2)
    try:
        with pytest.raises(AppError, match="has no mobile base"):
            studio.drive(2, 0.1, 0, 0)
        with pytest.raises(AppError, match="unknown robot"):
            studio.configure(2, robot="r2d2")
    finally:
        studio.release_control(2)


_KILLED_MID_EPISODE = """
import os, sys
from pathlib import Path
from app.studio import Studio, StudioConfig
s = Studio(StudioConfig(data_dir=Path(sys.argv[1]), image_size=(32, 48), vcodec="h264", threads=False))
s.connect(1); s.take_control(1)
s.start_recording(1); s.step(4); s.stop_recording(1).future.result(timeout=120)
s.start_recording(1); s.step(6)
os._exit(9)  # killed mid-episode: no cleanup of any kind
"""


def test_kill_mid_recording_loses_only_that_episode(tmp_path):
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", _KILLED_MID_EPISODE, str(tmp_path)], capture_output=True, timeout=240)
    assert proc.returncode == 9, proc.stderr.decode()[-2000:]
    s = Studio(StudioConfig(data_dir=tmp_path, **SMALL))
    try:
        (summary,) = s.datasets()
        assert not summary.broken and summary.total_episodes == 1 and summary.episodes[0].length == 4
        s.connect(1)
        s.take_control(1)
        s.start_recording(1)
        s.step(3)
        assert s.stop_recording(1).future.result(timeout=120).index == 1  # appends after the survivor
    finally:
        s.close()


_KILLED_WITH_SAVES_QUEUED = """
import os, signal, sys
from pathlib import Path
from app.studio import Studio, StudioConfig
s = Studio(StudioConfig(data_dir=Path(sys.argv[1]), image_size=(32, 48), vcodec="h264", threads=False))
s.connect(1); s.take_control(1)
s.start_recording(1)  # opens the dataset in the save process
os.kill(s.recording.saver.pid, signal.SIGSTOP)  # frozen there: no save can finish before the kill
print(s.recording.saver.pid, flush=True)
for n in (4, 6):
    s.step(n); s.stop_recording(1); s.start_recording(1)
os.kill(os.getpid(), 9)  # the save process and its renderers die with the studio
"""


def test_kill_with_stopped_episodes_queued_saves_them_next_time(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from collection.annotations import Annotations

    proc = subprocess.run(
        [sys.executable, "-c", _KILLED_WITH_SAVES_QUEUED, str(tmp_path)], capture_output=True, timeout=240
    )
    assert proc.returncode == -9, proc.stderr.decode()[-2000:]
    saver = Path(f"/proc/{int(proc.stdout.split()[-1])}")
    _wait_for(lambda: not saver.exists() or "Z" in (saver / "stat").read_text().rsplit(")", 1)[1][:3])
    s = Studio(StudioConfig(data_dir=tmp_path, **SMALL))
    try:
        s.connect(1)
        s.take_control(1)
        assert len(s.recording.saves) == 2  # both stopped episodes were queued as the studio started
        s.start_recording(1)  # the new episode is saved after the two stopped ones
        s.step(3)
        assert s.stop_recording(1).future.result(timeout=300).index == 2
        assert [e.num_frames for e in s.wait_saves()] == [4, 6, 3]
        assert s.recording_status().notices == ()
        (root,) = [d.path for d in s.datasets()]
    finally:
        s.close()
    ds = LeRobotDataset(f"local/{root.name}", root=root)
    assert (ds.num_episodes, len(ds)) == (3, 13)
    assert ds[4 + 2]["observation.images.head"].std() > 0  # drawn by the new studio's render twin
    ann = Annotations.load(root)
    first, second = ann.get(0), ann.get(1)
    assert (first.source, first.num_frames, second.num_frames) == ("teleop", 4, 6)
    assert second.seed == first.seed + 1  # each episode kept its own layout seed
    assert not any((root / ".wall_pending").iterdir())


_INTERRUPTED_WHILE_SAVING = """
import os, signal, sys, threading, time
from pathlib import Path
signal.signal(signal.SIGINT, signal.default_int_handler)  # as in a terminal (a test runner may ignore it)
from app.server import run_until_interrupted, start
from app.studio import StudioConfig
app = start(port=int(sys.argv[2]), data_dir=Path(sys.argv[1]),
            config=StudioConfig(image_size=(32, 48), vcodec="h264"))
s = app.studio
def record():
    s.connect(1); s.take_control(1)
    s.start_recording(1)
    time.sleep(0.5)
    os.kill(s.recording.saver.pid, signal.SIGSTOP)  # held until the test has pressed Ctrl-C
    s.stop_recording(1, next_seed=False)
    print("queued", s.recording.saver.pid, flush=True)
threading.Thread(target=record, daemon=True).start()
run_until_interrupted(app)
print("closed", flush=True)
"""


def test_ctrl_c_finishes_the_queued_saves_before_the_studio_exits(tmp_path):
    """A terminal's Ctrl-C signals its whole foreground process group; the save process is in a session
    of its own, so it finishes the queued episode while the studio waits, says so, and exits cleanly."""
    import os
    import signal
    import socket
    import subprocess
    import sys
    from pathlib import Path

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    repo = Path(__file__).resolve().parents[1]
    cmd = [sys.executable, "-c", _INTERRUPTED_WHILE_SAVING, str(tmp_path), str(port)]
    proc = subprocess.Popen(
        cmd, cwd=repo, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )

    def read_until(start: str) -> list[str]:
        lines = []
        while not (lines and lines[-1].startswith(start)):
            line = proc.stdout.readline()
            assert line, "".join(lines) + proc.stderr.read()[-2000:]
            lines.append(line)
        return lines

    try:
        saver = int(read_until("queued")[-1].split()[1])
        os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C, as a terminal sends it
        # The studio says it waits while the save is still held, and only then is the save let go.
        assert "finishing 1 queued save(s)" in read_until("Wall Studio: finishing")[-1]
        os.kill(saver, signal.SIGCONT)
        out, err = proc.communicate(timeout=180)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, err[-2000:]
    assert out.rstrip().endswith("closed"), out
    s = Studio(StudioConfig(data_dir=tmp_path, **SMALL))
    try:
        (summary,) = s.datasets()
        assert not summary.broken and summary.total_episodes == 1
        assert s.recording.pending_saves() == []
    finally:
        s.close()


def test_server_imports_heavy_modules_before_its_loop_runs(monkeypatch, tmp_path):
    """An import holds the GIL for up to ~0.4 s (torch's): start() does them before the studio's live
    loop and the page exist, so a recording started early never overruns for them; modules already
    imported are not imported again. What they leave behind is frozen out of the garbage collector's
    full scans (~285 ms each with the real modules)."""
    import gc
    import socket
    import sys
    import threading

    from app import server as srv
    from app import warm

    seen = []

    def fake_import(name):
        seen.append((name, sorted(t.name for t in threading.enumerate() if t.name.startswith("wall-"))))

    monkeypatch.setattr(warm, "_import", fake_import)
    monkeypatch.setattr(warm, "WARM_MODULES", ("json", "not_imported_yet_a", "not_imported_yet_b"))
    assert "json" in sys.modules
    gc.unfreeze()  # an earlier test's freeze must not stand in for this start's
    assert gc.get_freeze_count() == 0
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    app = srv.start(port=port, data_dir=tmp_path / "data", config=StudioConfig(image_size=(32, 32)))
    try:
        assert [n for n, _ in seen] == ["not_imported_yet_a", "not_imported_yet_b"]
        assert all("wall-sim-loop" not in threads and "wall-scene" not in threads for _, threads in seen), seen
        assert app.studio.loop.running
        assert gc.get_freeze_count() > 0
    finally:
        app.close()


def test_heavy_imports_wait_for_each_other(monkeypatch):
    """The server's warm-up and a recording opening its dataset never import heavy modules at once
    (torchvision fails when two threads import it together): the second import waits for the first."""
    import threading

    from app import warm

    started, release, order = threading.Event(), threading.Event(), []

    def fake_import(name):
        order.append(f"start {name}")
        if name == "slow":
            started.set()
            release.wait(10)
        order.append(f"end {name}")

    monkeypatch.setattr(warm, "_import", fake_import)
    first = threading.Thread(target=warm.import_heavy, args=("slow",))
    first.start()
    assert started.wait(10)
    second = threading.Thread(target=warm.import_heavy, args=("fast",))
    second.start()
    second.join(0.3)
    assert second.is_alive() and order == ["start slow"]  # waiting for the first
    release.set()
    first.join(10)
    second.join(10)
    assert order == ["start slow", "end slow", "start fast", "end fast"]
