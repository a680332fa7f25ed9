"""Grounding markup for multimodal answers."""

from __future__ import annotations

import pytest

from policy.errors import PolicyError
from policy.grounding import Grounding, format_box, format_point, parse_groundings


def test_format_and_parse_round_trip():
    text = f"The cube is at {format_point(10.4, 20.6)} inside {format_box(1, 2, 30, 40)}."
    assert text == "The cube is at <point>[10,21]</point> inside <box>[1,2,30,40]</box>."
    assert parse_groundings(text) == [Grounding("point", (10, 21)), Grounding("box", (1, 2, 30, 40))]
    assert parse_groundings("no markup") == []


def test_malformed_markup_is_rejected():
    with pytest.raises(PolicyError, match="expected 4"):
        parse_groundings("<box>[1,2,3]</box>")
