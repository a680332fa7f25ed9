"""End to end in a real headless browser: load the studio, take control, record an episode, find it on disk.

Needs Debian's ``chromium`` (``apt-get install -y chromium chromium-driver``) and the ``playwright``
Python package; the browser is never downloaded (no ``playwright install``).
"""

from __future__ import annotations

import shutil
import socket
import time

import numpy as np
import pytest

CHROMIUM = "/usr/bin/chromium"
VIEWPORT = (1000, 700)
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update"]

pytestmark = pytest.mark.skipif(
    shutil.which(CHROMIUM) is None, reason="needs Debian chromium (apt-get install chromium)"
)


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
    from app.live.teleop import quat_to_mat
    from app.panels.teleop import GIZMO_SCALE

    g = view.teleop.gizmos[arm]
    centre, rot = np.array(g.position), quat_to_mat(g.wxyz)
    c_px = _project(view.client.camera, centre, width, height)
    arrows = [
        _project(view.client.camera, centre + 0.75 * GIZMO_SCALE * rot[:, k], width, height) - c_px for k in range(3)
    ]
    arrow = max(arrows, key=np.linalg.norm)
    start, step = c_px + arrow, 5 * arrow / np.linalg.norm(arrow)
    if np.dot(step, np.array([width / 2, height / 2]) - start) < 0:
        step = -step  # drag toward the middle of the view: the arm stays within reach and the handle in view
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


def _open_and_take_control(p, app):
    """Launch Chromium, open the studio, take control; returns (browser, page, this browser's ClientView)."""
    studio = app.studio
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
    return browser, page, app.views[client_id]


def _extra_panel(view, name: str):
    """The Train / Rollouts / Ask panel of class ``name`` once its tab has loaded (it imports the model code)."""
    _wait(lambda: any(type(p).__name__ == name for p in view._extra_panels), 120, f"the {name} tab")
    return next(p for p in view._extra_panels if type(p).__name__ == name)


@pytest.fixture()
def app(tmp_path):
    from rollout_fixtures import write_debug_run

    from app.server import start
    from app.studio import StudioConfig
    from sim.robots import get_robot

    # A debug-preset checkpoint for the Ask tab (its answers are noise; what matters is that asking works).
    write_debug_run(tmp_path / "data" / "runs" / "debug", np.asarray(get_robot("aloha").dof_mask))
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
        browser, page, view = _open_and_take_control(p, app)

        # viser #734: transform controls stop firing on_update after a first drag in some versions.
        # Drag the left gizmo several times; every drag after the first one that registered must register too.
        _wait(lambda: view.teleop.gizmos["left"].visible, 30, "the operator's gizmos")
        time.sleep(2.0)
        before = studio.command.snapshot().arms["left"].pos.copy()
        events = [_drag_gizmo(page, view, "left", *VIEWPORT) for _ in range(3)]
        first = next((i for i, n in enumerate(events) if n > 0), None)
        assert first is not None and first < 2, f"no drag reached the gizmo: {events}"
        assert all(n > 0 for n in events[first:]), f"on_update stopped firing after a drag (viser #734): {events}"
        assert np.linalg.norm(studio.command.snapshot().arms["left"].pos - before) > 0.02  # the EE target moved

        # Issue 14 #9, #13, #12: the page says how to drive, in user words; Release looks enabled; both arms
        # are in view left of the side panel at the default camera.
        page.get_by_text("drag the coloured arrows").first.wait_for(timeout=30_000)
        assert page.get_by_text("viser #691").count() == 0 and page.get_by_text("viser has no").count() == 0
        release = page.get_by_role("button", name="Release control")
        assert release.is_visible() and release.is_enabled()
        assert view.control.release.color not in (None, "gray")
        panel_left = release.bounding_box()["x"]
        for arm in ("left", "right"):
            x, y = _project(view.client.camera, studio.ee_pose_world(arm)[0], *VIEWPORT)
            assert 0 < x < panel_left - 10 and 0 < y < VIEWPORT[1], (
                f"{arm} gripper at {(x, y)}, panel from x={panel_left}"
            )

        page.get_by_role("button", name="Start recording").click(timeout=60_000)
        _wait(lambda: studio.recording_status().recording, 30, "recording to start")
        _wait(lambda: studio.recording_status().frames >= 5, 30, "frames to be recorded")
        page.get_by_text("the scene was reset to seed").first.wait_for(timeout=30_000)  # #10: Start says so

        # Issue 14 #1: Ask during recording renders the scene without breaking the recording's Stop.
        ask = _extra_panel(view, "AskPanel")
        page.get_by_role("tab", name="Ask").click(timeout=30_000)
        page.get_by_role("button", name="Ask", exact=True).click(timeout=60_000)
        _wait(
            lambda: ask.answer.content.startswith(("**Answer**", "The model", "Could not")), 240, "the model's answer"
        )
        assert ask.answer.content.startswith("**Answer**"), ask.answer.content
        assert studio.recording_status().recording
        page.get_by_role("tab", name="Teleop").click(timeout=30_000)
        stop = page.get_by_role("button", name="Stop & save")
        stop.wait_for(timeout=60_000)
        page.screenshot(path=str(tmp_path / "recording.png"))
        stop.click(timeout=60_000)
        _wait(lambda: not studio.recording_status().recording, 30, "recording to stop")
        page.get_by_text("new layout: seed 1").first.wait_for(timeout=5_000)  # #10: Stop says what it did
        saved = studio.wait_saves(timeout=300)  # a loaded 2-core machine: the save runs beside the page
        assert len(saved) == 1 and saved[0].num_frames >= 5
        assert not [e for e in studio.errors if "EGL" in e], studio.errors

        # The page shows the saved episode count once the panels refresh; a second browser counts its own (#13).
        page.get_by_text("from this browser: 1").wait_for(timeout=60_000)
        other = browser.new_page(viewport={"width": VIEWPORT[0], "height": VIEWPORT[1]})
        other.goto(app.url)
        other.get_by_text("from this browser: 0").wait_for(timeout=60_000)
        other.close()

        # Issue 14 #6, #7: the review charts sit in their Curves folder with frames on the x axis and a marker
        # at the reviewed frame; the episodes table fits the panel.
        page.get_by_role("tab", name="Data").click(timeout=30_000)
        page.get_by_role("button", name="Refresh list").click(timeout=30_000)
        page.get_by_role("button", name="Open episode").click(timeout=30_000)
        review = view.review
        _wait(lambda: review.curves is not None, 60, "the review charts")
        for chart in (review.curves, review.state_curves):
            assert chart._impl.parent_container_id == review.curve_folder._impl.uuid
            assert chart.scales["x"]["time"] is False
        review.frame.value = 3
        _wait(lambda: any(a.get("splits") == (3.0,) for a in review.curves.axes), 10, "the frame marker to move")
        from sim.tasks import get_task

        assert all(f"| {st.key} |" in review.rubric.content for st in get_task(studio.spec.task).steps)
        tags = page.get_by_role("columnheader", name="tags")
        tags.wait_for(timeout=30_000)
        box = tags.bounding_box()
        assert box["x"] + box["width"] <= VIEWPORT[0], f"episodes table cut off: 'tags' ends at {box}"
        browser.close()

    # Closing the browser mid-session releases the lock.
    _wait(lambda: studio.lock.holder is None, 30, "the lock to be released on disconnect")
    root = studio.dataset_path(studio.current_dataset())
    assert root.name == f"{studio.spec.robot}_{studio.spec.task}"  # #11: an empty Dataset field means <robot>_<task>
    ds = LeRobotDataset(f"local/{root.name}", root=root)
    assert ds.meta.total_episodes == 1
    assert ds.num_frames == saved[0].num_frames
    assert tuple(ds[0]["observation.images.head"].shape) == (3, 32, 48)


def test_rollout_shows_loading_and_stops_within_a_tick(app, capfd):
    """Issue 14 #5: while a rollout starts the page says what it waits for (loading the policy, warming
    up); Stop detaches the policy at once (the chunk in flight is abandoned) and the robot holds."""
    import re

    from playwright.sync_api import sync_playwright

    from sim.action_space import ARMS

    studio = app.studio

    def measured() -> dict[str, np.ndarray]:
        with studio.loop.exclusive():
            return {arm: np.array(studio.env.view.ee_pose_base(arm)[0]) for arm in ARMS}

    with sync_playwright() as p:
        browser, page, view = _open_and_take_control(p, app)
        panel = _extra_panel(view, "RolloutsPanel")
        page.get_by_role("tab", name="Rollouts").click(timeout=30_000)
        page.get_by_role("button", name="Refresh checkpoints").click(timeout=30_000)
        assert panel.checkpoint.value == "runs/debug", panel.checkpoint.options

        page.get_by_role("button", name="Start rollout").click(timeout=60_000)
        page.get_by_text(re.compile("loading the policy|starting a model process")).first.wait_for(timeout=30_000)
        _wait(lambda: studio.driver is not None, 10, "the rollout driver")
        driver = studio.driver
        assert driver.status.state in ("loading", "running"), driver.status.message
        # The debug policy drives the robot: wait for its first chunks (loading takes long on a busy machine).
        _wait(lambda: driver.status.state != "loading", 120, "the policy to load")
        assert driver.status.state == "running", driver.status.message
        _wait(lambda: driver.snapshot().chunks >= 2, 120, "the policy's first action chunks")
        page.get_by_text(re.compile(r"chunks [1-9]")).first.wait_for(timeout=30_000)  # the page counts them
        assert "warming up" not in panel.status.content

        version = studio.command.version
        stop = page.get_by_role("button", name="Stop", exact=True)
        stop.click(timeout=30_000)
        t0 = time.monotonic()
        _wait(lambda: studio.driver is None, 2.0, "Stop to detach the policy")
        page.get_by_text("the robot holds where it is").wait_for(timeout=max(1, 2_000 - 1e3 * (time.monotonic() - t0)))
        took = time.monotonic() - t0
        assert took < 2.0, f"Stop took {took:.2f} s to show on the page"
        assert panel.status.content.startswith("**stopped**"), panel.status.content
        # The robot holds: the command is the measured pose at the stop (which the arms stay at), base still.
        assert studio.command.version > version
        held = studio.command.snapshot()
        assert not np.any(held.base_vel)
        at_stop = measured()
        time.sleep(1.0)
        later = measured()
        for arm in ARMS:
            assert np.linalg.norm(held.arms[arm].pos - at_stop[arm]) < 0.01, arm
            assert np.linalg.norm(later[arm] - at_stop[arm]) < 0.01, arm
        # The page keeps saying so (no late refresh of the old rollout overwrites it); Start is back.
        page.get_by_role("button", name="Start rollout").wait_for(timeout=10_000)
        assert panel.status.content.startswith("**stopped**"), panel.status.content
        _wait(lambda: driver.status.state == "stopped" and not driver.worker.alive, 30, "the worker to close")
        browser.close()
    assert not studio.errors, studio.errors
    out, err = capfd.readouterr()
    assert "Traceback" not in out + err, out + err
