"""The shared world both robots live in: floor, lights, the work table and where objects may go.

World frame: x forward (away from the operator), y left, z up, floor at z = 0. Both robots face +x
at the same table, so a task lays out its objects once, in world coordinates, for either robot:

* ``aloha``: the two arms sit on the table as in gym-aloha (turned so that gym-aloha's +y is +x
  here), their mounts at x = 0.5, y = +-0.469 on the table top; its base frame is the world frame.
* ``mobile_aloha``: the base starts at the table's near edge, arms side by side facing +x.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from sim.errors import SimError

TABLE_HEIGHT = 0.75  # top surface [m]
# gym-aloha's table top (1.22 x 0.76 m), centred 0.6 m in front of the aloha base origin.
TABLE_CENTER = (0.6, 0.0)
TABLE_SIZE = (0.76, 1.22)  # (x depth, y width)
TABLE_THICKNESS = 0.03


@dataclass(frozen=True)
class Bounds:
    x: tuple[float, float]
    y: tuple[float, float]

    def contains(self, p: np.ndarray, margin: float = 0.0) -> bool:
        return bool(
            self.x[0] - margin <= p[0] <= self.x[1] + margin and self.y[0] - margin <= p[1] <= self.y[1] + margin
        )

    def sample(self, rng: np.random.Generator, margin: float = 0.0) -> np.ndarray:
        """(2,) uniform xy, ``margin`` inside the bounds."""
        return np.array(
            [
                rng.uniform(self.x[0] + margin, self.x[1] - margin),
                rng.uniform(self.y[0] + margin, self.y[1] - margin),
            ]
        )


# Where both robots' grippers reach the table top comfortably, pointing down (world xy).
WORKSPACE = Bounds(x=(0.35, 0.65), y=(-0.25, 0.25))


def add_floor_and_lights(spec: mujoco.MjSpec) -> None:
    spec.add_texture(
        name="sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.62, 0.66, 0.72],
        rgb2=[0.25, 0.27, 0.3],
        width=256,
        height=1536,
    )
    spec.add_texture(
        name="floor_tex",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.42, 0.44, 0.46],
        rgb2=[0.36, 0.38, 0.40],
        width=256,
        height=256,
    )
    # No reflectance: a reflective plane makes MuJoCo draw the whole scene a second time, mirrored, for
    # every camera and frame (17 -> 11 ms a 224² view on the software rasteriser), and at 0.05 the
    # reflection was all but invisible.
    mat = spec.add_material(name="floor_mat", texrepeat=[6, 6], reflectance=0.0)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "floor_tex"
    spec.worldbody.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[6, 6, 0.05],
        material="floor_mat",
        condim=3,
        # contype 4: everything lands on the floor, but the mobile base's chassis (contype 2,
        # conaffinity 3) glides over it on its joints instead of dragging on it.
        contype=4,
        conaffinity=1,
    )
    spec.worldbody.add_light(
        name="key",
        pos=[0.3, -0.6, 2.5],
        dir=[0.1, 0.3, -1],
        diffuse=[0.6, 0.6, 0.6],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        castshadow=False,
    )
    spec.worldbody.add_light(
        name="fill",
        pos=[0.6, 0.8, 2.0],
        dir=[0, -0.4, -1],
        diffuse=[0.35, 0.35, 0.35],
        type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
        castshadow=False,
    )
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.3, 0.3, 0.3]
    spec.visual.map.znear = 0.01
    # Rendering runs on a software rasteriser here: 4x MSAA doubles the cost of a frame and no light
    # casts shadows, so a small shadow map keeps renderer creation (once per scene) quick.
    spec.visual.quality.offsamples = 0
    spec.visual.quality.shadowsize = 1024


def add_table(
    spec: mujoco.MjSpec,
    center: tuple[float, float] = TABLE_CENTER,
    size: tuple[float, float] = TABLE_SIZE,
    height: float = TABLE_HEIGHT,
    name: str = "table",
    rgba: tuple[float, float, float, float] = (0.35, 0.3, 0.26, 1.0),
) -> mujoco.MjsBody:
    """A static table: a top (geom ``<name>/top``, surface at ``height``) on four legs.

    Its geoms are welded to the world, which is how the controller finds fixtures to keep the arms off.
    """
    if height <= TABLE_THICKNESS or min(size) <= 0.05:
        raise SimError(f"table {name!r}: height {height} and size {size} are too small")
    body = spec.worldbody.add_body(name=name, pos=[center[0], center[1], 0.0])
    sx, sy = size[0] / 2, size[1] / 2
    body.add_geom(
        name=f"{name}/top",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[sx, sy, TABLE_THICKNESS / 2],
        pos=[0, 0, height - TABLE_THICKNESS / 2],
        rgba=list(rgba),
        friction=[1.0, 0.005, 0.0001],
        condim=3,
    )
    leg_h = (height - TABLE_THICKNESS) / 2
    for i, (dx, dy) in enumerate([(1, 1), (1, -1), (-1, 1), (-1, -1)]):
        body.add_geom(
            name=f"{name}/leg{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.025, 0.025, leg_h],
            pos=[dx * (sx - 0.05), dy * (sy - 0.05), leg_h],
            rgba=[0.25, 0.22, 0.2, 1.0],
        )
    return body


def set_physics_options(spec: mujoco.MjSpec) -> None:
    """Solver settings that keep small grasped objects from slipping at ~2 ms steps (elliptic friction
    cones with a high impedance ratio), and an implicit integrator for the damped servos."""
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0
