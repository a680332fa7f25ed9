"""Sim core: robots, controller (mink IK), SimView and Env, with a tiny task registered here."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from sim import action_space as A
from sim import scene
from sim.env import STATE_NAMES, make_env
from sim.robots import build_robot, get_robot, robot_names
from sim.rotations import axis_angle_to_matrix, matrix_to_rot6d, rot6d_to_matrix, rotation_angle
from sim.tasks.base import Expert, Instruction, Layout, RubricStep, SimError, Task, register

BOX_HALF = 0.015


@register
class _LiftBox(Task):
    """A 3 cm box on the table; scored once it is 8 cm up."""

    name = "test_lift_box"
    title = "Test Lift Box"
    category = "rigid"
    description = "lift the red box"
    steps = (RubricStep("touch", 3.0, "touch the box"), RubricStep("lift", 7.0, "lift the box"))
    max_steps = 50

    def sample_layout(self, seed: int) -> Layout:
        if seed == 0:
            return Layout(seed, {"xy": [0.5, 0.12]})
        return Layout(seed, {"xy": scene.WORKSPACE.sample(np.random.default_rng(seed), 0.05).tolist()})

    def build(self, spec: mujoco.MjSpec, layout: Layout) -> None:
        scene.add_table(spec)
        body = spec.worldbody.add_body(name="box", pos=[*layout.params["xy"], scene.TABLE_HEIGHT + BOX_HALF])
        body.add_freejoint(name="box")
        body.add_geom(name="box", type=mujoco.mjtGeom.mjGEOM_BOX, size=[BOX_HALF] * 3, mass=0.05, rgba=[1, 0, 0, 1])

    def instruction(self, layout: Layout) -> Instruction:
        return Instruction("lift the red box", ("grasp the box", "lift it"))

    def evaluate(self, view, layout, scored):
        out = set()
        if view.in_contact("vx300s_left/gripper_link", "box"):
            out.add("touch")
        if view.body_pos("box")[2] > scene.TABLE_HEIGHT + 0.08:
            out.add("lift")
        return out

    def expert(self, layout: Layout) -> Expert:
        raise SimError("the test task has no expert")


@register
class _AlohaOnly(_LiftBox):
    name = "test_aloha_only"
    robots = ("aloha",)


ROBOTS = ("aloha", "mobile_aloha")


@pytest.fixture(scope="module", params=ROBOTS)
def env(request):
    e = make_env(request.param, "test_lift_box", fps=30, image_size=(48, 64))
    yield e
    e.close()


def _hold(env) -> A.WholeBodyTarget:
    """Absolute target that keeps everything where it is now."""
    cur = env.controller.current_pose()
    return A.WholeBodyTarget(
        arms={a: A.EETarget(cur[a][0], cur[a][1], env.view.gripper_opening(a)) for a in A.ARMS},
        base_vel=np.zeros(3),
        lift=env.view.lift_height(),
        head=env.view.head_angles(),
    )


def _track(env, target: A.WholeBodyTarget, ticks: int) -> None:
    """Drive toward a fixed absolute target through 26-D relative actions, as an expert does."""
    for _ in range(ticks):
        env.step(A.target_to_action(target, env.controller.current_pose(), env.robot.dof_mask))


def _penetration(env, body_a: str, body_b: str) -> float:
    """Deepest contact penetration between two subtrees [m] (0 when apart)."""
    view, d = env.view, env.data
    a, b = view.subtree_mask(body_a), view.subtree_mask(body_b)
    worst = 0.0
    for c in d.contact[: d.ncon]:
        b1, b2 = env.model.geom_bodyid[c.geom[0]], env.model.geom_bodyid[c.geom[1]]
        if (a[b1] and b[b2]) or (a[b2] and b[b1]):
            worst = max(worst, -c.dist)
    return worst


def _joint_ranges_ok(env, tol: float = 1e-3) -> bool:
    m, d = env.model, env.data
    for j in range(m.njnt):
        if m.jnt_limited[j]:
            lo, hi = m.jnt_range[j]
            if not lo - tol <= d.qpos[m.jnt_qposadr[j]] <= hi + tol:
                return False
    return True


# -- robots ----------------------------------------------------------------------------------------


def test_bad_robot_name_lists_valid():
    with pytest.raises(SimError, match="aloha, mobile_aloha"):
        get_robot("pr2")
    with pytest.raises(SimError, match="valid robots: aloha, mobile_aloha"):
        make_env("pr2", "test_lift_box")
    assert robot_names() == ["aloha", "mobile_aloha"]


def test_bad_task_name_lists_valid():
    with pytest.raises(SimError, match="test_lift_box"):
        make_env("aloha", "no_such_task")
    with pytest.raises(SimError, match="does not support robot 'mobile_aloha'; it supports: aloha"):
        make_env("mobile_aloha", "test_aloha_only")


def test_aloha_dof_mask_masks_base_lift_head():
    mask = get_robot("aloha").dof_mask
    assert mask.shape == (A.ACTION_DIM,)
    assert not mask[A.BASE_VEL].any() and not mask[A.LIFT] and not mask[A.HEAD].any()
    assert mask[:20].all()
    assert get_robot("mobile_aloha").dof_mask.all()


@pytest.mark.parametrize("name", ROBOTS)
def test_every_action_dim_drives_an_actuator(name):
    spec, info = build_robot(name)
    model = spec.compile()
    acts = {model.actuator(i).name for i in range(model.nu)}
    for arm in info.arms.values():
        assert set(arm.actuators) | set(arm.gripper_actuators) <= acts
    assert set(info.base_actuators) | set(info.head_actuators) <= acts
    assert (info.lift_actuator in acts) == info.has_lift
    assert len(info.base_actuators) == 3 * info.has_base and len(info.head_actuators) == 2 * info.has_head
    cams = {model.camera(i).name for i in range(model.ncam)}
    assert set(info.cameras) == {"head", "left_wrist", "right_wrist"} <= cams
    for arm in info.arms.values():  # gravity compensation on every moving arm link
        for j in arm.joints + arm.gripper_joints:
            assert model.body_gravcomp[model.jnt_bodyid[model.joint(j).id]] == 1.0


# -- rotations and the action space -----------------------------------------------------------------


def test_rot6d_round_trips():
    rng = np.random.default_rng(0)
    for _ in range(20):
        rot = axis_angle_to_matrix(rng.normal(size=3), rng.uniform(-np.pi, np.pi))
        assert np.allclose(rot6d_to_matrix(matrix_to_rot6d(rot)), rot, atol=1e-9)
    r = rot6d_to_matrix(rng.normal(size=(50, 6)))
    assert np.allclose(r @ np.swapaxes(r, -1, -2), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(r), 1.0)


def test_action_target_round_trip_with_real_ee_poses(env):
    env.reset()
    cur = env.controller.current_pose()
    rng = np.random.default_rng(1)
    target = A.WholeBodyTarget(
        arms={
            a: A.EETarget(
                cur[a][0] + rng.normal(scale=0.05, size=3),
                axis_angle_to_matrix(rng.normal(size=3), 0.4) @ cur[a][1],
                0.3,
            )
            for a in A.ARMS
        },
        base_vel=np.array([0.1, -0.05, 0.2]),
        lift=0.1,
        head=np.array([0.2, -0.1]),
    )
    action = A.target_to_action(target, cur, env.robot.dof_mask)
    back = A.action_to_target(action, cur)
    for a in A.ARMS:
        assert np.allclose(back.arms[a].pos, target.arms[a].pos)
        assert np.allclose(back.arms[a].rot, target.arms[a].rot, atol=1e-9)
        assert back.arms[a].gripper == pytest.approx(0.3)
    if env.robot.has_base:
        assert np.allclose(back.base_vel, target.base_vel) and back.lift == 0.1
    else:
        assert np.all(action[20:] == 0.0)


# -- env & controller ---------------------------------------------------------------------------------


def test_build_and_step_without_nan(env):
    obs = env.reset()
    assert obs["state"].shape == (len(STATE_NAMES),) and obs["state"].dtype == np.float32
    assert obs["frame"] == 0
    rng = np.random.default_rng(2)
    for _ in range(10):
        action = np.zeros(A.ACTION_DIM)
        for a in A.ARMS:
            pos, rot, grip = A.ARM_SLICES[a]
            action[pos] = rng.normal(scale=0.01, size=3)
            action[rot] = matrix_to_rot6d(axis_angle_to_matrix(rng.normal(size=3), 0.05))
            action[grip] = rng.uniform()
        obs = env.step(action)
        assert np.all(np.isfinite(obs["state"]))
    assert obs["frame"] == 10 and obs["time"] == pytest.approx(10 / 30)
    assert env.joint_targets().shape == (env.model.nu,) == (len(env.joint_target_names),)
    assert env.model.opt.timestep == pytest.approx(1 / (30 * env.substeps)) and 0.0015 < env.model.opt.timestep < 0.0025


def test_zero_action_holds_pose(env):
    env.reset()
    start = {a: env.view.ee_pose(a)[0] for a in A.ARMS}
    for _ in range(10):
        env.step(np.zeros(A.ACTION_DIM))  # degenerate 6D -> no rotation, gripper closes
    for a in A.ARMS:
        assert np.linalg.norm(env.view.ee_pose(a)[0] - start[a]) < 2e-3
        assert env.view.gripper_opening(a) < 0.05


def test_ik_reaches_target_within_mm(env):
    env.reset()
    target = _hold(env)
    for a, d in zip(A.ARMS, ([0.05, 0.0, -0.05], [-0.03, 0.04, -0.04])):
        target.arms[a].pos = target.arms[a].pos + np.array(d)
        target.arms[a].rot = axis_angle_to_matrix(np.array([0.3, 1.0, 0.2]), 0.3) @ target.arms[a].rot
    _track(env, target, 20)
    for a in A.ARMS:
        pos, rot = env.view.ee_pose_base(a)
        assert np.linalg.norm(pos - target.arms[a].pos) < 3e-3
        assert rotation_angle(rot @ target.arms[a].rot.T) < np.deg2rad(1.0)


def test_absolute_targets_for_teleop(env):
    env.reset()
    target = _hold(env)
    target.arms["right"].pos = target.arms["right"].pos + np.array([0.04, -0.03, -0.06])
    target.arms["right"].gripper = 0.5
    for _ in range(15):
        env.step_targets(target)
    assert np.linalg.norm(env.view.ee_pose_base("right")[0] - target.arms["right"].pos) < 3e-3
    assert env.view.gripper_opening("right") == pytest.approx(0.5, abs=0.02)
    assert env.last_target is target and env.frame == 15


def test_unreachable_target_no_nan_within_limits(env):
    env.reset()
    target = _hold(env)
    goal = np.array([1.5, 0.0, 0.3])  # beyond reach (arm length ~0.75 m), below the table top
    for a in A.ARMS:  # both arms to one point: collision avoidance must keep them apart
        target.arms[a].pos = goal.copy()
    start = {a: np.linalg.norm(env.view.ee_pose_base(a)[0] - goal) for a in A.ARMS}
    for _ in range(30):
        env.step(A.target_to_action(target, env.controller.current_pose(), env.robot.dof_mask))
        assert np.all(np.isfinite(env.data.qpos)) and np.all(np.isfinite(env.data.ctrl))
        assert _joint_ranges_ok(env)
    ee = {a: env.view.ee_pose_base(a)[0] for a in A.ARMS}
    for a in A.ARMS:
        assert np.linalg.norm(ee[a] - goal) < start[a] - 0.1  # followed as far as possible
        assert _penetration(env, env.robot.arms[a].root_body, "table") < 1e-3  # collision avoidance
    assert np.linalg.norm(ee["left"] - ee["right"]) > 0.03
    assert not env.view.in_contact(env.robot.arms["left"].root_body, env.robot.arms["right"].root_body)
    assert env.controller.ik_failures == 0


def test_non_finite_or_misshaped_action_errors(env):
    env.reset()
    bad = np.zeros(A.ACTION_DIM)
    bad[3] = np.nan
    with pytest.raises(SimError, match="left_r0"):
        env.step(bad)
    with pytest.raises(SimError, match="shape"):
        env.step(np.zeros(7))
    target = _hold(env)
    target.arms["left"].rot = np.zeros((3, 3))
    with pytest.raises(SimError, match="not a rotation"):
        env.step_targets(target)
    target = _hold(env)
    target.arms["right"].gripper = float("nan")
    with pytest.raises(SimError, match="right target has non-finite"):
        env.step_targets(target)
    assert np.all(np.isfinite(env.data.ctrl))


def test_mobile_base_lift_and_head_follow():
    env = make_env("mobile_aloha", "test_lift_box", image_size=(48, 64))
    env.reset()
    x0 = env.view.base_pose()[0]
    action = np.zeros(A.ACTION_DIM)
    for a in A.ARMS:
        action[A.ARM_SLICES[a][1]] = A.IDENTITY_ROT6D
        action[A.ARM_SLICES[a][2]] = 1.0
    action[A.BASE_VEL] = [-0.2, 0.1, 0.3]
    action[A.LIFT] = 0.2
    action[A.HEAD] = [0.4, 0.3]
    for _ in range(30):
        env.step(action)
    moved = env.view.base_pose()[0] - x0
    assert np.linalg.norm(moved[:2]) > 0.15  # ~0.22 m/s for ~1 s
    assert env.view.base_yaw() == pytest.approx(0.3, abs=0.05)
    assert np.allclose(env.view.base_velocity(), [-0.2, 0.1, 0.3], atol=0.02)
    assert env.view.lift_height() == pytest.approx(0.2, abs=5e-3)
    assert np.allclose(env.view.head_angles(), [0.4, 0.3], atol=0.02)
    s = dict(zip(env.state_names, env.state()))
    assert s["lift"] == pytest.approx(0.2, abs=5e-3) and s["base_wz"] == pytest.approx(0.3, abs=0.02)
    env.close()


def test_aloha_ignores_masked_dims():
    env = make_env("aloha", "test_lift_box", image_size=(48, 64))
    action = np.zeros(A.ACTION_DIM)
    action[20:] = [0.5, 0.5, 1.0, 0.3, 1.0, 1.0]
    env.step(action)
    assert np.all(env.view.base_velocity() == 0) and env.view.lift_height() == 0.0
    assert env.view.base_pose()[0].tolist() == [0.0, 0.0, 0.0]
    env.close()


def test_view_frames_and_contacts(env):
    env.reset()
    p = np.array([0.4, -0.2, 1.0])
    r = axis_angle_to_matrix(np.array([0, 0, 1.0]), 0.7)
    pb, rb = env.view.to_base(p, r)
    pw, rw = env.view.to_world(pb, rb)
    assert np.allclose(pw, p) and np.allclose(rw, r)
    env.step(A.target_to_action(_hold(env), env.controller.current_pose(), env.robot.dof_mask))
    assert env.view.in_contact("box", "table") and env.view.in_contact("table", "box")
    assert not env.view.in_contact("box", env.robot.arms["left"].root_body) and not env.view.is_grasped("left", "box")
    with pytest.raises(SimError, match="unknown body"):
        env.view.body_pos("nope")


def _down(rot: np.ndarray) -> np.ndarray:
    """Turn ``rot`` minimally so that its x axis (the gripper's approach axis) points down."""
    x = rot[:, 0]
    axis = np.cross(x, [0, 0, -1.0])
    s, c = np.linalg.norm(axis), np.dot(x, [0, 0, -1.0])
    return rot if s < 1e-9 else axis_angle_to_matrix(axis / s, np.arctan2(s, c)) @ rot


def test_grasp_and_lift_box(env):
    env.reset(seed=0)
    box = env.view.to_base(env.view.body_pos("box"))
    target = _hold(env)
    left = target.arms["left"]
    left.rot = _down(left.rot)
    left.gripper = 1.0
    left.pos = box + [0, 0, 0.1]
    _track(env, target, 25)
    left.pos = box + [0, 0, 0.0]
    _track(env, target, 20)
    left.gripper = 0.0
    _track(env, target, 12)
    assert env.view.is_grasped("left", "box")
    left.pos = box + [0, 0, 0.15]
    _track(env, target, 25)
    assert env.view.is_grasped("left", "box")
    assert env.view.body_pos("box")[2] > scene.TABLE_HEIGHT + 0.1
    assert {e.key for e in env.rubric.events} == {"touch", "lift"} and env.rubric.success and env.done


def test_reset_seed_rebuilds_layout_and_is_deterministic():
    def rollout(seed: int) -> np.ndarray:
        env = make_env("aloha", "test_lift_box", seed=seed, image_size=(48, 64))
        rng = np.random.default_rng(3)
        for _ in range(5):
            action = np.zeros(A.ACTION_DIM)
            for a in A.ARMS:
                action[A.ARM_SLICES[a][0]] = rng.normal(scale=0.01, size=3)
                action[A.ARM_SLICES[a][1]] = A.IDENTITY_ROT6D
            env.step(action)
        out = env.physics_state()
        env.close()
        return out

    assert np.array_equal(rollout(4), rollout(4))
    env = make_env("aloha", "test_lift_box", seed=0, image_size=(48, 64))
    first = env.view.body_pos("box")
    env.reset(seed=5)
    assert env.layout.seed == 5 and not np.allclose(env.view.body_pos("box"), first)
    env.step(np.zeros(A.ACTION_DIM))
    env.reset()  # same seed: same layout, back to frame 0
    assert env.frame == 0 and env.layout.seed == 5 and env.rubric.events == []
    env.close()


def test_a_scene_prepared_on_another_thread_installs_as_a_reset_would():
    """The studio lays out the next seed off its control thread (``prepare``) while that thread steps
    the live scene, then swaps it in: the live scene is untouched until then, and the swapped-in one is
    the reset's, state for state."""
    import threading

    env = make_env("aloha", "test_lift_box", seed=0, image_size=(48, 64))
    env.step(np.zeros(A.ACTION_DIM))
    out = {}
    t = threading.Thread(target=lambda: out.update(scene=env.prepare(5)))
    t.start()
    while t.is_alive():
        env.step(np.zeros(A.ACTION_DIM))  # the live scene keeps stepping meanwhile
    t.join()
    assert env.seed == 0 and env.layout.seed == 0 and env.frame >= 2
    env.reset(seed=5, prepared=out["scene"])
    fresh = make_env("aloha", "test_lift_box", seed=5, image_size=(48, 64))
    assert env.seed == 5 and env.layout.seed == 5 and env.frame == 0 and env.rubric.events == []
    np.testing.assert_array_equal(env.physics_state(), fresh.physics_state())
    action = np.r_[[0.01, 0, 0], A.IDENTITY_ROT6D, 0.5, [0, 0.01, 0], A.IDENTITY_ROT6D, 0.5, np.zeros(6)]
    for e in (env, fresh):
        for _ in range(3):
            e.step(action)
    np.testing.assert_array_equal(env.physics_state(), fresh.physics_state())
    with pytest.raises(SimError, match="seed 7 was given the scene prepared for seed 6"):
        env.reset(seed=7, prepared=env.prepare(6))
    other = make_env("aloha", "switch_pressing", seed=0, image_size=(48, 64))
    with pytest.raises(SimError, match="cannot replace aloha/test_lift_box"):
        env.reset(prepared=other.prepare(1))
    assert env.seed == 5
    for e in (env, fresh, other):
        e.close()


def test_physics_state_round_trip(env):
    env.reset()
    env.step(np.r_[[0.01, 0, 0], A.IDENTITY_ROT6D, 0.5, [0, 0.01, 0], A.IDENTITY_ROT6D, 0.5, np.zeros(6)])
    s = env.physics_state()
    q = env.data.qpos.copy()
    env.step(np.zeros(A.ACTION_DIM))
    env.set_physics_state(s)
    assert np.array_equal(env.data.qpos, q) and env.frame == 1
    with pytest.raises(SimError, match="shape"):
        env.set_physics_state(s[:-1])


def test_render_cameras(env):
    env.reset()
    for cam in env.robot.cameras:
        img = env.render(cam)
        assert img.shape == (48, 64, 3) and img.dtype == np.uint8 and img.std() > 5
    assert env.render("head", width=32, height=24).shape == (24, 32, 3)
    with pytest.raises(SimError, match="left_wrist"):
        env.render("nope")


@pytest.mark.parametrize(
    ("task", "kept"), [("switch_pressing", True), ("pot_lid_covering", True), ("fruit_sorting", False)]
)
def test_new_layout_renders_as_a_fresh_env(task, kept):
    """A new seed keeps the renderers when the render assets are unchanged (the per-episode context
    upload is what render workers saved most of their time on) and draws exactly what a new env draws;
    a layout with other meshes (fruit_sorting's fruits) gets new renderers."""
    env = make_env("aloha", task, seed=0, image_size=(24, 32))
    sizes = ((24, 32), (12, 16))
    for h, w in sizes:
        env.render("head", width=w, height=h)
    before = dict(env._renderers)
    scenes = {k: r._scene for k, r in before.items()}  # kept too: a new one held the GIL ~37 ms
    env.reset(seed=1)
    assert all(env._renderers.get(k) is r for k, r in before.items()) is kept
    assert all(getattr(env._renderers.get(k), "_scene", None) is s for k, s in scenes.items()) is kept
    fresh = make_env("aloha", task, seed=1, image_size=(24, 32))
    for (h, w), cam in zip(sizes * 2, env.robot.cameras, strict=False):
        np.testing.assert_array_equal(env.render(cam, w, h), fresh.render(cam, w, h), err_msg=f"{cam} at {h}x{w}")
    env.close()
    fresh.close()


def test_render_digest_sees_asset_changes():
    from sim.render_reuse import render_digest

    env = make_env("aloha", "switch_pressing", seed=0, image_size=(24, 32))
    m = env.model
    base = render_digest(m)
    assert base is not None and render_digest(m) == base
    m.mesh_vert[0, 0] += 1e-3
    assert render_digest(m) != base
    m.mesh_vert[0, 0] -= 1e-3
    m.tex_data[0] ^= 1
    assert render_digest(m) != base
    m.tex_data[0] ^= 1
    m.vis.global_.offwidth += 1
    assert render_digest(m) != base


def test_closed_env_frees_its_model():
    """Nothing process-wide keeps a closed env's MjModel alive (one did: an eval sweep in one
    process grew ~25 MB per episode until it ran out of memory)."""
    import gc
    import weakref

    from sim.tasks import predicates

    env = make_env("aloha", "pot_lid_covering", seed=0, fps=30, image_size=(8, 8))
    home = predicates.home_ee_base(env.view)  # the rubric's retract check caches this per model
    assert predicates.home_ee_base(env.view) is home
    model = weakref.ref(env.model)
    env.close()
    del env
    gc.collect()
    assert model() is None


def test_a_copied_scene_draws_the_live_one_and_shares_nothing_with_it():
    """A render twin follows the live env to a new layout on a copy of its prepared scene (no second
    layout and compile on a thread that shares the control loop's GIL)."""
    live = make_env("aloha", "switch_pressing", seed=0, image_size=(24, 32))
    twin = make_env("aloha", "switch_pressing", seed=0, image_size=(24, 32))
    twin.render("head")  # a renderer to keep across the new layout
    prepared = live.prepare(1)
    live.reset(seed=1, prepared=prepared)
    twin.reset(seed=1, prepared=twin.copy_scene(prepared))
    assert twin.seed == 1 and twin.model is not live.model and twin.data is not live.data
    for _ in range(3):
        live.step(np.zeros(26))
    before = live.physics_state()
    fresh = make_env("aloha", "switch_pressing", seed=1, image_size=(24, 32))
    for env in (twin, fresh):
        env.set_physics_state(before)
    for cam in live.robot.cameras:
        np.testing.assert_array_equal(twin.render(cam), fresh.render(cam), err_msg=cam)
    twin.step(np.zeros(26))
    np.testing.assert_array_equal(live.physics_state(), before)  # stepping the copy moved nothing live
    for env in (live, twin, fresh):
        env.close()


_CULL_XML = """
<mujoco>
  <visual><global offwidth="64" offheight="32"/></visual>
  <asset><texture type="skybox" builtin="gradient" rgb1="0.3 0.5 0.7" rgb2="0 0 0" width="32" height="32"/></asset>
  <worldbody>
    <light pos="0 0 1" dir="0 0 -1" castshadow="{shadow}"/>
    <camera name="eye" pos="0 0 0" fovy="45"/>
    <geom name="centre" type="sphere" size="0.1" pos="0 0 -2"/>
    <geom name="grazes_top" type="sphere" size="0.1" pos="0 0.85 -2"/>
    <geom name="above" type="sphere" size="0.1" pos="0 0.95 -2"/>
    <geom name="grazes_right" type="sphere" size="0.1" pos="1.70 0 -2"/>
    <geom name="right" type="sphere" size="0.1" pos="1.90 0 -2"/>
    <geom name="left" type="box" size="0.1 0.1 0.1" pos="-1.95 0 -2"/>
    <geom name="below" type="capsule" size="0.05 0.05" pos="0 -1.2 -2"/>
    <geom name="behind" type="sphere" size="0.1" pos="0 0 2"/>
    <geom name="floor" type="plane" size="{floor} {floor} 0.1" pos="0 0 {floor_z}" rgba="0.5 0.5 0.5 1"/>
  </worldbody>
</mujoco>
"""


def _culled_names(
    shadow: bool = False, floor: float = 0.5, floor_z: float = -3.0
) -> tuple[set[str], bool, np.ndarray, np.ndarray]:
    """(geoms left out, whether the skybox was, the image drawn whole, the image drawn culled)."""
    from sim.frustum_cull import culled

    m = mujoco.MjModel.from_xml_string(_CULL_XML.format(shadow=str(shadow).lower(), floor=floor, floor_z=floor_z))
    if floor_z > -1:  # a floor meant to lie nearer than the near clip plane
        assert -floor_z < m.vis.map.znear * m.stat.extent
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    with mujoco.Renderer(m, height=32, width=64) as r:
        r.update_scene(d, camera="eye")
        whole = r.render()
        r.update_scene(d, camera="eye")
        with culled(r.scene, 64 / 32) as n:
            names = {
                m.geom(g.objid).name for g in r.scene.geoms[: r.scene.ngeom] if g.type == mujoco.mjtGeom.mjGEOM_NONE
            }
            sky_hidden = not r.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX]
            image = r.render()
        assert n == len(names)
        assert r.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX]  # put back
        return names, sky_hidden, whole, image


def test_cull_offscreen_leaves_out_exactly_what_the_camera_cannot_see():
    """Spheres that only graze the view (centre outside it, sphere across the edge) are kept; those a
    radius beyond any side, behind the eye, and the unbounded plane are not mistaken; the image is the
    same pixel for pixel. The 2:1 viewport widens the view sideways only (1.70 in, 1.90 out). The
    skybox goes only when the floor fills the view: a floor 3 m below the eye, facing it, must reach
    3 x tan(22.5°) x 2 = 2.49 m sideways at the image's corners."""
    out = {"above", "right", "left", "below", "behind"}
    for floor, hidden in ((0.5, False), (2.4, False), (2.6, True)):
        names, sky_hidden, whole, culled = _culled_names(floor=floor)
        assert (names, sky_hidden) == (out, hidden), floor
        np.testing.assert_array_equal(culled, whole, err_msg=f"floor {floor}")
    # A wide floor nearer than the near clip plane is clipped away: the sky shows.
    names, sky_hidden, whole, culled = _culled_names(floor=100.0, floor_z=-0.001)
    assert sky_hidden is False
    np.testing.assert_array_equal(culled, whole)
    # A light that casts shadows: an off-screen geom can still darken the image, so nothing is left out.
    names, sky_hidden, whole, culled = _culled_names(shadow=True, floor=2.6)
    assert (names, sky_hidden) == (set(), False)
    np.testing.assert_array_equal(culled, whole)


@pytest.mark.parametrize(("robot", "task"), [("aloha", "color_block_sorting"), ("mobile_aloha", "block_sorting")])
def test_culled_frames_match_whole_ones_along_an_expert_rollout(robot, task):
    """Env.render leaves out what a camera cannot see (a wrist camera misses most of the other arm, the
    head camera sees no sky) and draws the same pixels as with every geom and the skybox sent."""
    from sim.frustum_cull import culled

    env = make_env(robot, task, seed=0, image_size=(48, 48))
    expert = env.task.expert(env.layout)
    left_out, sky_hidden = 0, 0
    for k in range(60):
        env.step(expert.act(env.view))
        if k % 12:
            continue
        for cam in env.robot.cameras:
            env.cull_offscreen = False
            whole = env.render(cam)
            env.cull_offscreen = True
            np.testing.assert_array_equal(env.render(cam), whole, err_msg=f"{cam} at tick {k}")
            drawn = env._renderers[(48, 48)]
            drawn.update_scene(env.data, camera=cam)
            with culled(drawn.scene, 1.0) as n:
                left_out += n
                sky_hidden += not drawn.scene.flags[mujoco.mjtRndFlag.mjRND_SKYBOX]
    assert left_out > 0 and sky_hidden > 0
    env.close()
