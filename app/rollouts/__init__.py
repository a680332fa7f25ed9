"""A policy driving the sim: the closed-loop engine (:class:`Rollout`), the driver of the live robot
(:class:`RolloutDriver`), the policy worker process (:class:`PolicyWorker`), headless rubric-scored
evaluation (:func:`evaluate`, :func:`launch_eval`), the oracles that prove the execution path, the
offline action error, and asking the model about images."""

from app.rollouts.ask import annotate_answer, ask_files
from app.rollouts.driver import RolloutDriver
from app.rollouts.engine import Rollout, RolloutConfig
from app.rollouts.eval import EvalConfig, check_report, evaluate, format_table, launch_eval, write_report
from app.rollouts.offline_error import format_errors, offline_error
from app.rollouts.policy_worker import PolicyWorker, ThreadPolicy

__all__ = [
    "EvalConfig",
    "PolicyWorker",
    "Rollout",
    "RolloutConfig",
    "RolloutDriver",
    "ThreadPolicy",
    "annotate_answer",
    "ask_files",
    "check_report",
    "evaluate",
    "format_errors",
    "format_table",
    "launch_eval",
    "offline_error",
    "write_report",
]
