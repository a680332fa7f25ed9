"""``wall-studio serve``: the viser server around a :class:`~app.studio.Studio`.

Threads: the studio's control loop and camera feed run on their own; this module adds one scene
thread that pushes the newest tick to every browser at ``scene_hz`` (body poses, camera images,
panel refreshes), so the number of browsers never slows the control loop.
"""

from __future__ import annotations

import threading
import time
import traceback
from pathlib import Path

from app.live import RateMeter
from app.studio import Studio, StudioConfig
from app.warm import warm_up

SCENE_HZ = 30.0


class StudioServer:
    def __init__(
        self,
        studio: Studio,
        host: str = "127.0.0.1",
        port: int = 8080,
        scene_hz: float = SCENE_HZ,
        shadows: bool = True,
    ) -> None:
        import viser

        self.studio = studio
        self.server = viser.ViserServer(host=host, port=port, label="Wall Studio", verbose=False)
        self.server.scene.set_up_direction("+z")
        # Shadows cost a software-rendered browser (no GPU) most of its frame time.
        self.server.scene.configure_default_lights(cast_shadow=shadows)
        self.server.gui.configure_theme(control_width="large", dark_mode=False)
        self.views: dict[int, object] = {}
        self._views_lock = threading.Lock()
        self.period = 1.0 / scene_hz
        self.meter = RateMeter(window=200)
        self._stop = threading.Event()
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)
        studio.on_event(self._broadcast)
        # Re-attach to training jobs that outlived a previous server (and mark dead ones failed) now,
        # not when the first browser opens the Train tab.
        from app.panels.train import shared_registry

        self.jobs = shared_registry(studio.config.data_dir)
        self._thread = threading.Thread(target=self._run, name="wall-scene", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "::", "localhost") else host
        return f"http://{shown}:{self.server.get_port()}"

    def _connect(self, client) -> None:
        from app.panels.client_view import ClientView

        self.studio.connect(client.client_id)
        try:
            view = ClientView(client, self.studio)
        except Exception:  # noqa: BLE001 - one browser's failure must not affect the others
            traceback.print_exc()
            client.add_notification("Error", "this page failed to build; see the server log", color="red")
            return
        with self._views_lock:
            self.views[client.client_id] = view
        view.build_extra_tabs()  # after the view is live: scene and cameras update while these load

    def _disconnect(self, client) -> None:
        with self._views_lock:
            view = self.views.pop(client.client_id, None)
        self.studio.disconnect(client.client_id)
        if view is not None:
            view.close()

    def _broadcast(self, kind: str, message: str) -> None:
        if kind == "info" and message.startswith("rubric:"):
            return  # the rubric panel shows these
        color = {"error": "red", "warning": "yellow"}.get(kind)
        with self._views_lock:
            views = list(self.views.values())
        for v in views:
            v.ctx.notify(kind.capitalize(), message, color=color, seconds=6.0)

    def _run(self) -> None:
        deadline = time.perf_counter()
        while not self._stop.is_set():
            start = time.perf_counter()
            _, snap = self.studio.snapshots.get()
            with self._views_lock:
                views = list(self.views.values())
            for v in views:
                try:
                    v.tick(snap)
                except Exception:  # noqa: BLE001 - keep the other browsers going
                    traceback.print_exc()
            self.meter.add(start, time.perf_counter() - start)
            deadline += self.period
            rest = deadline - time.perf_counter()
            if rest < -self.period:
                deadline = time.perf_counter()
            elif rest > 0:
                self._stop.wait(rest)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.server.stop()
        self.studio.close()


def start(
    host: str = "127.0.0.1",
    port: int = 8080,
    data_dir: Path = Path("./wall_data"),
    config: StudioConfig | None = None,
    scene_hz: float = SCENE_HZ,
    shadows: bool = True,
) -> StudioServer:
    """Build the studio and its server and return once they run (tests and embedding). The heavy
    imports come first (``app.warm``): before the studio's live loop starts, so it never shares the
    GIL with them, and before the page is served, so no tab waits for them."""
    warm_up()
    base = config or StudioConfig()
    cfg = StudioConfig(**{**base.__dict__, "data_dir": Path(data_dir)})
    Path(data_dir).mkdir(parents=True, exist_ok=True)
    return StudioServer(Studio(cfg), host=host, port=port, scene_hz=scene_hz, shadows=shadows)


def serve(
    host: str = "127.0.0.1",
    port: int = 8080,
    data_dir: Path = Path("./wall_data"),
    open_browser: bool = False,
    config: StudioConfig | None = None,
) -> None:
    """Run the studio until interrupted; prints the URL. Binds 127.0.0.1 unless told otherwise."""
    took = warm_up(progress=True)  # what start() imports first, with a progress bar
    if took > 1.0:
        print(f"Wall Studio: libraries loaded in {took:.1f} s", flush=True)
    app = start(host, port, data_dir, config)
    print(f"Wall Studio: {app.url}  (data: {Path(data_dir).resolve()})", flush=True)
    if host not in ("127.0.0.1", "localhost", "::1"):
        print(f"warning: listening on {host}: other machines on the network can drive the robot", flush=True)
    if open_browser:
        import webbrowser

        webbrowser.open(app.url)
    run_until_interrupted(app)


def run_until_interrupted(app: StudioServer) -> None:
    """Serve until Ctrl-C, then close: queued saves finish first (they run in a session of their own,
    which a terminal's Ctrl-C does not reach); a second Ctrl-C leaves them pending for the next start."""
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
    finally:
        try:
            left = app.studio.recording_status().saving
        except Exception:  # noqa: BLE001 - closing must not depend on the count
            left = 0
        if left:
            print(
                f"Wall Studio: finishing {left} queued save(s) before exiting; press Ctrl-C again to leave "
                "them pending (they save when the studio next starts)",
                flush=True,
            )
        app.close()
