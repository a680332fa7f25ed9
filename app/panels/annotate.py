"""Annotation editor for the episode open in review: instruction, segments, paraphrases, scores, tags."""

from __future__ import annotations

from typing import Callable

from app.panels.common import PanelContext

VERDICTS = ("auto (sim)", "scored", "not scored")
SUCCESS = ("auto (sim)", "success", "failure")


class AnnotatePanel:
    def __init__(self, ctx: PanelContext, on_changed: Callable[[], None], on_deleted: Callable[[], None]) -> None:
        self.ctx = ctx
        self.on_changed = on_changed
        self.on_deleted = on_deleted
        gui = ctx.client.gui
        self.target: tuple[str, int] | None = None
        self.current_frame = 0
        self.info = gui.add_markdown("_Open an episode to annotate it._")
        self.instruction = gui.add_text("Instruction", initial_value="", disabled=True)
        self.paraphrases = gui.add_text(
            "Paraphrases", initial_value="", multiline=True, disabled=True, hint="one per line"
        )
        self.tags = gui.add_text("Tags", initial_value="", disabled=True, hint="comma-separated")
        self.save_text = gui.add_button("Save text", icon="device-floppy", disabled=True)
        with gui.add_folder("Step segments"):
            self.segments = gui.add_markdown("")
            self.seg_text = gui.add_text("Sub-instruction", initial_value="")
            self.seg_start = gui.add_number("Start frame", initial_value=0, min=0, step=1)
            self.seg_end = gui.add_number("End frame (excl.)", initial_value=1, min=1, step=1)
            snap = gui.add_button_group("Snap to current frame", ("start", "end"))
            self.add_seg = gui.add_button("Add segment")
            self.seg_index = gui.add_number("Segment #", initial_value=0, min=0, step=1)
            self.del_seg = gui.add_button("Remove segment")
        with gui.add_folder("Scores"):
            self.rubric_key = gui.add_dropdown("Rubric item", ("-",), initial_value="-")
            self.verdict = gui.add_dropdown("Verdict", VERDICTS, initial_value=VERDICTS[0])
            self.apply_verdict = gui.add_button("Apply verdict")
            self.success = gui.add_dropdown("Success", SUCCESS, initial_value=SUCCESS[0])
            self.apply_success = gui.add_button("Apply success")
        with gui.add_folder("Delete episode"):
            self.confirm = gui.add_checkbox("I really want to delete it", initial_value=False)
            self.delete = gui.add_button("Delete episode", color="red", icon="trash")
        self.save_text.on_click(ctx.guard(lambda _: self._save_text()))
        snap.on_click(ctx.guard(lambda ev: self._snap(ev.target.value)))
        self.add_seg.on_click(
            ctx.guard(
                lambda _: self._edit(
                    "add_segment", int(self.seg_start.value), int(self.seg_end.value), self.seg_text.value
                )
            )
        )
        self.del_seg.on_click(ctx.guard(lambda _: self._edit("remove_segment", int(self.seg_index.value))))
        self.apply_verdict.on_click(ctx.guard(lambda _: self._verdict()))
        self.apply_success.on_click(ctx.guard(lambda _: self._success()))
        self.delete.on_click(ctx.guard(lambda _: self._delete()))

    # -- target ----------------------------------------------------------------------------------

    def open(self, dataset: str, episode: int) -> None:
        self.target = (dataset, int(episode))
        editor = self.ctx.studio.annotations(dataset)
        ann = editor.get(episode)
        self.rubric_key.options = tuple(editor.rubric_keys(episode)) or ("-",)
        self.rubric_key.value = self.rubric_key.options[0]
        for h in (self.instruction, self.paraphrases, self.tags, self.save_text):
            h.disabled = False
        self.seg_end.max = ann.num_frames
        self._show(ann)

    def close(self) -> None:
        self.target = None
        self.info.content = "_Open an episode to annotate it._"
        for h in (self.instruction, self.paraphrases, self.tags, self.save_text):
            h.disabled = True

    def _show(self, ann) -> None:
        self.info.content = (
            f"Episode {ann.episode_index} ({ann.num_frames} frames, source {ann.source}, seed {ann.seed}): "
            f"progress {ann.effective_progress():.0f}% (sim {ann.progress:.0f}%), success {'yes' if ann.success else 'no'}"
        )
        self.instruction.value = ann.instruction
        self.paraphrases.value = "\n".join(ann.paraphrases)
        self.tags.value = ", ".join(ann.tags)
        rows = ["| # | frames | sub-instruction |", "|---|---|---|"]
        rows += [f"| {i} | {s.start}–{s.end} | {s.text} |" for i, s in enumerate(ann.segments)]
        self.segments.content = "\n".join(rows) if ann.segments else "_No segments yet._"

    # -- edits -----------------------------------------------------------------------------------

    def _editor(self):
        if self.target is None:
            from app.errors import AppError

            raise AppError("open an episode in the dataset browser first")
        return self.ctx.studio.annotations(self.target[0]), self.target[1]

    def _edit(self, method: str, *args) -> None:
        editor, ep = self._editor()
        ann = getattr(editor, method)(ep, *args)
        self._show(ann)
        self.on_changed()
        self.ctx.notify("Saved", f"{method.replace('_', ' ')}: written to meta/wall_annotations.json", seconds=3.0)

    def _save_text(self) -> None:
        editor, ep = self._editor()
        editor.set_instruction(ep, self.instruction.value)
        editor.set_paraphrases(ep, self.paraphrases.value.splitlines())
        ann = editor.set_tags(ep, self.tags.value.split(","))
        self._show(ann)
        self.on_changed()
        self.ctx.notify("Saved", "instruction, paraphrases and tags", seconds=3.0)

    def _snap(self, which: str) -> None:
        if which == "start":
            self.seg_start.value = self.current_frame
        else:
            self.seg_end.value = self.current_frame + 1  # the end is exclusive: include the current frame

    def _verdict(self) -> None:
        scored = {VERDICTS[0]: None, VERDICTS[1]: True, VERDICTS[2]: False}[self.verdict.value]
        self._edit("set_override", self.rubric_key.value, scored)

    def _success(self) -> None:
        value = {SUCCESS[0]: None, SUCCESS[1]: True, SUCCESS[2]: False}[self.success.value]
        self._edit("set_success", value)

    def _delete(self) -> None:
        if not self.confirm.value:
            self.ctx.notify("Not deleted", "tick 'I really want to delete it' first", color="yellow")
            return
        dataset, ep = self.target if self.target else (None, None)
        self._editor()  # raises when nothing is open
        left = self.ctx.studio.delete_episode(dataset, ep)
        self.confirm.value = False
        self.close()
        self.on_deleted()
        self.ctx.notify("Deleted", f"episode {ep} of {dataset!r}; {left} episodes left", color="yellow")
