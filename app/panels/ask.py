"""Ask: a question about the current camera views, answered by the model's text pathway.

The answer comes from a :class:`~app.rollouts.policy_worker.PolicyWorker` (separate process, KV-cached
greedy decoding), so the page stays live while the model thinks; ``<point>``/``<box>`` answers
are drawn on the camera image with cv2 (:mod:`app.rollouts.ask`). The camera image comes from the studio's
camera feed (:meth:`Studio.render_cameras`), never from the live env: rendering the live env on a
GUI thread would tie a GL context to that thread and break the next reset, recording's Stop included.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from app.errors import AppError
from app.panels.common import PanelContext, user_message
from app.panels.rollouts import NONE, checkpoint_choices, resolve_choice


class AskPanel:
    def __init__(self, ctx: PanelContext) -> None:
        self.ctx = ctx
        gui = ctx.client.gui
        studio = ctx.studio
        choices = checkpoint_choices(studio.data_dir) or [NONE]
        self.checkpoint = gui.add_dropdown("Checkpoint", choices, initial_value=choices[0])
        self.refresh_list = gui.add_button("Refresh checkpoints", icon="refresh")
        cams = list(studio.env.robot.cameras)
        self.camera = gui.add_dropdown("Camera", cams, initial_value=cams[0])
        self.question = gui.add_text("Question", initial_value="Where is the red block?")
        self.ask = gui.add_button("Ask", icon="message-question")
        self.answer = gui.add_markdown(
            "_Ask about what a camera sees now; the first question loads the model (this takes a while)._"
        )
        self.image = gui.add_image(np.zeros((8, 8, 3), np.uint8), label="answer", format="jpeg", visible=False)
        self._worker = None
        self._worker_ckpt = None
        self._loading_since: float | None = None  # a worker is being started (off the GUI thread)
        self._asked_at = 0.0
        self._pending: tuple[int, dict] | None = None
        self._closed = False
        self.ask.on_click(ctx.guard(self._ask))
        self.refresh_list.on_click(ctx.guard(self._refresh_choices))

    def _refresh_choices(self, _=None) -> None:
        choices = checkpoint_choices(self.ctx.studio.data_dir) or [NONE]
        self.checkpoint.options = choices
        if self.checkpoint.value not in choices:
            self.checkpoint.value = choices[0]

    @property
    def busy(self) -> bool:
        return self._loading_since is not None or self._pending is not None

    def _ask(self, _) -> None:
        studio = self.ctx.studio
        question = self.question.value.strip()
        if not question:
            raise AppError("type a question first")
        if self.busy:
            raise AppError("the previous question is still being answered; wait for it")
        path = resolve_choice(studio.data_dir, self.checkpoint.value)
        images = studio.render_cameras((self.camera.value,))
        worker = self._worker
        if worker is not None and self._worker_ckpt == path and worker.alive:
            self._submit(worker, images, question)
            return
        # Loading takes seconds to minutes: start the worker on a thread and say so meanwhile.
        self._loading_since = time.monotonic()
        self.answer.content = f"Loading the model from `{path.name}` …"
        threading.Thread(
            target=self._load_then_ask, args=(path, images, question), name="wall-ask-load", daemon=True
        ).start()

    def _load_then_ask(self, path, images: dict, question: str) -> None:
        from app.rollouts import PolicyWorker

        old, self._worker = self._worker, None
        if old is not None:
            old.close()
        try:
            worker = PolicyWorker(path)
            worker.start()
        except Exception as exc:  # noqa: BLE001 - shown in the panel
            self._loading_since = None
            self.answer.content = f"Could not load the model: {user_message(exc)}"
            return
        if self._closed:  # the browser went away while it loaded
            worker.close()
            return
        self._worker, self._worker_ckpt = worker, path
        self._submit(worker, images, question)
        self._loading_since = None  # after the question is pending: never "idle" in between

    def _submit(self, worker, images: dict, question: str) -> None:
        self._pending = (worker.ask(images, question), images)
        self._asked_at = time.monotonic()
        self.answer.content = "Thinking …"

    def refresh(self, snap) -> None:
        if self._loading_since is not None:
            self.answer.content = (
                f"Loading the model ({time.monotonic() - self._loading_since:.0f} s; the first "
                "question starts a model process) …"
            )
            return
        if self._pending is None or self._worker is None:
            return
        msg = self._worker.poll()
        if msg is None:
            if not self._worker.alive:
                self.answer.content = f"The model process stopped: {self._worker.exit_reason}"
                self._pending = None
            else:
                self.answer.content = f"Thinking ({time.monotonic() - self._asked_at:.0f} s) …"
            return
        rid, images = self._pending
        if msg.get("id") != rid:
            return
        self._pending = None
        if msg["type"] == "error":
            self.answer.content = f"The model could not answer: {msg['message']}"
            return
        from app.rollouts import annotate_answer
        from policy.config import WallOSSConfig
        from policy.inference.checkpoint_files import resolve_checkpoint
        from policy.model.weights_io import read_config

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
        self._closed = True
        if self._worker is not None:
            self._worker.close()
