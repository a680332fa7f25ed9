"""The studio's Python API: sim loop, operator lock, teleop command, recording, datasets.

Every browser callback calls one method here, and the unit tests call the same methods without a
browser (client ids are plain ints). Methods that move the robot or record require the caller to hold
the operator lock.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from app.errors import AppError, check_name, safe_child
from app.live import (
    CameraFeed,
    ClientRegistry,
    EnvSpec,
    Latest,
    OperatorLock,
    SimLoop,
    TeleopCommand,
    TeleopLimits,
    TickSnapshot,
    favour_interactive_threads,
    hold_target,
    make_env,
    mat_to_quat,
    quat_to_mat,
)
from app.recording import EpisodeMeta, RecordingController, RecordingStatus, SaveRecord
from sim.action_space import ARMS, target_to_action

FIRST_TASK = "block_sorting"
# Drive-pad buttons repeat their hold callback at 10 Hz; three missed repeats stop the base.
DRIVE_DEADMAN_S = 0.3


@dataclass(frozen=True)
class StudioConfig:
    data_dir: Path = Path("wall_data")
    robot: str = "aloha"
    task: str = ""  # "" -> block_sorting where ``robot`` supports it, else its first task
    seed: int = 0
    fps: int = 30
    image_size: tuple[int, int] = (224, 224)  # recorded camera frames (height, width)
    panel_size: int = 112  # live camera panels, pixels per side
    camera_hz: float = 15.0
    camera_hz_while_saving: float = 2.0  # the panels give their CPU to background saves
    vcodec: str = "h264"  # collection.encoding.DEFAULT_CODEC: keeps up with rendering on a CPU
    render_workers: int | None = None  # processes that draw saved episodes' cameras; None: one per core
    write_mcap: bool = True
    threads: bool = True  # False: nothing runs by itself; tests call ``step()``


def tasks_for(robot: str) -> list[str]:
    from sim.tasks import get_task, task_names

    return [t for t in task_names() if robot in get_task(t).robots]


def robot_names() -> list[str]:
    from sim.robots import robot_names as names

    return names()


def default_dataset_name(robot: str, task: str) -> str:
    return f"{robot}_{task}"


class Studio:
    def __init__(self, config: StudioConfig = StudioConfig()) -> None:
        self.config = config
        self.data_dir = Path(config.data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.clients = ClientRegistry()
        self.lock = OperatorLock()
        self.snapshots: Latest[TickSnapshot] = Latest()
        self.recording = RecordingController(
            self.data_dir, vcodec=config.vcodec, write_mcap=config.write_mcap, render_workers=config.render_workers
        )
        # Episodes an earlier studio stopped but did not save start saving now, for every dataset.
        if config.threads:
            self.recording.resume_pending_in_background()
        else:
            self.recording.resume_pending()
        self.loop = SimLoop(self._tick, config.fps, on_error=self._thread_error)
        self.cameras = CameraFeed(
            self.snapshots,
            size=config.panel_size,
            max_hz=config.camera_hz,
            on_error=self._thread_error,
            busy=self.recording.saving,
            busy_hz=config.camera_hz_while_saving,
        )
        self._listeners: list[Callable[[str, str], None]] = []
        self.errors: list[str] = []  # background-thread errors, newest last
        self.epoch = 0
        self.dataset_name: str | None = None  # user-chosen; None -> <robot>_<task>
        # A policy driving the robot instead of the operator (set by the rollouts panel):
        # ``driver.next_target(operator_target) -> WholeBodyTarget`` is asked once per tick.
        self.driver = None
        self._closed = False
        self._saved_by: dict[int, int] = {}  # client id -> episodes it stopped that saved
        task = config.task or self._first_task(config.robot)
        if config.threads:
            favour_interactive_threads()
            self.loop.pause(True)  # no ticks until the env exists
            self.loop.start()  # before the first env: the control thread builds and owns it
        try:
            self.loop.call(lambda: self._load(EnvSpec(config.robot, task, config.seed, config.fps, config.image_size)))
        except BaseException:
            self.loop.stop()
            raise
        self.loop.pause(False)
        if config.threads:
            self.cameras.start()

    # -- events ------------------------------------------------------------------------------------

    def on_event(self, fn: Callable[[str, str], None]) -> None:
        """``fn(kind, message)`` for things browsers should be told about (kind: info | warning | error)."""
        self._listeners.append(fn)

    def _emit(self, kind: str, message: str) -> None:
        for fn in list(self._listeners):
            try:
                fn(kind, message)
            except Exception:  # noqa: BLE001 - a broken listener must not break the emitter
                traceback.print_exc()

    def _thread_error(self, exc: BaseException) -> None:
        msg = f"{type(exc).__name__}: {exc}"
        self.errors.append(msg)
        del self.errors[:-50]
        self._emit("error", msg)

    # -- env lifecycle (on the control thread, through ``loop.call``) ---------------------------------
    #
    # The live env's GL contexts (a policy rollout renders it every chunk, on the control thread) are bound
    # to the thread that made them; resetting to another seed or closing frees them, which from any other
    # thread fails with EGL_BAD_ACCESS. So everything that builds, resets or closes the live env runs on
    # the control thread, and nothing else renders it (panels render through ``render_cameras``).

    @staticmethod
    def _first_task(robot: str) -> str:
        tasks = tasks_for(robot)
        if not tasks:
            raise AppError(f"no task supports robot {robot!r}; robots: {robot_names()}")
        # The report's first task and a light scene: a new user starts on it, not on whichever task's name
        # sorts first (a granular pour is a poor first teleop scene and slows every tick).
        return FIRST_TASK if FIRST_TASK in tasks else tasks[0]

    def _load(self, spec: EnvSpec) -> None:
        old = getattr(self, "env", None)
        env = make_env(spec)
        self._guard_render(env)
        self.env = env
        self.spec = spec
        self._reset_env(spec.seed)
        if old is not None:
            old.close()  # on the control thread, which made any renderer it has

    def _guard_render(self, env) -> None:
        """Rendering the live env off the control thread would bind a GL context to that thread and break
        the next reset (EGL_BAD_ACCESS); refuse it with a message saying what to use instead."""
        render = env.render
        loop = self.loop

        def render_on_control_thread(*args, **kwargs):
            if not loop.on_loop_thread():
                raise AppError(
                    "the live scene renders only on the control thread; use Studio.render_cameras() for images of it"
                )
            return render(*args, **kwargs)

        env.render = render_on_control_thread

    def _reset_env(self, seed: int, prepared=None) -> None:
        """On the control thread; ``prepared``: the seed's scene from :meth:`_prepare`."""
        self.obs = self.env.reset(seed=seed, prepared=prepared)
        self.spec = replace(self.spec, seed=seed)
        self.frame = 0
        view = self.env.view
        current = {arm: view.ee_pose_base(arm) for arm in ARMS}
        grip = float(np.mean([view.gripper_opening(a) for a in ARMS]))
        target = hold_target(current, gripper=grip, lift=view.lift_height(), head=view.head_angles())
        robot = self.env.robot
        limits = TeleopLimits(
            lift=tuple(robot.lift_range) if robot.has_lift else (0.0, 0.0),
            head_pan=robot.head_ranges[0] if robot.has_head else (0.0, 0.0),
            head_tilt=robot.head_ranges[1] if robot.has_head else (0.0, 0.0),
        )
        if hasattr(self, "command"):
            self.command.limits = limits
            self.command.replace(target)
        else:
            self.command = TeleopCommand(target, limits)
        self.epoch += 1
        self.cameras.retarget(self.epoch, self.spec, prepared)
        self._publish(np.zeros(26))

    def _prepare(self, seed: int):
        """``seed``'s new layout built on the calling thread (``sim.Env.prepare``), so the control
        thread only swaps it in; None when the seed keeps the current layout (a reset is cheap then)."""
        env = self.env
        return None if seed == env.seed else env.prepare(seed)

    # -- the control tick (control thread) -----------------------------------------------------------

    def _tick(self) -> None:
        env = self.env
        view = env.view
        self.command.expire_drive(time.monotonic())
        target = self.command.snapshot()
        driver = self.driver
        if driver is not None:
            target = driver.next_target(target)
        current = {arm: view.ee_pose_base(arm) for arm in ARMS}
        # The recorded action: the commanded absolute targets relative to the measured EE poses.
        action = target_to_action(target, current, env.robot.dof_mask)  # (26,)
        frame = self._frame_record(action, current) if self.recording.active is not None else None
        self.obs = env.step_targets(target)
        self.frame = int(self.obs["frame"])
        if frame is not None:
            frame.joint_targets = env.joint_targets()  # the ctrl this tick's command produced
            self.recording.add(frame)
        for ev in self.obs["rubric_events"]:
            self._emit("info", f"rubric: '{ev.key}' scored at frame {ev.frame} (+{ev.points:g})")
        self._publish(action)

    def _frame_record(self, action: np.ndarray, current: dict):
        """The LeRobot frame of this tick: the observation *before* the step, paired with its action."""
        from collection.frame import RecordedFrame

        env = self.env
        return RecordedFrame(
            state=np.asarray(self.obs["state"], dtype=np.float32),
            action=np.asarray(action, dtype=np.float32),
            joint_targets=env.joint_targets(),
            physics_state=env.physics_state(),
            time=float(env.view.time),
            ee_poses={arm: (pos, mat_to_quat(rot)) for arm, (pos, rot) in current.items()},
            events=tuple(f"rubric:{e.key}" for e in self.obs["rubric_events"]),
        )

    def _publish(self, action: np.ndarray) -> None:
        env = self.env
        data = env.view.data
        rubric = env.rubric
        self.snapshots.put(
            TickSnapshot(
                epoch=self.epoch,
                scene_key=(self.spec.robot, self.spec.task, self.spec.seed),
                model=env.model,
                frame=self.frame,
                time=float(data.time),
                xpos=data.xpos.copy(),
                xquat=data.xquat.copy(),
                physics_state=env.physics_state(),
                action=np.asarray(action, dtype=float).copy(),
                ee_world={arm: env.view.ee_pose(arm) for arm in ARMS},
                progress=float(rubric.progress),
                rubric=tuple(rubric.timeline()),
                recording=self.recording.active is not None,
                episode_frames=self.recording.frames,
            )
        )

    def render_cameras(
        self, cameras: tuple[str, ...] | None = None, size: tuple[int, int] | None = None
    ) -> dict[str, np.ndarray]:
        """Images of the live scene as it is now (camera -> (H, W, 3) uint8, default: the recorded size).

        Rendered by the camera feed's twin on the feed's thread, never by the live env, so no panel's
        render can bind a GL context to its own thread and break a later reset or recording.
        """
        robot_cams = tuple(self.env.robot.cameras)
        cams = robot_cams if cameras is None else tuple(cameras)
        unknown = [c for c in cams if c not in robot_cams]
        if unknown:
            raise AppError(
                f"robot {self.spec.robot!r} has no camera {', '.join(unknown)}; cameras: {', '.join(robot_cams)}"
            )
        return self.cameras.render_now(cams, tuple(size or self.config.image_size))

    def step(self, n: int = 1) -> TickSnapshot:
        """Run ``n`` control ticks synchronously (tests, benchmarks); returns the last snapshot."""
        for _ in range(n):
            self.loop.step_once()
        return self.snapshots.get()[1]

    # -- clients & lock --------------------------------------------------------------------------------

    def connect(self, client_id: int) -> None:
        self.clients.add(client_id)
        self._saved_by.setdefault(client_id, 0)

    def disconnect(self, client_id: int) -> None:
        """A browser went away: if it was operating, stop the robot safely and free the lock."""
        self.clients.remove(client_id)
        if self.lock.holder == client_id:
            self.hold_still()
            self.lock.release(client_id)
            self._emit("warning", f"browser {client_id} disconnected while operating; robot stopped, control released")

    def take_control(self, client_id: int) -> None:
        self.clients.require(client_id)
        self.lock.take(client_id)

    def release_control(self, client_id: int) -> None:
        if self.lock.holder == client_id:
            self.hold_still()
        self.lock.release(client_id)

    def hold_still(self) -> None:
        """Arms hold their current measured poses; the base stops."""
        with self.loop.exclusive():
            view = self.env.view
            self.command.hold({arm: view.ee_pose_base(arm) for arm in ARMS})

    # -- scene configuration ----------------------------------------------------------------------------

    def configure(
        self, client_id: int, robot: str | None = None, task: str | None = None, seed: int | None = None
    ) -> EnvSpec:
        """Switch robot / task / seed (rebuilds the scene). Not while recording."""
        self.lock.require(client_id)
        if self.recording.active is not None:
            raise AppError("stop or discard the recording before changing robot, task or seed")
        robot = robot or self.spec.robot
        if robot not in robot_names():
            raise AppError(f"unknown robot {robot!r}; valid robots: {', '.join(robot_names())}")
        task = task or (self.spec.task if robot in _task_robots(self.spec.task) else self._first_task(robot))
        if task not in tasks_for(robot):
            raise AppError(
                f"task {task!r} does not support robot {robot!r}; tasks for {robot}: {', '.join(tasks_for(robot))}"
            )
        seed = self.spec.seed if seed is None else _check_seed(seed)

        prepared = self._prepare(seed) if (robot, task) == (self.spec.robot, self.spec.task) else None

        def rebuild() -> None:
            if (robot, task) == (self.spec.robot, self.spec.task):
                self._reset_env(seed, prepared)
            else:
                self._load(EnvSpec(robot, task, seed, self.config.fps, self.config.image_size))

        self.loop.call(rebuild)
        return self.spec

    def reset(self, client_id: int, seed: int | None = None) -> EnvSpec:
        """Re-lay the scene from ``seed`` (default: the current seed)."""
        return self.configure(client_id, seed=seed)

    # -- teleop -------------------------------------------------------------------------------------

    def ee_pose_world(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        return self.env.view.ee_pose(arm)

    def target_world(self, arm: str) -> tuple[np.ndarray, np.ndarray]:
        """The commanded EE pose of ``arm`` in the world (where its gizmo belongs)."""
        t = self.command.snapshot().arms[arm]
        return self.env.view.to_world(t.pos, t.rot)

    def teleop_set_target(self, client_id: int, arm: str, position: np.ndarray, wxyz: np.ndarray) -> None:
        """Absolute EE target from a gizmo, in the world frame; stored in the base frame."""
        self.lock.require(client_id)
        if arm not in ARMS:
            raise AppError(f"unknown arm {arm!r}; valid arms: {', '.join(ARMS)}")
        pos_b, rot_b = self.env.view.to_base(np.asarray(position, dtype=float), quat_to_mat(wxyz))
        self.command.set_arm_pose(arm, pos_b, rot_b)

    def set_gripper(self, client_id: int, arm: str, opening: float) -> None:
        self.lock.require(client_id)
        self.command.set_gripper(arm, opening)

    def set_base_velocity(self, client_id: int, vx: float, vy: float, wz: float) -> None:
        """A standing base velocity (sliders); it holds until changed or stopped."""
        self.lock.require(client_id)
        self._require_part("has_base", "mobile base")
        self.command.set_base_velocity(vx, vy, wz)

    def drive(self, client_id: int, vx: float, vy: float, wz: float) -> None:
        """A held drive-pad button: the velocity lapses unless repeated within ``DRIVE_DEADMAN_S``."""
        self.lock.require(client_id)
        self._require_part("has_base", "mobile base")
        self.command.set_base_velocity(vx, vy, wz, expires_at=time.monotonic() + DRIVE_DEADMAN_S)

    def set_lift(self, client_id: int, height: float) -> None:
        self.lock.require(client_id)
        self._require_part("has_lift", "lift")
        self.command.set_lift(height)

    def set_head(self, client_id: int, pan: float, tilt: float) -> None:
        self.lock.require(client_id)
        self._require_part("has_head", "head")
        self.command.set_head(pan, tilt)

    def _require_part(self, flag: str, what: str) -> None:
        robot = self.env.robot
        if not getattr(robot, flag):
            mobile = [r for r in robot_names() if getattr(_robot_info(r), flag)]
            raise AppError(f"robot {robot.name!r} has no {what}; robots with one: {', '.join(mobile)}")

    # -- recording ---------------------------------------------------------------------------------

    def set_dataset_name(self, name: str | None) -> None:
        """User-named dataset for the next episodes; ``None``/empty -> one dataset per (robot, task)."""
        self.dataset_name = check_name(name, "dataset name") if name else None

    def current_dataset(self) -> str:
        return self.dataset_name or default_dataset_name(self.spec.robot, self.spec.task)

    def schema(self):
        """The dataset schema of the live env (robot, cameras, state layout, image size)."""
        from collection.features import DatasetSchema

        env = self.env
        return DatasetSchema(
            robot=env.robot.name,
            fps=int(self.config.fps),
            cameras=tuple(env.robot.cameras),
            image_size=tuple(self.config.image_size),
            state_names=tuple(env.state_names),
            joint_target_names=tuple(env.joint_target_names),
            physics_state_dim=int(env.physics_state().shape[0]),
            dof_mask=tuple(bool(b) for b in env.robot.dof_mask),
        )

    def start_recording(self, client_id: int, dataset: str | None = None) -> str:
        """Start an episode from a fresh reset of the current seed (the arms go home, the objects back to the
        seed's layout, so the seed reproduces frame 0); returns the dataset name.

        ``dataset`` empty or ``None`` records into ``<robot>_<task>``, whatever name was used before.
        """
        self.lock.require(client_id)
        self.set_dataset_name(dataset)
        name = self.current_dataset()
        # Opening the dataset here, not on the control thread: the save process opens it (lerobot
        # creates or loads it, and a first Record may wait for that process to start), while the
        # live scene keeps running. begin() finds it cached.
        self.recording.recorder(name, self.schema())

        def begin() -> None:
            self._reset_env(self.spec.seed)  # frame 0 is the seeded layout, so the seed reproduces it
            ins = self.env.instruction
            meta = EpisodeMeta(
                dataset=name,
                spec=self.spec,
                instruction=ins.goal,
                paraphrases=tuple(ins.paraphrases),
                step_instructions=tuple(ins.steps),
            )
            self.recording.start(meta, self.schema())

        self.loop.call(begin)
        self._emit(
            "info",
            f"recording episode into {name!r}: the scene was reset to seed {self.spec.seed}'s start layout (arms home)",
        )
        return name

    def stop_recording(self, client_id: int, next_seed: bool = True) -> SaveRecord:
        """Queue the episode for saving (returns at once); then the scene moves to the next seed's layout
        (``next_seed``) or stays exactly as it is.

        The episode is handed to the saver before anything else happens to the scene, so a failure laying
        out the next scene never leaves the recording running: it is reported after the episode is queued.
        """
        self.lock.require(client_id)

        def stop():
            rubric = self.env.rubric
            return self.recording.take(rubric.timeline(), rubric.progress, rubric.success)

        stopped = self.loop.call(stop)
        # Storing the episode takes ~0.1 s a recorded minute: on this thread, while the control thread
        # ticks on (and records on, so a failure here leaves the episode recording, nothing lost).
        record = self.recording.queue_save(stopped)
        self.loop.call(lambda: self.recording.end(stopped))
        record.future.add_done_callback(lambda f: self._save_done(f, client_id))
        if next_seed:
            try:
                seed = self.spec.seed + 1
                prepared = self._prepare(seed)  # here, not on the control thread (which records no more)
                self.loop.call(lambda: self._reset_env(seed, prepared))
            except Exception as exc:  # noqa: BLE001 - the episode is safe; say what did not happen
                raise AppError(
                    f"the episode is being saved, but the next scene could not be laid out: {type(exc).__name__}: {exc}"
                ) from exc
        return record

    def _save_done(self, future, client_id: int | None = None) -> None:
        exc = future.exception()
        if exc is not None:
            self._thread_error(exc)
        else:
            saved = future.result()
            if client_id is not None:
                self._saved_by[client_id] = self._saved_by.get(client_id, 0) + 1
            self._emit("info", f"saved episode {saved.index} ({saved.num_frames} frames, {saved.seconds:.1f} s)")

    def saved_by(self, client_id: int) -> int:
        """Episodes this browser recorded that have finished saving (since it connected)."""
        return self._saved_by.get(client_id, 0)

    def discard_recording(self, client_id: int) -> int:
        """Drop the episode in progress; the scene stays where it is."""
        self.lock.require(client_id)
        with self.loop.exclusive():
            return self.recording.discard()

    def rerecord(self, client_id: int) -> str:
        """Discard the episode in progress and start it again from the same seed, into the same dataset."""
        name = self.dataset_name  # as chosen at Start (None: <robot>_<task>)
        self.discard_recording(client_id)
        return self.start_recording(client_id, name)

    def recording_status(self) -> RecordingStatus:
        return self.recording.status()

    def wait_saves(self, timeout: float | None = 120.0) -> list:
        return self.recording.wait(timeout)

    # -- datasets, review, annotation -------------------------------------------------------------

    def datasets(self):
        """Every dataset under the data dir; one this studio is saving into may read as broken mid-save,
        which is reported as such rather than as damage."""
        from app.recording import scan

        out = []
        for d in scan(self.data_dir):
            if d.broken and self.recording.is_busy(d.name):
                d = replace(d, reason=f"an episode is being saved right now; refresh in a moment ({d.reason})")
            out.append(d)
        return out

    def dataset_path(self, name: str) -> Path:
        path = safe_child(self.data_dir, name, "dataset name")
        if not (path / "meta" / "info.json").is_file():
            known = [d.name for d in self.datasets()]
            raise AppError(f"no dataset {name!r} under {self.data_dir}; datasets: {', '.join(known) or 'none'}")
        return path

    def annotations(self, name: str):
        from app.recording import AnnotationEditor

        if self.recording.is_busy(name):
            self.wait_saves()
        return AnnotationEditor(self.dataset_path(name))

    def delete_episode(self, name: str, episode: int) -> int:
        """Delete one episode (later ones shift down); returns how many episodes are left."""
        path = self.dataset_path(name)
        self.recording.release(name)
        from app.recording import AnnotationEditor

        return AnnotationEditor(path).delete_episode(episode)

    def review(self, name: str, episode: int):
        from app.recording import EpisodeReview

        return EpisodeReview.load(self.dataset_path(name), episode)

    # -- shutdown ------------------------------------------------------------------------------------

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.loop.call(self.env.close)  # its renderers belong to the control thread
        except Exception:  # noqa: BLE001 - shutting down must reach the rest
            traceback.print_exc()
        self.loop.stop()
        self.cameras.stop()
        self.recording.close()


def _check_seed(seed) -> int:
    try:
        seed = int(seed)
    except (TypeError, ValueError):
        raise AppError(f"seed must be an integer, got {seed!r}") from None
    if seed < 0:
        raise AppError(f"seed must be >= 0, got {seed}")
    return seed


def _task_robots(task: str) -> tuple[str, ...]:
    from sim.tasks.base import get_task

    return get_task(task).robots


def _robot_info(name: str):
    from sim.robots import get_robot

    return get_robot(name)
