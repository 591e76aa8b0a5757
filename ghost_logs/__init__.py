"""GHOST data platform core: the episode log format, its writer and reader, geometry, catalog."""

from __future__ import annotations

from ghost_logs.errors import GhostError, LogFormatError, WriterError
from ghost_logs.reader import EpisodeReader
from ghost_logs.records import (
    CameraSpec,
    EpisodeInfo,
    EpisodeOutcome,
    EpisodeRecord,
    GoalPrediction,
    JointState,
    Step,
    StepOutcome,
    SubGoal,
)
from ghost_logs.version import SOFTWARE_VERSION
from ghost_logs.writer import EpisodeWriter

__all__ = [
    "SOFTWARE_VERSION", "CameraSpec", "EpisodeInfo", "EpisodeOutcome", "EpisodeReader", "EpisodeRecord",
    "EpisodeWriter", "GhostError", "GoalPrediction", "JointState", "LogFormatError", "Step", "StepOutcome",
    "SubGoal", "WriterError",
]
