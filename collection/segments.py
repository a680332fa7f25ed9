"""Step-level sub-instruction segments of an episode, derived from when its rubric steps scored.

Tasks list their step instructions in rubric order (``Instruction.steps[i]`` describes
``Task.steps[i]``). A scored step's segment runs from the previous scoring frame to its own; if the
episode ends unfinished, the first unscored step takes the remaining frames. Human annotators can
refine them later in ``meta/wall_annotations.json``.
"""

from __future__ import annotations

from collections.abc import Sequence

from collection.annotations import RubricMark, Segment


def segments_from_rubric(
    step_texts: Sequence[str], rubric_keys: Sequence[str], marks: Sequence[RubricMark], num_frames: int
) -> tuple[Segment, ...]:
    """Segments over frames ``[0, num_frames)``; empty when texts and rubric steps don't pair up."""
    if len(step_texts) != len(rubric_keys) or num_frames <= 0:
        return ()
    text = dict(zip(rubric_keys, step_texts, strict=True))
    segments, start = [], 0
    for mark in sorted(marks, key=lambda m: m.frame):
        end = min(max(mark.frame, start + 1), num_frames)
        if start < end and mark.key in text:
            segments.append(Segment(text[mark.key], start, end))
            start = end
    scored = {m.key for m in marks}
    remaining = [k for k in rubric_keys if k not in scored]
    if remaining and start < num_frames:
        segments.append(Segment(text[remaining[0]], start, num_frames))
    return tuple(segments)
