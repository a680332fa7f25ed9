"""End to end in a real headless browser: load the studio, take control, record an episode, find it on disk.

Needs Debian's ``chromium`` (``apt-get install -y chromium chromium-driver``) and the ``playwright``
Python package; the browser is never downloaded (no ``playwright install``).
"""

from __future__ import annotations

import os
import shutil
import socket
import time

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update"]

pytestmark = pytest.mark.skipif(shutil.which(CHROMIUM) is None, reason="needs Debian chromium (apt-get install chromium)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.1)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture()
def app(tmp_path):
    from app.server import start
    from app.studio import StudioConfig

    # Small everything: the browser renders WebGL in software on two shared cores.
    cfg = StudioConfig(image_size=(32, 48), fps=10, vcodec="h264", panel_size=48, camera_hz=2.0)
    server = start(port=_free_port(), data_dir=tmp_path / "data", config=cfg, scene_hz=10.0, shadows=False)
    yield server
    server.close()


def test_record_from_the_browser(app, tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from playwright.sync_api import sync_playwright

    studio = app.studio
    T0 = time.monotonic()
    mark = lambda what: print('T', round(time.monotonic() - T0, 1), what, flush=True)
    assert app.url.startswith("http://127.0.0.1:")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": 1000, "height": 700})
        page.goto(app.url)
        mark('page.goto(app.url)')
        page.wait_for_selector("canvas", timeout=60_000)
        take = page.get_by_role("button", name="Take control")
        take.wait_for(timeout=60_000)
        _wait(lambda: any(v.mirror is not None for v in app.views.values()), 30, "the scene mirror")
        take.click(timeout=60_000)
        mark('take.click(timeout=60_000)')
        _wait(lambda: studio.lock.holder is not None, 30, "the operator lock")
        (client_id,) = app.views
        assert studio.lock.holder == client_id

        page.get_by_role("button", name="Start recording").click(timeout=60_000)
        mark('page.get_by_role("button", nam')
        _wait(lambda: studio.recording_status().recording, 30, "recording to start")
        _wait(lambda: studio.recording_status().frames >= 5, 30, "frames to be recorded")
        stop = page.get_by_role("button", name="Stop & save")
        stop.wait_for(timeout=60_000)
        page.screenshot(path=str(tmp_path / "recording.png"))
        stop.click(timeout=60_000)
        mark('stop.click(timeout=60_000)')
        _wait(lambda: not studio.recording_status().recording, 30, "recording to stop")
        saved = studio.wait_saves(timeout=150)
        mark('saved = studio.wait_saves(time')
        assert len(saved) == 1 and saved[0].num_frames >= 5

        # The page shows the saved episode count once the panels refresh.
        page.get_by_text("Episodes saved in dataset: 1").wait_for(timeout=60_000)
        mark('page.get_by_text("Episodes sav')
        browser.close()
        mark('browser.close()')

    # Closing the browser mid-session releases the lock.
    _wait(lambda: studio.lock.holder is None, 30, "the lock to be released on disconnect")
    mark('_wait(lambda: studio.lock.hold')
    root = studio.dataset_path(studio.current_dataset())
    ds = LeRobotDataset(f"local/{root.name}", root=root)
    assert ds.meta.total_episodes == 1
    assert ds.num_frames == saved[0].num_frames
    assert tuple(ds[0]["observation.images.head"].shape) == (3, 32, 48)
