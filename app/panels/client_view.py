"""Everything one browser sees: its own mirror of the live scene, gizmos and panels.

Each browser gets its own scene mirror (rather than one shared scene) so that reviewing an episode
can hide the live robot in that browser only.
"""

from __future__ import annotations

from app.live import SceneMirror
from app.panels.annotate import AnnotatePanel
from app.panels.cameras import CameraPanel
from app.panels.common import PanelContext
from app.panels.control import ControlPanel
from app.panels.datasets import DatasetsPanel
from app.panels.recording import RecordingPanel
from app.panels.review import ReviewPanel
from app.panels.rubric import RubricPanel
from app.panels.teleop import TeleopPanel

CAMERA_POSITION = (-0.45, 0.0, 1.5)
CAMERA_LOOK_AT = (0.5, -0.28, 0.85)
PANEL_EVERY = 4  # panels refresh every 4th scene tick (~7 Hz at 30 Hz)
# (tab label, icon, module, class, studio attributes passed after ctx): panels built as
# ``cls(ctx, *(getattr(studio, a) for a in attrs))`` and refreshed with the others.
EXTRA_TABS = (
    ("Train", "school", "app.panels.train", "TrainPanel", ("data_dir",)),
    ("Rollouts", "player-track-next", "app.panels.rollouts", "RolloutsPanel", ()),
    ("Ask", "message-question", "app.panels.ask", "AskPanel", ()),
)


class ClientView:
    def __init__(self, client, studio) -> None:
        self.client = client
        self.studio = studio
        self.ctx = PanelContext(client, studio)
        self.mirror: SceneMirror | None = None
        self._scene_key = None
        self._ticks = 0
        self.scene_updates = 0
        self.live_visible = True
        # From the front-left, looking a little right of the robot's centre: the side panel covers the right
        # of the page, and this framing keeps both arms (and the table between them) left of it.
        client.camera.position = CAMERA_POSITION
        client.camera.look_at = CAMERA_LOOK_AT
        gui = client.gui
        gui.add_markdown("## Wall Studio")
        self.control = ControlPanel(self.ctx)
        self.tabs = tabs = gui.add_tab_group()
        with tabs.add_tab("Teleop", icon="robot"):
            with gui.add_folder("Cameras"):
                self.cameras = CameraPanel(self.ctx)
            with gui.add_folder("Recording"):
                self.recording = RecordingPanel(self.ctx)
            with gui.add_folder("Rubric"):
                self.rubric = RubricPanel(self.ctx)
            with gui.add_folder("Scene & arms"):
                self.teleop = TeleopPanel(self.ctx)
        with tabs.add_tab("Data", icon="database"):
            with gui.add_folder("Datasets"):
                self.datasets = DatasetsPanel(self.ctx, on_select=self._open_episode)
            with gui.add_folder("Review"):
                self.review = ReviewPanel(self.ctx, on_live=self.set_live_visible, on_frame=self._frame_changed)
            with gui.add_folder("Annotate"):
                self.annotate = AnnotatePanel(self.ctx, on_changed=self._annotation_changed, on_deleted=self._deleted)
        self._panels = [self.control, self.recording, self.rubric, self.teleop, self.datasets]
        self._extra_panels = []  # may hold worker processes: closed with the browser
        self._extra_tabs = []
        for label, icon, *_ in EXTRA_TABS:  # shown at once, filled by build_extra_tabs
            tab = tabs.add_tab(label, icon=icon)
            with tab:
                note = gui.add_markdown("_Loading this tab (the model code loads once per studio) …_")
            self._extra_tabs.append((tab, note))
        self._closed = False

    def build_extra_tabs(self) -> None:
        """Fill the Train / Rollouts / Ask tabs. They import the model code (seconds on a busy machine), so
        the server calls this after the view is live: the scene, cameras and Take control work meanwhile."""
        for (tab, note), (_label, _icon, module, cls, attrs) in zip(self._extra_tabs, EXTRA_TABS):
            if self._closed:
                return
            with tab:
                panel = self._optional_panel(module, cls, attrs)
            note.remove()
            if panel is not None:
                self._extra_panels.append(panel)
                self._panels.append(panel)

    def close(self) -> None:
        """The browser went away: stop what its panels started (e.g. the Ask panel's policy worker)."""
        self._closed = True
        for panel in list(self._extra_panels):
            if hasattr(panel, "close"):
                try:
                    panel.close()
                except Exception:  # noqa: BLE001 - one panel's cleanup must not block the others
                    import traceback

                    traceback.print_exc()

    def _optional_panel(self, module: str, cls: str, attrs: tuple[str, ...]):
        """Panels other parts of the studio contribute; one that fails to build says why in its tab."""
        import importlib
        import traceback

        try:
            args = [getattr(self.studio, a) for a in attrs]
            return getattr(importlib.import_module(module), cls)(self.ctx, *args)
        except Exception as e:  # noqa: BLE001 - the rest of the page must still work
            traceback.print_exc()
            self.client.gui.add_markdown(f"_Unavailable: {type(e).__name__}: {e}_")
            return None

    # -- coordination ------------------------------------------------------------------------------

    def _open_episode(self, dataset: str, episode: int) -> None:
        self.review.load(dataset, episode)
        try:
            self.annotate.open(dataset, episode)
        except Exception as e:  # noqa: BLE001 - an unannotated episode can still be reviewed
            self.annotate.close()
            self.ctx.notify("No annotation", str(e), color="yellow")

    def _frame_changed(self, frame: int) -> None:
        self.annotate.current_frame = frame

    def _annotation_changed(self) -> None:
        self.review.refresh_annotation()
        self.datasets.rescan()

    def _deleted(self) -> None:
        self.review.unload()
        self.datasets.rescan()

    def set_live_visible(self, visible: bool) -> None:
        self.live_visible = visible
        if self.mirror is not None:
            self.mirror.visible = visible
        mine = self.studio.lock.holder == self.ctx.client_id
        for g in self.teleop.gizmos.values():
            g.visible = visible and mine

    # -- per scene tick (the server's update thread) -------------------------------------------------

    def tick(self, snap) -> None:
        if snap is None:
            return
        if snap.scene_key != self._scene_key or self.mirror is None:
            # A new seed of the same geometry only moves bodies: no meshes for the browser to take in
            # again (its software WebGL took the cores the live loop needed, right after each Stop).
            if self.mirror is None or not self.mirror.follow(snap.model, snap.xpos, snap.xquat):
                if self.mirror is not None:
                    self.mirror.remove()
                self.mirror = SceneMirror(
                    self.client.scene, snap.model, snap.xpos, snap.xquat, root="/sim", atomic=self.client.atomic
                )
                self.mirror.visible = self.live_visible
            self._scene_key = snap.scene_key
        elif self.live_visible:
            self.mirror.update(snap.xpos, snap.xquat)
        self.scene_updates += 1
        self.cameras.refresh(snap)
        self.review.refresh(snap)
        self._ticks += 1
        if self._ticks % PANEL_EVERY == 0:
            for p in list(self._panels):  # build_extra_tabs may be appending from the connect thread
                p.refresh(snap)
