"""The job registry: background training processes, ``python -m policy.train`` (Wall-OSS) or
``python -m policy.train.baseline`` (LeRobot ACT), tracked in SQLite.

The registry lives at ``<data dir>/jobs.sqlite``; each job's run folder is ``<data dir>/runs/<name>``
with the trainer's ``metrics.jsonl``, ``status.json``, ``checkpoints/`` and the process's
``train.log``. A job runs in its own session (process group), so cancelling it stops torchrun's
workers too, and a server restart neither kills it nor loses it: :meth:`JobRegistry.reattach`
keeps jobs whose pid is alive with the recorded command line, and marks dead ones done or failed
(with their last log lines) from the trainer's ``status.json``.

Job states: ``running`` -> ``done`` | ``failed`` | ``cancelled``.

What a job runs is :mod:`app.jobs.spec`; what it leaves in its run folder, :mod:`app.jobs.run_files`;
its evaluation during training (the registry's eval watcher, :meth:`JobRegistry.poll_evals`),
:mod:`app.jobs.eval_curve`.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
import traceback
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from app.errors import AppError, check_name, safe_child
from app.jobs.eval_curve import (
    EVAL_LATENCY_S,
    EVAL_NICE,
    EVAL_POLL_S,
    EVALS_DIR,
    new_eval_curve,
    read_eval_curve,
    record_eval_result,
    training_minutes,
    write_eval_curve,
)
from app.jobs.run_files import (
    STATUS_FILE,
    baseline_summary,
    checkpoint_step,
    last_step,
    log_step,
    read_status,
    tail_lines,
    write_json,
)
from app.jobs.spec import TrainJobSpec, dataset_recording
from sim.env_defaults import child_environment

DB_FILE = "jobs.sqlite"
RUNS_DIR = "runs"
LOG_FILE = "train.log"
STATES = ("running", "done", "failed", "cancelled")
FINISHED = ("done", "failed", "cancelled")
_SCHEMA = """
CREATE TABLE IF NOT EXISTS jobs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    name TEXT NOT NULL UNIQUE,
    config TEXT NOT NULL,
    argv TEXT NOT NULL,
    status TEXT NOT NULL,
    pid INTEGER,
    run_dir TEXT NOT NULL,
    log_path TEXT NOT NULL,
    step INTEGER NOT NULL DEFAULT 0,
    total_steps INTEGER NOT NULL,
    created REAL NOT NULL,
    started REAL,
    finished REAL,
    error TEXT
)
"""


# -- the job record -------------------------------------------------------------------------------


@dataclass
class Job:
    id: int
    name: str
    config: dict[str, Any]
    argv: list[str]
    status: str
    pid: int | None
    run_dir: Path
    log_path: Path
    step: int
    total_steps: int
    created: float
    started: float | None
    finished: float | None
    error: str | None

    @property
    def policy(self) -> str:
        return str(self.config.get("policy") or "wall-oss")  # jobs from before the ACT choice are Wall-OSS

    @property
    def budget_s(self) -> float | None:
        """An ACT job's wall-clock budget: it ends at this or at its steps, whichever comes first."""
        minutes = self.config.get("minutes")
        return 60.0 * float(minutes) if minutes else None

    @property
    def progress(self) -> float:
        if self.status == "done":
            return 1.0  # a time-budgeted run ends before its step bound
        frac = self.step / self.total_steps if self.total_steps else 0.0
        if self.status == "running" and self.budget_s and self.started is not None:
            frac = max(frac, (time.time() - self.started) / self.budget_s)
        return min(1.0, frac)

    def eta_seconds(self, now: float | None = None) -> float | None:
        """Remaining time at the average rate so far (None before the first step)."""
        if self.status != "running" or self.step <= 0 or self.started is None:
            return None
        elapsed = (now or time.time()) - self.started
        eta = elapsed / self.step * max(0, self.total_steps - self.step)
        return min(eta, max(0.0, self.budget_s - elapsed)) if self.budget_s else eta

    def summary(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "name": self.name,
            "status": self.status,
            "pid": self.pid,
            "step": self.step,
            "total_steps": self.total_steps,
            "progress": round(self.progress, 4),
            "run_dir": str(self.run_dir),
            "created": self.created,
            "started": self.started,
            "finished": self.finished,
            "eta_s": self.eta_seconds(),
            "error": self.error,
            "config": self.config,
        }


def _row_to_job(row: sqlite3.Row) -> Job:
    return Job(
        id=row["id"],
        name=row["name"],
        config=json.loads(row["config"]),
        argv=json.loads(row["argv"]),
        status=row["status"],
        pid=row["pid"],
        run_dir=Path(row["run_dir"]),
        log_path=Path(row["log_path"]),
        step=row["step"],
        total_steps=row["total_steps"],
        created=row["created"],
        started=row["started"],
        finished=row["finished"],
        error=row["error"],
    )


# -- processes ------------------------------------------------------------------------------------


def process_cmdline(pid: int) -> list[str] | None:
    """The live (non-zombie) process's argv, or None when no such process runs."""
    proc = Path(f"/proc/{pid}")
    try:
        stat = (proc / "stat").read_text()
        if stat[stat.rindex(")") + 2] in "ZX":  # exited, waiting to be reaped
            return None
        raw = (proc / "cmdline").read_bytes()
    except (OSError, ValueError, IndexError):
        return None
    return [part.decode(errors="replace") for part in raw.split(b"\0") if part]


def is_our_process(pid: int | None, argv: list[str]) -> bool:
    """Alive and running the recorded command (a recycled pid runs something else)."""
    return pid is not None and process_cmdline(pid) == argv


def _lower_priority(pid: int, nice: int = EVAL_NICE) -> None:
    """Renice the evaluation's whole process group (it leads a session): its workers inherit it."""
    try:
        target = min(19, os.getpriority(os.PRIO_PROCESS, 0) + nice)
        os.setpriority(os.PRIO_PGRP, pid, target)
    except (OSError, AttributeError):
        pass  # best effort: a platform without priorities still evaluates


# -- the registry ---------------------------------------------------------------------------------


class JobRegistry:
    """SQLite-backed list of jobs under ``data_dir``; safe to use from several threads.

    ``watch_evals`` starts the thread that evaluates jobs during training (the studio's registry);
    without it (the CLI, tests) :meth:`poll_evals` runs only when called.
    """

    def __init__(self, data_dir: str | Path, python: str | None = None, watch_evals: bool = False) -> None:
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.runs_dir = self.data_dir / RUNS_DIR
        self.python = python or sys.executable
        self._lock = threading.Lock()
        self._children: dict[int, subprocess.Popen] = {}  # jobs this process started (each has a reaper thread)
        self._exit_codes: dict[int, int] = {}  # reaped trainers' exit codes, until their state settles
        self._cancelling: set[int] = set()
        self._closed = False
        self._eval_lock = threading.RLock()  # one poll_evals at a time (the watcher thread, a test, cancel)
        self._evals: dict[int, Any] = {}  # job id -> app.rollouts.eval.EvalJob this process started
        self._wake = threading.Event()
        self._db = sqlite3.connect(self.data_dir / DB_FILE, check_same_thread=False, isolation_level=None)
        self._db.row_factory = sqlite3.Row
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute(_SCHEMA)
        self.reattach()
        self._watcher: threading.Thread | None = None
        if watch_evals:
            self._watcher = threading.Thread(target=self._watch_evals, name="wall-job-evals", daemon=True)
            self._watcher.start()

    def close(self) -> None:
        self._wake.set()
        if self._watcher is not None and self._watcher is not threading.current_thread():
            self._watcher.join(timeout=10.0)
        with self._eval_lock, self._lock:
            self._closed = True
            self._db.close()

    # -- queries --------------------------------------------------------------------------------

    def jobs(self) -> list[Job]:
        self.refresh_all()
        with self._lock:
            rows = self._db.execute("SELECT * FROM jobs ORDER BY id DESC").fetchall()
        return [_row_to_job(r) for r in rows]

    def get(self, job_id: int) -> Job:
        with self._lock:
            row = self._db.execute("SELECT * FROM jobs WHERE id = ?", (int(job_id),)).fetchone()
        if row is None:
            with self._lock:
                ids = [r[0] for r in self._db.execute("SELECT id FROM jobs ORDER BY id")]
            raise AppError(f"no job {job_id}; jobs: {', '.join(map(str, ids)) or 'none'}")
        return _row_to_job(row)

    def _update(self, job_id: int, **values: Any) -> None:
        cols = ", ".join(f"{k} = ?" for k in values)
        with self._lock:
            self._db.execute(f"UPDATE jobs SET {cols} WHERE id = ?", (*values.values(), job_id))

    # -- launching -------------------------------------------------------------------------------

    def launch(self, spec: TrainJobSpec, env: dict[str, str] | None = None) -> Job:
        name = check_name(spec.name or spec.default_name, "job name")
        run_dir = safe_child(self.runs_dir, name, "job name")
        with self._lock:
            taken = self._db.execute("SELECT 1 FROM jobs WHERE name = ?", (name,)).fetchone()
        if taken or run_dir.exists():
            raise AppError(f"a job or run named {name!r} exists already; choose another name")
        if spec.eval_task is not None:
            # Checked now, not when the first checkpoint lands: the robot and rate the job's checkpoints are
            # evaluated with are the datasets', and the task must exist for that robot.
            import sim

            robot, fps = dataset_recording(self.data_dir, spec.datasets)
            robots = sim.get_task(spec.eval_task).robots
            if robot not in robots:
                raise AppError(
                    f"evaluation task {spec.eval_task!r} does not support robot {robot!r} (the datasets' "
                    f"robot); it supports {', '.join(robots)}"
                )
            spec = replace(spec, eval_robot=robot, eval_fps=fps)
        argv = [self.python, "-m", spec.module, *spec.trainer_args(self.data_dir, run_dir)]
        run_dir.mkdir(parents=True)
        if spec.eval_task is not None:
            write_eval_curve(run_dir, new_eval_curve(spec.to_dict()))
        log_path = run_dir / LOG_FILE
        now = time.time()
        with self._lock:
            cur = self._db.execute(
                "INSERT INTO jobs (name, config, argv, status, run_dir, log_path, total_steps, created) "
                "VALUES (?, ?, ?, 'running', ?, ?, ?, ?)",
                (name, json.dumps(spec.to_dict()), json.dumps(argv), str(run_dir), str(log_path), spec.steps, now),
            )
            job_id = int(cur.lastrowid)
        child_env = {**child_environment(), "PYTHONUNBUFFERED": "1", **(env or {})}
        try:
            with log_path.open("ab") as log:
                proc = subprocess.Popen(
                    argv,
                    stdout=log,
                    stderr=subprocess.STDOUT,
                    stdin=subprocess.DEVNULL,
                    cwd=_project_root(),
                    env=child_env,
                    start_new_session=True,
                )
        except OSError as exc:
            self._update(job_id, status="failed", finished=time.time(), error=f"could not start: {exc}")
            raise AppError(f"could not start the training process: {exc}") from exc
        self._children[job_id] = proc
        self._update(job_id, pid=proc.pid, started=time.time())
        # Wait for the process in the background: it is reaped the moment it exits (no defunct trainer under
        # the server, even if nobody looks at the job or another registry cancels it) and its state settles.
        threading.Thread(target=self._reap, args=(job_id, proc), name=f"wall-job-{job_id}-reaper", daemon=True).start()
        return self.get(job_id)

    def _reap(self, job_id: int, proc: subprocess.Popen) -> None:
        self._exit_codes[job_id] = proc.wait()
        self._children.pop(job_id, None)
        if job_id in self._cancelling or self._closed:
            return  # cancel() writes the final state itself
        try:
            self.refresh(job_id)
        except (AppError, sqlite3.Error):  # the registry closed meanwhile: the next one settles it
            pass

    # -- tracking ---------------------------------------------------------------------------------

    def refresh(self, job_id: int) -> Job:
        """Update a running job's progress, and its state once its process has gone."""
        job = self.get(job_id)
        if job.status != "running":
            return job
        step = last_step(job.run_dir)
        if job.policy == "act":
            step = max(step, log_step(job.log_path))
        if self._alive(job) or job.id in self._cancelling:
            if step != job.step:
                self._update(job.id, step=step)
            return self.get(job.id)
        self._finish_dead(job, step)
        return self.get(job.id)

    def refresh_all(self) -> None:
        with self._lock:
            ids = [r[0] for r in self._db.execute("SELECT id FROM jobs WHERE status = 'running'")]
        for job_id in ids:
            self.refresh(job_id)

    def reattach(self) -> list[Job]:
        """After a (server) restart: keep live jobs running, settle the dead ones. Returns the live ones."""
        self.refresh_all()
        with self._lock:
            rows = self._db.execute("SELECT * FROM jobs WHERE status = 'running'").fetchall()
        return [_row_to_job(r) for r in rows]

    def _alive(self, job: Job) -> bool:
        proc = self._children.get(job.id)
        if proc is not None:
            if proc.poll() is None:
                return True
            self._children.pop(job.id, None)
            return False
        return is_our_process(job.pid, job.argv)

    def _finish_dead(self, job: Job, step: int) -> None:
        status = read_status(job.run_dir)
        exit_code = self._exit_codes.pop(job.id, None)
        if status.get("state") != "done" and job.policy == "act":
            # The baseline trainer writes no status.json: its closing summary line (printed after the final
            # checkpoint is committed) says it finished; the file makes the run folder say so too.
            summary = baseline_summary(job.log_path)
            if summary is not None and exit_code in (None, 0) and Path(str(summary["checkpoint"])).is_dir():
                status = {"state": "done", "time": time.time(), **summary}
            else:
                status = {
                    "state": "failed",
                    "time": time.time(),
                    "error": "the ACT trainer exited without finishing"
                    + (f" (exit code {exit_code})" if exit_code is not None else ""),
                }
            write_json(job.run_dir / STATUS_FILE, status)
        if status.get("state") == "done":
            self._update(job.id, status="done", step=step, finished=time.time(), error=None)
            return
        lines = tail_lines(job.log_path, 15)
        reason = status.get("error") or "the training process exited without finishing"
        self._update(
            job.id,
            status="failed",
            step=step,
            finished=time.time(),
            error=reason + ("\n--- last log lines ---\n" + "\n".join(lines) if lines else ""),
        )

    # -- control ---------------------------------------------------------------------------------

    def cancel(self, job_id: int, timeout: float = 10.0) -> Job:
        """SIGTERM the job's process group, SIGKILL it after ``timeout`` seconds; state ``cancelled``."""
        job = self.refresh(job_id)
        if job.status != "running":
            raise AppError(f"job {job.id} is {job.status}, not running")
        self._cancelling.add(job.id)
        try:
            if self._alive(job) and job.pid is not None:
                _signal_group(job.pid, signal.SIGTERM)
                deadline = time.monotonic() + timeout
                while self._alive(job) and time.monotonic() < deadline:
                    time.sleep(0.1)
                if self._alive(job):
                    _signal_group(job.pid, signal.SIGKILL)
                    while self._alive(job) and time.monotonic() < deadline + 5.0:
                        time.sleep(0.1)
            if self._alive(job):
                raise AppError(f"job {job.id} (pid {job.pid}) did not exit after SIGKILL; it is still running")
            proc = self._children.pop(job.id, None)
            if proc is not None:
                proc.wait(5.0)  # reaped here too, in case its reaper thread has not run yet
            finished = time.time()
            # A killed trainer cannot write its own final state: its status.json would say "running" forever.
            if read_status(job.run_dir).get("state") in (None, "running"):
                write_json(
                    job.run_dir / STATUS_FILE,
                    {"state": "cancelled", "time": finished, "error": "cancelled by the user"},
                )
            self._update(
                job.id,
                status="cancelled",
                step=last_step(job.run_dir),
                finished=finished,
                error="cancelled by the user",
            )
        finally:
            self._cancelling.discard(job.id)
        self._stop_eval(job, "stopped: the job was cancelled")
        return self.get(job.id)

    def log_tail(self, job_id: int, n: int = 30) -> list[str]:
        return tail_lines(self.get(job_id).log_path, n)

    def checkpoints(self, job_id: int) -> list[Path]:
        from policy.train.resume_state import list_checkpoints

        return list_checkpoints(self.get(job_id).run_dir)

    def eval_curve(self, job_id: int) -> dict[str, Any]:
        return read_eval_curve(self.get(job_id).run_dir)

    # -- evaluation during training ------------------------------------------------------------------

    def poll_evals(self) -> None:
        """Settle finished evaluations into their curves, then start the next one (one at a time for
        the whole registry: evaluations share the CPU with the trainers)."""
        with self._eval_lock:
            if self._closed:
                return
            jobs = [j for j in self.jobs() if j.config.get("eval_task")]
            busy = False
            for job in jobs:
                busy |= self._settle_eval(job)
            if busy:
                return
            for job in sorted(jobs, key=lambda j: j.id):
                if self._maybe_launch_eval(job):
                    return

    def _eval_running(self, job: Job, pending: dict[str, Any]) -> tuple[bool, int | None]:
        ev = self._evals.get(job.id)
        if ev is not None and ev.process.pid == pending["pid"]:
            return ev.process.poll() is None, ev.process.returncode  # poll() also reaps it
        # Started by an earlier studio (it runs in its own session, so it outlived that one): follow its pid.
        return is_our_process(pending["pid"], pending["argv"]), None

    def _settle_eval(self, job: Job) -> bool:
        """True while ``job`` has an evaluation running."""
        pending = read_eval_curve(job.run_dir).get("pending")
        if not pending:
            return False
        running, exit_code = self._eval_running(job, pending)
        if running:
            return True
        self._evals.pop(job.id, None)
        record_eval_result(job.run_dir, pending, exit_code)
        return False

    def _maybe_launch_eval(self, job: Job) -> bool:
        """Evaluate ``job``'s newest checkpoint if it has not been, and (while the job runs) the interval since
        the previous evaluation has passed; a finished job's final checkpoint is evaluated at once."""
        from policy.train.resume_state import list_checkpoints

        if job.status not in ("running", "done"):
            return False  # a failed or cancelled run's machine time is not spent on it
        curve = read_eval_curve(job.run_dir)
        if curve.get("complete") or curve.get("problem"):
            return False
        ckpts = list_checkpoints(job.run_dir)
        tried = {p["checkpoint"] for p in curve["points"]} | {e["checkpoint"] for e in curve["errors"]}
        if not ckpts or ckpts[-1].name in tried:
            if job.status == "done":
                curve["complete"] = True  # nothing more will land: stop looking at this run
                write_eval_curve(job.run_dir, curve)
            return False
        if job.status == "running":
            last = max((e["started"] for e in curve["points"] + curve["errors"]), default=None)
            every = 60.0 * float(job.config.get("eval_every_minutes") or 0.0)
            if last is not None and time.time() - last < every:
                return False
        self._launch_eval(job, ckpts[-1], curve)
        return True

    def _launch_eval(self, job: Job, checkpoint: Path, curve: dict[str, Any]) -> None:
        from app.rollouts import EvalConfig, launch_eval

        cfg = job.config
        step = checkpoint_step(checkpoint)
        out = job.run_dir / EVALS_DIR / f"{checkpoint.name}.json"
        pending = {
            "checkpoint": checkpoint.name,
            "step": step,
            "minutes": training_minutes(job, step, checkpoint),
            "task": cfg["eval_task"],
            "out": str(out),
            "log": str(out.with_suffix(".log")),
            "started": time.time(),
        }
        try:
            out.unlink(missing_ok=True)  # a report from an earlier studio's attempt is not this run's
            config = EvalConfig(
                checkpoint=str(checkpoint),
                tasks=(cfg["eval_task"],),
                episodes=int(cfg["eval_episodes"]),
                robot=cfg["eval_robot"],
                seed=0,
                fps=int(cfg.get("eval_fps") or 30),
                max_steps=cfg.get("eval_max_steps"),
                latency_s=EVAL_LATENCY_S,
            )
            ev = launch_eval(config, out)
        except (AppError, OSError, ValueError) as exc:
            curve["errors"].append({**pending, "time": time.time(), "error": f"could not start the evaluation: {exc}"})
            write_eval_curve(job.run_dir, curve)
            return
        _lower_priority(ev.process.pid)
        self._evals[job.id] = ev
        curve["pending"] = {**pending, "pid": ev.process.pid, "argv": [str(a) for a in ev.process.args]}
        write_eval_curve(job.run_dir, curve)

    def _stop_eval(self, job: Job, reason: str) -> None:
        with self._eval_lock:
            curve = read_eval_curve(job.run_dir)
            pending = curve.get("pending")
            if not pending:
                return
            if self._eval_running(job, pending)[0]:
                _signal_group(pending["pid"], signal.SIGTERM)
                deadline = time.monotonic() + 10.0
                while self._eval_running(job, pending)[0] and time.monotonic() < deadline:
                    time.sleep(0.1)
                if self._eval_running(job, pending)[0]:
                    _signal_group(pending["pid"], signal.SIGKILL)
            self._evals.pop(job.id, None)
            curve["errors"].append(
                {k: pending.get(k) for k in ("step", "checkpoint", "minutes", "started")}
                | {"time": time.time(), "error": reason}
            )
            curve["pending"] = None
            write_eval_curve(job.run_dir, curve)

    def _watch_evals(self) -> None:
        seen: set[str] = set()
        while not self._wake.wait(EVAL_POLL_S):
            try:
                self.poll_evals()
            except Exception as exc:  # noqa: BLE001 - the watcher must outlive any one job's problem
                if self._closed:
                    return
                if str(exc) not in seen:  # printed once per distinct problem, not every few seconds
                    seen.add(str(exc))
                    traceback.print_exc()


def _signal_group(pid: int, sig: int) -> None:
    try:
        os.killpg(pid, sig)  # the job leads its own session, so its pid is its group id
    except ProcessLookupError:
        pass


def _project_root() -> Path:
    """Where ``python -m policy.train`` resolves the project packages from."""
    return Path(__file__).resolve().parents[2]
