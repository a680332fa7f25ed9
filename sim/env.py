"""Env: a robot, a task's scene and its rubric, stepped one control tick at a time.

``step`` never renders (a 224x224 frame costs ~50 ms on this CPU); call ``render`` when an image is
needed. ``physics_state`` / ``set_physics_state`` capture MuJoCo's full integration state, so an
episode logged as states can be re-rendered later.
"""

from __future__ import annotations

import copy
import dataclasses

import mujoco
import numpy as np

import sim.tasks  # noqa: F401  (the package's __init__ imports, and so registers, every task)
from sim import action_space as A
from sim.controller import Controller, ControllerConfig
from sim.frustum_cull import culled
from sim.render_reuse import rebind, render_digest
from sim.robots import build_robot, robot_names
from sim.robots.robot_info import RobotInfo
from sim.rotations import matrix_to_rot6d
from sim.rubric import RubricTracker
from sim.tasks.base import Instruction, Layout, SimError, Task, get_task
from sim.view import SimView

PHYSICS_DT = 0.002  # target physics step [s]; the exact one divides the control period
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def substeps_for(fps: int) -> int:
    return max(1, round(1.0 / (fps * PHYSICS_DT)))


def state_names() -> tuple[str, ...]:
    """Names of :meth:`Env.state`'s entries; the same for every robot (absent parts read zero)."""
    names: list[str] = []
    for arm in A.ARMS:
        names += [f"{arm}_{j}" for j in ("waist", "shoulder", "elbow", "forearm_roll", "wrist_angle", "wrist_rotate")]
    names += [f"{arm}_gripper" for arm in A.ARMS]
    for arm in A.ARMS:
        names += [f"{arm}_ee_{c}" for c in ("x", "y", "z")] + [f"{arm}_ee_r{i}" for i in range(6)]
    names += ["base_x", "base_y", "base_yaw", "base_vx", "base_vy", "base_wz", "lift", "head_pan", "head_tilt"]
    return tuple(names)


STATE_NAMES = state_names()


@dataclasses.dataclass(frozen=True)
class PreparedScene:
    """One seed's scene, compiled and homed but not live yet (:meth:`Env.prepare`)."""

    robot_name: str
    task: str
    seed: int
    layout: Layout
    robot: RobotInfo
    model: mujoco.MjModel
    data: mujoco.MjData
    view: SimView
    controller: Controller


def _home(model: mujoco.MjModel, data: mujoco.MjData, robot: RobotInfo) -> None:
    """Arms at rest, servos holding that pose, base/lift/head at zero."""
    mujoco.mj_resetData(model, data)
    for arm in robot.arms.values():
        for j, act, q in zip(arm.joints, arm.actuators, arm.home):
            data.qpos[model.joint(j).qposadr[0]] = q
            data.ctrl[model.actuator(act).id] = q
        hi = arm.gripper_range[1]
        for sign, j, act in zip((1, -1), arm.gripper_joints, arm.gripper_actuators):
            data.qpos[model.joint(j).qposadr[0]] = sign * hi
            data.ctrl[model.actuator(act).id] = sign * hi
    mujoco.mj_forward(model, data)


class Env:
    def __init__(
        self,
        robot: str,
        task: Task,
        seed: int,
        fps: int,
        image_size: tuple[int, int],
        controller_config: ControllerConfig = ControllerConfig(),
    ):
        if fps <= 0 or fps > 500:
            raise SimError(f"fps must be in (0, 500], got {fps}")
        if len(image_size) != 2 or min(image_size) <= 0:
            raise SimError(f"image_size must be (height, width) > 0, got {image_size}")
        self.robot_name = robot
        self.task = task
        self.fps = int(fps)
        self.substeps = substeps_for(self.fps)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.controller_config = controller_config
        self.state_names = STATE_NAMES
        # Leave out of each frame what its camera cannot see (sim.frustum_cull: the same pixels, less to
        # draw on a software rasteriser); False draws every geom and the skybox, as MuJoCo does.
        self.cull_offscreen = True
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._digest_of: tuple = (None, None, None)  # (model, its framebuffer size, its render digest)
        self._build(seed)

    # -- construction ----------------------------------------------------------------------------

    def _build(self, seed: int) -> None:
        self._install(self.prepare(seed))

    def prepare(self, seed: int) -> PreparedScene:
        """Lay out and compile ``seed``'s scene, homed, without touching the live one: safe on another
        thread while this env steps (what it reads, task and robot, never change), so ``reset(seed,
        prepared)`` on the stepping thread costs only the swap. A new layout took 65-95 ms idle here,
        and 130-270 ms while the studio saved: on its 30 Hz control thread, several lost ticks."""
        seed = int(seed)
        layout = self.task.sample_layout(seed)
        spec, robot = build_robot(self.robot_name)
        self.task.build(spec, layout)
        try:
            model = spec.compile()
        except ValueError as e:
            raise SimError(f"task {self.task.name!r} built a scene MuJoCo rejects: {e}") from e
        return PreparedScene(self.robot_name, self.task.name, seed, layout, robot, model, *self._homed(model, robot))

    def copy_scene(self, scene: PreparedScene) -> PreparedScene:
        """``scene`` (prepared by an env of this robot and task, maybe installed and stepping there)
        on a copy of its model, homed: what a render twin installs to follow that env to a new
        layout. No layout or compile in Python: ~10 ms where ``prepare`` takes 65-95, on a thread
        that shares the studio's GIL with its control loop. Stepping env's model is only read."""
        model = copy.copy(scene.model)  # mj_copyModel: mj_step never writes the model
        data, view, controller = self._homed(model, scene.robot)
        return dataclasses.replace(scene, model=model, data=data, view=view, controller=controller)

    def _homed(self, model: mujoco.MjModel, robot: RobotInfo) -> tuple[mujoco.MjData, SimView, Controller]:
        """``model`` stepped at this env's rate: new data, homed, and the view and controller on it."""
        model.opt.timestep = 1.0 / (self.fps * self.substeps)
        data = mujoco.MjData(model)
        view = SimView(model, data, robot)
        _home(model, data, robot)
        return data, view, Controller(model, data, robot, self.fps, self.controller_config, view)

    def _install(self, scene: PreparedScene) -> None:
        if (scene.robot_name, scene.task) != (self.robot_name, self.task.name):
            raise SimError(
                f"a scene prepared for {scene.robot_name}/{scene.task} cannot replace {self.robot_name}/{self.task.name}"
            )
        old_digest = self._digest() if self._renderers else None
        self.seed, self.layout, self.robot = scene.seed, scene.layout, scene.robot
        self.model, self.data, self.view, self.controller = scene.model, scene.data, scene.view, scene.controller
        self._keep_renderers(old_digest)
        self.joint_target_names = tuple(self.model.actuator(i).name for i in range(self.model.nu))
        self._start_episode()

    def _home(self) -> None:
        _home(self.model, self.data, self.robot)

    def _start_episode(self) -> None:
        self.frame = 0
        self.rubric = RubricTracker(self.task, self.layout)
        self.instruction: Instruction = self.task.instruction(self.layout)
        self.last_target: A.WholeBodyTarget | None = None

    # -- episode ---------------------------------------------------------------------------------

    def reset(self, seed: int | None = None, prepared: PreparedScene | None = None) -> dict:
        """Back to the start; a new ``seed`` samples (and builds) a new layout, ``None`` keeps it.
        ``prepared``: that seed's scene from :meth:`prepare`, installed as it is (it is used once)."""
        if prepared is not None:
            if seed is not None and int(seed) != prepared.seed:
                raise SimError(f"reset to seed {seed} was given the scene prepared for seed {prepared.seed}")
            self._install(prepared)
        elif seed is not None and int(seed) != self.seed:
            self._build(int(seed))
        else:
            self._home()
            self.controller.reset()
            self._start_episode()
        return self._obs([])

    def step(self, action: np.ndarray) -> dict:
        """One control tick: IK -> ctrl, ``substeps`` physics steps, rubric update."""
        self.last_target = self.controller.step(action)
        self._physics()
        return self._after_tick()

    def step_targets(self, target: A.WholeBodyTarget) -> dict:
        """One control tick from absolute targets (teleop); otherwise as :meth:`step`."""
        self.controller.command_targets(target)
        self.last_target = target
        self._physics()
        return self._after_tick()

    def _physics(self) -> None:
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        if not np.all(np.isfinite(self.data.qpos)):
            raise SimError(f"physics diverged at frame {self.frame} (t={self.data.time:.3f} s)")

    def _after_tick(self) -> dict:
        self.frame += 1
        events = self.rubric.update(self.view, self.frame)
        return self._obs(events)

    def _obs(self, events: list) -> dict:
        return {"state": self.state(), "frame": self.frame, "time": float(self.data.time), "rubric_events": events}

    @property
    def done(self) -> bool:
        return self.rubric.success or self.frame >= self.task.max_steps

    # -- observations ----------------------------------------------------------------------------

    def state(self) -> np.ndarray:
        """(S,) float32 proprioception, named by :attr:`state_names`."""
        v = self.view
        parts = [np.array([v.joint_pos(j) for j in self.robot.arms[a].joints]) for a in A.ARMS]
        parts.append(np.array([v.gripper_opening(a) for a in A.ARMS]))
        for a in A.ARMS:
            pos, rot = v.ee_pose_base(a)
            parts += [pos, matrix_to_rot6d(rot)]
        base_pos, _ = v.base_pose()
        parts.append(np.array([base_pos[0], base_pos[1], v.base_yaw()]))
        parts += [v.base_velocity(), np.array([v.lift_height()]), v.head_angles()]
        return np.concatenate(parts).astype(np.float32)

    def joint_targets(self) -> np.ndarray:
        """(nu,) the ctrl last sent to the actuators, named by :attr:`joint_target_names`."""
        return self.data.ctrl.astype(np.float32).copy()

    def physics_state(self) -> np.ndarray:
        """(n,) float64 full integration state (time, qpos, qvel, act, ctrl, ...)."""
        s = np.empty(mujoco.mj_stateSize(self.model, STATE_SPEC))
        mujoco.mj_getState(self.model, self.data, s, STATE_SPEC)
        return s

    def set_physics_state(self, state: np.ndarray) -> None:
        state = np.asarray(state, dtype=float)
        n = mujoco.mj_stateSize(self.model, STATE_SPEC)
        if state.shape != (n,):
            raise SimError(f"physics state must have shape ({n},) for this scene, got {state.shape}")
        mujoco.mj_setState(self.model, self.data, state, STATE_SPEC)
        mujoco.mj_forward(self.model, self.data)
        self.controller.reset(from_ctrl=True)
        self.frame = int(round(self.data.time * self.fps))

    # -- rendering -------------------------------------------------------------------------------

    def render(self, camera: str, width: int | None = None, height: int | None = None) -> np.ndarray:
        """(H, W, 3) uint8 image from one of ``robot.cameras`` (default size: ``image_size``)."""
        if camera not in self.robot.cameras:
            raise SimError(f"unknown camera {camera!r}; valid cameras: {', '.join(self.robot.cameras)}")
        h = int(height or self.image_size[0])
        w = int(width or self.image_size[1])
        key = (h, w)
        if key not in self._renderers:
            self._ensure_framebuffer(h, w)
            try:
                self._renderers[key] = mujoco.Renderer(self.model, height=h, width=w)
            except mujoco.FatalError as e:
                raise SimError(
                    f"offscreen rendering failed ({e}); set MUJOCO_GL=egl before mujoco is first imported "
                    "(importing sim first does it)"
                ) from e
        r = self._renderers[key]
        r.update_scene(self.data, camera=camera)
        if not self.cull_offscreen:
            return r.render()
        with culled(r.scene, w / h):
            return r.render()

    def _ensure_framebuffer(self, h: int, w: int) -> None:
        # The offscreen buffer is fixed at compile time; grow it before a larger renderer is made.
        vis = self.model.vis.global_
        vis.offwidth = max(vis.offwidth, w)
        vis.offheight = max(vis.offheight, h)

    def _keep_renderers(self, old_digest: bytes | None) -> None:
        """Rebind the renderers to the new model when its render assets are the old one's, else close them."""
        for h, w in self._renderers:
            self._ensure_framebuffer(h, w)  # as the old model was grown, so the digests compare
        if old_digest is not None and self._digest() == old_digest:
            for r in self._renderers.values():
                rebind(r, self.model)
        else:
            self._close_renderers()

    def _digest(self) -> bytes | None:
        """``render_digest`` of the current model, kept until the model or its framebuffer changes
        (one digest per new layout, not two: ~5 ms of Python each)."""
        vis = self.model.vis.global_
        model, size, digest = self._digest_of
        if model is not self.model or size != (vis.offwidth, vis.offheight):  # the model itself: an id may be reused
            self._digest_of = (self.model, (vis.offwidth, vis.offheight), render_digest(self.model))
        return self._digest_of[2]

    def _close_renderers(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers = {}

    def close(self) -> None:
        self._close_renderers()


def make_env(
    robot: str,
    task: str,
    seed: int = 0,
    fps: int = 30,
    image_size: tuple[int, int] = (224, 224),
    controller_config: ControllerConfig = ControllerConfig(),
) -> Env:
    """Build ``task`` for ``robot``; errors name the valid robots / tasks."""
    if robot not in robot_names():
        raise SimError(f"unknown robot {robot!r}; valid robots: {', '.join(robot_names())}")
    t = get_task(task)
    if robot not in t.robots:
        raise SimError(f"task {task!r} does not support robot {robot!r}; it supports: {', '.join(t.robots)}")
    return Env(robot, t, seed, fps, image_size, controller_config)
