"""The always-visible header: who operates the robot (Take control / Release) and the recording light."""

from __future__ import annotations

from app.panels.common import PanelContext


class ControlPanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        gui = ctx.client.gui
        self.status = gui.add_markdown("…")
        self.take = gui.add_button("Take control", icon="hand-grab", color="green")
        # Not grey: a grey button reads as disabled. Releasing stops the robot and lets another browser drive.
        self.release = gui.add_button(
            "Release control",
            icon="hand-stop",
            color="orange",
            visible=False,
            hint="Stop the robot where it is and let another browser take control",
        )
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
            text = (
                "**You are operating the robot.** Drag the arrows (move) and rings (turn) at each gripper; "
                "dragging anywhere else turns the view."
            )
        elif holder is None:
            text = "Nobody is operating the robot. Press **Take control** to drive it; until then you are watching."
        else:
            text = f"You are watching: another browser (#{holder}) is operating the robot."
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
            self.rec_light.content = f"Saving {rec.saving} episode(s) in the background…"
            self.rec_light.visible = True
        else:
            self.rec_light.visible = False
