"""Train panel, issue 9 §2-3: evaluate during training (the held-out learning curve of a job) and ACT as a baseline."""

from __future__ import annotations

import argparse
import json
import os
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pytest
from train_fixtures import DATASET, copy_dataset, subprocess_env, tiny_dataset

from app.cli.jobs import add_jobs_parser
from app.errors import AppError
from app.jobs import DB_FILE, JobRegistry, TrainJobSpec
from app.jobs.eval_curve import EVAL_CURVE, new_eval_curve, read_eval_curve, record_eval_result, write_eval_curve

SLEEPER = [sys.executable, "-c", "import time; time.sleep(300)"]  # stands in for a running trainer


def _wait(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


def _fake_dataset(data_dir: Path, name: str = DATASET, robot: str = "aloha", fps: int = 10) -> None:
    meta = data_dir / name / "meta"
    meta.mkdir(parents=True, exist_ok=True)
    (meta / "info.json").write_text(json.dumps({"robot_type": robot, "fps": fps, "features": {}, "total_episodes": 0}))


def _checkpoint(run: Path, step: int) -> Path:
    path = run / "checkpoints" / f"step_{step:06d}"
    path.mkdir(parents=True)
    (path / "trainer.json").write_text(json.dumps({"step": step}))
    return path


def _report(progress: float, success: bool, episodes: int = 2) -> dict:
    """A finished evaluation report, built by the same summarise() the eval process uses."""
    from app.rollouts.eval import EvalConfig, summarise

    results = [
        {
            "task": "block_sorting",
            "robot": "aloha",
            "seed": i,
            "steps": 10,
            "progress": progress,
            "success": success,
            "rubric": [],
            "latency_s": {"median": 0.1},
            "faults": [],
            "chunks": [],
            "executed_chunks": 3,
            "clipped_chunks": 0,
            "rejected_chunks": 0,
        }
        for i in range(episodes)
    ]
    report = summarise(results, EvalConfig(checkpoint="c", tasks=("block_sorting",), episodes=episodes))
    return {**report, "checkpoint": "c", "step": 2, "seconds": 1.5}


def _insert_job(data_dir: Path, name: str, spec: TrainJobSpec, pid: int, argv: list[str]) -> tuple[int, Path]:
    run = data_dir / "runs" / name
    run.mkdir(parents=True)
    config = {**spec.to_dict(), "eval_robot": "aloha", "eval_fps": 10}
    JobRegistry(data_dir).close()  # creates the registry's table
    with sqlite3.connect(data_dir / DB_FILE) as db:
        cur = db.execute(
            "INSERT INTO jobs (name, config, argv, status, pid, run_dir, log_path, total_steps, created, started) "
            "VALUES (?, ?, ?, 'running', ?, ?, ?, 10, ?, ?)",
            (
                name,
                json.dumps(config),
                json.dumps(argv),
                pid,
                str(run),
                str(run / "train.log"),
                time.time(),
                time.time() - 120,
            ),
        )
    write_eval_curve(run, new_eval_curve(config))
    return int(cur.lastrowid), run


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(policy="diffusion"), "unknown policy 'diffusion'; choices: wall-oss, act"),
        (dict(eval_task="juggling"), r"unknown evaluation task 'juggling'; tasks: .*block_sorting, "),
        (dict(eval_task="block_sorting", eval_episodes=0), "held-out episodes must be between 1 and 100, got 0"),
        (dict(eval_task="block_sorting", eval_episodes=2.5), "held-out episodes must be a whole number, got 2.5"),
        (dict(eval_task="block_sorting", eval_every_minutes=-1), "evaluation interval must be between 0 and 10,080"),
        (dict(policy="act", init="runs/a"), r"ACT trains from scratch .*set Init checkpoint to \(none\)"),
        (dict(policy="act", strategy="flow-only"), "strategy, action tokenizer and flow loss are Wall-OSS options"),
        (dict(policy="act", minutes=0.0), "time budget must be between 0.01 and 10,080 minutes, got 0"),
        (dict(policy="act", save_every_minutes=-2.0), r"save every \(minutes\) must be between 0.01"),
        (dict(policy="act", batch_size=5000), "batch size must be between 1 and 1,024"),
        (dict(minutes=5.0), "a time budget and save-every-minutes are ACT options"),
    ],
)
def test_bad_inputs_are_refused_clearly(kw, message):
    with pytest.raises(AppError, match=message):
        TrainJobSpec(datasets=("d",), **kw)


def test_launch_checks_the_eval_task_against_the_datasets_robot(tmp_path):
    _fake_dataset(tmp_path)
    _fake_dataset(tmp_path, "mobile_set", robot="mobile_aloha")
    registry = JobRegistry(tmp_path)
    with pytest.raises(AppError, match="'earphone_sorting' does not support robot 'aloha' .*it supports mobile_aloha"):
        registry.launch(TrainJobSpec(datasets=(DATASET,), name="e", eval_task="earphone_sorting"))
    with pytest.raises(
        AppError, match="datasets recorded on one robot; these are aloha_block_sorting: aloha, mobile_set: mobile_aloha"
    ):
        registry.launch(TrainJobSpec(datasets=(DATASET, "mobile_set"), name="e", eval_task="block_sorting"))
    with pytest.raises(AppError, match="dataset 'absent' has no meta/info.json"):
        registry.launch(TrainJobSpec(datasets=("absent",), name="e", eval_task="block_sorting"))
    assert registry.jobs() == [] and not (tmp_path / "runs" / "e").exists()  # nothing half-launched
    args = TrainJobSpec(
        datasets=(DATASET,), policy="act", steps=7, minutes=2.5, save_every_minutes=0.5, lr=3e-4
    ).trainer_args(tmp_path, tmp_path / "runs" / "r")
    assert args[args.index("--steps") + 1] == "7" and args[args.index("--minutes") + 1] == "2.5"
    assert args[args.index("--save-every-minutes") + 1] == "0.5" and "--preset" not in args
    registry.close()


@pytest.mark.timeout(120)
def test_eval_curve_from_reports_failures_and_reattach(tmp_path, monkeypatch):
    """A finished report becomes a curve point, kept in eval_curve.json across a restart; a failed eval is
    an error entry shown by the panel; evaluations wait for the interval while the job runs, not after."""
    for key, value in subprocess_env().items():
        monkeypatch.setenv(key, value)
    from app.panels.train import eval_figure, eval_markdown

    sleeper = subprocess.Popen(SLEEPER)
    try:
        spec = TrainJobSpec(datasets=(DATASET,), eval_task="block_sorting", eval_episodes=2, eval_every_minutes=5)
        job_id, run = _insert_job(tmp_path, "curve", spec, sleeper.pid, SLEEPER)
        ckpt = _checkpoint(run, 2)
        (run / "metrics.jsonl").write_text(json.dumps({"step": 2, "time": time.time() - 60, "loss": 1.0}) + "\n")
        # An evaluation a previous studio started, which has finished since: its report is on disk.
        done = subprocess.Popen([sys.executable, "-c", "pass"])
        done.wait()
        out = run / "evals" / "step_000002.json"
        out.parent.mkdir()
        out.write_text(json.dumps(_report(progress=40.0, success=True)))
        curve = read_eval_curve(run)
        curve["pending"] = {
            "checkpoint": ckpt.name,
            "step": 2,
            "minutes": 1.0,
            "task": "block_sorting",
            "out": str(out),
            "log": str(out.with_suffix(".log")),
            "started": time.time(),
            "pid": done.pid,
            "argv": ["python", "-m", "app.cli", "eval"],
        }
        write_eval_curve(run, curve)

        registry = JobRegistry(tmp_path)
        registry.poll_evals()
        curve = registry.eval_curve(job_id)
        assert curve["pending"] is None and curve["errors"] == []
        [point] = curve["points"]
        assert (point["step"], point["minutes"], point["progress"], point["success_rate"]) == (2, 1.0, 40.0, 1.0)
        assert point["episodes"] == 2 and point["report"] == "evals/step_000002.json"
        # The job is still running and the last evaluation started just now: a new checkpoint waits its turn.
        _checkpoint(run, 4)
        registry.poll_evals()
        assert registry.eval_curve(job_id)["pending"] is None
        registry.close()

        # Restart: the curve is read back from the run folder.
        restarted = JobRegistry(tmp_path)
        assert restarted.eval_curve(job_id)["points"] == [point]
        # The trainer finishes: its final checkpoint is evaluated at once (a real eval process, which fails on
        # this fake checkpoint), and the failure is recorded with the eval's own log lines.
        sleeper.kill()
        sleeper.wait()
        (run / "status.json").write_text(json.dumps({"state": "done"}))
        restarted.poll_evals()
        pending = restarted.eval_curve(job_id)["pending"]
        assert pending["checkpoint"] == "step_000004" and pending["step"] == 4
        _wait(
            lambda: (restarted.poll_evals(), restarted.eval_curve(job_id)["pending"] is None)[1],
            90,
            "the evaluation of the fake checkpoint to fail",
        )
        curve = restarted.eval_curve(job_id)
        [error] = curve["errors"]
        assert error["checkpoint"] == "step_000004" and "exited with code" in error["error"]
        assert "has no config.json" in error["error"]  # the eval log's reason, not only an exit code
        restarted.poll_evals()  # nothing new can land in a finished run: it is marked complete, no retry
        curve = restarted.eval_curve(job_id)
        assert curve["complete"] and curve["pending"] is None and len(curve["errors"]) == 1

        # The panel's view of it: the point is plotted at its training minutes, the failure is shown.
        fig = eval_figure(curve)
        assert list(fig.data[0].x) == [1.0] and list(fig.data[0].y) == [40.0] and list(fig.data[0].customdata) == [2]
        text = eval_markdown(curve)
        assert "| 2 | 1.0 | 40.0% | 100% |" in text and "Evaluation of `step_000004` failed" in text
        restarted.close()
    finally:
        sleeper.kill()
        sleeper.wait()


def test_cancelling_a_job_stops_its_evaluation(tmp_path):
    trainer = subprocess.Popen(SLEEPER, start_new_session=True)
    evaluation = subprocess.Popen(SLEEPER, start_new_session=True)  # an evaluation in flight (own session)
    try:
        spec = TrainJobSpec(datasets=(DATASET,), eval_task="block_sorting", eval_episodes=2)
        job_id, run = _insert_job(tmp_path, "cancel", spec, trainer.pid, SLEEPER)
        curve = read_eval_curve(run)
        curve["pending"] = {
            "checkpoint": "step_000002",
            "step": 2,
            "minutes": 0.5,
            "task": "block_sorting",
            "out": str(run / "evals" / "x.json"),
            "log": str(run / "evals" / "x.log"),
            "started": time.time(),
            "pid": evaluation.pid,
            "argv": SLEEPER,
        }
        write_eval_curve(run, curve)
        registry = JobRegistry(tmp_path)
        registry.poll_evals()
        assert registry.eval_curve(job_id)["pending"]["pid"] == evaluation.pid  # still running: left alone
        assert registry.cancel(job_id, timeout=5).status == "cancelled"
        assert evaluation.wait(10) != 0  # the machine is given back: the evaluation is stopped with the job
        curve = registry.eval_curve(job_id)
        assert curve["pending"] is None and curve["errors"][0]["error"] == "stopped: the job was cancelled"
        registry.poll_evals()  # a cancelled run gets no further evaluations
        assert registry.eval_curve(job_id)["pending"] is None
        registry.close()
    finally:
        for proc in (trainer, evaluation):
            proc.kill()
            proc.wait()


def test_record_eval_result_keeps_bad_reports_as_errors(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    write_eval_curve(
        run,
        new_eval_curve(
            {"eval_task": "block_sorting", "eval_robot": "aloha", "eval_episodes": 3, "eval_every_minutes": 1.0}
        ),
    )
    out = run / "evals" / "step_000005.json"
    out.parent.mkdir()
    out.write_text(json.dumps({"format": "something else"}))
    out.with_suffix(".log").write_text("loading\nPolicyError: the observation lacks camera head\n")
    pending = {
        "checkpoint": "step_000005",
        "step": 5,
        "minutes": 2.0,
        "task": "block_sorting",
        "out": str(out),
        "log": str(out.with_suffix(".log")),
        "started": time.time(),
    }
    curve = record_eval_result(run, pending, exit_code=0)
    assert curve["points"] == [] and "not an evaluation report" in curve["errors"][0]["error"]
    curve = record_eval_result(run, {**pending, "checkpoint": "step_000006", "step": 6}, exit_code=1)
    assert "exited with code 1" in curve["errors"][1]["error"] and "lacks camera head" in curve["errors"][1]["error"]
    assert json.loads((run / EVAL_CURVE).read_text())["errors"] == curve["errors"]
    # A corrupt curve file: the reader says why instead of raising, and the panel shows it.
    from app.panels.train import eval_markdown

    (run / EVAL_CURVE).write_text("{not json")
    broken = read_eval_curve(run)
    assert broken["points"] == [] and "unreadable" in broken["problem"]
    assert "Evaluation curve unreadable" in eval_markdown(broken)


@pytest.mark.timeout(240)
def test_act_job_trains_evaluates_and_reattaches(tmp_path_factory, monkeypatch, capsys):
    """An ACT baseline launched from the Train panel: finishes, lists its checkpoint, is evaluated on a held-out
    layout in the background, and its curve point lands even when the studio restarted meanwhile."""
    for key, value in subprocess_env().items():
        monkeypatch.setenv(key, value)
    import viser

    from app.panels.common import PanelContext
    from app.panels.train import TrainPanel

    data_dir = tmp_path_factory.mktemp("act_jobs")
    copy_dataset(tiny_dataset(tmp_path_factory.mktemp("act_src")), data_dir)
    registry = JobRegistry(data_dir, python=sys.executable)
    server = viser.ViserServer(host="127.0.0.1", port=19000 + os.getpid() % 1000, verbose=False)
    panel = TrainPanel(PanelContext(server, None), data_dir, registry)
    panel.eval_task.value = "switch_pressing"
    panel.dataset_checks[DATASET].value = True
    assert panel.eval_task.value == "block_sorting"  # follows the recorded task of the ticked dataset
    panel.policy.value = "ACT (LeRobot)"
    assert not panel.preset.visible and not panel.strategy.visible and panel.minutes.visible
    assert panel.lr.value == "1e-4" and panel.batch.value == 16  # ACT's own defaults
    panel.eval_on.value = True
    panel.eval_every.value = -3
    with pytest.raises(AppError, match="evaluation interval must be between 0 and"):
        panel.spec()
    panel.name.value, panel.steps.value, panel.batch.value, panel.eval_every.value = "act", 2, 2, 0
    panel.eval_episodes.value = 1
    spec = panel.spec()
    assert (spec.policy, spec.eval_task, spec.eval_episodes, spec.save_every_minutes) == (
        "act",
        "block_sorting",
        1,
        5.0,
    )
    import dataclasses

    job = registry.launch(dataclasses.replace(spec, eval_max_steps=10))  # a short held-out episode keeps this fast
    bad = registry.launch(TrainJobSpec(datasets=("missing_dataset",), policy="act", name="act-bad", steps=2))
    assert job.argv[1:3] == ["-m", "policy.train.baseline"] and job.config["eval_robot"] == "aloha"
    _wait(lambda: registry.refresh(job.id).status != "running", 150, "the ACT job to finish")
    job = registry.get(job.id)
    assert job.status == "done", job.error
    assert job.step == 2 and job.progress == 1.0
    [ckpt] = registry.checkpoints(job.id)
    assert ckpt.name == "step_000002"
    assert json.loads((ckpt / "trainer.json").read_text())["policy_type"] == "act"
    assert json.loads((job.run_dir / "status.json").read_text())["state"] == "done"
    _wait(lambda: registry.refresh(bad.id).status != "running", 60, "the bad ACT job to exit")
    failed = registry.get(bad.id)
    assert failed.status == "failed" and "the ACT trainer exited without finishing (exit code 1)" in failed.error
    assert "missing_dataset" in failed.error  # its last log lines say why

    panel.refresh(force=True, select=job.id)
    assert {t.name for t in panel.loss_plot.figure.data} == {"loss", "l1_loss", "kld_loss"}
    assert "ACT (LeRobot)" in panel.status.content and not panel.share_plot.visible
    assert panel.eval_plot.visible and "first evaluation starts" in panel.eval_note.content

    registry.poll_evals()  # the final checkpoint's evaluation starts ...
    pending = registry.eval_curve(job.id)["pending"]
    assert pending["checkpoint"] == "step_000002"
    assert os.getpriority(os.PRIO_PROCESS, pending["pid"]) > os.getpriority(os.PRIO_PROCESS, 0)  # behind training
    server.stop()
    registry.close()  # ... and the studio "restarts" while it runs
    restarted = JobRegistry(data_dir, python=sys.executable, watch_evals=True)  # the studio's: its own eval watcher
    _wait(lambda: restarted.eval_curve(job.id)["points"], 150, "the eval point")
    curve = restarted.eval_curve(job.id)
    [point] = curve["points"]
    assert curve["errors"] == [] and point["step"] == 2 and point["episodes"] == 1 and 0 <= point["progress"] <= 100
    assert point["minutes"] is not None and point["minutes"] > 0
    report = json.loads((job.run_dir / point["report"]).read_text())
    assert report["config"]["seed"] == 0 and report["config"]["fps"] == 10 and report["step"] == 2

    parser = argparse.ArgumentParser()
    add_jobs_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["jobs", "show", str(job.id), "--data", str(data_dir)])
    capsys.readouterr()
    assert args.func(args) == 0
    shown = json.loads(capsys.readouterr().out)
    assert shown["eval_curve"]["points"] == [point] and shown["checkpoints"] == [str(ckpt)]
    restarted.close()
