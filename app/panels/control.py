"""The always-visible header: who operates the robot (Take control / Release) and the recording light."""

from __future__ import annotations

from app.panels.common import PanelContext


class ControlPanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        gui = ctx.client.gui
        self.status = gui.add_markdown("…")
        self.take = gui.add_button("Take control", icon="hand-grab", color="green")
        self.release = gui.add_button("Release", icon="hand-stop", color="gray", visible=False)
        self.rec_light = gui.add_markdown("", visible=False)
        self.take.on_click(ctx.guard(lambda _: ctx.studio.take_control(ctx.client_id)))
        self.release.on_click(ctx.guard(lambda _: ctx.studio.release_control(ctx.client_id)))
        self._last = None

    def refresh(self, snap) -> None:
        studio = self.ctx.studio
        holder = studio.lock.holder
        me = self.ctx.client_id
        rec = studio.recording_status()
        key = (holder, rec.recording, rec.frames // 15, rec.saving, rec.episodes_in_dataset)
        if key == self._last:
            return
        self._last = key
        if holder == me:
            text = f"**You are operating** the robot (browser {me})."
        elif holder is None:
            text = f"Nobody is operating. You are browser {me}, watching."
        else:
            text = f"Watching: browser {holder} is operating. You are browser {me}."
        self.status.content = text
        self.take.visible = holder != me
        self.take.disabled = holder is not None and holder != me
        self.release.visible = holder == me
        if rec.recording:
            self.rec_light.content = (
                f"<span style='color:#e03131'>&#9679;</span> **REC** `{rec.dataset}` — "
                f"{rec.frames} frames, {rec.elapsed_s:.1f} s"
            )
            self.rec_light.visible = True
        elif rec.saving:
            self.rec_light.content = f"&#9203; saving {rec.saving} episode(s) in the background…"
            self.rec_light.visible = True
        else:
            self.rec_light.visible = False
