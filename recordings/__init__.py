"""Session recordings: write every step of a pick session to Rerun, read ``.rrd`` files back.

Never imports pybullet or viser.
"""

from recordings.reader import (
    TEXT_COMPONENTS,
    Episode,
    read_episodes,
    Recording,
    RecordingError,
    read_recording,
    rerun_cli_path,
    summarize_recording,
    verify_recording,
)
from recordings.recorder import SessionRecorder, score_color, segment_colors

__all__ = [
    "TEXT_COMPONENTS",
    "Episode",
    "read_episodes",
    "Recording",
    "RecordingError",
    "SessionRecorder",
    "read_recording",
    "rerun_cli_path",
    "score_color",
    "segment_colors",
    "summarize_recording",
    "verify_recording",
]
