"""Recordings (docs/recordings.md): a validating, streaming reader and an incremental writer.

- `reader`: `Recording(path)` checks the whole folder when it opens, then streams states,
  frames and the merged, time-ordered events; with the skip causes of what it leaves out;
- `writer`: `RecordingWriter` writes the same layout incrementally, and what it writes
  reads back unchanged;
- `schema`: the format's names and the checks of recording.yaml both sides share.
"""

from ...core.types import RobotInfo
from .reader import LABEL_TIME_TOLERANCE, EventStream, Recording, skipped_row_cause, unreadable_cause
from .schema import (
    CAMERA_KEYS, IMAGE_SUFFIXES, INDEX_COLUMNS, LABEL_IGNORE, LABEL_TRAVERSABLE, LABEL_UNTRAVERSABLE, ROBOT_KEYS,
    STATE_COLUMNS, VELOCITY_COLUMNS, VERSION,
)
from .writer import RecordingWriter

__all__ = ["CAMERA_KEYS", "IMAGE_SUFFIXES", "INDEX_COLUMNS", "LABEL_IGNORE", "LABEL_TIME_TOLERANCE",
           "LABEL_TRAVERSABLE", "LABEL_UNTRAVERSABLE", "ROBOT_KEYS", "STATE_COLUMNS", "VELOCITY_COLUMNS", "VERSION",
           "EventStream", "Recording", "RecordingWriter", "RobotInfo", "skipped_row_cause", "unreadable_cause"]
