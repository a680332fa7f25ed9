"""Ask: a question about the current camera views, answered by the model's text pathway.

The answer comes from a :class:`~app.policy_worker.PolicyWorker` (separate process, KV-cached
greedy decoding), so the page stays live while the model thinks; ``<point>``/``<box>`` answers
are drawn on the camera image with cv2 (:mod:`app.ask`).
"""

from __future__ import annotations

import numpy as np

from app.errors import AppError
from app.panels.common import PanelContext
from app.panels.rollouts import NONE, checkpoint_choices, resolve_choice


class AskPanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        gui = ctx.client.gui
        studio = ctx.studio
        choices = checkpoint_choices(studio.data_dir) or [NONE]
        self.checkpoint = gui.add_dropdown("Checkpoint", choices, initial_value=choices[0])
        cams = list(studio.env.robot.cameras)
        self.camera = gui.add_dropdown("Camera", cams, initial_value=cams[0])
        self.question = gui.add_text("Question", initial_value="Where is the red block?")
        self.ask = gui.add_button("Ask", icon="message-question")
        self.answer = gui.add_markdown("")
        self.image = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="answer", format="jpeg", visible=False)
        self._worker = None
        self._worker_ckpt = None
        self._pending: tuple[int, dict] | None = None
        self.ask.on_click(ctx.guard(self._ask))

    def _ensure_worker(self, path) -> None:
        from app.policy_worker import PolicyWorker

        if self._worker is not None and self._worker_ckpt == path and self._worker.alive:
            return
        if self._worker is not None:
            self._worker.close()
        self.answer.content = "loading the model …"
        self._worker = PolicyWorker(path)
        self._worker.start()
        self._worker_ckpt = path

    def _ask(self, _) -> None:
        studio = self.ctx.studio
        question = self.question.value.strip()
        if not question:
            raise AppError("type a question first")
        path = resolve_choice(studio.data_dir, self.checkpoint.value)
        with studio.loop.exclusive():
            images = {self.camera.value: studio.env.render(self.camera.value)}
        self._ensure_worker(path)
        self._pending = (self._worker.ask(images, question), images)
        self.answer.content = "thinking …"

    def refresh(self, snap) -> None:
        if self._pending is None or self._worker is None:
            return
        msg = self._worker.poll()
        if msg is None:
            if not self._worker.alive:
                self.answer.content = f"the model worker stopped: {self._worker.exit_reason}"
                self._pending = None
            return
        rid, images = self._pending
        if msg.get("id") != rid:
            return
        self._pending = None
        if msg["type"] == "error":
            self.answer.content = f"error: {msg['message']}"
            return
        from app.ask import annotate_answer
        from policy.config import WallOSSConfig
        from policy.inference.checkpoint_dir import resolve_checkpoint
        from policy.model.checkpoint import read_config

        config: WallOSSConfig = read_config(resolve_checkpoint(self._worker_ckpt).model_dir)
        result = annotate_answer(msg["text"], images, config)
        text = result["text"] or "(empty answer)"
        extra = f"  \n_{result['grounding_error']}_" if result["grounding_error"] else ""
        self.answer.content = f"**Answer** ({msg['timing']['generate_ms']:.0f} ms): {text}{extra}"
        if result["image"] is not None:
            self.image.image = result["image"]
            self.image.visible = True
        else:
            self.image.visible = False

    def close(self) -> None:
        if self._worker is not None:
            self._worker.close()
