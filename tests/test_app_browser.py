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

import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"
VIEWPORT = (1000, 700)
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update"]

pytestmark = pytest.mark.skipif(shutil.which(CHROMIUM) is None, reason="needs Debian chromium (apt-get install chromium)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _project(camera, point: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel of a world point in the browser's view (pinhole with viser's vertical fov)."""
    pos, look, up = (np.asarray(v, dtype=float) for v in (camera.position, camera.look_at, camera.up_direction))
    fwd = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    cam_up = np.cross(right, fwd)
    v = point - pos
    t = np.tan(camera.fov / 2)
    x, y, z = v @ right, v @ cam_up, v @ fwd
    return np.array([(x / (z * t * width / height) + 1) / 2 * width, (1 - y / (z * t)) / 2 * height])


def _drag_gizmo(page, view, arm: str, width: int, height: int) -> int:
    """Drag ``arm``'s gizmo along its longest-looking arrow; returns how many on_update events arrived."""
    from app.panels.teleop import GIZMO_SCALE
    from app.teleop import quat_to_mat

    g = view.teleop.gizmos[arm]
    centre, rot = np.array(g.position), quat_to_mat(g.wxyz)
    c_px = _project(view.client.camera, centre, width, height)
    arrows = [_project(view.client.camera, centre + 0.75 * GIZMO_SCALE * rot[:, k], width, height) - c_px for k in range(3)]
    arrow = max(arrows, key=np.linalg.norm)
    start, step = c_px + arrow, 5 * arrow / np.linalg.norm(arrow)
    before = view.teleop.gizmo_events
    page.mouse.move(*start)
    page.mouse.down()
    for k in range(1, 9):
        page.mouse.move(*(start + k * step))
        time.sleep(0.1)
    page.mouse.up()
    time.sleep(1.0)
    return view.teleop.gizmo_events - before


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
    assert app.url.startswith("http://127.0.0.1:")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        page = browser.new_page(viewport={"width": VIEWPORT[0], "height": VIEWPORT[1]})
        page.goto(app.url)
        page.wait_for_selector("canvas", timeout=60_000)
        take = page.get_by_role("button", name="Take control")
        take.wait_for(timeout=60_000)
        _wait(lambda: any(v.mirror is not None for v in app.views.values()), 30, "the scene mirror")
        take.click(timeout=60_000)
        _wait(lambda: studio.lock.holder is not None, 30, "the operator lock")
        (client_id,) = app.views
        assert studio.lock.holder == client_id

        # viser #734: transform controls stop firing on_update after a first drag in some versions.
        # Drag the left gizmo several times; every drag after the first one that registered must register too.
        view = app.views[client_id]
        _wait(lambda: view.teleop.gizmos["left"].visible, 30, "the operator's gizmos")
        time.sleep(2.0)
        before = studio.command.snapshot().arms["left"].pos.copy()
        events = [_drag_gizmo(page, view, "left", *VIEWPORT) for _ in range(3)]
        first = next((i for i, n in enumerate(events) if n > 0), None)
        assert first is not None and first < 2, f"no drag reached the gizmo: {events}"
        assert all(n > 0 for n in events[first:]), f"on_update stopped firing after a drag (viser #734): {events}"
        assert np.linalg.norm(studio.command.snapshot().arms["left"].pos - before) > 0.02  # the EE target moved

        page.get_by_role("button", name="Start recording").click(timeout=60_000)
        _wait(lambda: studio.recording_status().recording, 30, "recording to start")
        _wait(lambda: studio.recording_status().frames >= 5, 30, "frames to be recorded")
        stop = page.get_by_role("button", name="Stop & save")
        stop.wait_for(timeout=60_000)
        page.screenshot(path=str(tmp_path / "recording.png"))
        stop.click(timeout=60_000)
        _wait(lambda: not studio.recording_status().recording, 30, "recording to stop")
        saved = studio.wait_saves(timeout=150)
        assert len(saved) == 1 and saved[0].num_frames >= 5

        # The page shows the saved episode count once the panels refresh.
        page.get_by_text("Episodes saved in dataset: 1").wait_for(timeout=60_000)
        browser.close()

    # Closing the browser mid-session releases the lock.
    _wait(lambda: studio.lock.holder is None, 30, "the lock to be released on disconnect")
    root = studio.dataset_path(studio.current_dataset())
    ds = LeRobotDataset(f"local/{root.name}", root=root)
    assert ds.meta.total_episodes == 1
    assert ds.num_frames == saved[0].num_frames
    assert tuple(ds[0]["observation.images.head"].shape) == (3, 32, 48)
