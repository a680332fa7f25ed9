"""The Train panel: launch a fine-tuning job on recorded datasets and follow it live.

The job runs as a background process (``app.jobs``): Wall-OSS, or LeRobot's ACT as a baseline. This
panel only reads what the trainer writes: ``metrics.jsonl`` for the curves (loss terms, learning
rate, gradient shares), the log for its tail, ``checkpoints/`` for the list, and, for a job
evaluated during training, ``eval_curve.json`` for the held-out learning curve (the registry's
eval watcher writes it). Refreshes are throttled to ``REFRESH_S`` seconds.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from app.errors import AppError
from app.jobs import (
    MAX_BATCH,
    MAX_EVAL_EPISODES,
    MAX_LR,
    MAX_MINUTES,
    MAX_STEPS,
    MIN_LR,
    RUNS_DIR,
    Job,
    JobRegistry,
    TrainJobSpec,
    read_eval_curve,
)
from app.panels.common import PanelContext

REFRESH_S = 2.0
NONE = "(none)"
MAX_POINTS = 2000  # curves are thinned to this many points per series
LOSS_KEYS = ("loss", "flow", "act_ce", "mm_ce")
ACT_LOSS_KEYS = ("loss", "l1_loss", "kld_loss")  # policy.train.baseline's metrics: ACT's own loss terms
SHARE_KEYS = ("grad_share_flow", "grad_share_act_ce", "grad_share_mm_ce")
# Dropdown label -> TrainJobSpec.policy, and ACT's own defaults (filled in when the choice changes).
POLICY_LABELS = {"Wall-OSS": "wall-oss", "ACT (LeRobot)": "act"}
ACT_DEFAULTS = {"lr": "1e-4", "batch": 16}


def wall_defaults(init: bool) -> dict:
    """The Wall-OSS fields its recipe sets: fine-tuning with an Init checkpoint, from scratch without.

    A run from scratch at the fine-tuning lr (5e-5) learns next to nothing in a studio-sized budget,
    so the lr and flow-loss fields follow the Init choice (``policy.train.config.RECIPES``) unless the
    user changed them.
    """
    from policy.train.config import RECIPES, TrainConfig

    recipe = RECIPES["fine-tune" if init else "from-scratch"]
    return {"lr": f"{recipe.lr:g}", "batch": TrainConfig.batch_size, "loss": recipe.loss}


_registries: dict[Path, JobRegistry] = {}
_registries_lock = threading.Lock()


def shared_registry(data_dir: str | Path) -> JobRegistry:
    """One registry per data folder for the whole server (its creation re-attaches to running jobs)."""
    key = Path(data_dir).resolve()
    with _registries_lock:
        if key not in _registries:
            # The studio's registry also runs "evaluate during training" (the CLI's only reads the curves).
            _registries[key] = JobRegistry(key, watch_evals=True)
        return _registries[key]


def dataset_names(data_dir: Path) -> list[str]:
    from app.recording import scan

    return [d.name for d in scan(data_dir) if not d.broken and d.name != RUNS_DIR]


def init_choices(data_dir: Path) -> list[str]:
    """Checkpoints of earlier runs (relative to the data dir) and model folders under ``models/``."""
    from policy.train.resume_state import list_checkpoints

    found = []
    runs = data_dir / RUNS_DIR
    if runs.is_dir():
        for run in sorted(runs.iterdir()):
            found += [str(c.relative_to(data_dir)) for c in list_checkpoints(run)]
    models = data_dir / "models"
    if models.is_dir():
        found += [str(m.relative_to(data_dir)) for m in sorted(models.iterdir()) if (m / "config.json").is_file()]
    return found


def _thin(xs: list, ys: list) -> tuple[list, list]:
    if len(xs) <= MAX_POINTS:
        return xs, ys
    stride = -(-len(xs) // MAX_POINTS)
    return xs[::stride], ys[::stride]


def figure(records: list[dict], keys: tuple[str, ...], title: str, log_y: bool = False):
    """A plotly line chart of ``keys`` over ``step``."""
    import plotly.graph_objects as go

    from policy.train.metrics import loss_series

    fig = go.Figure()
    for key in keys:
        xs, ys = _thin(*loss_series(records, key))
        if xs:
            fig.add_trace(go.Scatter(x=xs, y=ys, mode="lines", name=key))
    fig.update_layout(title=title, height=260, margin=dict(l=40, r=10, t=36, b=30), legend=dict(orientation="h"))
    if log_y:
        fig.update_yaxes(type="log")
    fig.update_xaxes(title="step")
    return fig


def loss_keys(records: list[dict]) -> tuple[str, ...]:
    """Wall-OSS's loss terms, or ACT's (its metrics have no flow loss)."""
    return LOSS_KEYS if any("flow" in r for r in records) or not records else ACT_LOSS_KEYS


def eval_figure(curve: dict):
    """Held-out task progress (and success rate) against training minutes, one point per checkpoint."""
    import plotly.graph_objects as go

    points = [p for p in curve["points"] if p.get("minutes") is not None]
    xs = [p["minutes"] for p in points]
    steps = [p["step"] for p in points]
    fig = go.Figure()
    fig.add_trace(
        go.Scatter(
            x=xs,
            y=[p["progress"] for p in points],
            mode="lines+markers",
            name="task progress",
            customdata=steps,
            hovertemplate="step %{customdata}<br>%{x:.1f} min<br>%{y:.1f}%",
        )
    )
    fig.add_trace(
        go.Scatter(
            x=xs,
            y=[100 * p["success_rate"] for p in points],
            mode="lines+markers",
            name="success",
            line=dict(dash="dot"),
            customdata=steps,
            hovertemplate="step %{customdata}<br>%{x:.1f} min<br>%{y:.0f}% success",
        )
    )
    seeds = curve.get("seeds") or [0, 0]
    title = f"held-out {curve.get('task') or 'task'} progress (seeds {seeds[0]}-{seeds[1]})"
    fig.update_layout(title=title, height=260, margin=dict(l=40, r=10, t=36, b=30), legend=dict(orientation="h"))
    fig.update_yaxes(title="%", range=[0, 100])
    fig.update_xaxes(title="training minutes")
    return fig


def eval_markdown(curve: dict, now: float | None = None) -> str:
    """The curve's points with their steps, the evaluation in flight, and failures (never raised)."""
    lines = []
    if curve.get("problem"):
        lines.append(f"**Evaluation curve unreadable**: {curve['problem']}")
    if curve["points"]:
        rows = ["| step | minutes | progress | success |", "|---:|---:|---:|---:|"]
        for p in curve["points"][-8:]:
            minutes = f"{p['minutes']:.1f}" if p.get("minutes") is not None else "-"
            rows.append(f"| {p['step']} | {minutes} | {p['progress']:.1f}% | {100 * p['success_rate']:.0f}% |")
        lines.append("\n".join(rows))
    pending = curve.get("pending")
    if pending:
        age = _duration(max(0.0, (now or time.time()) - float(pending["started"])))
        lines.append(
            f"_Evaluating `{pending['checkpoint']}` on {curve.get('episodes')} held-out layouts (running {age})._"
        )
    elif not curve["points"] and not curve["errors"]:
        lines.append("_The first evaluation starts when the first checkpoint is saved._")
    for e in curve["errors"][-2:]:
        lines.append(f"**Evaluation of `{e.get('checkpoint')}` failed**\n```\n{str(e.get('error'))[-800:]}\n```")
    return "\n\n".join(lines)


def dataset_task(root: Path) -> str | None:
    """The task most of a dataset's episodes were recorded for (from its annotations), or None."""
    from collections import Counter

    from collection.annotations import Annotations

    try:
        ann = Annotations.load(root)
        tasks = Counter(ann.get(i).task for i in ann.indices())
    except Exception:  # noqa: BLE001 - a suggestion only: an unreadable dataset just gets none
        return None
    return tasks.most_common(1)[0][0] if tasks else None


def _number(value, what: str) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        raise AppError(f"{what} {value!r} is not a number") from None


def _whole(value):
    """A number field's value as an int when it is whole (viser sends floats); anything else is left for
    :class:`TrainJobSpec` to reject with its message."""
    try:
        return int(value) if float(value).is_integer() else value
    except (TypeError, ValueError, OverflowError):
        return value


def share_note(job: Job, records: list[dict]) -> str:
    """When the gradient-share plot gets its points: it is measured every K steps, not at every step."""
    if job.policy == "act":
        return "_Gradient shares are a Wall-OSS measurement (VL backbone vs experts); an ACT run has none._"
    every = int(job.config.get("grad_share_every") or 0)
    steps = int(job.total_steps)
    if every <= 0:
        return "_Gradient shares are not measured in this run (interval 0)._"
    every = min(every, steps)  # TrainJobSpec.grad_share_interval: a short run gets one point, at its end
    have = sum(1 for r in records if any(k in r for k in SHARE_KEYS))
    if have:
        return f"_Measured every {every} steps ({have} point{'s' if have != 1 else ''} so far)._"
    return f"_Measured every {every} steps: the first point comes at step {every}._"


def job_markdown(job: Job | None) -> str:
    if job is None:
        return "_No job selected._"
    eta = job.eta_seconds()
    budget = f" (or {job.budget_s / 60:g} min)" if job.budget_s else ""
    policy = "ACT (LeRobot)" if job.policy == "act" else "Wall-OSS"
    lines = [
        f"**{job.name}** (job {job.id}, {policy}) — **{job.status}**, step {job.step}/{job.total_steps}{budget}"
        + (f", ETA {_duration(eta)}" if eta is not None else ""),
        f"run folder: `{job.run_dir}`",
    ]
    if job.error and job.status == "failed":
        lines.append(f"```\n{job.error[-1500:]}\n```")
    return "\n\n".join(lines)


def _duration(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h {m:02d}m" if h else f"{m}m {s:02d}s"


class TrainPanel:
    def __init__(self, ctx: PanelContext, data_dir: str | Path, registry: JobRegistry | None = None) -> None:
        import viser

        import sim
        from policy.config import WallOSSConfig

        tasks = tuple(sim.task_names())

        self.ctx = ctx
        self.data_dir = Path(data_dir)
        self.registry = registry or shared_registry(self.data_dir)
        self._last_refresh = 0.0
        self._shown_steps = -1
        gui = ctx.client.gui
        scratch = wall_defaults(init=False)  # Init starts at "(none)"
        with gui.add_folder("New job"):
            self.dataset_box = gui.add_folder("Datasets")
            self.dataset_checks: dict[str, viser.GuiCheckboxHandle] = {}
            self.rescan_btn = gui.add_button("Rescan datasets", icon="refresh")
            self.policy = gui.add_dropdown(
                "Policy",
                tuple(POLICY_LABELS),
                initial_value="Wall-OSS",
                hint="Wall-OSS, or LeRobot's ACT trained from scratch as a baseline",
            )
            self.name = gui.add_text("Name", "", hint="empty: <preset or act>-<date>")
            self.preset = gui.add_dropdown(
                "Preset",
                WallOSSConfig.presets(),
                initial_value="cpu",
                hint="cpu / cpu84: learn from scratch on a CPU; wall-oss-0.5: the released model (GPU); debug: tests",
            )
            self.init = gui.add_dropdown("Init checkpoint", (NONE,), initial_value=NONE)
            self.init_stats = gui.add_dropdown(
                "Init stats",
                ("release", "dataset"),
                initial_value="release",
                hint="a released Wall-OSS-0.5 init: start from its q01/q99 normalisation, or this data's",
            )
            self.steps = gui.add_number("Steps", 1000, min=1, max=MAX_STEPS, step=1, hint=f"1 to {MAX_STEPS:,}")
            self.lr = gui.add_text(
                "Learning rate",
                scratch["lr"],
                hint=f"{MIN_LR:g} to {MAX_LR:g}; follows Policy and Init (from scratch 1e-3, fine-tuning 5e-5) "
                "unless edited",
            )
            self.batch = gui.add_number(
                "Batch size", scratch["batch"], min=1, max=MAX_BATCH, step=1, hint=f"1 to {MAX_BATCH}"
            )
            self.save_every = gui.add_number(
                "Save every",
                500,
                min=1,
                max=MAX_STEPS,
                step=1,
                hint="a checkpoint every N steps (at most Steps); the last step is always saved",
            )
            self.minutes = gui.add_number(
                "Time budget (min)",
                0.0,
                min=0.0,
                max=MAX_MINUTES,
                step=1.0,
                hint="ACT stops at this many minutes or at Steps, whichever comes first; 0: Steps only",
            )
            self.save_minutes = gui.add_number(
                "Save every (min)",
                5.0,
                min=0.0,
                max=MAX_MINUTES,
                step=0.5,
                hint="ACT: a checkpoint every N minutes (0: only at the end)",
            )
            self.strategy = gui.add_dropdown("Strategy", TrainJobSpec.STRATEGIES, initial_value="co-training")
            self.tokenizer = gui.add_dropdown("Action tokenizer", ("rvq", "fast"), initial_value="rvq")
            self.loss = gui.add_dropdown(
                "Flow loss",
                ("action", "velocity"),
                initial_value=scratch["loss"],
                hint="action: Action-Space Supervision (the report's, for fine-tuning); velocity: plain flow "
                "matching (from scratch: higher held-out progress here); follows Init unless changed",
            )
            self.eval_on = gui.add_checkbox(
                "Evaluate during training",
                False,
                hint="score each newest checkpoint on held-out layouts in the background",
            )
            self.eval_task = gui.add_dropdown(
                "Eval task", tasks, initial_value=tasks[0], hint="the task the held-out rollouts are scored on"
            )
            self.eval_episodes = gui.add_number(
                "Held-out episodes",
                10,
                min=1,
                max=MAX_EVAL_EPISODES,
                step=1,
                hint=f"layout seeds 0..N-1 (demos use 1000+); 1 to {MAX_EVAL_EPISODES}",
            )
            self.eval_every = gui.add_number(
                "Eval every (min)",
                5.0,
                min=0.0,
                max=MAX_MINUTES,
                step=0.5,
                hint="at least this long between two evaluations (one runs at a time)",
            )
            self.launch_btn = gui.add_button("Launch", icon="player-play", color="green")
        with gui.add_folder("Jobs"):
            self.job = gui.add_dropdown("Job", (NONE,), initial_value=NONE)
            self.progress = gui.add_progress_bar(0.0, animated=False)
            self.status = gui.add_markdown("")
            self.cancel_btn = gui.add_button("Cancel job", icon="player-stop", color="red")
            self.loss_plot = gui.add_plotly(figure([], LOSS_KEYS, "loss terms", log_y=True), aspect=1.6)
            self.eval_plot = gui.add_plotly(eval_figure({"points": []}), aspect=1.6, visible=False)
            self.eval_note = gui.add_markdown("", visible=False)
            self.lr_plot = gui.add_plotly(figure([], ("lr", "grad_norm"), "learning rate / grad norm"), aspect=1.6)
            self.share_plot = gui.add_plotly(figure([], SHARE_KEYS, "VL-backbone gradient share"), aspect=1.6)
            self.share_note = gui.add_markdown("")
            self.checkpoints = gui.add_markdown("")
            self.log = gui.add_markdown("")
        self._wall_only = (
            self.preset,
            self.init,
            self.init_stats,
            self.save_every,
            self.strategy,
            self.tokenizer,
            self.loss,
        )
        self._act_only = (self.minutes, self.save_minutes)
        self._eval_fields = (self.eval_task, self.eval_episodes, self.eval_every)
        self._eval_task_chosen = False  # until the user picks one, the eval task follows the ticked datasets
        self._shown_eval = None
        self.rescan_btn.on_click(ctx.guard(lambda _: self.rescan()))
        self.launch_btn.on_click(ctx.guard(lambda _: self.launch()))
        self.cancel_btn.on_click(ctx.guard(lambda _: self.cancel()))
        self.job.on_update(ctx.user_guard(lambda _: self.refresh(force=True)))
        self._shown_defaults = scratch  # the lr / batch last filled in
        self._shown_loss = scratch["loss"]  # the flow loss last filled in (Wall-OSS only)
        self.policy.on_update(ctx.guard(lambda _: self.policy_changed()))
        self.init.on_update(ctx.guard(lambda _: self._fill_defaults()))
        self.eval_on.on_update(ctx.guard(lambda _: self._show_eval_fields()))
        self.eval_task.on_update(ctx.user_guard(lambda _: setattr(self, "_eval_task_chosen", True)))
        self.policy_changed()
        self.rescan()
        self.refresh(force=True)

    @property
    def policy_name(self) -> str:
        return POLICY_LABELS[self.policy.value]

    def policy_changed(self) -> None:
        """Show the chosen trainer's fields only, and swap in its lr / batch defaults unless they were edited."""
        act = self.policy_name == "act"
        for handle in self._wall_only:
            handle.visible = not act
        for handle in self._act_only:
            handle.visible = act
        self._fill_defaults()
        self._show_eval_fields()

    def _fill_defaults(self) -> None:
        """The lr / batch of the chosen trainer (for Wall-OSS, its recipe's, with the flow loss), where not edited."""
        if self.policy_name == "act":
            new = ACT_DEFAULTS
        else:
            new = wall_defaults(init=self.init.value != NONE)
        old, self._shown_defaults = self._shown_defaults, new
        if self.lr.value.strip() == old["lr"]:
            self.lr.value = new["lr"]
        if _whole(self.batch.value) == old["batch"]:
            self.batch.value = new["batch"]
        if "loss" in new:
            if self.loss.value == self._shown_loss:
                self.loss.value = new["loss"]
            self._shown_loss = new["loss"]

    def _show_eval_fields(self) -> None:
        for handle in self._eval_fields:
            handle.visible = bool(self.eval_on.value)

    def _follow_datasets(self) -> None:
        """Suggest the ticked datasets' recorded task as the eval task (until the user picks one)."""
        if self._eval_task_chosen:
            return
        for name, box in self.dataset_checks.items():
            task = dataset_task(self.data_dir / name) if box.value else None
            if task in self.eval_task.options:
                self.eval_task.value = task
                return

    # -- choices -----------------------------------------------------------------------------------

    def rescan(self) -> None:
        names = dataset_names(self.data_dir)
        for name in list(self.dataset_checks):
            if name not in names:
                self.dataset_checks.pop(name).remove()
        with self.dataset_box:
            for name in names:
                if name not in self.dataset_checks:
                    box = self.ctx.client.gui.add_checkbox(name, False)
                    box.on_update(self.ctx.guard(lambda _: self._follow_datasets()))
                    self.dataset_checks[name] = box
        inits = [NONE, *init_choices(self.data_dir)]
        current = self.init.value
        self.init.options = tuple(inits)
        self.init.value = current if current in inits else NONE

    def spec(self) -> TrainJobSpec:
        chosen = tuple(n for n, box in self.dataset_checks.items() if box.value)
        if not chosen:
            raise AppError(f"tick at least one dataset; datasets: {', '.join(self.dataset_checks) or 'none recorded'}")
        try:
            lr = float(self.lr.value)
        except ValueError:
            raise AppError(f"learning rate {self.lr.value!r} is not a number") from None
        evaluation = {}
        if self.eval_on.value:
            evaluation = dict(
                eval_task=self.eval_task.value,
                eval_episodes=_whole(self.eval_episodes.value),
                eval_every_minutes=_number(self.eval_every.value, "eval every (min)"),
            )
        common = dict(
            datasets=chosen,
            name=self.name.value.strip(),
            steps=_whole(self.steps.value),
            lr=lr,
            batch_size=_whole(self.batch.value),
            **evaluation,
        )
        if self.policy_name == "act":
            # 0 in either minutes field means "not set": the run ends at Steps / saves only at its end.
            minutes = _number(self.minutes.value, "time budget (min)")
            save_minutes = _number(self.save_minutes.value, "save every (min)")
            return TrainJobSpec(
                policy="act", minutes=minutes or None, save_every_minutes=save_minutes or None, **common
            )
        return TrainJobSpec(
            preset=self.preset.value,
            save_every=_whole(self.save_every.value),
            init=None if self.init.value == NONE else self.init.value,
            init_stats=self.init_stats.value,
            strategy=self.strategy.value,
            tokenizer=self.tokenizer.value,
            loss=self.loss.value,
            **common,
        )

    # -- actions ---------------------------------------------------------------------------------

    def launch(self) -> Job:
        job = self.registry.launch(self.spec())
        self.ctx.notify("Training started", f"job {job.id} ({job.name}), pid {job.pid}", color="green")
        self._select(job.id)
        return job

    def cancel(self) -> None:
        job = self.selected()
        if job is None:
            raise AppError("no job selected")
        job = self.registry.cancel(job.id)
        self.ctx.notify("Job cancelled", f"job {job.id} ({job.name})")
        self.refresh(force=True)

    # -- display ---------------------------------------------------------------------------------

    def _job_label(self, job: Job) -> str:
        return f"{job.id}: {job.name} [{job.status}]"

    def _select(self, job_id: int) -> None:
        self._shown_steps = -1
        self.refresh(force=True, select=job_id)

    def selected(self) -> Job | None:
        value = self.job.value
        if value == NONE:
            return None
        return self.registry.get(int(value.split(":", 1)[0]))

    def refresh(self, snap=None, force: bool = False, select: int | None = None) -> None:
        """Periodic (from the client view's tick) or on demand; cheap unless ``REFRESH_S`` passed."""
        now = time.monotonic()
        if not force and now - self._last_refresh < REFRESH_S:
            return
        self._last_refresh = now
        jobs = self.registry.jobs()
        labels = [self._job_label(j) for j in jobs] or [NONE]
        current = self.job.value.split(":", 1)[0] if self.job.value != NONE else None
        want = str(select) if select is not None else current
        pick = next((lab for lab, j in zip(labels, jobs) if str(j.id) == want), labels[0])
        self.job.options = tuple(labels)
        if self.job.value != pick:
            self.job.value = pick
        job = next((j for j in jobs if self._job_label(j) == pick), None)
        self.status.content = job_markdown(job)
        self.progress.value = 100.0 * job.progress if job else 0.0
        self.cancel_btn.disabled = job is None or job.status != "running"
        if job is None:
            return
        self.log.content = "**Log**\n```\n" + "\n".join(self.registry.log_tail(job.id, 25)) + "\n```"
        ckpts = self.registry.checkpoints(job.id)
        self.checkpoints.content = "**Checkpoints**: " + (", ".join(f"`{c.name}`" for c in ckpts) or "none yet")
        self._plots(job)

    def _plots(self, job: Job) -> None:
        from policy.train.metrics import read_metrics

        self._eval_view(job)
        records = read_metrics(job.run_dir / "metrics.jsonl")
        marker = (job.id, len(records))
        if marker == self._shown_steps:
            return
        self._shown_steps = marker
        self.loss_plot.figure = figure(records, loss_keys(records), "loss terms", log_y=True)
        self.lr_plot.figure = figure(records, ("lr", "grad_norm"), "learning rate / grad norm")
        self.share_plot.figure = figure(records, SHARE_KEYS, "VL-backbone gradient share")
        self.share_plot.visible = job.policy != "act"
        self.share_note.content = share_note(job, records)

    def _eval_view(self, job: Job) -> None:
        on = bool(job.config.get("eval_task"))
        self.eval_plot.visible = self.eval_note.visible = on
        if not on:
            return
        curve = read_eval_curve(job.run_dir)
        self.eval_note.content = eval_markdown(curve)  # every refresh: the pending eval's age moves
        marker = (job.id, len(curve["points"]))
        if marker != self._shown_eval:
            self._shown_eval = marker
            self.eval_plot.figure = eval_figure(curve)
