"""Dataset browser: datasets under the data dir (broken ones with their reason), episodes and stats,
and every episode still being saved, with a progress bar and an ETA each.

Text sticks to plain characters (no emoji: the page's font draws an hourglass as a box).
"""

from __future__ import annotations

import time
from typing import Callable

from app.panels.common import PanelContext

NONE = "(none)"
RESCAN_EVERY_S = 2.0  # while saves run, the dataset table follows them at this pace


def _duration(seconds: float | None) -> str:
    if seconds is None:
        return "estimating…"
    seconds = int(round(seconds))
    return f"{seconds // 60}:{seconds % 60:02d}" if seconds >= 60 else f"{seconds} s"


def pending_line(p) -> str:
    """One pending save, above its progress bar."""
    what = "saving" if p.saving else "queued"
    eta = f"ETA {_duration(p.eta_s)}" if p.saving or p.eta_s is not None else ""
    return (
        f"`{p.dataset}` stopped episode {p.name} ({what}): {p.frames_done}/{p.frames_total} frames"
        f"{', ' + eta if eta else ''}  \n_{p.instruction[:70]}_"
    )


def datasets_markdown(summaries, pending=()) -> str:
    waiting: dict[str, int] = {}
    for p in pending:
        waiting[p.dataset] = waiting.get(p.dataset, 0) + 1
    if not summaries:
        if waiting:
            return "_Saving the first episodes: " + ", ".join(f"`{d}`" for d in waiting) + "…_"
        return "_No datasets yet: record an episode._"
    ok = [d for d in summaries if not d.broken]
    rows = ["| dataset | robot | episodes | frames | success | saving |", "|---|---|---|---|---|---|"]
    rows += [
        f"| `{d.name}` | {d.robot} | {d.total_episodes} | {d.total_frames} | {100 * d.success_rate:.0f}% "
        f"| {waiting.get(d.name, '')} |"
        for d in ok
    ]
    text = "\n".join(rows) if ok else "_No readable datasets._"
    broken = [f"- &#9888; `{d.name}` is **broken**: {d.reason[:200]}" for d in summaries if d.broken]
    return text + ("\n\n" + "\n".join(broken) if broken else "")


def episodes_markdown(summary) -> str:
    if summary is None or summary.broken:
        return ""
    # Five narrow columns fit the side panel; the (long) instructions go below, once per distinct text.
    rows = ["| ep | frames | progress | success | tags |", "|---|---|---|---|---|"]
    by_text: dict[str, list[int]] = {}
    for e in summary.episodes:
        tags = ", ".join(e.tags)
        rows.append(
            f"| {e.index} | {e.length} | {e.progress:.0f}% | {'yes' if e.success else 'no'} | "
            f"{tags[:24] + '…' if len(tags) > 25 else tags} |"
        )
        by_text.setdefault(e.instruction, []).append(e.index)
    texts = "".join(
        f"\n- ep {', '.join(map(str, eps[:8]))}{'…' if len(eps) > 8 else ''}: _{text[:90]}_"
        for text, eps in by_text.items()
    )
    stats = ""
    if summary.episodes:
        n = len(summary.episodes)
        stats = (
            f"\n\n**Stats:** {n} episodes, {summary.total_frames} frames "
            f"({summary.total_frames / max(summary.fps, 1):.1f} s at {summary.fps} fps), "
            f"mean progress {summary.mean_progress:.0f}%, success {100 * summary.success_rate:.0f}%, "
            f"cameras {', '.join(summary.cameras)}"
        )
    return "\n".join(rows) + stats + ("\n\n**Instructions**" + texts if texts else "")


class DatasetsPanel:
    """Lists datasets; ``on_select(dataset, episode)`` tells review and annotation what to open."""

    def __init__(self, ctx: PanelContext, on_select: Callable[[str | None, int | None], None]) -> None:
        self.ctx = ctx
        self.on_select = on_select
        gui = ctx.client.gui
        # Pending saves: a folder of (line, progress bar) pairs, filled from the update thread later,
        # so it is kept as a handle (viser adds elements to the container entered on the same thread).
        self.saving = gui.add_folder("Saving in the background", visible=False)
        self._bars: list[tuple] = []  # (markdown, progress bar), reused: one per pending save
        self._saving_key = None
        self._rescanned_at = 0.0
        self.refresh_btn = gui.add_button("Refresh list", icon="refresh")
        self.table = gui.add_markdown("")
        self.dataset = gui.add_dropdown("Dataset", (NONE,), initial_value=NONE)
        self.episodes = gui.add_markdown("")
        self.episode = gui.add_number("Episode", initial_value=0, min=0, step=1)
        self.open = gui.add_button("Open episode", icon="player-play")
        self.refresh_btn.on_click(ctx.guard(lambda _: self.rescan()))
        self.dataset.on_update(ctx.user_guard(lambda _: self._show_dataset()))
        self.open.on_click(ctx.guard(lambda _: self._open()))
        self.summaries = []
        self.rescan()

    def rescan(self) -> None:
        self.summaries = self.ctx.studio.datasets()
        self._rescanned_at = time.monotonic()
        self.table.content = datasets_markdown(self.summaries, self.ctx.studio.recording.pending_saves())
        names = [d.name for d in self.summaries if not d.broken] or [NONE]
        current = self.dataset.value
        self.dataset.options = tuple(names)
        self.dataset.value = current if current in names else names[0]
        self._show_dataset()

    def selected(self):
        for d in self.summaries:
            if d.name == self.dataset.value:
                return d
        return None

    def _show_dataset(self) -> None:
        self.episodes.content = episodes_markdown(self.selected())

    def refresh(self, snap) -> None:
        """Pending saves: a line and a progress bar each; the table follows when a save finishes."""
        pending = self.ctx.studio.recording.pending_saves()
        names = tuple((p.dataset, p.name) for p in pending)
        if names != self._saving_key or (pending and time.monotonic() - self._rescanned_at > RESCAN_EVERY_S):
            self._saving_key = names
            self.rescan()  # a save finished or started: episode counts changed
        gui = self.ctx.client.gui
        while len(self._bars) < len(pending):
            with self.saving:
                self._bars.append((gui.add_markdown(""), gui.add_progress_bar(0.0)))
        self.saving.visible = bool(pending)
        for i, (text, bar) in enumerate(self._bars):
            if i < len(pending):
                p = pending[i]
                text.content = pending_line(p)
                bar.value = round(100 * p.fraction, 1)
                bar.animated = p.saving
                text.visible = bar.visible = True
            else:
                text.visible = bar.visible = False

    def _open(self) -> None:
        d = self.selected()
        if d is None:
            self.ctx.notify(
                "Nothing to open", "pick a dataset first (record one, or press Refresh list)", color="yellow"
            )
            return
        self.on_select(d.name, int(self.episode.value))
