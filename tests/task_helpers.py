"""What the task tests share: pose a free body by hand, let contacts form, read which rubric keys hold now."""

from __future__ import annotations

import mujoco
import numpy as np

from sim.rotations import matrix_to_quat


def set_free(env, body: str, pos, rot=None) -> None:
    """Place ``body``'s free joint at ``pos`` / ``rot`` (3x3), at rest, and recompute the derived state."""
    rot = np.eye(3) if rot is None else rot
    adr = env.model.joint(f"{body}/free").qposadr[0]
    env.data.qpos[adr : adr + 3] = pos
    env.data.qpos[adr + 3 : adr + 7] = matrix_to_quat(rot)
    dadr = env.model.joint(f"{body}/free").dofadr[0]
    env.data.qvel[dadr : dadr + 6] = 0.0
    mujoco.mj_forward(env.model, env.data)


def settle(env, n: int = 10) -> None:
    """A few physics steps with the servos holding, so resting contacts form."""
    mujoco.mj_step(env.model, env.data, nstep=n)


def evaluate_now(env, scored=()) -> set[str]:
    """Rubric keys whose predicates hold in the env's current state."""
    return env.task.evaluate(env.view, env.layout, frozenset(scored))
