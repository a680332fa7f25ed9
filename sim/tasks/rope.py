"""A rope: a MuJoCo 1D flex (a chain of vertex bodies on inextensible edges), and its length.

MuJoCo 4 removed the ``cable`` plugin and the ``composite`` element in favour of 1D flexcomps; see
:mod:`sim.tasks.flex` for why this one has no bending stiffness (a soft cord) and for its contacts.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import mujoco
import numpy as np

from sim.errors import SimError
from sim.tasks.flex import attach_flexcomp, gripped, numbers, touching, vertex_names, vertices

if TYPE_CHECKING:  # pragma: no cover
    from sim.view import SimView

__all__ = ["add_rope", "gripped", "length", "touching", "vertex_names", "vertices"]


def add_rope(
    spec: mujoco.MjSpec,
    name: str,
    points: np.ndarray,
    radius: float,
    mass: float,
    rgba: tuple[float, float, float, float],
) -> None:
    """A rope through the world ``points`` (k, 3), one vertex body per point."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) < 3:
        raise SimError(f"a rope needs at least 3 points of shape (k, 3), got {points.shape}")
    elements = np.array([(k, k + 1) for k in range(len(points) - 1)])
    attach_flexcomp(
        spec,
        name,
        f'dim="1" point="{numbers(points)}" element="{" ".join(map(str, elements.ravel()))}" '
        f'radius="{radius}" mass="{mass}" rgba="{numbers(rgba)}"',
    )


def length(view: "SimView", name: str) -> float:
    """The rope's length along its vertices."""
    return float(np.sum(np.linalg.norm(np.diff(vertices(view, name), axis=0), axis=1)))
