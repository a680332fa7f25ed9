"""Tabletop sorting, pressing and stacking tasks: block sorting, colour block sorting, fruit sorting,
switch pressing and ring stacking.

Rubrics on hand-placed states, seeded layouts, instructions, prop builders, placement and arm
primitives, and the scripted experts (aloha, and one on mobile_aloha).
"""

from __future__ import annotations

from collections import deque

import mujoco
import numpy as np
import pytest

from sim import scene
from sim.env import make_env
from sim.errors import SimError
from sim.rubric import RubricTracker
from sim.tasks import block_sorting, color_block_sorting, fruit_sorting, objects, ring_stacking
from sim.tasks.base import get_task
from sim.tasks.placement import scatter
from sim.tasks.primitives import ArmContext, Call, Setpoint, _ArmRunner, grasp_yaw, in_turns, top_down_rot

TASKS = ("block_sorting", "color_block_sorting", "fruit_sorting", "switch_pressing", "ring_stacking")
Z = scene.TABLE_HEIGHT


def place_body(env, body: str, pos, yaw: float = 0.0) -> None:
    """Teleport a free prop (at rest) and recompute kinematics and contacts."""
    adr = env.model.joint(f"{body}/free").qposadr[0]
    env.data.qpos[adr : adr + 3] = pos
    env.data.qpos[adr + 3 : adr + 7] = objects.yaw_quat(yaw)
    env.data.qvel[env.model.joint(f"{body}/free").dofadr[0] :][:6] = 0.0
    mujoco.mj_forward(env.model, env.data)


def evaluate(env, scored=frozenset()) -> set[str]:
    return env.task.evaluate(env.view, env.layout, frozenset(scored))


# -- rubric definitions ---------------------------------------------------------------------------


@pytest.mark.parametrize(
    "name, points",
    [
        ("block_sorting", [2.0] * 5),
        ("color_block_sorting", [3.0, 3.0, 3.0, 1.0]),
        ("fruit_sorting", [4.0, 5.0, 1.0]),
        ("switch_pressing", [3.0, 4.0, 3.0]),
        ("ring_stacking", [3.0, 3.0, 3.0, 1.0]),
    ],
)
def test_rubric_points_follow_the_report(name, points):
    task = get_task(name)
    assert [s.points for s in task.steps] == points
    assert task.robots == ("aloha", "mobile_aloha")


# -- layouts & instructions -----------------------------------------------------------------------


@pytest.mark.parametrize("name", TASKS)
def test_layout_is_deterministic_per_seed_and_varies_across_seeds(name):
    task = get_task(name)
    assert task.sample_layout(3).params == task.sample_layout(3).params
    layouts = [task.sample_layout(s).params for s in range(6)]
    assert all(a != b for i, a in enumerate(layouts) for b in layouts[i + 1 :])


@pytest.mark.parametrize("name", TASKS)
def test_instruction_has_goal_steps_and_paraphrases(name):
    task = get_task(name)
    ins = task.instruction(task.sample_layout(0))
    assert ins.goal and len(ins.steps) >= 2 and len(ins.paraphrases) >= 3
    assert len(set(ins.paraphrases) | {ins.goal}) == len(ins.paraphrases) + 1


def test_fruit_sorting_instruction_names_the_sampled_fruit_and_tray():
    task = get_task("fruit_sorting")
    targets = set()
    for seed in range(12):
        layout = task.sample_layout(seed)
        fruit, tray = layout.params["target"], layout.params["target_tray"]
        targets.add(fruit)
        ins = task.instruction(layout)
        assert fruit in ins.goal and f"{tray} tray" in ins.goal
        assert all(fruit in p for p in ins.paraphrases)
        assert fruit in layout.params["fruits"] and len(layout.params["fruits"]) == 3  # with two distractors
    assert len(targets) >= 3


def test_block_sorting_uses_every_colour():
    for seed in range(5):
        colors = get_task("block_sorting").sample_layout(seed).params["block_colors"]
        assert len(colors) == 5 and set(colors) == set(block_sorting.COLORS)


# -- rubric predicates on hand-placed states ------------------------------------------------------


def test_color_block_sorting_scores_matching_patches_and_retract():
    env = make_env("aloha", "color_block_sorting", seed=1, fps=20, image_size=(32, 32))
    assert evaluate(env) == set()
    patches = env.layout.params["patches"]
    # Red on the green patch scores nothing; each block on its own patch scores its step.
    place_body(env, "block_red", [*patches["green"], Z + color_block_sorting.BLOCK_HALF])
    assert evaluate(env) == set()
    for c in color_block_sorting.COLORS:
        place_body(env, f"block_{c}", [*patches[c], Z + color_block_sorting.BLOCK_HALF], yaw=0.3)
    assert evaluate(env) == {"place_red", "place_green", "place_blue", "retract"}
    # A block held high over its patch is carried, not placed.
    place_body(env, "block_blue", [*patches["blue"], Z + 0.15])
    assert "place_blue" not in evaluate(env)


def test_block_sorting_scores_blocks_in_their_colour_tray():
    env = make_env("aloha", "block_sorting", seed=2, fps=20, image_size=(32, 32))
    trays, colors = env.layout.params["trays"], env.layout.params["block_colors"]
    z = Z + block_sorting.TRAY_FLOOR + block_sorting.BLOCK_HALF
    wrong = next(c for c in block_sorting.COLORS if c != colors[0])
    place_body(env, "block_0", [*trays[wrong], z])
    assert evaluate(env) == set()
    for i, c in enumerate(colors):
        dx, dy = block_sorting.SLOTS[sum(1 for k in range(i) if colors[k] == c)]
        place_body(env, f"block_{i}", [trays[c][0] + dx, trays[c][1] + dy, z])
    assert evaluate(env) == {f"place_{i}" for i in range(5)}
    tracker = RubricTracker(env.task, env.layout)
    tracker.update(env.view, frame=7)
    assert tracker.progress == 100.0 and tracker.success


def test_fruit_sorting_scores_the_named_fruit_in_the_named_tray_only():
    env = make_env("aloha", "fruit_sorting", seed=4, fps=20, image_size=(32, 32))
    p = env.layout.params
    target, tray = p["target"], p["target_tray"]
    other_tray = next(c for c in p["trays"] if c != tray)
    distractor = next(k for k in p["fruits"] if k != target)
    rest = objects.FRUITS[target].rest_height
    floor = Z + fruit_sorting.TRAY_FLOOR
    place_body(env, distractor, [*p["trays"][tray], floor + objects.FRUITS[distractor].rest_height])
    place_body(env, target, [*p["trays"][other_tray], floor + rest])
    assert evaluate(env) == set()
    # Floating above the table is not a grasp: no finger holds it.
    place_body(env, target, [*p["fruits"][target], Z + rest + 0.1])
    assert evaluate(env) == set()
    place_body(env, target, [*p["trays"][tray], floor + rest])
    assert evaluate(env) == {"tray"}
    assert evaluate(env, scored={"grasp"}) == {"tray", "retract"}


def test_switch_counts_as_pressed_past_the_threshold_and_springs_back():
    env = make_env("aloha", "switch_pressing", seed=0, fps=20, image_size=(32, 32))
    adr = env.model.joint("switch/toggle").qposadr[0]
    lo, hi = env.model.jnt_range[env.model.joint("switch/toggle").id]
    assert np.isclose(lo, -objects.RockerSwitch().throw) and hi == 0.0  # radians, whatever the spec's angle unit
    assert evaluate(env) == set()
    env.data.qpos[adr] = 0.5 * lo
    mujoco.mj_forward(env.model, env.data)
    assert evaluate(env) == set()
    env.data.qpos[adr] = 0.95 * lo
    mujoco.mj_forward(env.model, env.data)
    assert evaluate(env) == {"press"}
    assert evaluate(env, scored={"move"}) == {"press", "retract"}
    # Let go, the preloaded spring returns the paddle to its raised stop.
    for _ in range(20):
        env.step(np.zeros(26))
    assert env.view.joint_pos("switch/toggle") > 0.2 * lo


def test_ring_stack_needs_the_pole_through_the_ring():
    env = make_env("aloha", "ring_stacking", seed=3, fps=20, image_size=(32, 32))
    px, py = env.layout.params["pole"]
    on_base = Z + ring_stacking.POLE_BASE_HEIGHT + ring_stacking.RING_HALF_HEIGHT
    place_body(env, "ring", [px + 0.12, py, Z + ring_stacking.RING_HALF_HEIGHT])
    assert evaluate(env) == set()
    place_body(env, "ring", [px, py, ring_stacking.pole_top() + 0.03])  # hovering over the top
    assert evaluate(env) == set()
    place_body(env, "ring", [px + 0.005, py, on_base], yaw=0.4)
    assert evaluate(env) == {"stack"}
    assert evaluate(env, scored={"grasp", "move"}) == {"stack", "retract"}


# -- builders and helpers -------------------------------------------------------------------------


def test_prop_builders_compile_with_mass_under_the_viperx_inertia_rule():
    spec = mujoco.MjSpec()
    spec.compiler.inertiagrouprange = [4, 5]  # as in the gym-aloha assets: group-0 geoms add no inertia
    w = spec.worldbody
    objects.add_ring(w, "ring", [0, 0, 0.1], 0.06, 0.007, "red", segments=4, mass=0.04)
    objects.add_ring(w, "collar", [0, 0.5, 0.1], 0.06, 0.006, "red", segments=4, height=0.024, mass=0.04)
    for i, kind in enumerate(objects.FRUITS):
        objects.add_fruit(w, kind, kind, [0.2 * (i + 1), 0, 0.1])
    objects.add_box(w, "box", [0, 0.3, 0.1], [0.02] * 3, "blue", mass=0.03)
    model = spec.compile()
    assert np.isclose(model.body("ring").mass[0], 0.04)
    assert np.isclose(model.body("box").mass[0], 0.03)
    assert all(model.body(k).mass[0] > 0.0 for k in objects.FRUITS)
    with pytest.raises(SimError, match="valid: apple"):
        objects.add_fruit(w, "x", "durian", [0, 0, 0])
    with pytest.raises(SimError, match="valid"):
        objects.color("mauve")


def test_scatter_keeps_props_apart_and_reports_crowding():
    rng = np.random.default_rng(0)
    pts = scatter(rng, 5, [0.0, 0.0], [0.3, 0.3], 0.08, avoid=[[0.15, 0.15]])
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(5)
    assert d.min() >= 0.08 and np.all(np.linalg.norm(pts - 0.15, axis=1) >= 0.08)
    with pytest.raises(SimError, match="could not place"):
        scatter(rng, 30, [0.0, 0.0], [0.1, 0.1], 0.08)


def test_top_down_rotation_and_grasp_yaw():
    r = top_down_rot(0.7)
    assert np.allclose(r.T @ r, np.eye(3)) and np.isclose(np.linalg.det(r), 1.0)
    assert np.allclose(r[:, 0], [0, 0, -1]) and np.allclose(r[:, 1], [np.cos(0.7), np.sin(0.7), 0])
    # A square block's faces repeat every 90 degrees: pick the pair nearest the reference.
    assert np.isclose(grasp_yaw(0.1, 1.5), 0.1 + np.pi / 2)
    assert np.isclose(grasp_yaw(0.1, -0.2), 0.1)


def test_in_turns_runs_steps_in_order_across_arms():
    log: list[str] = []
    scripts = in_turns(
        [
            ("left", [Call(lambda v: log.append("L1"))]),
            ("right", [Call(lambda v: log.append("R1"))]),
            {"left": [Call(lambda v: log.append("L2"))], "right": [Call(lambda v: log.append("R2"))]},
        ]
    )

    class _View:
        time = 0.0

    sp = Setpoint(np.zeros(3), np.eye(3), 1.0)
    runners = {arm: _ArmRunner(deque(s)) for arm, s in scripts.items()}
    for _ in range(4):  # ticks: right first each tick, so ordering comes from the turns alone
        for arm in ("right", "left"):
            runners[arm].advance(ArmContext(_View(), arm, sp, sp))
    assert log[:2] == ["L1", "R1"] and sorted(log[2:]) == ["L2", "R2"]
    with pytest.raises(SimError, match="valid"):
        in_turns([("middle", [])])


# -- experts --------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", TASKS)
def test_expert_reaches_the_bar(name):
    env = make_env("aloha", name, seed=0, fps=20, image_size=(32, 32))
    progress = []
    for seed in (0, 1):
        env.reset(seed)
        expert = env.task.expert(env.layout)
        while not env.done:
            env.step(expert.act(env.view))
        progress.append(env.rubric.progress)
    assert np.mean(progress) >= 90.0, progress


def test_expert_on_mobile_aloha():
    env = make_env("mobile_aloha", "color_block_sorting", seed=5, fps=20, image_size=(32, 32))
    expert = env.task.expert(env.layout)
    while not env.done:
        env.step(expert.act(env.view))
    assert env.rubric.success, env.rubric.timeline()
