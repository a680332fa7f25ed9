"""MuJoCo flexes (ropes, towels) in a task scene: attaching a ``flexcomp``, reading its vertices, its contacts.

A flexcomp is an MJCF macro MjSpec cannot build directly, so :func:`attach_flexcomp` parses a small
MJCF holding one and attaches it under the prefix ``{name}/``: the flex is ``{name}/{name}`` and
each free vertex a body ``{name}/{name}_{k}`` on three slide joints.

MuJoCo 4 rods and shells with elasticity need the ``discrete`` (or explicit Euler) integrator,
while every scene here runs ``implicitfast`` for the arms' damped servos, so these flexes have no
elastic stiffness: inextensible edges (equality constraints) and contacts give them their shape,
as for a soft cord or a limp towel.

:class:`~sim.view.SimView`'s contact helpers look at geom pairs only; a flex contact has no geom on
its flex side, so :func:`touching` reads ``mjData.contact.flex`` instead.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim.errors import SimError
from sim.view import CONTACT_TOLERANCE

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

# condim 4 and the fingers' own (priority) friction let a pinch hold the flex; a soft solref keeps
# its vertex spheres from jittering on the table; stiff-ish edges keep it from stretching.
EDGE = '<edge equality="true" solref="0.005 1"/>'
CONTACT = (
    '<contact condim="4" friction="1 0.005 0.0001" solref="0.01 1" solimp="0.95 0.99 0.001 0.5 2" selfcollide="none"/>'
)


def attach_flexcomp(spec: mujoco.MjSpec, name: str, attributes: str) -> None:
    """Attach ``<flexcomp name=name type="direct" {attributes}>`` (with :data:`EDGE`, :data:`CONTACT`) to the world."""
    xml = f"""<mujoco><worldbody>
  <flexcomp name="{name}" type="direct" {attributes}>{EDGE}{CONTACT}</flexcomp>
</worldbody></mujoco>"""
    try:
        child = mujoco.MjSpec.from_string(xml)
    except ValueError as e:
        raise SimError(f"flex {name!r} is not a valid flexcomp: {e}") from e
    spec.attach(child, prefix=f"{name}/", frame=spec.worldbody.add_frame())


def numbers(values: np.ndarray) -> str:
    """Space-separated MJCF numbers."""
    return " ".join(f"{float(v):.5f}" for v in np.asarray(values).ravel())


def flex_id(view: "SimView", name: str) -> int:
    f = mujoco.mj_name2id(view.model, mujoco.mjtObj.mjOBJ_FLEX, f"{name}/{name}")
    if f < 0:
        raise SimError(f"no flex named {name!r} in this scene")
    return int(f)


def vertex_names(name: str, count: int) -> list[str]:
    return [f"{name}/{name}_{k}" for k in range(count)]


def vertices(view: "SimView", name: str) -> np.ndarray:
    """(k, 3) world positions of the flex's vertices."""
    f = flex_id(view, name)
    adr, num = view.model.flex_vertadr[f], view.model.flex_vertnum[f]
    return view.data.flexvert_xpos[adr : adr + num].copy()


def touching(view: "SimView", name: str, geoms: set[int]) -> bool:
    """Whether any of ``geoms`` (ids) touches the flex ``name``."""
    f = flex_id(view, name)
    con = view.data.contact
    n = view.data.ncon
    if n == 0:
        return False
    flex = con.flex[:n]  # (n, 2) flex id per side, -1 for a geom
    geom = con.geom[:n]  # (n, 2) geom id per side, -1 for a flex
    close = con.dist[:n] < CONTACT_TOLERANCE
    ours = np.isin(geom, list(geoms))
    hit = ((flex[:, 0] == f) & ours[:, 1]) | ((flex[:, 1] == f) & ours[:, 0])
    return bool(np.any(close & hit))


def gripped(view: "SimView", name: str, arm: str) -> bool:
    """Both fingers of ``arm`` touch the flex."""
    left, right = view.robot.arms[arm].finger_geoms
    return touching(view, name, {view.model.geom(left).id}) and touching(view, name, {view.model.geom(right).id})
