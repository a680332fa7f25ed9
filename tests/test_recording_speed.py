"""What makes saves fast keeps their content right: image statistics from a pixel grid match the
frames (and no longer overflow), the render workers start on the next queued episode while the
current one finishes its save, and episodes sealed against a one-file metadata reload still get
the right indices."""

from __future__ import annotations

import json
import os
from dataclasses import replace

import numpy as np
import pytest
from test_collection import annotation, frame, make_schema

from collection import Recorder
from collection.encoding import embed_images_if_any


def _textured(rng, h: int, w: int) -> np.ndarray:
    ramp = np.linspace(0, 120, w, dtype=np.float32)[None, :, None]
    return np.clip(ramp + rng.integers(0, 136, (h, w, 3)), 0, 255).astype(np.uint8)


def test_image_stats_are_those_of_the_frames(tmp_path):
    """stats.json's image mean/std/median match the raw frames, measured on a 3-pixel grid (128x160:
    stride 3). Before the fix lerobot squared uint8 pixels and every std came out near 0."""
    schema = replace(make_schema(), image_size=(128, 160))
    rng = np.random.default_rng(0)
    frames = [replace(frame(i, schema), images={c: _textured(rng, 128, 160) for c in schema.cameras}) for i in range(6)]
    with Recorder(tmp_path / "ds", schema) as rec:
        rec.start_episode("stack the cubes")
        for f in frames:
            rec.add_frame(f)
        rec.save_episode(annotation())
    stats = json.loads((tmp_path / "ds" / "meta" / "stats.json").read_text())
    for cam in schema.cameras:
        pixels = np.stack([f.images[cam] for f in frames]).reshape(-1, 3) / 255.0  # every pixel
        got = {k: np.asarray(stats[f"observation.images.{cam}"][k]).reshape(3) for k in ("mean", "std", "q50")}
        np.testing.assert_allclose(got["mean"], pixels.mean(0), atol=0.01)
        np.testing.assert_allclose(got["std"], pixels.std(0), rtol=0.03)
        np.testing.assert_allclose(got["q50"], np.median(pixels, 0), atol=0.02)


def test_image_statistics_count_pixel_values_and_equal_one_update_with_every_pixel(tmp_path):
    """A recorder points lerobot's running statistics at PixelCountStats. Frames given one by one as
    uint8 give exactly what lerobot's class gives for all their pixels in one float update (its own
    running updates drift: it rebins as the range grows); a float column (lerobot's state/action
    columns) gives exactly what lerobot's class gives; one object never mixes the two."""
    from lerobot.datasets import compute_stats

    from collection.pixel_stats import PixelCountStats, RunningQuantileStats

    with Recorder(tmp_path / "ds", make_schema()):
        assert compute_stats.RunningQuantileStats is PixelCountStats
    assert RunningQuantileStats.__module__ == "lerobot.datasets.compute_stats"  # lerobot's own class
    rng = np.random.default_rng(0)
    # the range grows frame by frame, as a scene's does when something bright comes into view
    frames = [np.clip(rng.normal(60 + 20 * k, 25, (500, 3)), 0, 255).astype(np.uint8) for k in range(9)]
    counted, one_update, running = PixelCountStats(), RunningQuantileStats(), RunningQuantileStats()
    for f in frames:
        counted.update(f)
        running.update(f.astype(np.float32))
    one_update.update(np.concatenate(frames).astype(np.float64))
    ours, exact, drifting = counted.get_statistics(), one_update.get_statistics(), running.get_statistics()
    assert ours["count"][0] == 9 * 500
    for key, value in exact.items():
        np.testing.assert_allclose(ours[key], value, rtol=1e-12, atol=1e-9, err_msg=key)
    assert max(np.abs(drifting[q] - exact[q]).max() for q in ("q01", "q10")) > 0.01  # what counting avoids

    column = rng.normal(size=(500, 4))
    ours_f, theirs = PixelCountStats(), RunningQuantileStats()
    ours_f.update(column)
    theirs.update(column)
    for key, value in theirs.get_statistics().items():
        np.testing.assert_array_equal(ours_f.get_statistics()[key], value)
    with pytest.raises(ValueError, match="one statistics object counts one kind"):
        ours_f.update(frames[0])
    with pytest.raises(ValueError, match="one statistics object counts one kind"):
        counted.update(column)
    with pytest.raises(ValueError, match="less than 2"):
        PixelCountStats().get_statistics()
    with pytest.raises(ValueError, match="does not match"):
        counted.update(frames[0][:, :2])


class _Stream:
    def __init__(self, rec, states, log):
        self.rec, self.states, self.log, self.started = rec, states, log, False

    def start(self):
        if not self.started:
            self.started = True
            self.log.append((int(self.states[0, 2]), self.rec.num_episodes))  # (episode, saved so far)
        return self

    def __iter__(self):
        self.start()
        h, w = self.rec.schema.image_size
        return iter([{c: np.zeros((h, w, 3), np.uint8) for c in self.rec.schema.cameras} for _ in self.states])

    def close(self):
        pass


class _Renderer:
    def __init__(self, rec, log):
        self.rec, self.log = rec, log

    def render_many(self, states):
        return _Stream(self.rec, states, self.log)


def test_the_next_queued_episode_starts_drawing_before_this_save_ends(tmp_path):
    log: list[tuple[int, int]] = []
    with Recorder(tmp_path / "ds", make_schema()) as rec:
        render = _Renderer(rec, log)
        futures = []
        for episode in range(3):
            rec.start_episode("stack the cubes")
            for i in range(4):
                rec.add_frame(frame(i, rec.schema, images=False, episode=episode))
            futures.append(rec.save_episode_async(annotation(), render=render))
        assert [f.result(timeout=120).index for f in futures] == [0, 1, 2]
    # episode k+1's frames were sent to the renderer while episode k was still being saved
    assert log == [(0, 0), (1, 0), (2, 1)]


def test_a_render_stream_started_and_abandoned_leaves_the_pool_usable():
    from collection.render_pool import RenderPool, Scene
    from sim.env import make_env

    scene = Scene("aloha", "switch_pressing", 0, (24, 32), cameras=("head",))
    env = make_env("aloha", "switch_pressing", seed=0, image_size=(24, 32))
    states = []
    for _ in range(20):
        env.step(np.zeros(26))
        states.append(env.physics_state())
    env.set_physics_state(states[-1])
    want = env.render("head", 32, 24)
    env.close()
    with RenderPool(1) as pool:
        abandoned = pool.render_many(scene, np.stack(states)).start()
        abandoned.close()
        frames = list(pool.render_many(scene, np.stack(states)))
        worker_lp = pool._pool().submit(os.getenv, "LP_NUM_THREADS").result()
    assert len(frames) == 20
    # The worker's llvmpipe draws on its own thread (sim.env_defaults.WORKER_DEFAULTS), this process's
    # on llvmpipe's threads unless the environment says otherwise: the same pixels either way.
    assert worker_lp == os.environ.get("LP_NUM_THREADS", "0")
    np.testing.assert_array_equal(frames[-1]["head"], want)


def test_episodes_appended_after_a_seal_get_the_right_indices(tmp_path):
    """After each save the writer keeps only the newest episode-metadata file; what it appends next
    must still continue the frame index and open new files (checked through lerobot's own reader)."""
    from test_collection import load, record

    lengths = [3, 5, 4, 2]
    with Recorder(tmp_path / "ds", make_schema()) as rec:
        for episode, n in enumerate(lengths):
            assert record(rec, n, episode=episode).index == episode
        assert len(rec._ds.meta.episodes) == 1 and rec._ds.meta.episodes[-1]["episode_index"] == 3
    with Recorder(tmp_path / "ds", make_schema()) as rec:  # and after a reopen
        record(rec, 6, episode=4)
    lengths.append(6)
    ds = load(tmp_path / "ds")
    eps = ds.meta.episodes
    ends = np.cumsum(lengths).tolist()
    assert eps["dataset_from_index"] == [0] + ends[:-1] and eps["dataset_to_index"] == ends
    assert len({(c, f) for c, f in zip(eps["data/chunk_index"], eps["data/file_index"], strict=True)}) == 5
    for episode, start in enumerate([0] + ends[:-1]):
        assert ds[start]["episode_index"].item() == episode
        assert ds[start]["physics_state"][2].item() == episode


def test_image_bytes_are_embedded_only_where_a_table_has_images(tmp_path):
    """Saving skips lerobot's row-by-row image embedding for video-only tables, and still embeds a
    table that has an image column (its rows then carry the image bytes, not a path)."""
    import datasets
    from PIL import Image

    plain = datasets.Dataset.from_dict({"x": [1.0, 2.0], "v": [[1.0, 2.0], [3.0, 4.0]]})
    assert embed_images_if_any(plain) is plain
    Image.new("RGB", (4, 4), (255, 0, 0)).save(tmp_path / "a.png")
    table = datasets.Dataset.from_dict(
        {"img": [str(tmp_path / "a.png")]}, features=datasets.Features(img=datasets.Image())
    )
    assert table.data.column("img")[0]["bytes"].as_py() is None
    embedded = embed_images_if_any(table)
    assert embedded.data.column("img")[0]["bytes"].as_py()[:4] == b"\x89PNG"


def test_a_broken_pool_warms_up_quietly_unless_asked_to_wait(monkeypatch):
    import concurrent.futures.process

    from collection.errors import CollectionError
    from collection.render_pool import RenderPool

    pool = RenderPool(1)

    def broken():
        raise concurrent.futures.process.BrokenProcessPool("worker killed")

    monkeypatch.setattr(pool, "_pool", broken)
    pool.warm_up(wait=False)  # a recording's start must not fail because a renderer died earlier
    with pytest.raises(CollectionError, match="render worker died"):
        pool.warm_up(wait=True)


def test_the_camera_feed_slows_while_episodes_save():
    from app.live.camera_feed import CameraFeed
    from app.live.latest import Latest

    saving = [False]
    feed = CameraFeed(Latest(), max_hz=15.0, busy=lambda: saving[0], busy_hz=5.0)
    assert not feed.slowed() and feed.current_period() == pytest.approx(1 / 15)
    saving[0] = True
    assert feed.slowed() and feed.current_period() == pytest.approx(1 / 5)
    # A busy rate above the normal one never speeds the feed up; no busy test: never slowed.
    assert CameraFeed(Latest(), max_hz=5.0, busy=lambda: True, busy_hz=30.0).current_period() == pytest.approx(1 / 5)
    assert not CameraFeed(Latest()).slowed()


def test_closing_the_pool_kills_a_worker_that_does_not_stop():
    import time

    from collection.render_pool import RenderPool, running

    pool = RenderPool(1)
    busy = pool._pool().submit(time.sleep, 120)  # a worker stuck in a task, as a hung renderer would be
    deadline = time.monotonic() + 60
    while not busy.running() and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = list(pool._executor._processes.values())
    t0 = time.monotonic()
    pool.close(timeout=1.0)
    assert time.monotonic() - t0 < 10 and workers and not running(workers)


def test_render_workers_outlive_the_thread_that_first_used_the_pool():
    """A worker is killed when the thread that started it ends (PR_SET_PDEATHSIG follows the thread):
    a pool first used from a dataset's save thread, which ends when the dataset is closed, must not
    lose its workers with it."""
    import threading
    import time

    from collection.render_pool import RenderPool, running

    with RenderPool(1) as pool:
        first = threading.Thread(target=pool.warm_up)  # a save thread that then ends
        first.start()
        first.join(60)
        workers = list(pool._executor._processes.values())
        time.sleep(0.5)  # the kill would come as that thread exited
        assert workers and running(workers) == workers
        assert pool._pool().submit(os.getpid).result(timeout=60) == workers[0].pid
