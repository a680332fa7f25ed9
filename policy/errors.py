"""The one root exception of the policy package."""

from __future__ import annotations


class PolicyError(Exception):
    """Any user-facing error raised by ``policy`` (bad config, bad input, bad checkpoint)."""
