"""Training: the Muon + AdamW optimizer (single-process, naive replicated, DMuon), LR schedule,
and optimizer-state checkpoint I/O."""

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

__all__ = [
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
