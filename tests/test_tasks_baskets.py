"""Basket and sorting tasks: object-to-basket, toy basket placement, fruit basket placement, shape sorting.

Rubrics are checked on hand-placed states (props posed straight into goal and non-goal configurations,
a prop closed into an arm's fingers for "pick up"); layouts for determinism, variety and props that do
not start in each other; the basket helpers on their own; the scripted experts for the 90-progress bar.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from task_helpers import evaluate_now as _eval
from task_helpers import set_free as _set_free
from task_helpers import settle as _settle

import sim.tasks.fruit_basket_placement as fruit_mod
import sim.tasks.object_to_basket as obj_mod
import sim.tasks.shape_sorting as shape_mod
import sim.tasks.toy_basket_placement as toy_mod
from sim import scene
from sim.env import make_env
from sim.rotations import axis_angle_to_matrix, quat_to_matrix
from sim.rubric import RubricTracker
from sim.tasks import baskets, objects
from sim.tasks.base import SimError, get_task
from sim.tasks.clone import clone_expert

TASKS = ("object_to_basket", "toy_basket_placement", "fruit_basket_placement", "shape_sorting")
REPORT = {
    "object_to_basket": ("Obj.-to-Basket", [1.0, 1.25] * 4 + [1.0]),
    "toy_basket_placement": ("Toy Basket Placement", [2.0] * 4 + [1.0, 1.0]),
    "fruit_basket_placement": ("Fruit Basket Placement", [3.0] * 3 + [1.0]),
    "shape_sorting": ("Shape Sorting", [3.0] * 3 + [1.0]),
}
Z = scene.TABLE_HEIGHT


def _env(task: str, seed: int = 0, robot: str = "aloha"):
    return make_env(robot, task, seed=seed, fps=20, image_size=(32, 32))


def _in_basket_pos(env, local_xy, height: float, basket: str = "basket") -> np.ndarray:
    """World point at basket-frame (x, y) and ``height`` above the basket's floor underside."""
    return env.view.body_pos(basket) + env.view.body_rot(basket) @ np.array([*local_xy, height])


# --- rubric tables, layouts, instructions ------------------------------------------------------------


@pytest.mark.parametrize("task", TASKS)
def test_rubric_follows_the_report(task):
    t = get_task(task)
    title, points = REPORT[task]
    assert t.title == title and t.category == "semantic"
    assert [s.points for s in t.steps] == points and sum(points) == 10.0
    assert len({s.key for s in t.steps}) == len(t.steps) and t.steps[-1].key == "retract"
    assert set(t.robots) == {"aloha", "mobile_aloha"}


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


def test_fruit_instruction_names_three_of_five_fruits():
    t = get_task("fruit_basket_placement")
    named = set()
    for seed in range(10):
        p = t.sample_layout(seed).params
        ins = t.instruction(t.sample_layout(seed))
        assert len(p["fruits"]) == 5 and len(set(p["targets"])) == 3 and set(p["targets"]) < set(p["fruits"])
        assert all(k in ins.goal for k in p["targets"])
        assert not any(k in ins.goal for k in p["fruits"] if k not in p["targets"])
        named |= set(p["targets"])
    assert named == set(objects.FRUITS)


def test_objects_and_toys_vary_in_kind():
    for task, key in (("object_to_basket", "kinds"), ("toy_basket_placement", "kinds")):
        kinds = [tuple(get_task(task).sample_layout(s).params[key]) for s in range(8)]
        assert all(len(set(k)) == 4 for k in kinds) and len(set(kinds)) > 4, task


@pytest.mark.parametrize("task", TASKS)
def test_nothing_scores_at_the_start_and_props_start_apart(task):
    for seed in range(3):
        env = _env(task, seed)
        m, d = env.model, env.data
        props = {m.jnt_bodyid[j] for j in range(m.njnt) if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE}
        touching = [
            (m.body(m.geom_bodyid[c.geom[0]]).name, m.body(m.geom_bodyid[c.geom[1]]).name)
            for c in d.contact[: d.ncon]
            if m.geom_bodyid[c.geom[0]] in props and m.geom_bodyid[c.geom[1]] in props and c.dist < 1e-3
        ]
        assert touching == [], (seed, touching)
        _settle(env, 50)
        assert _eval(env) == set(), (task, seed)


# --- the basket helpers ------------------------------------------------------------------------------


def test_basket_shape_slots_and_scatter():
    shape = baskets.BasketShape()
    assert np.isclose(shape.rim, shape.floor + shape.wall_height)
    for n in range(1, 5):
        s = baskets.slots(shape, n)
        assert s.shape == (n, 2) and np.all(np.abs(s) < np.asarray(shape.inner_half) - 0.035)
    with pytest.raises(SimError, match="1 to 4"):
        baskets.slots(shape, 5)
    with pytest.raises(SimError, match="positive"):
        baskets.BasketShape(wall_height=0.0)
    rng = np.random.default_rng(0)
    pts = baskets.scatter_outside(rng, 6, [0.0, 0.0], [0.5, 0.5], 0.08, [0.25, 0.25], [0.1, 0.1])
    assert np.all(np.max(np.abs(pts - 0.25), axis=1) >= 0.1)
    assert (np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(6)).min() >= 0.08
    with pytest.raises(SimError, match="keep-out"):
        baskets.scatter_outside(rng, 12, [0.0, 0.0], [0.2, 0.2], 0.08, [0.1, 0.1], [0.09, 0.09])


# --- hand-placed states ------------------------------------------------------------------------------


def _close_on(env, arm: str, body: str, ticks: int = 20) -> None:
    """Put ``body`` between ``arm``'s open fingers and close them, gravity off so it cannot drop meanwhile."""
    ee, _ = env.view.ee_pose(arm)
    _set_free(env, body, ee)
    gravity = env.model.opt.gravity.copy()
    env.model.opt.gravity[:] = 0.0
    action = np.zeros(26)
    action[[3, 7, 13, 17]] = 1.0  # identity rotations for both arms
    action[9 if arm == "left" else 19] = 0.0  # this arm closes
    action[19 if arm == "left" else 9] = 1.0
    try:
        for _ in range(ticks):
            env.step(action)
    finally:
        env.model.opt.gravity[:] = gravity


def test_object_to_basket_rubric_on_placed_states():
    env = _env("object_to_basket", seed=1)
    names, kinds = obj_mod.object_names(env.layout), env.layout.params["kinds"]
    half = [obj_mod.ITEMS[k].half_height for k in kinds]
    # Beside the basket, or floating high over it: not placed.
    _set_free(env, names[0], _in_basket_pos(env, [0.0, 0.13], half[0] + 0.001))
    _set_free(env, names[1], _in_basket_pos(env, [0.0, 0.0], obj_mod.BASKET.rim + 0.1))
    assert _eval(env) == set()
    for name, xy, h in zip(names, baskets.slots(obj_mod.BASKET, 4), half):
        _set_free(env, name, _in_basket_pos(env, xy, obj_mod.BASKET.floor + h + 0.001))
    _settle(env)
    assert _eval(env) == {f"place_{i}" for i in range(1, 5)}
    # Retract needs every pick and place scored; the arms are at rest and empty.
    picks = {f"pick_{i}" for i in range(1, 5)}
    assert _eval(env, picks) == {f"place_{i}" for i in range(1, 5)} | {"retract"}
    assert "retract" not in _eval(env, picks - {"pick_4"})


def test_object_to_basket_pick_needs_a_grasp_and_a_lift():
    env = _env("object_to_basket", seed=2)
    name = obj_mod.object_names(env.layout)[2]
    x, y, _ = env.view.body_pos(name)
    _set_free(env, name, [x, y, Z + 0.2])  # floating high, no fingers on it
    assert _eval(env) == set()
    # Closed into the left fingers at the arm's rest pose, well above the table: picked up.
    _close_on(env, "left", name)
    assert env.view.is_grasped("left", name)
    assert _eval(env) == {"pick_3"}


def test_toy_basket_rubric_on_placed_states():
    env = _env("toy_basket_placement", seed=2)
    names = toy_mod.toy_names(env.layout)
    kinds = env.layout.params["kinds"]
    slots = baskets.slots(toy_mod.BASKET, 4)

    def fill(n: int) -> None:
        for name, kind, xy in list(zip(names, kinds, slots))[:n]:
            _set_free(
                env,
                name,
                _in_basket_pos(env, xy, toy_mod.BASKET.floor + toy_mod.TOYS[kind].half_height + 0.001),
                env.view.body_rot("basket"),
            )

    fill(3)
    _settle(env)
    assert _eval(env) == {"toy_1", "toy_2", "toy_3"}  # stability is judged only with all four in
    fill(4)
    _settle(env)
    # All in, the basket untouched and the arms at rest (they never moved): everything scores.
    assert _eval(env) == {"toy_1", "toy_2", "toy_3", "toy_4", "basket_stable", "retract"}
    bx, by = env.layout.params["basket"]
    yaw = env.layout.params["basket_yaw"]
    upright = axis_angle_to_matrix([0, 0, 1], yaw)
    # Shoved 5 cm, still upright: the toys are in, but the basket did not stay put.
    _set_free(env, "basket", [bx + 0.05, by, Z], upright)
    fill(4)
    assert _eval(env) == {"toy_1", "toy_2", "toy_3", "toy_4"}  # and no retract without a stable basket
    # Tilted 15 degrees (propped on something): toys still inside, the basket is not stable.
    tilted = axis_angle_to_matrix([1, 0, 0], np.deg2rad(15)) @ upright
    _set_free(env, "basket", [bx, by, Z + 0.03], tilted)
    fill(4)
    assert _eval(env) == {"toy_1", "toy_2", "toy_3", "toy_4"}
    # Knocked over: nothing lies in it.
    _set_free(env, "basket", [bx, by, Z + 0.1], axis_angle_to_matrix([1, 0, 0], np.pi / 2) @ upright)
    fill(4)
    assert _eval(env) == set()


def _push_basket(env, local_point, force, steps: int) -> None:
    """Apply a world ``force`` at a point fixed in the basket's frame for ``steps`` physics steps, then settle."""
    basket = env.model.body("basket").id
    for _ in range(steps):
        point = _in_basket_pos(env, local_point[:2], local_point[2])
        env.data.xfrc_applied[basket, :3] = force
        env.data.xfrc_applied[basket, 3:] = np.cross(point - env.data.xipos[basket], force)
        mujoco.mj_step(env.model, env.data)
    env.data.xfrc_applied[basket] = 0.0
    _settle(env, 400)


def test_toy_basket_is_loose_it_slides_and_tips():
    env = _env("toy_basket_placement", seed=0)
    assert env.model.joint("basket/free").type == mujoco.mjtJoint.mjJNT_FREE
    _settle(env, 50)
    assert toy_mod.basket_stable(env.view, env.layout)
    _, oy = toy_mod.BASKET.outer_half
    rim = toy_mod.BASKET.rim
    # Pushed sideways low down: it slides, upright, but no longer stands where it stood.
    _push_basket(env, [0.0, -oy, 0.005], np.array([0.0, 25.0, 0.0]), 60)
    assert baskets.tilt(env.view, "basket") < toy_mod.STABLE_TILT and not toy_mod.basket_stable(env.view, env.layout)
    # The same shove at the rim, as an arm swinging into the wall: knocked over.
    env = _env("toy_basket_placement", seed=0)
    _settle(env, 50)
    _push_basket(env, [0.0, -oy, rim], np.array([0.0, 25.0, 0.0]), 60)
    assert baskets.tilt(env.view, "basket") > baskets.SPILL_TILT
    # A finger caught under the rim as the arm rises: 5 N up at one wall for 0.2 s turns it over.
    env = _env("toy_basket_placement", seed=0)
    _settle(env, 50)
    _push_basket(env, [0.0, oy, rim], np.array([0.0, 0.0, 5.0]), 100)
    assert baskets.tilt(env.view, "basket") > baskets.SPILL_TILT


def test_toy_basket_rubric_latches_through_the_tracker():
    env = _env("toy_basket_placement", seed=3)
    tracker = RubricTracker(env.task, env.layout)
    name = toy_mod.toy_names(env.layout)[0]
    half = toy_mod.TOYS[env.layout.params["kinds"][0]].half_height
    _set_free(env, name, _in_basket_pos(env, [0.0, 0.0], toy_mod.BASKET.floor + half + 0.001))
    assert [e.key for e in tracker.update(env.view, 1)] == ["toy_1"]
    _set_free(env, name, [*env.layout.params["toys"][0], Z + half])  # taken out again: stays scored
    assert tracker.update(env.view, 2) == [] and tracker.score == 2.0


def test_fruit_basket_scores_only_the_named_fruits():
    env = _env("fruit_basket_placement", seed=4)
    p = env.layout.params
    targets = p["targets"]
    wrong = [k for k in p["fruits"] if k not in targets]
    floor = fruit_mod.BASKET.floor

    def drop(kind: str, xy) -> None:
        _set_free(
            env,
            kind,
            _in_basket_pos(env, xy, floor + objects.FRUITS[kind].rest_height + 0.002),
            env.view.body_rot("basket"),
        )

    drop(wrong[0], [0.0, 0.0])
    _settle(env)
    assert _eval(env) == set()  # a distractor in the basket scores nothing
    for kind, xy in zip(targets, baskets.slots(fruit_mod.BASKET, 3)):
        drop(kind, xy)
    _settle(env)
    assert _eval(env) == {"fruit_1", "fruit_2", "fruit_3"}  # no retract while a distractor is in there
    _set_free(env, wrong[0], [*p["fruits"][wrong[0]], Z + objects.FRUITS[wrong[0]].rest_height])
    _settle(env)
    assert _eval(env) == {"fruit_1", "fruit_2", "fruit_3", "retract"}
    # A named fruit hovering high over the basket is not in it.
    _set_free(env, targets[1], _in_basket_pos(env, [0.0, 0.0], fruit_mod.BASKET.rim + 0.1))
    assert "fruit_2" not in _eval(env)


def test_shape_sorting_scores_shapes_on_their_own_marks():
    env = _env("shape_sorting", seed=5)
    patches = env.layout.params["patches"]
    cube, cyl, prism = shape_mod.SHAPES
    # Each object on another shape's mark: nothing.
    for a, b in ((cube, cyl), (cyl, prism), (prism, cube)):
        _set_free(env, f"obj_{a}", [*patches[b], Z + shape_mod.HALF])
    _settle(env)
    assert _eval(env) == set()
    for s in shape_mod.SHAPES:
        _set_free(
            env,
            f"obj_{s}",
            [patches[s][0] + 0.01, patches[s][1] - 0.01, Z + shape_mod.HALF],
            axis_angle_to_matrix([0, 0, 1], 0.5),
        )
    _settle(env)
    assert _eval(env) == {"place_cube", "place_cylinder", "place_prism", "retract"}
    _set_free(env, "obj_prism", [*patches[prism], Z + 0.15])  # carried over its mark, not placed
    assert "place_prism" not in _eval(env)


def test_shape_sorting_objects_differ_only_in_shape():
    env = _env("shape_sorting", seed=0)
    m = env.model
    rgba = {tuple(m.geom_rgba[g]) for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name.startswith("obj_")}
    assert len(rgba) == 1
    types = {s: m.geom_type[m.body(f"obj_{s}").geomadr[0]] for s in shape_mod.SHAPES}
    assert types == {
        "cube": mujoco.mjtGeom.mjGEOM_BOX,
        "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
        "prism": mujoco.mjtGeom.mjGEOM_MESH,
    }
    # The prism's triangular ends are parallel, PRISM_LENGTH apart along body x: what the fingers pinch.
    g = m.body("obj_prism").geomadr[0]
    mesh = m.geom_dataid[g]
    verts = m.mesh_vert[m.mesh_vertadr[mesh] : m.mesh_vertadr[mesh] + m.mesh_vertnum[mesh]]  # (6, 3) geom frame
    body_frame = verts @ quat_to_matrix(m.geom_quat[g]).T + m.geom_pos[g]
    ends = np.round(body_frame[:, 0], 5)
    assert sorted(set(ends)) == pytest.approx([-shape_mod.PRISM_LENGTH / 2, shape_mod.PRISM_LENGTH / 2])
    assert np.count_nonzero(ends > 0) == 3


# --- experts -----------------------------------------------------------------------------------------

EXPERT_RUNS = [
    ("object_to_basket", "aloha", 0),
    ("toy_basket_placement", "aloha", 1),
    ("fruit_basket_placement", "aloha", 2),
    ("shape_sorting", "aloha", 3),
    ("toy_basket_placement", "mobile_aloha", 4),
]


@pytest.mark.parametrize(("task", "robot", "seed"), EXPERT_RUNS)
def test_expert_reaches_the_bar(task, robot, seed):
    env = _env(task, seed, robot)
    expert = env.task.expert(env.layout)
    while not env.done:
        env.step(expert.act(env.view))
    assert env.rubric.progress >= 90.0, env.rubric.timeline()
    assert np.all(np.isfinite(env.data.qpos)) and np.abs(env.data.qvel).max() < 50.0
    if task == "toy_basket_placement":
        assert toy_mod.basket_stable(env.view, env.layout)


def _actions(expert, env, n: int) -> np.ndarray:
    out = []
    for _ in range(n):
        a = expert.act(env.view)
        env.step(a)
        out.append(a)
    return np.array(out)


def test_basket_expert_clones_independently():
    """A clone run ahead on another env leaves the original where it was (the expert oracle relies on it)."""
    a, b, reference = (_env("toy_basket_placement", 0) for _ in range(3))
    original = a.task.expert(a.layout)
    first = _actions(original, a, 40)
    ahead = clone_expert(original)
    b.set_physics_state(a.physics_state())
    _actions(ahead, b, 120)  # the clone picks a toy: its grasp caches and turn counter move
    expected = _actions(reference.task.expert(reference.layout), reference, 80)
    again = _actions(original, a, 40)
    np.testing.assert_allclose(np.concatenate([first, again]), expected, atol=1e-9)
