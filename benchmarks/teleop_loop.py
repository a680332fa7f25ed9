"""Teleop loop figures: control rate and tick time (idle, with camera panels, recording, saving),
scene-mirror update rate, and live camera panel rate.

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python benchmarks/teleop_loop.py [--seconds 5] [--browser]

The operator is simulated: the left EE target circles (a gizmo being dragged) through the same
``Studio`` methods the browser calls. ``--browser`` also connects a headless chromium and reports
the scene thread's rate while it renders the page (software WebGL).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

from sim.env_defaults import configure_environment

configure_environment()  # before anything imports mujoco, huggingface_hub or tokenizers

import numpy as np  # noqa: E402

from app.live import RateMeter, SceneMirror, mat_to_quat  # noqa: E402
from app.studio import Studio, StudioConfig  # noqa: E402


def operator(studio: Studio, client: int, stop: threading.Event, hz: float = 30.0) -> None:
    pos0, rot = studio.target_world("left")
    q = mat_to_quat(rot)
    t0 = time.monotonic()
    while not stop.is_set():
        t = time.monotonic() - t0
        offset = 0.04 * np.array([np.cos(2 * t) - 1, np.sin(2 * t), 0.0])
        studio.teleop_set_target(client, "left", pos0 + offset, q)
        stop.wait(1.0 / hz)


def measure(studio: Studio, seconds: float) -> dict:
    studio.loop.meter.reset()
    studio.loop.overruns = 0
    studio.cameras.meter.reset()
    time.sleep(seconds)
    st = studio.loop.stats()
    return {
        "loop_hz": st.rate_hz,
        "tick_p50_ms": st.p50_ms,
        "tick_p99_ms": st.p99_ms,
        "overruns": st.overruns,
        "camera_hz": studio.cameras.meter.rate(),
        "camera_render_ms": studio.cameras.meter.percentiles_ms()[0],
    }


def fmt(name: str, r: dict) -> str:
    return (
        f"{name:<34} loop {r['loop_hz']:5.1f} Hz  tick p50 {r['tick_p50_ms']:5.1f} ms  p99 {r['tick_p99_ms']:6.1f} ms  "
        f"overruns {r['overruns']:3d}  camera panels {r['camera_hz']:4.1f} Hz ({r['camera_render_ms']:.0f} ms / 3 cams)"
    )


def scene_rate(studio: Studio, seconds: float, hz: float = 30.0) -> str:
    import viser

    server = viser.ViserServer(host="127.0.0.1", port=8765, verbose=False)
    _, snap = studio.snapshots.get()
    mirror = SceneMirror(server.scene, snap.model, snap.xpos, snap.xquat, root="/bench", atomic=server.atomic)
    meter = RateMeter()
    end = time.monotonic() + seconds
    moved = 0
    while time.monotonic() < end:
        start = time.perf_counter()
        _, snap = studio.snapshots.get()
        moved += mirror.update(snap.xpos, snap.xquat)
        meter.add(start, time.perf_counter() - start)
        time.sleep(max(0.0, 1.0 / hz - (time.perf_counter() - start)))
    server.stop()
    p50, p99, _ = meter.percentiles_ms()
    return (
        f"scene mirror: {mirror.geom_count} geoms, {len(mirror.moving_ids)} moving bodies; "
        f"update {meter.rate():.1f} Hz (target {hz:g}), p50 {p50:.2f} ms p99 {p99:.2f} ms, "
        f"{moved / max(meter.count, 1):.1f} frames sent per update"
    )


def browser_rate(studio_cfg: StudioConfig, seconds: float) -> str:
    from playwright.sync_api import sync_playwright

    from app.server import start

    app = start(port=8766, data_dir=studio_cfg.data_dir, config=studio_cfg, shadows=False)
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(
                executable_path="/usr/bin/chromium",
                args=[
                    "--headless",
                    "--no-sandbox",
                    "--disable-gpu",
                    "--disable-background-networking",
                    "--disable-component-update",
                ],
            )
            page = b.new_page(viewport={"width": 1000, "height": 700})
            page.goto(app.url)
            page.wait_for_selector("canvas", timeout=60_000)
            end = time.monotonic() + 60
            while not any(v.mirror is not None for v in app.views.values()) and time.monotonic() < end:
                time.sleep(0.2)
            time.sleep(2)
            app.meter.reset()
            app.studio.loop.meter.reset()
            views = list(app.views.values())
            before = sum(v.scene_updates for v in views)
            time.sleep(seconds)
            after = sum(v.scene_updates for v in views)
            loop = app.studio.loop.stats()
            b.close()
        return (
            f"with a headless chromium connected: scene thread {app.meter.rate():.1f} Hz, "
            f"{(after - before) / seconds:.1f} scene updates/s to the browser, control loop {loop.rate_hz:.1f} Hz "
            f"p99 {loop.p99_ms:.1f} ms"
        )
    finally:
        app.close()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--image-size", type=int, default=224, help="recorded camera frames")
    ap.add_argument("--panel-size", type=int, default=112, help="live camera panels")
    ap.add_argument("--browser", action="store_true", help="also measure with a headless chromium connected")
    ap.add_argument("--browser-only", action="store_true")
    args = ap.parse_args()
    data = Path(tempfile.mkdtemp(prefix="wall_bench_"))
    if args.browser_only:
        print(
            browser_rate(
                StudioConfig(data_dir=data / "b", image_size=(64, 64), vcodec="h264", panel_size=96), args.seconds
            )
        )
        return
    cfg = StudioConfig(
        data_dir=data,
        image_size=(args.image_size, args.image_size),
        panel_size=args.panel_size,
        camera_hz=30.0,
        vcodec="h264",
    )
    studio = Studio(cfg)
    stop = threading.Event()
    try:
        studio.connect(1)
        studio.take_control(1)
        threading.Thread(target=operator, args=(studio, 1, stop), daemon=True).start()
        print(
            f"robot {studio.spec.robot}, task {studio.spec.task}, fps {cfg.fps}, {os.cpu_count()} CPUs, "
            f"load average {os.getloadavg()[0]:.1f}"
        )
        studio.cameras.enabled = False
        time.sleep(1.0)
        print(fmt("teleop, no camera panels", measure(studio, args.seconds)))
        studio.cameras.enabled = True
        time.sleep(2.0)  # EGL context and first frames
        print(fmt(f"teleop + {args.panel_size}px camera panels", measure(studio, args.seconds)))
        studio.start_recording(1)
        time.sleep(0.5)
        print(fmt("recording (+ camera panels)", measure(studio, args.seconds)))
        t = time.monotonic()
        record = studio.stop_recording(1)
        print(f"stop_recording returned in {1e3 * (time.monotonic() - t):.0f} ms")
        print(fmt("saving in background (+ panels)", measure(studio, min(args.seconds, 3.0))))
        saved = record.future.result()
        print(
            f"saved episode {saved.index}: {saved.num_frames} frames at {args.image_size}px in {saved.seconds:.1f} s "
            f"({saved.num_frames / saved.seconds:.1f} frames/s, rendering 3 cameras from physics state + encoding)"
        )
        print(scene_rate(studio, min(args.seconds, 3.0)))
    finally:
        stop.set()
        studio.close()
    if args.browser:
        print(
            browser_rate(
                StudioConfig(data_dir=data / "b", image_size=(64, 64), vcodec="h264", panel_size=96), args.seconds
            )
        )


if __name__ == "__main__":
    main()
