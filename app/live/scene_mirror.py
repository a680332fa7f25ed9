"""Mirror a MuJoCo model into a viser scene: geometry is sent once, then only moving bodies' poses.

Each body with visual geoms becomes one viser frame (``<root>/<body>``) whose children are its geoms,
placed at the geoms' body-local poses. Per tick only the frames of bodies that can move (a joint or a
mocap somewhere on their path to the world) are updated, so a tick costs a few dozen small pose
messages, not a mesh upload.
"""

from __future__ import annotations

import contextlib
import hashlib
import re
from dataclasses import dataclass
from typing import Any, Callable, ContextManager

import mujoco
import numpy as np

# MuJoCo's default viewer shows geom groups 0-2; higher groups conventionally hold collision hulls.
VISUAL_GROUPS = (0, 1, 2)
PLANE_HALF_EXTENT = 2.0  # metres; MuJoCo's infinite planes (size 0) become a finite slab
POSE_EPS = 1e-5  # skip resending poses that moved less than this (m or quaternion units)


@dataclass(frozen=True)
class GeomSpec:
    """One visual geom, everything needed to draw it; poses are body-local."""

    geom_id: int
    body_id: int
    type: int  # mujoco.mjtGeom
    size: np.ndarray  # (3,)
    rgba: np.ndarray  # (4,) in [0, 1]
    pos: np.ndarray  # (3,)
    quat: np.ndarray  # (4,) wxyz
    mesh_id: int


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]", "_", name) or "unnamed"


def body_name(model: mujoco.MjModel, body_id: int) -> str:
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body_id)
    return _safe(name) if name else f"body{body_id}"


def geom_rgba(model: mujoco.MjModel, geom_id: int) -> np.ndarray:
    """A geom's colour: its material's when it has one (as MuJoCo renders it), else its own rgba."""
    mat = int(model.geom_matid[geom_id])
    return np.array(model.mat_rgba[mat] if mat >= 0 else model.geom_rgba[geom_id], dtype=float)


def visual_geoms(model: mujoco.MjModel) -> list[GeomSpec]:
    out = []
    for g in range(model.ngeom):
        rgba = geom_rgba(model, g)
        if int(model.geom_group[g]) not in VISUAL_GROUPS or rgba[3] <= 0.0:
            continue
        out.append(
            GeomSpec(
                geom_id=g,
                body_id=int(model.geom_bodyid[g]),
                type=int(model.geom_type[g]),
                size=model.geom_size[g].copy(),
                rgba=rgba,
                pos=model.geom_pos[g].copy(),
                quat=model.geom_quat[g].copy(),
                mesh_id=int(model.geom_dataid[g]),
            )
        )
    return out


def moving_bodies(model: mujoco.MjModel) -> np.ndarray:
    """Boolean (nbody,) mask: bodies with a joint or mocap on their path to the world."""
    moving = np.zeros(model.nbody, dtype=bool)
    for b in range(1, model.nbody):  # parents always precede children in MuJoCo's body order
        own = model.body_jntnum[b] > 0 or model.body_mocapid[b] >= 0
        moving[b] = own or moving[model.body_parentid[b]]
    return moving


def geometry_key(model: mujoco.MjModel) -> bytes:
    """A digest of everything a mirror draws but body poses: each visual geom (its body, shape, size,
    colour, local pose, mesh) and which bodies move. A task's new seed often keeps it (only where
    things stand changes), and then the browser needs no mesh again (:meth:`SceneMirror.follow`)."""
    h = hashlib.blake2b(digest_size=16)
    for g in visual_geoms(model):
        h.update(body_name(model, g.body_id).encode())
        h.update(np.array([g.type], np.int64).data)
        for a in (g.size, g.rgba, g.pos, g.quat):
            h.update(np.ascontiguousarray(a, np.float64).data)
        if g.type == mujoco.mjtGeom.mjGEOM_MESH:
            for a in mesh_arrays(model, g.mesh_id):
                h.update(np.ascontiguousarray(a).data)
    h.update(moving_bodies(model).data)
    return h.digest()


def mesh_arrays(model: mujoco.MjModel, mesh_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 3) float32 and faces (F, 3) uint32 of a compiled mesh, in its geom's frame."""
    v0, nv = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    f0, nf = model.mesh_faceadr[mesh_id], model.mesh_facenum[mesh_id]
    verts = np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=np.float32)
    faces = np.asarray(model.mesh_face[f0 : f0 + nf], dtype=np.uint32)
    return verts, faces


def capsule_mesh(radius: float, half_length: float, segments: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """A z-axis capsule as (V, 3) vertices and (F, 3) faces: a latitude-longitude sphere split at its equator."""
    rings = segments // 2
    verts = []
    for i in range(rings + 1):
        theta = np.pi * i / rings  # 0 at the top pole
        z_off = half_length if i <= rings // 2 else -half_length
        for j in range(segments):
            phi = 2 * np.pi * j / segments
            verts.append(
                (
                    radius * np.sin(theta) * np.cos(phi),
                    radius * np.sin(theta) * np.sin(phi),
                    radius * np.cos(theta) + z_off,
                )
            )
    # Duplicate the equator ring so the cylinder section joins the two hemispheres.
    verts = np.array(verts, dtype=np.float32)
    eq = rings // 2
    ring = verts[eq * segments : (eq + 1) * segments].copy()
    ring[:, 2] -= 2 * half_length
    verts = np.concatenate([verts[: (eq + 1) * segments], ring, verts[(eq + 1) * segments :]])
    faces = []
    for i in range(rings + 1):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            c, d = a + segments, b + segments
            faces += [(a, c, b), (b, c, d)]
    return verts, np.array(faces, dtype=np.uint32)


def _add_geom(scene: Any, name: str, g: GeomSpec, model: mujoco.MjModel) -> Any:
    color = tuple(int(c) for c in np.clip(g.rgba[:3] * 255, 0, 255))
    common = dict(
        color=color,
        opacity=None if g.rgba[3] >= 1.0 else float(g.rgba[3]),
        position=tuple(g.pos),
        wxyz=tuple(g.quat),
    )
    t = mujoco.mjtGeom
    if g.type == t.mjGEOM_MESH and g.mesh_id >= 0:
        verts, faces = mesh_arrays(model, g.mesh_id)
        return scene.add_mesh_simple(name, verts, faces, **common)
    if g.type == t.mjGEOM_BOX:
        return scene.add_box(name, dimensions=tuple(2 * g.size), **common)
    if g.type == t.mjGEOM_SPHERE:
        return scene.add_icosphere(name, radius=float(g.size[0]), subdivisions=2, **common)
    if g.type == t.mjGEOM_ELLIPSOID:
        return scene.add_icosphere(name, radius=1.0, subdivisions=2, scale=tuple(g.size), **common)
    if g.type == t.mjGEOM_CYLINDER:
        return scene.add_cylinder(name, radius=float(g.size[0]), height=float(2 * g.size[1]), **common)
    if g.type == t.mjGEOM_CAPSULE:
        verts, faces = capsule_mesh(float(g.size[0]), float(g.size[1]))
        return scene.add_mesh_simple(name, verts, faces, **common)
    if g.type == t.mjGEOM_PLANE:
        hx = g.size[0] if g.size[0] > 0 else PLANE_HALF_EXTENT
        hy = g.size[1] if g.size[1] > 0 else PLANE_HALF_EXTENT
        # The slab's top face sits on the plane.
        common["position"] = tuple(g.pos + _rotate(g.quat, np.array([0.0, 0.0, -0.005])))
        return scene.add_box(name, dimensions=(2 * hx, 2 * hy, 0.01), **common)
    return None  # heightfields and SDFs are not mirrored


def _rotate(quat: np.ndarray, v: np.ndarray) -> np.ndarray:
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, v, quat)
    return out


class SceneMirror:
    """The visual geoms of ``model`` under ``root`` in a viser scene; :meth:`update` moves them.

    ``xpos`` (nbody, 3) / ``xquat`` (nbody, 4) give the initial body poses (static bodies keep them).
    """

    def __init__(
        self,
        scene: Any,
        model: mujoco.MjModel,
        xpos: np.ndarray,
        xquat: np.ndarray,
        root: str = "/sim",
        atomic: Callable[[], ContextManager[None]] | None = None,
    ) -> None:
        self.root = root
        self._atomic = atomic
        self.key = geometry_key(model)
        self._moving = moving_bodies(model)
        self.frames: dict[int, Any] = {}  # body id -> frame handle
        self._sent_pos: dict[int, np.ndarray] = {}
        self._sent_quat: dict[int, np.ndarray] = {}
        self.root_frame = scene.add_frame(root, show_axes=False)
        geoms = visual_geoms(model)
        for b in sorted({g.body_id for g in geoms}):
            self.frames[b] = scene.add_frame(
                f"{root}/{body_name(model, b)}",
                show_axes=False,
                position=tuple(xpos[b]),
                wxyz=tuple(xquat[b]),
            )
            self._sent_pos[b] = np.array(xpos[b], dtype=float)
            self._sent_quat[b] = np.array(xquat[b], dtype=float)
        self.geom_count = 0
        for g in geoms:
            name = f"{root}/{body_name(model, g.body_id)}/g{g.geom_id}"
            if _add_geom(scene, name, g, model) is not None:
                self.geom_count += 1
        self.moving_ids = np.array([b for b in self.frames if self._moving[b]], dtype=int)

    def update(self, xpos: np.ndarray, xquat: np.ndarray) -> int:
        """Send the poses of moving bodies that changed; ``xpos`` (nbody, 3), ``xquat`` (nbody, 4).

        Returns the number of frames updated.
        """
        ids = self.moving_ids
        if ids.size == 0:
            return 0
        changed = [
            b
            for b in ids
            if np.abs(xpos[b] - self._sent_pos[b]).max() > POSE_EPS
            or np.abs(xquat[b] - self._sent_quat[b]).max() > POSE_EPS
        ]
        if not changed:
            return 0
        ctx = self._atomic() if self._atomic is not None else contextlib.nullcontext()
        with ctx:
            for b in changed:
                frame = self.frames[b]
                frame.position = xpos[b]
                frame.wxyz = xquat[b]
                self._sent_pos[b] = xpos[b].copy()
                self._sent_quat[b] = xquat[b].copy()
        return len(changed)

    def follow(self, model: mujoco.MjModel, xpos: np.ndarray, xquat: np.ndarray) -> bool:
        """Show ``model``, a new layout of the same geometry (:func:`geometry_key`), by moving every
        body, static ones included: no geometry is sent again. False (nothing sent) if the geometry
        differs: build a new mirror then."""
        if geometry_key(model) != self.key:
            return False
        ctx = self._atomic() if self._atomic is not None else contextlib.nullcontext()
        with ctx:
            for b, frame in self.frames.items():
                if not (np.allclose(xpos[b], self._sent_pos[b]) and np.allclose(xquat[b], self._sent_quat[b])):
                    frame.position = xpos[b]
                    frame.wxyz = xquat[b]
                    self._sent_pos[b] = np.array(xpos[b], dtype=float)
                    self._sent_quat[b] = np.array(xquat[b], dtype=float)
        return True

    @property
    def visible(self) -> bool:
        return self.root_frame.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.root_frame.visible = value

    def remove(self) -> None:
        self.root_frame.remove()
