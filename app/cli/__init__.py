"""The ``wall-studio`` command line: every command's parser and handler (``cmd_*``), by concern.

- :mod:`app.cli.main`: the entry point (:func:`main`, :func:`build_parser`) and ``tasks``, ``demos``,
  ``model-info``, ``serve``;
- :mod:`app.cli.jobs`: ``train``, ``jobs``;
- :mod:`app.cli.rollouts`: ``eval``, ``offline-error``, ``ask``, ``serve-policy``.

``wall-studio`` is ``app.cli:main`` (pyproject's console script); ``python -m app.cli`` runs the same.
"""

from app.cli.main import build_parser, main

__all__ = ["build_parser", "main"]
