"""Ordering and arranging tasks: number ordering, object matching, flower arranging, package sorting.

Rubrics are checked on hand-placed states (props posed straight into goal and non-goal configurations,
a prop closed into an arm's fingers for "grasp" / "pick up"); layouts for determinism, variety and
what each task's semantics need; the printed labels on their own; the scripted experts for the
90-progress bar and for cloning independently.
"""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest
from task_helpers import evaluate_now as _eval
from task_helpers import set_free as _set_free
from task_helpers import settle as _settle

import sim.tasks.flower_arranging as flower_mod
import sim.tasks.number_ordering as number_mod
import sim.tasks.object_matching as match_mod
import sim.tasks.package_sorting as package_mod
from sim import scene
from sim.env import make_env
from sim.rotations import axis_angle_to_matrix
from sim.tasks import labels
from sim.tasks.base import MAX_SCORE, SimError, get_task
from sim.tasks.clone import clone_expert

TASKS = ("number_ordering", "object_matching", "flower_arranging", "package_sorting")
REPORT = {
    "number_ordering": ("Number Ordering", "semantic", [1.0] * 7 + [3.0]),
    "object_matching": ("Object Matching", "semantic", [2.0, 2.5] * 2 + [1.0]),
    "flower_arranging": ("Flower Arranging", "long-horizon", [1.5, 1.5] * 3 + [1.0]),
    # The report gives only "per pkg: pick up, place, barcode up; 6 packages": 10/6 each, split 0.5/0.5/(2/3).
    "package_sorting": ("Package Sorting", "long-horizon", [0.5, 0.5, 2.0 / 3.0] * 6),
}
Z = scene.TABLE_HEIGHT


def _env(task: str, seed: int = 0, robot: str = "aloha"):
    return make_env(robot, task, seed=seed, fps=20, image_size=(32, 32))


def _close_on(env, arm: str, body: str, pos, rot, ticks: int = 15) -> None:
    """Pose ``body`` between ``arm``'s open fingers and close them, gravity off so it cannot drop meanwhile."""
    _set_free(env, body, pos, rot)
    gravity = env.model.opt.gravity.copy()
    env.model.opt.gravity[:] = 0.0
    action = np.zeros(26)
    action[[3, 7, 13, 17]] = 1.0  # identity rotations for both arms
    action[9 if arm == "left" else 19] = 0.0  # this arm closes, the other stays open
    action[19 if arm == "left" else 9] = 1.0
    try:
        for _ in range(ticks):
            env.step(action)
    finally:
        env.model.opt.gravity[:] = gravity


def _ee_frame(env, arm: str) -> tuple[np.ndarray, np.ndarray]:
    return env.view.ee_pose(arm)  # world (pos (3,), rot (3, 3)): x approach, y closing


# --- rubric tables, layouts, instructions ------------------------------------------------------------


@pytest.mark.parametrize("task", TASKS)
def test_rubric_follows_the_report(task):
    t = get_task(task)
    title, category, points = REPORT[task]
    assert t.title == title and t.category == category
    assert [s.points for s in t.steps] == pytest.approx(points, abs=1e-12)
    assert abs(sum(s.points for s in t.steps) - MAX_SCORE) < 1e-6
    assert len({s.key for s in t.steps}) == len(t.steps)
    assert set(t.robots) == ({"aloha", "mobile_aloha"} if task == "object_matching" else {"aloha"})


def test_package_points_are_a_sixth_of_ten_each():
    t = get_task("package_sorting")
    for k in range(1, 7):
        per = sum(t.step(f"{kind}_{k}").points for kind in ("pick", "place", "barcode"))
        assert per == pytest.approx(10.0 / 6.0, abs=1e-12)
    assert t.step("barcode_1").points > t.step("pick_1").points


@pytest.mark.parametrize("task", TASKS)
def test_layout_is_seeded_varies_and_is_json(task):
    t = get_task(task)
    assert t.sample_layout(3).params == t.sample_layout(3).params
    layouts = [t.sample_layout(s).params for s in range(6)]
    assert all(a != b for i, a in enumerate(layouts) for b in layouts[i + 1 :])
    for p in layouts:
        assert json.loads(json.dumps(p)) == p


@pytest.mark.parametrize("task", TASKS)
def test_instructions_have_steps_and_paraphrases(task):
    t = get_task(task)
    ins = t.instruction(t.sample_layout(0))
    assert ins.goal and len(ins.steps) >= len(t.steps) - 3 and len(ins.paraphrases) >= 2
    assert ins.goal not in ins.paraphrases and len(set(ins.paraphrases)) == len(ins.paraphrases)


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
        assert touching == [], (task, seed, touching)
        _settle(env, 50)
        assert _eval(env) == set(), (task, seed)


# --- printed labels ----------------------------------------------------------------------------------


def test_number_images_differ_and_mark_upside_down_twins():
    imgs = {n: labels.number_image(n) for n in (1, 6, 9, 12, 19)}
    assert all(img.shape == (128, 96, 3) and img.dtype == np.uint8 for img in imgs.values())
    assert len({img.tobytes() for img in imgs.values()}) == len(imgs)
    # 6 and 9 (and 19 / 61) carry an underline; 12 does not read as another number turned over.
    assert labels._ambiguous_upside_down(6) and labels._ambiguous_upside_down(19)
    assert not labels._ambiguous_upside_down(12) and not labels._ambiguous_upside_down(8)
    with pytest.raises(SimError, match="0..99"):
        labels.number_image(100)


def test_barcodes_are_seeded_and_materials_compile():
    assert np.array_equal(labels.barcode_image(5), labels.barcode_image(5))
    assert not np.array_equal(labels.barcode_image(5), labels.barcode_image(6))
    spec = mujoco.MjSpec()
    with pytest.raises(SimError, match="uint8"):
        labels.add_image_material(spec, "bad", np.zeros((8, 8)))
    env = _env("number_ordering")
    rgb = mujoco.mjtTextureRole.mjTEXROLE_RGB
    assert env.model.ntex >= number_mod.N_CARDS and env.model.mat("card_0_face").texid[rgb] >= 0


def test_card_faces_read_upright_from_the_head_camera():
    """The digits' image 'up' points away from the head camera (+x), so a card at yaw 0 reads upright."""
    env = _env("number_ordering")
    geom = env.model.geom("card_0/face").id
    rot = env.data.geom_xmat[geom].reshape(3, 3)
    card_yaw = env.layout.params["card_yaw"][0]
    up = rot[:, 1]  # the texture's up is the label's local +y
    assert np.isclose(np.arctan2(up[1], up[0]), card_yaw, atol=1e-6)


# --- number ordering ---------------------------------------------------------------------------------


def test_pattern_order():
    numbers = [3, 8, 1, 6, 5]
    values = {p: [numbers[i] for i in number_mod.pattern_order(numbers, p)] for p in number_mod.PATTERNS}
    assert values == {
        "ascending": [1, 3, 5, 6, 8],
        "descending": [8, 6, 5, 3, 1],
        "odd_first": [1, 3, 5, 6, 8],
        "even_first": [6, 8, 1, 3, 5],
    }
    with pytest.raises(SimError, match="ascending"):
        number_mod.pattern_order(numbers, "random")


def test_number_layouts_cover_the_patterns_and_state_them():
    t = get_task("number_ordering")
    seen = set()
    for seed in range(16):
        layout = t.sample_layout(seed)
        p = layout.params
        assert len(set(p["numbers"])) == number_mod.N_CARDS
        assert p["order"] == number_mod.pattern_order(p["numbers"], p["pattern"])
        assert p["order"] != list(range(number_mod.N_CARDS))  # the cards start shuffled
        assert number_mod.PATTERNS[p["pattern"]] in t.instruction(layout).goal
        ys = [y for _, y in p["slots"]]
        assert ys == sorted(ys, reverse=True)  # slot 1 on the robot's left
        seen.add(p["pattern"])
    assert seen == set(number_mod.PATTERNS)


def _card_in_slot(env, card: int, slot: int, rot=None) -> None:
    x, y = env.layout.params["slots"][slot]
    _set_free(env, f"card_{card}", [x, y, Z + number_mod.CARD_HALF[2] + 0.0005], rot)


def test_number_rubric_on_placed_states():
    env = _env("number_ordering", seed=1)
    order = env.layout.params["order"]
    for k, i in enumerate(order):
        _card_in_slot(env, i, k)
    _settle(env)
    assert _eval(env) == {f"card_{k + 1}" for k in range(7)} | {"all_correct"}
    # Swap the cards of slots 2 and 5: those two slots and the bonus go.
    _card_in_slot(env, order[1], 4)
    _card_in_slot(env, order[4], 1)
    assert _eval(env) == {f"card_{k + 1}" for k in (0, 2, 3, 5, 6)}
    # The right card face down in its slot does not count; nor a card hovering above it.
    _card_in_slot(env, order[1], 1, axis_angle_to_matrix([1, 0, 0], np.pi))
    _card_in_slot(env, order[4], 4)
    _set_free(env, f"card_{order[0]}", [*env.layout.params["slots"][0], Z + 0.1])
    assert _eval(env) == {f"card_{k + 1}" for k in (4, 2, 3, 5, 6)}


# --- object matching ---------------------------------------------------------------------------------


def test_matching_layout_has_twins_and_one_attribute_distractors():
    t = get_task("object_matching")
    for seed in range(10):
        p = t.sample_layout(seed).params
        for k, model in enumerate(p["models"]):
            assert p["loose"][p["twins"][k]] == model
        for i, kind in enumerate(p["loose"]):
            if i in p["twins"]:
                continue
            assert kind not in p["models"]
            assert any((kind["shape"] == m["shape"]) != (kind["color"] == m["color"]) for m in p["models"])
        a, b = (m for m in p["models"])
        assert a["shape"] != b["shape"] and a["color"] != b["color"]


def test_matching_rubric_on_placed_states():
    env = _env("object_matching", seed=2)
    p = env.layout.params
    twin0, twin1 = (f"object_{i}" for i in p["twins"])
    distractor = next(f"object_{i}" for i in range(4) if i not in p["twins"])
    h = {f"object_{i}": match_mod.SHAPES[k["shape"]].half[2] for i, k in enumerate(p["loose"])}
    t0, t1 = (p["stations"][k]["target"] for k in range(2))
    # A distractor on pair 1's target, pair 1's twin on pair 2's target: nothing.
    _set_free(env, distractor, [*t0, Z + h[distractor] + 0.001])
    _set_free(env, twin0, [*t1, Z + h[twin0] + 0.001])
    _settle(env)
    assert _eval(env) == set()
    # Each twin beside its own model.
    _set_free(env, distractor, [0.4, 0.0, Z + h[distractor] + 0.001])
    _set_free(env, twin0, [*t0, Z + h[twin0] + 0.001])
    _set_free(env, twin1, [*t1, Z + h[twin1] + 0.001])
    _settle(env)
    # The arms are at rest (the twins were placed by hand), so retract holds as soon as both places do.
    assert _eval(env) == {"place_1", "place_2", "retract"}
    _set_free(env, twin1, [0.4, 0.15, Z + h[twin1] + 0.001])
    assert _eval(env) == {"place_1"} and "retract" in _eval(env, {"place_2"})


def _across_fingers(ee_rot: np.ndarray) -> np.ndarray:
    """A prop orientation with its narrow body x along the closing axis and its z along the approach."""
    return np.column_stack([ee_rot[:, 1], ee_rot[:, 2], ee_rot[:, 0]])


def test_matching_grasp_needs_the_twin_in_the_fingers():
    env = _env("object_matching", seed=2)
    p = env.layout.params
    distractor = next(f"object_{i}" for i in range(4) if i not in p["twins"])
    ee, rot = _ee_frame(env, "left")
    _close_on(env, "left", distractor, ee, _across_fingers(rot))
    assert env.view.is_grasped("left", distractor) and _eval(env) == set()
    env = _env("object_matching", seed=2)
    twin = f"object_{p['twins'][1]}"
    ee, rot = _ee_frame(env, "right")
    _close_on(env, "right", twin, ee, _across_fingers(rot))
    assert env.view.is_grasped("right", twin) and _eval(env) == {"grasp_2"}


# --- flower arranging --------------------------------------------------------------------------------


def _stand_in_vase(env, flower: str, tilt: float = 0.0, offset=(0.0, 0.0)) -> None:
    vx, vy = env.layout.params["vase"]
    up = axis_angle_to_matrix([0, 1, 0], -np.pi / 2)  # body x (stem end -> head) straight up
    rot = axis_angle_to_matrix([1, 0, 0], tilt) @ up
    _set_free(env, flower, [vx + offset[0], vy + offset[1], Z + flower_mod.VASE.floor + 0.002], rot)


def test_flower_rubric_on_placed_states():
    env = _env("flower_arranging", seed=1)
    _stand_in_vase(env, "flower_1")
    _stand_in_vase(env, "flower_2", tilt=np.deg2rad(20.0), offset=(0.012, 0.0))
    assert _eval(env) == {"place_1", "place_2"}
    # Tipped past "roughly upright", or standing just outside the vase: not placed.
    _stand_in_vase(env, "flower_1", tilt=np.deg2rad(60.0))
    vx, vy = env.layout.params["vase"]
    _set_free(env, "flower_2", [vx + 0.06, vy, Z + 0.001], axis_angle_to_matrix([0, 1, 0], -np.pi / 2))
    assert _eval(env) == set()
    done = {"place_1", "place_2", "place_3"}
    assert "retract" in _eval(env, done) and "retract" not in _eval(env, done - {"place_1"})


def test_flower_dropped_into_the_vase_counts_once_it_rests_there():
    env = _env("flower_arranging", seed=1)
    vx, vy = env.layout.params["vase"]
    up = axis_angle_to_matrix([0, 1, 0], -np.pi / 2)
    _set_free(env, "flower_3", [vx + 0.01, vy, Z + flower_mod.VASE.height + 0.03], up)
    assert "place_3" not in _eval(env)  # above the rim
    mujoco.mj_step(env.model, env.data, nstep=500)
    assert "place_3" in _eval(env)
    assert np.all(np.isfinite(env.data.qpos))


def test_flower_grasp_needs_the_stem_lifted_in_the_fingers():
    env = _env("flower_arranging", seed=1)
    ee, rot = _ee_frame(env, "left")
    # The stem across the fingers (along EE z), held at its grasp point.
    stem = np.column_stack([rot[:, 2], rot[:, 0], np.cross(rot[:, 2], rot[:, 0])])
    _close_on(env, "left", "flower_2", ee - flower_mod.GRIP_AT * rot[:, 2], stem)
    assert env.view.is_grasped("left", "flower_2")
    assert _eval(env) == {"grasp_2"}


def test_flowers_lie_towards_their_arm():
    t = get_task("flower_arranging")
    for seed in range(10):
        p = t.sample_layout(seed).params
        sides = {np.sign(gy) for _, gy, _ in p["flowers"]}
        assert sides == {-1.0, 1.0}  # both arms get a flower
        for _, gy, yaw in p["flowers"]:
            head = np.array([np.cos(yaw), np.sin(yaw)])
            assert head[1] * np.sign(gy) < -0.5  # the head points towards the table's middle


# --- package sorting ---------------------------------------------------------------------------------


def test_package_layout_starts_some_barcodes_down_on_both_sides():
    t = get_task("package_sorting")
    for seed in range(10):
        down = t.sample_layout(seed).params["down"]
        assert 2 <= sum(down) <= 4 and any(down[:3]) and any(down[3:])
    env = _env("package_sorting", seed=0)
    for k, down in enumerate(env.layout.params["down"]):
        assert package_mod.barcode_up(env.view, f"package_{k + 1}") is not down


def test_package_rubric_on_placed_states():
    env = _env("package_sorting", seed=0)
    ax, ay = env.layout.params["area"]
    h = package_mod.PKG_HALF[2]
    flipped = axis_angle_to_matrix([1, 0, 0], np.pi)
    _set_free(env, "package_1", [ax - 0.09, ay + 0.07, Z + h + 0.001])
    _set_free(env, "package_2", [ax + 0.09, ay + 0.07, Z + h + 0.001], flipped)
    # On its side (barcode facing the arm): placed, but the barcode is not up.
    _set_free(env, "package_3", [ax, ay - 0.07, Z + h + 0.001], axis_angle_to_matrix([0, 1, 0], np.pi / 2))
    _set_free(env, "package_4", [ax, ay + package_mod.AREA_HALF[1] + 0.08, Z + h + 0.001])  # beside the area
    _settle(env)
    assert _eval(env) == {"place_1", "barcode_1", "place_2", "place_3"}
    # Barcode up but hovering over the area (not set down): nothing.
    _set_free(env, "package_5", [ax + 0.09, ay - 0.07, Z + 0.2])
    assert not {"place_5", "barcode_5"} & _eval(env)


def test_package_pick_up_needs_it_lifted_in_the_fingers():
    env = _env("package_sorting", seed=0)
    ee, rot = _ee_frame(env, "right")
    # Fingers across the 5.2 cm faces (body y along the closing axis), the box just ahead of the palm.
    box = np.column_stack([rot[:, 0], rot[:, 1], np.cross(rot[:, 0], rot[:, 1])])
    _close_on(env, "right", "package_6", ee + 0.03 * rot[:, 0], box)
    assert env.view.is_grasped("right", "package_6")
    assert _eval(env) == {"pick_6"}


# --- experts -----------------------------------------------------------------------------------------

EXPERT_RUNS = [
    ("number_ordering", "aloha", 0),
    ("object_matching", "aloha", 1),
    ("object_matching", "mobile_aloha", 2),
    ("flower_arranging", "aloha", 2),
    ("package_sorting", "aloha", 0),
]


@pytest.mark.parametrize(("task", "robot", "seed"), EXPERT_RUNS)
def test_expert_reaches_the_bar(task, robot, seed):
    env = _env(task, seed, robot)
    expert = env.task.expert(env.layout)
    while not env.done:
        env.step(expert.act(env.view))
    assert env.rubric.progress >= 90.0, env.rubric.timeline()
    assert np.all(np.isfinite(env.data.qpos)) and np.abs(env.data.qvel).max() < 50.0


def _actions(expert, env, n: int) -> np.ndarray:
    out = []
    for _ in range(n):
        a = expert.act(env.view)
        env.step(a)
        out.append(a)
    return np.array(out)


def test_flower_expert_clones_independently():
    """A clone run ahead on another env leaves the original where it was (the expert oracle relies on it)."""
    a, b, reference = (_env("flower_arranging", 0) for _ in range(3))
    original = a.task.expert(a.layout)
    first = _actions(original, a, 40)
    ahead = clone_expert(original)
    b.set_physics_state(a.physics_state())
    _actions(ahead, b, 120)  # the clone picks and turns a flower: its caches and turn counter move
    expected = _actions(reference.task.expert(reference.layout), reference, 80)
    again = _actions(original, a, 40)
    np.testing.assert_allclose(np.concatenate([first, again]), expected, atol=1e-9)
