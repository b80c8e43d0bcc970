"""Session recordings: write every step of a pick session to Rerun, read ``.rrd`` files back.

Never imports pybullet or viser.
"""

from recordings.reader import (
    TEXT_COMPONENTS,
    Episode,
    PlannedMotion,
    PlannedSegment,
    Recording,
    RecordingError,
    read_episodes,
    read_motions,
    read_recording,
    rerun_cli_path,
    summarize_recording,
    verify_recording,
)
from recordings.recorder import SessionRecorder

__all__ = [
    "TEXT_COMPONENTS",
    "Episode",
    "PlannedMotion",
    "PlannedSegment",
    "Recording",
    "RecordingError",
    "SessionRecorder",
    "read_episodes",
    "read_motions",
    "read_recording",
    "rerun_cli_path",
    "summarize_recording",
    "verify_recording",
]
