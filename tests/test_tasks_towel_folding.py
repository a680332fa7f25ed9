"""Towel folding (two MuJoCo 2D flex towels with corner tabs).

Rubrics are checked on hand-placed states: the towels' vertices posed straight into spread, folded,
dog-eared, crumpled and placed configurations; layouts for determinism and variety; the towel's
rest shape for being the flat grid (so the dog-eared start is a true fold, not a new rest shape);
the scene for staying finite; the scripted expert for the progress it reaches.
"""

from __future__ import annotations

import json

import mujoco
import numpy as np

import sim.tasks.towel_folding as tf
from sim import scene
from sim.env import make_env
from sim.tasks import flex
from sim.tasks.base import get_task

Z = scene.TABLE_HEIGHT
TASK = "towel_folding"


def _env(seed: int = 0):
    return make_env("aloha", TASK, seed=seed, fps=20, image_size=(32, 32))


def _eval(env, scored=()) -> set[str]:
    return env.task.evaluate(env.view, env.layout, frozenset(scored))


def _set_towel(env, towel: str, points) -> None:
    """Move the towel's vertices (three world-aligned slides each) to world ``points`` (N*N, 3), at rest."""
    for name, p in zip(flex.vertex_names(towel, tf.N * tf.N), np.asarray(points), strict=True):
        body = env.model.body(name)
        for axis in range(3):
            joint = body.jntadr[0] + axis
            env.data.qpos[env.model.jnt_qposadr[joint]] = p[axis] - body.pos[axis]
            env.data.qvel[env.model.jnt_dofadr[joint]] = 0.0
    mujoco.mj_forward(env.model, env.data)


def _flat(xy_origin, yaw: float = 0.0) -> np.ndarray:
    """(N*N, 3) a spread towel lying on the table."""
    return np.c_[tf.grid(xy_origin, yaw), np.full(tf.N * tf.N, Z + tf.RADIUS)]


def _folded(flat: np.ndarray, layered: bool = True) -> np.ndarray:
    """(N*N, 3) ``flat`` folded in half on the diagonal 0 - N*N-1: the side j > i laid over the other."""
    pts = flat.copy()
    top = [i * tf.N + j for i in range(tf.N) for j in range(tf.N) if j > i]
    pts[top, :2] = flat[tf.MIRROR[top], :2]
    pts[top, 2] = Z + (3 * tf.RADIUS if layered else tf.RADIUS)
    return pts


def _mat_origin(env, k: int) -> np.ndarray:
    """Corner 0 of a flat towel whose folded triangle sits in the middle of towel ``k``'s half of the mat."""
    half = (tf.N - 1) * tf.SPACING
    centroid = np.array([half * 2 / 3, half / 3])  # the folded triangle's middle, towel frame (yaw 0)
    return tf.mat_half_centre(env.layout, k) - centroid


# --- rubric table, layouts, instructions ---------------------------------------------------------------


def test_rubric_points_follow_the_report():
    t = get_task(TASK)
    assert [s.points for s in t.steps] == [1, 1.5, 1.5, 1] * 2
    assert [s.key for s in t.steps] == [f"{k}_{n}" for n in (1, 2) for k in ("pick_up", "spread", "fold", "place")]
    assert sum(s.points for s in t.steps) == 10.0 and t.category == "deformable" and t.title == "Towel Folding"


def test_layout_is_seeded_and_varies():
    t = get_task(TASK)
    assert t.sample_layout(3).params == t.sample_layout(3).params
    layouts = [t.sample_layout(s).params for s in range(6)]
    assert all(a != b for i, a in enumerate(layouts) for b in layouts[i + 1 :])
    json.dumps(layouts)
    for p in layouts:
        assert {w["flap"] for w in p["towels"].values()} <= {tf.CORNERS[1], tf.CORNERS[3]}
        assert p["towels"]["towel_1"]["origin"][1] > 0 > p["towels"]["towel_2"]["origin"][1]  # one per arm


def test_instructions_have_steps_and_paraphrases():
    t = get_task(TASK)
    ins = t.instruction(t.sample_layout(0))
    assert ins.goal and len(ins.steps) == len(t.steps) and len(ins.paraphrases) >= 2
    assert ins.goal not in ins.paraphrases


def test_towel_rest_shape_is_the_flat_grid_and_the_start_is_dog_eared():
    env = _env(1)
    lengths = env.model.flexedge_length0
    assert np.all(np.isclose(lengths, tf.SPACING, atol=2e-3) | np.isclose(lengths, tf.SPACING * np.sqrt(2), atol=2e-3))
    mujoco.mj_step(env.model, env.data, nstep=50)
    for towel in tf.TOWELS:
        verts = flex.vertices(env.view, towel)
        assert not tf.is_spread(verts) and tf.signed_area(verts) < 0.7 * tf.AREA
    assert _eval(env) == set()  # nothing scores at the start


# --- predicates on hand-placed states ------------------------------------------------------------------


def test_spread_needs_the_towel_flat_and_fully_open():
    env = _env(0)
    _set_towel(env, "towel_1", _flat([0.35, 0.08], 0.3))
    assert _eval(env) == {"spread_1"}
    dog_eared = tf.flapped(tf.grid([0.35, 0.08], 0.3), tf.CORNERS[1]) + [0.0, 0.0, Z]
    _set_towel(env, "towel_1", dog_eared)
    assert _eval(env) == set()
    lifted = _flat([0.35, 0.08], 0.3)
    lifted[tf.CORNERS[2], 2] += 0.06  # a corner in the air: open, but not lying flat
    _set_towel(env, "towel_1", lifted)
    assert _eval(env) == set()


def test_crumpled_towel_scores_nothing():
    env = _env(0)
    rng = np.random.default_rng(0)
    flat = _flat([0.35, 0.08])
    centre = flat.mean(axis=0)
    crumpled = centre + (flat - centre) * 0.35 + rng.normal(0.0, 0.01, flat.shape) * [1, 1, 0]  # bunched up
    crumpled[:, 2] = Z + tf.RADIUS + rng.uniform(0.0, 0.02, len(flat))
    _set_towel(env, "towel_1", crumpled)
    assert _eval(env, {"spread_1"}) == set()


def test_fold_needs_mirrored_halves_layered_after_a_spread():
    env = _env(0)
    flat = _flat([0.35, 0.08])
    _set_towel(env, "towel_1", _folded(flat))
    assert _eval(env) == set()  # folded, but never seen spread
    assert _eval(env, {"spread_1"}) == {"fold_1"}
    _set_towel(env, "towel_1", _folded(flat, layered=False))  # the halves interpenetrating: not a fold
    assert _eval(env, {"spread_1"}) == set()
    half_done = _folded(flat)
    half_done[tf.CORNERS[1], :2] += [0.0, 0.05]  # the folded corner 5 cm short of its partner
    _set_towel(env, "towel_1", half_done)
    assert _eval(env, {"spread_1"}) == set()


def test_place_needs_the_folded_towel_on_its_half_of_the_mat():
    env = _env(2)
    scored = {"spread_1", "fold_1", "spread_2", "fold_2"}
    on_mat = _folded(_flat(_mat_origin(env, 1)))
    _set_towel(env, "towel_1", on_mat)
    assert "place_1" in _eval(env, scored)
    assert _eval(env) == set()  # never seen spread, so never folded: not placed either
    _set_towel(env, "towel_1", _flat(_mat_origin(env, 1)))  # on the mat but spread, not folded
    assert "place_1" not in _eval(env, scored)
    _set_towel(env, "towel_1", _folded(_flat(_mat_origin(env, 2))))  # on the other towel's half
    assert "place_1" not in _eval(env, scored)
    _set_towel(env, "towel_2", _folded(_flat(_mat_origin(env, 2))))
    assert "place_2" in _eval(env, scored)
    _set_towel(env, "towel_1", on_mat + [0.0, 0.0, 0.1])  # folded over the mat but in the air
    assert "place_1" not in _eval(env, scored)


def test_pick_up_needs_a_tab_held():
    env = _env(0)
    lifted = _flat([0.35, 0.08])
    lifted[:, 2] += 0.05  # the whole towel in the air, but nothing holds it
    _set_towel(env, "towel_1", lifted)
    assert "pick_up_1" not in _eval(env)
    assert tf.holder(env.view, "towel_1") is None


# --- stability and the expert --------------------------------------------------------------------------


def test_scene_stays_finite_for_a_whole_episode_left_alone():
    env = _env(3)
    mujoco.mj_step(env.model, env.data, nstep=env.substeps * env.task.max_steps)  # the servos hold the rest pose
    assert np.all(np.isfinite(env.data.qpos)) and np.all(np.isfinite(env.data.qvel))
    for towel in tf.TOWELS:
        verts = flex.vertices(env.view, towel)
        assert (
            np.all(np.abs(verts[:, 2] - Z) < 0.03)
            and np.abs(verts[:, :2] - env.layout.params["towels"][towel]["origin"]).max() < 0.3
        )


def test_expert_picks_up_spreads_and_folds_both_towels():
    """The expert's bar on this seed: pick up, spread and fold both towels (80); placing is not reached."""
    env = _env(0)
    expert = env.task.expert(env.layout)
    while not env.done and not expert.done:
        env.step(expert.act(env.view))
        assert np.all(np.isfinite(env.data.qpos))
    assert env.rubric.progress >= 80.0, env.rubric.timeline()
