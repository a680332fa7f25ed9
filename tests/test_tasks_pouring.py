"""Pouring tasks: water pouring (kettle into a cup) and bean pouring (bimanual, bag into a basin).

Rubrics are checked on hand-placed states (props and granules posed straight into goal and non-goal
configurations, grasps made by closing the fingers on a prop placed between them); layouts for
determinism and variety; the granule and tilt helpers on their own; the scripted experts for
reaching the 90-progress bar with a physics state that stays finite.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import sim.tasks.bean_pouring as bean_mod
import sim.tasks.water_pouring as water_mod
from sim import scene
from sim.env import make_env
from sim.rotations import axis_angle_to_matrix, matrix_to_quat
from sim.tasks import granules
from sim.tasks.base import get_task
from sim.tasks.kettle import KETTLE, spout_world
from sim.tasks.primitives import ArmContext, Setpoint
from sim.tasks.tilt import TiltAbout, side_grasp_rot

TASKS = ("water_pouring", "bean_pouring")
REPORT_POINTS = {"water_pouring": [2, 2, 3, 2, 1], "bean_pouring": [2, 2, 3, 3]}
Z = scene.TABLE_HEIGHT


def _env(task: str, seed: int = 0):
    return make_env("aloha", task, seed=seed, fps=20, image_size=(32, 32))


def _set_free(env, body: str, pos, rot=None) -> None:
    rot = np.eye(3) if rot is None else rot
    adr = env.model.joint(f"{body}/free").qposadr[0]
    env.data.qpos[adr : adr + 3] = pos
    env.data.qpos[adr + 3 : adr + 7] = matrix_to_quat(rot)
    dadr = env.model.joint(f"{body}/free").dofadr[0]
    env.data.qvel[dadr : dadr + 6] = 0.0
    mujoco.mj_forward(env.model, env.data)


def _set_granules(env, names, points) -> None:
    """Move granules (three world-aligned slides each) to world ``points`` (k, 3), at rest."""
    for name, p in zip(names, np.asarray(points), strict=True):
        rest = env.model.body(name).pos
        for axis, label in enumerate("xyz"):
            joint = env.model.joint(f"{name}/{label}")
            env.data.qpos[joint.qposadr[0]] = p[axis] - rest[axis]
            env.data.qvel[joint.dofadr[0]] = 0.0
    mujoco.mj_forward(env.model, env.data)


def _settle(env, n: int = 10) -> None:
    mujoco.mj_step(env.model, env.data, nstep=n)


def _eval(env, scored=()) -> set[str]:
    return env.task.evaluate(env.view, env.layout, frozenset(scored))


def _close_on(env, arm: str, body: str, local_point, local_rot) -> None:
    """Pose ``body`` so that its ``local_point`` sits at ``arm``'s EE with ``local_rot`` matching the EE
    frame, then close that gripper on it (the servos hold the arm where it is)."""
    ee, rot = env.view.ee_pose(arm)
    body_rot = rot @ np.asarray(local_rot).T
    _set_free(env, body, ee - body_rot @ np.asarray(local_point), body_rot)
    info = env.robot.arms[arm]
    lo, _ = info.gripper_range
    for sign, act in zip((1, -1), info.gripper_actuators, strict=True):
        env.data.ctrl[env.model.actuator(act).id] = sign * lo
    _settle(env, 150)


# --- rubric tables, layouts, instructions ------------------------------------------------------------


@pytest.mark.parametrize("task", TASKS)
def test_rubric_points_follow_the_report(task):
    t = get_task(task)
    assert [s.points for s in t.steps] == REPORT_POINTS[task]
    assert len({s.key for s in t.steps}) == len(t.steps)
    assert t.category == {"water_pouring": "fine-grained", "bean_pouring": "deformable"}[task]


@pytest.mark.parametrize("task", TASKS)
def test_layout_is_seeded_and_varies(task):
    t = get_task(task)
    assert t.sample_layout(3).params == t.sample_layout(3).params
    layouts = [t.sample_layout(s).params for s in range(6)]
    assert all(a != b for i, a in enumerate(layouts) for b in layouts[i + 1 :])
    assert {p["side"] for p in layouts} == {-1.0, 1.0}  # both arms get each job


@pytest.mark.parametrize("task", TASKS)
def test_instructions_have_steps_and_paraphrases(task):
    t = get_task(task)
    ins = t.instruction(t.sample_layout(0))
    assert ins.goal and len(ins.steps) == len(t.steps) and len(ins.paraphrases) >= 2
    assert ins.goal not in ins.paraphrases


@pytest.mark.parametrize("task", TASKS)
def test_nothing_scores_at_the_start_and_the_filling_stays_put(task):
    env = _env(task)
    names = granules.granule_names(*(("water", 30) if task == "water_pouring" else ("bean", 30)))
    _settle(env, 200)  # the pile settles
    assert _eval(env) == set()
    if task == "water_pouring":
        inside = granules.count_in_cylinder(env.view, names, "kettle", KETTLE.inner_radius, 0.0, KETTLE.height)
    else:
        inside = granules.count_in_box(env.view, names, "bag", bean_mod.BAG_HALF[:2], 0.0, 2 * bean_mod.BAG_HALF[2])
    assert inside == len(names)


# --- granule and tilt helpers ------------------------------------------------------------------------


def test_fill_points_start_apart_inside_the_container():
    pts = granules.fill_points(30, 0.006, 0.028, 0.028)
    assert pts.shape == (30, 3)
    gaps = np.linalg.norm(pts[:, None] - pts[None], axis=2) + np.eye(30)
    assert gaps.min() >= 2 * 0.006
    assert np.all(np.abs(pts[:, :2]) <= 0.028 - 0.006 + 1e-9) and pts[:, 2].min() == pytest.approx(0.006)


def test_tilt_about_keeps_the_pivot_fixed_in_the_hand():
    class _View:
        time = 0.0

    view = _View()
    start = Setpoint(np.array([0.3, 0.0, 0.2]), np.eye(3), 0.0)
    ctx = ArmContext(view, "left", start, start.copy())
    pivot = np.array([0.3, 0.1, 0.25])
    seg = TiltAbout(pivot, np.array([1.0, 0.0, 0.0]), np.pi / 2, angular_speed=1.0, hold=0.2)
    seg.start(ctx)
    offset0 = start.rot.T @ (pivot - start.pos)  # the pivot in the hand's frame
    done = False
    while not done:
        view.time += 0.05
        done = seg.tick(ctx)
        np.testing.assert_allclose(ctx.sp.rot.T @ (pivot - ctx.sp.pos), offset0, atol=1e-9)
    np.testing.assert_allclose(ctx.sp.rot, axis_angle_to_matrix([1, 0, 0], np.pi / 2), atol=1e-9)
    assert view.time >= 1.5 * (np.pi / 2) + 0.2 - 1e-9


def test_side_grasp_keeps_the_finger_axis_of_the_current_hand():
    down_x = np.column_stack([[0, 0, -1.0], [1.0, 0, 0], [0, 1.0, 0]])  # top-down, fingers along +x
    rot = side_grasp_rot(np.array([0.0, 2.0, 0.5]), down_x)  # approach along +y (its z part dropped)
    np.testing.assert_allclose(rot[:, 0], [0, 1, 0], atol=1e-12)
    assert rot[:, 1] @ down_x[:, 1] > 0 and abs(rot[2, 2]) == pytest.approx(1.0)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    flipped = side_grasp_rot(np.array([0.0, 1.0, 0.0]), down_x @ np.diag([1.0, -1.0, -1.0]))
    assert flipped[:, 1] @ rot[:, 1] < 0  # the other finger direction: z turns over with it


# --- water pouring on hand-placed states -------------------------------------------------------------


def test_water_cup_on_the_coaster_and_water_in_it():
    env = _env("water_pouring", seed=1)
    cx, cy = env.layout.params["coaster"]
    _set_free(env, "cup", [cx + 0.01, cy - 0.01, Z])
    _settle(env)
    assert _eval(env) == {"move_cup"}
    _set_free(env, "cup", [cx + 0.05, cy, Z])  # beside the coaster
    assert "move_cup" not in _eval(env)
    names = granules.granule_names("water", 30)
    cup = env.view.body_pos("cup")
    inside = cup + granules.fill_points(30, 0.006, 0.016, 0.016) + [0.0, 0.0, water_mod.CUP.floor]
    _set_granules(env, names[:15], inside[:15])
    assert "pour" in _eval(env)  # half the water
    _set_granules(env, names[:15], inside[:15] + [0.0, 0.0, 0.2])  # above the cup, not in it
    _set_granules(env, names[:14], inside[:14])
    assert "pour" not in _eval(env)


def test_water_kettle_held_over_the_cup_then_set_down():
    env = _env("water_pouring", seed=0)
    # The handle's middle at the left EE, the kettle's +x (handle -> axis) along the EE's approach.
    handle = np.array([KETTLE.handle_x, 0.0, KETTLE.grasp_z])
    _close_on(env, "left", "kettle", handle, np.eye(3))
    assert env.view.is_grasped("left", "kettle") and env.view.body_pos("kettle")[2] > Z + water_mod.LIFT
    assert "kettle" not in _eval(env)  # held up, but the cup is not below the spout
    spout = spout_world(env.view, "kettle")
    _set_free(env, "cup", [spout[0], spout[1], Z])
    assert "kettle" in _eval(env)
    # Set down: upright on the table and let go, but only once it has been brought to the cup.
    kx, ky = env.layout.params["kettle"]
    _set_free(env, "kettle", [kx, ky, Z + 0.0005])
    _set_free(env, "cup", [*env.layout.params["cup"], Z])
    _settle(env)
    assert "set_down" not in _eval(env)
    assert "set_down" in _eval(env, {"kettle"})
    _set_free(env, "kettle", [kx, ky, Z + KETTLE.radius], axis_angle_to_matrix([1, 0, 0], np.pi / 2))
    assert "set_down" not in _eval(env, {"kettle"})  # lying on its side
    # Retract needs every other step; the arms are at rest here (the left gripper was only closed).
    assert "retract" in _eval(env, {"move_cup", "kettle", "pour", "set_down"})
    assert "retract" not in _eval(env, {"move_cup", "kettle", "set_down"})


# --- bean pouring on hand-placed states --------------------------------------------------------------


def test_beans_basin_centred_and_beans_in_it():
    env = _env("bean_pouring", seed=2)
    cx, cy = bean_mod.center()
    _set_free(env, "basin", [cx + 0.01, cy, Z])
    _settle(env)
    assert _eval(env) == {"move_basin"}
    _set_free(env, "basin", [cx, cy + 0.06, Z])
    assert "move_basin" not in _eval(env)
    names = bean_mod.bean_names()
    basin = env.view.body_pos("basin")
    inside = basin + granules.fill_points(30, bean_mod.BEANS.radius, 0.045, 0.045) + [0.0, 0.0, 0.006]
    _set_granules(env, names, inside)
    assert "pour" in _eval(env)
    _set_free(env, "basin", [cx + 0.3, cy + 0.06, Z])  # the beans are left where the basin was
    assert "pour" not in _eval(env)


def test_beans_bag_held_above_the_basin_and_by_its_bottom():
    env = _env("bean_pouring", seed=0)
    # The right hand takes the bag across its thickness (bag y along the fingers' closing axis), the EE
    # near the bottom, approaching along the bag's width (bag x).
    bottom = np.array([-(bean_mod.BAG_HALF[0] - bean_mod.BOTTOM_INSET), 0.0, bean_mod.BOTTOM_DZ])
    _set_free(env, "basin", [0.5, 0.15, Z])  # on the far side, under nothing
    _close_on(env, "right", "bag", bottom, np.eye(3))
    assert env.view.is_grasped("right", "bag")
    assert "grasp_bottom" in _eval(env) and "bag_above" not in _eval(env)  # lifted, but not over the basin
    centre = bean_mod.bag_center(env.view)
    _set_free(env, "basin", [centre[0], centre[1], Z])
    assert bean_mod.bag_lowest(env.view) > Z + bean_mod.BASIN.height
    assert {"bag_above", "grasp_bottom"} <= _eval(env)
    # Held at the mouth instead: above the basin, but not by the bottom.
    env = _env("bean_pouring", seed=0)
    mouth = np.array([0.0, 0.0, 2 * bean_mod.BAG_HALF[2] - 0.02])
    _close_on(env, "right", "bag", mouth, np.eye(3))
    assert env.view.is_grasped("right", "bag") and "grasp_bottom" not in _eval(env)


def test_beans_bag_standing_on_the_table_is_not_above_anything():
    env = _env("bean_pouring", seed=4)
    bx, by = env.layout.params["basin"]
    _set_free(env, "bag", [bx + 0.2, by, Z])
    _settle(env)
    assert _eval(env) & {"bag_above", "grasp_bottom"} == set()


# --- experts -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(("task", "seed"), [("water_pouring", 1), ("bean_pouring", 0)])
def test_expert_reaches_the_bar(task, seed):
    env = _env(task, seed)
    expert = env.task.expert(env.layout)
    while not env.done:
        env.step(expert.act(env.view))
        assert np.all(np.isfinite(env.data.qvel)) and np.abs(env.data.qvel).max() < 50.0
    assert env.rubric.progress >= 90.0, env.rubric.timeline()
