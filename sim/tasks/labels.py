"""Printed faces drawn at build time: number cards and barcodes as MjSpec textures + materials.

Images are drawn with OpenCV into RGB arrays, so no asset files are needed. A 2D texture on a box
geom covers each face with the whole image, image up along the geom's local +y and image right
along its local +x; a label is therefore a thin visual box on top of its prop, turned so that its
+y points where the reader's "up" is.
"""

from __future__ import annotations

import cv2
import mujoco
import numpy as np

from sim.errors import SimError

PAPER = (240, 240, 232)
INK = (20, 20, 20)


def number_image(number: int, width: int = 96, height: int = 128) -> np.ndarray:
    """(height, width, 3) uint8: ``number`` in black on white, underlined when it reads as another upside down."""
    if not 0 <= number <= 99:
        raise SimError(f"number cards show 0..99, got {number}")
    img = np.full((height, width, 3), PAPER, np.uint8)
    text = str(number)
    font, thick = cv2.FONT_HERSHEY_SIMPLEX, max(2, width // 16)
    # Largest scale that fits 80% of the card's width and 60% of its height.
    (w1, h1), _ = cv2.getTextSize(text, font, 1.0, thick)
    scale = min(0.8 * width / w1, 0.6 * height / h1)
    (tw, th), _ = cv2.getTextSize(text, font, scale, thick)
    org = ((width - tw) // 2, (height + th) // 2)
    cv2.putText(img, text, org, font, scale, INK, thick, cv2.LINE_AA)
    if _ambiguous_upside_down(number):
        y = org[1] + height // 12
        cv2.line(img, (org[0], y), (org[0] + tw, y), INK, thick)
    cv2.rectangle(img, (1, 1), (width - 2, height - 2), INK, 2)
    return img


def _ambiguous_upside_down(number: int) -> bool:
    turned = {"0": "0", "1": "1", "6": "9", "8": "8", "9": "6"}
    text = str(number)
    if not all(c in turned for c in text):
        return False
    flipped = "".join(turned[c] for c in reversed(text))
    return flipped != text


def barcode_image(seed: int, width: int = 128, height: int = 96) -> np.ndarray:
    """(height, width, 3) uint8: a black-and-white barcode (random bar widths from ``seed``) over digits."""
    rng = np.random.default_rng(seed)
    img = np.full((height, width, 3), PAPER, np.uint8)
    x, x_end = width // 10, width - width // 10
    bottom = int(height * 0.72)
    black = True
    while x < x_end:
        w = int(rng.integers(1, 5))
        if black:
            img[height // 8 : bottom, x : min(x + w, x_end)] = INK
        x += w
        black = not black
    digits = "".join(str(d) for d in rng.integers(0, 10, size=8))
    cv2.putText(
        img, digits, (width // 10, height - height // 12), cv2.FONT_HERSHEY_PLAIN, width / 140, INK, 1, cv2.LINE_AA
    )
    return img


def add_image_material(spec: mujoco.MjSpec, name: str, image: np.ndarray) -> str:
    """Add ``image`` (H, W, 3) uint8 as texture ``{name}_tex`` and material ``name``; returns the material name."""
    image = np.ascontiguousarray(image, dtype=np.uint8)
    if image.ndim != 3 or image.shape[2] != 3:
        raise SimError(f"label image {name!r} must be (H, W, 3) uint8, got shape {image.shape}")
    h, w, _ = image.shape
    tex = spec.add_texture(name=f"{name}_tex", type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3)
    tex.data = image.tobytes()
    mat = spec.add_material(name=name)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"{name}_tex"
    return name


def add_label(
    body: mujoco.MjsBody,
    name: str,
    material: str,
    center: np.ndarray | list[float],
    half: tuple[float, float],
    up_yaw: float = 0.0,
) -> mujoco.MjsGeom:
    """A visual-only printed face on ``body``: a thin textured box centred at ``center`` (body frame).

    ``half`` is the (half width, half height) of the printed area; ``up_yaw`` is the direction of the
    image's "up" in the body's x-y plane (from body +x), so a reader facing that way sees it upright.
    """
    # Image up is local +y: a yaw of (up_yaw - 90 deg) maps local +y onto body direction ``up_yaw``.
    yaw = up_yaw - np.pi / 2
    geom = body.add_geom(
        name=name,
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[half[0], half[1], 0.0004],
        pos=[float(c) for c in center],
        quat=[np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)],
        material=material,
    )
    # Visual only, and massless: the props carry explicit inertia.
    geom.contype = 0
    geom.conaffinity = 0
    geom.group = 1
    geom.mass = 0.0
    geom.density = 0.0
    return geom
