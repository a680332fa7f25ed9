"""Table setting: a flex napkin folded by its hem bar, a pushed plate, cutlery and a cup laid around it.

Rubrics are checked on hand-placed states (props and napkin vertices posed straight into goal and
non-goal configurations, a folded and an unfolded napkin among them); layouts for determinism and
variety; the scene for staying finite over a whole episode; the scripted expert for its progress.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import sim.tasks.table_setting as ts
from sim import scene
from sim.env import make_env
from sim.tasks import flex
from sim.tasks.base import get_task
from sim.tasks.objects import yaw_quat

Z = scene.TABLE_HEIGHT
ALL = {s.key for s in get_task("table_setting").steps}


def _env(seed: int = 0):
    return make_env("aloha", "table_setting", seed=seed, fps=20, image_size=(32, 32))


def _eval(env, scored=()) -> set[str]:
    return env.task.evaluate(env.view, env.layout, frozenset(scored))


def _place(env, body: str, xyz, yaw: float = 0.0, quat=None) -> None:
    adr = env.model.joint(f"{body}/free").qposadr[0]
    env.data.qpos[adr : adr + 3] = xyz
    env.data.qpos[adr + 3 : adr + 7] = yaw_quat(yaw) if quat is None else quat
    mujoco.mj_forward(env.model, env.data)


def _set_napkin(env, points) -> None:
    """Move the napkin's vertices (three world-aligned slides each) to world ``points`` (N * N, 3)."""
    for name, p in zip(flex.vertex_names("napkin", ts.N * ts.N), np.asarray(points), strict=True):
        body = env.model.body(name)
        for axis in range(3):
            joint = body.jntadr[0] + axis
            env.data.qpos[env.model.jnt_qposadr[joint]] = p[axis] - body.pos[axis]
    mujoco.mj_forward(env.model, env.data)


def _flat_napkin(env) -> np.ndarray:
    mat = np.asarray(env.layout.params["mat"])
    return ts.napkin_grid(mat + ts.NAPKIN_OFFSET, env.layout.params["napkin_yaw"])


def _folded_napkin(env) -> np.ndarray:
    """(N * N, 3) the flat napkin with its near half turned over onto the far half, one layer up."""
    grid = _flat_napkin(env).reshape(ts.N, ts.N, 3).copy()
    for i in range(ts.N // 2):
        grid[i] = grid[ts.N - 1 - i] + [0.0, 0.0, 2 * ts.RADIUS]
    return grid.reshape(-1, 3)


def _goal(env, name: str) -> tuple[np.ndarray, float]:
    (dx, dy), yaw = ts.GOALS[name]
    return np.asarray(env.layout.params["mat"]) + [dx, dy], yaw


def _set_table(env) -> None:
    """Everything in its place, the hem bar lying on the folded napkin, the arms at rest."""
    mat = np.asarray(env.layout.params["mat"])
    _place(env, "plate", [*mat, Z])
    for name in ts.CUTLERY:
        xy, yaw = _goal(env, name)
        _place(env, name, [*xy, Z], yaw)
    xy, _ = _goal(env, "cup")
    _place(env, "cup", [*xy, Z + ts.CUP_HALF_HEIGHT])
    folded = _folded_napkin(env)
    _place(env, "napkin_hem", [*folded[list(ts.FAR_EDGE), :2].mean(axis=0), Z + 0.02])
    _set_napkin(env, folded)


# --- rubric table, layouts, instructions -------------------------------------------------------------


def test_rubric_points_follow_the_report():
    t = get_task("table_setting")
    assert [s.points for s in t.steps] == [2, 1, 1, 1, 1, 1, 1, 1, 1]  # fold (2), 7 placements, retract
    assert sum(s.points for s in t.steps) == 10.0 and len(ALL) == len(t.steps)
    assert t.category == "deformable" and t.title == "Table Setting"


def test_layout_is_seeded_and_varies():
    t = get_task("table_setting")
    assert t.sample_layout(3).params == t.sample_layout(3).params
    layouts = [t.sample_layout(s).params for s in range(6)]
    assert all(a != b for i, a in enumerate(layouts) for b in layouts[i + 1 :])


def test_instructions_have_steps_and_paraphrases():
    t = get_task("table_setting")
    ins = t.instruction(t.sample_layout(0))
    assert ins.goal and len(ins.steps) == len(t.steps) and len(ins.paraphrases) >= 2
    assert ins.goal not in ins.paraphrases


def test_nothing_scores_at_the_start():
    env = _env()
    mujoco.mj_step(env.model, env.data, nstep=50)
    assert _eval(env) == set()
    assert not ts.napkin_folded(env.view)


# --- hand-placed states ------------------------------------------------------------------------------


def test_a_set_table_scores_every_step():
    env = _env(seed=2)
    _set_table(env)
    assert _eval(env) == ALL  # the arms are at rest, holding nothing: retract too


def test_an_unfolded_napkin_scores_no_fold():
    env = _env(seed=1)
    _set_table(env)
    _set_napkin(env, _flat_napkin(env))
    assert _eval(env) == ALL - {"retract", "fold_napkin", "napkin"}  # retract waits for the fold


def test_a_napkin_folded_by_one_corner_only_is_not_folded():
    env = _env(seed=1)
    _set_table(env)
    pts = _flat_napkin(env)
    pts[0] = pts[ts.N * (ts.N - 1)] + [0.0, 0.0, 2 * ts.RADIUS]  # a hem corner laid onto the far corner
    _set_napkin(env, pts)
    assert "fold_napkin" not in _eval(env)


def test_a_folded_napkin_off_its_place_scores_the_fold_only():
    env = _env(seed=0)
    _set_table(env)
    _set_napkin(env, _folded_napkin(env) + [0.0, -0.3, 0.0])  # folded, but on the other side of the plate
    done = _eval(env)
    assert "fold_napkin" in done and "napkin" not in done


def test_misplaced_props_do_not_score():
    env = _env(seed=4)
    _set_table(env)
    mat = np.asarray(env.layout.params["mat"])
    fork_xy, _ = _goal(env, "fork")
    _place(env, "fork", [*fork_xy, Z], np.pi / 2)  # in its spot but turned across
    knife_xy, _ = _goal(env, "knife")
    _place(env, "knife", [*(fork_xy + [0.0, 0.03]), Z])  # on the fork's side
    _place(env, "plate", [*(mat + [-0.08, 0.0]), Z])  # short of the mat
    cup_xy, _ = _goal(env, "cup")
    _place(env, "cup", [*cup_xy, Z + ts.CUP_RADIUS], quat=[np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])
    done = _eval(env)
    assert done & {"fork", "knife", "plate", "cup"} == set()
    assert {"spoon", "dessert_spoon", "fold_napkin"} <= done


def test_retract_needs_every_other_step():
    env = _env(seed=0)
    _set_table(env)
    _place(env, "cup", [0.62, 0.0, Z + ts.CUP_HALF_HEIGHT])  # still on the table, not at the top right
    assert "retract" not in _eval(env, ALL - {"retract", "cup"})


# --- the expert's episode ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def episode():
    """The expert's whole episode on seed 0, run on past success up to ``max_steps``."""
    env = _env(seed=0)
    expert = env.task.expert(env.layout)
    finite = True
    while env.frame < env.task.max_steps:
        env.step(expert.act(env.view))
        finite &= bool(np.all(np.isfinite(env.data.qpos)) and np.abs(env.data.qvel).max() < 20.0)
    return env, finite


def test_scene_stays_finite_for_a_whole_episode(episode):
    env, finite = episode
    assert finite and env.frame == env.task.max_steps
    edges = np.linalg.norm(np.diff(flex.vertices(env.view, "napkin").reshape(ts.N, ts.N, 3), axis=1), axis=-1)
    assert edges.max() < 1.1 * ts.SPACING  # the napkin did not tear or stretch


def test_expert_reaches_the_bar(episode):
    env, _ = episode
    assert env.rubric.progress >= 90.0, env.rubric.timeline()
    assert "fold_napkin" in {e["key"] for e in env.rubric.timeline()}
