"""Training data: LeRobot sources mapped to the unified 26-D schema, action chunks, normalisation,
stationary-frame filtering, power sampling with a resumable sampler, embodied bridge (multimodal)
samples, and the Dataset/DataLoader that feeds the model."""

from policy.data.bridge import BridgeGenerator, BridgeQA, SceneObject, model_image_size, project, scene_objects
from policy.data.chunks import (
    Trajectory,
    absolute_actions,
    action_chunk,
    chunk_to_absolute,
    frame_actions,
    from_relative_actions,
    hold_chunk,
)
from policy.data.mapping import ArmFields, IndexField, PoseField, SourceMapping, wall_studio_mapping
from policy.data.normalize import (
    ACTION_STATS_KINDS,
    NormStats,
    compute_row_stats,
    compute_stats,
    load_stats,
    normalize,
    save_stats,
    unnormalize,
)
from policy.data.pipeline import (
    ACTION_CLIP,
    STATS_FILE,
    PipelineConfig,
    TrainingSet,
    WallDataset,
    action_bounds,
    make_loader,
)
from policy.data.sampling import (
    Draw,
    EpisodeFrames,
    TrajectorySampler,
    largest_remainder,
    power_sampling_counts,
    power_sampling_shares,
)
from policy.data.seeding import loader_generator, seed_everything, worker_init_fn, worker_seed
from policy.data.source import EpisodeInfo, LeRobotSource
from policy.data.stationary import StationaryResult, filter_stationary

__all__ = [
    "ACTION_CLIP",
    "ACTION_STATS_KINDS",
    "ArmFields",
    "BridgeGenerator",
    "BridgeQA",
    "Draw",
    "EpisodeFrames",
    "EpisodeInfo",
    "IndexField",
    "LeRobotSource",
    "NormStats",
    "PipelineConfig",
    "PoseField",
    "STATS_FILE",
    "SceneObject",
    "SourceMapping",
    "StationaryResult",
    "TrainingSet",
    "Trajectory",
    "TrajectorySampler",
    "WallDataset",
    "absolute_actions",
    "action_bounds",
    "action_chunk",
    "chunk_to_absolute",
    "compute_row_stats",
    "compute_stats",
    "filter_stationary",
    "frame_actions",
    "hold_chunk",
    "from_relative_actions",
    "largest_remainder",
    "load_stats",
    "loader_generator",
    "make_loader",
    "model_image_size",
    "normalize",
    "power_sampling_counts",
    "power_sampling_shares",
    "project",
    "save_stats",
    "scene_objects",
    "seed_everything",
    "unnormalize",
    "wall_studio_mapping",
    "worker_init_fn",
    "worker_seed",
]
