"""A websocket policy server in the openpi style: metadata on connect, then observation -> chunk.

Protocol (every message msgpack, arrays as :mod:`policy.serving.codec` extension types):

1. on connect the server sends ``policy.metadata``;
2. each client message is an observation (``images``, ``state``, ``instruction`` [, ``dof_mask``]),
   answered with ``{"actions": (H, 26) float32, "timing": {..., "server_ms"}}``; a message with
   ``{"type": "ask", "images", "question"}`` is answered with ``{"text", "timing"}``;
3. a request the policy cannot serve gets ``{"error": "..."}`` and the connection stays open.

Inference runs on a worker thread under a lock (one model, one request at a time), so the event
loop keeps accepting connections and pings while the model works.
"""

from __future__ import annotations

import asyncio
import threading
import time
import traceback
from typing import Any

from policy.errors import PolicyError
from policy.serving.codec import packb, unpackb


class PolicyServer:
    def __init__(self, policy, host: str = "127.0.0.1", port: int = 8000) -> None:
        self.policy = policy
        self.host, self.port = host, port
        self._lock = threading.Lock()
        self._server = None
        self.requests = 0
        self.errors = 0

    def _serve_one(self, request: Any) -> dict[str, Any]:
        if not isinstance(request, dict):
            raise PolicyError(f"a request must be a map, got {type(request).__name__}")
        with self._lock:
            if request.get("type") == "ask":
                return self.policy.answer(
                    request.get("images") or {},
                    str(request.get("question") or ""),
                    int(request.get("max_new_tokens", 64)),
                )
            obs = request.get("obs", request)
            out = self.policy.infer(obs)
        return {"actions": out["actions"], "timing": dict(out["timing"])}

    async def _handler(self, websocket) -> None:
        from websockets.exceptions import ConnectionClosed

        await websocket.send(packb(self.policy.metadata))
        try:
            async for message in websocket:
                t0 = time.perf_counter()
                self.requests += 1
                try:
                    if isinstance(message, str):
                        raise PolicyError("send binary msgpack frames, not text")
                    reply = await asyncio.to_thread(self._serve_one, unpackb(message))
                    reply.setdefault("timing", {})["server_ms"] = 1e3 * (time.perf_counter() - t0)
                except PolicyError as exc:
                    self.errors += 1
                    reply = {"error": str(exc)}
                except Exception as exc:  # noqa: BLE001 - the server stays up whatever one request does
                    self.errors += 1
                    traceback.print_exc()
                    reply = {"error": f"{type(exc).__name__}: {exc}"}
                await websocket.send(packb(reply))
        except ConnectionClosed:
            pass

    async def serve(self, ready: threading.Event | None = None, stop: asyncio.Event | None = None) -> None:
        from websockets.asyncio.server import serve

        async with serve(self._handler, self.host, self.port, max_size=64 * 2**20, compression=None) as server:
            self._server = server
            self.port = server.sockets[0].getsockname()[1]  # port 0 = any free port
            if ready is not None:
                ready.set()
            if stop is None:
                await server.serve_forever()
            else:
                await stop.wait()

    def serve_forever(self) -> None:
        asyncio.run(self.serve())


class ServerThread:
    """Runs a :class:`PolicyServer` on a background thread (tests, the studio); ``port=0`` picks a free port."""

    def __init__(self, policy, host: str = "127.0.0.1", port: int = 0) -> None:
        self.server = PolicyServer(policy, host, port)
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread = threading.Thread(target=self._run, name="wall-policy-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(30.0):
            raise PolicyError("policy server did not start within 30 s")

    def _run(self) -> None:
        async def main() -> None:
            self._loop = asyncio.get_running_loop()
            self._stop = asyncio.Event()
            await self.server.serve(self._ready, self._stop)

        asyncio.run(main())

    @property
    def port(self) -> int:
        return self.server.port

    def close(self) -> None:
        if self._loop is not None and self._stop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10.0)
