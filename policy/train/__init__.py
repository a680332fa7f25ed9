"""Training: the Muon + AdamW optimizer (single-process, naive replicated, DMuon), LR schedule,
optimizer-state checkpoint I/O, and the trainer (``python -m policy.train``) with its checkpoints,
metrics and gradient-share analysis.

The trainer's names are imported lazily (PEP 562) so that ``import policy.train`` stays light for
the optimizer-only users (benchmarks, DMuon tests)."""

from policy.train.collectives import broadcast_module_
from policy.train.dmuon import DMuon, merge_dmuon_shards
from policy.train.muon_runtime import LocalMuon, MuonRuntime, ReplicatedMuon
from policy.train.optim import (
    MUON_RUNTIMES,
    OPTIM_PRESETS,
    OptimConfig,
    TrainOptimizer,
    build_optimizer,
    build_schedule,
    clip_grad_norm,
    optim_preset,
)
from policy.train.owners import assign_owners_lpt, newton_schulz_cost, rank_loads
from policy.train.schedule import WarmupCosine, build_schedulers
from policy.train.state_io import load_state, save_state

_LAZY = {
    "TrainConfig": "policy.train.config",
    "Trainer": "policy.train.trainer",
    "train": "policy.train.trainer",
    "BatchStream": "policy.train.data",
    "gradient_shares": "policy.train.grad_share",
    "MetricsWriter": "policy.train.metrics",
    "read_metrics": "policy.train.metrics",
    "latest_checkpoint": "policy.train.resume_state",
    "list_checkpoints": "policy.train.resume_state",
    "open_checkpoint": "policy.train.resume_state",
    "add_train_parser": "policy.train.cli",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'policy.train' has no attribute {name!r}")


__all__ = [
    *_LAZY,
    "DMuon",
    "LocalMuon",
    "MUON_RUNTIMES",
    "MuonRuntime",
    "OPTIM_PRESETS",
    "OptimConfig",
    "ReplicatedMuon",
    "TrainOptimizer",
    "WarmupCosine",
    "assign_owners_lpt",
    "broadcast_module_",
    "build_optimizer",
    "build_schedule",
    "build_schedulers",
    "clip_grad_norm",
    "load_state",
    "merge_dmuon_shards",
    "newton_schulz_cost",
    "optim_preset",
    "rank_loads",
    "save_state",
]
