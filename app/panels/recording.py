"""Recording controls: dataset name, start / stop (save) / discard / re-record, counters.

viser has no keyboard-event API (viser #691), so there are no keyboard shortcuts; every action is a button.
Each button says what it does to the scene: Start resets it to the seed's start layout, Stop & save then
lays out the next seed or keeps the scene as it is (the user's choice).
"""

from __future__ import annotations

from app.panels.common import PanelContext

AFTER_STOP = ("new layout (next seed)", "keep the current scene")


class RecordingPanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        studio = ctx.studio
        gui = ctx.client.gui
        self.dataset = gui.add_text(
            "Dataset",
            initial_value="",
            hint="empty: <robot>_<task>, e.g. aloha_block_sorting; a name that exists gets the new episodes added",
        )
        self.start = gui.add_button(
            "Start recording",
            icon="player-record",
            color="red",
            hint="Resets the scene to this seed's start layout (arms go home), then records",
        )
        self.after = gui.add_dropdown(
            "After Stop & save",
            AFTER_STOP,
            initial_value=AFTER_STOP[0],
            hint="what the scene does once an episode is saved",
        )
        self.stop = gui.add_button(
            "Stop & save",
            icon="player-stop",
            visible=False,
            hint="Saves the episode in the background, then applies 'After Stop & save'",
        )
        self.discard = gui.add_button(
            "Discard", icon="trash", visible=False, hint="Drops the episode; the scene stays as it is"
        )
        self.rerecord = gui.add_button(
            "Re-record",
            icon="rotate",
            visible=False,
            hint="Drops the episode and starts again from this seed's start layout",
        )
        self.info = gui.add_markdown("")
        self.start.on_click(ctx.guard(lambda _: self._start()))
        self.stop.on_click(ctx.guard(lambda _: self._stop()))
        self.discard.on_click(ctx.guard(lambda _: self._discard()))
        self.rerecord.on_click(ctx.guard(lambda _: studio.rerecord(ctx.client_id)))
        self._last = None

    def _start(self) -> None:
        studio = self.ctx.studio
        name = studio.start_recording(self.ctx.client_id, self.dataset.value.strip() or None)
        self.ctx.notify(
            "Recording",
            f"into {name!r}: the scene was reset to seed {studio.spec.seed}'s start layout (arms home)",
            seconds=5.0,
        )

    def _stop(self) -> None:
        keep = self.after.value == AFTER_STOP[1]
        record = self.ctx.studio.stop_recording(self.ctx.client_id, next_seed=not keep)
        scene = "the scene is kept as it is" if keep else f"new layout: seed {self.ctx.studio.spec.seed}"
        self.ctx.notify(
            "Saving", f"episode queued for {record.dataset!r}; {scene}. The next episode can start now.", seconds=5.0
        )

    def _discard(self) -> None:
        n = self.ctx.studio.discard_recording(self.ctx.client_id)
        self.ctx.notify("Discarded", f"dropped {n} frames", color="yellow", seconds=4.0)

    def refresh(self, snap) -> None:
        studio = self.ctx.studio
        st = studio.recording_status()
        mine = studio.lock.holder == self.ctx.client_id
        mine_saved = studio.saved_by(self.ctx.client_id)
        field = self.dataset.value.strip()
        next_name = field or f"{studio.spec.robot}_{studio.spec.task}"
        key = (st.recording, st.frames, st.saving, mine_saved, st.episodes_in_dataset, mine, st.last_error, next_name)
        if key == self._last:
            return
        self._last = key
        self.start.visible = not st.recording
        self.start.disabled = not mine
        for b in (self.stop, self.discard, self.rerecord):
            b.visible = st.recording
            b.disabled = not mine
        lines = [
            f"Dataset: `{st.dataset if st.recording else next_name}`",
            f"Episodes saved in dataset: **{st.episodes_in_dataset if st.episodes_in_dataset is not None else '-'}**"
            f" (from this browser: {mine_saved}, saving now: {st.saving})",
        ]
        if st.recording:
            lines.append(f"Recording: {st.frames} frames, {st.elapsed_s:.1f} s")
        if st.last_error:
            lines.append(f"Last save failed: {st.last_error}")
        self.info.content = "  \n".join(lines)
