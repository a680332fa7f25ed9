"""Grounding answer markup: ``<box>[x1,y1,x2,y2]</box>`` and ``<point>[x,y]</point>`` in pixel units."""

from __future__ import annotations

import re
from dataclasses import dataclass

from policy.errors import PolicyError

_MARKUP = re.compile(r"<(box|point)>\s*\[([^\]]*)\]\s*</\1>")
_ARITY = {"box": 4, "point": 2}


@dataclass(frozen=True)
class Grounding:
    kind: str  # "box" or "point"
    coords: tuple[int, ...]  # (x1, y1, x2, y2) or (x, y)


def format_box(x1: float, y1: float, x2: float, y2: float) -> str:
    return f"<box>[{round(x1)},{round(y1)},{round(x2)},{round(y2)}]</box>"


def format_point(x: float, y: float) -> str:
    return f"<point>[{round(x)},{round(y)}]</point>"


def parse_groundings(text: str) -> list[Grounding]:
    """Every well-formed box/point in a generated answer; malformed ones raise PolicyError."""
    found = []
    for kind, body in _MARKUP.findall(text):
        parts = [p.strip() for p in body.split(",")]
        if len(parts) != _ARITY[kind] or not all(re.fullmatch(r"-?\d+(\.\d+)?", p) for p in parts):
            raise PolicyError(f"malformed <{kind}> in answer: [{body}] (expected {_ARITY[kind]} numbers)")
        found.append(Grounding(kind, tuple(round(float(p)) for p in parts)))
    return found
