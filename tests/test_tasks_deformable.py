"""Rope tightening (a MuJoCo 1D flex rope, bimanual) and table wiping (stains that a cloth wipes off).

Rubrics are checked on hand-placed states (rope vertices, the cloth and the arms posed straight into
goal and non-goal configurations); layouts for determinism and variety; the stains for living in the
physics state (reset clears them, a saved state restores them); the scenes for staying finite over a
whole episode; the scripted experts for their progress.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import sim.tasks.rope_tightening as rope_mod
import sim.tasks.table_wiping as wipe_mod
from sim import scene
from sim.env import make_env
from sim.tasks import rope
from sim.tasks.base import get_task
from sim.tasks.objects import yaw_quat

TASKS = ("rope_tightening", "table_wiping")
REPORT_POINTS = {"rope_tightening": [2, 2, 4, 2], "table_wiping": [2, 2, 5, 1]}
Z = scene.TABLE_HEIGHT


def _env(task: str, seed: int = 0):
    return make_env("aloha", task, seed=seed, fps=20, image_size=(32, 32))


def _eval(env, scored=()) -> set[str]:
    return env.task.evaluate(env.view, env.layout, frozenset(scored))


def _set_rope(env, points) -> None:
    """Move the rope's vertices (three world-aligned slides each) to world ``points`` (k, 3), at rest."""
    for name, p in zip(rope.vertex_names("rope", rope_mod.N_VERTICES), np.asarray(points), strict=True):
        rest = env.model.body(name).pos
        for axis in range(3):
            joint = env.model.body(name).jntadr[0] + axis
            env.data.qpos[env.model.jnt_qposadr[joint]] = p[axis] - rest[axis]
            env.data.qvel[env.model.jnt_dofadr[joint]] = 0.0
    mujoco.mj_forward(env.model, env.data)


def _place_cloth(env, xy, yaw: float = 0.0, dz: float = 0.0) -> None:
    adr = env.model.joint("cloth/free").qposadr[0]
    env.data.qpos[adr : adr + 3] = [xy[0], xy[1], Z + wipe_mod.CLOTH_HALF[2] + dz]
    env.data.qpos[adr + 3 : adr + 7] = yaw_quat(yaw)
    mujoco.mj_forward(env.model, env.data)


# --- rubric tables, layouts, instructions ------------------------------------------------------------


@pytest.mark.parametrize("task", TASKS)
def test_rubric_points_follow_the_report(task):
    t = get_task(task)
    assert [s.points for s in t.steps] == REPORT_POINTS[task]
    assert sum(s.points for s in t.steps) == 10.0 and len({s.key for s in t.steps}) == len(t.steps)
    assert t.category == {"rope_tightening": "deformable", "table_wiping": "rigid"}[task]


@pytest.mark.parametrize("task", TASKS)
def test_layout_is_seeded_and_varies(task):
    t = get_task(task)
    assert t.sample_layout(3).params == t.sample_layout(3).params
    layouts = [t.sample_layout(s).params for s in range(6)]
    assert all(a != b for i, a in enumerate(layouts) for b in layouts[i + 1 :])


@pytest.mark.parametrize("task", TASKS)
def test_instructions_have_steps_and_paraphrases(task):
    t = get_task(task)
    ins = t.instruction(t.sample_layout(0))
    assert ins.goal and len(ins.steps) == len(t.steps) and len(ins.paraphrases) >= 2
    assert ins.goal not in ins.paraphrases


@pytest.mark.parametrize("task", TASKS)
def test_nothing_scores_at_the_start(task):
    env = _env(task)
    mujoco.mj_step(env.model, env.data, nstep=50)
    assert _eval(env) == set()


# --- rope --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(6))
def test_rope_starts_slack_with_its_length(seed):
    pts = np.asarray(get_task("rope_tightening").sample_layout(seed).params["points"])
    steps = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    assert steps.sum() == pytest.approx(rope_mod.LENGTH, rel=0.01)
    assert np.ptp(steps) < 0.003  # evenly spaced vertices
    assert 0.4 * rope_mod.LENGTH < np.linalg.norm(pts[-1] - pts[0]) < 0.8 * rope_mod.LENGTH


def test_rope_approach_is_per_hand_and_grasp_needs_both_fingers():
    env = _env("rope_tightening", seed=1)
    ee, _ = env.view.ee_pose("left")
    start = ee - [0.0, 0.0, 0.03]  # 3 cm below the left EE, running away from the right arm
    _set_rope(env, np.linspace(start, start + [rope_mod.LENGTH, 0.0, 0.0], rope_mod.N_VERTICES))
    assert _eval(env) == {"approach_left"}
    assert not rope_mod.holding(env.view, "left")
    # Straight, but not held: no grasp, no taut.
    line = np.linspace([0.5, -0.2, Z + 0.01], [0.5, 0.2, Z + 0.01], rope_mod.N_VERTICES)
    _set_rope(env, line)
    assert rope_mod.straightness(env.view) == pytest.approx(1.0)
    assert _eval(env) & {"grasp", "taut"} == set()


def _sagging_between(a, b, n: int, spacing: float) -> np.ndarray:
    """(n + 2, 3) vertices: n of them from ``a`` to ``b`` sagging so each edge is ``spacing`` long, one more
    beyond either end."""
    t = np.linspace(0.0, 1.0, n)

    def curve(h):
        return a + np.outer(t, b - a) - np.outer(np.sin(np.pi * t), [0.0, 0.0, h])

    lo, hi = 0.0, 1.0
    for _ in range(60):  # the sag that makes the polyline as long as the rope between a and b
        mid = (lo + hi) / 2
        longer = np.linalg.norm(np.diff(curve(mid), axis=0), axis=1).sum() > (n - 1) * spacing
        lo, hi = (lo, mid) if longer else (mid, hi)
    pts = curve(lo)
    return np.vstack([2 * pts[0] - pts[1], pts, 2 * pts[-1] - pts[-2]])


def test_rope_held_by_both_hands_scores_grasp_but_not_taut_while_it_sags():
    env = _env("rope_tightening", seed=0)
    spacing = rope_mod.LENGTH / (rope_mod.N_VERTICES - 1)
    # Hands at rest, closer together than the rope's length between its second and last-but-one vertices.
    a, b = (env.view.ee_pose(arm)[0] for arm in ("right", "left"))
    _set_rope(env, _sagging_between(a, b, rope_mod.N_VERTICES - 2, spacing))
    assert rope_mod.straightness(env.view) < rope_mod.TAUT
    gravity = env.model.opt.gravity.copy()
    env.model.opt.gravity[:] = 0.0  # the rope floats while the fingers close on it
    for arm in ("left", "right"):
        info = env.robot.arms[arm]
        for sign, act in zip((1, -1), info.gripper_actuators, strict=True):
            env.data.ctrl[env.model.actuator(act).id] = sign * info.gripper_range[0]
    mujoco.mj_step(env.model, env.data, nstep=150)
    env.model.opt.gravity[:] = gravity
    mujoco.mj_step(env.model, env.data, nstep=100)
    assert rope_mod.holding(env.view, "left") and rope_mod.holding(env.view, "right")
    done = _eval(env)
    assert {"approach_left", "approach_right", "grasp"} <= done and "taut" not in done


def test_rope_scene_stays_finite_for_a_whole_episode():
    env = _env("rope_tightening", seed=3)
    expert = env.task.expert(env.layout)
    length0 = rope.length(env.view, "rope")
    while env.frame < env.task.max_steps:  # past success: release, go home, then hold still
        env.step(expert.act(env.view))
        assert np.all(np.isfinite(env.data.qpos)) and np.abs(env.data.qvel).max() < 20.0
    assert env.rubric.progress >= 90.0, env.rubric.timeline()
    assert rope.length(env.view, "rope") == pytest.approx(length0, rel=0.03)  # the edges held


# --- table wiping ------------------------------------------------------------------------------------


def test_cloth_on_a_stain_wipes_only_the_spots_under_it():
    env = _env("table_wiping", seed=2)
    pts = wipe_mod.spot_points(env.layout)
    first = np.asarray(env.layout.params["stains"][0])
    _place_cloth(env, first.mean(axis=0) + [0.0, 0.2], dz=0.03)  # in the air, elsewhere
    _eval(env)
    assert not wipe_mod.wiped(env.view, env.layout).any()
    centre = first.mean(axis=0)
    _place_cloth(env, centre, dz=0.03)  # over the stain but 3 cm up: not wiping
    _eval(env)
    assert not wipe_mod.wiped(env.view, env.layout).any()
    at = centre + [wipe_mod.CLOTH_HALF[0], 0.0]  # the cloth's edge across the stain's middle
    _place_cloth(env, at)
    mujoco.mj_step(env.model, env.data, nstep=5)
    assert "wipe_all" not in _eval(env)
    under = wipe_mod.wiped(env.view, env.layout)[: len(first)]
    reach = np.max(np.abs(first - at) / np.asarray(wipe_mod.CLOTH_HALF[:2]), axis=1)  # 1: on the cloth's edge
    assert np.all(under[reach < 0.9]) and not np.any(under[reach > 1.1])
    assert np.any(reach < 0.9) and np.any(reach > 1.1)
    # Wiping the rest, spot by spot, finishes the stains; the sunk spots are below the table top.
    for p in pts:
        _place_cloth(env, p)
        mujoco.mj_step(env.model, env.data, nstep=3)
        _eval(env)
    assert wipe_mod.wiped(env.view, env.layout).all() and "wipe_all" in _eval(env)
    ids = [env.model.body(n).mocapid[0] for n in wipe_mod.spot_names(env.layout)]
    assert np.all(env.data.mocap_pos[ids, 2] < Z)


def test_a_cloth_gliding_just_over_the_table_wipes():
    """Within the contact tolerance counts as touching, tilted or not: MuJoCo's contact list, which
    appears only on penetration, made strokes hovering 0.1 mm up miss spots."""
    env = _env("table_wiping", seed=2)
    spot = wipe_mod.spot_points(env.layout)[:1]
    _place_cloth(env, spot[0], dz=0.0003)
    assert not env.view.in_contact("cloth", "table")  # what the rubric used to ask
    assert wipe_mod.cloth_touches_table(env.view) and wipe_mod.cloth_on_table_over(env.view, spot).all()
    _place_cloth(env, spot[0], dz=0.003)
    assert not wipe_mod.cloth_touches_table(env.view)
    _place_cloth(env, spot[0], dz=-0.3)  # fallen under the table top
    assert not wipe_mod.cloth_touches_table(env.view)
    # Tilted 10 degrees about its long axis: one edge dips 3 mm above, the centre being higher.
    _place_cloth(env, spot[0], dz=0.0)
    tilt = np.deg2rad(10.0)
    adr = env.model.joint("cloth/free").qposadr[0]
    env.data.qpos[adr + 3 : adr + 7] = [np.cos(tilt / 2), np.sin(tilt / 2), 0.0, 0.0]
    h = wipe_mod.CLOTH_HALF
    env.data.qpos[adr + 2] = Z + h[1] * np.sin(tilt) + h[2] * np.cos(tilt) + 0.0005  # its low edge 0.5 mm up
    mujoco.mj_forward(env.model, env.data)
    assert wipe_mod.cloth_touches_table(env.view)
    env.data.qpos[adr + 2] += 0.002
    mujoco.mj_forward(env.model, env.data)
    assert not wipe_mod.cloth_touches_table(env.view)


def test_stains_live_in_the_physics_state():
    env = _env("table_wiping", seed=0)
    saved = env.physics_state()
    for p in wipe_mod.spot_points(env.layout)[:3]:
        _place_cloth(env, p)
        mujoco.mj_step(env.model, env.data, nstep=3)
        _eval(env)
    assert wipe_mod.wiped(env.view, env.layout).sum() >= 3
    wiped_state = env.physics_state()
    env.set_physics_state(saved)
    assert not wipe_mod.wiped(env.view, env.layout).any()
    env.set_physics_state(wiped_state)
    assert wipe_mod.wiped(env.view, env.layout).sum() >= 3
    env.reset()
    assert not wipe_mod.wiped(env.view, env.layout).any()


def test_wiping_pick_up_and_return_on_placed_states():
    env = _env("table_wiping", seed=1)
    ee, _ = env.view.ee_pose("left")
    _place_cloth(env, ee[:2], dz=float(ee[2] - Z) - 0.05)  # 5 cm under the left hand, clear of its fingers
    assert "approach" in _eval(env) and "pick_up" not in _eval(env)  # near, but not held
    _place_cloth(env, env.layout.params["cloth"], env.layout.params["cloth_yaw"])
    mujoco.mj_step(env.model, env.data, nstep=20)
    assert "return" in _eval(env, {"approach", "pick_up", "wipe_all"})  # cloth down, arms at rest
    assert "return" not in _eval(env, {"approach", "pick_up"})


# --- experts -----------------------------------------------------------------------------------------


def test_wiping_expert_reaches_the_bar():
    env = _env("table_wiping", seed=4)
    expert = env.task.expert(env.layout)
    while not env.done:
        env.step(expert.act(env.view))
    assert env.rubric.progress >= 90.0, env.rubric.timeline()
