"""Vessel and mobile tasks: cup grasping, pot lid covering, spoon-in-bowl (vessels and utensils), and
sequential button press and earphone sorting (which need mobile_aloha's base, lift and head).

Rubrics are checked on hand-placed states (objects posed straight into goal and non-goal
configurations); layouts for determinism and variety; the mobile tasks for needing the base, lift
and head; the scripted experts for reaching the 90-progress bar.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from task_helpers import evaluate_now as _eval
from task_helpers import set_free as _set_free
from task_helpers import settle as _settle

import sim.tasks.cup_grasping as cup_mod
import sim.tasks.earphone_sorting as ear_mod
import sim.tasks.pot_lid_covering as pot_mod
import sim.tasks.seq_button_press as btn_mod
import sim.tasks.spoon_in_bowl as spoon_mod
from sim import scene
from sim.env import make_env
from sim.rotations import axis_angle_to_matrix
from sim.rubric import RubricTracker
from sim.tasks.base import SimError, get_task
from sim.tasks.mobile_primitives import Lift, Look, WholeBodyExpert, head_angles_to, in_view, project

TASKS = ("cup_grasping", "pot_lid_covering", "spoon_in_bowl", "seq_button_press", "earphone_sorting")
REPORT_POINTS = {
    "cup_grasping": [3, 2, 2, 2, 1],
    "pot_lid_covering": [2, 3, 4, 1],
    "spoon_in_bowl": [2, 2, 2, 3, 1],
    "seq_button_press": [3, 3, 3, 1],
    "earphone_sorting": [2, 3, 4, 1],
}
# ViperX from the shoulder joint: upper arm (0.306) + forearm (0.3) to the wrist, then 0.2 to the EE and
# 1.4 cm to the fingertips: nothing farther than this from a shoulder can be touched.
SHOULDER_TO_WRIST = float(np.hypot(0.05955, 0.3) + 0.3)
MAX_REACH = SHOULDER_TO_WRIST + 0.0697 + 0.13 + 0.0137


def _env(task: str, seed: int = 0, robot: str | None = None):
    robot = robot or get_task(task).robots[0]
    return make_env(robot, task, seed=seed, fps=20, image_size=(32, 32))


# --- rubric tables and layouts -----------------------------------------------------------------------


@pytest.mark.parametrize("task", TASKS)
def test_rubric_points_follow_the_report(task):
    t = get_task(task)
    assert [s.points for s in t.steps] == REPORT_POINTS[task]
    assert len({s.key for s in t.steps}) == len(t.steps)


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
    assert ins.goal and len(ins.steps) >= len(t.steps) - 1 and len(ins.paraphrases) >= 2
    assert ins.goal not in ins.paraphrases


def test_nothing_scores_at_the_start():
    for task in TASKS:
        env = _env(task)
        _settle(env)
        assert _eval(env) == set(), task


# --- hand-placed states ------------------------------------------------------------------------------


def test_cup_rubric_on_placed_states():
    env = _env("cup_grasping")
    z = scene.TABLE_HEIGHT
    cx, cy = cup_mod.center()
    # Cup standing on the plate while the plate is still off-centre: gated by "must first push plate".
    px, py = env.layout.params["plate"]
    _set_free(env, "cup", [px, py, z + cup_mod.PLATE_TOP + 0.001])
    _settle(env)
    assert _eval(env) == set()
    # Plate pushed to the centre, cup upright on it.
    _set_free(env, "plate", [cx, cy, z])
    _set_free(env, "cup", [cx + 0.01, cy, z + cup_mod.PLATE_TOP + 0.001])
    _settle(env)
    assert _eval(env) == {"push_plate", "upright", "place"}
    # Tilted 40 degrees: not upright, not placed.
    _set_free(env, "cup", [cx, cy, z + cup_mod.PLATE_TOP + 0.02], axis_angle_to_matrix([1, 0, 0], np.deg2rad(40)))
    assert _eval(env) == {"push_plate"}
    # Retract needs every other step: the arms are at rest, so it scores once they are.
    assert "retract" in _eval(env, {"push_plate", "upright", "pick_up", "place"})
    assert "retract" not in _eval(env, {"push_plate", "upright", "place"})


def test_cup_rubric_latches_through_the_tracker():
    env = _env("cup_grasping")
    tracker = RubricTracker(env.task, env.layout)
    cx, cy = cup_mod.center()
    _set_free(env, "plate", [cx, cy, scene.TABLE_HEIGHT])
    assert [e.key for e in tracker.update(env.view, 1)] == ["push_plate"]
    _set_free(env, "plate", [cx + 0.2, cy, scene.TABLE_HEIGHT])  # pushed away again: stays scored
    assert tracker.update(env.view, 2) == [] and tracker.score == 3.0 and tracker.progress == 30.0


def test_pot_lid_rubric_on_placed_states():
    env = _env("pot_lid_covering", seed=1)
    rim = pot_mod.rim_center(env.view)
    _set_free(env, "lid", rim + [0.0, 0.0, 0.001])
    _settle(env)
    assert _eval(env) == {"cover"}
    _set_free(env, "lid", rim + [0.03, 0.0, 0.001])  # off the axis: the lip sits on the rim, not covered
    _settle(env)
    assert "cover" not in _eval(env)
    # Approach: an end effector right at the knob (moved there by editing the target of the view's EE
    # is not possible, so bring the knob to the EE instead).
    ee, _ = env.view.ee_pose("left")
    knob_offset = pot_mod.knob_world(env.view) - env.view.body_pos("lid")
    _set_free(env, "lid", ee - knob_offset)
    assert "approach" in _eval(env)
    assert "return" not in _eval(env, {"approach", "cover"})


def test_spoon_rubric_on_placed_states():
    env = _env("spoon_in_bowl")
    z = scene.TABLE_HEIGHT
    cx, cy = spoon_mod.center()
    _set_free(env, "bowl", [cx, cy, z])
    _settle(env)
    assert _eval(env) == {"move"}
    # Spoon head dropped on the bowl's floor, handle over the rim (tilted).
    tilt = axis_angle_to_matrix([0, 1, 0], np.deg2rad(25))
    head_local = env.view.data.site("spoon/head").xpos - env.view.body_pos("spoon")
    head_local = env.view.body_rot("spoon").T @ head_local
    head_goal = np.array([cx, cy, z + spoon_mod.BOWL.floor + 0.012])
    _set_free(env, "spoon", head_goal - tilt @ head_local, tilt)
    assert spoon_mod.spoon_in_bowl(env.view)
    assert _eval(env) == {"move", "place"}
    _set_free(env, "spoon", [cx, cy + 0.3, z])
    assert "place" not in _eval(env)


def _press(env, color: str, depth: float) -> None:
    env.data.qpos[env.model.joint(f"button_{color}/press").qposadr[0]] = -depth
    mujoco.mj_forward(env.model, env.data)


def test_button_rubric_follows_the_instructed_order():
    env = _env("seq_button_press", seed=2)
    first, second, third = env.layout.params["order"]
    _press(env, second, 0.007)
    assert _eval(env) == set()  # out of order
    _press(env, second, 0.0)
    _press(env, first, 0.007)
    assert _eval(env) == {"press_1"}
    _press(env, second, 0.007)
    assert _eval(env, {"press_1"}) == set()  # two held down at once
    _press(env, first, 0.0)
    assert _eval(env, {"press_1"}) == {"press_2"}
    _press(env, second, 0.002)  # a light touch is not a press
    _press(env, third, 0.002)
    assert _eval(env, {"press_1", "press_2"}) == set()
    _press(env, third, 0.007)
    # The arms are at rest (the buttons were pressed by hand), so retract holds as soon as all three are.
    assert _eval(env, {"press_1", "press_2"}) == {"press_3", "retract"}
    assert "retract" not in _eval(env, {"press_1"})


def test_button_cap_moves_under_a_light_push():
    env = _env("seq_button_press")
    cap = env.model.body("button_red/cap").id
    env.data.xfrc_applied[cap, 2] = -0.5  # newtons, downwards
    mujoco.mj_step(env.model, env.data, nstep=300)
    assert btn_mod.pressed(env.view, "red")


def test_earphone_rubric_on_placed_states():
    env = _env("earphone_sorting", seed=1)
    view = env.view
    ear = view.body_pos("earphones")
    assert not in_view(view, "head", ear)  # outside the whole image at the start
    # Point the head at the earphones (base still at the start): identify.
    for _ in range(6):
        pan, tilt = head_angles_to(view, ear)
        for j, a in zip(env.robot.head_joints, (pan, tilt)):
            env.data.qpos[env.model.joint(j).qposadr[0]] = a
        mujoco.mj_forward(env.model, env.data)
    uv, front = project(view, "head", ear)
    assert front and np.max(np.abs(uv)) < 0.05
    assert _eval(env) == {"identify"}
    bx, by = env.layout.params["basket"]
    _set_free(env, "earphones", [bx, by, scene.TABLE_HEIGHT + 0.006 + ear_mod.CASE_HALF[2]])
    _settle(env)
    assert "place" in _eval(env)
    _set_free(env, "earphones", [bx + 0.2, by, scene.TABLE_HEIGHT + ear_mod.CASE_HALF[2]])
    assert "place" not in _eval(env)


# --- the mobile tasks need the mobile parts ----------------------------------------------------------


def _shoulders(env) -> list[np.ndarray]:
    return [env.view.body_pos(f"vx300s_{arm}/upper_arm_link") for arm in ("left", "right")]


@pytest.mark.parametrize("seed", range(5))
def test_mobile_targets_are_out_of_reach_from_the_start(seed):
    env = _env("seq_button_press", seed)
    for color in btn_mod.COLORS:
        top = btn_mod.button_top(env.layout, color)
        assert min(np.linalg.norm(top - s) for s in _shoulders(env)) > MAX_REACH
    env = _env("earphone_sorting", seed)
    ear = env.view.body_pos("earphones")
    basket = np.array([*env.layout.params["basket"], scene.TABLE_HEIGHT])
    for target in (ear, basket):
        assert min(np.linalg.norm(target - s) for s in _shoulders(env)) > MAX_REACH
    assert not in_view(env.view, "head", ear)


@pytest.mark.parametrize("seed", range(3))
def test_buttons_need_the_lift(seed):
    """With the base at the expert's pressing pose but the lift down, a top-down press is out of reach."""
    env = _env("seq_button_press", seed)
    p = env.layout.params
    near = np.array(p["console"][:2]) - btn_mod.CONSOLE_HALF[0] * np.array(
        [np.cos(p["console_yaw"]), np.sin(p["console_yaw"])]
    )
    gx, gy, gyaw = btn_mod.standoff_pose(near, p["console_yaw"], btn_mod.STANDOFF)
    hx, hy, _ = env.robot.base_home
    for j, q in zip(env.robot.base_joints, (gx - hx, gy - hy, gyaw)):
        env.data.qpos[env.model.joint(j).qposadr[0]] = q
    mujoco.mj_forward(env.model, env.data)
    for color in btn_mod.COLORS:
        # The wrist joint sits 0.2 m above the EE when the gripper points down at the cap.
        wrist = btn_mod.button_top(env.layout, color) + [0.0, 0.0, 0.2 + 0.0137 - btn_mod.TRAVEL]
        assert min(np.linalg.norm(wrist - s) for s in _shoulders(env)) > SHOULDER_TO_WRIST


def test_buttons_expert_with_a_frozen_body_scores_nothing():
    env = _env("seq_button_press", seed=0)
    expert = env.task.expert(env.layout)
    for _ in range(500):
        action = expert.act(env.view)
        action[20:26] = 0.0  # base still, lift down, head centred
        env.step(action)
    assert env.rubric.progress == 0.0


def test_mobile_stages_reject_bad_targets():
    env = _env("earphone_sorting")
    bad = [Look(), Look(angles=(0.0, 0.0), at=(1.0, 0.0, 1.0)), Lift(0.5)]
    for stage in bad:
        with pytest.raises(SimError):
            WholeBodyExpert(lambda view, s=stage: [s]).act(env.view)


# --- experts -----------------------------------------------------------------------------------------

EXPERT_RUNS = [
    ("cup_grasping", "aloha", 0),
    ("cup_grasping", "aloha", 1),
    ("cup_grasping", "mobile_aloha", 2),
    ("pot_lid_covering", "aloha", 0),
    ("pot_lid_covering", "mobile_aloha", 1),
    ("spoon_in_bowl", "aloha", 0),
    ("spoon_in_bowl", "mobile_aloha", 1),
    ("seq_button_press", "mobile_aloha", 0),
    ("seq_button_press", "mobile_aloha", 1),
    ("earphone_sorting", "mobile_aloha", 0),
    ("earphone_sorting", "mobile_aloha", 1),
]


@pytest.mark.parametrize(("task", "robot", "seed"), EXPERT_RUNS)
def test_expert_reaches_the_bar(task, robot, seed):
    env = _env(task, seed, robot)
    expert = env.task.expert(env.layout)
    while not env.done:
        env.step(expert.act(env.view))
    assert env.rubric.progress >= 90.0, env.rubric.timeline()
