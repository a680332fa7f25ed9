"""The policy worker: a separate process that loads a checkpoint and answers observations with chunks.

The control loop never waits on it: :meth:`PolicyWorker.submit` queues an observation and returns at
once, :meth:`PolicyWorker.poll` hands back whatever answer has arrived. The process is started with
the ``spawn`` method (forking a process that runs viser / torch threads is unsafe) and talks over two
``multiprocessing`` queues; a failed request gets an error reply and the worker keeps serving.
:class:`ThreadPolicy` offers the same interface around an in-process :class:`Policy` on a thread
(headless evaluation, where each episode already runs in its own process).
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import queue
import threading
import time
import traceback
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

from app.errors import AppError

START_TIMEOUT_S = 180.0


def _reply_error(responses, rid, exc: BaseException) -> None:
    from app.errors import user_errors

    expected = isinstance(exc, user_errors())
    responses.put(
        {
            "type": "error",
            "id": rid,
            "message": str(exc) if expected else f"{type(exc).__name__}: {exc}",
            "traceback": None if expected else traceback.format_exc(),
        }
    )


def _handle(policy, req: dict) -> dict:
    if req["type"] == "infer":
        out = policy.infer(req["obs"])
        return {"type": "result", "id": req["id"], "actions": out["actions"], "timing": out["timing"]}
    if req["type"] == "ask":
        out = policy.answer(req["images"], req["question"], int(req.get("max_new_tokens", 64)))
        return {"type": "answer", "id": req["id"], "text": out["text"], "timing": out["timing"]}
    raise AppError(f"unknown request type {req['type']!r}; valid: infer, ask")


def worker_main(checkpoint: str, config: dict, requests, responses, threads: int) -> None:
    """The worker process: load, announce metadata, then answer until a ``None`` request."""
    from sim.env_defaults import configure_environment

    configure_environment()  # a spawned process: an entry point of its own
    import torch

    from policy.inference import InferenceConfig, load_policy

    torch.set_num_threads(max(1, threads))
    try:
        policy = load_policy(checkpoint, InferenceConfig(**config))
    except Exception as exc:  # noqa: BLE001 - reported to the parent, which shows it
        _reply_error(responses, None, exc)
        return
    responses.put({"type": "ready", "metadata": policy.metadata})
    while True:
        req = requests.get()
        if req is None:
            return
        try:
            responses.put(_handle(policy, req))
        except Exception as exc:  # noqa: BLE001 - a bad request must not end the worker
            _reply_error(responses, req.get("id") if isinstance(req, dict) else None, exc)


class _Requests:
    """Request ids and the two queues both policy sources talk through (``requests`` / ``responses``)."""

    requests: Any
    responses: Any
    _ids: Iterator[int]

    def submit(self, obs: dict) -> int:
        rid = next(self._ids)
        self.requests.put({"type": "infer", "id": rid, "obs": obs})
        return rid

    def ask(self, images: dict, question: str, max_new_tokens: int = 64) -> int:
        rid = next(self._ids)
        self.requests.put(
            {"type": "ask", "id": rid, "images": images, "question": question, "max_new_tokens": max_new_tokens}
        )
        return rid

    def poll(self, timeout: float = 0.0) -> dict | None:
        """The next reply (``type`` result / answer / error), or None if none arrived within ``timeout``."""
        try:
            return self.responses.get(timeout=timeout) if timeout > 0 else self.responses.get_nowait()
        except queue.Empty:
            return None


class PolicyWorker(_Requests):
    """Client side of the worker process."""

    def __init__(self, checkpoint: str | Path, config=None, threads: int = 1) -> None:
        from policy.inference import InferenceConfig

        self.checkpoint = str(checkpoint)
        self.config = config or InferenceConfig()
        self.threads = threads
        ctx = mp.get_context("spawn")
        self.requests, self.responses = ctx.Queue(), ctx.Queue()
        self.process = ctx.Process(
            target=worker_main,
            name="wall-policy",
            args=(self.checkpoint, asdict(self.config), self.requests, self.responses, threads),
            daemon=True,
        )
        self._ids = itertools.count(1)
        self.metadata: dict[str, Any] | None = None

    def start(self, timeout: float = START_TIMEOUT_S) -> dict[str, Any]:
        """Start the process and wait until the checkpoint is loaded; returns the policy metadata."""
        self.process.start()
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                msg = self.responses.get(timeout=0.2)
            except queue.Empty:
                if not self.process.is_alive():
                    raise AppError(f"policy worker exited while loading (exit code {self.process.exitcode})") from None
                continue
            if msg["type"] == "ready":
                self.metadata = msg["metadata"]
                return self.metadata
            self.close()
            raise AppError(f"policy worker could not load {self.checkpoint}: {msg['message']}")
        self.close()
        raise AppError(f"policy worker did not load {self.checkpoint} within {timeout:.0f} s")

    # -- requests --------------------------------------------------------------------------------

    @property
    def alive(self) -> bool:
        return self.process.is_alive()

    @property
    def exit_reason(self) -> str:
        return f"policy worker process exited (exit code {self.process.exitcode})"

    def kill(self) -> None:
        if self.process.is_alive():
            self.process.kill()
            self.process.join(5.0)

    def close(self) -> None:
        if self.process.is_alive():
            try:
                self.requests.put(None)
            except (OSError, ValueError):
                pass
            self.process.join(3.0)
        self.kill()


class ThreadPolicy(_Requests):
    """The :class:`PolicyWorker` interface around an in-process policy answered on one thread.

    ``policy`` is a :class:`policy.inference.Policy` or a :class:`policy.serving.PolicyClient`
    (a remote ``wall-studio serve-policy``): both have ``metadata``, ``infer`` and ``answer``.
    A remote connection that breaks ends the thread, which a rollout reports as a dead worker.
    """

    def __init__(self, policy) -> None:
        self.policy = policy
        self.metadata = policy.metadata
        self.requests: queue.Queue = queue.Queue()
        self.responses: queue.Queue = queue.Queue()
        self._ids = itertools.count(1)
        self._reason = "policy thread stopped"
        self._thread = threading.Thread(target=self._run, name="wall-policy", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            req = self.requests.get()
            if req is None:
                return
            try:
                self.responses.put(_handle(self.policy, req))
            except (ConnectionError, OSError) as exc:  # a remote policy went away: this worker is dead
                self._reason = f"policy connection lost: {exc}"
                return
            except Exception as exc:  # noqa: BLE001
                _reply_error(self.responses, req.get("id"), exc)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    @property
    def exit_reason(self) -> str:
        return self._reason

    def close(self) -> None:
        self.requests.put(None)
        self._thread.join(5.0)
