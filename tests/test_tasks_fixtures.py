"""Tasks with fixtures: cup triangle stacking, glasses rack placement, drawer organization, charger plugging.

Rubrics are checked on hand-placed states (props posed straight into goal and non-goal
configurations, or closed into an arm's fingers); layouts for determinism and variety; the
fixture builders (a cabinet of sliding drawers, an outlet with real slots) for their physics;
the scripted experts for the 90-progress bar.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from task_helpers import evaluate_now as _eval
from task_helpers import set_free as _set_free

import sim.tasks.charger_plugging as plug_mod
import sim.tasks.cup_triangle_stacking as cup_mod
import sim.tasks.drawer_organization as drawer_mod
import sim.tasks.glasses_rack_placement as glasses_mod
from sim import scene
from sim.env import make_env
from sim.rotations import axis_angle_to_matrix
from sim.tasks import fixtures
from sim.tasks.base import SimError, get_task
from sim.tasks.clone import clone_expert
from sim.tasks.primitives import Move, ScriptedExpert, top_down_rot

TASKS = ("cup_triangle_stacking", "glasses_rack_placement", "drawer_organization", "charger_plugging")
REPORT = {
    "cup_triangle_stacking": ("Cup Triangle Stacking", "long-horizon", [1.0, 1.0, 1.0, 2.0, 1.0, 3.0, 1.0]),
    "glasses_rack_placement": ("Glasses Rack Placement", "rigid", [2.0, 2.0, 2.0, 3.0, 1.0]),
    "drawer_organization": ("Drawer Organization", "long-horizon", [1.0] * 10),
    "charger_plugging": ("Charger Plugging", "fine-grained", [2.0, 3.0, 4.0, 1.0]),
}
Z = scene.TABLE_HEIGHT
UPSIDE_DOWN = np.diag([1.0, -1.0, -1.0])  # half a turn about x: a cup's axis pointing down


def _env(task: str, seed: int = 0):
    return make_env("aloha", task, seed=seed, fps=20, image_size=(32, 32))


def _settle(env, n: int = 200) -> None:
    """Physics steps with the servos holding, so props come to rest and contacts form."""
    mujoco.mj_step(env.model, env.data, nstep=n)


def _hold_still(env, arm: str, opening: float) -> np.ndarray:
    action = np.zeros(26)
    action[[3, 7, 13, 17]] = 1.0  # identity rotations for both arms
    action[[9, 19]] = 1.0
    action[9 if arm == "left" else 19] = opening
    return action


def _close_on(env, arm: str, body: str, pos, rot, ticks: int = 20) -> None:
    """Pose ``body`` between ``arm``'s open fingers and close them, gravity off so it cannot drop meanwhile."""
    _set_free(env, body, pos, rot)
    gravity = env.model.opt.gravity.copy()
    env.model.opt.gravity[:] = 0.0
    try:
        for _ in range(ticks):
            env.step(_hold_still(env, arm, 0.0))
    finally:
        env.model.opt.gravity[:] = gravity


def _drive_to(env, arm: str, pos, rot, ticks: int = 60) -> None:
    expert = ScriptedExpert({arm: [Move(np.asarray(pos, dtype=float), rot, speed=0.4, timeout=1.0)]})
    for _ in range(ticks):
        env.step(expert.act(env.view))


# --- rubric tables, layouts, instructions ------------------------------------------------------------


@pytest.mark.parametrize("task", TASKS)
def test_rubric_follows_the_report(task):
    t = get_task(task)
    title, category, points = REPORT[task]
    assert (t.title, t.category) == (title, category)
    assert [s.points for s in t.steps] == points and sum(points) == 10.0
    assert len({s.key for s in t.steps}) == len(t.steps) and t.steps[-1].key == "retract"
    assert "aloha" in t.robots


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
    assert ins.goal not in ins.paraphrases and len(set(ins.paraphrases)) == len(ins.paraphrases)


def test_drawer_instruction_names_where_each_category_goes():
    t = get_task("drawer_organization")
    mappings = set()
    for seed in range(8):
        layout = t.sample_layout(seed)
        where = layout.params["drawer_of"]
        assert sorted(where.values()) == sorted(drawer_mod.LEVELS)
        goal = t.instruction(layout).goal
        assert all(f"{drawer_mod.CATEGORY_WORDS[c]} in the {where[c]} drawer" in goal for c in drawer_mod.CATEGORIES)
        mappings.add(tuple(where[c] for c in drawer_mod.CATEGORIES))
    assert len(mappings) > 2


@pytest.mark.parametrize("task", TASKS)
def test_nothing_scores_at_the_start(task):
    for seed in range(2):
        env = _env(task, seed)
        _settle(env, 100)
        assert _eval(env) == set(), (task, seed)


# --- fixtures ----------------------------------------------------------------------------------------


def test_fixture_shapes_reject_what_does_not_fit():
    with pytest.raises(SimError, match="slot"):
        fixtures.OutletShape(slot_spacing=0.05)
    with pytest.raises(SimError, match="depth"):
        fixtures.OutletShape(slot_depth=0.05)
    with pytest.raises(SimError, match="handle offset per level"):
        fixtures.CabinetShape(levels=2)
    with pytest.raises(SimError, match="travel"):
        fixtures.CabinetShape(travel=0.3)
    with pytest.raises(SimError, match="level 3"):
        fixtures.CabinetShape().bay_bottom(3)


def test_drawer_slides_on_its_joint_and_stays_where_left():
    env = _env("drawer_organization")
    shape = drawer_mod.CABINET
    top = len(drawer_mod.LEVELS) - 1
    drawer = env.model.body(fixtures.drawer_name("cabinet", top)).id
    out = -env.view.body_rot("cabinet")[:, 0]
    env.data.xfrc_applied[drawer, :3] = out * 20.0  # a firm pull on the front
    _settle(env, 500)
    assert shape.travel - 0.005 < drawer_mod.slide(env.view, top) < shape.travel + 0.005  # at its stop
    assert abs(drawer_mod.slide(env.view, 0)) < 1e-3  # the others stay shut
    env.data.xfrc_applied[drawer] = 0.0
    _settle(env, 200)
    assert drawer_mod.slide(env.view, top) > shape.travel - 0.01  # friction holds it out
    # An item dropped in rides back in with the drawer when it is pushed shut.
    _set_free(env, "toy", drawer_mod.drop_world(env.view, top, drawer_mod.BLOCK_HALF + 0.002, 0.0))
    _settle(env, 100)
    assert drawer_mod.in_drawer(env.view, "toy", top)
    env.data.xfrc_applied[drawer, :3] = -out * 20.0
    _settle(env, 500)
    assert drawer_mod.slide(env.view, top) < drawer_mod.SHUT_AT and drawer_mod.in_drawer(env.view, "toy", top)


def _plug_before_slots(env, lateral: float) -> None:
    """The plug square to the outlet, blade tips 4 mm short of the slots, ``lateral`` off to the side."""
    rot = env.view.body_rot("outlet")
    entry = env.view.data.site("outlet/socket").xpos.copy()
    tip = plug_mod.blade_tips_local().mean(0)
    _set_free(env, "plug", entry - rot[:, 0] * 0.004 + rot[:, 1] * lateral - rot @ tip, rot)


def _push_plug(env, force: float = 3.0, steps: int = 400) -> None:
    body = env.model.body("plug").id
    gravity = env.model.opt.gravity.copy()
    env.model.opt.gravity[:] = 0.0
    try:
        for _ in range(steps):
            env.data.xfrc_applied[body, :3] = plug_mod.socket_axis(env.view) * force
            mujoco.mj_step(env.model, env.data)
    finally:
        env.data.xfrc_applied[body] = 0.0
        env.model.opt.gravity[:] = gravity


def test_outlet_slots_take_the_blades_only_when_aligned():
    env = _env("charger_plugging")
    start = env.physics_state()
    _plug_before_slots(env, 0.0)
    _push_plug(env)
    depth = plug_mod.tips_in_outlet(env.view)[:, 0] - plug_mod.OUTLET.recess_depth
    assert np.all(depth > 0.013) and plug_mod.inserted(env.view)  # all the way in, 15 mm
    # Half a centimetre to the side, the blades stop on the recess floor.
    env.set_physics_state(start)
    _plug_before_slots(env, 0.005)
    _push_plug(env)
    depth = plug_mod.tips_in_outlet(env.view)[:, 0] - plug_mod.OUTLET.recess_depth
    assert np.all(depth < 0.001) and not plug_mod.inserted(env.view)


# --- hand-placed states: cups ------------------------------------------------------------------------


def _cups(env):
    return [cup_mod.cup_name(env.layout, r) for r in cup_mod.ROLES]


def _spot(env, k: int) -> np.ndarray:
    """Origin of bottom cup ``k`` (0, 1) standing upside down on the mat, side by side."""
    mx, my = env.layout.params["mat"]
    return np.array([mx, my + (k - 0.5) * cup_mod.SPACING, Z + cup_mod.CUP.height])


def test_cup_rubric_on_placed_states():
    env = _env("cup_triangle_stacking", seed=1)
    b1, b2, top = _cups(env)
    _set_free(env, b1, _spot(env, 0) + [0.0, 0.0, 0.001], UPSIDE_DOWN)
    _set_free(env, b2, _spot(env, 1) - [0.0, 0.0, cup_mod.CUP.height - 0.001])  # beside, but upright
    _settle(env)
    assert _eval(env) == {"position_1"}
    _set_free(env, b2, _spot(env, 1) + [0.0, 0.05, 0.001], UPSIDE_DOWN)  # inverted, but 5 cm too far
    _settle(env)
    assert _eval(env) == {"position_1"}
    _set_free(env, b2, _spot(env, 1) + [0.0, 0.0, 0.001], UPSIDE_DOWN)
    _settle(env)
    assert _eval(env) == {"position_1", "position_2"}
    # The third cup upside down on the table next to the pair is no top; resting on both, it is.
    _set_free(env, top, _spot(env, 1) + [0.0, 0.1, 0.001], UPSIDE_DOWN)
    _settle(env)
    assert "top" not in _eval(env)
    pair = (env.view.body_pos(b1) + env.view.body_pos(b2)) / 2
    _set_free(env, top, pair + [0.0, 0.0, cup_mod.CUP.height + 0.001], UPSIDE_DOWN)
    _settle(env)
    assert _eval(env) == {"position_1", "position_2", "top"}
    # Retract needs every other step; the arms are at rest and empty.
    others = {s.key for s in env.task.steps} - {"retract"}
    assert "retract" in _eval(env, others) and "retract" not in _eval(env, others - {"pick_3"})


def test_top_cup_needs_both_bottom_cups_standing():
    env = _env("cup_triangle_stacking", seed=2)
    b1, b2, top = _cups(env)
    _set_free(env, b1, _spot(env, 0) + [0.0, 0.0, 0.001], UPSIDE_DOWN)
    _set_free(env, b2, _spot(env, 1) + [0.0, 0.0, 0.001], UPSIDE_DOWN)
    _settle(env)
    pair = (env.view.body_pos(b1) + env.view.body_pos(b2)) / 2
    _set_free(env, top, pair + [0.0, 0.0, 0.001])  # on the pair, but upright
    _settle(env)
    assert "top" not in _eval(env)
    _set_free(env, b2, [0.4, 0.2, Z + cup_mod.CUP.height + 0.001], UPSIDE_DOWN)  # pair broken up
    _set_free(env, top, [0.6, 0.2, Z + cup_mod.CUP.height + 0.001], UPSIDE_DOWN)
    _settle(env)
    assert _eval(env) == {"position_1"}


def test_cup_pick_needs_a_grasp_and_a_lift():
    env = _env("cup_triangle_stacking", seed=0)
    b1, b2, _ = _cups(env)
    ee, _ = env.view.ee_pose("left")
    _set_free(env, b2, ee + [0.0, 0.0, 0.2])  # floating high, no fingers on it
    assert _eval(env) == set()
    _close_on(env, "left", b2, ee - [0.0, 0.0, cup_mod.CUP.height / 2], np.eye(3))
    assert env.view.is_grasped("left", b2)
    assert _eval(env) == {"pick_2"}


# --- hand-placed states: glasses ---------------------------------------------------------------------


def _on_rack(env, dx: float = 0.0, turn: float = 0.0) -> None:
    rack_rot = env.view.body_rot("rack")
    pos = env.view.body_pos("rack") + rack_rot @ [dx, 0.0, glasses_mod.SLOT_HEIGHT + 0.002]
    _set_free(env, "glasses", pos, axis_angle_to_matrix([0, 0, 1], turn) @ rack_rot)


def test_glasses_rack_rubric_on_placed_states():
    env = _env("glasses_rack_placement", seed=3)
    _on_rack(env)
    _settle(env, 300)
    assert _eval(env) == {"rack"}
    # Too far forward, the lenses land on the front rail: not on the rack as it should be.
    _on_rack(env, dx=0.035)
    _settle(env, 300)
    assert "rack" not in _eval(env)
    # Set down on the table in front of the rack: not racked.
    rx, ry = env.layout.params["rack"]
    _set_free(env, "glasses", [rx - 0.15, ry, Z + glasses_mod.REST_HEIGHT + 0.002], env.view.body_rot("rack"))
    _settle(env, 300)
    assert _eval(env) == set()
    others = {"pick_up", "center", "adjust"}
    _on_rack(env)
    _settle(env, 300)
    assert "retract" in _eval(env, others) and "retract" not in _eval(env, others - {"center"})


def _glasses_in_hand(turn: float):
    """An env whose left hand pinches the glasses by the bridge, 10 cm to the side of the centre, ``turn``
    off the rack's heading."""
    env = _env("glasses_rack_placement", seed=0)
    rack_rot = env.view.body_rot("rack")
    heading = float(np.arctan2(rack_rot[1, 0], rack_rot[0, 0]))
    _drive_to(env, "left", [*(glasses_mod.center() + [0.0, 0.1]), Z + 0.2], top_down_rot(heading + turn))
    ee, _ = env.view.ee_pose("left")
    _close_on(env, "left", "glasses", ee - [0.0, 0.0, 0.004], axis_angle_to_matrix([0, 0, 1], turn) @ rack_rot)
    return env


def test_glasses_adjust_and_center_need_the_glasses_held():
    env = _env("glasses_rack_placement", seed=0)
    _set_free(env, "glasses", [*glasses_mod.center(), Z + 0.2], env.view.body_rot("rack"))  # aligned, let go
    assert _eval(env) == set()
    # Held heading with the rack: lifted and adjusted, but not over the centre.
    env = _glasses_in_hand(0.0)
    assert env.view.is_grasped("left", "glasses") and _eval(env) == {"pick_up", "adjust"}
    env = _glasses_in_hand(np.deg2rad(40))
    assert env.view.is_grasped("left", "glasses") and _eval(env) == {"pick_up"}


# --- hand-placed states: drawers ---------------------------------------------------------------------


def _set_slide(env, level: int, q: float) -> None:
    env.data.qpos[env.model.joint(fixtures.drawer_joint("cabinet", level)).qposadr[0]] = q
    mujoco.mj_forward(env.model, env.data)


def _into_drawer(env, item: str, level: int) -> None:
    rest = drawer_mod.item_rest(item, env.layout)
    _set_free(env, item, drawer_mod.drop_world(env.view, level, rest + 0.002, 0.0))


def test_drawer_rubric_on_placed_states():
    env = _env("drawer_organization", seed=4)
    where = env.layout.params["drawer_of"]
    level_of = {c: drawer_mod.LEVELS.index(where[c]) for c in drawer_mod.CATEGORIES}
    fruit_level = level_of["fruit"]
    name = drawer_mod.LEVELS[fruit_level]
    _set_slide(env, fruit_level, 0.12)
    assert _eval(env) == {f"open_{name}"}
    # The toy in the fruit's drawer is no placement; the fruit is.
    _into_drawer(env, "toy", fruit_level)
    _settle(env, 100)
    assert _eval(env) == {f"open_{name}"}
    _set_free(env, "toy", [0.4, 0.25, Z + drawer_mod.BLOCK_HALF])
    _into_drawer(env, "fruit", fruit_level)
    _settle(env, 100)
    assert _eval(env) == {f"open_{name}", f"place_{name}"}
    # Shut with the fruit inside: placed and closed.
    _set_slide(env, fruit_level, 0.0)
    _into_drawer(env, "fruit", fruit_level)
    _settle(env, 100)
    assert _eval(env) == {f"place_{name}", f"close_{name}"}
    _set_slide(env, fruit_level, 0.05)  # half open is neither open nor closed
    _into_drawer(env, "fruit", fruit_level)
    _settle(env, 100)
    assert _eval(env, {f"place_{name}"}) == {f"place_{name}"}
    _set_slide(env, fruit_level, 0.0)
    # A shut drawer whose item has been taken out again is not closed on it.
    _set_free(env, "fruit", [0.4, -0.25, Z + 0.03])
    _settle(env, 100)
    assert _eval(env, {f"place_{name}"}) == set()
    others = {s.key for s in env.task.steps} - {"retract"}
    assert "retract" in _eval(env, others) and "retract" not in _eval(env, others - {f"close_{name}"})


# --- hand-placed states: charger ---------------------------------------------------------------------


def test_charger_rubric_on_placed_states():
    env = _env("charger_plugging", seed=2)
    _plug_before_slots(env, 0.0)
    _push_plug(env)
    assert _eval(env) == {"insert"}
    assert "retract" in _eval(env, {"pick_up", "grip", "insert"})
    assert "retract" not in _eval(env, {"pick_up", "insert"})
    # Pulled back out: neither inserted nor, so, retracted.
    _plug_before_slots(env, 0.0)
    assert _eval(env, {"pick_up", "grip", "insert"}) == set()


def test_charger_grip_needs_the_blades_on_the_socket_axis():
    env = _env("charger_plugging", seed=2)
    axis = plug_mod.socket_axis(env.view)
    axis_yaw = float(np.arctan2(axis[1], axis[0]))
    # Fingers down, closing across the socket axis, well above the table.
    _drive_to(env, "left", [0.5, 0.1, Z + 0.2], top_down_rot(axis_yaw + np.pi / 2))
    ee, _ = env.view.ee_pose("left")
    outlet_rot = env.view.body_rot("outlet")
    _close_on(env, "left", "plug", ee - [0.0, 0.0, 0.006], outlet_rot)
    assert env.view.is_grasped("left", "plug") and _eval(env) == {"pick_up", "grip"}
    env = _env("charger_plugging", seed=2)
    _drive_to(env, "left", [0.5, 0.1, Z + 0.2], top_down_rot(axis_yaw + np.pi / 2))
    # Tipped 30 degrees about the fingers' closing axis: held flat between the pads, blades off the axis.
    turned = axis_angle_to_matrix(env.view.ee_pose("left")[1][:, 1], np.deg2rad(30)) @ outlet_rot
    _close_on(env, "left", "plug", env.view.ee_pose("left")[0] - [0.0, 0.0, 0.006], turned)
    assert env.view.is_grasped("left", "plug") and _eval(env) == {"pick_up"}


# --- experts -----------------------------------------------------------------------------------------

EXPERT_RUNS = [
    ("cup_triangle_stacking", 0),
    ("glasses_rack_placement", 1),
    ("drawer_organization", 2),
    ("charger_plugging", 3),
]


@pytest.mark.parametrize(("task", "seed"), EXPERT_RUNS)
def test_expert_reaches_the_bar(task, seed):
    env = _env(task, seed)
    expert = env.task.expert(env.layout)
    while not env.done:
        env.step(expert.act(env.view))
    assert env.rubric.progress >= 90.0, env.rubric.timeline()
    assert np.all(np.isfinite(env.data.qpos)) and np.abs(env.data.qvel).max() < 50.0
    if task == "cup_triangle_stacking":  # the stack still stands once the arms are away
        assert "top" in _eval(env)
    if task == "charger_plugging":
        assert plug_mod.inserted(env.view)


def _actions(expert, env, n: int) -> np.ndarray:
    out = []
    for _ in range(n):
        a = expert.act(env.view)
        env.step(a)
        out.append(a)
    return np.array(out)


def test_cup_expert_clones_independently():
    """A clone run ahead on another env leaves the original where it was (the expert oracle relies on it)."""
    a, b, reference = (_env("cup_triangle_stacking", 0) for _ in range(3))
    original = a.task.expert(a.layout)
    first = _actions(original, a, 40)
    ahead = clone_expert(original)
    b.set_physics_state(a.physics_state())
    _actions(ahead, b, 150)  # the clone takes a cup: its grasp caches and turn counter move
    expected = _actions(reference.task.expert(reference.layout), reference, 80)
    again = _actions(original, a, 40)
    np.testing.assert_allclose(np.concatenate([first, again]), expected, atol=1e-9)
