"""Serving a Policy over websockets + msgpack (openpi style), and its client."""

from policy.serving.client import PolicyClient
from policy.serving.codec import packb, unpackb
from policy.serving.server import PolicyServer, ServerThread

__all__ = ["PolicyClient", "PolicyServer", "ServerThread", "packb", "unpackb"]
