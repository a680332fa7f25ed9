"""PolicyClient: the synchronous client of :class:`policy.serving.server.PolicyServer`."""

from __future__ import annotations

from typing import Any

from policy.errors import PolicyError
from policy.serving.codec import packb, unpackb


class PolicyClient:
    def __init__(self, host: str = "127.0.0.1", port: int = 8000, timeout: float = 30.0) -> None:
        from websockets.sync.client import connect

        self.uri = f"ws://{host}:{port}"
        try:
            self._ws = connect(self.uri, max_size=64 * 2**20, compression=None, open_timeout=timeout)
        except OSError as exc:
            raise PolicyError(f"cannot connect to the policy server at {self.uri}: {exc}") from exc
        self.timeout = timeout
        self.metadata: dict[str, Any] = unpackb(self._ws.recv(timeout=timeout))

    def _call(self, request: Any) -> dict[str, Any]:
        from websockets.exceptions import ConnectionClosed

        try:
            self._ws.send(packb(request))
            reply = unpackb(self._ws.recv(timeout=self.timeout))
        except ConnectionClosed as exc:  # callers see one builtin type for "the server is gone"
            raise ConnectionError(f"policy server {self.uri} closed the connection ({exc})") from exc
        if "error" in reply:
            raise PolicyError(f"policy server: {reply['error']}")
        return reply

    def infer(self, obs: dict[str, Any]) -> dict[str, Any]:
        """-> ``{"actions": (H, 26), "timing": {...}}``."""
        return self._call(obs)

    def answer(self, images: dict, question: str, max_new_tokens: int = 64) -> dict[str, Any]:
        return self._call({"type": "ask", "images": images, "question": question, "max_new_tokens": max_new_tokens})

    def send_raw(self, data: bytes | str) -> dict[str, Any]:
        """Send bytes as they are and return the decoded reply (protocol tests)."""
        self._ws.send(data)
        return unpackb(self._ws.recv(timeout=self.timeout))

    def close(self) -> None:
        self._ws.close()

    def __enter__(self) -> PolicyClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
