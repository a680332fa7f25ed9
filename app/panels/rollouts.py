"""Rollouts: run a checkpoint on the live robot, watch it (scene, cameras, rubric, predicted chunks),
record it as an ``eval_…`` episode, or evaluate it headless in the background.

Studio hook (one line in ``Studio._tick``)::

    target = self.driver.next_target(self.command.snapshot()) if self.driver is not None else self.command.snapshot()

with ``self.driver = None`` in ``Studio.__init__``; this panel sets and clears ``studio.driver``.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from app.errors import AppError
from app.panels.cameras import CameraPanel
from app.panels.common import PanelContext
from app.panels.rubric import RubricPanel

CHUNK_COLORS = {"left": (30, 110, 240), "right": (240, 120, 30)}
NONE = "(no checkpoints under runs/)"


def checkpoint_choices(data_dir: Path) -> list[str]:
    """Run dirs (and checkpoint folders) under ``data_dir/runs``, as paths relative to ``data_dir``."""
    from policy.inference.checkpoint_files import TRAINER_FILE, is_run_dir

    runs = Path(data_dir) / "runs"
    if not runs.is_dir():
        return []
    found = []
    for run in sorted(p for p in runs.iterdir() if p.is_dir()):
        if is_run_dir(run) and any((run / "checkpoints").glob(f"step_*/{TRAINER_FILE}")):
            found.append(str(run.relative_to(data_dir)))
            found += [
                str(c.relative_to(data_dir))
                for c in sorted((run / "checkpoints").glob("step_*"))
                if (c / TRAINER_FILE).is_file()
            ]
    return found


def resolve_choice(data_dir: Path, choice: str) -> Path:
    """A dropdown value back to a folder, refusing anything outside the data dir."""
    root = Path(data_dir).resolve()
    path = (root / choice).resolve()
    if choice == NONE or not path.is_relative_to(root) or not path.is_dir():
        raise AppError(f"choose a checkpoint under {root / 'runs'}; {choice!r} is not one")
    return path


def eval_dataset_name(task: str) -> str:
    return f"eval_{task}"


class RolloutsPanel:
    def __init__(self, ctx: PanelContext) -> None:
        from app.studio import tasks_for

        self.ctx = ctx
        studio = ctx.studio
        gui = ctx.client.gui
        choices = checkpoint_choices(studio.data_dir) or [NONE]
        self.checkpoint = gui.add_dropdown("Checkpoint", choices, initial_value=choices[0])
        self.refresh_list = gui.add_button("Refresh checkpoints", icon="refresh")
        tasks = tasks_for(studio.spec.robot)
        self.task = gui.add_dropdown("Task", tasks, initial_value=studio.spec.task)
        self.seed = gui.add_number("Seed", initial_value=int(studio.spec.seed), min=0, step=1)
        self.instruction = gui.add_text("Instruction", initial_value=studio.env.instruction.goal)
        self.smooth = gui.add_checkbox("Smooth chunks (ruckig)", initial_value=True)
        self.record = gui.add_checkbox("Record as episode", initial_value=False)
        self.start = gui.add_button("Start rollout", icon="player-play", color="green")
        self.stop = gui.add_button("Stop", icon="player-stop", color="red", visible=False)
        self.status = gui.add_markdown("Idle.")
        self.progress = gui.add_progress_bar(0.0, color="green")
        with gui.add_folder("Cameras", expand_by_default=False):
            self.cameras = CameraPanel(ctx)
        with gui.add_folder("Rubric"):
            self.rubric = RubricPanel(ctx)
        with gui.add_folder("Evaluate (headless, background)", expand_by_default=False):
            self.eval_episodes = gui.add_number("Episodes per task", initial_value=5, min=1, step=1)
            self.eval_run = gui.add_button("Run evaluation", icon="chart-bar")
            self.eval_table = gui.add_markdown("")
        self._eval_job = None
        self._loading_since: float | None = None
        self._owner = False
        self._serial = 0
        self._lines: list = []
        # Stop (a GUI thread) and refresh (the scene thread) both write the status line: without this a
        # refresh that read the driver just before Stop could overwrite "stopped" with the old rollout's.
        self._status_lock = threading.Lock()
        self.refresh_list.on_click(ctx.guard(self._refresh_choices))
        self.task.on_update(ctx.user_guard(self._task_changed))
        self.start.on_click(ctx.guard(self._start))
        self.stop.on_click(ctx.guard(self._stop_clicked))
        self.eval_run.on_click(ctx.guard(self._evaluate))

    # -- callbacks -------------------------------------------------------------------------------

    def _refresh_choices(self, _=None) -> None:
        choices = checkpoint_choices(self.ctx.studio.data_dir) or [NONE]
        self.checkpoint.options = choices
        if self.checkpoint.value not in choices:
            self.checkpoint.value = choices[0]

    def _task_changed(self, _) -> None:
        import sim

        task = sim.get_task(self.task.value)
        self.instruction.value = task.instruction(task.sample_layout(int(self.seed.value))).goal

    def _start(self, _) -> None:
        from app.rollouts import RolloutDriver

        studio, me = self.ctx.studio, self.ctx.client_id
        if getattr(studio, "driver", None) is not None and studio.driver.active:
            raise AppError("a rollout is running already; stop it first")
        path = resolve_choice(studio.data_dir, self.checkpoint.value)
        studio.configure(me, task=self.task.value, seed=int(self.seed.value))  # needs the operator lock
        instruction = self.instruction.value.strip() or studio.env.instruction.goal
        if self.record.value:
            self._start_recording(instruction)
        driver = RolloutDriver(studio, path, instruction=instruction, smooth=bool(self.smooth.value))
        studio.driver = driver
        driver.start()
        self._loading_since = time.monotonic()
        self.status.content = f"**loading** — starting a model process for `{path.name}` …"
        self._owner = True  # this browser started it: it stops it (and saves the episode) when done
        self.start.visible, self.stop.visible = False, True

    def _start_recording(self, instruction: str) -> None:
        """Record the rollout as an episode of ``eval_<task>`` with source "rollout" (from frame 0 of
        the freshly configured seed), through the studio's own recorder."""
        from app.recording import EpisodeMeta

        studio = self.ctx.studio
        ins = studio.env.instruction
        meta = EpisodeMeta(
            dataset=eval_dataset_name(self.task.value),
            spec=studio.spec,
            instruction=instruction,
            paraphrases=tuple(ins.paraphrases),
            step_instructions=tuple(ins.steps),
            source="rollout",
        )
        with studio.loop.exclusive():
            studio.recording.start(meta, studio.schema())

    def _stop_clicked(self, _) -> None:
        self.ctx.studio.lock.require(self.ctx.client_id)
        self._stop()

    def _stop(self, _=None, ended: str | None = None) -> None:
        """Stop within one control tick: the driver is detached first (the next tick already uses the held
        teleop command, so the chunk in flight is abandoned and the robot holds where it is); closing the
        policy worker process, which takes seconds, happens on a thread afterwards. ``ended``: the status
        of a rollout that finished or failed by itself, kept on the page (a failed load says why)."""
        self._owner = False
        studio = self.ctx.studio
        driver = getattr(studio, "driver", None)
        if driver is not None:
            studio.driver = None  # the control thread reads it once per tick
            studio.hold_still()  # waits out the current tick, then holds the measured poses
            with self._status_lock:
                self.status.content = ended or "**stopped** — the robot holds where it is."
            threading.Thread(target=driver.stop, name="wall-rollout-stop", daemon=True).start()
        if studio.recording.active is not None:
            studio.stop_recording(self.ctx.client_id)
        self.start.visible, self.stop.visible = True, False
        self._loading_since = None

    def _evaluate(self, _) -> None:
        from app.rollouts import EvalConfig, launch_eval

        if self._eval_job is not None and self._eval_job.running:
            raise AppError("an evaluation is running already")
        studio = self.ctx.studio
        path = resolve_choice(studio.data_dir, self.checkpoint.value)
        cfg = EvalConfig(
            checkpoint=str(path),
            tasks=(self.task.value,),
            episodes=int(self.eval_episodes.value),
            robot=studio.spec.robot,
            seed=int(self.seed.value),
            image_size=tuple(studio.config.image_size),
            smooth=bool(self.smooth.value),
        )
        run = path if (path / "latest").is_file() else path.parents[1]
        out = run / "eval" / f"{self.task.value}_{time.strftime('%Y%m%d-%H%M%S')}.json"
        self._eval_job = launch_eval(cfg, out)
        self.eval_table.content = f"evaluating {cfg.episodes} episode(s) of `{cfg.tasks[0]}` → `{out.name}` …"

    # -- refresh (scene thread) ------------------------------------------------------------------

    def refresh(self, snap) -> None:
        self.cameras.refresh(snap)
        self.rubric.refresh(snap)
        self._refresh_eval()
        driver = getattr(self.ctx.studio, "driver", None)
        if driver is None:
            return
        s = driver.snapshot()
        if s.state == "loading":
            waited = time.monotonic() - (self._loading_since or time.monotonic())
            message = f"loading the policy into a model process ({waited:.0f} s; the robot holds meanwhile) …"
        elif s.state == "running" and s.chunks == 0:
            message = f"{s.message}; warming up: waiting for the first action chunk (the robot holds) …"
        else:
            message = s.message
        lines = [f"**{s.state}** — {message}", f"steps {s.steps}, chunks {s.chunks}"]
        if s.latency_s is not None:
            lines.append(f"latency {1e3 * s.latency_s:.0f} ms, skipped {s.skipped} action(s) of the newest chunk")
        if s.held_by:
            lines.append(f"<span style='color:#e03131'>**holding still:** {s.held_by['message']}</span>")
        elif s.faults:
            lines.append(f"last rejected chunk: {s.faults[-1]['message']}")
        with self._status_lock:
            if self.ctx.studio.driver is not driver:
                return  # stopped meanwhile: the page already says so
            self.status.content = "  \n".join(lines)
        if s.state in ("done", "failed") and self._owner:
            self._stop(ended=self.status.content + "  \nthe robot holds where it is.")
            return
        self.progress.value = float(s.progress)
        if s.chunk_paths is not None and s.chunk_serial != self._serial:
            self._serial = s.chunk_serial
            self._draw_chunk(s.chunk_paths)

    def _draw_chunk(self, paths: list[np.ndarray]) -> None:
        scene = self.ctx.client.scene
        for arm, pts in zip(("left", "right"), paths):
            if len(pts) >= 2:
                scene.add_spline_catmull_rom(
                    f"/rollout/chunk_{arm}", np.asarray(pts, dtype=np.float32), color=CHUNK_COLORS[arm], thickness=0.004
                )

    def _refresh_eval(self) -> None:
        job = self._eval_job
        if job is None or job.running:
            return
        from app.rollouts import format_table

        self._eval_job = None
        try:
            report = job.report()
        except AppError as exc:
            self.eval_table.content = f"evaluation failed: {exc}"
            return
        self.eval_table.content = "```\n" + format_table(report) + "\n```"
