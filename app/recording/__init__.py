"""Recorded episodes: recording them from the live robot, reviewing and annotating them, and the
dataset browser's model (every dataset under the data dir, healthy or broken)."""

from app.recording.annotate import AnnotationEditor
from app.recording.controller import EpisodeMeta, RecordingController, RecordingStatus, SaveRecord
from app.recording.datasets import scan
from app.recording.review import EpisodeReview, ReviewScene

__all__ = [
    "AnnotationEditor",
    "EpisodeMeta",
    "EpisodeReview",
    "RecordingController",
    "RecordingStatus",
    "ReviewScene",
    "SaveRecord",
    "scan",
]
