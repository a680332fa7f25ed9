"""Ask the model about camera images: its text pathway (KV-cached greedy decoding) and grounding overlays.

Grounding answers (``<point>[x,y]</point>``, ``<box>[x1,y1,x2,y2]</box>``) are in the pixel units of
the image as the model saw it (resized by the sequence builder, then Qwen's ``smart_resize``: see
:func:`policy.data.bridge.model_image_size`, the same transform the bridge questions were made
with); they are scaled back to the camera image before drawing. With several images the answer is
drawn on the first one, the view the question is about.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np

from app.errors import AppError

POINT_COLOR, BOX_COLOR = (255, 60, 60), (60, 220, 60)  # RGB


def draw_groundings(image: np.ndarray, groundings, model_size: tuple[int, int]) -> np.ndarray:
    """A copy of ``image`` (H, W, 3) uint8 with each point / box drawn; ``model_size`` = (h, w) the model saw."""
    out = np.ascontiguousarray(image).copy()
    h, w = out.shape[:2]
    sx, sy = w / model_size[1], h / model_size[0]
    thick = max(1, round(min(h, w) / 160))
    for g in groundings:
        c = g.coords
        if g.kind == "point":
            cv2.circle(out, (round(c[0] * sx), round(c[1] * sy)), 3 * thick, POINT_COLOR, -1, cv2.LINE_AA)
        else:
            cv2.rectangle(
                out,
                (round(c[0] * sx), round(c[1] * sy)),
                (round(c[2] * sx), round(c[3] * sy)),
                BOX_COLOR,
                thick,
                cv2.LINE_AA,
            )
    return out


def annotate_answer(text: str, images: dict[str, np.ndarray], config) -> dict[str, Any]:
    """Parse the answer's groundings and draw them on the first image."""
    from policy.data.bridge import model_image_size
    from policy.errors import PolicyError
    from policy.grounding import parse_groundings

    try:
        groundings = parse_groundings(text)
        error = None
    except PolicyError as exc:  # the model wrote malformed markup: show the text, say why nothing is drawn
        groundings, error = [], str(exc)
    name, first = next(iter(images.items()))
    size = model_image_size(first.shape[0], first.shape[1], config)
    drawn = draw_groundings(first, groundings, size) if groundings else None
    return {
        "text": text,
        "groundings": [{"kind": g.kind, "coords": list(g.coords)} for g in groundings],
        "camera": name,
        "image": drawn,
        "grounding_error": error,
    }


def read_image(path: str | Path) -> np.ndarray:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise AppError(f"cannot read image {path} (missing or not an image file)")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def ask_files(
    checkpoint: str, image_paths: list[str], question: str, max_new_tokens: int = 64, out_dir: str | None = None
) -> dict[str, Any]:
    """``wall-studio ask``: images named by their file stems, the answer, and the annotated image if any."""
    from policy.inference import load_policy

    if not image_paths:
        raise AppError("give at least one --image")
    images: dict[str, np.ndarray] = {}
    for p in image_paths:
        name = Path(p).stem
        if name in images:
            raise AppError(f"two images are named {name!r}; give distinct file names")
        images[name] = read_image(p)
    policy = load_policy(checkpoint)
    reply = policy.answer(images, question, max_new_tokens)
    result = annotate_answer(reply["text"], images, policy.model.config)
    result["timing"] = reply["timing"]
    if result["image"] is not None and out_dir:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        path = out / f"{result['camera']}_answer.png"
        cv2.imwrite(str(path), cv2.cvtColor(result["image"], cv2.COLOR_RGB2BGR))
        result["written"] = str(path)
    result.pop("image")
    return result
