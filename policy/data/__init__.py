"""Data math for fine-tuning: normalisation statistics, stationary-frame filtering, power sampling
with a resumable sampler, and DataLoader worker seeding."""

from policy.data.normalize import NormStats, compute_stats, load_stats, normalize, save_stats, unnormalize
from policy.data.sampling import (
    Draw,
    EpisodeFrames,
    TrajectorySampler,
    largest_remainder,
    power_sampling_counts,
    power_sampling_shares,
)
from policy.data.seeding import loader_generator, seed_everything, worker_init_fn, worker_seed
from policy.data.stationary import StationaryResult, filter_stationary

__all__ = [
    "Draw",
    "EpisodeFrames",
    "NormStats",
    "StationaryResult",
    "TrajectorySampler",
    "compute_stats",
    "filter_stationary",
    "largest_remainder",
    "load_stats",
    "loader_generator",
    "normalize",
    "power_sampling_counts",
    "power_sampling_shares",
    "save_stats",
    "seed_everything",
    "unnormalize",
    "worker_init_fn",
    "worker_seed",
]
