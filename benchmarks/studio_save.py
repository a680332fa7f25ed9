"""Studio background saving with the page open and teleop running (issue 13's studio goal).

Starts the studio server with its defaults (224² × 3 cameras, H.264, one render process per core),
opens the page in headless Chromium, takes control, and moves both arms' targets in slow circles for
``--record`` seconds of recording. Then it stops (the episode saves in the background) and keeps
teleoperating, with the page open, until the save is done. It prints:

- the save rate (frames/s) and how long a recorded minute takes to save;
- the live loop's tick rate, its p99 tick time and its overruns while the save ran, with when each
  came (seconds after the stop, which also lays out the next seed's scene), and, as this machine's
  noise floor, its overruns while the episode was recorded (no save running) and the CPU time the
  hypervisor stole during the save;
- the bare-render rate of this machine measured in the same run (``record_speed.bare_render``: one
  process per core, stepping the sim and rendering the three cameras), and the ratio to it.

``--view shown`` (the default) lets headless Chromium draw the page's 3D view with its software
WebGL on this machine's cores, as a browser without a GPU would. ``--view hidden`` hides the 3D view
(``display: none``) once the page is live; the page still draws it (a Chrome trace shows each frame's
``ReadPixels`` waiting ~0.3 s for SwiftShader), so Chromium takes what it is given either way: it
draws as often as it can (~1.2 frames/s here, ~0.8 s a frame), whatever the scene rate (30 or 15 Hz)
or shadows. The page cannot be opened without WebGL at all (``--disable-3d-apis``): viser's GUI does
not appear then. Playwright starts Chromium in sessions of its own, and Linux's autogroup scheduler
shares the CPU between sessions before nice values count; so the save runs in a session of its own
too (``collection.save_process.own_session``): it then takes ~0.81-0.84 core to Chromium's ~0.73-0.76,
where in the studio's session it took ~0.66-0.68 to Chromium's ~0.9.

Run: ``MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/studio_save.py [--record 60] [--size 224]
[--view shown|hidden]``
"""

from __future__ import annotations

import argparse
import math
import os
import socket
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from sim.env_defaults import configure_environment  # noqa: E402

configure_environment()

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update"]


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
    raise SystemExit(f"timed out after {timeout:.0f} s waiting for {what}")


class Teleop(threading.Thread):
    """Both arm targets on slow circles (3 cm radius, 4 s a turn) at 30 Hz, as a steady operator."""

    def __init__(self, studio, client_id: int) -> None:
        super().__init__(daemon=True)
        from app.live.teleop import mat_to_quat

        self.studio, self.client_id = studio, client_id
        self.start_pose = {}
        for arm in ("left", "right"):
            pos, rot = studio.target_world(arm)
            self.start_pose[arm] = (pos, mat_to_quat(rot))
        self.stop_event = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        while not self.stop_event.wait(1 / 30):
            phase = 2 * math.pi * (time.monotonic() - t0) / 4.0
            for arm, (pos, wxyz) in self.start_pose.items():
                offset = 0.03 * (math.cos(phase) - 1), 0.03 * math.sin(phase), 0.0
                self.studio.teleop_set_target(self.client_id, arm, pos + offset, wxyz)


def _overrun_times(loop, t0: float, done: threading.Event, out: list) -> threading.Thread:
    """Note when (seconds after ``t0``) the live loop overruns, until ``done``: the counter alone does
    not say whether a stall came with the next scene's rebuild, the save's finish, or in between."""

    def watch() -> None:
        seen = loop.overruns
        while not done.wait(0.005):
            if loop.overruns != seen:
                seen = loop.overruns
                out.append(round(time.monotonic() - t0, 2))

    thread = threading.Thread(target=watch, daemon=True)
    thread.start()
    return thread


def _steal_s() -> float:
    """CPU time the hypervisor gave to other guests, all cores (``steal`` in /proc/stat): on a
    shared VM a loop can overrun with nothing of ours running."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return float("nan")


def run(args) -> dict:
    from playwright.sync_api import sync_playwright
    from record_speed import bare_render_parallel

    from app.server import start
    from app.studio import StudioConfig
    from collection.render_pool import default_workers

    cores = default_workers()
    bare = bare_render_parallel(args.task, args.size, args.bare_frames, cores)
    print(f"bare render ({cores} processes, {args.size}² × 3 cameras): {bare:.1f} frames/s", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        cfg = StudioConfig(task=args.task, image_size=(args.size, args.size))
        server = start(port=_free_port(), data_dir=Path(tmp) / "data", config=cfg)
        studio = server.studio
        try:
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
                page = browser.new_page(viewport={"width": 1000, "height": 700})
                page.goto(server.url)
                page.get_by_role("button", name="Take control").click(timeout=120_000)
                _wait(lambda: studio.lock.holder is not None, 60, "the operator lock")
                if args.view == "hidden":
                    page.add_style_tag(content="canvas { display: none !important; }")
                client_id = studio.lock.holder
                teleop = Teleop(studio, client_id)
                teleop.start()
                time.sleep(2.0)
                rec_start, rec_overruns_at = studio.loop.stats(), []
                t_rec, rec_done = time.monotonic(), threading.Event()
                rec_watcher = _overrun_times(studio.loop, t_rec, rec_done, rec_overruns_at)
                studio.start_recording(client_id)
                time.sleep(args.record)
                rec_done.set()
                rec_watcher.join()
                t_stop = time.monotonic()
                before, steal0 = studio.loop.stats(), _steal_s()
                saved_event, overruns_at = threading.Event(), []
                watcher = _overrun_times(studio.loop, t_stop, saved_event, overruns_at)
                record = studio.stop_recording(client_id)  # then the next seed's scene is laid out
                saved = record.future.result(timeout=args.timeout)
                save_s, steal = time.monotonic() - t_stop, _steal_s() - steal0
                saved_event.set()
                watcher.join()
                after = studio.loop.stats()
                teleop.stop_event.set()
                browser.close()
        finally:
            server.close()
    rate = saved.num_frames / save_s
    return {
        "cores": cores,
        "page_3d_view": args.view,
        "image_size": args.size,
        "frames": saved.num_frames,
        "save_seconds": round(save_s, 1),
        "save_fps": round(rate, 2),
        "minute_saves_in_min": round(30 / rate, 2),  # a recorded minute at 30 fps
        "bare_render_fps": round(bare, 2),
        "ratio_to_bare": round(rate / bare, 3),
        "loop_rate_hz": round(after.rate_hz, 2),
        "loop_overruns_during_save": after.overruns - before.overruns,
        "loop_overruns_at_s": overruns_at,  # after the stop; the save took save_seconds
        "loop_p99_ms": round(after.p99_ms, 2),
        # The same loop while recording, before the stop (no save running; the render pool warms up,
        # and a Record this early waits for the server's warm-up imports).
        "loop_overruns_while_recording": before.overruns - rec_start.overruns,
        "loop_overruns_while_recording_at_s": rec_overruns_at,  # after start_recording
        "cpu_steal_during_save_s": round(steal, 2),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="color_block_sorting")
    ap.add_argument("--size", type=int, default=224)
    ap.add_argument("--record", type=float, default=60.0, help="seconds of teleop recorded")
    ap.add_argument("--bare-frames", type=int, default=90)
    ap.add_argument("--timeout", type=float, default=1800.0)
    ap.add_argument("--view", choices=("shown", "hidden"), default="shown", help="the page's 3D view (see above)")
    out = run(ap.parse_args())
    for k, v in out.items():
        print(f"{k:28s} {v}")


if __name__ == "__main__":
    main()
