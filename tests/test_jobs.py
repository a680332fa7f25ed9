"""Training jobs: launch a real trainer process, follow it, cancel it, survive a server restart."""

from __future__ import annotations

import dataclasses
import json
import os
import sqlite3
import sys
import time
from pathlib import Path

import pytest
from train_fixtures import copy_dataset, subprocess_env, tiny_dataset

from app.errors import AppError, safe_child
from app.jobs import DB_FILE, JobRegistry, TrainJobSpec
from app.jobs.registry import is_our_process
from app.jobs.run_files import tail_lines

QUICK = ("--tokenizer-steps", "20")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("jobs_data")
    copy_dataset(tiny_dataset(tmp_path_factory.mktemp("jobs_src")), root)
    return root


def _spec(name: str, steps: int, **kw) -> TrainJobSpec:
    return TrainJobSpec(
        datasets=("aloha_block_sorting",),
        name=name,
        steps=steps,
        batch_size=1,
        save_every=2,
        mm_ratio=0.0,
        grad_share_every=0,
        extra=QUICK,
        **kw,
    )


def _wait(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.2)


def test_names_cannot_escape_the_data_dir(tmp_path):
    for bad in ("../x", "a/b", "", ".hidden", "x" * 80):
        with pytest.raises(AppError, match="invalid"):
            safe_child(tmp_path, bad, "dataset")
    with pytest.raises(AppError, match="choices: co-training, flow-only, stop-gradient"):
        TrainJobSpec(datasets=("d",), strategy="both")
    spec = TrainJobSpec(datasets=("d",), strategy="stop-gradient", tokenizer="fast", loss="velocity", init="runs/a")
    (tmp_path / "runs" / "a").mkdir(parents=True)
    args = spec.trainer_args(tmp_path, tmp_path / "runs" / "r")
    assert "--stop-gradient" in args and args[args.index("--tokenizer") + 1] == "fast"
    assert args[args.index("--init") + 1] == str((tmp_path / "runs" / "a").resolve())
    # No lr or loss given: the trainer's recipe picks them (from scratch or fine-tuning); given ones are passed on.
    assert "--lr" not in args and args[args.index("--loss") + 1] == "velocity"
    assert "--loss" not in TrainJobSpec(datasets=("d",)).trainer_args(tmp_path, tmp_path / "runs" / "r")
    args = dataclasses.replace(spec, lr=2e-4).trainer_args(tmp_path, tmp_path / "runs" / "r")
    assert args[args.index("--lr") + 1] == "0.0002"
    with pytest.raises(AppError, match="leaves the data folder"):
        TrainJobSpec(datasets=("d",), init="../../etc").trainer_args(tmp_path, tmp_path / "r")


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("steps", 99_999_999_999, "steps must be between 1 and 1,000,000, got 99,999,999,999"),
        ("steps", 0, "steps must be between 1"),
        ("steps", 2.5, "steps must be a whole number, got 2.5"),
        ("batch_size", 100_000, "batch size must be between 1 and 1,024"),
        ("lr", 5.0, "learning rate must be between 1e-08 and 1"),
        ("lr", 0.0, "learning rate must be between"),
        ("save_every", 2000, r"save every \(2000\) is more than steps \(1000\)"),
    ],
)
def test_job_inputs_are_bounded(field, value, message):
    """Issue 14 #3: a typo must not launch a run that never ends or cannot fit."""
    with pytest.raises(AppError, match=message):
        TrainJobSpec(datasets=("d",), **{field: value})


def test_short_runs_get_a_gradient_share_point(tmp_path):
    """Issue 14 #8: a 12-step job with the default interval (50) still measures once, at its last step."""
    from app.jobs import Job
    from app.panels.train import share_note

    spec = TrainJobSpec(datasets=("d",), steps=12, save_every=12)
    args = spec.trainer_args(tmp_path, tmp_path / "runs" / "r")
    assert args[args.index("--grad-share-every") + 1] == "12"
    job = Job(1, "j", spec.to_dict(), [], "running", None, tmp_path, tmp_path / "log", 3, 12, 0.0, 0.0, None, None)
    assert "first point comes at step 12" in share_note(job, [{"step": 3, "loss": 1.0}])
    assert "1 point so far" in share_note(job, [{"step": 12, "grad_share_flow": 0.2}])


@pytest.mark.timeout(300)
def test_job_lifecycle_progress_cancel_restart(data_dir, monkeypatch):
    for key, value in subprocess_env().items():
        monkeypatch.setenv(key, value)
    import viser

    from app.panels.common import PanelContext
    from app.panels.train import TrainPanel

    registry = JobRegistry(data_dir, python=sys.executable)
    short = registry.launch(_spec("short", steps=3))
    # The long job is launched from the Train panel, drawn into a real viser server's GUI.
    server = viser.ViserServer(host="127.0.0.1", port=18000 + os.getpid() % 1000, verbose=False)
    panel = TrainPanel(PanelContext(server, None), data_dir, registry)
    assert list(panel.dataset_checks) == ["aloha_block_sorting"]
    with pytest.raises(AppError, match="tick at least one dataset"):
        panel.spec()
    panel.dataset_checks["aloha_block_sorting"].value = True
    assert (panel.preset.value, panel.lr.value, panel.loss.value) == ("cpu", "0.001", "velocity")  # from scratch
    panel.init.options = ("(none)", "models/pretrained")
    panel.init.value = "models/pretrained"  # a checkpoint: the fine-tuning recipe, unless edited
    assert (panel.lr.value, panel.loss.value) == ("5e-05", "action")
    panel.lr.value = "2e-4"
    panel.init.value = "(none)"
    assert (panel.lr.value, panel.loss.value) == ("2e-4", "velocity")
    panel.name.value, panel.steps.value, panel.batch.value, panel.strategy.value = "long", 500, 1, "flow-only"
    panel.preset.value = "debug"
    spec = panel.spec()
    assert spec.strategy == "flow-only" and spec.preset == "debug" and spec.lr == 2e-4
    long = registry.launch(dataclasses.replace(spec, mm_ratio=0.0, extra=QUICK))
    bad = registry.launch(TrainJobSpec(datasets=("missing_dataset",), name="bad", steps=2, save_every=2))
    assert {j.status for j in (short, long, bad)} == {"running"} and long.pid and is_our_process(long.pid, long.argv)
    with pytest.raises(AppError, match="exists already"):
        registry.launch(_spec("short", steps=3))

    _wait(lambda: registry.refresh(long.id).step >= 2, 240, "the long job's first steps")
    job = registry.refresh(long.id)
    assert 0 < job.progress < 1 and job.eta_seconds() is not None
    panel.refresh(force=True, select=long.id)
    assert panel.job.value.startswith(f"{long.id}:") and panel.progress.value > 0 and "ETA" in panel.status.content
    assert {t.name for t in panel.loss_plot.figure.data} >= {"loss", "flow", "act_ce"}
    assert "step" in panel.log.content
    server.stop()

    # "Server restart": a new registry on the same folder, with no child handles, finds the jobs.
    registry.close()
    restarted = JobRegistry(data_dir, python=sys.executable)
    assert long.id in [j.id for j in restarted.reattach()]
    assert restarted.get(long.id).status == "running"

    _wait(lambda: restarted.refresh(short.id).status != "running", 240, "the short job to finish")
    done = restarted.get(short.id)
    assert done.status == "done" and done.step == 3
    # The first registry (closed, but its process started the job) reaped it: no defunct trainer is left.
    _wait(lambda: not Path(f"/proc/{short.pid}").exists(), 10, "the finished trainer to be reaped")
    assert [p.name for p in restarted.checkpoints(short.id)] == ["step_000002", "step_000003"]

    _wait(lambda: restarted.refresh(bad.id).status != "running", 120, "the bad job to exit")
    failed = restarted.get(bad.id)
    assert failed.status == "failed" and "missing_dataset" in failed.error  # its last log lines

    cancelled = restarted.cancel(long.id)
    assert cancelled.status == "cancelled" and not is_our_process(long.pid, long.argv)
    # Issue 14 #2: the state is final on disk too, and the killed trainer does not linger as a zombie.
    assert json.loads((cancelled.run_dir / "status.json").read_text())["state"] == "cancelled"
    _wait(lambda: not Path(f"/proc/{long.pid}").exists(), 10, "the cancelled trainer to be reaped")
    assert restarted.refresh(long.id).status == "cancelled"
    with pytest.raises(AppError, match="not running"):
        restarted.cancel(long.id)
    restarted.close()


def test_dead_job_is_marked_failed_on_restart(data_dir):
    """A job whose process died while no server watched it: failed, with its last log lines."""
    import subprocess

    registry = JobRegistry(data_dir)
    run = data_dir / "runs" / "ghost"
    run.mkdir(parents=True)
    (run / "train.log").write_text("step 1/10 loss 0.5\nRuntimeError: out of memory\n")
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    with sqlite3.connect(data_dir / DB_FILE) as db:
        db.execute(
            "INSERT INTO jobs (name, config, argv, status, pid, run_dir, log_path, total_steps, created) "
            "VALUES ('ghost', '{}', '[\"python\", \"-m\", \"policy.train\"]', 'running', ?, ?, ?, 10, ?)",
            (proc.pid, str(run), str(run / "train.log"), time.time()),
        )
    registry.close()
    restarted = JobRegistry(data_dir)
    ghost = next(j for j in restarted.jobs() if j.name == "ghost")
    assert ghost.status == "failed" and "out of memory" in ghost.error
    restarted.close()


def test_cli_jobs_list_and_show(data_dir, capsys):
    import argparse

    from app.cli.jobs import add_jobs_parser

    parser = argparse.ArgumentParser()
    add_jobs_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["jobs", "list", "--json", "--data", str(data_dir)])
    assert args.func(args) == 0
    listed = json.loads(capsys.readouterr().out)
    registry = JobRegistry(data_dir)
    assert [j["id"] for j in listed] == [j.id for j in registry.jobs()]
    registry.close()
    args = parser.parse_args(["jobs", "show", "999", "--data", str(data_dir)])
    with pytest.raises(AppError, match="no job 999"):
        args.func(args)


def test_tail_lines_keeps_the_last_progress_state(tmp_path):
    log = tmp_path / "log"
    log.write_bytes(b"a\nprogress 1%\rprogress 50%\rprogress 99%\nb\n")
    assert tail_lines(log, 5) == ["a", "progress 99%", "b"]
    assert tail_lines(log, 1) == ["b"] and tail_lines(tmp_path / "absent") == []
