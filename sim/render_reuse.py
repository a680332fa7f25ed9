"""Keep a renderer across a rebuilt scene whose render assets did not change.

A new layout recompiles the model (fixed bodies move), and ``mujoco.Renderer`` is bound to one
model: a new one uploads every mesh and texture again, 0.3-0.6 s on a CPU. A render worker that
saves episode after episode pays that per episode and per worker, which at 64² costs more than
drawing a short episode. The render context (``MjrContext``) holds only what the model's meshes,
textures, height fields, materials, plane geoms and visual settings put in it; when those are the
same, it draws the new model exactly as a fresh context would (tested pixel for pixel). The
``MjvScene`` is kept too: it is sized by the renderer's ``maxgeom`` and, beyond that, only by the
model's skins and flexes, which a model that gets a digest has none of. Making a new one took
~37 ms that held the GIL (the studio's camera feed rebinds at every new layout, and the control
thread waited behind it).
"""

from __future__ import annotations

import hashlib

import mujoco
import numpy as np

_ASSET_PREFIXES = ("mesh_", "tex_", "hfield_", "mat_")


def render_digest(model: mujoco.MjModel) -> bytes | None:
    """A digest of everything a render context copies from ``model``; None: never reuse (skins and
    flexes are uploaded per model in ways this does not check)."""
    if model.nskin or model.nflex:
        return None
    h = hashlib.blake2b(digest_size=16)
    for name in _asset_names(model):
        h.update(name.encode())
        # The array's own buffer: hashing it releases the GIL, where tobytes() copied megabytes of
        # meshes holding it (a studio thread that shares the GIL with the control loop digests).
        h.update(np.ascontiguousarray(getattr(model, name)).data)
    planes = model.geom_type == mujoco.mjtGeom.mjGEOM_PLANE  # each plane geom gets its own display list
    for arr in (model.geom_size[planes], model.geom_matid[planes], model.geom_dataid[planes]):
        h.update(np.ascontiguousarray(arr).tobytes())
    for group in ("global_", "quality", "headlight", "map", "scale", "rgba"):
        struct = getattr(model.vis, group)
        for name in sorted(n for n in dir(struct) if not n.startswith("_")):
            h.update(f"{group}.{name}".encode())
            h.update(np.asarray(getattr(struct, name)).tobytes())
    h.update(np.asarray([model.stat.extent, *model.stat.center]).tobytes())  # fog and shadow ranges
    return h.digest()


_names: tuple[str, ...] | None = None


def _asset_names(model: mujoco.MjModel) -> tuple[str, ...]:
    global _names
    if _names is None:  # every MjModel has the same attributes; dir() of one costs ~1 ms
        _names = tuple(sorted(n for n in dir(model) if n.startswith(_ASSET_PREFIXES)))
    return _names


def rebind(renderer: mujoco.Renderer, model: mujoco.MjModel) -> None:
    """Point ``renderer`` at ``model`` (same ``render_digest``), keeping its GL and render contexts."""
    # mujoco.Renderer has no public way to change its model; this attribute and its scene are all
    # that update_scene and render read from it.
    if model.nskin or model.nflex:  # render_digest gives such a model none: never rebound
        raise ValueError("a model with skins or flexes needs a new renderer")
    renderer._model = model
