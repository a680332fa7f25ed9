"""Episode review: frame slider and play, camera frames, the robot in 3D at that frame, curves, rubric.

While an episode is open the browser's live robot is hidden and a review copy of the scene shows the
recorded physics state at the slider's frame (set into a review env, then mirrored).
"""

from __future__ import annotations

import threading
import time

import numpy as np

from app.live import SceneMirror
from app.panels.common import PanelContext

CURVE_GROUPS = {  # label -> action dims to plot
    "left arm dx,dy,dz,grip": (0, 1, 2, 9),
    "right arm dx,dy,dz,grip": (10, 11, 12, 19),
    "base vx,vy,wz, lift": (20, 21, 22, 23),
}
_COLORS = ("#e03131", "#2f9e44", "#1971c2", "#f08c00")


class ReviewPanel:
    def __init__(self, ctx: PanelContext, on_live: callable, on_frame: callable) -> None:
        self.ctx = ctx
        self.on_live = on_live  # show/hide the live mirror
        self.on_frame = on_frame  # the annotator follows the slider
        gui = ctx.client.gui
        self.title = gui.add_markdown("_Open an episode in the dataset browser._")
        self.frame = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0, disabled=True)
        self.play = gui.add_checkbox("Play", initial_value=False, disabled=True)
        self.close = gui.add_button("Back to live", icon="arrow-back", visible=False)
        self.images: dict = {}
        self.image_folder = gui.add_folder("Recorded cameras")
        # The charts are made when an episode opens, from a callback thread: they must be placed in their
        # folder explicitly, or viser appends them wherever that thread last added GUI (another tab).
        self.curve_folder = gui.add_folder("Curves")
        with self.curve_folder:
            self.curve_group = gui.add_dropdown(
                "Action dims", tuple(CURVE_GROUPS), initial_value=tuple(CURVE_GROUPS)[0]
            )
        self.curves = None
        self.state_curves = None
        self._cursor_at = -1
        self._cursor_time = 0.0
        with gui.add_folder("Rubric (recorded)"):
            self.rubric = gui.add_markdown("")
        self.frame.on_update(ctx.guard(lambda _: self._show_frame()))
        self.close.on_click(ctx.guard(lambda _: self.unload()))
        self.curve_group.on_update(ctx.guard(lambda _: self._plot()))
        self.review = None
        self.scene = None
        self.mirror: SceneMirror | None = None
        self._last_play = 0.0
        # Slider callbacks, playback and loading run on different threads; the review env and its mirror
        # hold one frame at a time. Re-entrant: load() shows its first frame under the same lock.
        self._lock = threading.RLock()

    # -- loading ---------------------------------------------------------------------------------

    def load(self, dataset: str, episode: int) -> None:
        ctx = self.ctx
        note = ctx.client.add_notification(
            "Loading", f"{dataset} episode {episode}…", loading=True, with_close_button=False
        )
        try:
            review = ctx.studio.review(dataset, episode)
        finally:
            note.remove()
        with self._lock:
            self._open(review, dataset, episode)

    def _open(self, review, dataset: str, episode: int) -> None:
        from app.recording import ReviewScene

        ctx = self.ctx
        self.unload()
        self.review = review
        ann = review.annotation
        self.title.content = f"**{dataset}** episode {episode}: {review.num_frames} frames at {review.fps} fps" + (
            f"  \n_{ann.instruction}_" if ann else "  \n_(not annotated)_"
        )
        self.frame.max = max(review.num_frames - 1, 1)
        self.frame.value = 0
        self.frame.disabled = self.play.disabled = False
        self.close.visible = True
        with self.image_folder:
            blank = np.zeros((8, 8, 3), dtype=np.uint8)
            self.images = {c: ctx.client.gui.add_image(blank, label=c, format="jpeg") for c in review.cameras}
        if ann is not None:
            self.scene = ReviewScene(ann.robot, ann.task, ann.seed or 0, review.fps)
            xpos, xquat = self.scene.show(review.physics_at(0))
            self.mirror = SceneMirror(
                ctx.client.scene, self.scene.env.model, xpos, xquat, root="/review", atomic=ctx.client.atomic
            )
            self.on_live(False)
        self._plot()
        self._rubric()
        self._show_frame()

    def unload(self) -> None:
        with self._lock:
            self._unload_locked()

    def _unload_locked(self) -> None:
        for h in self.images.values():
            h.remove()
        self.images = {}
        for plot in (self.curves, self.state_curves):
            if plot is not None:
                plot.remove()
        self.curves = self.state_curves = None
        if self.mirror is not None:
            self.mirror.remove()
            self.mirror = None
        self.scene = None
        self.review = None
        self.play.value = False
        self.frame.disabled = self.play.disabled = True
        self.close.visible = False
        self.title.content = "_Open an episode in the dataset browser._"
        self.rubric.content = ""
        self.on_live(True)

    # -- drawing ---------------------------------------------------------------------------------

    def _plot(self) -> None:
        from viser import uplot

        r = self.review
        if r is None:
            return
        for plot in (self.curves, self.state_curves):
            if plot is not None:
                plot.remove()
        t = np.arange(r.num_frames, dtype=float)
        dims = CURVE_GROUPS[self.curve_group.value]
        sdims = range(min(4, r.state.shape[1]))
        gui = self.ctx.client.gui
        frame = int(self.frame.value)
        charts = []
        with self.curve_folder:
            for title, values, names, cols in (
                ("action", r.action, r.action_names, dims),
                ("state (left arm joints)", r.state, r.state_names, sdims),
            ):
                charts.append(
                    gui.add_uplot(
                        (t, *(values[:, d].astype(float) for d in cols)),
                        (
                            uplot.Series(label="frame"),
                            *(uplot.Series(label=names[d], stroke=c, width=1.5) for d, c in zip(cols, _COLORS)),
                        ),
                        title=title,
                        aspect=1.6,
                        # Frames, not the default UNIX-time axis ("12:00am 1/1/70").
                        scales={"x": uplot.Scale(time=False)},
                        axes=self._axes(frame),
                    )
                )
        self.curves, self.state_curves = charts
        self._cursor_at = frame

    def _axes(self, frame: int) -> tuple:
        """Bottom: frames; top: seconds at whole-second ticks; a red grid line marks the reviewed frame."""
        from viser import uplot

        r = self.review
        fps = max(int(r.fps), 1)
        seconds = (r.num_frames - 1) / fps
        every = next((s for s in (1, 2, 5, 10, 15, 30, 60, 120, 300) if seconds / s <= 6), 600)
        splits = tuple(float(k * every * fps) for k in range(int(seconds // every) + 1))
        return (
            uplot.Axis(scale="x", side=2, label="frame"),
            uplot.Axis(scale="y", side=3),
            uplot.Axis(
                scale="x",
                side=0,
                splits=splits,
                values=tuple(f"{k * every:g} s" for k in range(len(splits))),
                grid=uplot.Axis_Grid(show=False),
            ),
            uplot.Axis(
                scale="x",
                side=0,
                splits=(float(frame),),
                values=(f"frame {frame}",),
                stroke="#e03131",
                size=18,
                grid=uplot.Axis_Grid(show=True, stroke="#e03131", width=1.5),
                ticks=uplot.Axis_Ticks(show=False),
            ),
        )

    def _move_cursor(self, frame: int, force: bool = False) -> None:
        """Move the charts' frame marker (only the axes are sent, and at most ~4 times a second in playback)."""
        if self.curves is None or frame == self._cursor_at:
            return
        now = time.monotonic()
        if not force and now - self._cursor_time < 0.25:
            return
        self._cursor_time = now
        self._cursor_at = frame
        axes = self._axes(frame)
        for plot in (self.curves, self.state_curves):
            plot.axes = axes

    def _rubric(self) -> None:
        """Every rubric step of the episode's task, with the frame the sim scored it at and any human verdict."""
        r = self.review
        items = r.rubric_timeline() if r else []
        ann = r.annotation if r else None
        if ann is None:
            self.rubric.content = "_Not annotated: no rubric recorded._"
            return
        try:
            from sim.tasks import get_task

            steps = [(st.key, st.points) for st in get_task(ann.task).steps]
        except Exception:  # noqa: BLE001 - a task this version no longer has: show what was recorded
            steps = []
        by_key = {it["key"]: it for it in items}
        keys = [k for k, _ in steps] + [k for k in by_key if k not in dict(steps)]
        fps = max(int(r.fps), 1)
        rows = ["| rubric item | points | scored by sim at | human |", "|---|---|---|---|"]
        for key in keys:
            it = by_key.get(key)
            points = it["points"] if it else dict(steps).get(key, 0.0)
            frame = it["frame"] if it else None
            at = f"frame {frame} ({frame / fps:.1f} s)" if frame is not None else "not scored"
            human = "" if not it or it["human"] is None else ("scored" if it["human"] else "not scored")
            rows.append(f"| {key} | {points:g} | {at} | {human} |")
        self.rubric.content = "\n".join(rows)

    def refresh_annotation(self) -> None:
        """Re-read the annotation after an edit (rubric table, title)."""
        if self.review is None:
            return
        from collection.annotations import Annotations

        ann = Annotations.load(self.review.root)
        self.review.annotation = ann.get(self.review.episode) if self.review.episode in ann else None
        self._rubric()

    def _show_frame(self) -> None:
        with self._lock:
            self._show_frame_locked()

    def _show_frame_locked(self) -> None:
        r = self.review
        if r is None:
            return
        i = int(self.frame.value)
        for cam, img in r.images(i).items():
            if cam in self.images:
                self.images[cam].image = img
        if self.mirror is not None and self.scene is not None:
            xpos, xquat = self.scene.show(r.physics_at(i))
            self.mirror.update(xpos, xquat)
        self._move_cursor(i, force=not self.play.value)
        self.on_frame(i)

    def refresh(self, snap) -> None:
        """Advance playback at the episode's fps."""
        r = self.review
        if r is None or not self.play.value:
            return
        now = time.monotonic()
        if now - self._last_play < 1.0 / r.fps:
            return
        self._last_play = now
        nxt = int(self.frame.value) + 1
        if nxt >= r.num_frames:
            self.play.value = False
            self._move_cursor(int(self.frame.value), force=True)
            return
        self.frame.value = nxt  # runs _show_frame through the slider's callback
