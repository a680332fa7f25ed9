"""The root exception of the ``collection`` package."""

from __future__ import annotations


class CollectionError(Exception):
    """Anything that goes wrong while recording, resuming or annotating a dataset."""
