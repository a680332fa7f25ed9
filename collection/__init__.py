"""collection: record episodes to LeRobot v3 datasets + MCAP, with versioned episode annotations."""

from collection.annotations import (
    SOURCES,
    Annotations,
    EpisodeAnnotation,
    RubricMark,
    RubricOverride,
    Segment,
)
from collection.demos import record_demos
from collection.errors import CollectionError
from collection.features import DatasetSchema
from collection.frame import RecordedFrame
from collection.mcap_writer import write_episode_mcap
from collection.names import check_name, safe_child
from collection.pending import PENDING_DIR, PendingEpisode
from collection.recorder import Recorder, SavedEpisode, SaveProgress
from collection.render_pool import PooledRenderer, RenderPool, Scene
from collection.replay import episode_physics_states
from collection.save_process import RemoteRecorder, SaveProcess

__all__ = [
    "PENDING_DIR",
    "PendingEpisode",
    "PooledRenderer",
    "SOURCES",
    "Annotations",
    "CollectionError",
    "DatasetSchema",
    "EpisodeAnnotation",
    "RecordedFrame",
    "Recorder",
    "RemoteRecorder",
    "RenderPool",
    "RubricMark",
    "RubricOverride",
    "SaveProcess",
    "SaveProgress",
    "SavedEpisode",
    "Scene",
    "Segment",
    "check_name",
    "episode_physics_states",
    "record_demos",
    "safe_child",
    "write_episode_mcap",
]
