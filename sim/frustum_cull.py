"""Leave out of a frame what its camera cannot see.

MuJoCo's renderer sends every geom of the scene to OpenGL, whatever the camera looks at, and draws the
skybox even when the floor fills the view. On a software rasteriser (llvmpipe, the only GL on a
machine without a GPU) a geom costs its vertices whether or not one of them lands in the image: the
ALOHA arms' 60k mesh faces are ~5 ms of the ~13 ms a 224² camera takes, and a wrist camera sees little
of the other arm. A hidden skybox still costs ~0.5 ms of depth tests. Both are left out where that
draws exactly the same pixels (tested pixel for pixel):

- a geom whose bounding sphere lies wholly outside the view frustum puts no fragment in the image;
- the skybox shows nowhere when every ray of the view meets one opaque plane (the floor) inside its
  extent, between the near and far clip planes, from its front side.

Neither is safe when what lies off-screen can still show up another way, as a shadow (a light that
casts one) or in a reflection (a reflective material): such scenes are drawn whole.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import mujoco
import numpy as np

_SKIP = int(mujoco.mjtGeom.mjGEOM_NONE)  # mjr_render draws nothing for a geom of this type
_PLANE = int(mujoco.mjtGeom.mjGEOM_PLANE)
_MODEL_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)  # plain ints: comparing to the enums costs ~2 µs a geom
_SKYBOX = mujoco.mjtRndFlag.mjRND_SKYBOX
# Bounding spheres are float32 in the scene: pad them so rounding never hides a geom that grazes the view.
_PAD_REL, _PAD_ABS = 1e-3, 1e-4


@contextlib.contextmanager
def culled(scene: mujoco.MjvScene, aspect: float) -> Iterator[int]:
    """Within the block, ``scene`` (as ``mjv_updateScene`` left it) leaves out what its camera cannot
    see; ``aspect`` is the viewport's width / height. Yields how many geoms were left out. The skybox
    flag is put back on exit (``mjv_updateScene`` refills the geoms but never touches the flags)."""
    sky = scene.flags[_SKYBOX]
    try:
        yield cull_offscreen(scene, aspect)
    finally:
        scene.flags[_SKYBOX] = sky


def cull_offscreen(scene: mujoco.MjvScene, aspect: float) -> int:
    """Mark the geoms of ``scene`` outside the camera's frustum so that ``mjr_render`` skips them, and
    turn the skybox off when the floor hides it. Returns how many geoms were left out (0 for a scene
    that must be drawn whole). Prefer :func:`culled`, which restores the skybox flag."""
    if not _cullable(scene):
        return 0
    view = _View.of(scene, aspect)
    if scene.flags[_SKYBOX] and _sky_hidden(scene, view):
        scene.flags[_SKYBOX] = 0
    # Model geoms only (decorations have no bounding sphere); radius 0 is a plane, which is unbounded.
    geoms = [g for g in scene.geoms[: scene.ngeom] if g.objtype == _MODEL_GEOM and g.modelrbound > 0]
    if not geoms:
        return 0
    centers = np.array([g.pos for g in geoms], dtype=np.float64)  # (k, 3)
    radii = np.array([g.modelrbound for g in geoms], dtype=np.float64) * (1 + _PAD_REL) + _PAD_ABS  # (k,)
    outside = view.outside(centers, radii)  # (k,)
    for i in np.flatnonzero(outside):
        geoms[i].type = _SKIP
    return int(outside.sum())


def _cullable(scene: mujoco.MjvScene) -> bool:
    flags = scene.flags
    if scene.stereo or scene.enabletransform or scene.camera[0].orthographic:
        return False  # the tests below are written for one perspective view of the model as it is
    if flags[mujoco.mjtRndFlag.mjRND_SHADOW] and any(scene.lights[i].castshadow for i in range(scene.nlight)):
        return False
    if flags[mujoco.mjtRndFlag.mjRND_REFLECTION] and any(g.reflectance > 0 for g in scene.geoms[: scene.ngeom]):
        return False
    return True


@dataclass(frozen=True)
class _View:
    """The frustum ``mjr_render`` sets up (its ``setView``): the eyes' average camera, as wide as the viewport."""

    pos: np.ndarray  # (3,) the eye
    axes: np.ndarray  # (3, 3) rows: right, up, forward
    near: float
    far: float
    left: float  # the image's edges on the near plane, in camera coordinates
    right: float
    bottom: float
    top: float

    @classmethod
    def of(cls, scene: mujoco.MjvScene, aspect: float) -> _View:
        cam = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])  # mono views draw the eyes' average
        f = np.asarray(cam.forward, np.float64)
        u = np.asarray(cam.up, np.float64)
        r = np.array([f[1] * u[2] - f[2] * u[1], f[2] * u[0] - f[0] * u[2], f[0] * u[1] - f[1] * u[0]])  # f x u
        half = cam.frustum_width or 0.5 * aspect * (cam.frustum_top - cam.frustum_bottom)
        return cls(
            np.asarray(cam.pos, np.float64),
            np.array([r, u, f]),  # np.stack costs ~4x as much, on every camera's every frame
            cam.frustum_near,
            cam.frustum_far,
            cam.frustum_center - half,
            cam.frustum_center + half,
            cam.frustum_bottom,
            cam.frustum_top,
        )

    def outside(self, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
        """(k,) bool: spheres wholly outside the frustum."""
        x, y, z = self.axes @ (centers - self.pos).T  # camera coordinates, z along the view
        n = self.near
        # Each side plane passes through the eye; (a, b) is its inward normal in the (x or y, z) plane.
        sides = ((x, n, -self.left), (x, -n, self.right), (y, n, -self.bottom), (y, -n, self.top))
        out = (z < n - radii) | (z > self.far + radii)
        for coord, a, b in sides:
            out |= (a * coord + b * z) / np.hypot(a, b) < -radii
        return out

    def corner_rays(self) -> np.ndarray:
        """(4, 3) world directions through the image's corners, each reaching the near plane at depth 1 x near."""
        xy = [(x, y) for x in (self.left, self.right) for y in (self.bottom, self.top)]
        return np.array([[x, y, self.near] for x, y in xy]) @ self.axes


def _sky_hidden(scene: mujoco.MjvScene, view: _View) -> bool:
    """Whether one opaque, bounded plane fills the whole view. The view's rays through the image's
    corners span the others; a plane meets them in the (convex) projection of the image, so the
    corners' hits inside the plane's rectangle put every hit there, and their depths (1/depth is
    affine across the image) bound every ray's."""
    rays = view.corner_rays()  # (4, 3)
    for g in scene.geoms[: scene.ngeom]:
        if g.type != _PLANE or g.transparent or g.rgba[3] < 1 or min(g.size[0], g.size[1]) <= 0:
            continue
        axes = np.asarray(g.mat, np.float64).reshape(3, 3).T  # rows: the plane's x, y and normal
        to_eye = view.pos - np.asarray(g.pos, np.float64)
        facing = rays @ axes[2]  # (4,) < 0: the ray runs into the plane's front
        if axes[2] @ to_eye <= 0 or (facing >= 0).any():
            continue
        t = -(axes[2] @ to_eye) / facing  # (4,) the hits, in units of each ray (depth = t x near)
        if (t < 1).any() or (t * view.near > view.far).any():
            continue  # some corner meets it before the near plane or past the far one
        hits = to_eye + t[:, None] * rays  # (4, 3) from the plane's centre
        if (np.abs(hits @ axes[0]) <= g.size[0]).all() and (np.abs(hits @ axes[1]) <= g.size[1]).all():
            return True
    return False
