"""Background training jobs: what a job runs (:class:`TrainJobSpec`), the registry that starts, follows,
cancels and re-attaches them (:class:`JobRegistry`), and their evaluation during training (the
held-out learning curve, :mod:`app.jobs.eval_curve`)."""

from app.jobs.eval_curve import read_eval_curve
from app.jobs.registry import DB_FILE, RUNS_DIR, Job, JobRegistry
from app.jobs.spec import MAX_BATCH, MAX_EVAL_EPISODES, MAX_LR, MAX_MINUTES, MAX_STEPS, MIN_LR, TrainJobSpec

__all__ = [
    "DB_FILE",
    "MAX_BATCH",
    "MAX_EVAL_EPISODES",
    "MAX_LR",
    "MAX_MINUTES",
    "MAX_STEPS",
    "MIN_LR",
    "RUNS_DIR",
    "Job",
    "JobRegistry",
    "TrainJobSpec",
    "read_eval_curve",
]
