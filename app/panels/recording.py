"""Recording controls: dataset name, start / stop (save) / discard / re-record, counters.

viser has no keyboard-event API (viser #691), so there are no keyboard shortcuts; every action is a button.
"""

from __future__ import annotations

from app.panels.common import PanelContext


class RecordingPanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        studio = ctx.studio
        gui = ctx.client.gui
        self.dataset = gui.add_text("Dataset", initial_value="", hint="empty: one dataset per robot and task (<robot>_<task>); an existing name resumes it")
        self.start = gui.add_button("Start recording", icon="player-record", color="red")
        self.stop = gui.add_button("Stop & save", icon="player-stop", visible=False)
        self.discard = gui.add_button("Discard", icon="trash", visible=False)
        self.rerecord = gui.add_button("Re-record", icon="rotate", visible=False)
        self.info = gui.add_markdown("")
        gui.add_markdown("_No keyboard shortcuts: viser has no key-event API (viser #691)._")
        self.start.on_click(ctx.guard(lambda _: studio.start_recording(ctx.client_id, self.dataset.value.strip() or None)))
        self.stop.on_click(ctx.guard(lambda _: self._stop()))
        self.discard.on_click(ctx.guard(lambda _: self._discard()))
        self.rerecord.on_click(ctx.guard(lambda _: studio.rerecord(ctx.client_id)))
        self._last = None

    def _stop(self) -> None:
        record = self.ctx.studio.stop_recording(self.ctx.client_id)
        self.ctx.notify("Saving", f"episode queued for {record.dataset!r}; the next one can start now", seconds=4.0)

    def _discard(self) -> None:
        n = self.ctx.studio.discard_recording(self.ctx.client_id)
        self.ctx.notify("Discarded", f"dropped {n} frames", color="yellow", seconds=4.0)

    def refresh(self, snap) -> None:
        studio = self.ctx.studio
        st = studio.recording_status()
        mine = studio.lock.holder == self.ctx.client_id
        key = (st.recording, st.frames, st.saving, st.saved_this_session, st.episodes_in_dataset, mine, st.last_error,
               studio.current_dataset())
        if key == self._last:
            return
        self._last = key
        self.start.visible = not st.recording
        self.start.disabled = not mine
        for b in (self.stop, self.discard, self.rerecord):
            b.visible = st.recording
            b.disabled = not mine
        lines = [
            f"Dataset: `{st.dataset if st.recording else studio.current_dataset()}`",
            f"Episodes saved in dataset: **{st.episodes_in_dataset if st.episodes_in_dataset is not None else '-'}**"
            f" (this session: {st.saved_this_session}, saving now: {st.saving})",
        ]
        if st.recording:
            lines.append(f"Recording: {st.frames} frames, {st.elapsed_s:.1f} s")
        if st.last_error:
            lines.append(f"Last save failed: {st.last_error}")
        self.info.content = "  \n".join(lines)
