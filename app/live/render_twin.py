"""A second ``Env`` used only to render: rendering is a pure function of the physics state.

The live env never renders. A twin is built from the same (robot, task, seed), so its model matches
the live one geom for geom; ``render`` loads a recorded physics state into it and draws the cameras.
Each twin belongs to exactly one thread (MuJoCo renderers are not thread-safe).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.errors import AppError


@dataclass(frozen=True)
class EnvSpec:
    """What identifies a scene: the twin of an env with this spec draws the same geometry."""

    robot: str
    task: str
    seed: int
    fps: int = 30
    image_size: tuple[int, int] = (224, 224)


def make_env(spec: EnvSpec):
    from sim.env import make_env as _make_env

    return _make_env(spec.robot, spec.task, seed=spec.seed, fps=spec.fps, image_size=spec.image_size)


class RenderTwin:
    def __init__(self, spec: EnvSpec) -> None:
        self.spec = spec
        self.env = make_env(spec)
        self.env.reset(seed=spec.seed)
        self.cameras: tuple[str, ...] = tuple(self.env.robot.cameras)

    def reseed(self, seed: int, scene=None) -> None:
        """Move to the layout of ``seed`` (object placement may change the model): a copy of
        ``scene``, the live env's ``sim.PreparedScene`` of that seed, when given, else built here."""
        if seed != self.spec.seed:
            prepared = self.env.copy_scene(scene) if scene is not None and scene.seed == seed else None
            self.env.reset(seed=seed, prepared=prepared)  # may rebuild the model
            self.spec = EnvSpec(self.spec.robot, self.spec.task, seed, self.spec.fps, self.spec.image_size)

    def render(
        self, physics_state: np.ndarray, size: tuple[int, int], cameras: tuple[str, ...] | None = None
    ) -> dict[str, np.ndarray]:
        """camera -> (H, W, 3) uint8 at ``size`` = (height, width)."""
        cams = self.cameras if cameras is None else cameras
        unknown = [c for c in cams if c not in self.cameras]
        if unknown:
            raise AppError(f"robot {self.spec.robot!r} has no camera {unknown}; valid: {list(self.cameras)}")
        self.env.set_physics_state(physics_state)
        h, w = size
        return {c: self.env.render(c, w, h) for c in cams}

    def close(self) -> None:
        """Free the GL contexts; call from the thread that rendered."""
        self.env.close()
